"""Forward kinematics written plainly in NumPy: a loop over the joints, parents before children.

The recursion of docs/conventions.md, independent of ``tcjax.geometry.kinematics`` (a ``lax.scan``):

    R_global[root] = R_local[root],            p[root] = root_position
    R_global[j] = R_global[parent] · R_local[j], p[j] = p[parent] + R_global[parent] · offsets[j]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def forward_kinematics(
    R_local_NxJx3x3: np.ndarray,
    root_position_Nx3: np.ndarray,
    offsets_Jx3: np.ndarray,
    parents: Sequence[int],
) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations ``(..., J, 3, 3)`` and positions ``(..., J, 3)``, float64.

    ``R_local`` are the joints' local rotations with any leading dims ``...`` (none for one pose,
    frames T for a take); ``root_position`` has the same leading dims; ``offsets`` (J, 3) are the
    rest offsets from each joint's parent in the parent's frame; ``parents`` list each joint's
    parent index, -1 for the root, every parent before its children. Units are the offsets'.
    """
    R_local = np.asarray(R_local_NxJx3x3, np.float64)
    root = np.asarray(root_position_Nx3, np.float64)
    offsets = np.asarray(offsets_Jx3, np.float64)
    R_global = np.zeros_like(R_local)
    positions = np.zeros(R_local.shape[:-1])
    for j, parent in enumerate(parents):
        if parent < 0:
            R_global[..., j, :, :] = R_local[..., j, :, :]
            positions[..., j, :] = root
        else:
            R_parent = R_global[..., parent, :, :]
            R_global[..., j, :, :] = R_parent @ R_local[..., j, :, :]
            positions[..., j, :] = positions[..., parent, :] + R_parent @ offsets[j]
    return R_global, positions


def rest_positions(offsets_Jx3: np.ndarray, parents: Sequence[int],
                   R_root_3x3: np.ndarray | None = None) -> np.ndarray:
    """``(J, 3)`` joint positions of the rest pose (identity local rotations below the root),
    the root at the origin turned by ``R_root_3x3`` (default: identity, the root's own frame)."""
    R_local = np.tile(np.eye(3), (len(parents), 1, 1))
    if R_root_3x3 is not None:
        R_local[list(parents).index(-1)] = R_root_3x3
    return forward_kinematics(R_local, np.zeros(3), offsets_Jx3, parents)[1]
