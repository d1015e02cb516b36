"""The MJX desk world: scene, robot, renderer, batched env, tasks and scripted experts."""

import contextlib
import io

# Printed (to stdout, by a bare print) when mujoco.mjx is imported without NVIDIA Warp, the
# optional backend we do not use: kept out of our command-line tools' output.
_WARP_ABSENT = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_mjx_quietly() -> None:
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx  # noqa: F401
    for line in captured.getvalue().splitlines():
        if not line.startswith(_WARP_ABSENT):
            print(line)


_import_mjx_quietly()
