"""CALVIN-protocol evaluation in the MJX desk world (`make eval-sim`).

    python experiments/eval_sim.py [policy=expert|random|gr2] [ckpt=runs/finetune_tiny] [n=8]
        [variant=D] [setting=simple] [chunk_steps=60] [out=runs/eval/<policy>_D_n8] [record=0]
        [exec=first] [max_steps=360] [seed=0] [tokenizer=...] [progress=true] [dtype=...]
        [attention=...] [policy_batch=256] [wall_contacts=false] [worlds=0] [stream=false]
        [max_seconds=0]

policy  expert (default; the scripted experts, the world's upper bound), random (lower bound),
        gr2 (a GR-2 fine-tuning checkpoint `ckpt=`, which alone implies policy=gr2; without
        ckpt= the shipped checkpoints/gr2_calvin_abcd; its
        tokenizer comes from the checkpoint's metadata unless `tokenizer=` is given).
setting an evaluation setting (gr2jax/sim/settings.py, docs/generalisation.md): simple (the
        world as trained), distractor, unseen_background, unseen_environment, unseen_objects.
out     default runs/eval/<policy>_<variant>[_<setting>]_n<n>; for gr2 with the run's name (and
        step dir) after the policy, e.g. runs/eval/gr2_finetune_tiny_D_n8.
n       the first n of CALVIN's evaluation list for n (n=1000 is the benchmark), run as
        parallel worlds (all at once, or `worlds` at a time).
exec    first | chunk:M | stride:M | ensemble[:COEF] (how an action chunk is executed; GR-2 only
        matters; stride:M predicts every M-th step only, docs/eval.md).
record  how many sequences (the first ones) to record into out/recording.rrd (rerun).
dtype, attention   GR-2 inference overrides of the checkpoint's backbone (e.g. dtype=bfloat16
        attention=cudnn on a GPU; parameters stay as saved). Default: as trained.
policy_batch   worlds per GR-2 transformer pass (bounds memory at n=1000; 0 = all at once).
wall_contacts  blocks also collide with the drawer walls and door (EnvConfig.wall_contacts).
worlds  sequences run as parallel worlds at once (0 = all n). With fewer than n the evaluation
        runs in parts, each saved to out/parts/ as it finishes (gr2jax/eval/parts.py): the same
        command resumes at the first missing part, and another evaluation's parts are refused.
stream  with worlds < n: stream the n sequences through `worlds` worlds in one pass instead of
        parts (a world whose sequence is over takes the next one between chunks: no world idles
        while sequences wait; gr2jax/eval/stream.py). Faster; not resumable (no max_seconds).
max_seconds    do not start a part that would end past this much wall-clock of the call (the
        last part's time as its estimate; 0 = no limit): stop with exit status 75 and run the
        same command again to go on (time-limited slots).

Writes out/results.json and out/results.md and prints the results table. Exit status 2: an
option, path or checkpoint that is wrong (the message says what was expected); 75: paused by
max_seconds (the finished parts are kept).
"""

import sys

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.eval.job import SHIPPED_POLICY, Options, build, parse, run  # noqa: F401  (re-exported)


def main(argv: list[str]) -> int:
    # parse() reads argv itself: its checks depend on which keys were given, not only on values
    return cli.main("eval_sim", __doc__, Options(), lambda _: run(parse(argv)), argv)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
