"""The PVH definition of tcjax.streams.pvh (module docstring there), written plainly in NumPy
float64.

Full grid, every voxel projected into every view, no bounds, no blocks: the oracle of the tests and
the baseline of ``benchmarks/pvh_bench.py``. Cameras are the dict of stacked NumPy arrays that
``tcjax.geometry.cameras.camera_to_dict`` returns (fx, fy, cx, cy (C,), dist (C, 5), R (C, 3, 3), t
(C, 3), width, height). It processes the grid in x-slabs only to bound memory.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

EPS = 1e-6


def view(cams: Mapping, c: int) -> dict:
    """Camera ``c`` of a stacked camera dict, as float64 NumPy values."""
    return {k: np.asarray(cams[k][c], dtype=np.float64) for k in ("fx", "fy", "cx", "cy", "dist",
                                                                  "R", "t")}


def project(cam: Mapping, X_Nx3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV pinhole + (k1, k2, p1, p2, k3) distortion: pixels (N, 2) and depth (N,)."""
    # Written out per component: OpenBLAS takes many times longer on an (N, 3) @ (3, 3) product,
    # which would flatter every speed-up measured against this baseline.
    R, t = cam["R"], cam["t"]
    xc, yc, z = (R[k, 0] * X_Nx3[:, 0] + R[k, 1] * X_Nx3[:, 1] + R[k, 2] * X_Nx3[:, 2] + t[k]
                 for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = xc / z, yc / z
    k1, k2, p1, p2, k3 = cam["dist"]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([cam["fx"] * xd + cam["cx"], cam["fy"] * yd + cam["cy"]], axis=1), z


def bilinear(img_HxW: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear read at pixel (u, v) inside [0, W−1]×[0, H−1]; taps ⌊u⌋ capped at W−2."""
    H, W = img_HxW.shape
    u0 = np.minimum(np.floor(u), W - 2).astype(np.int64)
    v0 = np.minimum(np.floor(v), H - 2).astype(np.int64)
    fu, fv = u - u0, v - v0
    flat = img_HxW.reshape(-1)
    i00 = v0 * W + u0

    def tap(offset):
        return flat[i00 + offset].astype(np.float64)

    top = tap(0) * (1 - fu) + tap(1) * fu
    bottom = tap(W) * (1 - fu) + tap(W + 1) * fu
    return top * (1 - fv) + bottom * fv


def log_occupancy(
    mattes_CxHxW: np.ndarray, cams: Mapping, X_Nx3: np.ndarray, outside: str = "unknown",
    eps: float = EPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Σ_views log factor (N,) and the number of views that see each point (N,)."""
    C, H, W = mattes_CxHxW.shape
    total = np.zeros(len(X_Nx3))
    seen = np.zeros(len(X_Nx3), dtype=np.int64)
    outside_log = {"unknown": 0.0, "empty": np.log(eps)}[outside]
    for c in range(C):
        uv, z = project(view(cams, c), X_Nx3)
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            sees = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        factor = np.full(len(X_Nx3), outside_log)
        p = bilinear(mattes_CxHxW[c], u[sees], v[sees])
        factor[sees] = np.log(np.clip(p, eps, 1.0))
        total += factor
        seen += sees
    return total, seen


def occupancy(mattes_CxHxW, cams, X_Nx3, outside="unknown", eps=EPS) -> np.ndarray:
    """PVH occupancy (N,) at world points: exp of the summed log factors."""
    return np.exp(log_occupancy(mattes_CxHxW, cams, X_Nx3, outside, eps)[0])


def downsample_matrix(n: int, voxel_size: float, m: int, sigma_out_voxels: float = 0.5,
                      truncate: float = 4.0) -> np.ndarray:
    """(m, n) truncated Gaussian weights between output and fine voxel centres, rows sum to 1."""
    D = n * voxel_size / m
    q = (np.arange(n) - (n - 1) / 2) * voxel_size
    p = (np.arange(m) - (m - 1) / 2) * D
    d = p[:, None] - q[None, :]
    sigma = sigma_out_voxels * D
    w = np.where(np.abs(d) <= truncate * sigma, np.exp(-(d**2) / (2 * sigma**2)), 0.0)
    return w / w.sum(axis=1, keepdims=True)


def fine_occupancy(mattes_CxHxW, cams, centre_3, extent=2.0, voxel_size=0.01, outside="unknown",
                   eps=EPS, slab=25) -> np.ndarray:
    """The full-resolution PVH (n, n, n), world x, y, z axes."""
    n = int(round(extent / voxel_size))
    a = (np.arange(n) - (n - 1) / 2) * voxel_size
    out = np.empty((n, n, n))
    Y, Z = np.meshgrid(a, a, indexing="ij")
    for i0 in range(0, n, slab):
        xs = a[i0 : i0 + slab]
        X = np.stack(np.broadcast_arrays(xs[:, None, None], Y[None], Z[None]), axis=-1)
        X = X.reshape(-1, 3) + np.asarray(centre_3, dtype=np.float64)
        out[i0 : i0 + slab] = occupancy(mattes_CxHxW, cams, X, outside, eps).reshape(len(xs), n, n)
    return out


def pvh_volume(mattes_CxHxW, cams, centre_3, extent=2.0, voxel_size=0.01, out_size=30,
               outside="unknown", eps=EPS, sigma_out_voxels=0.5, truncate=4.0) -> np.ndarray:
    """The PVH (out_size³) float64: fine occupancy, then the separable Gaussian down-sampling."""
    occ = fine_occupancy(mattes_CxHxW, cams, centre_3, extent, voxel_size, outside, eps)
    A = downsample_matrix(occ.shape[0], voxel_size, out_size, sigma_out_voxels, truncate)
    return np.einsum("ai,bj,ck,ijk->abc", A, A, A, occ, optimize=True)
