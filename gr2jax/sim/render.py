"""A ray-cast camera in pure JAX: one ray per pixel against every rendered geom (`raycast.py`,
which matches `mjx.ray` but fuses on the GPU), vmapped over worlds.

Outputs per camera: RGB uint8 [H, W, 3], depth float32 [H, W] (distance along the camera's
optical axis, metres; `FAR` where a ray hits nothing) and segmentation int32 [H, W] (the hit
geom id, -1 for background).

Shading: geom albedo (material rgba, else geom rgba) x per-geom gain (colour jitter) x an
optional stripe texture (the desk's variant "texture"), lit by one directional light (Lambert)
plus ambient and a weak headlight. Normals come from the hit point in the hit geom's own frame
(analytic per primitive type) rather than from finite differences of the depth image: the same
cost, no seams at depth discontinuities, and correct on one-pixel-wide objects at 64 x 64.
No shadows or reflections. Emissive geoms (the LED and lightbulb when on) skip shading.

Rays only see geom group 1 (the renderable group in scene.py): cost grows with pixels x geoms.
At 64 x 64 the default tokenizer's 4x downsampling gives 16 x 16 codes per view (8 x 8 GR-2 tokens).

Domain randomisation and the evaluation settings (settings.py) enter through `RenderParams` (per
world, a pytree): colour gains per geom, the light direction, a per-camera position offset and
rotation (axis-angle), each geom's stripe texture and checker pattern, and the background colour.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.sim import raycast
from gr2jax.sim._mjx import mjx

FAR = 10.0
RENDER_GROUPS = (False, True, False, False, False, False)
BACKGROUND_RGB = (0.62, 0.66, 0.72)
AMBIENT, DIFFUSE, HEADLIGHT = 0.35, 0.6, 0.15
DEFAULT_LIGHT_DIR = (-0.25, 0.3, -0.92)  # direction the light travels (world)

_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = 0, 2, 3, 4, 5, 6


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """One camera to render: its MJCF name and resolution (pixels)."""

    name: str
    width: int = 64
    height: int = 64


class RenderParams(NamedTuple):
    """Per-world rendering parameters (domain-randomisation hooks).

    rgb_gain [G, 3] multiplies each geom's albedo; light_dir [3] is the direction the light
    travels; cam_pos_offset [C, 3] (world, metres) and cam_rot_offset [C, 3] (axis-angle in the
    camera frame, radians) perturb each model camera. texture [G, 3] is each geom's stripe
    (amplitude, cycles/m along local x, along local y: the desk's variant texture), checker
    [G, 2] a checkerboard (amplitude, squares/m; zero in every training variant) and
    background_rgb [3] the colour where a ray hits nothing.
    """

    rgb_gain: jax.Array
    light_dir: jax.Array
    cam_pos_offset: jax.Array
    cam_rot_offset: jax.Array
    texture: jax.Array
    checker: jax.Array
    background_rgb: jax.Array


def default_render_params(ngeom: int, ncam: int) -> RenderParams:
    """No randomisation: unit gains, the default light, cameras where the model puts them, no
    texture or checker, the default background (a world's texture comes from its variant)."""
    return RenderParams(
        rgb_gain=jnp.ones((ngeom, 3), jnp.float32),
        light_dir=jnp.asarray(DEFAULT_LIGHT_DIR, jnp.float32) / np.linalg.norm(DEFAULT_LIGHT_DIR),
        cam_pos_offset=jnp.zeros((ncam, 3), jnp.float32),
        cam_rot_offset=jnp.zeros((ncam, 3), jnp.float32),
        texture=jnp.zeros((ngeom, 3), jnp.float32),
        checker=jnp.zeros((ngeom, 2), jnp.float32),
        background_rgb=jnp.asarray(BACKGROUND_RGB, jnp.float32),
    )


def with_jitter(base: RenderParams, jittered: RenderParams) -> RenderParams:
    """base with jittered's domain randomisation on top: gains multiply, camera offsets add, the
    light is jittered's. A world's textures, checker and background (its variant's and its
    setting's) stay base's; on base = default_render_params the result is jittered itself."""
    return base._replace(
        rgb_gain=base.rgb_gain * jittered.rgb_gain,
        light_dir=jittered.light_dir,
        cam_pos_offset=base.cam_pos_offset + jittered.cam_pos_offset,
        cam_rot_offset=base.cam_rot_offset + jittered.cam_rot_offset,
    )


def randomize_render_params(
    key,
    ngeom: int,
    ncam: int,
    colour_jitter: float = 0.1,
    light_jitter: float = 0.3,
    cam_pos_jitter: float = 0.01,
    cam_rot_jitter: float = 0.02,
) -> RenderParams:
    """Sample RenderParams: gains 1 +- colour_jitter (uniform, per geom and channel), the light
    direction tilted by ~light_jitter rad, camera offsets ~N(0, jitter^2) per axis."""
    k_gain, k_light, k_pos, k_rot = jax.random.split(key, 4)
    base = default_render_params(ngeom, ncam)
    gain = 1.0 + colour_jitter * jax.random.uniform(k_gain, (ngeom, 3), minval=-1.0, maxval=1.0)
    light = base.light_dir + light_jitter * jax.random.normal(k_light, (3,))
    light = light.at[2].set(-jnp.abs(light[2]) - 0.2)  # keep the light coming from above
    return base._replace(
        rgb_gain=gain,
        light_dir=light / jnp.linalg.norm(light),
        cam_pos_offset=cam_pos_jitter * jax.random.normal(k_pos, (ncam, 3)),
        cam_rot_offset=cam_rot_jitter * jax.random.normal(k_rot, (ncam, 3)),
    )


def _rodrigues(v):
    """Axis-angle [3] -> rotation matrix [3, 3]."""
    angle = jnp.sqrt(jnp.sum(v * v) + 1e-12)
    k = v / angle
    kx = jnp.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return jnp.eye(3) + jnp.sin(angle) * kx + (1 - jnp.cos(angle)) * kx @ kx


def pixel_directions(width: int, height: int, fovy_deg) -> jax.Array:
    """Unit ray directions in the camera frame (MuJoCo: look along -z, x right, y up).

    Returns [H, W, 3]; pixel centres, row 0 at the top of the image.
    """
    f = 0.5 * height / jnp.tan(jnp.deg2rad(fovy_deg) / 2)
    u = (np.arange(width) + 0.5 - width / 2).astype(np.float32)
    v = (np.arange(height) + 0.5 - height / 2).astype(np.float32)
    uu, vv = np.meshgrid(u, v)
    dirs = jnp.stack([uu / f, -vv / f, -jnp.ones_like(uu)], axis=-1)
    return dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)


def camera_rays(m: mjx.Model, d: mjx.Data, cam_id: int, spec: CameraSpec, params: RenderParams):
    """Ray origin [3], world directions [H, W, 3] and camera-frame directions [H, W, 3]."""
    rot = d.cam_xmat[cam_id] @ _rodrigues(params.cam_rot_offset[cam_id])
    origin = d.cam_xpos[cam_id] + params.cam_pos_offset[cam_id]
    local = pixel_directions(spec.width, spec.height, m.cam_fovy[cam_id])
    return origin, _rotate(rot, local), local


def _rotate(rot, v):
    """rot [..., 3, 3] applied to v [..., 3], written out elementwise: under vmap a matmul with
    a contraction of 3 becomes a batched GEMM that the GPU runs far below its peak."""
    return jnp.stack([jnp.sum(rot[..., i, :] * v, -1) for i in range(3)], -1)


def _rotate_transposed(rot, v):
    """rot^T v for rot [..., 3, 3] and v [..., 3] (world to local)."""
    return jnp.stack([jnp.sum(rot[..., :, i] * v, -1) for i in range(3)], -1)


def geom_visible(m: mjx.Model) -> jax.Array:
    """[G] bool: geoms with a non-transparent colour (the rule `mjx.ray` applies)."""
    matid = jnp.asarray(m.geom_matid)  # may be traced if variants ever differ in materials
    rgba_alpha = jnp.asarray(m.geom_rgba)[:, 3]
    mat_alpha = jnp.asarray(m.mat_rgba)[jnp.maximum(matid, 0), 3]
    return jnp.where(matid >= 0, mat_alpha != 0, rgba_alpha != 0)


def geom_albedo(m: mjx.Model) -> jax.Array:
    """[G, 3] base colour of every geom: its material's rgba, else its own."""
    matid = jnp.asarray(m.geom_matid)
    mat = jnp.asarray(m.mat_rgba)[jnp.maximum(matid, 0), :3]
    return jnp.where((matid >= 0)[:, None], mat, jnp.asarray(m.geom_rgba)[:, :3])


def _local_normals(gtype, size, p):
    """Outward normal at local hit points p [N, 3] of geoms of type gtype [N], size [N, 3]."""
    box_axis = jnp.argmax(jnp.abs(p) / jnp.maximum(size, 1e-6), axis=-1)
    n_box = jax.nn.one_hot(box_axis, 3) * jnp.sign(p)
    half = size[:, 1:2]
    n_capsule = p - jnp.concatenate(
        [jnp.zeros_like(p[:, :2]), jnp.clip(p[:, 2:3], -half, half)], axis=-1
    )
    on_cap = jnp.abs(p[:, 2:3]) >= half - 1e-4
    n_cyl = jnp.where(
        on_cap, jnp.array([0.0, 0.0, 1.0]) * jnp.sign(p), p * jnp.array([1.0, 1.0, 0.0])
    )
    n_ellipsoid = p / jnp.maximum(size, 1e-6) ** 2
    n_plane = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), p.shape)
    t = gtype[:, None]
    n = jnp.where(t == _BOX, n_box, p)  # sphere: p itself
    n = jnp.where(t == _CAPSULE, n_capsule, n)
    n = jnp.where(t == _CYLINDER, n_cyl, n)
    n = jnp.where(t == _ELLIPSOID, n_ellipsoid, n)
    n = jnp.where(t == _PLANE, n_plane, n)
    return n / (jnp.linalg.norm(n, axis=-1, keepdims=True) + 1e-9)


def render_camera(
    m: mjx.Model,
    d: mjx.Data,
    cam_id: int,
    spec: CameraSpec,
    params: RenderParams,
    albedo=None,
    emissive=None,
):
    """Render one camera of one world.

    albedo [G, 3] overrides the model colours (e.g. LED on/off), emissive [G] in [0, 1] mixes in
    unshaded colour; textures, checker and background come from params.
    Returns rgb uint8 [H, W, 3], depth float32 [H, W], seg int32 [H, W].
    """
    origin, dirs, local = camera_rays(m, d, cam_id, spec, params)
    flat = dirs.reshape(-1, 3)
    by_type = raycast.select_geoms(m.geom_type, m.geom_group, RENDER_GROUPS)
    dist, gid = raycast.cast(
        by_type, m.geom_size, d.geom_xpos, d.geom_xmat, geom_visible(m), origin, flat
    )
    hit = gid >= 0
    g = jnp.maximum(gid, 0)
    dist = jnp.where(hit, dist, FAR)
    point = origin + dist[:, None] * flat
    xmat, xpos = d.geom_xmat[g], d.geom_xpos[g]
    p_local = _rotate_transposed(xmat, point - xpos)
    n_local = _local_normals(jnp.asarray(m.geom_type)[g], jnp.asarray(m.geom_size)[g], p_local)
    normal = _rotate(xmat, n_local)
    normal = jnp.where(jnp.sum(normal * flat, -1, keepdims=True) > 0, -normal, normal)

    base = geom_albedo(m) if albedo is None else albedo
    colour = base[g] * params.rgb_gain[g]
    tex = params.texture[g]
    phase = 2 * jnp.pi * (tex[:, 1] * p_local[:, 0] + tex[:, 2] * p_local[:, 1])
    colour = colour * (1.0 + tex[:, 0:1] * jnp.sin(phase)[:, None])
    amp, squares = params.checker[g, 0:1], params.checker[g, 1]
    cell = jnp.floor(squares * p_local[:, 0]) + jnp.floor(squares * p_local[:, 1])
    colour = colour * (1.0 + amp * jnp.where(jnp.mod(cell, 2.0) > 0.5, 1.0, -1.0)[:, None])
    lambert = jnp.maximum(0.0, -jnp.sum(normal * params.light_dir, -1))
    head = jnp.maximum(0.0, -jnp.sum(normal * flat, -1))
    shade = AMBIENT + DIFFUSE * lambert + HEADLIGHT * head
    if emissive is not None:
        e = emissive[g]
        shade = shade * (1 - e) + e
    rgb = jnp.where(hit[:, None], colour * shade[:, None], params.background_rgb)
    rgb = jnp.clip(rgb * 255.0 + 0.5, 0, 255).astype(jnp.uint8)
    # Depth along the optical axis (what a depth camera reports), not along the ray.
    depth = jnp.where(hit, dist * -local.reshape(-1, 3)[:, 2], FAR)
    shape = (spec.height, spec.width)
    return (
        rgb.reshape(*shape, 3),
        depth.reshape(shape).astype(jnp.float32),
        jnp.where(hit, gid, -1).reshape(shape).astype(jnp.int32),
    )
