"""The runs behind the paper's claim, in our world: video pre-training helps, most with little data.

    python experiments/recipes/issue9.py scale=tiny root=runs/issue9_tiny      # CPU check, ~30 min
    python experiments/recipes/issue9.py scale=S root=runs/issue9_S budget_s=540  # GPU, in slots

Stages, in order (each one a command of this repo; a finished stage leaves root/<stage>.done
and is skipped on the next call, a training stage resumes from its checkpoint):

    data            labelled demonstrations (A-D, singles + 5-task chains) and the video corpus
    tokenizer       the image tokenizer on frames of the video corpus
    pretrain        GR-2 video pre-training (text + frames -> future frames)
    ft_abcd         fine-tune from the pre-trained weights on ABCD demonstrations
    ft_abcd_scratch the same from scratch (ablation a)
    ft_10 / ft_10_scratch   both with 10% of the demonstrations (ablation b)
    ft_abc          pre-trained, fine-tuned on A, B, C only (ablation c: ABC -> D)
    eval_*          CALVIN protocol on D (n sequences) for every fine-tuned run, the scripted
                    expert and a random policy (the bounds)

budget_s bounds this call: training stages (and GR-2 evaluations in parts, `worlds=`) get
`max_seconds` for what is left and a stage that pauses ends the call with exit status 75 (run
the same command again to go on); later stages wait for the next call. only=stage,stage runs
a subset. At the end (and after every eval) the
table root/results.md + results.json lists every run with its data, steps, device and
wall-clock next to the published GR-1 / GR-2 CALVIN figures (a different simulator, the same
protocol).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # run as a script from anywhere
from gr2jax.errors import PAUSED_EXIT_STATUS as PAUSED  # noqa: E402
from gr2jax.errors import InputError, report_errors  # noqa: E402
from gr2jax.fileio import atomic_write_text  # noqa: E402

PY = sys.executable

# Published CALVIN figures (the GR-1 and GR-2 papers); PyBullet CALVIN, not our MJX desk.
PUBLISHED = [
    ("GR-2 (paper), ABCD -> D", "0.986 / - / - / - / 0.859", 4.64),
    ("GR-1 (paper), ABCD -> D", "0.949 / - / - / - / 0.731", 4.21),
    ("GR-1 without video pre-training, ABCD -> D", "-", 3.33),
    ("GR-1 (paper), ABC -> D", "-", 3.06),
    ("GR-1 without video pre-training, ABC -> D", "-", 2.4),
]

SCALES = {
    # A check of the recipe's mechanics on a 2-core CPU; the numbers mean nothing.
    "tiny": {
        "data": ["preset=default"],
        "data_name": "default",
        "tokenizer": ["preset=tiny", "steps=400"],
        "model": ["preset=tiny", "batch_size=4"],
        "pretrain_steps": 150,
        "finetune_steps": 150,
        "eval": ["n=8"],
    },
    # One H100: S pre-trained on the video corpus. Sizes keep the frames under the 64 GB disk.
    "S": {
        "data": [
            "preset=large",
            "demos.singles_per_variant=250",
            "demos.chains_per_variant=60",
            "video.rollouts=2048",
        ],
        "data_name": "large",
        # the preset: 8,000 steps x 64, the settings that met issue 5's targets on an H100
        # (on 2,048 rollouts of 120 steps; these are of 240), about 7 min there
        "tokenizer": ["preset=default"],
        "model": ["preset=S", "batch_size=64", "dtype=bfloat16", "attention=cudnn"],
        "pretrain_steps": 3000,
        "finetune_steps": 3000,
        "eval": ["n=1000", "dtype=bfloat16", "attention=cudnn"],
        # GR-2 at n=1000 may outlast a slot (449-831 s projected on an H100): 4 parts of 250,
        # each saved as it ends, so a paused evaluation resumes where it stopped.
        "eval_worlds": 250,
    },
}

FINETUNES = {  # name: (init from pre-training?, data_fraction, variants)
    "ft_abcd": (True, 1.0, ""),
    "ft_abcd_scratch": (False, 1.0, ""),
    "ft_10": (True, 0.1, ""),
    "ft_10_scratch": (False, 0.1, ""),
    "ft_abc": (True, 1.0, "ABC"),
}


def stages(scale: dict, root: Path) -> dict[str, list[str]]:
    data = root / "data"
    demos, video = data / f"demos_{scale['data_name']}", data / f"video_{scale['data_name']}"
    tok = root / "tokenizer"
    out = {
        "data": [PY, "experiments/make_data.py", f"out={data}", "progress=false", *scale["data"]],
        "tokenizer": [
            PY,
            "experiments/train_tokenizer.py",
            f"data={video}",
            f"run_dir={tok}",
            *scale["tokenizer"],
        ],
        "pretrain": [
            PY,
            "experiments/pretrain.py",
            f"data={video}",
            f"tokenizer={tok}",
            f"run_dir={root / 'pretrain'}",
            f"steps={scale['pretrain_steps']}",
            *scale["model"],
        ],
    }
    for name, (pretrained, fraction, variants) in FINETUNES.items():
        out[name] = [
            PY,
            "experiments/finetune.py",
            f"data={demos}",
            f"tokenizer={tok}",
            f"run_dir={root / name}",
            f"init={root / 'pretrain' if pretrained else ''}",
            f"data_fraction={fraction}",
            f"variants={variants}",
            f"steps={scale['finetune_steps']}",
            *scale["model"],
        ]
    evals = {"eval_expert": ["policy=expert"], "eval_random": ["policy=random"]}
    evals |= {f"eval_{name}": ["policy=gr2", f"ckpt={root / name}"] for name in FINETUNES}
    for name, policy in evals.items():
        extra = scale["eval"] if "policy=gr2" in policy else scale["eval"][:1]
        if "policy=gr2" in policy and scale.get("eval_worlds"):
            extra = [*extra, f"worlds={scale['eval_worlds']}"]
        out[name] = [
            PY,
            "experiments/eval_sim.py",
            *policy,
            "variant=D",
            "progress=false",
            f"out={root / 'eval' / name[5:]}",
            *extra,
        ]
    return out


TRAINING = {"tokenizer", "pretrain", *FINETUNES}


def run_stage(name: str, cmd: list[str], root: Path, remaining: float | None) -> int:
    # Training stages and evaluations in parts stop in time and resume on the next call.
    resumable = name in TRAINING or any(a.startswith("worlds=") for a in cmd)
    if remaining is not None and resumable:
        cmd = [*cmd, f"max_seconds={max(remaining - 30.0, 1.0):.0f}"]
    print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
    t0 = time.time()
    rc = subprocess.run(cmd, cwd=ROOT).returncode
    seconds = time.time() - t0
    log = root / "stages.jsonl"
    with open(log, "a") as f:
        f.write(json.dumps({"stage": name, "rc": rc, "seconds": round(seconds, 1)}) + "\n")
    if rc == 0:
        atomic_write_text(root / f"{name}.done", json.dumps({"seconds": seconds}) + "\n")
    return rc


def _summary(run_dir: Path) -> dict:
    p = run_dir / "summary.json"
    return json.loads(p.read_text()) if p.is_file() else {}


def results_table(root: Path, scale_name: str) -> dict:
    rows = []
    seconds = {}
    log = root / "stages.jsonl"
    if log.is_file():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            seconds[r["stage"]] = seconds.get(r["stage"], 0.0) + r["seconds"]
    order = ["expert", *FINETUNES, "random"]
    found = sorted(
        (root / "eval").glob("*/results.json"),
        key=lambda p: order.index(p.parent.name) if p.parent.name in order else len(order),
    )
    for res in found:
        d = json.loads(res.read_text())
        name = res.parent.name
        m, cfg = d["metrics"], d["config"]
        pretrained, fraction, variants = FINETUNES.get(name, (None, None, None))
        s = _summary(root / name) if name in FINETUNES else {}
        rows.append(
            {
                "run": name,
                "policy": cfg["policy"],
                "video pre-training": {True: "yes", False: "no", None: "-"}[pretrained],
                "demos": "-" if fraction is None else f"{fraction:.0%} of {variants or 'ABCD'}",
                "steps": s.get("steps", "-"),
                "val_loss": s.get("final_val_loss"),
                "n": m["n"],
                "rates": [m["success_rates"][str(i)] for i in range(1, 6)],
                "avg_len": m["avg_len"],
                "device": cfg.get("device", "-"),
                "train_s": round(seconds.get(name, 0.0)),
                "eval_s": round(seconds.get(f"eval_{name}", 0.0)),
            }
        )
    pre = _summary(root / "pretrain")
    report = {"scale": scale_name, "pretrain": pre, "runs": rows, "published": PUBLISHED}
    atomic_write_text(root / "results.json", json.dumps(report, indent=1))
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    lines = [
        f"# Issue 9 runs, scale {scale_name}",
        "",
        f"Pre-training: {pre.get('steps', '-')} steps, final validation loss "
        f"{fmt(pre.get('final_val_loss'))}; evaluation on variant D, CALVIN's protocol.",
        "",
        "| run | video pre-training | demos | fine-tune steps | val loss | n "
        "| 1 / 2 / 3 / 4 / 5 in a row | avg len | device | train s | eval s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rates = " / ".join(f"{x:.3f}" for x in r["rates"])
        lines.append(
            f"| {r['run']} | {r['video pre-training']} | {r['demos']} | {r['steps']} "
            f"| {fmt(r['val_loss'])} | {r['n']} | {rates} | {r['avg_len']:.2f} | {r['device']} "
            f"| {r['train_s']} | {r['eval_s']} |"
        )
    lines += ["", "Published (PyBullet CALVIN, 1000 sequences; a different simulator):", ""]
    lines += ["| model | 1 ... 5 in a row | avg len |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in PUBLISHED]
    atomic_write_text(root / "results.md", "\n".join(lines) + "\n")
    return report


def check_root_scale(root: Path, scale_name: str) -> None:
    """root/recipe.json records the scale its stages ran at: a root of another scale's stages
    is refused (their .done markers would be trusted, and tiny models relabelled S). Default
    roots are per scale (runs/issue9_<scale>); this guards an explicit root=."""
    marker = root / "recipe.json"
    if marker.is_file():
        try:
            had = json.loads(marker.read_text()).get("scale")
        except (json.JSONDecodeError, AttributeError):
            had = None
        if had != scale_name:
            raise InputError(
                f"root={root} holds the stages of scale={had}, not scale={scale_name}: name "
                "another root= (or the same scale)"
            )
    else:  # a root from before the marker: its stages are taken to be of this scale
        if any(root.glob("*.done")):
            print(f"note: {root} has no recipe.json; its finished stages count as {scale_name}")
        atomic_write_text(marker, json.dumps({"scale": scale_name}) + "\n")


def main(argv: list[str]) -> int:
    return report_errors("issue9", lambda: _main(argv))


def _main(argv: list[str]) -> int:
    opts = dict(a.split("=", 1) for a in argv if "=" in a)
    bad = [a for a in argv if "=" not in a] + [
        k for k in opts if k not in ("scale", "root", "budget_s", "only")
    ]
    if bad or opts.get("scale", "tiny") not in SCALES:
        raise InputError(
            f"unknown arguments {bad} or scale={opts.get('scale')!r}: expected scale= (one of "
            f"{', '.join(SCALES)}), root=, budget_s=, only= (see the docstring of {__file__})"
        )
    scale_name = opts.get("scale", "tiny")
    root = Path(opts.get("root", f"runs/issue9_{scale_name}")).resolve()
    try:
        budget = float(opts.get("budget_s", 0)) or None
    except ValueError:
        raise InputError(f"budget_s={opts['budget_s']!r}: expected seconds, e.g. 540") from None
    todo = stages(SCALES[scale_name], root)
    only = opts["only"].split(",") if opts.get("only") else list(todo)
    unknown = [s for s in only if s not in todo]
    if unknown:
        raise InputError(f"only=: unknown stages {unknown}; stages: {', '.join(todo)}")
    from gr2jax.locks import exclusive

    root.mkdir(parents=True, exist_ok=True)
    with exclusive(root, "issue-9 recipe", option="root"):  # one caller per root
        return _run(root, scale_name, todo, only, budget)


def _run(root: Path, scale_name: str, todo: dict, only: list[str], budget: float | None) -> int:
    check_root_scale(root, scale_name)
    t0 = time.time()
    for name in only:
        if (root / f"{name}.done").is_file():
            continue
        remaining = None if budget is None else budget - (time.time() - t0)
        if remaining is not None and remaining < 60:
            print(f"budget spent before {name}; run again to continue")
            return PAUSED
        rc = run_stage(name, todo[name], root, remaining)
        if name.startswith("eval_"):
            results_table(root, scale_name)
        if rc == PAUSED:
            print(f"{name} paused (budget); run the same command again to continue")
            return PAUSED
        if rc:
            print(f"{name} failed with exit status {rc}; see the output above")
            return rc
    results_table(root, scale_name)
    print(f"all stages done: {root / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
