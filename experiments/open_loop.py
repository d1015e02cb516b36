"""The open-loop check of a GR-2 policy on recorded episodes (`make open-loop`): predicted against
recorded actions and next frames, for a robot with no simulator here (an imported dataset).

    python experiments/open_loop.py data=data/my_robot [ckpt=runs/finetune_tiny] [episodes=4]
        [max_steps=200] [out=runs/open_loop/<run>_<dataset>] [record=true]

data       a dataset in our store (make_data, import_data.py); its episodes' cameras must be
           the policy's views (import_data.py maps cameras by name).
ckpt       a GR-2 fine-tuning run or step dir (default: the shipped checkpoints/gr2_calvin_abcd).
episodes   how many episodes to replay: the first ones that store frames.

Writes out/open_loop.json (per action dimension: mean absolute error and correlation of the
first predicted action with the recorded one; gripper sign agreement; next-frame PSNR per
camera), out/open_loop.md, out/actions.png (the first episode's actions, recorded against
predicted), out/frames.png (recorded against imagined next frames) and, with record=true,
out/recording.rrd (rerun). Exit status 2: a wrong option, path, dataset or checkpoint.
"""

import dataclasses
import json
import sys
from pathlib import Path

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.errors import InputError
from gr2jax.fileio import atomic_write_text


@dataclasses.dataclass(frozen=True)
class Options:
    data: str = ""  # a dataset folder (our store)
    ckpt: str = ""  # a GR-2 fine-tuning run or step dir ("": the shipped policy)
    episodes: int = 4  # episodes replayed (the first that store frames)
    max_steps: int = 200  # steps replayed per episode at most
    out: str = ""  # "": runs/open_loop/<run>_<dataset>
    record: bool = True  # a rerun recording of frames and actions
    tokenizer: str = ""  # the policy's tokenizer ("": the one its checkpoint records)


def markdown(metrics: dict, o: Options, ckpt: str, episodes: list[int]) -> str:
    lines = [
        "# Open-loop check",
        "",
        f"ckpt `{ckpt}`, data `{o.data}`, episodes {episodes}, {metrics['steps']} steps: the "
        "first action of each predicted chunk against the recorded action of that step.",
        "",
        "| dimension | MAE | correlation |",
        "|---|---|---|",
    ]
    for name, v in metrics.items():
        if isinstance(v, dict) and "mae" in v:
            lines.append(f"| {name} | {v['mae']:.4f} | {v['corr']:.3f} |")
    lines += [
        "",
        f"Arm MAE (mean over dimensions): {metrics['arm_mae']:.4f}; gripper sign agreement: "
        f"{metrics['gripper_agreement']:.1%}.",
    ]
    if "next_frame_psnr" in metrics:
        psnr = ", ".join(f"{c} {v:.2f} dB" for c, v in metrics["next_frame_psnr"].items())
        lines += ["", f"Imagined next frame against the recorded one (PSNR): {psnr}."]
    lines += ["", "![actions](actions.png)", "", "![frames](frames.png)"]
    return "\n".join(lines) + "\n"


def run(o: Options) -> int:
    from gr2jax.data.store import open_dataset
    from gr2jax.eval import open_loop as ol
    from gr2jax.eval.job import SHIPPED_POLICY
    from gr2jax.eval.policies import load_gr2

    if o.episodes < 1 or o.max_steps < 2:
        raise InputError(f"episodes={o.episodes} must be >= 1 and max_steps={o.max_steps} >= 2")
    from gr2jax import checkpoint

    ckpt = o.ckpt or str(checkpoint.SHIPPED_DIR / SHIPPED_POLICY)
    dataset = open_dataset(o.data)
    if dataset.meta.get("kind") != "demonstrations":
        raise InputError(
            f"{o.data}: a {dataset.meta.get('kind')} dataset; expected demonstrations (with "
            "actions)"
        )
    policy, params, info = load_gr2(ckpt, o.tokenizer or None)
    missing = [v for v in info["views"] if v not in dataset.cameras]
    if missing:
        raise InputError(
            f"{o.data}: no camera {missing} (it has {sorted(dataset.cameras)}); the policy reads "
            f"{list(info['views'])}: import the dataset with those camera names"
        )
    episodes = [i for i in range(len(dataset)) if dataset.has_frames(i)][: o.episodes]
    if not episodes:
        raise InputError(f"{o.data}: no episode stores frames (written with frames=none?)")
    out = Path(o.out or f"runs/open_loop/{Path(ckpt).resolve().name}_{Path(o.data).name}")
    out.mkdir(parents=True, exist_ok=True)
    got = ol.open_loop(policy, params, dataset, episodes, max_steps=o.max_steps)
    metrics, batch, replay = got["metrics"], got["batch"], got["replay"]
    names = got["names"]
    report = {"ckpt": ckpt, "data": o.data, "episodes": episodes, "metrics": metrics}
    atomic_write_text(out / "open_loop.json", json.dumps(report, indent=1) + "\n")
    ol.actions_png(replay["predicted"], batch["actions"], batch["mask"], names, out / "actions.png")
    if "imagined" in replay:
        ol.frames_png(batch, replay, out / "frames.png")
    if o.record:
        ol.write_recording(batch, replay, names, out / "recording.rrd")
    text = markdown(metrics, o, ckpt, episodes)
    atomic_write_text(out / "open_loop.md", text)
    print(text + f"\nwrote {out}/open_loop.json, open_loop.md, actions.png, frames.png")
    return 0


def main(argv: list[str]) -> int:
    return cli.main("open_loop", __doc__, Options(), run, argv, required=("data",))


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # as every entry point
    sys.exit(main(sys.argv[1:]))
