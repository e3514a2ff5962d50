"""Rotations as pure ``jax.numpy`` functions: quaternions, matrices, axis-angle, Euler angles.

Conventions (docs/conventions.md):
- Quaternions are scalar-first ``wxyz`` and multiply by the Hamilton rule; ``q ⊗ v ⊗ q*`` rotates
  ``v`` exactly as ``quat_wxyz_to_matrix(q) @ v``. Files that store ``xyzw`` are converted once, at
  the edge, with :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`.
- Matrices act on column vectors. Angles are radians.
- Every function broadcasts over leading batch dimensions ``...`` and works under ``jit``/``vmap``.
- NaN propagates: a NaN input gives NaN output, never a silent identity. A zero quaternion also
  normalises to NaN, because it encodes no rotation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

_TAIT_BRYAN_ORDERS = frozenset({"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"})
# Below this angle (radians) the Rodrigues coefficients use their Taylor series: the exact forms
# divide 0 by 0 and, through the where-trick below, would still poison gradients at zero.
_SMALL_ANGLE = 1e-4


def _as_array(x: ArrayLike, name: str, last: tuple[int, ...]) -> jax.Array:
    """Converts ``x`` to a floating array and checks its trailing dimensions are ``last``."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if x.ndim < len(last) or tuple(x.shape[x.ndim - len(last) :]) != last:
        expected = ", ".join(map(str, last))
        raise ValueError(f"{name}: expected shape (..., {expected}), got {x.shape}")
    return x


def xyzw_to_wxyz(q_xyzw: ArrayLike) -> jax.Array:
    """Scalar-last ``(..., 4)`` quaternion → scalar-first ``(..., 4)``."""
    q = _as_array(q_xyzw, "q_xyzw", (4,))
    return jnp.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q_wxyz: ArrayLike) -> jax.Array:
    """Scalar-first ``(..., 4)`` quaternion → scalar-last ``(..., 4)`` (e.g. for scipy)."""
    q = _as_array(q_wxyz, "q_wxyz", (4,))
    return jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_normalize(q_wxyz: ArrayLike) -> jax.Array:
    """Unit quaternion ``(..., 4)``; a zero or NaN quaternion gives NaN."""
    q = _as_array(q_wxyz, "q_wxyz", (4,))
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_conjugate(q_wxyz: ArrayLike) -> jax.Array:
    """Conjugate ``(w, -x, -y, -z)`` ``(..., 4)``: the inverse rotation of a unit quaternion."""
    q = _as_array(q_wxyz, "q_wxyz", (4,))
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_multiply(p_wxyz: ArrayLike, q_wxyz: ArrayLike) -> jax.Array:
    """Hamilton product ``p ⊗ q`` ``(..., 4)``: apply ``q`` first, then ``p``. Shapes broadcast."""
    p = _as_array(p_wxyz, "p_wxyz", (4,))
    q = _as_array(q_wxyz, "q_wxyz", (4,))
    pw, px, py, pz = jnp.moveaxis(p, -1, 0)
    qw, qx, qy, qz = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_wxyz_to_matrix(q_wxyz: ArrayLike) -> jax.Array:
    """Rotation matrix ``(..., 3, 3)`` of a quaternion ``(..., 4)`` (normalised first)."""
    w, x, y, z = jnp.moveaxis(quat_normalize(q_wxyz), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat_wxyz(R: ArrayLike) -> jax.Array:
    """Unit quaternion ``(..., 4)`` of a rotation matrix ``(..., 3, 3)``, canonicalised ``w >= 0``.

    Shepperd's method: of the four algebraically equal formulas, each dividing by one of
    ``4w², 4x², 4y², 4z²``, use the one with the largest divisor, so the result stays accurate near
    180° where the usual trace formula divides by ~0. All four are computed and one is picked with
    ``take_along_axis``; divisors are clamped so unpicked branches produce no inf/NaN (and no NaN
    gradients). A NaN entry gives a NaN quaternion.
    """
    R = _as_array(R, "R", (3, 3))
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4·(w², x², y², z²) from the diagonal.
    four_sq = jnp.stack(
        [
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    # Row k is 4·q_k·(w, x, y, z): the picked component times the full quaternion.
    scaled = jnp.stack(
        [
            jnp.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], axis=-1),
            jnp.stack([m21 - m12, four_sq[..., 1], m01 + m10, m02 + m20], axis=-1),
            jnp.stack([m02 - m20, m01 + m10, four_sq[..., 2], m12 + m21], axis=-1),
            jnp.stack([m10 - m01, m02 + m20, m12 + m21, four_sq[..., 3]], axis=-1),
        ],
        axis=-2,
    )
    # The largest of the four is >= 1 for a rotation, so the clamp never touches the picked row.
    q_abs = jnp.sqrt(jnp.maximum(four_sq, 0.0))
    candidates = scaled / (2.0 * jnp.maximum(q_abs, 0.1))[..., None]
    best = jnp.argmax(four_sq, axis=-1)[..., None, None]
    q = jnp.take_along_axis(candidates, best, axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def quat_rotate(q_wxyz: ArrayLike, v: ArrayLike) -> jax.Array:
    """Rotates vectors ``v (..., 3)`` by quaternions ``(..., 4)`` (normalised first); broadcasts."""
    q = quat_normalize(q_wxyz)
    v = _as_array(v, "v", (3,))
    w, u = q[..., :1], q[..., 1:]
    # q ⊗ v ⊗ q* expanded: v + 2w (u × v) + 2 u × (u × v).
    uv = jnp.cross(u, v)
    return v + 2.0 * (w * uv + jnp.cross(u, uv))


def _skew(v: jax.Array) -> jax.Array:
    """Cross-product matrix ``[v]×`` ``(..., 3, 3)`` of ``v (..., 3)``."""
    x, y, z = jnp.moveaxis(v, -1, 0)
    zero = jnp.zeros_like(x)
    rows = [[zero, -z, y], [z, zero, -x], [-y, x, zero]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def axis_angle_to_matrix(axis_angle: ArrayLike) -> jax.Array:
    """Rodrigues: rotation ``(..., 3, 3)`` of ``angle · unit_axis`` vectors ``(..., 3)`` (radians).

    ``R = I + a(θ)[v]× + b(θ)[v]×²`` with ``a = sin θ/θ``, ``b = (1 − cos θ)/θ²``; near θ = 0 the
    Taylor series is used, so both value and gradient are exact and finite at zero.
    """
    v = _as_array(axis_angle, "axis_angle", (3,))
    theta_sq = jnp.sum(v * v, axis=-1)
    small = theta_sq < _SMALL_ANGLE**2
    # Double-where: the unused exact branch must not see θ = 0, or its gradient is NaN.
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    a = jnp.where(small, 1.0 - theta_sq / 6.0, jnp.sin(theta) / theta)
    # 1 − cos θ = 2 sin²(θ/2) avoids the cancellation that zeroes 1 − cos θ in float32.
    b = jnp.where(small, 0.5 - theta_sq / 24.0, 2.0 * (jnp.sin(theta / 2) / theta) ** 2)
    K = _skew(v)
    eye = jnp.eye(3, dtype=v.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_axis_angle(R: ArrayLike) -> jax.Array:
    """Axis-angle ``(..., 3)`` of rotations ``(..., 3, 3)``, angle in [0, π], via the quaternion."""
    q = matrix_to_quat_wxyz(R)
    w, u = q[..., 0], q[..., 1:]
    sin_half_sq = jnp.sum(u * u, axis=-1)
    small = sin_half_sq < _SMALL_ANGLE**2
    sin_half = jnp.sqrt(jnp.where(small, 1.0, sin_half_sq))
    # angle / sin(angle/2), with angle = 2·atan2(sin_half, w); tends to 2/w as sin_half → 0.
    # (w is ~1 where the series is used; the inner where keeps 2/w finite at w = 0 for gradients.)
    series = 2.0 / jnp.where(small, w, 1.0)
    scale = jnp.where(small, series, 2.0 * jnp.arctan2(sin_half, w) / sin_half)
    return u * scale[..., None]


def _axis_rotation(axis: str, angle: jax.Array) -> jax.Array:
    """Rotation ``(..., 3, 3)`` by ``angle (...)`` radians about the world axis ``'X'|'Y'|'Z'``."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    one, zero = jnp.ones_like(angle), jnp.zeros_like(angle)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(angles: ArrayLike, order: str = "ZXY") -> jax.Array:
    """Rotation ``(..., 3, 3)`` from INTRINSIC Tait-Bryan angles ``(..., 3)``, radians.

    ``angles[..., i]`` turns about axis ``order[i]``; ``R = R_order[0] @ R_order[1] @ R_order[2]``,
    as a BVH file's channel order reads (``Zrotation Xrotation Yrotation`` → ``order="ZXY"``); the
    same as scipy's uppercase (intrinsic) ``Rotation.from_euler(order, angles)``. BVH angles are
    degrees: convert before calling.
    """
    if not isinstance(order, str) or order.upper() not in _TAIT_BRYAN_ORDERS:
        raise ValueError(f"order: expected one of {sorted(_TAIT_BRYAN_ORDERS)}, got {order!r}")
    a = _as_array(angles, "angles", (3,))
    R = _axis_rotation(order[0].upper(), a[..., 0])
    for i in (1, 2):
        R = R @ _axis_rotation(order[i].upper(), a[..., i])
    return R


def vertical_rotation(theta: ArrayLike) -> jax.Array:
    """Rotation ``(..., 3, 3)`` by ``theta (...)`` radians about world up ``+y`` (z turns to x)."""
    theta = jnp.asarray(theta)
    if not jnp.issubdtype(theta.dtype, jnp.floating):
        theta = theta.astype(jnp.result_type(float))
    return _axis_rotation("Y", theta)


def rotation_geodesic_angle(Ra: ArrayLike, Rb: ArrayLike) -> jax.Array:
    """Angle ``(...)`` in [0, π] radians of the relative rotation ``Raᵀ Rb``; shapes broadcast.

    Uses ``atan2(|vee(skew part)|, (tr − 1)/2)``, accurate near 0 and π where ``arccos`` is not.
    Meant for tests and metrics; its gradient is undefined where the angle is 0.
    """
    Ra = _as_array(Ra, "Ra", (3, 3))
    Rb = _as_array(Rb, "Rb", (3, 3))
    D = jnp.swapaxes(Ra, -1, -2) @ Rb
    cos = (D[..., 0, 0] + D[..., 1, 1] + D[..., 2, 2] - 1.0) / 2.0
    vee = jnp.stack(
        [D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]],
        axis=-1,
    )
    sin = jnp.linalg.norm(vee, axis=-1) / 2.0
    return jnp.arctan2(sin, cos)
