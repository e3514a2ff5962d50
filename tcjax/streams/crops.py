"""Square person crops around a world point: the box, the image crop, and joints into it.

NumPy/OpenCV only (no JAX), for builders (``data_pipelines/human36m``; TotalCapture's later).
A box is ``(x0, y0, side)`` in full-image pixels, integers stored as float32: the crop holds the
image's pixels ``x0 .. x0+side-1`` by ``y0 .. y0+side-1`` (zero where they leave the image),
resized to ``S × S``. Pixels follow OpenCV (docs/conventions.md: the centre of the top-left
pixel is (0, 0)), so a full-image point ``u`` is at ``(u − x0 + 0.5) · S / side − 0.5`` in the
crop, the same rule as ``tcjax.geometry.cameras.scale_image``.
"""

from __future__ import annotations

import cv2
import numpy as np

from tcjax.geometry.cameras import Camera


def project_points(cam: Camera, X_Nx3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) float64 and depths (N,) metres of world points (N, 3) metres, through the
    camera's OpenCV model with distortion (``cv2.projectPoints``, which
    ``tcjax.geometry.cameras.project``
    matches). Points behind the camera get pixels anyway; mask them with the depth."""
    X = np.asarray(X_Nx3, np.float64).reshape(-1, 3)
    R, t = np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64)
    K = np.array([[float(cam.fx), 0, float(cam.cx)], [0, float(cam.fy), float(cam.cy)],
                  [0, 0, 1]])
    rvec, _ = cv2.Rodrigues(R)
    uv, _ = cv2.projectPoints(X, rvec, t, K, np.asarray(cam.dist, np.float64))
    return uv.reshape(-1, 2), X @ R[2] + t[2]


def crop_box(cam: Camera, centre_3: np.ndarray, side_m: float) -> np.ndarray:
    """(x0, y0, side) float32: the square of ``side_m`` metres at the depth of world point
    ``centre_3`` (metres), centred on its projection; integer pixels, side at least 2. A centre
    behind the camera or not finite gives the whole image's bounding square."""
    (uv,), (depth,) = project_points(cam, np.asarray(centre_3, np.float64)[None])
    if not (np.isfinite(uv).all() and depth > 1e-3):
        side = max(int(cam.width), int(cam.height))
        return np.array([0, 0, side], np.float32)
    f = 0.5 * (float(cam.fx) + float(cam.fy))
    side = max(2, int(round(f * side_m / depth)))
    x0, y0 = (int(np.floor(c - side / 2 + 0.5)) for c in uv)
    return np.array([x0, y0, side], np.float32)


def crop_image(image_HxWxC: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """The box's pixels (zeros outside the image) resized to ``size × size`` (area averaging when
    shrinking, linear when enlarging); same dtype and channels as the image."""
    x0, y0, side = (int(v) for v in np.asarray(box))
    image = np.asarray(image_HxWxC)
    H, W = image.shape[:2]
    out = np.zeros((side, side, *image.shape[2:]), image.dtype)
    ys, xs = slice(max(y0, 0), min(y0 + side, H)), slice(max(x0, 0), min(x0 + side, W))
    if ys.start < ys.stop and xs.start < xs.stop:
        out[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0] = image[ys, xs]
    interpolation = cv2.INTER_AREA if side >= size else cv2.INTER_LINEAR
    return cv2.resize(out, (size, size), interpolation=interpolation).reshape(
        size, size, *image.shape[2:])


def to_crop(uv_Nx2: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """Full-image pixels (N, 2) → crop pixels (N, 2) float32 (module docstring's rule)."""
    x0, y0, side = (float(v) for v in np.asarray(box))
    s = size / side
    return ((np.asarray(uv_Nx2, np.float64) - [x0, y0] + 0.5) * s - 0.5).astype(np.float32)


def from_crop(uv_Nx2: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """Crop pixels (N, 2) → full-image pixels (N, 2) float32 (``to_crop``'s inverse)."""
    x0, y0, side = (float(v) for v in np.asarray(box))
    s = size / side
    return ((np.asarray(uv_Nx2, np.float64) + 0.5) / s - 0.5 + [x0, y0]).astype(np.float32)


def inside_crop(uv_crop_Nx2: np.ndarray, size: int, depth_N: np.ndarray | None = None
                ) -> np.ndarray:
    """(N,) bool: the crop pixel lies on the crop (within its pixel edges, −0.5 .. size−0.5)
    and, when depths are given, in front of the camera."""
    uv = np.asarray(uv_crop_Nx2, np.float64)
    ok = np.isfinite(uv).all(1) & (uv >= -0.5).all(1) & (uv < size - 0.5).all(1)
    return ok if depth_N is None else ok & (np.asarray(depth_N) > 0)
