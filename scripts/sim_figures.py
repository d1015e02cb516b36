"""Write a PNG of both camera views (static | wrist) for each desk variant A-D.

    python scripts/sim_figures.py --out-dir docs/figures --resolution 128

Each file `sim_views_<variant>.png` shows the reset layout of one symbolic state (LED on, bulb
on in B/D, door left in B/D, drawer open in A/B) so fixtures and lights are visible. PNGs are
written with zlib alone (no imaging dependency).
"""

from __future__ import annotations

import argparse
import os
import struct
import zlib

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax initialises)
from gr2jax.sim import env as sim_env
from gr2jax.sim import render, scene


def write_png(path: str, rgb: np.ndarray) -> None:
    """rgb uint8 [H, W, 3] -> an 8-bit RGB PNG at path (written atomically)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(tag, data):
        return (
            struct.pack(">I", len(data))
            + tag
            + data
            + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
        )

    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(raw, 9))
        + chunk(b"IEND", b"")
    )
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(png)
    os.replace(tmp, path)


def variant_views(resolution: int = 128) -> dict[str, np.ndarray]:
    """Variant name -> uint8 [R, 2R, 3] (static view left, wrist view right)."""
    cfg = sim_env.EnvConfig(
        cameras=(
            render.CameraSpec("static", resolution, resolution),
            render.CameraSpec("wrist", resolution, resolution),
        )
    )
    env = sim_env.make_env(cfg)
    specs = [
        sim_env.make_spec(
            v,
            led=1,
            lightbulb=i % 2,
            slider="left" if i % 2 else "right",
            drawer="open" if i < 2 else "closed",
            red="table",
            blue="slider_right" if i % 2 else "table",
            pink="slider_left",
            seed=i,
        )
        for i, v in enumerate(scene.VARIANTS)
    ]
    spec = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *specs)
    state = env.reset_batch(jax.random.split(jax.random.PRNGKey(0), len(specs)), spec)
    obs = env.observe_batch(state)
    return {
        v: np.concatenate(
            [np.asarray(obs.rgb["static"][i]), np.asarray(obs.rgb["wrist"][i])], axis=1
        )
        for i, v in enumerate(scene.VARIANTS)
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out-dir", default="docs/figures")
    p.add_argument("--resolution", type=int, default=128)
    args = p.parse_args(argv)
    os.makedirs(args.out_dir, exist_ok=True)
    for v, img in variant_views(args.resolution).items():
        path = os.path.join(args.out_dir, f"sim_views_{v}.png")
        write_png(path, img)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
