"""The batched desk environment: pure reset / step / observe over MJX, vmapped and jitted.

    env = make_env(EnvConfig())
    state = env.reset_batch(keys, specs)        # keys [B, 2], specs: ResetSpec with [B] leaves
    state = env.step_batch(state, actions)      # actions [B, 7] in [-1, 1]
    obs = env.observe_batch(state)              # Obs with [B, ...] leaves

The single-world functions `env.reset(key, spec)`, `env.step(state, action)`,
`env.observe(state)` are pure and jit/vmap/scan-able; the *_batch ones are jax.jit(jax.vmap(.)).

Actions (CALVIN's relative actions, 7 values, world frame): xyz * 0.02 m and euler xyz * 0.05
rad are added to the previous *target* TCP pose (not the measured one), gripper > 0 opens and
<= 0 closes. Invalid input rule: each component is clipped to [-1, 1]; a NaN or inf component
is replaced by 0 (no motion on that axis; for the gripper, the previous gripper command is
kept) and counted in `EnvState.invalid_actions`. The target position is clamped to a workspace
box so that an unreachable target cannot wind up.

Each control step (30 Hz by default) runs `ik_iters` damped-least-squares steps (robot.ik_step,
warm-started from the previous joint target, joint ranges respected) and then `substeps` physics
steps holding those joint targets (1/210 s each: 7 x 1/210 = 1/30 s). The LED toggles on each
press edge of the button (checked every substep, travel past the middle), the lightbulb is on
while the switch is past the middle of its range.

robot_obs [15]: TCP xyz (world), TCP euler xyz (R = Rz Ry Rx, as pybullet), gripper opening (m,
pad gap), 7 arm joint angles, last gripper action (-1 close, +1 open).
scene_obs [24]: slider, drawer, button, switch joint positions, lightbulb, LED, then red, blue,
pink block x (xyz, euler xyz).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.sim import render, robot, scene, settings
from gr2jax.sim._mjx import mjx

POS_SCALE = 0.02
ROT_SCALE = 0.05
SLIDER_LEFT = 0.28
DRAWER_OPEN = 0.22
SWITCH_ON = 0.54
# Where blocks are laid out (symbolic place codes for ResetSpec.block_place).
PLACE_TABLE, PLACE_SLIDER_RIGHT, PLACE_SLIDER_LEFT, PLACE_DRAWER = range(4)
TABLE_SLOTS3 = np.array([[0.42, -0.10], [0.42, 0.12], [0.52, 0.01]])  # [3, 2]


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static environment settings (hashable; changing one recompiles)."""

    control_hz: float = 30.0
    substeps: int = 7
    ik_iters: int = 2
    ik_damping: float = 0.05
    cameras: tuple[render.CameraSpec, ...] = (
        render.CameraSpec("static", 64, 64),
        render.CameraSpec("wrist", 64, 64),
    )
    render_images: bool = True
    workspace_lo: tuple[float, float, float] = (-0.10, -0.60, -0.10)
    workspace_hi: tuple[float, float, float] = (0.80, 0.60, 0.60)
    solver_iterations: int = 6
    max_contact_points: int = 32
    wall_contacts: bool = False  # blocks vs drawer walls and door (scene.WALL_GEOMS); slower
    # Domain randomisation at reset (0 = off).
    colour_jitter: float = 0.0
    light_jitter: float = 0.0
    cam_pos_jitter: float = 0.0
    cam_rot_jitter: float = 0.0
    # An evaluation setting (settings.SETTINGS): "simple" is the world as trained.
    setting: str = "simple"

    @property
    def timestep(self) -> float:
        return 1.0 / (self.control_hz * self.substeps)


class ResetSpec(NamedTuple):
    """What to lay out (int32 leaves; batch them for reset_batch).

    variant: 0..3 = A..D; led, lightbulb: 0/1; slider_left: 1 = door left (0.28), 0 = right;
    drawer_open: 1 = open (0.22); block_place [3] (red, blue, pink): PLACE_* codes; seed: yaw seed.
    """

    variant: jax.Array
    led: jax.Array
    lightbulb: jax.Array
    slider_left: jax.Array
    drawer_open: jax.Array
    block_place: jax.Array
    seed: jax.Array


def make_spec(
    variant="D",
    led=0,
    lightbulb=0,
    slider="right",
    drawer="closed",
    red="table",
    blue="table",
    pink="slider_left",
    seed=0,
) -> ResetSpec:
    """A ResetSpec from CALVIN's symbolic names (see calvin.md's evaluation initial states)."""
    places = {
        "table": PLACE_TABLE,
        "slider_right": PLACE_SLIDER_RIGHT,
        "slider_left": PLACE_SLIDER_LEFT,
        "drawer": PLACE_DRAWER,
    }
    for name, value, ok in (
        ("slider", slider, ("left", "right")),
        ("drawer", drawer, ("open", "closed")),
        ("red", red, places),
        ("blue", blue, places),
        ("pink", pink, places),
    ):
        if value not in ok:
            raise ValueError(f"ResetSpec.{name}={value!r}; expected one of {tuple(ok)}")
    v = scene.VARIANTS.index(variant) if isinstance(variant, str) else int(variant)
    return ResetSpec(
        variant=jnp.int32(v),
        led=jnp.int32(led),
        lightbulb=jnp.int32(lightbulb),
        slider_left=jnp.int32(slider == "left"),
        drawer_open=jnp.int32(drawer == "open"),
        block_place=jnp.array([places[red], places[blue], places[pink]], jnp.int32),
        seed=jnp.int32(seed),
    )


class EnvState(NamedTuple):
    """Everything about one world (a pytree; batch leaves to batch worlds)."""

    data: mjx.Data
    variant: jax.Array  # int32
    target_pos: jax.Array  # [3] TCP target, world
    target_euler: jax.Array  # [3] TCP target orientation, euler xyz
    q_target: jax.Array  # [7] last IK solution (the arm's position targets)
    gripper_action: jax.Array  # float32, -1 close / +1 open
    led: jax.Array  # float32 0/1
    lightbulb: jax.Array  # float32 0/1
    button_pressed: jax.Array  # bool, button past the middle at the last substep
    step_count: jax.Array  # int32 control steps since reset
    invalid_actions: jax.Array  # int32 action components that were NaN/inf
    render_params: render.RenderParams


class Obs(NamedTuple):
    """rgb_* uint8 [H, W, 3], depth_* float32 [H, W], seg_* int32 [H, W] per camera (dicts keyed
    by camera name), robot_obs [15], scene_obs [24]."""

    rgb: dict
    depth: dict
    seg: dict
    robot_obs: jax.Array
    scene_obs: jax.Array


# ------------------------------------------------------------------------------------------
# Rotations (pybullet's euler convention: R = Rz(yaw) Ry(pitch) Rx(roll)).


def euler_to_mat(e):
    """[3] euler xyz -> [3, 3]."""
    cr, sr = jnp.cos(e[0]), jnp.sin(e[0])
    cp, sp = jnp.cos(e[1]), jnp.sin(e[1])
    cy, sy = jnp.cos(e[2]), jnp.sin(e[2])
    return jnp.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def mat_to_euler(r):
    """[..., 3, 3] -> [..., 3] euler xyz (pitch in [-pi/2, pi/2])."""
    roll = jnp.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = jnp.arcsin(jnp.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(r[..., 1, 0], r[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)


def quat_to_euler(q):
    """[..., 4] (w x y z) -> [..., 3] euler xyz."""
    return mat_to_euler(robot.quat_to_mat(q))


# ------------------------------------------------------------------------------------------


def sanitize_action(action, previous_gripper):
    """[7] raw action -> ([7] clipped, finite action, gripper command +-1, #invalid components)."""
    action = jnp.asarray(action, jnp.float32)
    finite = jnp.isfinite(action)
    clean = jnp.clip(jnp.where(finite, action, 0.0), -1.0, 1.0)
    gripper = jnp.where(finite[6], jnp.where(clean[6] > 0, 1.0, -1.0), previous_gripper)
    return clean, gripper, jnp.sum(~finite).astype(jnp.int32)


def led_update(led, was_pressed, button_q):
    """The button -> LED wiring: toggle on each press edge (travel past the middle).

    Returns (led, pressed). Level-holding the button does nothing; release and press again
    toggles again.
    """
    pressed = button_q > 0.5 * scene.BUTTON_TRAVEL
    return jnp.where(pressed & ~was_pressed, 1.0 - led, led), pressed


def lightbulb_from_switch(switch_q):
    """The switch -> lightbulb wiring: on while the switch is past the middle of its range."""
    return (switch_q > 0.5 * scene.SWITCH_RANGE).astype(jnp.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """A compiled desk world: static model pieces + the pure functions over them."""

    config: EnvConfig
    model: mjx.Model  # variant D's fields; per-world fields come from `variant_fields`
    variant_fields: dict  # field name -> [4, ...] stacked over variants A..D
    index: scene.SceneIndex
    data0: mjx.Data  # template data (shapes and contact layout)
    textures: jax.Array  # [4, G, 3] desk stripe texture per variant
    block_half: jax.Array  # [4, 3, 3] block half sizes per variant
    layout: jax.Array  # [4, 3] drawer_y, cabinet_y, unused per variant
    camera_ids: tuple[int, ...]
    setting: settings.Setting  # what config.setting names
    setting_geoms: settings.Geoms
    distractor_spots: jax.Array  # [4, S, 2] desk xy a distractor may stand on, per variant

    # -- model per world ------------------------------------------------------------------
    def model_for(self, variant) -> mjx.Model:
        """The mjx.Model of one world's variant (traced index; fields gathered from stacks)."""
        return self.model.replace(**{k: v[variant] for k, v in self.variant_fields.items()})

    # -- reset ----------------------------------------------------------------------------
    def layout_qpos(self, spec: ResetSpec, qpos0):
        """Concrete qpos [nq] for a symbolic spec (calvin.md's "Concrete layout")."""
        idx, v = self.index, spec.variant
        q = qpos0
        q = q.at[idx.arm_qpos].set(jnp.asarray(robot.READY_QPOS, jnp.float32))
        q = q.at[idx.finger_qpos].set(robot.FINGER_TRAVEL)
        drawer = DRAWER_OPEN * spec.drawer_open
        fixtures = jnp.stack(
            [SLIDER_LEFT * spec.slider_left, drawer, 0.0, SWITCH_ON * spec.lightbulb]
        ).astype(jnp.float32)
        q = q.at[idx.fixture_qpos].set(fixtures)
        drawer_y, cabinet_y = self.layout[v, 0], self.layout[v, 1]
        half = self.block_half[v]  # [3, 3]
        on_table = spec.block_place == PLACE_TABLE
        slot = jnp.cumsum(on_table) - 1  # red first, then blue, then pink
        table_xy = jnp.asarray(TABLE_SLOTS3, jnp.float32)[jnp.clip(slot, 0, 2)]
        shelf_y = cabinet_y + jnp.where(
            spec.block_place == PLACE_SLIDER_LEFT, scene.SHELF_SPOT_Y, -scene.SHELF_SPOT_Y
        )
        shelf_xy = jnp.stack([jnp.full(3, scene.CABINET_X), shelf_y], -1)
        drawer_x = scene.DESK_X[0] + 0.5 * scene.DRAWER_DEPTH - drawer
        # Blocks in the drawer sit side by side along y.
        drawer_xy = jnp.stack([jnp.full(3, drawer_x), drawer_y + jnp.array([-0.06, 0.0, 0.06])], -1)
        place = spec.block_place[:, None]
        xy = jnp.where(
            place == PLACE_TABLE, table_xy, jnp.where(place == PLACE_DRAWER, drawer_xy, shelf_xy)
        )
        floor = jnp.where(
            spec.block_place == PLACE_TABLE,
            0.0,
            jnp.where(spec.block_place == PLACE_DRAWER, scene.DRAWER_BOTTOM_Z, scene.SHELF_Z),
        )
        # 0.2 mm into the support: MJX box contacts report nothing for a gap, so a block set
        # down just above its support would have no contact (and fail the task checks) at reset.
        z = floor + half[:, 2] - 2e-4
        key = jax.random.PRNGKey(spec.seed)
        yaw = jnp.pi / 2 + jax.random.uniform(key, (3,), minval=-jnp.pi / 8, maxval=jnp.pi / 8)
        quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(3), jnp.zeros(3), jnp.sin(yaw / 2)], -1)
        pose = jnp.concatenate([xy, z[:, None], quat], -1)  # [3, 7]
        cols = idx.block_qpos[:, None] + np.arange(7)[None, :]
        return q.at[cols].set(pose)

    def reset(self, key, spec: ResetSpec) -> EnvState:
        """A world laid out from `spec`, robot at the ready pose; `key` draws the render DR."""
        m = self.model_for(spec.variant)
        qpos = self.layout_qpos(spec, m.qpos0)
        ctrl = (
            jnp.zeros(self.model.nu)
            .at[self.index.arm_actuators]
            .set(jnp.asarray(robot.READY_QPOS, jnp.float32))
        )
        ctrl = ctrl.at[self.index.gripper_actuator].set(robot.FINGER_TRAVEL)
        cfg = self.config
        rp = render.randomize_render_params(
            key,
            self.model.ngeom,
            self.model.ncam,
            cfg.colour_jitter,
            cfg.light_jitter,
            cfg.cam_pos_jitter,
            cfg.cam_rot_jitter,
        )._replace(texture=self.textures[spec.variant])
        d = self.data0.replace(
            qpos=qpos,
            qvel=jnp.zeros_like(self.data0.qvel),
            ctrl=ctrl,
            time=jnp.zeros_like(self.data0.time),
        )
        if self.setting.name != "simple":  # its own key: simple worlds stay as they were
            rp, mocap = settings.apply_at_reset(
                self.setting,
                self.setting_geoms,
                jax.random.fold_in(key, 41),
                spec.variant,
                rp,
                render.geom_albedo(m),
                self.distractor_spots,
            )
            if mocap is not None:
                ids = np.asarray(self.setting_geoms.distractor_mocap)
                d = d.replace(
                    mocap_pos=d.mocap_pos.at[ids].set(mocap[0]),
                    mocap_quat=d.mocap_quat.at[ids].set(mocap[1]),
                )
        d = mjx.forward(m, d)
        tcp_pos, tcp_rot = robot.fk(jnp.asarray(robot.READY_QPOS, jnp.float32))
        return EnvState(
            data=d,
            variant=jnp.asarray(spec.variant, jnp.int32),
            target_pos=tcp_pos,
            target_euler=mat_to_euler(tcp_rot),
            q_target=jnp.asarray(robot.READY_QPOS, jnp.float32),
            gripper_action=jnp.float32(1.0),
            led=jnp.asarray(spec.led, jnp.float32),
            lightbulb=jnp.asarray(spec.lightbulb, jnp.float32),
            button_pressed=jnp.bool_(False),
            step_count=jnp.int32(0),
            invalid_actions=jnp.int32(0),
            render_params=rp,
        )

    # -- step -----------------------------------------------------------------------------
    def joint_targets(self, q_prev, target_pos, target_euler):
        """DLS IK: `ik_iters` steps from q_prev [7] toward the target pose -> q [7]."""
        target_rot = euler_to_mat(target_euler)
        q = q_prev
        for _ in range(self.config.ik_iters):
            q = robot.ik_step(
                q,
                target_pos,
                target_rot,
                damping=self.config.ik_damping,
                posture=jnp.asarray(robot.READY_QPOS, jnp.float32),
            )
        return q

    def step(self, state: EnvState, action) -> EnvState:
        """One control step: relative action [7] -> new state (physics substeps inside)."""
        cfg, idx = self.config, self.index
        a, gripper, n_bad = sanitize_action(action, state.gripper_action)
        target_pos = jnp.clip(
            state.target_pos + POS_SCALE * a[:3],
            jnp.asarray(cfg.workspace_lo),
            jnp.asarray(cfg.workspace_hi),
        )
        target_euler = wrap_pi(state.target_euler + ROT_SCALE * a[3:6])
        q = self.joint_targets(state.q_target, target_pos, target_euler)
        ctrl = state.data.ctrl.at[idx.arm_actuators].set(q)
        ctrl = ctrl.at[idx.gripper_actuator].set(jnp.where(gripper > 0, robot.FINGER_TRAVEL, 0.0))
        m = self.model_for(state.variant)
        button_adr = int(idx.fixture_qpos[2])

        def substep(carry, _):
            d, led, was_pressed = carry
            d = mjx.step(m, d.replace(ctrl=ctrl))
            led, pressed = led_update(led, was_pressed, d.qpos[button_adr])
            return (d, led, pressed), None

        (d, led, pressed), _ = jax.lax.scan(
            substep, (state.data, state.led, state.button_pressed), None, length=cfg.substeps
        )
        switch = d.qpos[int(idx.fixture_qpos[3])]
        lightbulb = lightbulb_from_switch(switch)
        return state._replace(
            data=d,
            target_pos=target_pos,
            target_euler=target_euler,
            q_target=q,
            gripper_action=gripper,
            led=led,
            lightbulb=lightbulb,
            button_pressed=pressed,
            step_count=state.step_count + 1,
            invalid_actions=state.invalid_actions + n_bad,
        )

    # -- observe --------------------------------------------------------------------------
    def robot_obs(self, state: EnvState):
        """[15] see the module docstring."""
        d, idx = state.data, self.index
        tcp_pos = d.site_xpos[idx.tcp_site]
        tcp_euler = mat_to_euler(d.site_xmat[idx.tcp_site].reshape(3, 3))
        width = jnp.sum(d.qpos[idx.finger_qpos])[None]
        return jnp.concatenate(
            [tcp_pos, tcp_euler, width, d.qpos[idx.arm_qpos], state.gripper_action[None]]
        )

    def scene_obs(self, state: EnvState):
        """[24] see the module docstring."""
        d, idx = state.data, self.index
        cols = idx.block_qpos[:, None] + np.arange(7)[None, :]
        pose = d.qpos[cols]  # [3, 7]
        blocks = jnp.concatenate([pose[:, :3], quat_to_euler(pose[:, 3:])], -1).reshape(-1)
        return jnp.concatenate(
            [d.qpos[idx.fixture_qpos], state.lightbulb[None], state.led[None], blocks]
        )

    def render_state(self, state: EnvState):
        """Per camera name: (rgb [H, W, 3] uint8, depth [H, W], seg [H, W])."""
        m = self.model_for(state.variant)
        idx = self.index
        albedo = render.geom_albedo(m)
        led_rgb = jnp.where(
            state.led > 0.5, jnp.array([0.2, 1.0, 0.25]), jnp.array([0.05, 0.22, 0.05])
        )
        bulb_rgb = jnp.where(
            state.lightbulb > 0.5, jnp.array([1.0, 0.92, 0.35]), jnp.array([0.35, 0.33, 0.2])
        )
        albedo = albedo.at[idx.led_geom].set(led_rgb).at[idx.bulb_geom].set(bulb_rgb)
        emissive = jnp.zeros(self.model.ngeom)
        emissive = emissive.at[idx.led_geom].set(state.led).at[idx.bulb_geom].set(state.lightbulb)
        out = {}
        for cam_id, spec in zip(self.camera_ids, self.config.cameras, strict=True):
            out[spec.name] = render.render_camera(
                m,
                state.data,
                cam_id,
                spec,
                state.render_params,
                albedo=albedo,
                emissive=emissive,
            )
        return out

    def observe(self, state: EnvState) -> Obs:
        images = self.render_state(state) if self.config.render_images else {}
        return Obs(
            rgb={k: v[0] for k, v in images.items()},
            depth={k: v[1] for k, v in images.items()},
            seg={k: v[2] for k, v in images.items()},
            robot_obs=self.robot_obs(state),
            scene_obs=self.scene_obs(state),
        )

    # -- batched, jitted ------------------------------------------------------------------
    @functools.cached_property
    def reset_batch(self):
        return jax.jit(jax.vmap(self.reset))

    @functools.cached_property
    def step_batch(self):
        return jax.jit(jax.vmap(self.step))

    @functools.cached_property
    def observe_batch(self):
        return jax.jit(jax.vmap(self.observe))


def make_env(config: EnvConfig | None = None) -> Env:
    """Compile the four variants and build the Env (a few seconds; no JAX tracing yet)."""
    config = EnvConfig() if config is None else config
    setting = settings.get(config.setting)
    specs = [setting.variant(v) for v in scene.VARIANTS]
    kw = dict(
        timestep=config.timestep,
        solver_iterations=config.solver_iterations,
        max_contact_points=config.max_contact_points,
        wall_contacts=config.wall_contacts,
        extra_bodies=settings.distractor_xml(setting.distractors),
    )
    models = [scene.build_model(v, **kw) for v in specs]
    mxs = [mjx.put_model(m) for m in models]
    fields = {}
    for f in dataclasses.fields(mxs[0]):
        vals = [getattr(mx, f.name) for mx in mxs]
        if not isinstance(vals[0], jax.Array):
            continue
        if any(
            v.shape != vals[0].shape or not np.array_equal(np.asarray(v), np.asarray(vals[0]))
            for v in vals[1:]
        ):
            fields[f.name] = jnp.stack(vals)
    base = models[3]
    idx = scene.scene_index(base)
    d = mujoco.MjData(base)
    mujoco.mj_forward(base, d)
    layout = np.array([[v.drawer_y, v.cabinet_y, 0.0] for v in specs], np.float32)
    cam_ids = []
    for spec in config.cameras:
        cid = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_CAMERA, spec.name)
        if cid < 0:
            raise ValueError(
                f"EnvConfig.cameras: no camera {spec.name!r}; the model has "
                f"{[base.camera(i).name for i in range(base.ncam)]}"
            )
        cam_ids.append(cid)
    return Env(
        config=config,
        model=mxs[3],
        variant_fields=fields,
        index=idx,
        data0=mjx.put_data(base, d),
        textures=jnp.stack(
            [jnp.asarray(scene.geom_textures(m, v)) for m, v in zip(models, specs, strict=True)]
        ),
        block_half=jnp.asarray(np.stack([scene.block_half_sizes(v) for v in specs]), jnp.float32),
        layout=jnp.asarray(layout),
        camera_ids=tuple(cam_ids),
        setting=setting,
        setting_geoms=_setting_geoms(base, idx, setting),
        distractor_spots=jnp.asarray(np.stack([settings.distractor_spots(v) for v in specs])),
    )


def _setting_geoms(
    m: mujoco.MjModel, idx: scene.SceneIndex, setting: settings.Setting
) -> settings.Geoms:
    def gid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    names = [f"distractor_{k}" for k in range(setting.distractors)]
    return settings.Geoms(
        desk=idx.desk_geom,
        floor=gid("floor"),
        distractors=tuple(gid(n) for n in names),
        distractor_mocap=tuple(
            int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)]) for n in names
        ),
        static_camera=idx.static_camera,
    )
