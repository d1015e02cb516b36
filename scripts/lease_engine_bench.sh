#!/usr/bin/env bash
# The rollout engine's GPU figures (issue 37), as the same command in every call (docs/gpu.md):
#   bash scripts/lease_engine_bench.sh            # carry: [".whl"]
# One detached job runs the stages in turn, each skipped once its done-file exists:
#   datagen  benchmarks/bench_datagen.py: 20,000 demonstrations + 4,096 video rollouts, codes
#            in the same pass, at 2,048 worlds (benchmarks/results/datagen_<card>.json)
#   eval_s5  the shipped policy, CALVIN's 1000 sequences on D, exec=stride:5, streamed
#   eval_1   the same with exec=first
#   eval_<setting>  (on request) eval_s5 in an evaluation setting (gr2jax/sim/settings.py), e.g.
#            eval_unseen_background ($ROOT/eval_<setting>)
#   expert_<setting>  (on request) the scripted experts' 1000 sequences there ($ROOT/expert_<setting>)
#   generalisation  (on request, last) issue 41's table from every eval_* / expert_* folder made
#            ($ROOT/generalisation_<card>/table.json, .md, chart.png)
#   datagen_4096  (on request) the datagen stage at 4,096 worlds (datagen_<card>_4096.json)
#   profile  (on request) benchmarks/profile_datagen.py, 2,048 worlds, the encoder on: per phase,
#            and the encoder's batchings timed against each other
#   video480 (on request) the video set alone, 2,048 rollouts of 480 steps instead of 240
#   datagen_c16  (on request) the datagen stage with 16 control steps per chunk instead of 32
#   tok_lean (on request) the default and the lean tokenizer (one residual block per resolution
#            in the encoder) trained side by side on one video corpus, each exported in bf16
#            with its held-out PSNR (scripts/lease_tokenizer.sh; $ROOT/tok);
#            LEAN_RUNS="lean:model.encoder_res_blocks=1" trains the lean one alone (faster)
#   datagen_lean (on request, after tok_lean) the datagen stage with the lean tokenizer's codes
#   datagen_base (on request) the datagen stage with the package in baseline_src/ (an untracked
#            copy of an earlier commit's gr2jax/: `git archive REV gr2jax | tar x -C baseline_src`),
#            the same card's baseline for a change
# The compilation cache is off: every stage's compile is a cold one, as on a fresh machine.
# Every call polls up to WAIT seconds (default 540) and packs $ROOT (JSON, Markdown, logs)
# into $OUT as engine_bench.tgz.part-*. Make the next call at once.
set -u
WAIT=${WAIT:-540}
ROOT=${ROOT:-/tmp/engine_bench}
STAGES=${STAGES:-datagen eval_s5 eval_1}
TOK=checkpoints/tokenizer_default
if [ "${1:-}" = job ]; then
  mkdir -p "$ROOT"
  export GR2JAX_COMPILATION_CACHE=off
  card=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1 | grep -o 'H[0-9]*' | tr 'H' 'h')
  eval_cmd() {
    python3 experiments/eval_sim.py policy=gr2 ckpt=checkpoints/gr2_calvin_abcd variant=D \
      n=1000 worlds=500 stream=true progress=false dtype=bfloat16 attention=cudnn "$@"
  }
  for stage in $STAGES; do
    [ -f "$ROOT/$stage.done" ] && continue
    echo "== $stage ($(date +%T))"
    t0=$SECONDS
    case $stage in
      datagen) python3 benchmarks/bench_datagen.py demos=20000 video=4096 batch=2048 \
                 tokenizer=$TOK out="$ROOT/datagen_${card:-gpu}.json" ;;
      datagen_4096) python3 benchmarks/bench_datagen.py demos=20000 video=4096 batch=4096 \
                 tokenizer=$TOK out="$ROOT/datagen_${card:-gpu}_4096.json" ;;
      video480) python3 benchmarks/bench_datagen.py demos=0 video=2048 video_steps=480 batch=2048 \
                 tokenizer=$TOK out="$ROOT/datagen_${card:-gpu}_video480.json" ;;
      datagen_c16) python3 benchmarks/bench_datagen.py demos=20000 video=4096 batch=2048 chunk=16 \
                 tokenizer=$TOK out="$ROOT/datagen_${card:-gpu}_chunk16.json" ;;
      datagen_base) PYTHONPATH=/tmp/site:$PWD/baseline_src python3 benchmarks/bench_datagen.py \
                 demos=20000 video=4096 batch=2048 tokenizer=$TOK \
                 out="$ROOT/datagen_${card:-gpu}_baseline.json" ;;
      tok_lean) R="$ROOT/tok" TOK_RUNS=${LEAN_RUNS:-"default:;lean:model.encoder_res_blocks=1"} \
                 bash scripts/lease_tokenizer.sh ;;
      datagen_lean) python3 benchmarks/bench_datagen.py demos=20000 video=4096 batch=2048 \
                 tokenizer="$ROOT/tok/ship_lean" out="$ROOT/datagen_${card:-gpu}_lean.json" ;;
      eval_s5) eval_cmd exec=stride:5 out="$ROOT/eval_stride5" ;;
      eval_1) eval_cmd exec=first out="$ROOT/eval_first" ;;
      eval_*) eval_cmd exec=stride:5 setting="${stage#eval_}" out="$ROOT/$stage" ;;
      expert_*) python3 experiments/eval_sim.py policy=expert variant=D n=1000 progress=false \
                 setting="${stage#expert_}" out="$ROOT/$stage" ;;
      generalisation) runs=""  # stride:5 rows only: eval_first ran another execution rule
                 for d in "$ROOT"/eval_* "$ROOT"/expert_*; do
                   [ -f "$d/results.json" ] && [ "${d##*/}" != eval_first ] && runs="$runs,$d"
                 done
                 python3 experiments/generalisation_table.py runs="${runs#,}" \
                   out="$ROOT/generalisation_${card:-gpu}" ;;
      profile) python3 benchmarks/profile_datagen.py batch=2048 chunks=6 tokenizer=$TOK \
                 out="$ROOT/profile_datagen_${card:-gpu}_2048_codes.json" ;;
    esac
    rc=$?
    echo "{\"stage\": \"$stage\", \"rc\": $rc, \"seconds\": $(( SECONDS - t0 ))}" >> "$ROOT/stages.jsonl"
    [ $rc = 0 ] && touch "$ROOT/$stage.done"
  done
  exit 0
fi
if [ ! -d /tmp/site/mujoco ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
bash scripts/gpu_job.sh start engine_bench env ROOT="$ROOT" STAGES="$STAGES" LEAN_RUNS="${LEAN_RUNS:-}" \
  bash scripts/lease_engine_bench.sh job
# No corpus, and no tokenizer run's checkpoints (optimizer state): the exports come back.
WAIT=$WAIT TAIL_LINES=30 exec bash scripts/lease_poll.sh engine_bench "$ROOT" engine_bench \
  './tok/data' './tok/default/step_*' './tok/lean/step_*'
