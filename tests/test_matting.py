"""tcjax.streams.matting: synthetic plate + rendered figure with lighting noise → matte vs the
truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tcjax.formats import totalcapture as tc
from tcjax.streams import matting

H, W = 120, 160


def textured_plate(seed: int = 0) -> np.ndarray:
    """A coloured, textured static background, HxWx3 uint8 BGR."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (H, W, 3)).astype(np.float32), (0, 0), 4)
    noise /= noise.std()
    base = np.array([90, 140, 120], np.float32)  # greenish-grey wall
    yy, xx = np.mgrid[0:H, 0:W]
    stripes = 25 * (np.sin(xx / 6.0) > 0.6)[..., None]
    return np.clip(base + 30 * noise + stripes, 0, 255).astype(np.uint8)


def figure_mask() -> np.ndarray:
    """A person-like silhouette (torso ellipse, head, legs), HxW bool."""
    mask = np.zeros((H, W), np.uint8)
    cv2.ellipse(mask, (80, 60), (14, 26), 0, 0, 360, 1, -1)
    cv2.circle(mask, (80, 26), 9, 1, -1)
    cv2.rectangle(mask, (70, 80), (77, 112), 1, -1)
    cv2.rectangle(mask, (83, 80), (90, 112), 1, -1)
    return mask.astype(bool)


def render(plate: np.ndarray, seed: int, gain: float = 0.92, shadow: bool = True):
    """The plate under changed lighting, a cast shadow, a textured figure and sensor noise."""
    rng = np.random.default_rng(seed)
    img = plate.astype(np.float32) * gain
    truth = figure_mask()
    if shadow:  # soft shadow on the floor to the figure's right: darker, same colour
        shade = np.zeros((H, W), np.float32)
        cv2.ellipse(shade, (110, 108), (25, 7), 0, 0, 360, 1.0, -1)
        shade = cv2.GaussianBlur(shade, (0, 0), 2)
        img *= (1 - 0.35 * shade)[..., None]
    cloth = np.array([150, 60, 40], np.float32)  # blue shirt, BGR
    tex = cv2.GaussianBlur(rng.normal(0, 12, (H, W, 3)).astype(np.float32), (0, 0), 1.5)
    skin = np.array([120, 150, 200], np.float32)
    colour = np.where((np.arange(H) < 36)[:, None, None], skin, cloth) + tex
    img = np.where(truth[..., None], colour, img)
    img += rng.normal(0, 3, img.shape)  # sensor noise
    return np.clip(img, 0, 255).astype(np.uint8), truth


def iou(matte: np.ndarray, truth: np.ndarray) -> float:
    fg = matte > 0.5
    return float((fg & truth).sum() / (fg | truth).sum())


@pytest.mark.parametrize("method, min_iou", [("colour_distance", 0.85), ("mog2", 0.9)])
def test_matte_matches_rendered_figure(method, min_iou):
    plate = textured_plate()
    frame, truth = render(plate, seed=1)
    matte = matting.soft_matte(frame, plate, method)
    assert matte.shape == (H, W) and matte.dtype == np.float32
    assert 0 <= matte.min() and matte.max() <= 1
    assert iou(matte, truth) > min_iou
    # High inside, low outside, away from the edges where a soft matte is allowed to be soft.
    inner = cv2.erode(truth.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    outer = ~cv2.dilate(truth.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert matte[inner].mean() > 0.9
    assert matte[outer].mean() < 0.05


def test_matte_survives_the_video_codec(tmp_path):
    """Frames go through mp4v (as synthetic and real captures do); the plate is lossless PNG."""
    plate = textured_plate()
    frames, truths = zip(*(render(plate, seed=s) for s in range(2)), strict=True)
    path = tmp_path / "TC_S1_rom1_cam1.mp4"
    tc.write_video(path, np.stack(frames))
    decoded = tc.read_video(path)
    for method, min_iou in (("colour_distance", 0.9), ("mog2", 0.8)):
        mattes = matting.soft_matte(decoded, plate, method)
        for matte, truth in zip(mattes, truths, strict=True):
            assert iou(matte, truth) > min_iou, method
    # The codec's colour bleed is what chroma erosion is for: without it the halo costs IoU.
    no_erosion = matting.soft_matte(decoded[0], plate, chroma_erode_radius=0)
    with_erosion = matting.soft_matte(decoded[0], plate)
    assert iou(with_erosion, truths[0]) > iou(no_erosion, truths[0]) + 0.03


def test_colour_distance_forgives_shadow_and_lighting():
    plate = textured_plate()
    frame, truth = render(plate, seed=2, gain=0.8, shadow=True)
    matte = matting.soft_matte(frame, plate)
    shadow_region = np.zeros((H, W), np.uint8)
    cv2.ellipse(shadow_region, (110, 108), (20, 5), 0, 0, 360, 1, -1)
    assert matte[shadow_region.astype(bool) & ~truth].mean() < 0.1
    # Without the luminance tolerance the same shadow is (wrongly) foreground: the knob matters.
    strict = matting.soft_matte(frame, plate, luma_tolerance=0.0, gain_compensation=False)
    assert strict[shadow_region.astype(bool) & ~truth].mean() > 0.5


def test_same_chroma_darker_figure_is_found_by_luminance():
    plate = textured_plate()
    frame = plate.copy()
    truth = figure_mask()
    frame[truth] = (plate[truth] * 0.25).astype(np.uint8)  # same colour, far darker than a shadow
    matte = matting.soft_matte(frame, plate)
    assert iou(matte, truth) > 0.85


def test_batched_equals_per_frame_and_is_deterministic():
    plate = textured_plate()
    frames = np.stack([render(plate, seed=s)[0] for s in range(3)])
    for method in matting.METHODS:
        batch = matting.soft_matte(frames, plate, method)
        assert batch.shape == (3, H, W)
        for t in range(3):
            np.testing.assert_array_equal(batch[t], matting.soft_matte(frames[t], plate, method))
        np.testing.assert_array_equal(batch, matting.soft_matte(frames, plate, method))


def test_empty_scene_gives_empty_matte():
    plate = textured_plate()
    rng = np.random.default_rng(3)
    frame = np.clip(plate * 1.05 + rng.normal(0, 3, plate.shape), 0, 255).astype(np.uint8)
    for method in matting.METHODS:
        matte = matting.soft_matte(frame, plate, method)
        assert (matte > 0.5).sum() == 0 and matte.mean() < 0.03, method


def test_background_noise_gives_exact_zeros():
    # A PVH skips what a view sees as exactly 0; noise must not leave the background at a few
    # per cent everywhere.
    plate = textured_plate()
    frame, truth = render(plate, seed=5, shadow=False)
    background = ~cv2.dilate(truth.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    floored = matting.soft_matte(frame, plate)
    assert (floored[background] == 0).mean() > 0.99
    unfloored = matting.soft_matte(frame, plate, noise_floor=0.0)
    assert (unfloored[background] == 0).mean() < 0.5
    # The floor costs the figure little.
    assert iou(floored, truth) > iou(unfloored, truth) - 0.03


def test_small_blobs_go_and_thin_limbs_that_join_the_body_stay():
    # Specks (noise beyond the noise floor) are dropped by their size; a limb two pixels wide is
    # kept because it joins the body. An opening of radius 1 (the default before the size
    # filter) drops the limb too.
    plate = textured_plate()
    frame = plate.copy()
    cloth = np.array([150, 60, 40], np.uint8)
    cv2.ellipse(frame, (80, 60), (14, 26), 0, 0, 360, cloth.tolist(), -1)
    frame[86:118, 79:81] = cloth  # a leg 2 pixels wide hanging from the torso, 32 pixels long
    specks = [(20, 20), (100, 30), (30, 130), (105, 140)]
    for r, c in specks:
        frame[r:r + 4, c:c + 4] = cloth
    default = matting.soft_matte(frame, plate)
    assert default[88:101, 80].min() > 0.4  # its lower end fades where the wall's colour is near
    for r, c in specks:
        assert default[r - 2:r + 6, c - 2:c + 6].max() == 0, (r, c)
    opened = matting.soft_matte(frame, plate, open_radius=1, min_blob_fraction=0.0)
    assert opened[92:114, 80].max() < 0.1
    kept = matting.soft_matte(frame, plate, min_blob_fraction=0.0)
    assert all(kept[r:r + 4, c:c + 4].max() > 0.25 for r, c in specks)
    # The limit is a fraction of the image: a blob of 16 pixels stays under a limit of 12.
    lower = matting.soft_matte(frame, plate, min_blob_fraction=12 / (H * W))
    assert lower[20:24, 20:24].max() > 0.25


def test_params_change_the_result():
    plate = textured_plate()
    frame, _ = render(plate, seed=4)
    soft = matting.soft_matte(frame, plate, softness=0.5, open_radius=0, close_radius=0)
    hard = matting.soft_matte(frame, plate, softness=0.05, open_radius=0, close_radius=0)
    # A harder sigmoid leaves fewer in-between values.
    between = lambda m: ((m > 0.1) & (m < 0.9)).mean()  # noqa: E731
    assert between(hard) < between(soft)


def test_errors_name_the_argument():
    plate = textured_plate()
    frame = plate.copy()
    with pytest.raises(ValueError, match="plate: expected HxWx3 uint8"):
        matting.soft_matte(frame, plate.astype(np.float32))
    with pytest.raises(ValueError, match="frame: expected HxWx3 or TxHxWx3 uint8"):
        matting.soft_matte(frame[..., 0], plate)
    with pytest.raises(ValueError, match=r"frame: expected images of the plate's shape \(120, 160"):
        matting.soft_matte(frame[:, :100], plate)
    with pytest.raises(ValueError, match="method: expected one of"):
        matting.soft_matte(frame, plate, "grabcut")
    with pytest.raises(ValueError, match="threshhold: not a parameter of 'colour_distance'"):
        matting.soft_matte(frame, plate, threshhold=1.0)
    with pytest.raises(ValueError, match="var_threshold: not a parameter of 'colour_distance'"):
        matting.soft_matte(frame, plate, var_threshold=16)
    with pytest.raises(ValueError, match="softness: expected a positive number"):
        matting.soft_matte(frame, plate, softness=0.0)
    with pytest.raises(ValueError, match=r"noise_floor: expected below threshold \(1.0\)"):
        matting.soft_matte(frame, plate, noise_floor=1.0)
    with pytest.raises(ValueError, match="min_blob_fraction: expected a fraction of the image"):
        matting.soft_matte(frame, plate, min_blob_fraction=1.0)
    with pytest.raises(ValueError, match="min_blob_fraction: expected a non-negative number"):
        matting.soft_matte(frame, plate, min_blob_fraction=-0.1)
    with pytest.raises(ValueError, match="open_radius: expected a non-negative integer"):
        matting.soft_matte(frame, plate, "mog2", open_radius=1.5)
    with pytest.raises(ValueError, match="detect_shadows: expected a bool"):
        matting.soft_matte(frame, plate, "mog2", detect_shadows="yes")
