"""Our demonstrations out, in another project's format (issue 42).

    python experiments/export_data.py format=lerobot src=data/demos_default out=exports/demos \
        [codec=libx264] [robot_type=kinova_gen3_gr2jax] [overwrite=false]

format=lerobot: a LeRobot v2.1 dataset (meta/info.json, episodes.jsonl, tasks.jsonl,
episodes_stats.jsonl, one parquet per episode through pyarrow, one mp4 per camera and episode
through PyAV; gr2jax/data/lerobot.py), so LeRobot's tools read it: robot_obs as
observation.state, scene_obs as observation.environment_state, actions as action, each camera as
observation.images.<name>, the instruction as the task. Written into `<out>.partial` and renamed
into place. Exit status 2: a source that is not a demonstrations dataset with frames in every
episode, or an out= that exists (overwrite=true replaces it).
"""

import dataclasses
import sys
from typing import Literal

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli


@dataclasses.dataclass(frozen=True)
class Options:
    format: Literal["lerobot"] = "lerobot"  # the format written
    src: str = ""  # our dataset (required)
    out: str = ""  # the new dataset's folder (required)
    codec: Literal["libx264", "libsvtav1", "libx265"] = "libx264"  # the videos' encoder
    robot_type: str = "kinova_gen3_gr2jax"  # info.json's robot_type
    overwrite: bool = False  # replace a dataset at out
    progress: bool = True


def run(o: Options) -> int:
    from gr2jax.data.lerobot import export_lerobot

    out = export_lerobot(
        o.src, o.out, codec=o.codec, robot_type=o.robot_type, overwrite=o.overwrite,
        progress=o.progress,
    )  # fmt: skip
    print(f"{out}: LeRobot v2.1")
    return 0


def main(argv: list[str]) -> int:
    return cli.main("export_data", __doc__, Options(), run, argv, required=("src", "out"))


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # as every entry point: a rerun loads its programs from disk
    sys.exit(main(sys.argv[1:]))
