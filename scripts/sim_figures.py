"""Write a PNG of both camera views (static | wrist) for each desk variant A-D and for each
evaluation setting (gr2jax/sim/settings.py) on D.

    python scripts/sim_figures.py --out-dir docs/figures --resolution 128

Each file `sim_views_<variant>.png` shows the reset layout of one symbolic state (LED on, bulb
on in B/D, door left in B/D, drawer open in A/B) so fixtures and lights are visible. Each
`setting_<name>.png` shows three worlds of the setting on D (rows: seeds 0, 1, 2; the layout of
sim_views_D.png), in 128 colours (a third of the bytes: the tracked tree's size is budgeted).
PNGs are written with zlib alone, the settings' through Pillow's palette.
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
from gr2jax.sim import render, scene, settings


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


def write_palette_png(path: str, rgb: np.ndarray, colours: int = 128) -> None:
    """rgb uint8 [H, W, 3] -> a palette PNG of `colours` colours (median cut, no dither)."""
    from PIL import Image

    img = Image.fromarray(rgb).quantize(colours, Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    img.save(path + ".tmp.png", optimize=True)
    os.replace(path + ".tmp.png", path)


def _views_config(resolution: int, setting: str = "simple") -> sim_env.EnvConfig:
    return sim_env.EnvConfig(
        cameras=(
            render.CameraSpec("static", resolution, resolution),
            render.CameraSpec("wrist", resolution, resolution),
        ),
        setting=setting,
    )


def _layout_specs():
    return [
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


def variant_views(resolution: int = 128) -> dict[str, np.ndarray]:
    """Variant name -> uint8 [R, 2R, 3] (static view left, wrist view right)."""
    env = sim_env.make_env(_views_config(resolution))
    specs = _layout_specs()
    spec = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *specs)
    state = env.reset_batch(jax.random.split(jax.random.PRNGKey(0), len(specs)), spec)
    obs = env.observe_batch(state)
    return {
        v: np.concatenate(
            [np.asarray(obs.rgb["static"][i]), np.asarray(obs.rgb["wrist"][i])], axis=1
        )
        for i, v in enumerate(scene.VARIANTS)
    }


def setting_views(name: str, resolution: int = 128, worlds: int = 3) -> np.ndarray:
    """uint8 [worlds * R, 2R, 3]: `worlds` worlds of setting `name` on D (seeds 0, 1, ...), each
    row static | wrist."""
    env = sim_env.make_env(_views_config(resolution, name))
    specs = [_layout_specs()[3]._replace(seed=jnp.int32(i)) for i in range(worlds)]
    spec = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *specs)
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(worlds)])
    obs = env.observe_batch(env.reset_batch(keys, spec))
    rows = [
        np.concatenate([np.asarray(obs.rgb["static"][i]), np.asarray(obs.rgb["wrist"][i])], 1)
        for i in range(worlds)
    ]
    return np.concatenate(rows, axis=0)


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
    for name in settings.SETTINGS:
        if name != "simple":  # simple is sim_views_D.png
            path = os.path.join(args.out_dir, f"setting_{name}.png")
            write_palette_png(path, setting_views(name, args.resolution))
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
