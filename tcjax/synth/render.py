"""Rendering the capsule body into each camera over a textured static room, with lighting noise.

Cost follows the body, not the image. Per view, each capsule is ray-cast analytically only over
a square patch of pixels covering its projection, and the patches are merged by a z-buffer inside
a crop around the whole body. Patch and crop sizes are static (``RenderPlan``, measured from the
motions before rendering) so the whole batch of views runs under one ``jax.jit``. The z-buffer
holds packed int32 keys ``depth | capsule | shade``, so a ``min`` keeps the nearest surface's
colour. The room, seen from each camera, is ray-cast once per camera (the clean plate); per frame
the body crop is pasted onto it and a lighting gain and sensor noise are applied with OpenCV
(``photometry``).

Images are HxWx3 uint8 BGR (OpenCV), pixel centres at integers (docs/conventions.md).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from tcjax.geometry import cameras
from tcjax.geometry.cameras import Camera
from tcjax.synth.checks import check_shape
from tcjax.synth.photometry import Lighting, LitPlates, finish_frame

logger = logging.getLogger(__name__)

EMPTY = np.int32(np.iinfo(np.int32).max)
"""z-buffer value of a pixel no capsule covers."""
MAX_CAPSULES = 31  # capsule id 31 is EMPTY's low bits
_DEPTH_BITS, _ID_BITS, _SHADE_BITS = 18, 5, 8
_DEPTH_RANGE_M = 16.0
LIGHT_DIRECTION = np.array([0.35, 1.0, 0.25]) / np.linalg.norm([0.35, 1.0, 0.25])
"""World direction towards the key light (mostly from above)."""


# ----------------------------------------------------------------------------- the room


@dataclasses.dataclass(frozen=True, eq=False)
class Room:
    """A textured box around the capture area: floor y = 0, walls |x|, |z| = half_size, ceiling.

    Attributes:
      half_size_m, height_m: room geometry, metres.
      floor_tiles_NxNx3, wall_panels_Nx3: BGR colours (float, 0..255) of floor tiles and wall
        panels, indexed by tile coordinates modulo N.
      noise_NxN: a periodic value-noise lattice in [-1, 1] for fine texture.
    """

    half_size_m: float
    height_m: float
    floor_tiles_NxNx3: np.ndarray
    wall_panels_Nx3: np.ndarray
    noise_NxN: np.ndarray


def make_room(rng: np.random.Generator, half_size_m: float = 8.0, height_m: float = 4.5) -> Room:
    """A room with random muted tile and panel colours and a noise lattice, from ``rng``."""
    n = 32
    base_floor = rng.uniform(70, 150, size=3)
    floor = base_floor * rng.uniform(0.75, 1.25, size=(n, n, 1)) + rng.normal(0, 8, (n, n, 3))
    panels = rng.uniform(60, 200, size=(n, 3))
    return Room(half_size_m, height_m, np.clip(floor, 0, 255), panels, rng.uniform(-1, 1, (n, n)))


def _value_noise(lattice: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a periodic lattice at real coordinates (lattice units)."""
    n = lattice.shape[0]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    i0, j0 = x0.astype(np.int64) % n, y0.astype(np.int64) % n
    i1, j1 = (i0 + 1) % n, (j0 + 1) % n
    top = lattice[i0, j0] * (1 - fx) + lattice[i1, j0] * fx
    bottom = lattice[i0, j1] * (1 - fx) + lattice[i1, j1] * fx
    return top * (1 - fy) + bottom * fy


def _room_colour(room: Room, origin_3: np.ndarray, dirs_Nx3: np.ndarray) -> np.ndarray:
    """BGR colour (N, 3) float where world rays from ``origin_3`` first meet the room."""
    with np.errstate(divide="ignore", invalid="ignore"):
        hits = []
        # Planes: floor, ceiling, walls x = ±L, z = ±L; distance along each ray (inf if behind).
        for axis, value in (
            (1, 0.0),
            (1, room.height_m),
            (0, room.half_size_m),
            (0, -room.half_size_m),
            (2, room.half_size_m),
            (2, -room.half_size_m),
        ):
            s = (value - origin_3[axis]) / dirs_Nx3[:, axis]
            hits.append(np.where(s > 1e-6, s, np.inf))
    hits = np.stack(hits, axis=-1)
    surface = np.argmin(hits, axis=-1)
    p = origin_3 + dirs_Nx3 * hits.min(axis=-1, keepdims=True)
    colour = np.empty((len(p), 3))
    n = room.noise_NxN

    floor = surface == 0
    fx, fz = p[floor, 0], p[floor, 2]
    tile = room.floor_tiles_NxNx3[
        np.floor(fx / 0.5).astype(np.int64) % len(room.floor_tiles_NxNx3),
        np.floor(fz / 0.5).astype(np.int64) % len(room.floor_tiles_NxNx3),
    ]
    grout = (np.minimum((fx / 0.5) % 1, (fz / 0.5) % 1) < 0.04)[:, None]
    fine = 1 + 0.12 * _value_noise(n, fx / 0.07, fz / 0.07)[:, None]
    colour[floor] = np.where(grout, 0.55 * tile, tile * fine)

    ceiling = surface == 1
    colour[ceiling] = 200 + 15 * _value_noise(n, p[ceiling, 0], p[ceiling, 2])[:, None]

    wall = surface >= 2
    along = np.where(surface[wall] < 4, p[wall, 2], p[wall, 0]) + 3.1 * surface[wall]
    y = p[wall, 1]
    panel = room.wall_panels_Nx3[np.floor(along / 1.2).astype(np.int64) % len(room.wall_panels_Nx3)]
    fine = 1 + 0.1 * _value_noise(n, along / 0.05, y / 0.05)[:, None]
    band = ((y > 1.0) & (y < 1.12))[:, None]
    skirting = (y < 0.15)[:, None]
    colour[wall] = np.where(skirting, 40.0, np.where(band, 0.6 * panel, panel * fine))
    return colour


def render_background(cam: Camera, room: Room, supersample: int = 2,
                      rows_per_chunk: int = 68) -> np.ndarray:
    """The empty room seen by ``cam`` (its clean plate), HxWx3 uint8 BGR, with lens vignetting.

    Each pixel averages ``supersample²`` rays (through ``cameras.pixel_to_ray``, so the lens
    distortion is the calibrated one) to keep fine texture from aliasing. Rays are traced
    ``rows_per_chunk`` image rows at a time, so that the float64 temporaries of a 1920×1080
    plate stay in tens of MB, not GB (the result does not depend on it).
    """
    W, H = cam.width, cam.height
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    camera = _float32_camera(cam)
    colour = np.empty((H, W, 3))
    for top in range(0, H, rows_per_chunk):
        rows = np.arange(top, min(top + rows_per_chunk, H))
        u = (np.arange(W)[None, :, None, None] + offsets[None, None, None, :]).astype(np.float64)
        v = (rows[:, None, None, None] + offsets[None, None, :, None]).astype(np.float64)
        u, v = np.broadcast_arrays(u, v)
        uv = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float32)
        origin, dirs = _pixel_to_ray(camera, uv)
        rays = _room_colour(room, np.asarray(origin, np.float64), np.asarray(dirs, np.float64))
        colour[rows] = rays.reshape(len(rows), W, supersample * supersample, 3).mean(axis=2)
    xn = (np.arange(W) - (W - 1) / 2) / (W / 2)
    yn = (np.arange(H) - (H - 1) / 2) / (W / 2)
    vignette = 1 - 0.18 * (xn[None, :] ** 2 + yn[:, None] ** 2)
    return np.clip(np.round(colour * vignette[..., None]), 0, 255).astype(np.uint8)


# Jitted once per image size: eagerly, their fixed-point loops would compile at every call.
_pixel_to_ray = jax.jit(cameras.pixel_to_ray)
_project = jax.jit(cameras.project)
_world_to_camera = jax.jit(cameras.world_to_camera)


def _float32_camera(cam: Camera) -> Camera:
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), cam)


@jax.jit
def _pixel_rays(cam: Camera) -> jax.Array:
    u, v = jnp.meshgrid(jnp.arange(cam.width), jnp.arange(cam.height))
    uv = jnp.stack([u.ravel(), v.ravel()], axis=-1).astype(jnp.float32)
    xy = cameras.undistort_points(cam, uv)
    d = jnp.concatenate([xy, jnp.ones_like(xy[:, :1])], axis=-1)
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return d.T.reshape(3, cam.height, cam.width)


def camera_rays(cam: Camera) -> np.ndarray:
    """Unit ray directions in the camera frame through every pixel centre, (3, H, W) float32."""
    return np.asarray(_pixel_rays(_float32_camera(cam)))


# ----------------------------------------------------------------------------- planning patches


def capsule_boxes(
    cam: Camera, a_TxKx3: np.ndarray, b_TxKx3: np.ndarray, radius_K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel boxes of capsules: ``lo_TxKx2, hi_TxKx2`` (u, v) and ``visible_TxK``.

    The box holds the projected end points grown by the largest projected radius of the end
    spheres: a sphere seen at angle θ off the optical axis under half-angle α = asin(r / d)
    reaches ``f (tan(θ + α) − tan θ)`` radially, ``f tan α / cos θ`` across; times the largest
    local stretch of the radial distortion, ``1 + 3 |k1| tan²(θ + α)``, plus one pixel. The
    capsule is the hull of its end spheres and lies between them. ``visible`` is False for
    capsules reaching behind the camera or too wide an angle off the axis (they are not drawn).
    """
    a_TxKx3 = check_shape("a_TxKx3", a_TxKx3, (None, None, 3))
    T, K, _ = a_TxKx3.shape
    b_TxKx3 = check_shape("b_TxKx3", b_TxKx3, (T, K, 3))
    radius_K = check_shape("radius_K", radius_K, (K,))
    ends = np.concatenate([a_TxKx3, b_TxKx3], axis=1).reshape(-1, 3).astype(np.float32)
    cam32 = _float32_camera(cam)
    uv, _ = _project(cam32, ends)
    uv = np.asarray(uv, np.float64).reshape(T, 2, K, 2)
    p_cam = np.asarray(_world_to_camera(cam32, ends), np.float64).reshape(T, 2, K, 3)
    d = np.linalg.norm(p_cam, axis=-1)
    r = np.asarray(radius_K, np.float64)
    theta = np.arccos(np.clip(p_cam[..., 2] / d, -1.0, 1.0))
    alpha = np.arcsin(np.clip(r / np.maximum(d, 1e-9), 0.0, 1.0))
    outer = np.minimum(theta + alpha, np.deg2rad(80.0))
    radial = np.tan(outer) - np.tan(theta)
    across = np.tan(alpha) / np.cos(np.minimum(theta, np.deg2rad(80.0)))
    stretch = 1 + 3 * abs(float(cam.dist[0])) * np.tan(outer) ** 2
    focal = float(max(cam.fx, cam.fy))
    r_px = (focal * np.maximum(radial, across) * stretch + 1.0).max(axis=1)
    visible = ((p_cam[..., 2] - r > 0.05) & (theta + alpha < np.deg2rad(80.0))).all(axis=1)
    lo = uv.min(axis=1) - r_px[..., None]
    hi = uv.max(axis=1) + r_px[..., None]
    return lo, hi, visible


def _round_up(x: int, multiple: int) -> int:
    return int(-(-x // multiple) * multiple)


@dataclasses.dataclass(frozen=True)
class RenderPlan:
    """Static sizes of one rendering setup (hashable: a jit static argument).

    Attributes:
      width, height: image size.
      crop: (rows, cols) of the z-buffer crop that holds the whole body in any view.
      groups: ((capsule indices), patch side S) for capsules sharing a patch size.
    """

    width: int
    height: int
    crop: tuple[int, int]
    groups: tuple[tuple[tuple[int, ...], int], ...]

    @property
    def patch_sizes(self) -> dict[int, int]:
        return {k: s for ids, s in self.groups for k in ids}


def plan_render(
    rig: Sequence[Camera],
    endpoints: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    multiple: int = 8,
) -> RenderPlan:
    """Patch and crop sizes that cover every capsule in every view of every take given.

    Args:
      rig: the cameras (equal image sizes).
      endpoints: per take ``(a_TxKx3, b_TxKx3, radius_K)``, world metres (``capsule_endpoints``).
      multiple: sizes are rounded up to this, so that similar captures share compiled code.
    """
    if not endpoints:
        raise ValueError("endpoints: expected at least one take")
    width, height = rig[0].width, rig[0].height
    K = endpoints[0][0].shape[1]
    if K > MAX_CAPSULES:
        raise ValueError(f"endpoints: at most {MAX_CAPSULES} capsules, got {K}")
    patch = np.zeros(K)
    crop = np.zeros(2)
    for cam in rig:
        for a, b, radius in endpoints:
            lo, hi, visible = capsule_boxes(cam, a, b, radius)
            extent = np.where(visible[..., None], hi - lo, 0.0)
            patch = np.maximum(patch, extent.max(axis=(0, 2)))
            lo_img = np.clip(lo, 0, [width, height])
            hi_img = np.clip(hi, 0, [width, height])
            big = np.where(visible[..., None], hi_img, -np.inf).max(1)
            small = np.where(visible[..., None], lo_img, np.inf).min(1)
            crop = np.maximum(crop, (big - small).max(axis=0))
    limit = min(width, height)
    sizes = [min(_round_up(int(np.ceil(s)) + 1, multiple), limit) for s in patch]
    if max(np.ceil(patch) + 1) > limit:
        logger.warning("a capsule comes so close to a camera that it exceeds the image; clipped")
    crop_rc = (
        min(_round_up(int(np.ceil(crop[1])) + 1, multiple), height),
        min(_round_up(int(np.ceil(crop[0])) + 1, multiple), width),
    )
    sizes = [min(s, crop_rc[0], crop_rc[1]) for s in sizes]
    groups = tuple(
        (tuple(int(k) for k in np.flatnonzero(np.array(sizes) == s)), int(s))
        for s in sorted(set(sizes))
    )
    return RenderPlan(width, height, crop_rc, groups)


def place_patches(
    plan: RenderPlan, lo_TxKx2: np.ndarray, visible_TxK: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Integer placements: crop origins ``(T, 2)`` and patch origins ``(T, K, 2)`` relative to the
    crop, both (row, col). Clamping keeps every patch inside the crop and the crop inside the
    image; since each is at least as large as what it must hold, no visible pixel is lost."""
    lo_TxKx2 = check_shape("lo_TxKx2", lo_TxKx2, (None, None, 2))
    visible_TxK = check_shape("visible_TxK", visible_TxK, lo_TxKx2.shape[:2])
    Hc, Wc = plan.crop
    K = lo_TxKx2.shape[1]
    size_K = np.array([plan.patch_sizes[k] for k in range(K)])
    lo_rc = np.floor(lo_TxKx2[..., ::-1])
    body_lo = np.where(visible_TxK[..., None], lo_rc, np.inf).min(axis=1)
    body_lo = np.where(np.isfinite(body_lo), body_lo, 0)
    crop = np.clip(body_lo, 0, [plan.height - Hc, plan.width - Wc]).astype(np.int32)
    rel = lo_rc - crop[:, None, :]
    patch = np.clip(rel, 0, np.stack([Hc - size_K, Wc - size_K], axis=-1)).astype(np.int32)
    return crop, patch


# ----------------------------------------------------------------------------- the ray caster


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def capsule_keys(
    rd: tuple[jax.Array, jax.Array, jax.Array],
    a: jax.Array,
    b: jax.Array,
    r: jax.Array,
    light: jax.Array,
    capsule_id: jax.Array | int,
) -> jax.Array:
    """Packed z-buffer keys of rays ``rd`` (3 planes (S, S), unit, from the camera centre) against
    one capsule ``a``–``b`` (camera frame, metres) of radius ``r``; EMPTY where they miss.

    Analytic ray–capsule intersection (cylinder body, then the end sphere on the side hit), then
    Lambert shading from ``light`` (camera frame) plus a view-facing fill, quantised to 8 bits.
    """
    ba = b - a
    baba = _dot(ba, ba)
    bard = _dot(rd, ba)
    baoa = -_dot(a, ba)
    rdoa = -_dot(rd, a)
    oaoa = _dot(a, a)
    qa = jnp.maximum(baba - bard * bard, 1e-12)
    qb = baba * rdoa - baoa * bard
    qc = baba * oaoa - baoa * baoa - r * r * baba
    h = qb * qb - qa * qc
    t = (-qb - jnp.sqrt(jnp.maximum(h, 0.0))) / qa
    y = baoa + t * bard
    on_body = (y > 0) & (y < baba)
    # Otherwise the ray meets the end sphere on the side of y (a below 0, b beyond baba).
    use_b = y >= baba
    cx, cy, cz = (jnp.where(use_b, b[i], a[i]) for i in range(3))
    sb = -(rd[0] * cx + rd[1] * cy + rd[2] * cz)
    sc = cx * cx + cy * cy + cz * cz - r * r
    hs = sb * sb - sc
    t_cap = -sb - jnp.sqrt(jnp.maximum(hs, 0.0))
    hit = (h >= 0) & (on_body | (hs > 0))
    t = jnp.where(on_body, t, t_cap)
    # Normal: from the nearest axis point to the hit point.
    s = jnp.clip((t * bard - _dot(a, ba)) / baba, 0.0, 1.0)
    n = [(t * rd[i] - a[i] - s * ba[i]) / r for i in range(3)]
    shade = 0.25 + 0.55 * jnp.maximum(_dot(n, light), 0.0) + 0.2 * jnp.maximum(-_dot(n, rd), 0.0)
    shade_q = jnp.clip(shade * 255.0, 0.0, 255.0).astype(jnp.int32)
    depth = t * rd[2]
    scale = (2**_DEPTH_BITS) / _DEPTH_RANGE_M
    depth_q = jnp.clip(depth * scale, 0.0, 2**_DEPTH_BITS - 2).astype(jnp.int32)
    key = (depth_q << (_ID_BITS + _SHADE_BITS)) | (capsule_id << _SHADE_BITS) | shade_q
    return jnp.where(hit & (depth > 0), key, EMPTY)


def _render_view(rays, R, t, light_world, albedo, radius, plan, a, b, crop, patch, visible, gain):
    """One view: (Hc, Wc, 3) uint8 body colours and (Hc, Wc) uint8 mask (255 on the body)."""
    a_c = a @ R.T + t
    b_c = b @ R.T + t
    light = R @ light_world
    Hc, Wc = plan.crop
    zbuf = jnp.full((Hc, Wc), EMPTY, jnp.int32)
    for ids, S in plan.groups:
        idx = np.asarray(ids)

        def keys_of(a_k, b_k, r_k, p_k, k, S=S):
            rd = jax.lax.dynamic_slice(rays, (0, crop[0] + p_k[0], crop[1] + p_k[1]), (3, S, S))
            return capsule_keys((rd[0], rd[1], rd[2]), a_k, b_k, r_k, light, k)

        keys = jax.vmap(keys_of)(a_c[idx], b_c[idx], radius[idx], patch[idx], jnp.asarray(idx))
        keys = jnp.where(visible[idx][:, None, None], keys, EMPTY)
        rel = patch[idx]

        def merge(i, z, keys=keys, rel=rel, S=S):
            current = jax.lax.dynamic_slice(z, (rel[i, 0], rel[i, 1]), (S, S))
            return jax.lax.dynamic_update_slice(
                z, jnp.minimum(current, keys[i]), (rel[i, 0], rel[i, 1])
            )

        zbuf = jax.lax.fori_loop(0, len(ids), merge, zbuf)
    low = zbuf & ((1 << (_ID_BITS + _SHADE_BITS)) - 1)
    capsule = low >> _SHADE_BITS
    shade = (low & ((1 << _SHADE_BITS) - 1)).astype(jnp.float32) * (1.0 / 255.0)
    colour = jnp.clip(albedo[capsule] * (shade * gain)[..., None] + 0.5, 0.0, 255.0)
    colour = colour.astype(jnp.uint8)
    mask = jnp.where(zbuf != EMPTY, 255, 0).astype(jnp.uint8)
    return colour, mask


@functools.partial(jax.jit, static_argnames=("plan",))
def render_body_crops(
    rays_3xHxW: jax.Array,
    R: jax.Array,
    t: jax.Array,
    light_world: jax.Array,
    albedo_32x3: jax.Array,
    radius_K: jax.Array,
    a_BxKx3: jax.Array,
    b_BxKx3: jax.Array,
    crop_Bx2: jax.Array,
    patch_BxKx2: jax.Array,
    visible_BxK: jax.Array,
    gain_B: jax.Array,
    plan: RenderPlan,
) -> tuple[jax.Array, jax.Array]:
    """The body in B views of one camera: colours (B, Hc, Wc, 3) uint8 BGR and masks (B, Hc, Wc)
    uint8, each at its crop origin ``crop_Bx2`` (row, col). Capsule end points are world metres;
    ``albedo_32x3`` (float32 BGR 0..255) is indexed by capsule id (row 31 unused); colours are
    multiplied by the frame's lighting ``gain_B``."""

    def view(xs):
        return _render_view(rays_3xHxW, R, t, light_world, albedo_32x3, radius_K, plan, *xs)

    return jax.lax.map(view, (a_BxKx3, b_BxKx3, crop_Bx2, patch_BxKx2, visible_BxK, gain_B))


# ----------------------------------------------------------------------------- a camera's video


@dataclasses.dataclass(frozen=True, eq=False)
class BodyAppearance:
    """What the renderer needs of a body: ``radius_K`` metres and ``albedo_Kx3`` BGR 0..255."""

    radius_K: np.ndarray
    albedo_Kx3: np.ndarray


def render_camera(
    cam: Camera,
    plan: RenderPlan,
    plate: np.ndarray,
    lighting: Lighting,
    appearance: BodyAppearance,
    a_TxKx3: np.ndarray,
    b_TxKx3: np.ndarray,
    batch: int = 32,
) -> Iterator[np.ndarray]:
    """The video of one camera, frame by frame (HxWx3 uint8 BGR), rendered ``batch`` at a time.

    The last batch is padded by repeating its final frame, so every call has one static shape.
    """
    a_TxKx3 = check_shape("a_TxKx3", a_TxKx3, (None, None, 3))
    T, K, _ = a_TxKx3.shape
    check_shape("b_TxKx3", b_TxKx3, (T, K, 3))
    check_shape("plate", plate, (cam.height, cam.width, 3))
    check_shape("lighting.gain_T", lighting.gain_T, (T,))
    rays = jnp.asarray(camera_rays(cam))
    radius = np.asarray(appearance.radius_K, np.float32)
    albedo = np.zeros((MAX_CAPSULES + 1, 3), np.float32)
    albedo[:K] = appearance.albedo_Kx3
    lo, hi, visible = capsule_boxes(cam, a_TxKx3, b_TxKx3, radius)
    crop, patch = place_patches(plan, lo, visible)
    consts = (
        rays,
        jnp.asarray(cam.R),
        jnp.asarray(cam.t),
        jnp.asarray(LIGHT_DIRECTION, jnp.float32),
        jnp.asarray(albedo),
        jnp.asarray(radius),
    )
    gain = np.asarray(lighting.gain_T, np.float32)
    lit = LitPlates(plate)
    for start in range(0, T, batch):
        sel = np.minimum(np.arange(start, start + batch), T - 1)
        colour, mask = render_body_crops(
            *consts,
            a_TxKx3[sel],
            b_TxKx3[sel],
            crop[sel],
            patch[sel],
            visible[sel],
            gain[sel],
            plan=plan,
        )
        colour, mask = np.asarray(colour), np.asarray(mask)
        for i in range(min(batch, T - start)):
            f = start + i
            yield finish_frame(
                lit(gain[f]), colour[i], mask[i], crop[f], lighting, lighting.noise_offset_Tx2[f]
            )
