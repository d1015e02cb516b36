"""Importing the simulator keeps mujoco.mjx's notices about the absent Warp backend (bare prints
to stdout at import) out of our tools' output."""

import subprocess
import sys


def test_importing_the_sim_prints_no_warp_notice():
    out = subprocess.run(
        [sys.executable, "-c", "import gr2jax.sim.env; from mujoco import mjx; print('ok')"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.splitlines() == ["ok"], out.stdout
