# Sourced by the GPU benchmark scripts (gpu_run.sh, gpu_profile.sh): the environment they share and `capped`,
# which runs one part under what is left of the script's time budget. Set TOTAL_DEFAULT before sourcing.
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
OUT="${OUT:-benchmarks/results}"
mkdir -p "$OUT"
LOG="$OUT/bench.jsonl"
PY="${PYTHON:-python}"
IMPL="${IMPL:-jax}"
TOTAL="${BENCH_SECONDS:-${TOTAL_DEFAULT:-460}}"
if [[ "${TRITON_GEMM:-0}" != 0 ]]; then
    export XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }--xla_gpu_triton_gemm_any=true"
fi
START=$SECONDS
TAG="$(basename "$0" .sh)"

left() { echo $((TOTAL - (SECONDS - START))); }

# Runs "$@" with a wall-clock cap of min($1, what is left) seconds; logs its duration.
capped() {
    local want=$1
    shift
    local cap
    cap=$(left)
    ((want < cap)) && cap=$want
    if ((cap < 20)); then
        echo "$TAG: no time left for: $*" >&2
        return 0
    fi
    echo "$TAG: [$(left) s left] running (cap ${cap} s): $*" >&2
    local t0=$SECONDS
    timeout --signal=INT --kill-after=10 "$cap" "$@"
    echo "$TAG: exit $? after $((SECONDS - t0)) s" >&2
}

"$PY" -c 'import jax; print("devices", jax.devices(), "jax", jax.__version__)' >&2
