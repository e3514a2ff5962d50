"""tcjax.dataset: the paper's splits, the per-frame example, and building sequences of a capture."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tcjax import dataset, kinematics, rotations
from tcjax.cameras import make_camera, project
from tcjax.skeleton import TOTALCAPTURE_21

# ----------------------------------------------------------------------------- protocol


def _pairs(split: str) -> set[tuple[int, str]]:
    subjects, sequences = dataset.PROTOCOL[split]
    return {(s, q) for s in subjects for q in sequences}


def test_protocol_is_the_papers():
    assert len(_pairs("train")) == 3 * 9
    assert _pairs("test") == _pairs("test_seen") | _pairs("test_unseen")
    assert not _pairs("test_seen") & _pairs("test_unseen")
    assert not _pairs("train") & _pairs("test")
    assert {s for s, _ in _pairs("test_unseen")} == {4, 5}
    assert {q for _, q in _pairs("test")} == {"walking2", "freestyle3", "acting3"}


# ----------------------------------------------------------------------------- pure helpers


def test_rest_offsets_recovers_the_skeleton_despite_an_outlier_frame():
    rng = np.random.default_rng(0)
    T, J = 7, TOTALCAPTURE_21.num_joints
    R_local = np.asarray(rotations.axis_angle_to_matrix(rng.normal(0, 0.6, (T, J, 3))))
    root = rng.normal(0, 1, (T, 3))
    R_global, joints = kinematics.forward_kinematics_frames(
        R_local, root, TOTALCAPTURE_21.offsets, TOTALCAPTURE_21.parents
    )
    quat = np.asarray(rotations.matrix_to_quat_wxyz(R_global))
    joints = np.array(joints)
    joints[3, 9] += 0.5  # a mislabelled marker in one frame
    offsets = dataset.rest_offsets(joints, quat, TOTALCAPTURE_21.parents)
    assert offsets.dtype == np.float32
    np.testing.assert_allclose(offsets, TOTALCAPTURE_21.offsets, atol=1e-5)


def test_rest_offsets_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="joint_quat_wxyz_TxJx4"):
        dataset.rest_offsets(np.zeros((4, 21, 3)), np.zeros((5, 21, 4)), TOTALCAPTURE_21.parents)


def test_matte_size_keeps_aspect_and_never_upsamples():
    assert dataset.matte_size(1080, 1920, 240) == (135, 240)
    assert dataset.matte_size(54, 96, 240) == (54, 96)


def test_downsample_matte_is_the_block_mean():
    rng = np.random.default_rng(1)
    matte = rng.uniform(0, 1, (4, 6)).astype(np.float32)
    small = dataset.downsample_matte(matte, (2, 3))
    blocks = matte.reshape(2, 2, 3, 2).mean(axis=(1, 3))
    np.testing.assert_array_equal(small, np.round(blocks * 255).astype(np.uint8))
    np.testing.assert_array_equal(
        dataset.downsample_matte(matte, (4, 6)), np.round(matte * 255).astype(np.uint8)
    )


def test_camera_keys_are_enough_for_opencv():
    """The example's camera keys reproduce tcjax's projection through cv2.projectPoints."""
    rng = np.random.default_rng(2)
    R = np.asarray(rotations.axis_angle_to_matrix(rng.normal(0, 0.3, 3)))
    cams = [
        make_camera(1280 + k, 1275, 950, 530, R, [0.1 * k, -0.2, 5.0], [0.03, 0, 0, 0, 0])
        for k in range(2)
    ]
    keys = dataset.camera_arrays(cams)
    assert keys["camera_intrinsics"].shape == (2, 4)
    np.testing.assert_array_equal(keys["camera_image_hw"], [1080, 1920])
    X = rng.normal(0, 0.5, (5, 3))
    for k, cam in enumerate(cams):
        fx, fy, cx, cy = keys["camera_intrinsics"][k]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
        rvec, _ = cv2.Rodrigues(keys["camera_R"][k].astype(np.float64))
        uv_cv, _ = cv2.projectPoints(
            X, rvec, keys["camera_t"][k].astype(np.float64), K, keys["camera_dist"][k].astype(
                np.float64)
        )
        np.testing.assert_allclose(uv_cv[:, 0], np.asarray(project(cam, X)[0]), atol=1e-2)
    back = dataset.cameras_from_example(keys)
    np.testing.assert_allclose(np.asarray(back.R), np.stack([c.R for c in cams]), atol=1e-7)
    np.testing.assert_allclose(np.asarray(back.fx), [1280, 1281])
    assert (back.height, back.width) == (1080, 1920)


def test_fill_missing_centres_carries_the_last_found():
    c = np.array([[np.nan] * 3, [1, 2, 3], [np.nan] * 3, [4, 5, 6]], np.float32)
    out = dataset.fill_missing_centres(c, np.zeros(3))
    np.testing.assert_array_equal(out, [[0, 0, 0], [1, 2, 3], [1, 2, 3], [4, 5, 6]])


def test_search_box_lies_inside_the_camera_ring():
    R = np.eye(3)
    # Cameras at (±4, 2, ±4): centre = -Rᵀt, so t = -centre.
    cams = [
        make_camera(1000, 1000, 960, 540, R, -np.array([x, 2.0, z]))
        for x in (-4.0, 4.0)
        for z in (-4.0, 4.0)
    ]
    lo, hi = dataset.search_box(cams, (-0.1, 2.5))
    np.testing.assert_allclose(lo, [-2, -0.1, -2], atol=1e-6)
    np.testing.assert_allclose(hi, [2, 2.5, 2], atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"output": "video"}, "output"),
        ({"matte_source": "net"}, "matte_source"),
        ({"matting_method": "magic"}, "matting_method"),
        ({"align_policy": "middle"}, "align_policy"),
        ({"grid_size": 0}, "grid_size"),
        ({"pvh_voxel_m": 3.0}, "pvh_voxel_m"),
    ],
)
def test_build_options_reject_bad_values(kwargs, name):
    with pytest.raises(ValueError, match=name):
        dataset.BuildOptions(**kwargs)


def test_frame_examples_follow_the_spec(tmp_path):
    options = dataset.BuildOptions(output="pvh", grid_size=4)
    spec = dataset.example_spec(options)
    T = 3
    rng = np.random.default_rng(3)
    per_frame = {"volume_centre", "imu_quat_wxyz", "imu_acc", "joints", "joint_quat_wxyz",
                 "volume"}  # fmt: skip
    for key in per_frame:
        shape, dtype = spec[key]
        np.save(tmp_path / f"{key}.npy", rng.uniform(0, 9, (T, *shape)).astype(dtype))
    constants = {
        k: np.ones(shape, dtype)
        for k, (shape, dtype) in spec.items()
        if k not in per_frame and k not in ("subject", "frame", "num_frames")
    }
    built = dataset.BuiltSequence(2, "acting3", T, tmp_path, constants, {})
    examples = list(dataset.frame_examples(built))
    assert [k for k, _ in examples] == [f"s2_acting3_{t:06d}" for t in range(T)]
    for t, (_, ex) in enumerate(examples):
        assert set(ex) == set(spec) | {"sequence"}
        assert ex["sequence"] == "acting3" and ex["frame"] == t and ex["num_frames"] == T
        for key, (shape, dtype) in spec.items():
            assert np.shape(ex[key]) == shape and np.asarray(ex[key]).dtype == dtype, key
    np.testing.assert_array_equal(examples[1][1]["joints"], np.load(tmp_path / "joints.npy")[1])

    np.save(tmp_path / "imu_acc.npy", np.zeros((T + 1, 13, 3), np.float32))
    with pytest.raises(ValueError, match="imu_acc.npy: expected 3 frames, got 4"):
        list(dataset.frame_examples(built))
