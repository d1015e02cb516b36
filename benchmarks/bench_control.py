"""`python benchmarks/bench_control.py` -> benchmarks/results/control_cpu.{json,md}.

Runs the deployment loop (deploy.py) on one variant-D world with a scripted noisy-chunk policy
(goals around the desk, two of them low near the desk top and one near the cabinet door, so the
collision limit is exercised), with and without smoothing, and the JAX-vs-mink comparison on the
reference trajectories. Reports per-tick mink solve time (median, p99, max), the whole tick
(tracking + physics + logging), policy+smoothing call time, tracking errors, commanded jerk,
joint-limit and collision violations.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.angles import wrap_pi
from gr2jax.control import compare, deploy
from gr2jax.control import smoothing as sm
from gr2jax.sim import robot

GOALS = np.array(
    [
        [0.45, 0.15, 0.10, 0.0],
        [0.35, -0.20, 0.06, 0.4],
        [0.50, 0.05, 0.20, -0.3],
        [0.48, -0.12, 0.16, 0.0],  # reaches toward the door (x ~ 0.52): the limit must hold
        [0.30, 0.25, 0.07, 0.2],
    ]
)


class ScriptedPolicy:
    """Noisy proportional chunks toward a cycle of goals (a stand-in for GR-2's predictions).

    Like a real chunking policy it plans in the env's relative convention; it keeps its own copy
    of the env-style target pose (integrating the `execute` actions it knows get executed), so
    its chunks do not wind up while the smoothed trajectory lags behind the target.
    """

    def __init__(
        self,
        k: int = 10,
        execute: int = 5,
        noise: float = 0.25,
        seed: int = 0,
        dwell_s: float = 1.6,
    ):
        self.k, self.execute, self.noise = k, execute, noise
        self.rng, self.dwell = np.random.default_rng(seed), dwell_s
        self.calls = 0
        self.target = None

    def __call__(self, obs) -> np.ndarray:
        if self.target is None:
            self.target = np.array(obs.robot_obs[:6], np.float64)
        goal = GOALS[int(self.calls * self.execute / 30 / self.dwell) % len(GOALS)]
        goal6 = np.array([*goal[:3], np.pi, 0.0, goal[3] + np.pi / 2])
        self.calls += 1
        x = self.target.copy()
        chunk = np.zeros((self.k, 7))
        for i in range(self.k):
            err = goal6 - x
            err[3:] = wrap_pi(err[3:])
            a = np.clip(err / np.array([0.02] * 3 + [0.05] * 3) * 0.3, -1, 1)
            a = np.clip(a + self.noise * self.rng.standard_normal(6), -1, 1)
            chunk[i, :6], chunk[i, 6] = a, 1.0
            x = x + np.array([0.02] * 3 + [0.05] * 3) * a
            if i + 1 == self.execute:
                self.target = x.copy()
        return chunk


def _stats(x) -> dict:
    x = np.asarray(x)
    return {
        "median": float(np.median(x)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
        "mean": float(np.mean(x)),
    }


def run_deploy(smoothing: bool, seconds: float, seed: int = 0) -> dict:
    cfg = deploy.DeployConfig(smoothing=smoothing)
    dep = deploy.Deployment(ScriptedPolicy(seed=seed), cfg)
    dep.reset()
    t0 = time.perf_counter()
    ticks = []
    for _ in range(int(seconds * cfg.tick_hz)):
        s = time.perf_counter()
        dep.tick()
        ticks.append(time.perf_counter() - s)
    wall = time.perf_counter() - t0
    log = {k: np.asarray(v) for k, v in dep.log.items()}
    dt = 1.0 / cfg.tick_hz
    q = log["q"]
    lo, hi = robot.JOINT_RANGES[:, 0], robot.JOINT_RANGES[:, 1]
    lim = robot.JOINT_LIMITED
    q_viol = int(np.sum(np.any(((q < lo) | (q > hi))[:, lim], axis=-1)))
    qc_viol = int(np.sum(np.any(((log["q_cmd"] < lo) | (log["q_cmd"] > hi))[:, lim], axis=-1)))
    cmd = np.concatenate([log["cmd_pos"], np.unwrap(log["cmd_euler"], axis=0)], -1)
    cmd_vel = np.diff(cmd[:, :3], axis=0) / dt
    plan = np.asarray(dep.log["policy_s"][1:])  # the first call compiles
    track_err = np.linalg.norm(log["tcp_pos"] - log["cmd_pos"], axis=-1)
    ik_err = np.linalg.norm(log["ik_pos"] - log["cmd_pos"], axis=-1)
    return {
        "smoothing": smoothing,
        "sim_seconds": seconds,
        "ticks": len(ticks),
        "realtime_factor": float(seconds / wall),
        "mink_solve_ms": {k: v * 1e3 for k, v in _stats(log["solve_s"]).items()},
        "tick_ms_incl_physics_and_logging": {k: v * 1e3 for k, v in _stats(ticks).items()},
        "policy_plus_smoothing_ms_per_call": {k: v * 1e3 for k, v in _stats(plan).items()},
        "ticks_over_5ms_solve": int(np.sum(log["solve_s"] > 5e-3)),
        "tracker_ik_pos_err_m": _stats(ik_err),
        "physics_tcp_pos_err_m": _stats(track_err),
        "physics_tcp_rot_err_rad": _stats(log["tcp_rot_err"]),
        "commanded_jerk_rms_m_s3": float(np.sqrt(sm.jerk_cost(cmd[:, :3], dt))),
        # Over the whole run, re-plans included (the smoother's limits are per trajectory).
        "commanded_peak_speed_m_s": float(np.max(np.linalg.norm(cmd_vel, axis=-1))),
        "commanded_peak_acc_m_s2": float(
            np.max(np.linalg.norm(np.diff(cmd_vel, axis=0), axis=-1)) / dt
        ),
        "joint_jerk_rms_rad_s3": float(np.sqrt(sm.jerk_cost(q, dt))),
        "joint_limit_violations_ticks": q_viol,
        "joint_limit_violations_cmd_ticks": qc_viol,
        "min_arm_fixture_distance_m": float(np.min(log["min_dist"])),
        "collision_violations_ticks": int(np.sum(log["min_dist"] < 0.0)),
        "below_min_distance_ticks": int(np.sum(log["min_dist"] < cfg.tracker_config.min_distance)),
        "qp_failures": dep.tracker.failures,
    }


def run_compare() -> dict:
    out = {}
    for name, (pos, euler) in compare.reference_trajectories().items():
        r = compare.compare(pos, euler)
        out[name] = {k: v for k, v in r.items() if not k.startswith("q_")}
    return out


NOTES = """\
- "min arm-fixture distance" is mj_geomDistance on the *physics* model (the real box palm,
  camera housing and finger links). MuJoCo's box-box distance only reports boxes once they
  overlap, so for those pairs this figure is optimistic. A penetration (distance < 0) is still
  reported, which is what the "collision violations" row counts.
- The tracking rows compare the IK solution and the simulated TCP with the *commanded*
  trajectory sample. They mix the collision limit stopping the arm short of targets near the
  door and the desk top (on purpose), the tracker's one solve per tick, and servo lag in
  physics. The kinematic error on free-space trajectories is the table above.
- p99 and max times include whatever else the machine ran meanwhile.
- The peak speed and acceleration can exceed the limits where a chunk hits the max_scale cap
  (`within_limits` False): the noisy policy asks for more than the arm may do.
"""


def _md(res: dict) -> str:
    rows = [
        "# Control on the CPU: smoothing + mink tracking at 200 Hz",
        "",
        f"Device: {res['device']}. Produced by `python benchmarks/bench_control.py` "
        f"({res['sim_seconds']} s of simulated time per row, variant D, scripted noisy chunks of "
        "k = 10 actions, 5 executed per policy call, physics dt 5 ms).",
        "",
        "| | smoothing | no smoothing (env-style staircase) |",
        "|---|---|---|",
    ]
    a, b = res["deploy"]["smoothing"], res["deploy"]["no_smoothing"]

    def r(label, f):
        rows.append(f"| {label} | {f(a)} | {f(b)} |")

    r(
        "mink solve ms, median / p99 / max",
        lambda x: "{median:.3f} / {p99:.3f} / {max:.3f}".format(**x["mink_solve_ms"]),
    )
    r("ticks with solve > 5 ms", lambda x: x["ticks_over_5ms_solve"])
    r(
        "whole tick ms (track + physics + log), median / p99",
        lambda x: "{median:.3f} / {p99:.3f}".format(**x["tick_ms_incl_physics_and_logging"]),
    )
    r(
        "policy + smoothing ms per call, median",
        lambda x: "{median:.3f}".format(**x["policy_plus_smoothing_ms_per_call"]),
    )
    r(
        "mink command vs target, mm (mean / max)",
        lambda x: "{:.2f} / {:.2f}".format(
            x["tracker_ik_pos_err_m"]["mean"] * 1e3, x["tracker_ik_pos_err_m"]["max"] * 1e3
        ),
    )
    r(
        "simulated TCP vs target, mm (mean / p99)",
        lambda x: "{:.2f} / {:.2f}".format(
            x["physics_tcp_pos_err_m"]["mean"] * 1e3, x["physics_tcp_pos_err_m"]["p99"] * 1e3
        ),
    )
    r("commanded TCP jerk, RMS m/s^3", lambda x: f"{x['commanded_jerk_rms_m_s3']:.3g}")
    r(
        "commanded TCP peak speed m/s / acceleration m/s^2 (limits 0.5 / 4)",
        lambda x: f"{x['commanded_peak_speed_m_s']:.2f} / {x['commanded_peak_acc_m_s2']:.1f}",
    )
    r("joint jerk, RMS rad/s^3", lambda x: f"{x['joint_jerk_rms_rad_s3']:.3g}")
    r(
        "joint-limit violations (ticks, simulated / commanded)",
        lambda x: f"{x['joint_limit_violations_ticks']} / {x['joint_limit_violations_cmd_ticks']}",
    )
    r(
        "collision violations (ticks with arm-fixture distance < 0)",
        lambda x: x["collision_violations_ticks"],
    )
    r(
        "min arm-fixture distance, mm (limit keeps 10)",
        lambda x: f"{x['min_arm_fixture_distance_m'] * 1e3:.1f}",
    )
    r("QP failures", lambda x: x["qp_failures"])
    rows += ["", "## JAX IK (batched env) vs mink, same 200 Hz trajectories, kinematic", ""]
    rows += [
        "| trajectory | JAX max err mm | mink max err mm | JAX vs mink max mm | mink solve ms |",
        "|---|---|---|---|---|",
    ]
    for name, c in res["compare"].items():
        rows.append(
            f"| {name} | {c['jax_pos_err_max'] * 1e3:.2f} | {c['mink_pos_err_max'] * 1e3:.2f} | "
            f"{c['jax_vs_mink_pos_max'] * 1e3:.2f} | {c['mink_solve_ms_median']:.3f} |"
        )
    rows += ["", f"Tolerance asked by the tests: {compare.TOLERANCE_M * 1e3:.0f} mm.", ""]
    rows += ["Notes (part of the report, so a re-run keeps them):", NOTES, ""]
    return "\n".join(rows)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument(
        "--out", default="benchmarks/results/control_cpu", help="path without .json / .md"
    )
    return ap


def main(argv=None) -> dict:
    args = parser().parse_args(argv)
    import jax  # after gr2jax, which sets the XLA flags jax must start with

    res = {
        "device": f"this {os.cpu_count()}-core CPU ({platform.processor() or platform.machine()}), "
        "shared machine, CPU MuJoCo + mink + daqp, "
        f"jax on {jax.default_backend()} for the smoothing",
        "sim_seconds": args.seconds,
        "deploy": {
            "smoothing": run_deploy(True, args.seconds),
            "no_smoothing": run_deploy(False, args.seconds),
        },
        "compare": run_compare(),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".json", "w") as f:
        json.dump(res, f, indent=2)
    with open(args.out + ".md", "w") as f:
        f.write(_md(res))
    print(_md(res))
    return res


if __name__ == "__main__":
    main()
