#!/usr/bin/env bash
# Poll a detached job (scripts/gpu_job.sh) for up to WAIT seconds, packing its results dir into
# $OUT every SLICE seconds, not only at the end: a call cut off by the lease's time still returns
# the stages finished before it (the parts are written aside, then moved into $OUT).
#   bash scripts/lease_poll.sh JOB ROOT ARCHIVE [EXCLUDE_GLOB ...]
# Copies the job's log to ROOT/job.log; prints ROOT/stages.jsonl's last line after each slice
# and the log's tail at the end. Exit status: gpu_job.sh wait's (0 finished, 3 still running).
set -u
job=${1:?job name}; root=${2:?results dir}; archive=${3:?archive name}; shift 3
WAIT=${WAIT:-520}; SLICE=${SLICE:-60}; TAIL_LINES=${TAIL_LINES:-25}
log=${GR2JAX_JOBS:-/tmp/gr2jax_jobs}/$job/log
pack() {
  mkdir -p "$root" && cp "$log" "$root/job.log" 2>/dev/null
  [ -n "${OUT:-}" ] || return 0
  rm -rf "/tmp/${job}_pack" && mkdir -p "/tmp/${job}_pack"
  OUT="/tmp/${job}_pack" bash scripts/lease_pack.sh "$root" "$archive" "$@" >/dev/null
  rm -f "$OUT/$archive".tgz.part-* && mv "/tmp/${job}_pack"/* "$OUT"/
}
t0=$SECONDS; rc=3
while (( rc == 3 && SECONDS - t0 < WAIT )); do
  left=$(( WAIT - (SECONDS - t0) )); (( left > SLICE )) && left=$SLICE
  TAIL=0 bash scripts/gpu_job.sh wait "$job" "$left" >/dev/null; rc=$?
  pack "$@"; echo "[$(( SECONDS - t0 )) s] $(tail -1 "$root/stages.jsonl" 2>/dev/null)"
done
tr '\r' '\n' < "$log" | grep -v '^[[:space:]]*$' | tail -n "$TAIL_LINES"
ls -la "${OUT:-/nonexistent}" 2>/dev/null | tail -3
exit $rc
