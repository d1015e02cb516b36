#!/usr/bin/env bash
# Detach-and-poll for a GPU machine lent in calls of <= 10 minutes (docs/gpu.md).
#   bash scripts/gpu_job.sh start NAME CMD...   start CMD detached (setsid) unless NAME already
#                                               runs or has finished (a job that paused itself,
#                                               exit 75, starts again); returns at once
#   bash scripts/gpu_job.sh wait NAME SECONDS   poll until NAME finishes or SECONDS pass; prints
#                                               the log's tail; exit 0 = finished (its rc in
#                                               JOBS/NAME/rc), 3 = still running, 4 = unknown job
#   bash scripts/gpu_job.sh status NAME
# A job lives in $GR2JAX_JOBS/NAME (default /tmp/gr2jax_jobs): log, pid, rc, done. Each next call
# should come at once (the machine goes back soon after a call ends); on a fresh machine the
# job dir is gone and `start` runs the command again, so make its stages idempotent.
set -u
JOBS=${GR2JAX_JOBS:-/tmp/gr2jax_jobs}
verb=${1:?usage: gpu_job.sh start|wait|status NAME ...}; name=${2:?job name}; shift 2
dir=$JOBS/$name
running() { [ -f "$dir/pid" ] && kill -0 "$(cat "$dir/pid")" 2>/dev/null; }
tail_log() { [ -f "$dir/log" ] && tr '\r' '\n' < "$dir/log" | grep -v '^[[:space:]]*$' | tail -n "${TAIL:-30}"; }
case $verb in
  start)
    # Exit status 75: the job paused itself (max_seconds) and the same command resumes it.
    if [ -f "$dir/done" ] && [ "$(cat "$dir/rc")" != 75 ]; then
      echo "job $name finished earlier (rc $(cat "$dir/rc"))"; exit 0
    fi
    rm -f "$dir/done"
    if running; then echo "job $name is running (pid $(cat "$dir/pid"))"; exit 0; fi
    mkdir -p "$dir"; rm -f "$dir/rc"
    printf '%q ' "$@" > "$dir/cmd"
    setsid nohup bash -c 'cd "$1"; shift; "$@"; rc=$?; echo $rc > "'"$dir"'/rc"; touch "'"$dir"'/done"' \
      _ "$PWD" "$@" >> "$dir/log" 2>&1 < /dev/null &
    echo $! > "$dir/pid"; echo "job $name started (pid $!), log $dir/log" ;;
  wait)
    limit=${1:?seconds}; t0=$SECONDS
    [ -d "$dir" ] || { echo "no job $name in $JOBS (a fresh machine? start it again)"; exit 4; }
    while [ ! -f "$dir/done" ] && (( SECONDS - t0 < limit )); do
      running || { sleep 1; [ -f "$dir/done" ] || { echo "job $name died without an rc"; tail_log; exit 1; }; }
      sleep 5
    done
    tail_log
    if [ -f "$dir/done" ]; then echo "job $name finished (rc $(cat "$dir/rc"))"; exit 0; fi
    echo "job $name still running after ${limit} s"; exit 3 ;;
  status)
    if [ -f "$dir/done" ]; then echo "finished (rc $(cat "$dir/rc"))"
    elif running; then echo "running"; else echo "not started"; fi
    tail_log ;;
  *) echo "unknown verb $verb: expected start, wait or status"; exit 2 ;;
esac
