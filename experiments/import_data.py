"""Import other people's data into our episode store (issue 42).

    python experiments/import_data.py format=calvin src=task_ABC_D out=data/calvin_abc \
        [split=training] [resolution=64] [max_episodes=0] [overwrite=false]
    python experiments/import_data.py format=lerobot src=DATASET_DIR out=data/mine \
        [static_camera=observation.images.top] [wrist_camera=...] [default_instruction=...]
    python experiments/import_data.py format=video src=ssv2/train.csv out=data/ssv2 [fps=10]

format=calvin: a CALVIN dataset root (its `split` folder is read) or a split folder; each
language-annotated window becomes one demonstration (both cameras resized to resolution x
resolution, CALVIN's rel_actions as actions, robot_obs, scene_obs, its annotation as the
instruction and its task, the desk variant from scene_info.npy). format=lerobot: a LeRobot v2.1
or v3.0 dataset folder (meta/info.json, parquet, mp4s per camera; gr2jax/data/lerobot.py):
observation.state, action and observation.environment_state as our arrays (our robot's sizes),
the cameras named (default: a "wrist" or "hand" key as the wrist, the first other as the static
one), the task string as the instruction. format=video: a CSV or JSONL
index of videos and captions (gr2jax/data/importers.py). The dataset is written atomically
(`<out>.partial` until it is finalized). Then the shipped tokenizer (`check_tokenizer=`; "" skips
it) encodes and decodes a sample of the imported frames and its PSNR per camera is printed, with
a note when it is poor there (a camera unlike our desk's: train a tokenizer on the data).
Exit status 2: a missing file, an unknown or inconsistent field, mismatched lengths, named with
the file and field; nothing is left written.
"""

import dataclasses
import sys
from pathlib import Path
from typing import Literal

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.config import ConfigError

SHIPPED_TOKENIZER = Path(__file__).resolve().parents[1] / "checkpoints" / "tokenizer_default"


@dataclasses.dataclass(frozen=True)
class Options:
    format: Literal["calvin", "lerobot", "video"] = "calvin"  # what src holds
    src: str = ""  # the dataset root, split folder or video index (required)
    out: str = ""  # the new dataset's folder (required)
    split: str = "training"  # calvin: the split folder of a dataset root
    resolution: int = 64  # frames are resized to resolution x resolution
    fps: float = 10.0  # video: frames per second kept
    max_episodes: int = 0  # calvin: import only the first N windows (0: all)
    static_camera: str = ""  # lerobot: the video feature to store as "static" ("": guessed)
    wrist_camera: str = ""  # lerobot: the video feature to store as "wrist" ("": guessed)
    default_instruction: str = ""  # lerobot: the instruction of an episode without a task
    overwrite: bool = False  # replace a finalized dataset at out
    progress: bool = True
    # The tokenizer checked on a sample of the imported frames (its PSNR, with a note when the
    # camera is far from what it was trained on); "" skips the check.
    check_tokenizer: str = str(SHIPPED_TOKENIZER)

    def __post_init__(self):
        if self.resolution < 8:
            raise ConfigError(f"resolution={self.resolution}: expected >= 8 pixels")
        if self.max_episodes < 0:
            raise ConfigError(f"max_episodes={self.max_episodes}: expected >= 0 (0: all)")


def run(o: Options) -> int:
    from gr2jax.data import importers

    size = (o.resolution, o.resolution)
    if o.format == "calvin":
        report = importers.import_calvin(
            o.src, o.out, split=o.split, resolution=size, max_episodes=o.max_episodes or None,
            overwrite=o.overwrite, progress=o.progress,
        )  # fmt: skip
    elif o.format == "lerobot":
        from gr2jax.data.lerobot import import_lerobot

        n = import_lerobot(
            o.src, o.out, static_camera=o.static_camera, wrist_camera=o.wrist_camera,
            resolution=size, default_instruction=o.default_instruction,
            overwrite=o.overwrite, progress=o.progress,
        )  # fmt: skip
        print(f"{o.out}: {n} episodes")
        return _check_tokenizer(o)
    else:
        report = importers.import_video_corpus(
            o.src, o.out, resolution=size, fps=o.fps, overwrite=o.overwrite, progress=o.progress
        )
    skipped = f", {len(report.skipped)} skipped" if report.skipped else ""
    print(f"{report.path}: {report.episodes} episodes, {report.frames} frames{skipped}")
    return _check_tokenizer(o)


def _check_tokenizer(o: Options) -> int:
    if not o.check_tokenizer:
        return 0
    from gr2jax.tokenizer.report import POOR_PSNR_DB, psnr_on_dataset

    scores = psnr_on_dataset(o.out, o.check_tokenizer)
    shown = ", ".join(f"{v} {db:.1f} dB" for v, db in scores.items())
    print(f"{o.check_tokenizer} reconstructs a sample of these frames at {shown}")
    poor = [v for v, db in scores.items() if db < POOR_PSNR_DB]
    if poor:
        print(
            f"note: below {POOR_PSNR_DB:.0f} dB on {', '.join(poor)}: the codes may lose what a "
            f"policy needs; train a tokenizer on this data (make tokenizer TOKENIZER_DATA={o.out})",
            file=sys.stderr,
        )
    return 0


def main(argv: list[str]) -> int:
    return cli.main("import_data", __doc__, Options(), run, argv, required=("src", "out"))


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # as every entry point: a rerun loads its programs from disk
    sys.exit(main(sys.argv[1:]))
