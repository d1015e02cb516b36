"""Ray casting against MuJoCo primitive geoms, written for the GPU: every (pixel, geom) test is
plain elementwise arithmetic on [P, G] arrays, reduced with one argmin over geoms.

Why not `mjx.ray` vmapped over pixels: it rotates the ray into each geom's frame with a tiny
matrix product per pixel (under vmap a batched [3, 3] dot_general, which the GPU runs as
memory-bound GEMMs) and tests boxes with index gathers; both break XLA's fusion, so the
intermediate [worlds, pixels, geoms, ...] arrays go through HBM. Here the ray's local origin is
computed once per geom (all rays of a camera share it), the local directions are written out
component by component, and the per-type tests use only where/min/max, so XLA can fuse the whole
test-and-reduce into one kernel. Results match `mjx.ray` (tests compare both, and the primitive
tests against MuJoCo's own C `mj_ray`).

Supported geom types: plane, sphere, capsule, ellipsoid, cylinder, box. Two differences from
`mjx.ray`: meshes and height fields in the rendered groups raise at trace time (`mjx.ray` casts
against meshes; our scene uses primitives only), and an empty `groups` shows nothing (`mjx.ray`
reads an empty geomgroup as "all groups").
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

PLANE, HFIELD, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX, MESH = 0, 1, 2, 3, 4, 5, 6, 7
SUPPORTED = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
_MINVAL = 1e-15  # mujoco.mjMINVAL
_TYPE_NAMES = {HFIELD: "hfield", MESH: "mesh"}


def _safe_inverse(x):
    small = jnp.abs(x) < _MINVAL
    return 1.0 / jnp.where(small, jnp.where(x < 0, -_MINVAL, _MINVAL), x)


def _quadratic(a, b, c):
    """Smallest root x >= 0 of a x^2 + 2 b x + c = 0, else inf (as MuJoCo's ray_quad)."""
    det = b * b - a * c
    root = jnp.sqrt(jnp.maximum(det, 0.0))
    inv_a = _safe_inverse(a)
    x0, x1 = (-b - root) * inv_a, (-b + root) * inv_a
    bad = det < _MINVAL
    x0 = jnp.where(bad | (x0 < 0), jnp.inf, x0)
    x1 = jnp.where(bad | (x1 < 0), jnp.inf, x1)
    return jnp.where(jnp.isinf(x0), x1, x0)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def ray_plane(size, o, d):
    """size, o, d: 3-tuples of broadcastable arrays (local frame). Returns the distance or inf."""
    x = -o[2] * _safe_inverse(d[2])
    valid = (d[2] <= -_MINVAL) & (x >= 0)
    for i in (0, 1):  # only inside the rendered rectangle (size <= 0: infinite)
        valid &= (size[i] <= 0) | (jnp.abs(o[i] + x * d[i]) <= size[i])
    return jnp.where(valid, x, jnp.inf)


def ray_sphere(size, o, d):
    return _quadratic(_dot(d, d), _dot(d, o), _dot(o, o) - size[0] * size[0])


def ray_ellipsoid(size, o, d):
    s = [_safe_inverse(size[i] * size[i]) for i in range(3)]
    sd = [s[i] * d[i] for i in range(3)]
    return _quadratic(_dot(sd, d), _dot(sd, o), _dot([s[i] * o[i] for i in range(3)], o) - 1.0)


def _side(size, o, d):
    """Round side of a capsule/cylinder of radius size[0], half-length size[1] along local z."""
    a = d[0] * d[0] + d[1] * d[1]
    b = d[0] * o[0] + d[1] * o[1]
    c = o[0] * o[0] + o[1] * o[1] - size[0] * size[0]
    x = _quadratic(a, b, c)
    finite = jnp.where(jnp.isinf(x), 0.0, x)  # no inf * 0 = NaN where the ray misses
    return jnp.where(jnp.isinf(x) | (jnp.abs(o[2] + finite * d[2]) > size[1]), jnp.inf, x)


def ray_capsule(size, o, d):
    x = _side(size, o, d)
    dd = _dot(d, d)
    r2 = size[0] * size[0]
    for sign in (1.0, -1.0):  # the half-sphere caps at z = +-size[1]
        dif = (o[0], o[1], o[2] - sign * size[1])
        det = _dot(d, dif) ** 2 - dd * (_dot(dif, dif) - r2)
        root = jnp.sqrt(jnp.maximum(det, 0.0))
        for r in (-root, root):
            xc = (-_dot(d, dif) + r) * _safe_inverse(dd)
            ok = (det >= _MINVAL) & (xc >= 0) & (sign * (o[2] + xc * d[2]) >= size[1])
            x = jnp.where(ok & (xc < x), xc, x)
    return x


def ray_cylinder(size, o, d):
    x = _side(size, o, d)
    inv = _safe_inverse(d[2])
    for sign in (1.0, -1.0):  # the flat caps
        xc = (sign * size[1] - o[2]) * inv
        px, py = o[0] + xc * d[0], o[1] + xc * d[1]
        ok = (xc >= 0) & (px * px + py * py <= size[0] * size[0]) & (jnp.abs(d[2]) >= _MINVAL)
        x = jnp.where(ok & (xc < x), xc, x)
    return x


def ray_box(size, o, d):
    """Slab test: the entry distance, or the exit distance from inside the box."""
    near, far = -jnp.inf, jnp.inf
    for i in range(3):
        inv = _safe_inverse(d[i])
        t1, t2 = (-size[i] - o[i]) * inv, (size[i] - o[i]) * inv
        near = jnp.maximum(near, jnp.minimum(t1, t2))
        far = jnp.minimum(far, jnp.maximum(t1, t2))
    hit = (near <= far) & (far >= 0)
    return jnp.where(hit, jnp.where(near >= 0, near, far), jnp.inf)


RAY_FUNCTIONS = {
    PLANE: ray_plane,
    SPHERE: ray_sphere,
    CAPSULE: ray_capsule,
    ELLIPSOID: ray_ellipsoid,
    CYLINDER: ray_cylinder,
    BOX: ray_box,
}


def select_geoms(geom_type: np.ndarray, geom_group: np.ndarray, groups: Sequence[bool]):
    """Static ids of the geoms rays can see, grouped by type: {type: int array}.

    groups: one flag per MuJoCo geom group (True = visible), as `mjx.ray`'s geomgroup.
    """
    geom_type, geom_group = np.asarray(geom_type), np.asarray(geom_group)
    flags = np.zeros(6, bool)
    flags[: len(groups)] = np.asarray(groups, bool)
    visible = flags[np.clip(geom_group, 0, 5)]
    bad = sorted({int(t) for t in geom_type[visible] if t not in SUPPORTED})
    if bad:
        names = [_TYPE_NAMES.get(t, str(t)) for t in bad]
        raise ValueError(
            f"raycast supports primitive geoms only {SUPPORTED}; rendered groups hold {names}"
        )
    return {t: np.nonzero(visible & (geom_type == t))[0] for t in SUPPORTED}


def cast(
    by_type: dict[int, np.ndarray],
    geom_size: jax.Array,
    geom_xpos: jax.Array,
    geom_xmat: jax.Array,
    geom_visible: jax.Array,
    origin: jax.Array,
    dirs: jax.Array,
):
    """Nearest hit of rays from one origin.

    by_type: from `select_geoms` (static); geom_size/xpos [G, 3], geom_xmat [G, 3, 3],
    geom_visible [G] bool (e.g. alpha > 0); origin [3]; dirs [P, 3] (world frame).
    Returns dist [P] (inf where nothing is hit) and geom id [P] (-1 where nothing is hit).
    """
    ids_all, dists = [], []
    dx, dy, dz = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]  # [P, 1] each
    for gtype, ids in by_type.items():
        if ids.size == 0:
            continue
        rot, pos = geom_xmat[ids], geom_xpos[ids]  # [g, 3, 3], [g, 3]
        rel = origin[None, :] - pos
        # R^T (origin - pos): once per geom, shared by every ray of the camera.
        o = tuple(jnp.sum(rot[:, :, i] * rel, -1)[None, :] for i in range(3))  # [1, g]
        d = tuple(
            dx * rot[None, :, 0, i] + dy * rot[None, :, 1, i] + dz * rot[None, :, 2, i]
            for i in range(3)
        )  # [P, g]
        size = tuple(geom_size[ids, i][None, :] for i in range(3))
        dist = RAY_FUNCTIONS[gtype](size, o, d)
        dists.append(jnp.where(geom_visible[ids][None, :], dist, jnp.inf))
        ids_all.append(ids)
    if not dists:
        return jnp.full(dirs.shape[0], jnp.inf), jnp.full(dirs.shape[0], -1, jnp.int32)
    dist = jnp.concatenate(dists, axis=1)  # [P, G_visible]
    ids = jnp.asarray(np.concatenate(ids_all), jnp.int32)
    best = jnp.argmin(dist, axis=1)
    nearest = jnp.take_along_axis(dist, best[:, None], axis=1)[:, 0]
    return nearest, jnp.where(jnp.isinf(nearest), -1, ids[best])
