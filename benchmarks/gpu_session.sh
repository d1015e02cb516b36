#!/usr/bin/env bash
# One lent-GPU call (< 10 min) that re-measures the sim-side GPU figures; results land in $OUT
# (copied to benchmarks/results/ by hand, with the device named). From the repo root:
#   bash benchmarks/gpu_session.sh
# Knobs: EVAL_LIMIT, EXPERT_N, EXPERT_VARIANTS, DEADLINE (seconds for the whole call).
set -u
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
DEADLINE=${DEADLINE:-560}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/device.txt"
step() { local name=$1 limit=$2; shift 2; local left=$((DEADLINE - SECONDS))
  (( limit > left )) && limit=$left; (( limit < 20 )) && { echo "== $name skipped (no time)"; return; }
  echo "== $name (limit $limit s)"; local t0=$SECONDS
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1; echo "rc=$? ($((SECONDS - t0)) s)"; tail -4 "$OUT/$name.log"; }
step sim 150 python3 -m gr2jax.sim.bench --worlds 1024 4096 --steps 10 --out "$OUT/sim_gpu.json"
step eval_expert ${EVAL_LIMIT:-240} python3 experiments/eval_sim.py policy=expert n=1000 variant=D progress=false out="$OUT/eval_expert"
for v in ${EXPERT_VARIANTS:-D A B C}; do
  step experts_$v 200 python3 -m gr2jax.sim.expert_report n=${EXPERT_N:-100} variants=$v out="$OUT/experts_gpu_$v.json"
done
