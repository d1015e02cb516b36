#!/usr/bin/env bash
# One GPU job: the video corpus, then candidate default-preset tokenizers trained side by side
# (a 64x64 tokenizer alone leaves an H100 mostly idle), each with its report. Idempotent: a
# finalized corpus is skipped and a tokenizer run resumes from its last checkpoint.
#   bash scripts/gpu_job.sh start tok bash scripts/lease_tokenizer.sh
# TOK_RUNS="name:overrides;..." picks the candidates; R the results dir.
set -u
R=${R:-/tmp/lease_tok}; mkdir -p "$R"
export PYTHONUNBUFFERED=1 TQDM_MININTERVAL=${TQDM_MININTERVAL:-20}
TOK_RUNS=${TOK_RUNS:-"w122:model.channel_mult=[1,2,2];w112:model.channel_mult=[1,1,2]"}
t0=$SECONDS
echo "== $(date -u +%FT%TZ) corpus"
python3 experiments/make_data.py preset=large out="$R/data" what=video progress=false \
  video.rollouts=${VIDEO:-2048} video.steps=${VIDEO_STEPS:-120} ${DATA_EXTRA:-} || exit $?
echo "{\"stage\": \"corpus\", \"seconds\": $((SECONDS - t0))}" >> "$R/stages.jsonl"
IFS=';' read -ra runs <<< "$TOK_RUNS"
frac=$(python3 -c "print(round(0.9 / ${#runs[@]}, 2))")
t1=$SECONDS
set -f
for r in "${runs[@]}"; do
  name=${r%%:*}; extra=${r#*:}
  XLA_PYTHON_CLIENT_MEM_FRACTION=$frac python3 experiments/train_tokenizer.py preset=default \
    data="$R/data/video_large" run_dir="$R/$name" checkpoint_every=1000 keep_checkpoints=1 \
    $extra > "$R/$name.log" 2>&1 &
done
set +f
wait
echo "{\"stage\": \"tokenizers\", \"seconds\": $((SECONDS - t1))}" >> "$R/stages.jsonl"
for r in "${runs[@]}"; do name=${r%%:*}
  echo "== $name"; tr '\r' '\n' < "$R/$name.log" | grep -v '^[[:space:]]*$' | tail -n 4
  grep -h "psnr\|PSNR" "$R/$name/report.md" 2>/dev/null | head -8
done
# Export each candidate as it would ship (bf16 parameters, held-out PSNR float32 vs bf16).
for r in "${runs[@]}"; do name=${r%%:*}
  python3 experiments/export_tokenizer.py run="$R/$name" out="$R/ship_$name" max_drop_db=${MAX_DROP_DB:-0.1} \
    > "$R/export_$name.log" 2>&1; echo "export $name rc=$?"; tail -n 2 "$R/export_$name.log"
done
echo "{\"stage\": \"total\", \"seconds\": $SECONDS}" >> "$R/stages.jsonl"
# Optional: where demonstration generation spends its time (PROFILE_BATCHES="1024 4096").
for b in ${PROFILE_BATCHES:-}; do
  timeout ${PROFILE_LIMIT:-240} python3 benchmarks/profile_datagen.py batch=$b chunks=${PROFILE_CHUNKS:-5} \
    out="$R/profile_datagen_$b.json" > "$R/profile_$b.log" 2>&1; echo "profile $b rc=$?"; tail -n 3 "$R/profile_$b.log"
done
