"""GR-2's claims, measured (issue 40): video pre-training against scratch, with all and with 10%
of the demonstrations, and on CALVIN's ABC -> D split; every arm evaluated on D's 1000 sequences.

    python experiments/recipes/claims.py arms=a,b seed=0 root=/tmp/claims_ab_0    # GPU, a lease
    python experiments/recipes/claims.py arms=e,f seed=0 root=/tmp/claims_ef_0    # ABC -> D
    python experiments/recipes/claims.py scale=cpu arms=a,b root=runs/claims_cpu  # the mechanics
    python experiments/recipes/claims.py table=ROOT,ROOT,... out=benchmarks/results/claims_h100

Arms (issue 40's a-f):
    a  pre-trained, 100% of ABCD           b  scratch, 100% of ABCD
    c  pre-trained, 10% of ABCD            d  scratch, 10% of ABCD
    e  pre-trained, trained on A, B, C     f  scratch, trained on A, B, C     (all judged on D)

The arms of one root share its data and its pre-training, so a pair runs in one lease; every arm
of a root fine-tunes the same model for the same steps, batch, learning rate and schedule (no
time box shapes it: `ft_seconds` only pauses a run that outlasts the call, and the same command
resumes it). 10% subsets are drawn at random by `seed` (the fine-tune's `subset_seed`) and recorded
by the sha256 of their episode list. Arms a-d use the shipped tokenizer (trained on video of every
variant) and a corpus and demonstrations of A-D; for e and f nothing of D may leak in, so their
root makes a video corpus of A, B and C with its frames, trains its own tokenizer on it, encodes
demonstrations of A, B and C with it, and pre-trains on that corpus; their normalisation
statistics are those of A, B and C (the fine-tune's `variants`).

Stages, in order (a finished stage leaves root/<stage>.done and is skipped on the next call; a
training stage resumes from its checkpoint):
    video, tokenizer    (e, f) the A-B-C video corpus with frames, the tokenizer trained on it
    data                demonstrations and (a-d) the video corpus, codes in the same pass
    pretrain            (when an arm is pre-trained) GR-2 video pre-training on the corpus
    ft_<arm>, eval_<arm> each arm's fine-tune and CALVIN's protocol on D
root/arms.json holds one row per evaluated arm (after every evaluation). `table=` gathers the
rows of finished roots into OUT/table.json, table.md and chart.png, beside GR-1's published
ablation and GR-2's figure (PyBullet CALVIN: the protocol is the same, the world is not).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # run as a script from anywhere
sys.path.insert(0, str(Path(__file__).resolve().parent))
from one_lease import read_recipe, run_stage, stage_seconds, training_summary, typed  # noqa: E402

from gr2jax.errors import PAUSED_EXIT_STATUS as PAUSED  # noqa: E402
from gr2jax.errors import InputError, report_errors  # noqa: E402
from gr2jax.fileio import atomic_write_text  # noqa: E402

PY = sys.executable
SHIPPED_TOKENIZER = ROOT / "checkpoints" / "tokenizer_default"


class Arm(NamedTuple):
    pretrained: bool
    data_fraction: float
    train_variants: str


ARMS = {
    "a": Arm(True, 1.0, "ABCD"),
    "b": Arm(False, 1.0, "ABCD"),
    "c": Arm(True, 0.1, "ABCD"),
    "d": Arm(False, 0.1, "ABCD"),
    "e": Arm(True, 1.0, "ABC"),
    "f": Arm(False, 1.0, "ABC"),
}

SCALES = {
    # One H100 or H200 lease per pair of arms: the one-lease recipe's model and data
    # (benchmarks/results/one_lease_h100_20k/), a video corpus and a short pre-training.
    "gpu": {
        "demos": 20000,
        "video": 4096,  # video rollouts of the corpus pre-training reads (~5k captioned clips)
        "data_batch": 2048,
        "preset": "XS",
        "batch": 64,
        "lr": 1e-3,
        # A pair in one lease, on an H100 (one_lease_h100_20k's rates): data and codes ~4 min,
        # pre-training 5, each fine-tune ~4 (XS at batch 64 trains ~13 steps/s), each
        # evaluation ~2.7: ~22 min of the lease's 30. One arm alone affords more steps.
        "steps": 3000,
        "ft_seconds": 480,  # a pause, not a time box: exit 75, the same command resumes it
        "pretrain_steps": 20000,  # the schedule's length: pre-training is time-boxed
        "pretrain_lr": 3.6e-4,
        "pretrain_seconds": 300,  # fit_schedule: the schedule ends decayed at this time
        "tokenizer_video": 2048,  # (e, f) rollouts of the A-B-C corpus the tokenizer trains on
        "tokenizer_steps": 3500,  # 28.7 / 36.8 dB held out on an H100 in 3 min 15 s
        "val_episodes": 200,
        "eval_n": 1000,
        "eval_worlds": 500,
        "exec": "stride:5",
        "gpu": True,
    },
    # The same stages on a 2-core CPU in minutes; the numbers mean nothing.
    "cpu": {
        "demos": 16,
        "video": 4,
        "data_batch": 0,
        "preset": "tiny",
        "batch": 4,
        "lr": 1e-3,
        "steps": 10,
        "ft_seconds": 0,
        "pretrain_steps": 10,
        "pretrain_lr": 3.6e-4,
        "pretrain_seconds": 0,
        "tokenizer_video": 4,
        "tokenizer_steps": 20,
        "val_episodes": 2,
        "eval_n": 2,
        "eval_worlds": 0,
        "exec": "stride:5",
        "gpu": False,
    },
}
OPTIONS = {k: type(v) for k, v in SCALES["gpu"].items()}
OPTIONS |= {"scale": str, "root": str, "arms": str, "seed": int, "table": str, "out": str}


def needs_own_tokenizer(arms: list[str]) -> bool:
    """Whether the root's arms train on A, B, C only (their own tokenizer and corpus)."""
    return ARMS[arms[0]].train_variants != "ABCD"


def data_paths(o: dict, root: Path) -> tuple[Path, Path, Path]:
    """(video corpus, demonstrations, tokenizer) of a root's arms."""
    own = needs_own_tokenizer(o["arms"])
    preset = "large" if o["gpu"] else "default"
    corpus = (root / "video" if own else root / "data") / f"video_{preset}"
    return (
        corpus,
        root / "data" / f"demos_{preset}",
        root / "tokenizer" if own else SHIPPED_TOKENIZER,
    )


def stage_commands(o: dict, root: Path) -> dict[str, list[str]]:
    arms, seed = o["arms"], o["seed"]
    own = needs_own_tokenizer(arms)
    variants = [] if not own else ["variants=A,B,C"]
    corpus, demos, tok = data_paths(o, root)
    data_preset = "large" if o["gpu"] else "default"
    make_data = [PY, "experiments/make_data.py", f"preset={data_preset}", "progress=false"]
    make_data += [f"batch={o['data_batch']}"] if o["data_batch"] else []
    fast = ["model.backbone.dtype=bfloat16", "model.backbone.attention=cudnn"] if o["gpu"] else []
    every = ["log_every=100", "val_every=500", "ckpt_every=1000"] if o["gpu"] else []
    todo: dict[str, list[str]] = {}
    if own:
        todo["video"] = [
            *make_data,
            *[f"out={root / 'video'}", "what=video", f"video.rollouts={o['tokenizer_video']}"],
            *["frames=all", *variants],  # the tokenizer trains on these frames
        ]
        todo["tokenizer"] = [
            *[
                PY,
                "experiments/train_tokenizer.py",
                "preset=default" if o["gpu"] else "preset=tiny",
            ],
            *[f"data={corpus}", f"run_dir={tok}", f"steps={o['tokenizer_steps']}"],
        ]
    todo["data"] = [
        *make_data,
        *[f"out={root / 'data'}", "what=demos" if own else "what=demos,video"],
        *[f"demos={o['demos']}", f"video.rollouts={o['video']}", *variants],
        *[f"tokenizer={tok}", "frames=sample"],  # codes of every frame, made in the same pass
    ]
    if any(ARMS[a].pretrained for a in arms):
        todo["pretrain"] = [
            *[PY, "experiments/pretrain.py", f"preset={o['preset']}", f"data={corpus}"],
            *[f"tokenizer={tok}", f"run_dir={root / 'pretrain'}", f"steps={o['pretrain_steps']}"],
            *[f"batch_size={o['batch']}", f"lr={o['pretrain_lr']}", "record=false", f"seed={seed}"],
            *[f"max_seconds={o['pretrain_seconds']}", "fit_schedule=true"],
            "val_episodes=64" if o["gpu"] else "",
            *fast,
            *every,
        ]
        todo["pretrain"] = [a for a in todo["pretrain"] if a]
    for name in arms:
        arm = ARMS[name]
        todo[f"ft_{name}"] = [
            *[PY, "experiments/finetune.py", f"preset={o['preset']}", f"data={demos}"],
            *[f"tokenizer={tok}", f"init={root / 'pretrain' if arm.pretrained else ''}"],
            *[f"run_dir={root / f'ft_{name}'}", f"steps={o['steps']}", f"batch_size={o['batch']}"],
            *[f"lr={o['lr']}", f"max_seconds={o['ft_seconds']}", f"seed={seed}"],
            *[f"data_fraction={arm.data_fraction}", f"subset_seed={seed}"],
            f"variants={'' if arm.train_variants == 'ABCD' else arm.train_variants}",
            *[f"val_episodes={o['val_episodes']}", "record=false", "model.gripper_weight=1"],
            *["state_in_action_head=true", *fast, *every],
        ]
        todo[f"eval_{name}"] = [
            *[PY, "experiments/eval_sim.py", "policy=gr2", f"ckpt={root / f'ft_{name}'}"],
            *["variant=D", f"n={o['eval_n']}", f"exec={o['exec']}", "progress=false"],
            f"out={root / f'eval_{name}'}",
            *([f"worlds={o['eval_worlds']}", "stream=true"] if o["eval_worlds"] else []),
            *fast,
        ]
    return todo


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def train_subset(run_dir: Path) -> dict:
    """What the run's latest checkpoint records of its training episodes (metadata.train_subset:
    fraction, seed, episodes, sha256 of their list), or {} where it holds none."""
    from gr2jax import checkpoint

    try:
        meta = checkpoint.read_meta(checkpoint.resolve_step_dir(run_dir))
    except checkpoint.CheckpointError:
        return {}
    return meta.get("metadata", {}).get("train_subset") or {}


def corpus_size(corpus: Path) -> dict:
    """The video corpus pre-training read: clips, frames, scenes (seeds of the rollouts)."""
    meta = _read_json(corpus / "meta.json")
    records = meta.get("episodes", [])
    scenes = {(r.get("variant"), r.get("seed")) for r in records}
    return {
        "clips": len(records),
        "frames": sum(r["length"] for r in records),
        "scenes": len(scenes),
    }


def arm_rows(root: Path, o: dict) -> list[dict]:
    """One row per evaluated arm of the root (issue 40's table schema)."""
    seconds = stage_seconds(root)
    own = needs_own_tokenizer(o["arms"])
    group = "ABC" if own else "ABCD"
    shared = sum(seconds.get(s, 0.0) for s in ("video", "tokenizer", "data", "pretrain"))
    rows = []
    for name in o["arms"]:
        arm = ARMS[name]
        result = _read_json(root / f"eval_{name}" / "results.json")
        m = result.get("metrics")
        if not m:
            continue
        subset = train_subset(root / f"ft_{name}")
        rows.append(
            {
                "arm": name,
                "pretrained": arm.pretrained,
                "data_fraction": arm.data_fraction,
                "train_variants": arm.train_variants,
                "subset_sha": subset.get("sha256"),
                "subset_episodes": subset.get("episodes"),
                "seed": o["seed"],
                "n": m["n"],
                "avg_len": m["avg_len"],
                "success": [m["success_rates"][str(i)] for i in range(1, 6)],
                "stats_variants": arm.train_variants,
                "video_variants": group if arm.pretrained else None,
                "tokenizer_variants": group,
                "device_seconds": round(
                    seconds.get(f"ft_{name}", 0.0) + seconds.get(f"eval_{name}", 0.0), 1
                ),
                "shared_device_seconds": round(shared, 1),
                "steps": training_summary(root / f"ft_{name}")["steps"],
                "device": result.get("config", {}).get("device"),
                "root": str(root),
            }
        )
    return rows


def write_arms(root: Path, o: dict) -> list[dict]:
    rows = arm_rows(root, o)
    pre = training_summary(root / "pretrain")
    report = {
        "rows": rows,
        "pretraining": {
            **corpus_size(data_paths(o, root)[0]),
            "steps": pre["steps"],
            "held_out_video_loss": pre["final_val"].get("loss"),
        },
        "options": o,
    }
    atomic_write_text(root / "arms.json", json.dumps(report, indent=1) + "\n")
    return rows


def _run(o: dict, root: Path) -> int:
    root.mkdir(parents=True, exist_ok=True)
    saved = root / "recipe.json"
    if saved.is_file():
        had = read_recipe(saved)
        if had != o:
            raise InputError(
                f"root={root} holds the stages of other options ({saved}: arms {had.get('arms')}, "
                f"seed {had.get('seed')}, scale {had.get('scale')}): name another root="
            )
    atomic_write_text(saved, json.dumps(o, indent=1) + "\n")
    for name, cmd in stage_commands(o, root).items():
        if (root / f"{name}.done").is_file():
            continue
        rc = run_stage(name, cmd, root)
        if name.startswith("eval_"):
            write_arms(root, o)
        if rc == PAUSED and name == "pretrain":  # its time box ran out: the schedule ended
            atomic_write_text(root / "pretrain.done", json.dumps({"time_boxed": True}) + "\n")
        elif rc:
            print(f"{name} ended with exit status {rc}; run the same command again to go on")
            return rc
    rows = write_arms(root, o)
    print(json.dumps([{k: r[k] for k in ("arm", "seed", "avg_len")} for r in rows]))
    return 0


def parse(argv: list[str]) -> tuple[dict, Path]:
    opts = {}
    for a in argv:
        key, eq, text = a.partition("=")
        if not eq:
            raise InputError(f"{a!r}: expected key=value (see the docstring)")
        if key not in OPTIONS:
            raise InputError(f"unknown option {key!r}; options: {', '.join(sorted(OPTIONS))}")
        opts[key] = text
    scale = opts.pop("scale", "gpu")
    if scale not in SCALES:
        raise InputError(f"scale={scale!r}: expected one of {', '.join(SCALES)}")
    arms = [a.strip() for a in opts.pop("arms", "a,b").split(",") if a.strip()]
    bad = [a for a in arms if a not in ARMS]
    if bad or not arms:
        raise InputError(f"arms={','.join(arms)!r}: expected some of {', '.join(ARMS)}")
    if len({ARMS[a].train_variants for a in arms}) > 1:
        raise InputError(
            f"arms={','.join(arms)}: a-d train on A-D with the shipped tokenizer, e and f on A, B, "
            "C with their own: run them in two roots"
        )
    for key in ("table", "out"):
        opts.pop(key, None)
    root = Path(opts.pop("root", f"runs/claims_{scale}_{''.join(arms)}")).resolve()
    o = {**SCALES[scale], "seed": 0, **typed(opts, OPTIONS)}
    o["arms"], o["scale"] = arms, scale
    return o, root


def _main(argv: list[str]) -> int:
    args = dict(a.partition("=")[::2] for a in argv)
    if "table" in args:
        from claims_table import write_table

        roots = [Path(r) for r in args["table"].split(",") if r]
        out = Path(args.get("out") or "claims_table")
        table = write_table(roots, out)
        print(f"{len(table['rows'])} rows from {len(roots)} roots: {out / 'table.md'}")
        return 0
    from gr2jax.locks import exclusive

    o, root = parse(argv)
    with exclusive(root, "claims recipe", option="root"):
        return _run(o, root)


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    return report_errors("claims", lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
