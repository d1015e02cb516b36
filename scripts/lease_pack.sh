#!/usr/bin/env bash
# Pack a results dir into $OUT as one tar split in parts of 15 MiB (a device returns at most 8
# files of <= 16 MiB). Unpack here with: cat DIR/NAME.tgz.part-* | tar xzf - -C DEST
#   bash scripts/lease_pack.sh RESULTS_DIR NAME [EXCLUDE_GLOB ...]
set -eu
src=${1:?results dir}; name=${2:?archive name}; shift 2
ex=(--exclude='*.partial' --exclude='data' --exclude='video_large' --exclude='demos_large')
for g in "$@"; do ex+=(--exclude="$g"); done
tar czf - "${ex[@]}" -C "$src" . | split -b 15M -d - "${OUT:?OUT unset}/$name.tgz.part-"
ls -la "$OUT"
