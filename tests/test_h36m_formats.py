"""tcjax.formats.human36m and tcjax.data.protocol_h36m against hand-written samples of the release's
syntax: the joint order, the units and axes of the CDF, the transposed v7.3 masks, the stems'
renames and sub-actions, the known corrupt file, and the camera convention."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

cdflib = pytest.importorskip("cdflib", reason="the .[h36m] extra (cdflib, h5py, mat73)")
h5py = pytest.importorskip("h5py")
mat73 = pytest.importorskip("mat73")

from tcjax.data.protocol_h36m import ACTIONS, H36M_17, H36M_32_PARENTS, example_spec  # noqa: E402
from tcjax.formats import human36m as h36m  # noqa: E402
from tcjax.geometry import cameras as cameras_lib  # noqa: E402

# 3d-pose-baseline data_utils.H36M_NAMES, typed from its source: the 17 named of the 32.
_BASELINE_NAMES = {0: "Hip", 1: "RHip", 2: "RKnee", 3: "RFoot", 6: "LHip", 7: "LKnee",
                   8: "LFoot", 12: "Spine", 13: "Thorax", 14: "Neck/Nose", 15: "Head",
                   17: "LShoulder", 18: "LElbow", 19: "LWrist", 25: "RShoulder", 26: "RElbow",
                   27: "RWrist"}  # fmt: skip
# VideoPose3D common/h36m_dataset.py: the joints it removes.
_VIDEOPOSE3D_REMOVED = (4, 5, 9, 10, 11, 16, 20, 21, 22, 23, 24, 28, 29, 30, 31)

# karfly/human36m-camera-parameters camera-parameters.json, S1 camera 54138969 (as published).
_REAL_S1_54138969 = {
    "intrinsics": {"54138969": {
        "calibration_matrix": [[1145.04940458804, 0.0, 512.541504956548],
                               [0.0, 1143.78109572365, 515.4514869776], [0.0, 0.0, 1.0]],
        "distortion": [-0.207098910824901, 0.247775183068982, -0.00142447157470321,
                       -0.000975698859470499, -0.00307515035078854]}},
    "extrinsics": {"S1": {"54138969": {
        "R": [[-0.9153617321513369, 0.40180836633680234, 0.02574754463350265],
              [0.051548117060134555, 0.1803735689384521, -0.9822464900705729],
              [-0.399319034032262, -0.8977836111057917, -0.185819527201491]],
        "t": [[-346.05078140028075], [546.9807793144001], [5474.481087434061]]}}},
}  # fmt: skip


def test_the_17_joints_are_the_standard_subset_in_the_standard_order():
    assert H36M_17.source_indices == tuple(sorted(_BASELINE_NAMES))
    assert H36M_17.names == tuple(_BASELINE_NAMES[i] for i in sorted(_BASELINE_NAMES))
    kept = [i for i in range(32) if i not in _VIDEOPOSE3D_REMOVED]
    assert tuple(kept) == H36M_17.source_indices
    # VideoPose3D's parents after removing joints (a removed parent hands over to its own),
    # then both shoulders rewired to the thorax.
    parents = []
    for j in kept:
        p = H36M_32_PARENTS[j]
        while p != -1 and p not in kept:
            p = H36M_32_PARENTS[p]
        parents.append(-1 if p == -1 else kept.index(p))
    for shoulder in ("LShoulder", "RShoulder"):
        parents[H36M_17.index(shoulder)] = H36M_17.index("Thorax")
    assert tuple(parents) == H36M_17.parents


def test_example_spec_has_the_17_joints_and_four_cameras():
    spec = example_spec("pvh")
    assert spec["joints"][0] == (17, 3) and spec["camera_R"][0] == (4, 3, 3)
    assert spec["volume"][0] == (30, 30, 30) and "crops" not in spec
    crops = example_spec("crops", crop_px=32)
    assert crops["crops"][0] == (4, 32, 32, 3) and "volume" not in crops


@pytest.mark.parametrize(
    "stem, parsed",
    [("Directions", ("Directions", 0)), ("Directions 1", ("Directions", 1)),
     ("TakingPhoto 1", ("Photo", 1)), ("Photo", ("Photo", 0)), ("WalkingDog", ("WalkDog", 0)),
     ("WalkDog 1", ("WalkDog", 1)), ("SittingDown 2", ("SittingDown", 2)),
     ("Sitting", ("Sitting", 0)), ("WalkTogether 1", ("WalkTogether", 1)),
     ("Walking", ("Walking", 0)), ("_ALL", None), ("_ALL 1", None), ("Directions_1", None),
     ("Dancing 1", None)],
)  # fmt: skip
def test_parse_stem_renames_and_never_matches_a_prefix(stem, parsed):
    assert h36m.parse_stem(stem) == parsed


def _touch(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"")


def test_index_ranks_sub_actions_per_subject_and_lists_what_it_skips(tmp_path):
    # S1 spells TakingPhoto; S5 numbers Discussion 2 and 3; S11 has the corrupt Directions.
    for subject, stems in ((1, ("TakingPhoto", "TakingPhoto 1", "Sitting 1", "Sitting 2",
                                "SittingDown", "SittingDown 2")),
                           (5, ("Discussion 2", "Discussion 3")),
                           (11, ("Directions", "Directions 1"))):  # fmt: skip
        for stem in stems:
            _touch(h36m.pose_path(tmp_path, subject, stem))
            for cam in ("54138969", "60457274"):
                _touch(h36m.video_path(tmp_path, subject, stem, cam))
                _touch(h36m.mask_path(tmp_path, subject, stem, cam))
    _touch(tmp_path / "S1" / "MyPoseFeatures" / "D3_Positions" / "_ALL 1.cdf")
    _touch(tmp_path / "S1" / "Videos" / "Directions.12345678.mp4")
    index = h36m.index_release(tmp_path)
    got = {(e.subject, e.stem): (e.action, e.subaction) for e in index.sequences}
    assert got == {
        (1, "TakingPhoto"): ("Photo", 1), (1, "TakingPhoto 1"): ("Photo", 2),
        (1, "Sitting 1"): ("Sitting", 1), (1, "Sitting 2"): ("Sitting", 2),
        (1, "SittingDown"): ("SittingDown", 1), (1, "SittingDown 2"): ("SittingDown", 2),
        (5, "Discussion 2"): ("Discussion", 1), (5, "Discussion 3"): ("Discussion", 2),
        (11, "Directions"): ("Directions", 1), (11, "Directions 1"): ("Directions", 2),
    }  # fmt: skip
    assert sorted(index.unrecognised) == ["S1/MyPoseFeatures/D3_Positions/_ALL 1.cdf",
                                          "S1/Videos/Directions.12345678.mp4"]
    by = {(e.subject, e.stem): e for e in index.sequences}
    assert by[(1, "TakingPhoto 1")].renamed == "TakingPhoto → Photo"
    assert by[(1, "Sitting 1")].renamed is None
    assert "corrupt" in by[(11, "Directions")].known_corrupt()
    assert by[(11, "Directions 1")].known_corrupt() is None
    assert set(by[(5, "Discussion 3")].masks) == {"54138969", "60457274"}
    assert index.camera_file is None and index.subjects() == (1, 5, 11)


# ----------------------------------------------------------------------------- the CDF


def _raw_cdf(path, pose):
    """A D3_Positions file written with cdflib directly (not through our writer)."""
    w = cdflib.cdfwrite.CDF(str(path))
    w.write_var({"Variable": "Pose", "Data_Type": w.CDF_DOUBLE, "Num_Elements": 1,
                 "Rec_Vary": True, "Dim_Sizes": list(pose.shape[1:])}, var_data=pose)
    w.close()


def test_cdf_millimetres_and_z_up_become_metres_and_y_up(tmp_path):
    pose = np.zeros((1, 4, 96))
    pose[0, :, 0:3] = (100.0, 200.0, 1500.0)  # the hip: 1.5 m above the floor
    pose[0, 2, 45:48] = (-50.0, 0.0, 1700.0)  # joint 15 (Head) of frame 2
    _raw_cdf(tmp_path / "Walking.cdf", pose)
    joints = h36m.read_d3_positions(tmp_path / "Walking.cdf")
    assert joints.shape == (4, 32, 3) and joints.dtype == np.float32
    np.testing.assert_allclose(joints[:, 0], [[0.1, 1.5, -0.2]] * 4, atol=1e-6)
    np.testing.assert_allclose(joints[2, 15], [-0.05, 1.7, 0.0], atol=1e-6)
    assert h36m.read_pose_frame_count(tmp_path / "Walking.cdf") == 4
    h36m.write_d3_positions(tmp_path / "again.cdf", joints)
    np.testing.assert_allclose(np.asarray(cdflib.CDF(str(tmp_path / "again.cdf"))["Pose"]),
                               pose, atol=1e-3)


def test_cdf_errors_name_the_file_and_variable(tmp_path):
    bad = tmp_path / "Eating.cdf"
    bad.write_bytes(b"not a cdf at all" * 10)
    with pytest.raises(h36m.FormatError, match=re.escape(f"{bad}: not a CDF")):
        h36m.read_d3_positions(bad)
    w = cdflib.cdfwrite.CDF(str(tmp_path / "Other.cdf"))
    w.write_var({"Variable": "Angles", "Data_Type": w.CDF_DOUBLE, "Num_Elements": 1,
                 "Rec_Vary": True, "Dim_Sizes": [2, 78]}, var_data=np.zeros((1, 2, 78)))
    w.close()
    with pytest.raises(h36m.FormatError, match=r"Other\.cdf: no variable 'Pose'.*Angles"):
        h36m.read_d3_positions(tmp_path / "Other.cdf")
    nan = np.zeros((1, 3, 96))
    nan[0, 1, 7] = np.nan
    _raw_cdf(tmp_path / "Nan.cdf", nan)
    with pytest.raises(h36m.FormatError, match=r"Nan\.cdf: .*non-finite values in frame 1"):
        h36m.read_d3_positions(tmp_path / "Nan.cdf")
    _raw_cdf(tmp_path / "Short.cdf", np.zeros((1, 3, 51)))
    with pytest.raises(h36m.FormatError, match=r"Short\.cdf: .*expected shape \(1, N, 96\)"):
        h36m.read_d3_positions(tmp_path / "Short.cdf")


# ----------------------------------------------------------------------------- the masks


def _matlab_like_masks(path, frames_HxW):
    """A v7.3 file laid out as MATLAB writes a 1×N cell of logicals, by hand with h5py."""
    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        handles = []
        for i, m in enumerate(frames_HxW):
            d = refs.create_dataset(chr(ord("a") + i), data=np.ascontiguousarray(m.T, np.uint8))
            d.attrs["MATLAB_class"] = np.bytes_("logical")
            d.attrs["MATLAB_int_decode"] = np.int32(1)
            handles.append(d.ref)
        cell = f.create_dataset("Masks", (len(handles), 1), dtype=h5py.ref_dtype)
        for i, r in enumerate(handles):
            cell[i, 0] = r
        cell.attrs["MATLAB_class"] = np.bytes_("cell")


def test_masks_are_transposed_back_to_image_orientation(tmp_path):
    # 3 rows × 5 columns: the person in the top-right corner, never symmetric under .T.
    frames = np.zeros((2, 3, 5), bool)
    frames[0, 0, 4] = frames[1, 2, 0] = True
    _matlab_like_masks(tmp_path / "Walking.54138969.mat", frames)
    got = h36m.read_masks(tmp_path / "Walking.54138969.mat")
    assert got.shape == (2, 3, 5) and got.dtype == bool
    np.testing.assert_array_equal(got, frames)
    assert h36m.mask_frame_count(tmp_path / "Walking.54138969.mat") == 2
    np.testing.assert_array_equal(h36m.read_masks(tmp_path / "Walking.54138969.mat", [1])[0],
                                  frames[1])


def test_written_masks_read_the_same_through_mat73(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.random((3, 6, 4)) > 0.5
    path = tmp_path / "Posing 1.55011271.mat"
    assert h36m.write_masks(path, frames) == 3
    assert path.read_bytes()[:19] == b"MATLAB 7.3 MAT-file"
    cell = mat73.loadmat(str(path))["Masks"]
    assert len(cell) == 3
    for want, got in zip(frames, cell, strict=True):
        np.testing.assert_array_equal(np.asarray(got, bool), want)
    np.testing.assert_array_equal(h36m.read_masks(path), frames)


def test_mask_errors_name_the_file(tmp_path):
    bad = tmp_path / "Eating.54138969.mat"
    bad.write_bytes(b"MATLAB 5.0 MAT-file" + b"\0" * 200)
    with pytest.raises(h36m.FormatError, match=re.escape(f"{bad}: not a MATLAB v7.3")):
        h36m.mask_frame_count(bad)
    with h5py.File(tmp_path / "Numeric.54138969.mat", "w") as f:
        f["Masks"] = np.zeros((2, 4, 4))
    with pytest.raises(h36m.FormatError, match="expected a cell array"):
        h36m.mask_frame_count(tmp_path / "Numeric.54138969.mat")
    frames = np.zeros((2, 3, 5), bool)
    _matlab_like_masks(tmp_path / "Ok.54138969.mat", frames)
    with pytest.raises(h36m.FormatError, match=r"Ok\.54138969\.mat: Masks: frame 2 .* has 2"):
        h36m.read_masks(tmp_path / "Ok.54138969.mat", [0, 2])


# ----------------------------------------------------------------------------- the cameras


def _project_h36m(X_mm, R, t_mm, f, c, k, p):
    """3d-pose-baseline cameras.project_point_radial's model (with x_cam = R X + t), written
    out from its source: the release's own distortion."""
    Xc = X_mm @ R.T + t_mm
    x = Xc[:, :2] / Xc[:, 2:]
    r2 = (x**2).sum(1)
    radial = 1 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3
    tan = p[0] * x[:, 1] + p[1] * x[:, 0]
    xd = x * (radial + tan)[:, None] + np.outer(r2, [p[1], p[0]])
    return f * xd + c


def test_real_camera_sample_reads_in_tcjax_convention(tmp_path):
    path = tmp_path / "camera-parameters.json"
    path.write_text(json.dumps(_REAL_S1_54138969, indent=2))
    (cam,) = h36m.read_cameras(path, 1, camera_ids=("54138969",))
    assert (cam.height, cam.width) == (1002, 1000)
    centre = np.asarray(cameras_lib.camera_centre(cam))
    assert 1.3 < centre[1] < 1.8  # the camera hangs ~1.5 m above the floor: +y is up
    assert 4.5 < np.linalg.norm(centre[[0, 2]]) < 6.0
    # Points of the capture area (release world, mm): tcjax's projection against the release's.
    rng = np.random.default_rng(1)
    X_mm = np.column_stack([rng.uniform(-2000, 2000, 400), rng.uniform(-2000, 2000, 400),
                            rng.uniform(0, 2000, 400)])  # fmt: skip
    uv, depth = cameras_lib.project(cam, h36m.points_to_world(X_mm).astype(np.float32))
    uv = np.asarray(uv)
    d = _REAL_S1_54138969["intrinsics"]["54138969"]
    e = _REAL_S1_54138969["extrinsics"]["S1"]["54138969"]
    K = np.array(d["calibration_matrix"])
    dist = np.array(d["distortion"])
    ref = _project_h36m(X_mm, np.array(e["R"]), np.array(e["t"]).ravel(), K[[0, 1], [0, 1]],
                        K[:2, 2], dist[[0, 1, 4]], dist[2:4])
    inside = (np.asarray(depth) > 0) & (ref >= 0).all(1) & (ref < [1000, 1002]).all(1)
    assert inside.sum() > 100
    err = np.linalg.norm(uv[inside] - ref[inside], axis=1)
    # The tangential models differ by terms of order p·x²: 0.56 px at most here, at the corners.
    assert err.max() < 1.0 and np.median(err) < 0.1, (err.max(), np.median(err))


def test_camera_json_round_trip_and_errors(tmp_path):
    path = tmp_path / "camera-parameters.json"
    path.write_text(json.dumps(_REAL_S1_54138969))
    (cam,) = h36m.read_cameras(path, 1, {"54138969": (1002, 1000)}, camera_ids=("54138969",))
    h36m.write_cameras(tmp_path / "again.json", {1: [cam] * 4})
    again = h36m.read_cameras(tmp_path / "again.json", 1)
    for k in ("R", "t", "dist", "fx", "cy"):
        np.testing.assert_allclose(np.asarray(getattr(again[0], k)),
                                   np.asarray(getattr(cam, k)), atol=1e-9)
    with pytest.raises(h36m.FormatError, match=re.escape(f"{path}: no 'extrinsics/S9'")):
        h36m.read_cameras(path, 9, camera_ids=("54138969",))
    broken = tmp_path / "broken.json"
    broken.write_text('{\n  "intrinsics": {\n    "54138969": [1, 2,,]\n')
    with pytest.raises(h36m.FormatError, match=re.escape(f"{broken}:3: not JSON")):
        h36m.read_cameras(broken, 1)
    skewed = json.loads(json.dumps(_REAL_S1_54138969))
    skewed["extrinsics"]["S1"]["54138969"]["R"][0][0] *= 1.1
    path.write_text(json.dumps(skewed))
    with pytest.raises(h36m.FormatError, match="extrinsics/S1/54138969/R: not a rotation"):
        h36m.read_cameras(path, 1, camera_ids=("54138969",))


def test_actions_are_the_papers_fifteen():
    assert len(ACTIONS) == 15 and "Photo" in ACTIONS and "TakingPhoto" not in ACTIONS
