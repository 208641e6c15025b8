#!/usr/bin/env bash
# A sweep that outlives the GPU machine's 10-minute commands: `start` launches it once under setsid (it
# compiles once per machine); each `follow` call waits up to SECONDS while it runs, then packs every
# variant's run config, progress.csv and kept compact checkpoints (the latest and the sweep's --keep-every
# milestones) into $OUT/<variant>.tgz (a file each, as the machine returns at most 8 files), plus the logs.
#   scripts/device_sweep.sh start VARIANTS_JSON MAX_MINUTES [NAME] [extra sweep-run args, e.g. --only anyadapt]
#   scripts/device_sweep.sh follow SECONDS
#   scripts/device_sweep.sh evaluate [SECONDS]   (after the sweep: $OUT/eval_<variant>.tgz, 32 envs each)
# A batched variant (`train --alphas ... --seeds N`) packs all its member runs into its one .tgz.
# ROOT (default /tmp/sweep) holds the run directories; a ROOT/<variant> that exists is resumed.
# Compiled programs (JAX's persistent cache, Warp's kernel cache) live in CACHE and come back as
# $OUT/cache_jax.tgz and $OUT/cache_warp.tgz where each fits a returned file; `start` unpacks those found
# in DEVCACHE (default .devcache/: carry it), so a later machine of the same GPU kind skips what compiled
# here. The path is fixed: JAX's cache key holds the cache folder's path.
set -u
ROOT=${ROOT:-/tmp/sweep}
OUT=${OUT:-/tmp/out}
CACHE=${CACHE:-/tmp/devcache}
EVAL=${EVAL:-/tmp/eval}
DEVCACHE=${DEVCACHE:-.devcache}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$CACHE/jax}
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$CACHE/warp}
cache_dir() { [ "$1" = jax ] && echo "$JAX_COMPILATION_CACHE_DIR" || echo "$WARP_CACHE_PATH"; }
cmd=$1; shift
running() { pgrep -f "benchmarks.sweep run" >/dev/null; }

# The runs of a variant, relative to ROOT: the variant itself, or, for a batched one (`train --alphas`,
# `--seeds`), every member run in it (<stage>_<alpha>_seed<s>).
runs_of() {
  local variant=${1%/} name member
  name=$(basename "$variant")
  if [ -f "$variant/run_config.json" ]; then echo "$name"; return; fi
  for member in "$variant"/*/; do
    [ -f "$member/run_config.json" ] && echo "$name/$(basename "$member")"
  done
}

snapshot() {
  mkdir -p "$OUT"
  for variant in "$ROOT"/*/; do
    name=$(basename "$variant")
    runs=$(runs_of "$variant")
    [ -n "$runs" ] || continue
    for attempt in 1 2 3; do
      files=()
      for run in $runs; do
        # Every kept step: the latest and the --keep-every milestones (about 0.3 MB each, packed).
        steps=$(ls "$ROOT/$run/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n)
        files+=("$run/run_config.json")
        [ -f "$ROOT/$run/progress.csv" ] && files+=("$run/progress.csv")
        for step in $steps; do files+=("$run/checkpoints/$step"); done
      done
      tar czf "$OUT/$name.tgz" -C "$ROOT" "${files[@]}" 2>/dev/null && break
      sleep 3  # a save was renaming or removing a step folder
    done
  done
  for kind in jax warp; do
    dir=$(cache_dir $kind); [ -d "$dir" ] || continue
    tar czf "$OUT/cache_$kind.tgz" -C "$dir" . 2>/dev/null
    # 15 MiB: under the 16 MiB a returned file may have.
    [ "$(stat -c %s "$OUT/cache_$kind.tgz")" -le $((15 * 1024 * 1024)) ] || {
      echo "cache_$kind.tgz: $(du -h "$OUT/cache_$kind.tgz" | cut -f1), too large to return"; rm -f "$OUT/cache_$kind.tgz"; }
  done
  nvidia-smi --query-gpu=name,utilization.gpu,memory.used,memory.total --format=csv >> "$ROOT/gpu.log" 2>&1
  tar czf "$OUT/logs.tgz" -C "$ROOT" $(cd "$ROOT" && ls *.log *.json *.txt 2>/dev/null)
}

case $cmd in
  start)
    variants=$1; minutes=$2; name=${3:-sweep}; shift 3 || shift $#
    mkdir -p "$ROOT" "$JAX_COMPILATION_CACHE_DIR" "$WARP_CACHE_PATH"
    for kind in jax warp; do
      tgz=$DEVCACHE/cache_$kind.tgz; dir=$(cache_dir $kind)
      [ -f "$tgz" ] && tar xzf "$tgz" -C "$dir" && echo "cache: $tgz -> $dir ($(du -sh "$dir" | cut -f1))"
    done
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$ROOT/device.txt" 2>&1
    setsid nohup python3 -m benchmarks.sweep run --name "$name" --variants "$variants" --root "$ROOT" \
      --max-minutes "$minutes" --concurrent "$@" > "$ROOT/sweep.log" 2>&1 < /dev/null &
    sleep 5
    cat "$ROOT/sweep.log"
    ;;
  follow)
    seconds=$1
    end=$((SECONDS + seconds))
    while [ $SECONDS -lt $end ] && running; do
      sleep 20
      nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader >> "$ROOT/gpu.log" 2>&1
    done
    running && echo "sweep still running" || { echo "sweep ended:"; tail -5 "$ROOT/sweep.log"; }
    snapshot
    for log in "$ROOT"/*.log; do echo "== $log"; grep -v -i warning "$log" | tail -4; done
    for run in "$ROOT"/*/ "$ROOT"/*/*/; do
      [ -f "$run/progress.csv" ] && python3 - "$run/progress.csv" <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
r = rows[-1]
import os; print(os.path.basename(os.path.dirname(os.path.normpath(sys.argv[1]))), "iter", r["iteration"], "steps", r["env_steps"], "ep_len", r["episode/length"],
      "reward", r["rollout/reward"], "ev", r["value/explained_variance"], "knee_stop", r.get("env/knee_stop"),
      "mirror", r.get("loss/mirror/human"), "steps/s", r["steps_per_s"])
EOF
    done
    ls -la "$OUT"
    ;;
  evaluate)
    # Issue 12's evaluation of each run's latest checkpoint (deterministic, 32 envs, SECONDS of walking,
    # default 20): a policy can lengthen its episodes and still walk worse without the lag rule.
    seconds=${1:-20}
    running && { echo "the sweep is still running: evaluate once it has ended"; exit 1; }
    mkdir -p "$OUT" "$EVAL"
    for run in "$ROOT"/*/; do
      name=$(basename "$run")
      if ls "$run/checkpoints" 2>/dev/null | grep -qE '^[0-9]+$'; then
        what=(--checkpoint "$run")
      else
        # A batched variant: `evaluate --study` over its members, each condition they were trained at (every
        # seed on the same envs; table1_seeds.md gives the means and 95 % intervals).
        [ -n "$(runs_of "$run")" ] || continue
        what=(--study "$run" --condition trained)
      fi
      ${PYTHON:-python3} -m mjx_gait.evaluate "${what[@]}" --n-envs "${N_ENVS:-32}" --seconds "$seconds" \
        --output-dir "$EVAL/$name" --overwrite > "$EVAL/$name.log" 2>&1 \
        || { echo "$name: evaluation failed"; tail -5 "$EVAL/$name.log"; continue; }
      tar czf "$OUT/eval_$name.tgz" -C "$EVAL" "$name"
      echo "$name: $(grep -m1 "| ours" "$EVAL/$name/table1.md")"
    done
    ls -la "$OUT"
    ;;
  *) echo "usage: $0 start VARIANTS MAX_MINUTES [NAME] | follow SECONDS | evaluate [SECONDS]"; exit 2 ;;
esac
