"""The open-loop check: a GR-2 policy's predictions on recorded episodes, against what was
recorded (issue 42; the check for robots that have no simulator here).

    out = open_loop(policy, params, dataset, episodes=[0, 1, 2], max_steps=200)

Each episode is replayed step by step through the policy's own `observe` (the recorded frames
and state into its history, exactly as a rollout feeds it) and `predict`: the first action of
each predicted chunk is compared with the recorded action of that step (the arm in the action's
units, the gripper by sign), and, where the policy can imagine, its predicted next frame with
the recorded one (PSNR). Episodes are batched as worlds; shorter ones are padded and masked.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.sim.env import Obs


def episode_batch(dataset, episodes: Sequence[int], max_steps: int) -> dict:
    """Padded arrays of the episodes: frames {camera: [W, T, H, W, 3]}, robot_obs [W, T, D],
    actions [W, T, A], mask [W, T] (True: a recorded step), instructions [W]."""
    eps = [dataset.episode(i) for i in episodes]
    for i, ep in zip(episodes, eps, strict=True):
        if ep.get("frames") is None:
            raise ValueError(
                f"{dataset.path}: episode {i} stores no frames (written with frames=sample or "
                "none); pick episodes that do (Dataset.has_frames)"
            )
    steps = min(max(ep["length"] for ep in eps), max_steps)

    def pad(x):
        x = np.asarray(x)[:steps]
        return np.concatenate([x, np.repeat(x[-1:], steps - len(x), 0)]) if len(x) < steps else x

    cameras = list(eps[0]["frames"])
    return {
        "frames": {c: np.stack([pad(ep["frames"][c]) for ep in eps]) for c in cameras},
        "robot_obs": np.stack([pad(ep["robot_obs"]) for ep in eps]).astype(np.float32),
        "actions": np.stack([pad(ep["actions"]) for ep in eps]).astype(np.float32),
        "mask": np.stack([np.arange(steps) < min(ep["length"], steps) for ep in eps]),
        "instructions": [ep["instruction"] for ep in eps],
    }


def _psnr(a, b):
    mse = jnp.mean((a.astype(jnp.float32) - b.astype(jnp.float32)) ** 2, axis=(-3, -2, -1))
    return 10.0 * jnp.log10(255.0**2 / jnp.maximum(mse, 1e-10))


def replay(policy, params, batch: dict, emb) -> dict:
    """Predicted first actions [W, T, A] and, where the policy imagines, the PSNR [W, T, V] of
    its next frame against the recorded next frame (NaN at the last step)."""
    frames, robot_obs = batch["frames"], batch["robot_obs"]
    w, t = robot_obs.shape[:2]
    cameras = list(frames)

    def step(carry, xs):
        rgb, obs_vec = xs
        obs = Obs(rgb=rgb, depth={}, seg={}, robot_obs=obs_vec, scene_obs=None)
        carry = policy.observe(params, carry, None, obs, None, emb)
        chunk = policy.predict(params, carry, emb)  # [W, k, A]
        if policy.imagine is None:
            return carry, (chunk[:, 0], jnp.zeros((w, 0), jnp.uint8))
        imagined = policy.imagine(params, carry, emb, jnp.arange(w))
        return carry, (chunk[:, 0], jnp.stack([imagined[c] for c in cameras], 1))

    xs = (
        {c: jnp.swapaxes(jnp.asarray(f), 0, 1) for c, f in frames.items()},
        jnp.swapaxes(jnp.asarray(robot_obs), 0, 1),
    )
    carry = policy.init(jax.random.PRNGKey(0), w)
    _, (first, imagined) = jax.jit(lambda c, x: jax.lax.scan(step, c, x))(carry, xs)
    out = {"predicted": np.asarray(jnp.swapaxes(first, 0, 1))}
    if policy.imagine is not None:
        real_next = np.stack([frames[c][:, 1:] for c in cameras], 2)  # [W, T-1, V, H, W, 3]
        pred = np.asarray(jnp.swapaxes(imagined, 0, 1))[:, :-1]
        psnr = np.full((w, t, len(cameras)), np.nan, np.float32)
        psnr[:, :-1] = np.asarray(_psnr(jnp.asarray(pred), jnp.asarray(real_next)))
        out.update(psnr=psnr, imagined=pred)
    return out


def action_metrics(predicted, recorded, mask, names: Sequence[str]) -> dict:
    """Per action dimension over the recorded steps: mean absolute error and correlation for the
    arm, sign agreement for the gripper (the last dimension)."""
    m = np.asarray(mask, bool)
    p, r = np.asarray(predicted)[m], np.asarray(recorded)[m]
    per_dim = {}
    for d, name in enumerate(names[:-1]):
        corr = np.corrcoef(p[:, d], r[:, d])[0, 1] if p[:, d].std() and r[:, d].std() else 0.0
        per_dim[name] = {"mae": float(np.abs(p[:, d] - r[:, d]).mean()), "corr": float(corr)}
    agree = float(((p[:, -1] > 0) == (r[:, -1] > 0)).mean())
    arm_mae = float(np.mean([v["mae"] for v in per_dim.values()]))
    return {"steps": int(m.sum()), "arm_mae": arm_mae, "gripper_agreement": agree, **per_dim}


def open_loop(policy, params, dataset, episodes: Sequence[int], *, max_steps: int = 200, emb=None):
    """The check on `episodes` of `dataset`: {"metrics", "batch", "replay", "names" (the action
    dimensions' names)} (see module doc).
    emb [W, D]: instruction embeddings (default: the episodes' instructions, embedded)."""
    batch = episode_batch(dataset, episodes, max_steps)
    if emb is None:
        from gr2jax.text.table import instruction_embeddings

        emb = instruction_embeddings(batch["instructions"])
    got = replay(policy, params, batch, jnp.asarray(emb, jnp.float32))
    names = tuple(dataset.meta.get("action_layout") or [f"a{d}" for d in range(7)])
    metrics = action_metrics(got["predicted"], batch["actions"], batch["mask"], names)
    if "psnr" in got:
        valid = batch["mask"][:, 1:, None] & np.ones_like(got["psnr"][:, :-1], bool)
        metrics["next_frame_psnr"] = {
            c: float(np.nanmean(got["psnr"][:, :-1, v][valid[..., v]]))
            for v, c in enumerate(batch["frames"])
        }
    return {"metrics": metrics, "batch": batch, "replay": got, "names": list(names)}


# -- what a person reads ----------------------------------------------------------------------
def actions_png(predicted, recorded, mask, names: Sequence[str], path, episode: int = 0):
    """One panel per action dimension: recorded (black) and predicted (blue) against the step,
    for one episode, each panel labelled with its dimension and the episode's MAE there."""
    from PIL import Image, ImageDraw

    steps = int(np.asarray(mask)[episode].sum())
    p, r = np.asarray(predicted)[episode, :steps], np.asarray(recorded)[episode, :steps]
    pw, ph, pad = 300, 120, 24
    cols = 2
    rows = -(-len(names) // cols)
    img = Image.new("RGB", (cols * pw + pad, rows * ph + 2 * pad), "white")
    draw = ImageDraw.Draw(img)
    draw.text(
        (pad, 4), f"episode {episode}: recorded (black) and predicted (blue) actions", "black"
    )
    for d, name in enumerate(names):
        x0, y0 = pad + (d % cols) * pw, 2 * pad + (d // cols) * ph
        lo = min(p[:, d].min(), r[:, d].min(), -1e-3)
        hi = max(p[:, d].max(), r[:, d].max(), 1e-3)

        def xy(series, x0=x0, y0=y0, lo=lo, hi=hi):
            xs = x0 + np.arange(len(series)) * (pw - 40) / max(len(series) - 1, 1)
            ys = y0 + (ph - 30) * (1 - (series - lo) / (hi - lo))
            return list(zip(xs.tolist(), ys.tolist(), strict=True))

        draw.rectangle([x0, y0, x0 + pw - 40, y0 + ph - 30], outline=(200, 200, 200))
        if steps > 1:
            draw.line(xy(r[:, d]), fill="black", width=1)
            draw.line(xy(p[:, d]), fill=(40, 90, 220), width=1)
        mae = np.abs(p[:, d] - r[:, d]).mean()
        draw.text((x0, y0 + ph - 26), f"{name}  MAE {mae:.3f}  [{lo:.2f}, {hi:.2f}]", "black")
    img.save(path)
    return path


def frames_png(batch: dict, replay_out: dict, path, episode: int = 0, shown: int = 6):
    """Recorded next frames beside the imagined ones at `shown` steps of one episode."""
    from PIL import Image

    from gr2jax.train.plots import labelled_strip

    steps = int(np.asarray(batch["mask"])[episode].sum()) - 1
    at = np.linspace(0, max(steps - 1, 0), shown).round().astype(int)
    cameras = list(batch["frames"])
    rows, labels = [], [f"{c} {k}" for c in cameras for k in ("recorded", "predicted")]
    for t in at:
        row = []
        for v, c in enumerate(cameras):
            row += [batch["frames"][c][episode, t + 1], replay_out["imagined"][episode, t, v]]
        rows.append(row)
    Image.fromarray(labelled_strip(rows, labels, [f"step {t + 1}" for t in at])).save(path)
    return path


def write_recording(batch: dict, replay_out: dict, names: Sequence[str], path) -> None:
    """A rerun recording: per episode, recorded and predicted frames and actions over steps."""
    import rerun as rr

    rr.init("gr2jax_open_loop", spawn=False)
    rr.save(str(path))
    cameras = list(batch["frames"])
    for w in range(len(batch["instructions"])):
        for t in range(int(batch["mask"][w].sum())):
            rr.set_time("step", sequence=t)
            for d, name in enumerate(names):
                rr.log(f"episode_{w}/action/{name}/recorded", rr.Scalars(batch["actions"][w, t, d]))
                rr.log(
                    f"episode_{w}/action/{name}/predicted",
                    rr.Scalars(replay_out["predicted"][w, t, d]),
                )
            for v, c in enumerate(cameras):
                rr.log(f"episode_{w}/{c}/recorded", rr.Image(batch["frames"][c][w, t]))
                if "imagined" in replay_out and t > 0:
                    rr.log(
                        f"episode_{w}/{c}/predicted", rr.Image(replay_out["imagined"][w, t - 1, v])
                    )
    rr.disconnect()
