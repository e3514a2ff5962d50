"""Synthetic capture scenes in NumPy: a ring of cameras and performers made of capsules.

Cameras come as the stacked dict of ``tcjax.geometry.cameras.camera_to_dict`` (fx, fy, cx, cy, dist,
R, t, width, height); ``tcjax.geometry.cameras.camera_from_dict`` turns them into a ``Camera``.
Mattes are rendered exactly per pixel ray (OpenCV undistortion), so the visual hull of the scene is
known.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

Capsule = tuple[np.ndarray, np.ndarray, float]  # segment end a (3,), end b (3,), radius (m)


def look_at_numpy(position, target, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV camera (+z forward, +y down the image) at ``position`` looking at ``target``."""
    p = np.asarray(position, float)
    z = np.asarray(target, float) - p
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ p


def ring_rig(
    n_cams: int = 8,
    radius: float = 4.0,
    heights: Sequence[float] = (1.8, 2.5),
    target=(0.0, 1.0, 0.0),
    focal: float = 1100.0,
    width: int = 1920,
    height: int = 1080,
    dist=(-0.06, 0.01, 0.0005, -0.0003, 0.0),
) -> dict:
    """``n_cams`` cameras evenly on a horizontal circle at alternating heights, aimed at target."""
    cams = {k: [] for k in ("fx", "fy", "cx", "cy", "dist", "R", "t")}
    for c in range(n_cams):
        a = 2 * np.pi * c / n_cams + 0.3
        pos = (radius * np.cos(a), heights[c % len(heights)], radius * np.sin(a))
        R, t = look_at_numpy(pos, target)
        jitter = 1 + 0.02 * np.sin(3.0 * c)  # not all intrinsics equal
        for k, v in dict(fx=focal * jitter, fy=focal * jitter * 1.001, cx=(width - 1) / 2 + 3 * c,
                         cy=(height - 1) / 2 - 2 * c, dist=np.asarray(dist, float), R=R,
                         t=t).items():
            cams[k].append(v)
    out = {k: np.asarray(v, dtype=np.float64) for k, v in cams.items()}
    out["width"], out["height"] = width, height
    return out


def human_capsules(root=(0.0, 0.0, 0.0), arm_raise: float = 0.0) -> list[Capsule]:
    """A standing, 1.75 m person of 15 capsules, feet on y = 0 at ``root`` (x, z) (+y up)."""
    r = np.asarray(root, float)

    def P(x, y, z):
        return np.array([x, y, z]) + r

    parts = [
        (P(0, 0.95, 0), P(0, 1.38, 0.02), 0.14),  # torso
        (P(0, 1.40, 0.02), P(0, 1.52, 0.02), 0.06),  # neck
        (P(0, 1.62, 0.03), P(0, 1.66, 0.03), 0.10),  # head
        (P(-0.16, 1.40, 0), P(0.16, 1.40, 0), 0.06),  # shoulders
        (P(-0.10, 0.92, 0), P(0.10, 0.92, 0), 0.11),  # hips
    ]
    for s in (-1, 1):
        elbow = P(s * 0.30, 1.15 + arm_raise * 0.3, 0.08)
        hand = P(s * 0.38, 0.92 + arm_raise * 0.7, 0.22)
        knee = P(s * 0.12, 0.50, 0.05)
        ankle = P(s * 0.13, 0.09, -0.01)
        parts += [
            (P(s * 0.20, 1.38, 0), elbow, 0.05),
            (elbow, hand, 0.04),
            (P(s * 0.10, 0.90, 0), knee, 0.075),
            (knee, ankle, 0.055),
            (ankle + np.array([0, -0.04, 0]), ankle + np.array([0, -0.04, 0.17]), 0.04),
        ]
    return parts


def pixel_rays(cams: dict, c: int, box=None) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (3,) and unit world directions (h, w, 3) through pixel centres.

    ``box = (u0, v0, u1, v1)`` (inclusive pixel bounds) limits the rays to that window.
    """
    H, W = cams["height"], cams["width"]
    u0, v0, u1, v1 = (0, 0, W - 1, H - 1) if box is None else box
    K = np.array([[cams["fx"][c], 0, cams["cx"][c]], [0, cams["fy"][c], cams["cy"][c]], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(u0, u1 + 1, dtype=np.float64),
                       np.arange(v0, v1 + 1, dtype=np.float64))
    pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.undistortPoints(pts, K, cams["dist"][c], None, None, None, crit)
    xy = xy.reshape(*u.shape, 2)
    d_cam = np.concatenate([xy, np.ones((*u.shape, 1))], axis=-1)
    R, t = cams["R"][c], cams["t"][c]
    d = d_cam @ R  # Rᵀ d per pixel
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return -R.T @ t, d


def _capsules_box(cams: dict, c: int, capsules: Sequence[Capsule], margin: int = 8):
    """Pixel window (u0, v0, u1, v1) holding the capsules' image in view c, or None if empty.

    Projects the corners of each capsule's bounding box (distortion included) and adds a margin;
    the whole image if any corner lies behind the camera.
    """
    K = np.array([[cams["fx"][c], 0, cams["cx"][c]], [0, cams["fy"][c], cams["cy"][c]], [0, 0, 1]])
    corners = []
    for a, b, r in capsules:
        lo = np.minimum(a, b) - r
        hi = np.maximum(a, b) + r
        corners += [np.where([i, j, k], hi, lo) for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    X = np.asarray(corners, np.float64)
    R, t = cams["R"][c], cams["t"][c]
    if np.any(X @ R.T[:, 2] + t[2] <= 0.05):
        return 0, 0, cams["width"] - 1, cams["height"] - 1
    rvec, _ = cv2.Rodrigues(R)
    uv = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, t, K, cams["dist"][c])[0].reshape(-1, 2)
    u0, v0 = np.floor(uv.min(0)).astype(int) - margin
    u1, v1 = np.ceil(uv.max(0)).astype(int) + margin
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, cams["width"] - 1), min(v1, cams["height"] - 1)
    return None if u0 > u1 or v0 > v1 else (u0, v0, u1, v1)


def ray_capsule_distance(o, d_Nx3, a, b) -> tuple[np.ndarray, np.ndarray]:
    """Closest distance (N,) between rays ``o + s d`` (s ≥ 0) and segment ab, and that s (N,)."""
    e = b - a
    w0 = o - a
    be = d_Nx3 @ e
    dw = d_Nx3 @ w0
    ee = float(e @ e)
    ew = float(e @ w0)
    if ee < 1e-12:  # a sphere
        s = np.maximum(0.0, -dw)
        return np.linalg.norm(w0 + s[:, None] * d_Nx3, axis=-1), s
    denom = ee - be**2
    safe = denom > 1e-12
    u = np.where(safe, (ew - be * dw) / np.where(safe, denom, 1.0), 0.0).clip(0, 1)
    s = np.maximum(0.0, u * be - dw)
    u = ((ew + s * be) / ee).clip(0, 1)
    s = np.maximum(0.0, u * be - dw)
    p = w0 + s[:, None] * d_Nx3 - u[:, None] * e
    return np.linalg.norm(p, axis=-1), s


def render_mattes(cams: dict, capsules: Sequence[Capsule], soft: bool = True) -> np.ndarray:
    """Mattes (C, H, W) float32 of the capsules: 1 on rays that hit one, 0 elsewhere.

    ``soft`` gives a one-pixel linear ramp across each silhouette edge (as a matting step would).
    Only the window around the capsules' image is ray-cast (the rest is background).
    """
    C = len(cams["fx"])
    H, W = cams["height"], cams["width"]
    out = np.zeros((C, H, W), np.float32)
    for c in range(C):
        box = _capsules_box(cams, c, capsules)
        if box is None:
            continue
        o, d = pixel_rays(cams, c, box)
        shape = d.shape[:2]
        d = d.reshape(-1, 3)
        alpha = np.zeros(len(d))
        for a, b, r in capsules:
            dist, s = ray_capsule_distance(o, d, np.asarray(a, float), np.asarray(b, float))
            if soft:
                pixel_m = np.maximum(s, 1e-3) / cams["fx"][c]  # one pixel at that range, metres
                alpha = np.maximum(alpha, np.clip(0.5 + (r - dist) / pixel_m, 0, 1))
            else:
                alpha = np.maximum(alpha, dist <= r)
        u0, v0, u1, v1 = box
        out[c, v0 : v1 + 1, u0 : u1 + 1] = alpha.reshape(shape)
    return out
