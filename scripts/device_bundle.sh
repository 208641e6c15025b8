#!/usr/bin/env bash
# Split the GPU machine's install bundle so that every call fits its 64 MiB, however large the tracked tree.
# ../shared/tools/device-bundle.sh downloads the wheels and packs warp-lang into ~/.cache/mjx_gait_device; it
# puts warp's first part beside the wheels and gives up once the wheels and the tree leave no room for it
# (a 9.8 MB tree did). This script reads the same cache and, when that happens, gives the wheels a call of
# their own and warp-lang the calls after it. It prints the calls to make.
#   PYTHON=.venv/bin/python scripts/device_bundle.sh
# BUNDLE_DIR (default: the checkout) receives .whl/ and .dw/; SHARED_BUNDLE and CALL_LIMIT (bytes a call
# carries) are there for the tests.
set -euo pipefail
top=$(git rev-parse --show-toplevel); cd "$top"
cache=${MJX_GAIT_DEVICE_CACHE:-$HOME/.cache/mjx_gait_device}
PYTHON=${PYTHON:-python3} "${SHARED_BUNDLE:-../shared/tools/device-bundle.sh}" && exit 0 || true
tree=$(git ls-files -z | du -cb --files0-from=- 2>/dev/null | tail -1 | cut -f1)
cd "${BUNDLE_DIR:-$top}"
wv=$(${PYTHON:-python3} -c "import importlib.metadata as m; print(m.version('warp-lang'))" 2>/dev/null || echo 1.18.0)
warp=$cache/warp-$wv.tar.xz
[ -f "$warp" ] && ls "$cache"/whl/*.whl >/dev/null || { echo "no bundle cache in $cache"; exit 1; }
rm -rf .whl .dw; mkdir -p .whl; cp "$cache"/whl/*.whl .whl/
limit=${CALL_LIMIT:-$((64 * 1024 * 1024))}
room=$((limit - tree - 2 * 1024 * 1024))  # the tree travels with every call; 2 MiB to spare
wheels=$(du -cb .whl/*.whl | tail -1 | cut -f1)
((wheels <= room)) || { echo "the wheels ($wheels bytes) and the tree ($tree bytes) exceed one call"; exit 1; }
total=$(stat -c %s "$warp"); off=0; i=1
while [ "$off" -lt "$total" ]; do
  mkdir -p ".dw/p$i"
  dd if="$warp" of=".dw/p$i/part" bs=1M iflag=skip_bytes,count_bytes skip="$off" count="$room" status=none
  off=$((off + room)); i=$((i + 1))
done
n=$((i - 1))
for ((k = 1; k <= n; k++)); do cat ".dw/p$k/part"; done | cmp -s - "$warp" || { echo "the parts do not add up to $warp"; exit 1; }
echo "wheels $(du -sh .whl | cut -f1) alone; warp-lang $wv in $n parts; working tree $tree bytes; $((n + 1)) calls:"
echo "Call 1, carry [\".whl\"]:"
echo '  set -e; python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl; mkdir -p /tmp/wp'
for ((k = 1; k < n; k++)); do echo "Call $((k + 1)), carry [\".dw/p$k\"]:"; echo "  cp .dw/p$k/part /tmp/wp/$k"; done
echo "Call $((n + 1)), carry [\".dw/p$n\"], then yours:"
echo "  cp .dw/p$n/part /tmp/wp/$n && cat \$(ls /tmp/wp/* | sort -t/ -k4 -n) | xz -d | tar xf - -C /tmp/site || exit 1; export PYTHONPATH=/tmp/site:\$PWD PYTHONUNBUFFERED=1; YOUR COMMAND"
