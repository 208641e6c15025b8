#!/usr/bin/env bash
# Issue 14's GPU measurements in two parts, each under one device call (about 5 minutes); JSON lines go
# to "$OUT/bench.jsonl" as with gpu_run.sh (same knobs: PYTHON, IMPL, BENCH_SECONDS, NATIVE_PROCESSES).
#   PART=env   native MuJoCo (16 processes, the ratio's baseline); where a control step goes (physics scan,
#              wrapped env step, policy: benchmarks.profile); the NaN guard before and after 2026-12-16
#              (benchmarks.env_step --compare-guard); evaluation throughput at the study's size
#              (benchmarks.evaluate: 5 conditions x 3 seeds x 32 envs x 20 s)
#   PART=train the walking recipe (`walk`: unroll 16, 16 minibatches x 4 epochs) end to end at 4096 envs,
#              again with 1 epoch (the two give the SGD's share of an iteration), at 16384 and 32768 envs
#              (minibatch = envs: the same 16 minibatches); then the paper preset (32 x 2048), 1 iteration
# Knobs: BATCHES (PART=env, default 4096,16384), WALK_ENVS (default "4096 16384 32768"; the first also runs
# with 1 epoch unless ONE_EPOCH=0), PAPER=0 skips the paper preset, NATIVE=1 runs native MuJoCo first in
# PART=train too (the ratio's baseline in the same command), EVAL_ARGS (extra benchmarks.evaluate arguments).
set -uo pipefail  # no -e: one failing part must not lose the others' lines
TOTAL_DEFAULT=540
source "$(dirname "$0")/gpu_common.sh"
PART="${PART:?PART=env or PART=train}"
BATCHES="${BATCHES:-4096,16384}"

case $PART in
  env)
    capped 90 "$PY" -m benchmarks.native --processes "${NATIVE_PROCESSES:-16}" --steps 600 --out "$LOG"
    capped 150 "$PY" -m benchmarks.profile --impl "$IMPL" --stages step --batch-sizes "$BATCHES" \
        --steps 10 --warmup 1 --out "$LOG"
    capped 150 "$PY" -m benchmarks.env_step --impl "$IMPL" --compare-guard --batch-sizes "$BATCHES" \
        --steps 5 --warmup 1 --repeats 2 --out "$LOG"
    # shellcheck disable=SC2086  # EVAL_ARGS is a list of arguments
    capped 150 "$PY" -m benchmarks.evaluate --impl "$IMPL" ${EVAL_ARGS:-} --out "$LOG"
    ;;
  train)
    [[ "${NATIVE:-0}" != 0 ]] && capped 90 "$PY" -m benchmarks.native --processes "${NATIVE_PROCESSES:-16}" \
        --steps 600 --out "$LOG"
    first=1
    for envs in ${WALK_ENVS:-4096 16384 32768}; do
      epochs=4; [[ $first == 1 && "${ONE_EPOCH:-1}" != 0 ]] && epochs="4 1"
      for e in $epochs; do
        capped 120 "$PY" -m benchmarks.train --impl "$IMPL" --preset walk --num-envs "$envs" \
            --minibatch-size "$envs" --num-epochs "$e" --steps 2 --warmup 1 --out "$LOG"
      done
      first=0
    done
    [[ "${PAPER:-1}" != 0 ]] && capped 150 "$PY" -m benchmarks.train --impl "$IMPL" --preset paper \
        --steps 1 --warmup 0 --out "$LOG"
    ;;
  *) echo "PART must be env or train, got $PART" >&2; exit 2 ;;
esac
echo "$TAG: done in $((SECONDS - START)) s; results in $LOG" >&2
