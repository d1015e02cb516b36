"""Importing the simulator keeps mujoco.mjx's notices about the absent Warp backend (bare prints
to stdout at import) out of our tools' output, and the light modules (task names, instructions)
do not import mjx at all."""

import subprocess
import sys

SCRIPT = """
import sys
import gr2jax.sim.instructions, gr2jax.sim.task_catalog
print("mjx after task_catalog:", "mujoco.mjx" in sys.modules)
import gr2jax.sim.env
from mujoco import mjx
print("ok")
"""


def test_importing_the_sim_prints_no_warp_notice_and_light_modules_skip_mjx():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["mjx after task_catalog: False", "ok"], out.stdout
