"""Soft foreground mattes by background subtraction against a clean plate.

The paper's probabilistic visual hull needs, per camera and frame, a soft foreground occupancy
``HxW`` float32 in [0, 1]. Without a segmentation network, the matte compares each frame with the
camera's clean plate (the empty scene). Two methods, chosen by name in the config:

- ``'colour_distance'``: a per-pixel distance in normalised chromaticity plus log luminance,
  after dividing out the frame's global brightness change. A shadow or a lighting drift changes
  luminance but hardly chromaticity, so luminance changes up to ``luma_tolerance`` are forgiven;
  the distance goes through a sigmoid; regions too small to be a body part are dropped, then
  grey-level morphology and a Gaussian blur.
- ``'mog2'``: OpenCV's Gaussian-mixture subtractor seeded once with the plate and then applied with
  a learning rate of 0, so that every frame is judged against the plate alone (pure, deterministic,
  order-independent). Its hard mask, with shadows as background, is softened by a Gaussian blur.

Both take one frame ``HxWx3`` or a batch ``TxHxWx3`` of uint8 BGR against one plate ``HxWx3``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import cv2
import numpy as np

# BT.601 luma weights in OpenCV's BGR channel order.
_LUMA_BGR = np.array([0.114, 0.587, 0.299], np.float32)


@dataclasses.dataclass(frozen=True)
class ColourDistanceParams:
    """Parameters of ``'colour_distance'``.

    Attributes:
      chroma_scale: difference of normalised chromaticity (b, g, r)/(b+g+r) that counts as one
        unit of distance.
      luma_scale: |log luminance ratio| beyond the tolerance that counts as one unit.
      luma_tolerance: |log luminance ratio| forgiven as shadow or lighting (0.4 ≈ a third darker).
      threshold: distance at the centre of the sigmoid; the matte crosses 0.5 a little beyond
        it, where the rescaling from ``noise_floor`` lets it (1.07 with the defaults).
      softness: width of the sigmoid, in distance units (smaller: harder edges).
      noise_floor: distance up to which the matte is exactly 0; the sigmoid is rescaled to start
        from 0 there. Sensor and codec noise keep every background pixel a little off the plate
        (distance ≈ 0.2–0.6 on mp4 frames): without a floor they all get mattes of a few
        per cent, which a PVH cannot tell from a faint performer and must sample everywhere.
        Measured on the synthetic capture at 240×136: non-zero matte pixels 99 % (no floor),
        10 % (0.5), 4.7 % (0.7) for a figure covering 1.5 %; the PVH's time falls with them, as
        it samples voxel by voxel only where the mattes are not exactly 0 or 1.
      dark_floor: grey levels added to every channel before ratios: chromaticity of near-black
        pixels is noise, and the floor pulls it towards grey.
      chroma_erode_radius: radius (pixels, 0: none) of a grey-level erosion of the chroma distance.
        Video codecs store chroma at half resolution, so colour bleeds a pixel or two past an edge;
        the erosion removes that halo (measured: IoU 0.84 → 0.94 on mp4v frames) at the cost of
        about a pixel at edges found by chroma alone (0.99 → 0.92 on uncompressed frames).
      gain_compensation: divide out the frame's global brightness change (median luminance ratio
        to the plate; the performer covers a minority of pixels, so the median is the background's).
      min_blob_fraction: connected regions of the matte's non-zero pixels (8-connected) smaller
        than this fraction of the image are removed (0: none), before the morphology. It removes
        the specks that sensor and codec noise leave beyond the noise floor, as an opening does,
        but by size rather than shape, so a limb a pixel or two wide that joins the body stays.
        0.0015: 49 pixels at 240×136, 3110 at 1920×1080. Measured on the demo's capture
        (``python -m benchmarks.matte_leg_recall``), against the opening of radius 1 it replaces:
        legs inside the mattes 0.92–1.0 per subject (0.65–0.98 with the opening; the subject
        whose trousers share the floor's colours is the low one), and fewer false pixels
        (3.3 ‰ of the image further than 20 px from every joint, against 4.3 ‰).
      open_radius, close_radius: radii (pixels, 0: none) of the grey-level opening (removes specks
        narrower than its disk, and limbs as narrow with them) and closing (fills pinholes)
        applied to the matte.
      smooth_sigma: Gaussian blur of the matte, pixels (0: none): averages the per-pixel decisions,
        suppressing sensor and compression noise and softening the edges.
    """

    chroma_scale: float = 0.035
    luma_scale: float = 0.25
    luma_tolerance: float = 0.4
    threshold: float = 1.0
    softness: float = 0.2
    noise_floor: float = 0.7
    dark_floor: float = 10.0
    chroma_erode_radius: int = 1
    gain_compensation: bool = True
    min_blob_fraction: float = 0.0015
    open_radius: int = 0
    close_radius: int = 2
    smooth_sigma: float = 1.0


@dataclasses.dataclass(frozen=True)
class Mog2Params:
    """Parameters of ``'mog2'`` (OpenCV's BackgroundSubtractorMOG2).

    Attributes:
      noise_sigma: expected per-channel noise of the video, grey levels; the plate's model gets
        variance ``noise_sigma²`` (a single plate has no spread to learn it from).
      var_threshold: squared distance over variance beyond which a pixel is foreground
        (OpenCV's ``varThreshold``; 16 ≈ 4 sigma).
      detect_shadows: let OpenCV label darker, same-colour pixels as shadow (then background).
      shadow_threshold: how much darker a shadow may be (OpenCV's ``tau``, 0.5: up to half).
      gain_compensation: as in ``ColourDistanceParams``, applied to the frame before the model.
      soften_sigma: Gaussian blur of the hard mask, pixels, giving the soft matte.
      open_radius, close_radius: morphology on the hard mask, as in ``ColourDistanceParams``.
    """

    noise_sigma: float = 4.0
    var_threshold: float = 16.0
    detect_shadows: bool = True
    shadow_threshold: float = 0.5
    gain_compensation: bool = True
    soften_sigma: float = 1.0
    open_radius: int = 1
    close_radius: int = 2


def _check_images(frame: np.ndarray, plate: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Validates shapes and dtypes; returns (frames TxHxWx3, plate HxWx3, batched)."""
    frame, plate = np.asarray(frame), np.asarray(plate)
    if plate.dtype != np.uint8 or plate.ndim != 3 or plate.shape[2] != 3:
        raise ValueError(f"plate: expected HxWx3 uint8, got {plate.shape} {plate.dtype}")
    if frame.dtype != np.uint8 or frame.ndim not in (3, 4) or frame.shape[-1] != 3:
        raise ValueError(f"frame: expected HxWx3 or TxHxWx3 uint8, got {frame.shape} {frame.dtype}")
    if frame.shape[-3:] != plate.shape:
        raise ValueError(
            f"frame: expected images of the plate's shape {plate.shape}, got {frame.shape}"
        )
    batched = frame.ndim == 4
    return (frame if batched else frame[None]), plate, batched


def _gaussian(image: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0 else image


def _morphology(mask_HxW: np.ndarray, open_radius: int, close_radius: int) -> np.ndarray:
    for op, r in ((cv2.MORPH_OPEN, open_radius), (cv2.MORPH_CLOSE, close_radius)):
        if r > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            mask_HxW = cv2.morphologyEx(mask_HxW, op, kernel)
    return mask_HxW


def _drop_small_blobs(matte_HxW: np.ndarray, min_fraction: float) -> np.ndarray:
    """The matte with its 8-connected regions of non-zero pixels smaller than ``min_fraction``
    of the image set to 0."""
    if min_fraction <= 0:
        return matte_HxW
    min_area = int(np.ceil(min_fraction * matte_HxW.size))
    _, labels, stats, _ = cv2.connectedComponentsWithStats(
        (matte_HxW > 0).astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False  # label 0 is the zero pixels
    return matte_HxW * keep[labels]


def _luma(images_x3: np.ndarray) -> np.ndarray:
    return images_x3 @ _LUMA_BGR


def _luma_planes(bgr: list[np.ndarray]) -> np.ndarray:
    """BT.601 luma of an image given as its three float32 planes (B, G, R)."""
    return _LUMA_BGR[0] * bgr[0] + _LUMA_BGR[1] * bgr[1] + _LUMA_BGR[2] * bgr[2]


def _brightness_gain(
    frames_TxHxWx3: np.ndarray, plate_HxWx3: np.ndarray, floor: float
) -> np.ndarray:
    """Per frame, the median luminance ratio frame/plate (T,), robust to the foreground."""
    ratio = (_luma(frames_TxHxWx3) + floor) / (_luma(plate_HxWx3) + floor)
    return np.median(ratio.reshape(len(ratio), -1), axis=1).astype(np.float32)


def _colour_distance(frames: np.ndarray, plate: np.ndarray, p: ColourDistanceParams) -> np.ndarray:
    # Decide per pixel first and smooth the matte afterwards: blurring the images instead would
    # smear a high-contrast figure into a halo of false foreground around it.
    # Written plane by plane in float32 with OpenCV's exp/log (faster than NumPy's): reductions
    # over a trailing axis of 3 and float64 temporaries made this the dataset build's bottleneck.
    floor = np.float32(p.dark_floor)
    b = [plane.astype(np.float32) + floor for plane in cv2.split(plate)]
    b_sum = b[0] + b[1] + b[2]
    chroma_b = [plane / b_sum for plane in b]
    log_luma_b = cv2.log(_luma_planes(b))
    kernel = None
    if p.chroma_erode_radius > 0:
        r = p.chroma_erode_radius
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    # A sigmoid rescaled so that the noise floor (and anything closer to the plate) gives 0.
    s0 = np.float32(1 / (1 + np.exp((p.threshold - p.noise_floor) / p.softness)))
    out = np.empty(frames.shape[:3], np.float32)
    for t, frame in enumerate(frames):
        f = [plane.astype(np.float32) + floor for plane in cv2.split(frame)]
        inv_sum = 1 / (f[0] + f[1] + f[2])
        d_chroma = sum(
            np.square(plane * inv_sum - ref) for plane, ref in zip(f, chroma_b, strict=True)
        )
        d_chroma = np.sqrt(d_chroma) * np.float32(1 / p.chroma_scale)
        if kernel is not None:
            # yuv420 video bleeds colour past edges; trust chroma only where a neighbourhood
            # has it.
            d_chroma = cv2.erode(d_chroma, kernel)
        log_ratio = cv2.log(_luma_planes(f)) - log_luma_b
        if p.gain_compensation:
            # The median over every other row and column: the same robust statistic of the
            # background at a quarter of the cost.
            log_ratio -= np.median(log_ratio[::2, ::2])
        d_luma = np.maximum(np.abs(log_ratio) - np.float32(p.luma_tolerance), 0)
        d_luma *= np.float32(1 / p.luma_scale)
        distance = cv2.magnitude(d_chroma, d_luma)
        z = (distance - np.float32(p.threshold)) * np.float32(-1 / p.softness)
        sigmoid = 1 / (1 + cv2.exp(z))
        matte = _drop_small_blobs(np.maximum((sigmoid - s0) * (1 / (1 - s0)), 0),
                                  p.min_blob_fraction)
        out[t] = _gaussian(_morphology(matte, p.open_radius, p.close_radius), p.smooth_sigma)
    return np.clip(out, 0, 1, out=out)


def _mog2(frames: np.ndarray, plate: np.ndarray, p: Mog2Params) -> np.ndarray:
    model = cv2.createBackgroundSubtractorMOG2(
        history=1, varThreshold=p.var_threshold, detectShadows=p.detect_shadows
    )
    var = float(p.noise_sigma) ** 2
    model.setVarInit(var)
    model.setVarMin(var)
    model.setShadowThreshold(p.shadow_threshold)
    model.apply(plate, learningRate=1.0)  # one frame with rate 1 makes the plate the model
    if p.gain_compensation:
        gain = _brightness_gain(frames.astype(np.float32), plate.astype(np.float32), 10.0)
        frames = np.clip(np.rint(frames / gain[:, None, None, None]), 0, 255).astype(np.uint8)
    out = []
    for frame in frames:
        # Rate 0 leaves the model untouched: each frame is judged against the plate alone.
        mask = (model.apply(frame, learningRate=0.0) == 255).astype(np.float32)
        mask = _morphology(mask, p.open_radius, p.close_radius)
        out.append(np.clip(_gaussian(mask, p.soften_sigma), 0, 1))
    return np.stack(out).astype(np.float32)


METHODS: Mapping[str, tuple[type, Callable[[np.ndarray, np.ndarray, Any], np.ndarray]]] = {
    "colour_distance": (ColourDistanceParams, _colour_distance),
    "mog2": (Mog2Params, _mog2),
}


def _make_params(method: str, params: Mapping[str, Any]) -> Any:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {sorted(METHODS)}, got {method!r}")
    cls = METHODS[method][0]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, value in params.items():
        if name not in fields:
            raise ValueError(f"{name}: not a parameter of {method!r} (known: {sorted(fields)})")
        default = fields[name].default
        if isinstance(default, bool):
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"{name}: expected a bool, got {value!r}")
        elif isinstance(default, int):
            if int(value) != value or value < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {value!r}")
        elif not np.isfinite(value) or value < 0:
            raise ValueError(f"{name}: expected a non-negative number, got {value!r}")
    out = cls(**params)
    positive = ("chroma_scale", "luma_scale", "softness", "noise_sigma", "var_threshold")
    for name in positive:
        if name in fields and not getattr(out, name) > 0:
            raise ValueError(f"{name}: expected a positive number, got {getattr(out, name)!r}")
    if method == "colour_distance" and not out.min_blob_fraction < 1:
        raise ValueError(
            f"min_blob_fraction: expected a fraction of the image below 1, got "
            f"{out.min_blob_fraction!r}"
        )
    if method == "colour_distance" and not out.noise_floor < out.threshold:
        raise ValueError(
            f"noise_floor: expected below threshold ({out.threshold!r}), got {out.noise_floor!r}"
        )
    return out


def soft_matte(
    frame: np.ndarray, plate: np.ndarray, method: str = "colour_distance", **params: Any
) -> np.ndarray:
    """Soft foreground matte of ``frame`` against the clean ``plate``.

    Args:
      frame: HxWx3 or TxHxWx3 uint8 BGR image(s) of one camera.
      plate: HxWx3 uint8 BGR clean plate of the same camera.
      method: a key of ``METHODS`` ('colour_distance' or 'mog2').
      **params: fields of the method's parameter dataclass (``ColourDistanceParams``,
        ``Mog2Params``) overriding its defaults, e.g. ``threshold=1.2``.

    Returns:
      HxW (or TxHxW) float32 in [0, 1]: 1 is foreground. Pure and deterministic.
    """
    frames, plate, batched = _check_images(frame, plate)
    p = _make_params(method, params)
    matte = METHODS[method][1](frames, plate, p)
    return matte if batched else matte[0]
