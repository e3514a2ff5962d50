"""Scoring 3-D pose estimates: MPJPE, root-relative MPJPE and PA-MPJPE, in millimetres.

All functions take predictions and ground truth in **metres** — shapes ``(..., J, 3)`` — and return
**millimetres**. Nothing here is used at test time except by the scorer: estimates never see ground
truth before these functions.

- ``mpjpe``: the paper's metric (§4): the mean Euclidean distance between estimated and true joints,
  absolute positions.
- ``root_relative_mpjpe``: both skeletons translated so that their root joints coincide.
- ``pa_mpjpe``: after the similarity transform (rotation, uniform scale, translation) that best
  aligns the estimate to the ground truth per frame (Procrustes analysis, Umeyama 1991).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

MM_PER_M = 1000.0


def _check_pair(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if true.ndim < 2 or true.shape[-1] != 3:
        raise ValueError(f"true: expected shape (..., J, 3), got {true.shape}")
    if pred.shape != true.shape:
        raise ValueError(f"pred: expected shape {true.shape} (as true), got {pred.shape}")
    return pred, true


def joint_errors_mm(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-joint Euclidean errors ``(..., J)`` in mm of ``pred`` against ``true`` (both metres)."""
    pred, true = _check_pair(pred, true)
    return np.linalg.norm(pred - true, axis=-1) * MM_PER_M


def mpjpe(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean per-joint position error in mm over every frame and joint."""
    return float(np.mean(joint_errors_mm(pred, true)))


def root_relative(joints: np.ndarray, root: int = 0) -> np.ndarray:
    """``joints (..., J, 3)`` translated so that joint ``root`` sits at the origin."""
    joints = np.asarray(joints)
    return joints - joints[..., root : root + 1, :]


def root_relative_mpjpe(pred: np.ndarray, true: np.ndarray, root: int = 0) -> float:
    """MPJPE in mm after moving both skeletons' ``root`` joint to the origin."""
    pred, true = _check_pair(pred, true)
    return mpjpe(root_relative(pred, root), root_relative(true, root))


def procrustes_align(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``pred (..., J, 3)`` moved by the similarity transform that best fits it to ``true``.

    Per frame: the rotation R (a proper rotation, no reflection), scale s and translation t
    minimising ``Σ_j |s R pred_j + t − true_j|²`` (Umeyama's closed form via the SVD).
    """
    pred, true = _check_pair(pred, true)
    mu_p = pred.mean(axis=-2, keepdims=True)
    mu_t = true.mean(axis=-2, keepdims=True)
    p, t = pred - mu_p, true - mu_t
    cov = np.swapaxes(t, -1, -2) @ p  # (..., 3, 3) = Σ_j t_j p_jᵀ
    u, sing, vt = np.linalg.svd(cov)
    # Flip the last axis where the best orthogonal map would be a reflection.
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    flip = np.ones(sing.shape)
    flip[..., -1] = d
    rot = u @ (flip[..., :, None] * vt)
    var_p = np.sum(p**2, axis=(-2, -1))
    scale = np.sum(sing * flip, axis=-1) / np.where(var_p > 0, var_p, 1.0)
    return scale[..., None, None] * (p @ np.swapaxes(rot, -1, -2)) + mu_t


def pa_mpjpe(pred: np.ndarray, true: np.ndarray) -> float:
    """MPJPE in mm after per-frame Procrustes alignment (rotation, scale, translation)."""
    pred, true = _check_pair(pred, true)
    return mpjpe(procrustes_align(pred, true), true)


def per_joint_mpjpe(pred: np.ndarray, true: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    """``{joint name: MPJPE mm}`` over every frame; ``names`` has J entries."""
    errors = joint_errors_mm(pred, true)
    if len(names) != errors.shape[-1]:
        raise ValueError(f"names: expected {errors.shape[-1]} joint names, got {len(names)}")
    per_joint = errors.reshape(-1, errors.shape[-1]).mean(axis=0)
    return {name: float(e) for name, e in zip(names, per_joint, strict=True)}


def per_group_mpjpe(
    pred: np.ndarray, true: np.ndarray, groups: Sequence[str]
) -> dict[str, float]:
    """``{group: MPJPE mm}`` for frame-wise ``groups`` (e.g. ``"s4/walking2"`` per frame).

    ``pred``, ``true``: ``(T, J, 3)`` metres; ``groups``: T labels. Groups are weighted by frame.
    """
    errors = joint_errors_mm(pred, true)
    labels = np.asarray(groups)
    if errors.ndim != 2 or labels.shape != errors.shape[:1]:
        raise ValueError(
            f"groups: expected {errors.shape[:1]} labels for pred/true of shape (T, J, 3), "
            f"got {labels.shape} for {np.shape(pred)}"
        )
    return {str(g): float(errors[labels == g].mean()) for g in sorted(set(labels.tolist()))}


def select_joints(joints: np.ndarray, indices: Sequence[int]) -> np.ndarray:
    """``joints (..., J, 3)`` reduced to the joints at ``indices`` (e.g. the 16-joint subset)."""
    return np.asarray(joints)[..., list(indices), :]
