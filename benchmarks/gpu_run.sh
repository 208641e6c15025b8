#!/usr/bin/env bash
# One GPU benchmark pass (under 8 minutes): native MuJoCo on 16 processes, MJX physics and the wrapped env
# over GPU batch sizes (each line with ratio_to_native), then PPO training (gpu preset, a few iterations).
# JSON lines are appended to "$OUT/bench.jsonl".
#
# Needs the wheels (jax[cuda], mujoco, mujoco-mjx, brax, flax, optax, myo-sim, ...) importable already,
# e.g. on PYTHONPATH; installs nothing. Run from anywhere:  OUT=/some/dir bash benchmarks/gpu_run.sh
# Knobs (environment): PYTHON (default python); BENCH_SECONDS (total budget, default 460);
# NATIVE_PROCESSES (default 16); IMPL=warp runs the MJX parts with impl="warp" (warp-lang importable) and adds
# an impl="jax" physics line at 16384 envs as the same-run baseline; TRITON_GEMM=1 runs everything with XLA_FLAGS=--xla_gpu_triton_gemm_any=true
# (what mujoco.mjx's own benchmark sets): run once without and once with, and compare the lines, whose
# "xla_flags" field tells them apart.
set -uo pipefail  # no -e: one failing part must not lose the others' lines

source "$(dirname "$0")/gpu_common.sh"

# 0. float32 accuracy against native MuJoCo of the impl(s) measured here (warp: includes its first kernel
# compilation, minutes on a cold cache).
ACC_IMPLS=jax
[[ "$IMPL" != jax ]] && ACC_IMPLS="jax,$IMPL"
capped 240 "$PY" -m benchmarks.accuracy --impls "$ACC_IMPLS" --control-steps 3 --out "$LOG"

# 1-3. Native (16 processes) + MJX physics (one control step = lax.scan of 40 substeps) + wrapped env.
# Each new batch size costs ~30 s of XLA compilation on an H100/H200, so the lists are short and the
# budgets stop the growth; steady state is 3 control steps after 1 warm-up.
capped 300 "$PY" -m benchmarks.all --impl "$IMPL" \
    --processes "${NATIVE_PROCESSES:-16}" --native-steps 600 \
    --physics-batch-sizes 1,1024,4096,16384,32768 --modes scan --steps 120 --warmup 1 \
    --env-batch-sizes 4096,16384 --env-steps 3 \
    --physics-max-seconds 140 --env-max-seconds 100 --max-call-seconds 5 \
    --out "$LOG"

if [[ "$IMPL" != jax ]]; then
    capped 90 "$PY" -m benchmarks.physics --impl jax --batch-sizes 16384 --modes scan --steps 120 --warmup 1 \
        --out "$LOG"
fi

# 4. End-to-end PPO, gpu preset (4096 envs x 32 control steps per iteration, ~15 s each on one H100/H200):
# init and compile timed apart, then the first iteration and 1 timed one.
capped 170 "$PY" -m benchmarks.train --impl "$IMPL" --preset gpu --steps 1 --warmup 0 --out "$LOG"

echo "gpu_run: done in $((SECONDS - START)) s; results in $LOG" >&2
