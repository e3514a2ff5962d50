"""Forward and inverse kinematics on a joint tree (docs/conventions.md, "Skeleton").

``R_global[j] = R_global[parent] @ R_local[j]`` and ``p[j] = p[parent] + R_global[parent] @
offset[j]``: the bone parent→j hangs in the parent's frame. The root's local rotation is its global
rotation and its position is given; its offset row is ignored.

``parents`` is a tuple of ints in topological order (root -1 first), e.g. ``Skeleton.parents``. It
fixes the loop structure, so pass it as a static argument when jitting:
``jax.jit(forward_kinematics_frames, static_argnames="parents")``.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from tcjax.geometry.skeleton import validate_parents


def _check(x: ArrayLike, name: str, shape: tuple[int | str, ...]) -> jax.Array:
    """``x`` as a float array of ``shape``: ints must match, a name ("T") is any size, and a leading
    "..." is any number of batch dims."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    batch = bool(shape) and shape[0] == "..."
    tail = shape[1:] if batch else shape
    ok = x.ndim >= len(tail) if batch else x.ndim == len(tail)
    ok = ok and all(
        isinstance(want, str) or got == want
        for got, want in zip(x.shape[x.ndim - len(tail) :], tail, strict=True)
    )
    if not ok:
        raise ValueError(f"{name}: expected shape ({', '.join(map(str, shape))}), got {x.shape}")
    return x


def _parent_index(parents: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
    """(J,) int gather index (the root points at itself) and (J,) bool root mask."""
    index = jnp.asarray([max(p, 0) for p in parents], dtype=jnp.int32)
    is_root = jnp.asarray([p < 0 for p in parents])
    return index, is_root


def _fk_scan(
    R_local: jax.Array,
    R_fixed: jax.Array,
    fixed: jax.Array,
    root_position: jax.Array,
    offsets: jax.Array,
    parents: tuple[int, ...],
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The FK recursion as one ``lax.scan`` over joints in topological order.

    Joint j takes the global rotation ``R_fixed[j]`` where ``fixed[j]``, else
    ``R_global[parent] @ R_local[j]``. Returns (R_global, positions, the local rotations used).
    """
    num_joints = len(parents)
    index, is_root = _parent_index(parents)
    dtype = jnp.result_type(R_local, R_fixed, root_position, offsets)
    eye = jnp.eye(3, dtype=dtype)

    def step(carry, xs):
        R_global, positions = carry
        j, parent, root, R_loc, R_fix, use_fix, offset = xs
        R_parent = jnp.where(root, eye, R_global[parent])
        position = jnp.where(root, root_position, positions[parent] + R_parent @ offset)
        R_glob = jnp.where(use_fix, R_fix, R_parent @ R_loc)
        R_loc_used = jnp.where(use_fix, R_parent.T @ R_fix, R_loc)
        carry = (R_global.at[j].set(R_glob), positions.at[j].set(position))
        return carry, R_loc_used

    init = (jnp.zeros((num_joints, 3, 3), dtype), jnp.zeros((num_joints, 3), dtype))
    xs = (jnp.arange(num_joints), index, is_root, R_local, R_fixed, fixed, offsets)
    (R_global, positions), R_local_used = jax.lax.scan(step, init, xs)
    return R_global, positions, R_local_used


def forward_kinematics(
    R_local_Jx3x3: ArrayLike,
    root_position_3: ArrayLike,
    offsets_Jx3: ArrayLike,
    parents: Sequence[int],
) -> tuple[jax.Array, jax.Array]:
    """One pose: local rotations (J, 3, 3), root position (3,) m, rest offsets (J, 3) m in the
    parent's frame → (global rotations (J, 3, 3), joint positions (J, 3) m)."""
    parents = validate_parents(parents)
    J = len(parents)
    R_local = _check(R_local_Jx3x3, "R_local_Jx3x3", (J, 3, 3))
    root = _check(root_position_3, "root_position_3", (3,))
    offsets = _check(offsets_Jx3, "offsets_Jx3", (J, 3))
    not_fixed = jnp.zeros((J,), dtype=bool)
    R_global, positions, _ = _fk_scan(R_local, R_local, not_fixed, root, offsets, parents)
    return R_global, positions


def forward_kinematics_frames(
    R_local_TxJx3x3: ArrayLike,
    root_position_Tx3: ArrayLike,
    offsets_Jx3: ArrayLike,
    parents: Sequence[int],
) -> tuple[jax.Array, jax.Array]:
    """``forward_kinematics`` over T frames sharing one skeleton: (T, J, 3, 3), (T, 3), (J, 3) →
    (R_global (T, J, 3, 3), positions (T, J, 3))."""
    parents = validate_parents(parents)
    J = len(parents)
    R_local = _check(R_local_TxJx3x3, "R_local_TxJx3x3", ("T", J, 3, 3))
    T = R_local.shape[0]
    root = _check(root_position_Tx3, "root_position_Tx3", (T, 3))
    offsets = _check(offsets_Jx3, "offsets_Jx3", (J, 3))
    return jax.vmap(lambda R, r: forward_kinematics(R, r, offsets, parents))(R_local, root)


def forward_kinematics_measured(
    R_local_Jx3x3: ArrayLike,
    R_measured_Jx3x3: ArrayLike,
    measured_J: ArrayLike,
    root_position_3: ArrayLike,
    offsets_Jx3: ArrayLike,
    parents: Sequence[int],
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """FK where some joints' GLOBAL rotations are measured (the paper's IMU solve, §3.2.2).

    Joint j with ``measured_J[j]`` takes ``R_measured_Jx3x3[j]`` as its global rotation, i.e. the
    local rotation ``R_global[parent]ᵀ R_measured[j]`` against the parent's FK global rotation;
    other joints use ``R_local_Jx3x3[j]``. Rows of ``R_measured`` for unmeasured joints are ignored.

    Returns:
      (R_global (J, 3, 3), positions (J, 3) m, R_local (J, 3, 3): the local rotations in effect).
    """
    parents = validate_parents(parents)
    J = len(parents)
    R_local = _check(R_local_Jx3x3, "R_local_Jx3x3", (J, 3, 3))
    R_measured = _check(R_measured_Jx3x3, "R_measured_Jx3x3", (J, 3, 3))
    measured = jnp.asarray(measured_J)
    if measured.shape != (J,) or measured.dtype != bool:
        raise ValueError(
            f"measured_J: expected a bool array of shape ({J},), got {measured.dtype} "
            f"{measured.shape}"
        )
    root = _check(root_position_3, "root_position_3", (3,))
    offsets = _check(offsets_Jx3, "offsets_Jx3", (J, 3))
    return _fk_scan(R_local, R_measured, measured, root, offsets, parents)


def _parent_rotations(R_global: jax.Array, parents: tuple[int, ...]) -> jax.Array:
    """``R_global[..., parent(j)]`` for every j, identity for the root: (..., J, 3, 3)."""
    index, is_root = _parent_index(parents)
    eye = jnp.eye(3, dtype=R_global.dtype)
    return jnp.where(is_root[:, None, None], eye, jnp.take(R_global, index, axis=-3))


def global_to_local(R_global_xJx3x3: ArrayLike, parents: Sequence[int]) -> jax.Array:
    """Inverse of FK's rotation part: ``R_local[j] = R_global[parent]ᵀ R_global[j]``, the root's
    local = global. (..., J, 3, 3) → (..., J, 3, 3)."""
    parents = validate_parents(parents)
    R_global = _check(R_global_xJx3x3, "R_global_xJx3x3", ("...", len(parents), 3, 3))
    return jnp.swapaxes(_parent_rotations(R_global, parents), -1, -2) @ R_global


def _bone_vectors(positions: jax.Array, parents: tuple[int, ...]) -> jax.Array:
    """``p[j] - p[parent(j)]`` (..., J, 3); zero for the root (its index points at itself)."""
    index, _ = _parent_index(parents)
    return positions - jnp.take(positions, index, axis=-2)


def bone_lengths(positions_xJx3: ArrayLike, parents: Sequence[int]) -> jax.Array:
    """Distance (..., J) m from each joint to its parent (0 for the root), posed joints (..., J, 3).

    The gradient is 0, not NaN, where a bone has zero length (the root)."""
    parents = validate_parents(parents)
    positions = _check(positions_xJx3, "positions_xJx3", ("...", len(parents), 3))
    sq = jnp.sum(_bone_vectors(positions, parents) ** 2, axis=-1)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def offsets_from_pose(
    positions_xJx3: ArrayLike, R_global_xJx3x3: ArrayLike, parents: Sequence[int]
) -> jax.Array:
    """Rest offsets (..., J, 3) m that reproduce a posed skeleton under FK:
    ``R_global[parent]ᵀ (p[j] − p[parent])``; the root's row is 0."""
    parents = validate_parents(parents)
    J = len(parents)
    positions = _check(positions_xJx3, "positions_xJx3", ("...", J, 3))
    R_global = _check(R_global_xJx3x3, "R_global_xJx3x3", ("...", J, 3, 3))
    R_parent_T = jnp.swapaxes(_parent_rotations(R_global, parents), -1, -2)
    return jnp.einsum("...jab,...jb->...ja", R_parent_T, _bone_vectors(positions, parents))
