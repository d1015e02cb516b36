"""`mjx` (mujoco.mjx) for the modules that step or render the world, imported without the
notices it prints (to stdout, by a bare print) when NVIDIA Warp, an optional backend we do not
use, is absent: they are kept out of our command-line tools' output. Here rather than in the
package's __init__, so that the light modules (task names, instructions) stay quick to import."""

import contextlib
import io

_WARP_ABSENT = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_quietly():
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx
    for line in captured.getvalue().splitlines():
        if not line.startswith(_WARP_ABSENT):
            print(line)
    return mjx


mjx = _import_quietly()
