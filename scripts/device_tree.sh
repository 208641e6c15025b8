#!/usr/bin/env bash
# Every device call carries the whole tracked tree (52 MB on 2026-12-25, most of it committed results),
# so the install bundle took 16 calls. `trim` removes from the working tree the committed files under
# results/ and benchmarks/results/ that a GPU command does not read (all but the KEEP folders), so that
# `scripts/device_bundle.sh` then packs the bundle into 4 calls; `restore` checks them out again. Only
# files identical to HEAD are removed (git holds every byte of them): a change to any of them is refused,
# and untracked files stay.
#   scripts/device_tree.sh trim [KEEP ...]   (default KEEP: results/study/weakness results/study/control)
#   scripts/device_tree.sh restore
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
list="$(git rev-parse --git-dir)/device_trim"
case ${1:-} in
  trim)
    shift
    [ -e "$list" ] && { echo "already trimmed ($list): run '$0 restore' first"; exit 1; }
    keep=("$@"); ((${#keep[@]})) || keep=(results/study/weakness results/study/control)
    pattern=$(printf '%s\n' "${keep[@]%/}" | sed 's/[.[\*^$]/\\&/g; s|^|^|; s|$|/|')
    files=$(git ls-files results benchmarks/results | grep -v -f <(printf '%s\n' "$pattern") || true)
    [ -n "$files" ] || { echo "nothing to trim"; exit 0; }
    changed=$(printf '%s\n' "$files" | tr '\n' '\0' | xargs -0 git diff --name-only HEAD -- | head -5)
    [ -z "$changed" ] || { echo "refused: uncommitted changes under results/ (commit them first):"; \
      echo "$changed"; exit 1; }
    printf '%s\n' "$files" > "$list"
    printf '%s\n' "$files" | tr '\n' '\0' | xargs -0 rm -f
    tree=$( { git ls-files -z; git ls-files -z --others --exclude-standard; } \
      | { du -cb --files0-from=- 2>/dev/null || true; } | tail -1 | cut -f1)
    echo "removed $(wc -l < "$list") committed files; the tree a call carries is now $tree bytes"
    ;;
  restore)
    [ -e "$list" ] || { echo "nothing to restore"; exit 0; }
    # A file a later commit removed stays removed.
    { grep -Fxf <(git ls-tree -r --name-only HEAD -- results benchmarks/results) "$list" || true; } \
      | tr '\n' '\0' | xargs -0 -r git checkout HEAD --
    rm -f "$list"
    echo "restored"
    ;;
  *) echo "usage: $0 trim [KEEP ...] | restore"; exit 2 ;;
esac
