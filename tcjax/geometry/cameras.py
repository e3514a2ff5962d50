"""Pinhole cameras with OpenCV-style distortion, in TotalCapture's convention ``x_cam = R @ X + t``.

X is in metres in the world (Vicon) frame; pixels follow OpenCV (centre of the top-left pixel at
(0, 0), u = column, v = row). The camera frame is OpenCV's: +z looks forward, +x to the image
right, +y down the image.

Every function takes ONE camera (leaves of shape ``()``, ``(5,)``, ``(3, 3)``, ``(3,)``); for a rig
of ``C`` stacked cameras use ``jax.vmap(fn, in_axes=(0, None))(cameras, points)``. The math matches
``cv2.projectPoints`` with ``rvec = cv2.Rodrigues(R)``, ``tvec = t``, ``K = [[fx,0,cx],[0,fy,cy],
[0,0,1]]`` and ``distCoeffs = dist``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

# Fixed-point iterations of undistort_points. OpenCV's default is 5; 20 takes the round trip
# project ∘ pixel_to_ray to float32 precision for the radial terms real rigs use (|k1| < 0.5).
UNDISTORT_ITERATIONS = 20


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Camera:
    """One calibrated camera, or C of them stacked along a leading axis (see ``stack_cameras``).

    Attributes:
      fx, fy: focal lengths, pixels. Shape () or (C,).
      cx, cy: principal point, pixels. Shape () or (C,).
      dist: OpenCV distortion (k1, k2, p1, p2, k3), acting on normalised coordinates. TotalCapture's
        single radial term ``x_d = x (1 + k r²)`` is k1 with the rest zero. Shape (5,) or (C, 5).
      R: world → camera rotation. Shape (3, 3) or (C, 3, 3).
      t: world → camera translation, metres. Shape (3,) or (C, 3).
      width, height: image size in pixels (static; equal for all stacked cameras).
    """

    fx: jax.Array
    fy: jax.Array
    cx: jax.Array
    cy: jax.Array
    dist: jax.Array
    R: jax.Array
    t: jax.Array
    width: int = dataclasses.field(metadata=dict(static=True), default=1920)
    height: int = dataclasses.field(metadata=dict(static=True), default=1080)


_LEAF_SHAPES = {"fx": (), "fy": (), "cx": (), "cy": (), "dist": (5,), "R": (3, 3), "t": (3,)}


def make_camera(
    fx: ArrayLike,
    fy: ArrayLike,
    cx: ArrayLike,
    cy: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    dist: ArrayLike | None = None,
    *,
    width: int = 1920,
    height: int = 1080,
    dtype: jnp.dtype = jnp.float32,
) -> Camera:
    """A single ``Camera`` from NumPy/Python values, shapes checked; ``dist=None`` means none.

    ``t`` is in metres and ``R`` is world → camera (``x_cam = R @ X + t``), as in TotalCapture's
    calibration.cal. Raises ValueError naming the argument whose shape is wrong.
    """
    values = dict(fx=fx, fy=fy, cx=cx, cy=cy, R=R, t=t, dist=np.zeros(5) if dist is None else dist)
    leaves = {}
    for name, shape in _LEAF_SHAPES.items():
        a = np.asarray(values[name], dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
        leaves[name] = jnp.asarray(a, dtype=dtype)
    if width < 2 or height < 2:
        raise ValueError(f"width, height: expected at least 2 pixels each, got {width}x{height}")
    return Camera(**leaves, width=int(width), height=int(height))


def camera_to_dict(cam: Camera) -> dict[str, np.ndarray | int]:
    """NumPy copy of a (single or stacked) camera: one entry per field, for files and records."""
    out: dict[str, np.ndarray | int] = {k: np.asarray(getattr(cam, k)) for k in _LEAF_SHAPES}
    out["width"], out["height"] = cam.width, cam.height
    return out


def camera_from_dict(d: Mapping[str, ArrayLike]) -> Camera:
    """Inverse of ``camera_to_dict``; a leading axis on every leaf gives a stacked camera."""
    missing = [k for k in (*_LEAF_SHAPES, "width", "height") if k not in d]
    if missing:
        raise ValueError(f"d: missing camera fields {missing}")
    leaves = {k: np.asarray(d[k]) for k in _LEAF_SHAPES}
    stacked = leaves["fx"].ndim == 1
    if stacked:
        cams = [
            make_camera(**{k: v[i] for k, v in leaves.items()}, width=int(d["width"]),
                        height=int(d["height"]))
            for i in range(leaves["fx"].shape[0])
        ]
        return stack_cameras(cams)
    return make_camera(**leaves, width=int(d["width"]), height=int(d["height"]))


def stack_cameras(cameras: Sequence[Camera]) -> Camera:
    """C single cameras → one ``Camera`` whose leaves have a leading axis of length C.

    Raises ValueError if the list is empty, a camera is already stacked, or image sizes differ
    (the PVH samples every view on one static image shape).
    """
    if len(cameras) == 0:
        raise ValueError("cameras: expected at least one camera, got an empty sequence")
    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) != 1:
        raise ValueError(f"cameras: all image sizes must be equal, got (width, height) {sizes}")
    for i, c in enumerate(cameras):
        _check_single(c, f"cameras[{i}]")
    leaves = {k: jnp.stack([getattr(c, k) for c in cameras]) for k in _LEAF_SHAPES}
    width, height = sizes.pop()
    return Camera(**leaves, width=width, height=height)


def num_cameras(cam: Camera) -> int:
    """Number of stacked cameras, or 0 for a single (unstacked) camera."""
    return 0 if jnp.ndim(cam.fx) == 0 else int(jnp.shape(cam.fx)[0])


def _check_single(cam: Camera, name: str = "cam") -> None:
    for k, shape in _LEAF_SHAPES.items():
        got = tuple(jnp.shape(getattr(cam, k)))
        if got != shape:
            raise ValueError(
                f"{name}.{k}: expected shape {shape} (one camera; vmap over stacked cameras), "
                f"got {got}"
            )


def _check_points(x: ArrayLike, name: str, dim: int) -> jax.Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (N, {dim}), got {x.shape}")
    return x


def _affine_columns(M: jax.Array, X_Nx3: jax.Array, t: jax.Array) -> list[jax.Array]:
    """The three columns of ``X @ Mᵀ + t`` as (N,) arrays, written out element by element.

    XLA:CPU (jax 0.10) runs a (N, 3) @ (3, 3) dot many times slower than these nine multiply-adds.
    """
    return [M[k, 0] * X_Nx3[:, 0] + M[k, 1] * X_Nx3[:, 1] + M[k, 2] * X_Nx3[:, 2] + t[k]
            for k in range(3)]


def world_to_camera(cam: Camera, X_Nx3: ArrayLike) -> jax.Array:
    """Camera-frame coordinates ``R @ X + t`` (N, 3), metres, of world points ``X_Nx3`` (metres)."""
    _check_single(cam)
    X = _check_points(X_Nx3, "X_Nx3", 3)
    return jnp.stack(_affine_columns(cam.R, X, cam.t), axis=-1)


def distort(dist: jax.Array, x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """OpenCV's 5-term distortion of normalised coordinates ``x, y`` (any equal shapes)."""
    k1, k2, p1, p2, k3 = (dist[i] for i in range(5))
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def project(cam: Camera, X_Nx3: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Pixels ``uv_Nx2`` (u = column, v = row) and depths ``depth_N`` (metres) of world points.

    Points with ``depth <= 0`` lie behind the camera; their pixels are computed anyway, as OpenCV
    does, and callers must mask them with ``depth``. A point at depth 0 gives inf/NaN pixels.
    """
    _check_single(cam)
    xc, yc, z = _affine_columns(cam.R, _check_points(X_Nx3, "X_Nx3", 3), cam.t)
    xd, yd = distort(cam.dist, xc / z, yc / z)
    uv = jnp.stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], axis=-1)
    return uv, z


def undistort_points(
    cam: Camera, uv_Nx2: ArrayLike, iterations: int = UNDISTORT_ITERATIONS
) -> jax.Array:
    """Undistorted normalised coordinates ``(x, y)`` (N, 2) of pixels ``uv_Nx2``.

    OpenCV's fixed-point iteration ``x ← (x_d − tangential(x)) / radial(x)``, a fixed number of
    times so it jit-compiles to a static loop. Inverts ``distort`` where it is monotone.
    """
    _check_single(cam)
    uv = _check_points(uv_Nx2, "uv_Nx2", 2)
    xd = (uv[:, 0] - cam.cx) / cam.fx
    yd = (uv[:, 1] - cam.cy) / cam.fy
    k1, k2, p1, p2, k3 = (cam.dist[i] for i in range(5))

    def step(_, xy):
        x, y = xy
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return (xd - dx) / radial, (yd - dy) / radial

    x, y = jax.lax.fori_loop(0, iterations, step, (xd, yd))
    return jnp.stack([x, y], axis=-1)


def camera_centre(cam: Camera) -> jax.Array:
    """Camera centre in the world ``−Rᵀ t`` (3,), metres."""
    _check_single(cam)
    return -cam.R.T @ cam.t


def pixel_to_ray(cam: Camera, uv_Nx2: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """World rays through pixels: ``origin_3`` (the camera centre) and unit ``directions_Nx3``.

    Every point ``origin + s · direction`` with ``s > 0`` projects back to ``uv`` (up to the
    accuracy of ``undistort_points``).
    """
    xy = undistort_points(cam, uv_Nx2)
    d_cam = jnp.concatenate([xy, jnp.ones_like(xy[:, :1])], axis=-1)
    d_world = d_cam @ cam.R  # Rᵀ d for each row
    return camera_centre(cam), d_world / jnp.linalg.norm(d_world, axis=-1, keepdims=True)


def scale_image(cam: Camera, sx: float, sy: float | None = None) -> Camera:
    """The camera of the same view resized by ``sx`` along u and ``sy`` (default ``sx``) along v.

    With pixel centres at integers, pixel edges sit at −0.5, so ``cx' = (cx + 0.5)·sx − 0.5``
    (likewise cy); focal lengths scale plainly. The new size is ``round(width·sx)`` ×
    ``round(height·sy)``; works on single and stacked cameras. Distortion is unchanged, because it
    acts on normalised coordinates.
    """
    sy = sx if sy is None else sy
    if sx <= 0 or sy <= 0:
        raise ValueError(f"sx, sy: expected positive scale factors, got {sx}, {sy}")
    return dataclasses.replace(
        cam,
        fx=cam.fx * sx,
        fy=cam.fy * sy,
        cx=(cam.cx + 0.5) * sx - 0.5,
        cy=(cam.cy + 0.5) * sy - 0.5,
        width=int(round(cam.width * sx)),
        height=int(round(cam.height * sy)),
    )


def look_at(
    position_3: ArrayLike, target_3: ArrayLike, up_3: ArrayLike = (0.0, 1.0, 0.0)
) -> tuple[jax.Array, jax.Array]:
    """``(R, t)`` of a camera at ``position_3`` looking at ``target_3`` with world ``up_3`` (+y).

    The camera's +z points at the target, its +x to the image right (``forward × up``) and its +y
    down the image, so ``up`` projects upwards. Gives NaN when ``up`` is parallel to the view.
    """
    p = _check_vector(position_3, "position_3")
    forward = _check_vector(target_3, "target_3") - p
    up = _check_vector(up_3, "up_3")
    z = forward / jnp.linalg.norm(forward)
    x = jnp.cross(z, up)
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    R = jnp.stack([x, y, z])
    return R, -R @ p


def _check_vector(v: ArrayLike, name: str) -> jax.Array:
    v = jnp.asarray(v, dtype=jnp.result_type(float))
    if v.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
    return v


# Interval helpers use pairwise minimum/maximum, not stack-then-reduce: XLA:CPU fuses a reduction
# over a stacked axis by re-evaluating every stacked operand per element, which compounds through
# the nested intervals below (many times slower when fused into a consumer).
def _min4(a, b, c, d):
    return jnp.minimum(jnp.minimum(a, b), jnp.minimum(c, d))


def _max4(a, b, c, d):
    return jnp.maximum(jnp.maximum(a, b), jnp.maximum(c, d))


def _interval_mul(a_lo, a_hi, b_lo, b_hi):
    p = (a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi)
    return _min4(*p), _max4(*p)


def _interval_scale(k, lo, hi):
    return jnp.minimum(k * lo, k * hi), jnp.maximum(k * lo, k * hi)


def _interval_square(lo, hi):
    sq_lo, sq_hi = lo * lo, hi * hi
    straddles = (lo <= 0) & (hi >= 0)
    return jnp.where(straddles, 0.0, jnp.minimum(sq_lo, sq_hi)), jnp.maximum(sq_lo, sq_hi)


def box_pixel_bounds(
    cam: Camera, centre_Bx3: ArrayLike, half_3: ArrayLike
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Conservative pixel and depth ranges of B axis-aligned world boxes, by interval arithmetic.

    Box b spans ``centre_Bx3[b] ± half_3`` (metres). Returns ``uv_lo_Bx2, uv_hi_Bx2, depth_lo_B,
    depth_hi_B``: every point of the box projects (``project``) inside ``[uv_lo, uv_hi]`` with depth
    in ``[depth_lo, depth_hi]``. Depths are exact; pixel ranges may be wider than the true image of
    the box (the intervals of x/z and of the distortion polynomial are taken term by term), and
    mean something only where ``depth_lo > 0``; elsewhere they may be inf or NaN.
    """
    _check_single(cam)
    c = _check_points(centre_Bx3, "centre_Bx3", 3)
    h = _check_vector(half_3, "half_3").astype(c.dtype)
    mid = _affine_columns(cam.R, c, cam.t)
    rad = [jnp.abs(cam.R[k]) @ h for k in range(3)]  # scalars
    lo = [mid[k] - rad[k] for k in range(3)]
    hi = [mid[k] + rad[k] for k in range(3)]
    z_lo, z_hi = lo[2], hi[2]

    def ratio(n_lo, n_hi):
        q = (n_lo / z_lo, n_lo / z_hi, n_hi / z_lo, n_hi / z_hi)
        return _min4(*q), _max4(*q)

    x_lo, x_hi = ratio(lo[0], hi[0])
    y_lo, y_hi = ratio(lo[1], hi[1])
    x2 = _interval_square(x_lo, x_hi)
    y2 = _interval_square(y_lo, y_hi)
    xy = _interval_mul(x_lo, x_hi, y_lo, y_hi)
    r2_lo, r2_hi = x2[0] + y2[0], x2[1] + y2[1]  # both ≥ 0, so powers are monotone
    k1, k2, p1, p2, k3 = (cam.dist[i] for i in range(5))
    terms = [
        _interval_scale(k1, r2_lo, r2_hi),
        _interval_scale(k2, r2_lo**2, r2_hi**2),
        _interval_scale(k3, r2_lo**3, r2_hi**3),
    ]
    radial = (1.0 + sum(t[0] for t in terms), 1.0 + sum(t[1] for t in terms))

    def add(*intervals):
        return sum(i[0] for i in intervals), sum(i[1] for i in intervals)

    xd = add(
        _interval_mul(x_lo, x_hi, *radial),
        _interval_scale(2.0 * p1, *xy),
        _interval_scale(p2, r2_lo + 2.0 * x2[0], r2_hi + 2.0 * x2[1]),
    )
    yd = add(
        _interval_mul(y_lo, y_hi, *radial),
        _interval_scale(p1, r2_lo + 2.0 * y2[0], r2_hi + 2.0 * y2[1]),
        _interval_scale(2.0 * p2, *xy),
    )
    u = _interval_scale(cam.fx, *xd)
    v = _interval_scale(cam.fy, *yd)
    uv_lo = jnp.stack([u[0] + cam.cx, v[0] + cam.cy], axis=-1)
    uv_hi = jnp.stack([u[1] + cam.cx, v[1] + cam.cy], axis=-1)
    return uv_lo, uv_hi, z_lo, z_hi
