#!/usr/bin/env bash
# One lent-GPU call (< 10 min) that runs the named measurement steps; results land in $OUT as
# one results.tgz (the device returns only a few files) plus the logs' tails on stdout. Copy
# them to benchmarks/results/ with the device named. From the repo root on the device:
#   bash benchmarks/gpu_session.sh sim experts_B tokenizer eval_gr2_S ...
# Steps: sim (1024 + 4096 worlds), sim4096, eval_expert (n=1000, D), experts_<V> (100 starts
# per task, variant V), tokenizer (encode/decode frames/s), eval_gr2_<preset> (eval wall-clock),
# model (S and B tokens/s, MFU, memory, latency; MODEL_CONFIGS=preset:remat:mode:batch[:mask[:schedule[:unroll]]],..
# with unroll 0 = the auto default; LATENCY_SCHEDULES=loop,batched),
# data (make_data large with DEMOS/CHAINS/VIDEO counts), bench_data (demonstrations/s: DEMOS
# singles per variant, CHAINS, REPEAT runs), tokenizer_train
# (the default tokenizer on that video corpus, TOK_STEPS or TOK_SECONDS, TOK_FRAMES per view,
# TOK_EXTRA="model.downsample=8 model.channel_mult=[1,2,2,4] ..." more overrides (that pair: f8), TOK_RUN its run dir under /tmp/results; then its report),
# tokenizer_par (TOK_RUNS="name:overrides;..." trained side by side, same settings), attention_check
# (cuDNN vs XLA attention, incl. the StepCausal pattern), scaling (bench_scaling.py on every
# visible GPU: the data-parallel steps, loss agreement and the split evaluation), profile (kernel
# time per kind and XLA's memory analysis of a training step; PROFILE_CONFIGS="preset:remat:batch
# ..."), model_flags (MODEL_FLAG_CONFIGS under each XLA_FLAGS set of MODEL_FLAG_SETS, ";"
# separated). DEADLINE (s) bounds
# the whole call. WALLS=true: sim4096, eval_expert and experts_* with EnvConfig.wall_contacts.
# More knobs (defaults in the case below): EXPERT_N starts per task; EVAL_STEPS, POLICY_BATCH,
# EVAL_EXEC (e.g. stride:5) for eval_gr2_*; WHAT, DEMOS, CHAINS, VIDEO, VIDEO_STEPS for data;
# SCALING_PRESETS; MODEL_LATENCY=0 skips the latency; MODEL_LIMIT, DATA_LIMIT,
# TOK_LIMIT, EVAL_LIMIT, EXPERT_LIMIT, SCALING_LIMIT, BENCH_DATA_LIMIT cap a step (s); TAIL: log lines shown
set -u
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
export GR2JAX_COMPILATION_CACHE=${GR2JAX_COMPILATION_CACHE:-0}  # compile times comparable to earlier calls
OUT=${OUT:-/tmp/out}; R=/tmp/results; mkdir -p "$OUT" $R
DEADLINE=${DEADLINE:-560}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $R/device.txt
pack() { tar czf "$OUT/results.tgz" --exclude='step_*' -C $R .; }  # checkpoints: too big to return
step() { local name=$1 limit=$2; shift 2; local left=$((DEADLINE - SECONDS))
  (( limit > left )) && limit=$left; (( limit < 20 )) && { echo "== $name skipped (no time)"; return; }
  echo "== $name (limit $limit s)"; local t0=$SECONDS
  timeout "$limit" "$@" > "$R/$name.log" 2>&1; echo "== $name rc=$? ($((SECONDS - t0)) s)"
  tr '\r' '\n' < "$R/$name.log" | grep -v "import warp\|import mujoco_warp\|it/s" | tail -${TAIL:-4}
  [ -n "${IN_PARALLEL:-}" ] || pack; }
tokenizer_train() {  # run dir name, extra overrides (word-split, unglobbed: [1,2,4] stays)
  set -f; step $1_train ${TOK_LIMIT:-240} python3 experiments/train_tokenizer.py \
      data=/tmp/data/video_large run_dir=$R/$1 steps=${TOK_STEPS:-4000} batch_size=64 \
      max_frames=${TOK_FRAMES:-60000} \
      checkpoint_every=100000 keep_checkpoints=1 max_seconds=${TOK_SECONDS:-150} report_on_pause=1 \
      $2; set +f; }
for s in "$@"; do case $s in
  sim) step sim 200 python3 benchmarks/bench_sim.py --worlds 1024 4096 --steps 10 --out $R/sim_gpu.json ;;
  sim4096) step sim4096 150 python3 benchmarks/bench_sim.py --worlds 4096 --steps 10 \
      $([ "${WALLS:-false}" = true ] && echo --wall-contacts) --out $R/sim_gpu_4096.json ;;
  eval_expert) step eval_expert 240 python3 experiments/eval_sim.py policy=expert n=1000 variant=D \
      progress=false wall_contacts=${WALLS:-false} out=$R/eval_expert ;;
  experts_*) step $s ${EXPERT_LIMIT:-260} python3 benchmarks/expert_report.py n=${EXPERT_N:-100} variants=${s#experts_} \
      wall_contacts=${WALLS:-false} out=$R/experts_gpu_${s#experts_}.json ;;
  tokenizer) step tokenizer 90 python3 benchmarks/bench_tokenizer.py preset=default batch=1024 out=$R/tokenizer_gpu.json ;;
  eval_gr2_*) step $s ${EVAL_LIMIT:-300} python3 benchmarks/bench_eval_gr2.py preset=${s#eval_gr2_} n=1000 \
      steps=${EVAL_STEPS:-0} policy_batch=${POLICY_BATCH:-256} exec=${EVAL_EXEC:-first} \
      out=$R/$s${EVAL_EXEC:+_${EVAL_EXEC/:/}}.json ;;
  data) step data ${DATA_LIMIT:-240} python3 experiments/make_data.py preset=large out=/tmp/data progress=false \
      what=${WHAT:-demos,video} demos.singles_per_variant=${DEMOS:-100} \
      demos.chains_per_variant=${CHAINS:-25} video.rollouts=${VIDEO:-1024} video.steps=${VIDEO_STEPS:-240} ;;
  tokenizer_train) tokenizer_train ${TOK_RUN:-tokenizer_run} "${TOK_EXTRA:-}" ;;
  tokenizer_par) IFS=';' read -ra runs <<< "${TOK_RUNS:-tokenizer_run:}"
      # Several tokenizers at once on one GPU (each alone leaves it mostly idle); each run gets
      # a share of its memory. TOK_RUNS="name:overrides;name:overrides".
      for r in "${runs[@]}"; do IN_PARALLEL=1 XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c \
        "print(round(0.9 / ${#runs[@]}, 2))") tokenizer_train "${r%%:*}" "${r#*:}" & done
      wait; pack ;;
  bench_data) step bench_data ${BENCH_DATA_LIMIT:-240} python3 benchmarks/bench_data.py \
      singles=${DEMOS:-100} chains=${CHAINS:-0} repeat=${REPEAT:-1} out=$R/data_gpu.json ;;
  attention_check) step attention_check 120 python3 benchmarks/check_gpu_attention.py $R/attention_check_gpu.json ;;
  scaling) step scaling ${SCALING_LIMIT:-300} python3 benchmarks/bench_scaling.py \
      presets=${SCALING_PRESETS:-S,B} eval=1 out=$R/scaling_gpu.json ;;
  model) step model ${MODEL_LIMIT:-300} python3 benchmarks/bench_model.py \
      configs=${MODEL_CONFIGS:-S:none:pretrain:16,B:none:pretrain:16,B:none:pretrain:32,B:dots:pretrain:64,B:full:pretrain:64} \
      latency=${MODEL_LATENCY:-1} latency_schedules=${LATENCY_SCHEDULES:-loop} out=$R/model_gpu.json ;;
  model_flags) i=0; IFS=';' read -ra sets <<< "${MODEL_FLAG_SETS:---xla_gpu_enable_command_buffer=}"
      for f in "${sets[@]}"; do i=$((i + 1))
        XLA_FLAGS="$f" step model_flags_$i 200 python3 benchmarks/bench_model.py latency=0 \
          configs=${MODEL_FLAG_CONFIGS:-B:dots:pretrain:64} out=$R/model_gpu_flags_$i.json; done ;;
  profile) for c in ${PROFILE_CONFIGS:-B:none:16}; do IFS=: read -r p rm b <<< "$c"
      step profile_${p}_${rm}_$b 120 python3 benchmarks/profile_model.py preset=$p remat=$rm batch=$b \
        out=$R/profile_gpu_${p}_${rm}_b$b.json; done ;;
  *) echo "unknown step $s" ;;
esac; done
