"""tcjax.view: the Rerun recording of a capture and a run, read back from the .rrd file.

The tests that write a recording (about 20 CPU-s together, half of it the first one's) are
marked heavy; the conventions and the refusals run in ``make test``."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from tcjax import view  # noqa: E402
from tcjax.formats import totalcapture as tc  # noqa: E402
from tcjax.geometry import rotations  # noqa: E402
from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21  # noqa: E402

FRAMES = 5  # the dummy capture's s1/walking2


def _read(path):
    """{entity: {column: [row values…]}} of the recording (a row's value: the list of its
    instances), static columns under 'static <column>'."""
    out = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith("rerun.") or name == "log_time":
                continue
            key = f"static {name}" if chunk.is_static else name
            out[chunk.entity_path][key].extend(batch.column(name).to_pylist())
    return out


def _series(recording, entity):
    """(frames, values) of a scalar time series, in frame order."""
    columns = recording[entity]
    frames = np.array(columns["frame"])
    values = np.array([v[0] for v in columns["Scalars:scalars"]])
    order = np.argsort(frames)
    return frames[order], values[order]


@pytest.fixture
def recorded(capture, tmp_path):
    written = view.record(tmp_path / "view.rrd", capture, 1, "walking2", image_width=64)
    return written, _read(written.path)


@pytest.mark.heavy
def test_the_recording_holds_every_camera_frame_and_stream(recorded):
    written, got = recorded
    assert (written.start, written.stop) == (0, FRAMES)
    assert not written.path.with_name("view.rrd.partial").exists()
    for k in range(1, 9):
        for layer in ("image", "matte"):
            assert sorted(got[f"/world/cameras/cam{k}/{layer}"]["frame"]) == list(range(FRAMES))
    for entity in ("/world/vicon/joints", "/world/vicon/bones", "/world/vicon/bone_axes",
                   "/world/imu/bone_axes", "/world/pvh"):
        assert sorted(got[entity]["frame"]) == list(range(FRAMES)), entity
    for site in IMU_SITES:
        assert len(got[f"/imu_error_deg/{site}"]["frame"]) == FRAMES
    labels = got["/world/vicon/joints"]["Points3D:labels"][0]
    assert labels == list(TOTALCAPTURE_21.names)
    # 13 sensors × 3 axes, for both the IMU solve and the Vicon orientations
    assert len(got["/world/imu/bone_axes"]["Arrows3D:vectors"][0]) == 3 * len(IMU_SITES)


@pytest.mark.heavy
def test_the_hull_is_drawn_where_the_performer_is(recorded):
    """The PVH's voxels (found and centred without ground truth) sit on the Vicon skeleton: the
    hull's mean within 0.3 m of the joints' mean in every frame that shows one."""
    _, got = recorded
    pvh, vicon = got["/world/pvh"], got["/world/vicon/joints"]
    joints = dict(zip(vicon["frame"], vicon["Points3D:positions"], strict=True))
    shown = [(f, np.array(p)) for f, p in zip(pvh["frame"], pvh["Points3D:positions"],
                                              strict=True) if len(p)]
    assert len(shown) >= 3  # the dummy capture's 128-pixel views leave a frame below 0.3
    for f, points in shown:
        body = np.array(joints[f])
        assert np.linalg.norm(points.mean(0) - body.mean(0)) < 0.3, f
        assert np.abs(points - body.mean(0)).max() < 1.2  # inside the 2.4 m volume


@pytest.mark.heavy
def test_cameras_carry_the_calibration_in_the_opencv_convention(recorded, capture):
    _, got = recorded
    cams = tc.read_calibration(tc.calibration_path(capture))
    for k, cam in enumerate(cams, start=1):
        pose = got[f"/world/cameras/cam{k}"]
        # world → camera (the calibration's R, t) is the camera's child-from-parent transform
        np.testing.assert_allclose(pose["static Transform3D:translation"][0][0], np.asarray(cam.t),
                                   rtol=1e-6, atol=1e-6)
        R = np.reshape(pose["static Transform3D:mat3x3"][0][0], (3, 3), order="F")  # column-major
        np.testing.assert_allclose(R, np.asarray(cam.R), atol=1e-6)
        scale = 64 / cam.width
        shown = view.display_camera(cam, 64)
        K = np.reshape(pose["static Pinhole:image_from_camera"][0][0], (3, 3), order="F")
        np.testing.assert_allclose(K[0, 0], float(cam.fx) * scale, rtol=1e-5)
        np.testing.assert_allclose(K[:2, 2], [float(shown.cx), float(shown.cy)], rtol=1e-5)
        assert pose["static Pinhole:resolution"][0][0] == [shown.width, shown.height]
        np.testing.assert_allclose(pose["static distortion_k1_k2_p1_p2_k3"][0],
                                   np.asarray(cam.dist), atol=1e-7)


def test_the_matrices_read_back_as_the_rerun_convention_expects():
    """Rerun stores Mat3x3 column-major: a rotation (not symmetric) tells the order apart."""
    R = np.asarray(rotations.axis_angle_to_matrix(np.array([0.3, 0.5, -0.2])))
    stored = rr.components.TransformMat3x3Batch([R]).as_arrow_array().to_pylist()[0]
    np.testing.assert_allclose(np.reshape(stored, (3, 3), order="F"), R, atol=1e-7)


@pytest.mark.heavy
def test_imu_frames_agree_with_vicon_and_a_convention_error_shows(recorded, capture, tmp_path):
    _, got = recorded
    right = np.stack([_series(got, f"/imu_error_deg/{s}")[1] for s in IMU_SITES])
    assert np.all(right < 10.0)  # the dummy capture's simulated IMU errors are a few degrees
    assert np.median(right) > 0.05  # and they are there
    wrong = view.record(tmp_path / "wrong.rrd", capture, 1, "walking2", image_width=32,
                        convention_error="calibration_read_wxyz")
    got_wrong = _read(wrong.path)
    errors = np.stack([_series(got_wrong, f"/imu_error_deg/{s}")[1] for s in IMU_SITES])
    assert np.median(errors) > 30.0


def test_misread_quaternions_are_what_a_wrong_reader_returns():
    q = np.array([[0.9, 0.1, -0.3, 0.2]])  # wxyz
    as_file_xyzw = np.array([[0.1, -0.3, 0.2, 0.9]])  # how a calibration file stores it
    _, bone, _ = view.misread("calibration_read_wxyz", q, q, q)
    np.testing.assert_allclose(bone, as_file_xyzw)  # the file's columns taken as w x y z
    imu, _, _ = view.misread("sensors_read_xyzw", q, q, q)
    np.testing.assert_allclose(imu, [[0.2, 0.9, 0.1, -0.3]])  # (w x y z) taken as (x y z w)
    with pytest.raises(ValueError, match="--convention_error"):
        view.misread("xyzw", q, q, q)


def test_pvh_voxels_sit_at_their_world_positions():
    volume = np.zeros((4, 4, 4), np.uint8)
    volume[3, 0, 1] = 255
    volume[0, 0, 0] = 100  # below the threshold
    points, occupancy = view.voxel_points(volume, np.array([1.0, 1.0, 0.0]), 2.0, 0.5)
    # world = centre + (idx − (G−1)/2) · extent / G
    np.testing.assert_allclose(points, [[1.0 + 1.5 * 0.5, 1.0 - 1.5 * 0.5, -0.5 * 0.5]])
    np.testing.assert_allclose(occupancy, [1.0])


def _workdir(tmp_path, capture, offsets_mm, takes=((1, "walking2"),)):
    """A workdir whose test predictions of ``takes`` are the capture's ground truth shifted
    along x by ``offsets_mm`` (per stream)."""
    index = tc.index_capture(capture)
    parts = []
    for subject, sequence in takes:
        truth = tc.read_vicon_positions(index.get(subject, sequence).path("gt_pos")).joints_TxJx3
        parts.append({"subject": np.full(len(truth), subject),
                      "sequence": np.full(len(truth), sequence),
                      "frame": np.arange(len(truth)), "joints": truth})
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    for stream, mm in offsets_mm.items():
        arrays[stream] = arrays["joints"] + np.array([mm / 1000.0, 0.0, 0.0], np.float32)
    workdir = tmp_path / "work"
    (workdir / "predictions").mkdir(parents=True)
    np.savez(workdir / "predictions" / "test.npz", **arrays)
    return workdir


@pytest.mark.heavy
def test_a_run_adds_each_stream_with_its_errors(capture, tmp_path):
    workdir = _workdir(tmp_path, capture, {"pvh": 50.0, "fused": 20.0})
    written = view.record(tmp_path / "run.rrd", capture, 1, "walking2", image_width=32,
                          workdir=workdir)
    got = _read(written.path)
    for stream, mm in (("pvh", 50.0), ("fused", 20.0)):
        frames, mpjpe = _series(got, f"/mpjpe_mm/{stream}")
        assert list(frames) == list(range(FRAMES))
        np.testing.assert_allclose(mpjpe, mm, rtol=1e-4)
        per_joint = got[f"/joint_error_mm/{stream}"]["Scalars:scalars"]
        assert all(len(v) == TOTALCAPTURE_21.num_joints for v in per_joint)
        assert len(got[f"/world/estimates/{stream}/joints"]["frame"]) == FRAMES
    text = got["/summary"]["static TextDocument:text"][0][0]
    assert "| PVH | 50.0 |" in text and "5 test frames" in text


def test_predictions_of_another_capture_are_refused(capture, tmp_path):
    workdir = _workdir(tmp_path, capture, {"pvh": 0.0})
    with np.load(workdir / "predictions" / "test.npz") as npz:
        arrays = dict(npz)
    arrays["joints"] = arrays["joints"] + 0.1
    np.savez(workdir / "predictions" / "test.npz", **arrays)
    with pytest.raises(ValueError, match="not the capture's"):
        view.record(tmp_path / "x.rrd", capture, 1, "walking2", workdir=workdir)
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--frames=9:3"], "--frames"),
    (["--frames=abc"], "--frames"),
    (["--sequence=walking2"], "--sequence"),
    (["--sequence=s7/walking2"], "s7/walking2 is not in"),
])
def test_bad_arguments_are_named(capture, tmp_path, capsys, args, message):
    argv = ["view", f"--capture={capture}", f"--out={tmp_path / 'v.rrd'}",
            "--sequence=s1/walking2", *args]
    assert view.run(argv) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "v.rrd").exists()


@pytest.mark.heavy
def test_the_command_writes_the_recording(capture, tmp_path, capsys):
    out = tmp_path / "v.rrd"
    argv = ["view", f"--capture={capture}", "--sequence=s4/acting3", f"--out={out}",
            "--frames=1:3", "--image_width=32"]
    assert view.run(argv) == 0
    assert f"s4/acting3 frames 1:3 written to {out}" in capsys.readouterr().out
    assert sorted(_read(out)["/world/vicon/joints"]["frame"]) == [1, 2]


@pytest.mark.heavy
def test_the_command_follows_the_evaluated_sequence_of_a_workdir(capture, tmp_path, capsys):
    """Without --sequence, the first unseen subject's take (as tcjax.evaluate's pictures)."""
    workdir = _workdir(tmp_path, capture, {"pvh": 10.0}, takes=((1, "walking2"), (4, "acting3")))
    out = tmp_path / "v.rrd"
    argv = ["view", f"--capture={capture}", f"--workdir={workdir}", f"--out={out}",
            "--image_width=32"]
    assert view.run(argv) == 0
    assert "s4/acting3 frames 0:" in capsys.readouterr().out
    np.testing.assert_allclose(_series(_read(out), "/mpjpe_mm/pvh")[1], 10.0, rtol=1e-4)
