"""tcjax.formats.detections: external 2-D detections read, mapped to the 21 joints, and
triangulated back to the ground truth they were projected from."""

from __future__ import annotations

import numpy as np
import pytest

from tcjax.formats import detections as det
from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras as cameras_lib
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.streams import triangulation as tri

J = TOTALCAPTURE_21.names


def _keypoints(names, frames=4, seed=0):
    rng = np.random.default_rng(seed)
    k = np.zeros((frames, len(names), 3), np.float32)
    k[..., :2] = rng.uniform(0, 500, size=(frames, len(names), 2))
    k[..., 2] = rng.uniform(0.2, 1.0, size=(frames, len(names)))
    return k


def test_coco_keypoints_land_on_their_totalcapture_joints(tmp_path):
    keypoints = _keypoints(det.COCO_17)
    path = det.write_detections(tmp_path / "cam1.npz", keypoints, det.COCO_17)
    got = det.read_detections(path)
    assert got.keypoint_set == "coco17"
    for tc_name, coco_name in (("RightForeArm", "right_elbow"), ("LeftFoot", "left_ankle"),
                               ("RightUpLeg", "right_hip")):
        src = det.COCO_17.index(coco_name)
        np.testing.assert_array_equal(got.uv_FxJx2[:, J.index(tc_name)], keypoints[:, src, :2])
        np.testing.assert_array_equal(got.confidence_FxJ[:, J.index(tc_name)],
                                      keypoints[:, src, 2])
    for unmapped in ("Hips", "Spine", "Neck", "Head", "RightShoulder"):
        assert np.isnan(got.uv_FxJx2[:, J.index(unmapped)]).all()
        assert (got.confidence_FxJ[:, J.index(unmapped)] == 0).all()
    np.testing.assert_array_equal(got.frames_F, np.arange(4))


def test_body25_maps_neck_and_hips_and_any_order_or_subset_is_read(tmp_path):
    names = ["MidHip", "Neck", "LKnee"]  # a subset, out of BODY_25's order
    keypoints = _keypoints(names)
    got = det.read_detections(det.write_detections(tmp_path / "c.npz", keypoints, names,
                                                   frames_F=[3, 5, 8, 13]))
    assert got.keypoint_set == "body25"
    np.testing.assert_array_equal(got.uv_FxJx2[:, J.index("Hips")], keypoints[:, 0, :2])
    np.testing.assert_array_equal(got.uv_FxJx2[:, J.index("LeftLeg")], keypoints[:, 2, :2])
    np.testing.assert_array_equal(got.frames_F, [3, 5, 8, 13])


def test_totalcapture_names_are_read_as_they_are_and_misses_stay_misses(tmp_path):
    keypoints = _keypoints(J)
    keypoints[1, 4, :2] = np.nan  # no detection
    keypoints[2, 6, 2] = 0.0  # confidence 0: no detection
    got = det.read_detections(det.write_detections(tmp_path / "c.npz", keypoints, J))
    assert got.keypoint_set == "totalcapture21"
    assert np.isnan(got.uv_FxJx2[1, 4]).all() and got.confidence_FxJ[1, 4] == 0
    assert np.isnan(got.uv_FxJx2[2, 6]).all() and got.confidence_FxJ[2, 6] == 0
    np.testing.assert_array_equal(got.uv_FxJx2[0], keypoints[0, :, :2])


@pytest.mark.parametrize(("arrays", "message"), [
    ({"joints": np.array(det.COCO_17)}, r"missing array\(s\) \['keypoints'\]"),
    ({"keypoints": np.zeros((2, 17, 2)), "joints": np.array(det.COCO_17)},
     r"expected shape \(F, 17, 3\)"),
    ({"keypoints": np.zeros((2, 2, 3)), "joints": np.array(["nose", "Neck_x"])},
     r"not one keypoint set .*lack \['Neck_x'\]"),
    ({"keypoints": np.zeros((2, 2, 3)), "joints": np.array(["nose", "nose"])}, "names repeat"),
    ({"keypoints": np.full((2, 1, 3), 2.0), "joints": np.array(["nose"])},
     r"confidence must lie in \[0, 1\]; frame row 0, joint 'nose' has 2.0"),
    ({"keypoints": np.zeros((2, 1, 3)), "joints": np.array(["nose"]), "frames": np.array([4, 4])},
     "frames: expected ascending"),
    ({"keypoints": np.zeros((2, 1, 3), np.int32), "joints": np.array(["nose"])},
     "keypoints: expected floats"),
])
def test_bad_files_are_named(tmp_path, arrays, message):
    path = tmp_path / "cam2.npz"
    np.savez(path, **arrays)
    with pytest.raises(tc.FormatError, match=message) as e:
        det.read_detections(path)
    assert e.value.path == path


def test_a_missing_or_unreadable_file_is_named(tmp_path):
    with pytest.raises(tc.FormatError, match="file not found"):
        det.read_detections(tmp_path / "none.npz")
    (tmp_path / "bad.npz").write_text("not a zip")
    with pytest.raises(tc.FormatError, match="not a readable .npz"):
        det.read_detections(tmp_path / "bad.npz")


def test_detections_projected_from_the_ground_truth_triangulate_back(capture, tmp_path):
    """The capture's Vicon joints projected into its 8 cameras (0.1 px noise: its videos are
    128 pixels wide, so 0.1 px is about 1 cm at 5 m), written as COCO
    detections with a frame missing in one camera, read back and triangulated: the 12 mapped
    joints come back within a centimetre; the 9 without a COCO counterpart are NaN, counted."""
    rig = tc.read_calibration(tc.calibration_path(capture))
    entry = tc.index_capture(capture).get(1, "walking2")
    truth = tc.read_vicon_positions(entry.path("gt_pos")).joints_TxJx3.astype(np.float64)
    rng = np.random.default_rng(1)
    coco_from_tc = {coco: J.index(tc_name) for tc_name, coco in
                    det.KEYPOINT_SETS["coco17"][1].items()}
    for k, cam in enumerate(rig, start=1):
        uv = np.asarray(cameras_lib.project(cam, truth.reshape(-1, 3))[0]).reshape(
            len(truth), len(J), 2)
        keypoints = np.zeros((len(truth), 17, 3), np.float32)  # nose, eyes, ears undetected
        for i, name in enumerate(det.COCO_17):
            if name in coco_from_tc:
                noise = rng.normal(scale=0.1, size=(len(truth), 2))
                keypoints[:, i, :2] = uv[:, coco_from_tc[name]] + noise
                keypoints[:, i, 2] = 0.9
        frames = np.arange(len(truth))
        if k == 3:  # camera 3 lost frame 2
            keypoints, frames = np.delete(keypoints, 2, axis=0), np.delete(frames, 2)
        det.write_detections(det.detections_path(tmp_path, 1, "walking2", k), keypoints,
                             det.COCO_17, frames)
    uv, conf = det.sequence_detections(tmp_path, 1, "walking2", range(1, 9),
                                       np.arange(len(truth)))
    assert conf[2, :, 2].max() == 0 and conf[1, :, 2].max() > 0
    got = tri.triangulate(cameras_lib.stack_cameras(rig), uv, conf, a=0.5, b=-5.0)
    mapped = sorted(coco_from_tc.values())
    error_mm = 1000 * np.linalg.norm(np.asarray(got.points)[:, mapped] - truth[:, mapped], axis=-1)
    assert error_mm.max() < 10.0
    assert tri.count_failed(got) == len(truth) * (len(J) - len(mapped))
    assert np.asarray(got.num_views)[2, mapped].max() == 7  # camera 3 had no frame 2
