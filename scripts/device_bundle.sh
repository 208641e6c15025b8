#!/usr/bin/env bash
# Split the GPU machine's install bundle so that every call fits its 64 MiB, however large the tracked tree.
# ../shared/tools/device-bundle.sh downloads the wheels and packs warp-lang into ~/.cache/mjx_gait_device; it
# puts warp's first part beside the wheels and gives up once the wheels and the tree leave no room for it
# (a 9.8 MB tree did). This script reads the same cache and, when that happens, gives the wheels calls of
# their own (as many as they need once the tree grows: an 11.7 MB tree left 53.3 MB of a call's 64 MiB for
# 54.2 MB of wheels; a wheel larger than what a call leaves is cut into parts, as mujoco's 26.7 MB would be
# beside a tree over 38 MB) and warp-lang the calls after them. It prints the calls to make.
#   PYTHON=.venv/bin/python scripts/device_bundle.sh
# BUNDLE_DIR (default: the checkout) receives .whl/ and .dw/; SHARED_BUNDLE and CALL_LIMIT (bytes a call
# carries) are there for the tests.
set -euo pipefail
top=$(git rev-parse --show-toplevel); cd "$top"
cache=${MJX_GAIT_DEVICE_CACHE:-$HOME/.cache/mjx_gait_device}
PYTHON=${PYTHON:-python3} "${SHARED_BUNDLE:-../shared/tools/device-bundle.sh}" && exit 0 || true
# What a call carries: tracked files that exist (`scripts/device_tree.sh trim` removes some) and untracked
# ones git does not ignore.
tree=$( { git ls-files -z; git ls-files -z --others --exclude-standard; } \
  | { du -cb --files0-from=- 2>/dev/null || true; } | tail -1 | cut -f1)
cd "${BUNDLE_DIR:-$top}"
wv=$(${PYTHON:-python3} -c "import importlib.metadata as m; print(m.version('warp-lang'))" 2>/dev/null || echo 1.18.0)
warp=$cache/warp-$wv.tar.xz
[ -f "$warp" ] && ls "$cache"/whl/*.whl >/dev/null || { echo "no bundle cache in $cache"; exit 1; }
limit=${CALL_LIMIT:-$((64 * 1024 * 1024))}
# The tree travels with every call. 5 MiB to spare: the device tool counts some overhead past the files'
# bytes (2026-12-24: a 16.1 MB part beside a 48.9 MB tree, 2 MiB under 64 MiB, was refused).
room=$((limit - tree - 5 * 1024 * 1024))
((room > 0)) || {  # refused before an earlier split is touched
  echo "the tree ($tree bytes) leaves no room in a call of $limit bytes"; exit 1; }
rm -rf .whl .dw
# The wheels in groups that each fit a call (first fit, largest first): .whl/g1, .whl/g2, ...; a wheel
# larger than a call is cut into parts of its own (.whl/b<j>p<k>), put together again before the install.
used=(); big=()
for f in $(ls -S "$cache"/whl/*.whl); do
  size=$(stat -c %s "$f"); g=0
  if ((size > room)); then big+=("$f"); continue; fi
  while ((g < ${#used[@]})) && ((used[g] + size > room)); do g=$((g + 1)); done
  ((g < ${#used[@]})) && used[g]=$((used[g] + size)) || used+=("$size")
  mkdir -p ".whl/g$((g + 1))"; cp "$f" ".whl/g$((g + 1))/"
done
calls=(); joins=""
for ((j = 1; j <= ${#big[@]}; j++)); do
  f=${big[j - 1]}; size=$(stat -c %s "$f"); off=0; k=1; pieces=""
  while [ "$off" -lt "$size" ]; do
    mkdir -p ".whl/b${j}p$k"
    dd if="$f" of=".whl/b${j}p$k/part" bs=1M iflag=skip_bytes,count_bytes skip="$off" count="$room" status=none
    calls+=(".whl/b${j}p$k|cp .whl/b${j}p$k/part /tmp/wb/$j.$k"); pieces+=" /tmp/wb/$j.$k"
    off=$((off + room)); k=$((k + 1))
  done
  for ((q = 1; q < k; q++)); do cat ".whl/b${j}p$q/part"; done | cmp -s - "$f" || {
    echo "the parts do not add up to $f"; exit 1; }
  joins+="cat$pieces > /tmp/whl/$(basename "$f") && "
done
for ((g = 1; g <= ${#used[@]}; g++)); do calls+=(".whl/g$g|cp .whl/g$g/*.whl /tmp/whl/"); done
nw=${#calls[@]}
total=$(stat -c %s "$warp"); off=0; i=1
while [ "$off" -lt "$total" ]; do
  mkdir -p ".dw/p$i"
  dd if="$warp" of=".dw/p$i/part" bs=1M iflag=skip_bytes,count_bytes skip="$off" count="$room" status=none
  off=$((off + room)); i=$((i + 1))
done
n=$((i - 1))
for ((k = 1; k <= n; k++)); do cat ".dw/p$k/part"; done | cmp -s - "$warp" || { echo "the parts do not add up to $warp"; exit 1; }
echo "wheels $(du -sh .whl | cut -f1) in ${#used[@]} group(s) and ${#big[@]} cut into parts; warp-lang $wv in $n parts; working tree $tree bytes; $((nw + n)) calls:"
for ((k = 1; k <= nw; k++)); do
  entry=${calls[k - 1]}
  echo "Call $k, carry [\"${entry%%|*}\"]:"
  install=""; ((k == nw)) && install=" && ${joins}python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /tmp/whl/*.whl"
  echo "  set -e; mkdir -p /tmp/whl /tmp/wp /tmp/wb && ${entry#*|}$install"
done
for ((k = 1; k < n; k++)); do echo "Call $((nw + k)), carry [\".dw/p$k\"]:"; echo "  cp .dw/p$k/part /tmp/wp/$k"; done
echo "Call $((nw + n)), carry [\".dw/p$n\"], then yours:"
echo "  cp .dw/p$n/part /tmp/wp/$n && cat \$(ls /tmp/wp/* | sort -t/ -k4 -n) | xz -d | tar xf - -C /tmp/site || exit 1; export PYTHONPATH=/tmp/site:\$PWD PYTHONUNBUFFERED=1; YOUR COMMAND"
