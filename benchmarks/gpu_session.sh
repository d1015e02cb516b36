#!/usr/bin/env bash
# One lent-GPU call that re-measures the GPU figures; results land in $OUT (copied to
# benchmarks/results/ by hand, with the device named). Run from the repo root on the device:
#   bash benchmarks/gpu_session.sh
set -u
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/device.txt"
step() { local name=$1 limit=$2; shift 2; echo "== $name"; local t0=$SECONDS
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1; echo "rc=$? ($((SECONDS - t0)) s)"; tail -4 "$OUT/$name.log"; }
step sim 200 python3 -m gr2jax.sim.bench --worlds 1024 4096 --steps 10 --out "$OUT/sim_gpu.json"
step tokenizer 70 python3 benchmarks/bench_tokenizer.py preset=default batch=1024 out="$OUT/tokenizer_gpu.json"
step eval_expert ${EVAL_LIMIT:-240} python3 experiments/eval_sim.py policy=expert n=1000 variant=D out="$OUT/eval_expert"
step experts ${EXPERT_LIMIT:-200} python3 -m gr2jax.sim.expert_report n=${EXPERT_N:-25} variants=A,B,C,D out="$OUT/experts_gpu.json"
