"""How the views of a PVH read their mattes at world points: steps 2–3 of ``tcjax.streams.pvh``.

Internal to ``tcjax.streams.pvh`` (and its fast path ``tcjax.streams.pvh_sparse``): one view's
bilinear taps at projected points, the log factor it contributes, and the sum of those over views.
Mattes are float32 in [0, 1], flattened over (C, H, W); points are world metres.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from tcjax.geometry import cameras as cm


class Taps(NamedTuple):
    """Where one view reads its matte for N points: flat index of the top-left tap and weights."""

    i00: jax.Array  # (N,) int32 into all views' mattes, flattened
    fu: jax.Array  # (N,) weight of the right-hand column
    fv: jax.Array  # (N,) weight of the lower row
    sees: jax.Array  # (N,) bool: z > 0 and inside the image
    bad: jax.Array  # (N,) bool: NaN point or camera


def view_taps(cam: cm.Camera, base: jax.Array, X_Nx3: jax.Array) -> Taps:
    """Bilinear taps of one view (matte starting at flat index ``base``) for world points."""
    H, W = cam.height, cam.width
    uv, z = cm.project(cam, X_Nx3)
    u, v = uv[:, 0], uv[:, 1]
    sees = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    # NaN rays (NaN camera or point) fail every comparison; keep them NaN, not "outside".
    bad = jnp.isnan(z) | ((z > 0) & (jnp.isnan(u) | jnp.isnan(v)))
    # Indices must be sane even where the view does not see the point: the gathers promise bounds.
    u = jnp.where(sees, u, 0.0)
    v = jnp.where(sees, v, 0.0)
    u0 = jnp.minimum(jnp.floor(u), W - 2)
    v0 = jnp.minimum(jnp.floor(v), H - 2)
    i00 = base + v0.astype(jnp.int32) * W + u0.astype(jnp.int32)
    return Taps(i00, u - u0, v - v0, sees, bad)


def blend_log(mattes_flat: jax.Array, taps: Taps, W: int, outside_log: float,
              eps: float) -> jax.Array:
    """The log factor at the taps: ``log(clip(bilinear, eps, 1))``, or the outside policy."""

    def tap(offset):
        return mattes_flat.at[taps.i00 + offset].get(mode="promise_in_bounds")

    fu, fv = taps.fu, taps.fv
    top = tap(0) * (1 - fu) + tap(1) * fu
    bottom = tap(W) * (1 - fu) + tap(W + 1) * fu
    log_p = jnp.log(jnp.clip(top * (1 - fv) + bottom * fv, eps, 1.0))
    return jnp.where(taps.bad, jnp.nan, jnp.where(taps.sees, log_p, outside_log))


def log_occupancy(
    mattes_CxHxW: jax.Array, cameras: cm.Camera, X_Nx3: jax.Array, outside_log: float, eps: float
) -> tuple[jax.Array, jax.Array]:
    """Σ over views of log factors (N,) and the number of views that see each point (N,).

    A loop over views, software-pipelined: the taps of view c+1 are computed while view c is
    read, so XLA keeps them in the loop carry. Fused into the four gathers instead, the projection
    ran once per tap; and a vmap over views summed by a reduction over the leading axis, which
    XLA:CPU (jax 0.10) does many times slower than a running sum.
    """
    C, H, W = mattes_CxHxW.shape
    flat = mattes_CxHxW.reshape(-1)

    def taps_of(c):
        cam = jax.tree.map(lambda a: a[c], cameras)
        return view_taps(cam, c * (H * W), X_Nx3)

    def step(c, carry):
        total, seen, taps = carry
        upcoming = taps_of(jnp.minimum(c + 1, C - 1))
        total = total + blend_log(flat, taps, W, outside_log, eps)
        return total, seen + taps.sees.astype(jnp.int32), upcoming

    zeros = jnp.zeros(X_Nx3.shape[0], jnp.float32)
    total, seen, _ = lax.fori_loop(
        0, C, step, (zeros, zeros.astype(jnp.int32), taps_of(jnp.int32(0)))
    )
    return total, seen
