"""Triangulating 2-D joint detections from C calibrated views, with the paper's rejection (§4.1).

Tri-CPM, the paper's other vision system, detects joints in each view and triangulates them
"with a rejection method that maximises the number of 2D estimates with the lowest 3D
re-projection error via a sigmoid based error metric" ``E = 1 / (1 + exp(a·x + b))``, with x the
re-projection error and a, b the confidence fall-off. Here, per point (a joint in a frame):

1. Each view's detection ``uv`` (full-image pixels, distorted, as a detector sees the frame) is
   undistorted into normalised coordinates through that camera's own model
   (``tcjax.geometry.cameras.undistort_points``). A view is usable where ``uv`` is finite and its
   confidence is above 0.
2. Hypotheses: the point triangulated (weighted linear DLT, :func:`dlt`) from each pair of
   usable views in front of both cameras. Each is scored by the confidence-weighted soft inlier
   count ``Σ_c conf_c · E(err_c)`` over every view, ``err_c`` its re-projection error in view c
   (pixels, through the full camera model; a view that sees the point behind it has error ∞).
3. The best hypothesis names the inliers, the views with ``E ≥ ½`` (error below ``−b/a``
   pixels); the point is triangulated again from those, each row weighted by ``conf · E``.
4. Fewer than two inliers (two usable views, or none agreeing): the point is NaN, never a
   crash, and ``Triangulation.num_views`` says so (:func:`count_failed`).

All of it is jit-compiled and vectorised over points (frames × joints, any leading shape). The
DLT is solved in normalised coordinates (``P = [R | t]``); for cameras of equal focal lengths
that is exactly OpenCV's ``triangulatePoints`` on pixels with ``P = K [R | t]``, whose rows are
the same up to a factor of f.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from tcjax.geometry import cameras as cameras_lib
from tcjax.geometry.cameras import Camera


class Triangulation(NamedTuple):
    """Triangulated points of shape ``(..., 3)`` and, per view, ``(..., C)``.

    Attributes:
      points: world metres; NaN where fewer than two views agree.
      inliers: bool, the views the point was triangulated from (``E ≥ ½`` at the best
        hypothesis).
      num_views: int32, how many inliers; below 2 the point is NaN.
      reprojection_px: each view's re-projection error at the point, pixels (∞ behind the view,
        NaN where its detection is unusable or the point is NaN).
      weights: ``conf · E(reprojection_px)`` of each view at the point, in [0, 1].
    """

    points: jax.Array
    inliers: jax.Array
    num_views: jax.Array
    reprojection_px: jax.Array
    weights: jax.Array


def sigmoid_weight(error_px: ArrayLike, a: float, b: float) -> jax.Array:
    """The paper's error metric ``1 / (1 + exp(a·x + b))`` of re-projection errors ``x`` (px):
    near 1 for small errors, ½ at ``x = −b/a``, falling off over about ``4/a`` pixels (a > 0);
    0 for an infinite error."""
    return jax.nn.sigmoid(-(a * jnp.asarray(error_px) + b))


def dlt(P_Cx3x4: ArrayLike, xy_Cx2: ArrayLike, weights_C: ArrayLike) -> jax.Array:
    """The linear (DLT) triangulation ``(3,)`` of one point from C views: the least-squares
    null vector of the rows ``w_c (x_c P_c³ − P_c¹)``, ``w_c (y_c P_c³ − P_c²)``.

    ``P_Cx3x4``: world → normalised-camera projections ``[R | t]``; ``xy_Cx2``: the point's
    undistorted normalised coordinates per view; ``weights_C`` ≥ 0 (0 drops a view; NaN
    coordinates of a view of weight 0 are ignored). NaN when the weights leave fewer than two
    views or the point is at infinity."""
    P = jnp.asarray(P_Cx3x4)
    w = jnp.asarray(weights_C)
    xy = jnp.where((w > 0)[:, None], jnp.asarray(xy_Cx2), 0.0)
    rows = jnp.concatenate([xy[:, :1] * P[:, 2] - P[:, 0], xy[:, 1:] * P[:, 2] - P[:, 1]])
    A = rows * jnp.concatenate([w, w])[:, None]
    A = A / jnp.maximum(jnp.linalg.norm(A, axis=1, keepdims=True).max(), 1e-30)  # conditioning
    _, _, vt = jnp.linalg.svd(A, full_matrices=True)
    X = vt[-1]
    ok = (jnp.sum(w > 0) >= 2) & (jnp.abs(X[3]) > 1e-12)
    return jnp.where(ok, X[:3] / X[3], jnp.nan)


def _projections(cams: Camera) -> jax.Array:
    """``[R | t]`` of each stacked camera, ``(C, 3, 4)``."""
    return jnp.concatenate([cams.R, cams.t[:, :, None]], axis=2)


def _reprojection_px(cams: Camera, X_3: jax.Array, uv_Cx2: jax.Array) -> jax.Array:
    """``(C,)`` pixel distances between each view's detection and ``X_3`` projected into it
    (full model, distortion included); ∞ where the point is at or behind the camera."""
    uv, depth = jax.vmap(lambda cam: cameras_lib.project(cam, X_3[None]))(cams)
    error = jnp.linalg.norm(uv[:, 0] - uv_Cx2, axis=-1)
    return jnp.where(depth[:, 0] > 0, error, jnp.inf)


def _pairs(num_cameras: int) -> np.ndarray:
    """``(H, 2)`` every pair of camera indices, the hypotheses."""
    return np.array(list(itertools.combinations(range(num_cameras), 2)), np.int32)


def _one_point(cams: Camera, uv_Cx2: jax.Array, conf_C: jax.Array, a: float, b: float
               ) -> Triangulation:
    C = conf_C.shape[0]
    xy = jax.vmap(lambda cam, uv: cameras_lib.undistort_points(cam, uv[None])[0])(cams, uv_Cx2)
    usable = jnp.isfinite(uv_Cx2).all(-1) & jnp.isfinite(xy).all(-1) & (conf_C > 0)
    conf = jnp.where(usable, conf_C, 0.0)
    P = _projections(cams)
    pairs = _pairs(C)
    onehot = jax.nn.one_hot(pairs, C).sum(1)  # (H, C): the two views of each hypothesis

    def score(pair_weights_C):
        X = dlt(P, xy, pair_weights_C * conf)
        err = _reprojection_px(cams, X, uv_Cx2)
        in_front = jnp.all(jnp.where(pair_weights_C > 0, jnp.isfinite(err), True))
        soft = jnp.sum(jnp.where(usable, conf * sigmoid_weight(err, a, b), 0.0))
        valid = jnp.isfinite(X).all() & in_front
        return jnp.where(valid, soft, -jnp.inf), err

    scores, errors = jax.vmap(score)(onehot)
    best = jnp.argmax(scores)
    inliers = usable & (sigmoid_weight(errors[best], a, b) >= 0.5) & jnp.isfinite(scores[best])
    weights = jnp.where(inliers, conf * sigmoid_weight(errors[best], a, b), 0.0)
    X = dlt(P, xy, weights)
    X = jnp.where(jnp.sum(inliers) >= 2, X, jnp.nan)
    err = jnp.where(usable & jnp.isfinite(X).all(), _reprojection_px(cams, X, uv_Cx2), jnp.nan)
    final_weights = jnp.where(usable, conf * sigmoid_weight(jnp.nan_to_num(err, nan=jnp.inf),
                                                             a, b), 0.0)
    return Triangulation(X, inliers, jnp.sum(inliers).astype(jnp.int32), err, final_weights)


@functools.partial(jax.jit, static_argnames=("a", "b"))
def triangulate(cams: Camera, uv_xCx2: ArrayLike, confidence_xC: ArrayLike, *, a: float,
                b: float) -> Triangulation:
    """Triangulates detections of any leading shape ``x`` (e.g. frames × joints) from the C
    stacked ``cams`` with the sigmoid rejection (module docstring).

    Args:
      cams: C cameras (``tcjax.geometry.cameras.stack_cameras``), C ≥ 2.
      uv_xCx2: detections in full-image pixels (u = column, v = row), distorted; NaN: none.
      confidence_xC: each detection's confidence in [0, 1]; 0: none.
      a, b: the sigmoid ``E = 1 / (1 + exp(a·x + b))`` on pixel errors x; ``−b/a`` pixels is the
        error at which a view counts as half an inlier.
    """
    uv = jnp.asarray(uv_xCx2, jnp.float32)
    conf = jnp.asarray(confidence_xC, jnp.float32)
    C = cameras_lib.num_cameras(cams)
    if uv.shape[-2:] != (C, 2) or conf.shape != uv.shape[:-1]:
        raise ValueError(f"uv_xCx2, confidence_xC: expected shapes (..., {C}, 2) and (..., {C}) "
                         f"for {C} cameras, got {uv.shape} and {conf.shape}")
    if C < 2:
        raise ValueError(f"cams: triangulation needs at least 2 cameras, got {C}")
    lead = uv.shape[:-2]
    flat = jax.vmap(lambda u, c: _one_point(cams, u, c, a, b))(uv.reshape(-1, C, 2),
                                                                conf.reshape(-1, C))
    return Triangulation(*(x.reshape(*lead, *x.shape[1:]) for x in flat))


def count_failed(result: Triangulation) -> int:
    """How many points came out NaN (fewer than two agreeing views)."""
    return int(np.sum(np.asarray(result.num_views) < 2))
