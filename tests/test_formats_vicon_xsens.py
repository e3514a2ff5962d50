"""tcjax.formats.totalcapture: Vicon ground truth and Xsens sensor files: samples, round trips,
pitfalls, bad input."""

from __future__ import annotations

import inspect
import tempfile
from pathlib import Path

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tcjax.formats import totalcapture as tc
from tcjax.util import files
from tests.formats_helpers import FAST, J, S, edit_line, unit_quats, where

# ----------------------------------------------------------------------------- real-syntax samples


POS_HEADER = "\t".join(
    "Hips Spine Spine1 Spine2 Spine3 Neck Head RightShoulder RightArm RightForeArm RightHand "
    "LeftShoulder LeftArm LeftForeArm LeftHand RightUpLeg RightLeg RightFoot LeftUpLeg LeftLeg "
    "LeftFoot".split()
)


# A standing subject, inches, Y up: hips ~37.8 in (0.96 m), head ~66.9 in (1.70 m).
POS_ROW = (
    "1.2 37.8 -3.1\t1.2 41.0 -3.3\t1.2 44.1 -3.3\t1.2 47.2 -3.2\t1.2 50.4 -3.1\t1.2 57.5 -2.8\t"
    "1.3 66.9 -1.9\t-0.8 54.3 -2.9\t-6.3 54.1 -3.0\t-7.1 42.3 -3.4\t-7.4 32.9 -2.4\t"
    "3.2 54.3 -2.9\t8.7 54.1 -3.0\t9.5 42.3 -3.4\t9.8 32.9 -2.4\t-2.6 37.8 -3.1\t"
    "-2.9 20.1 -2.7\t-3.0 3.1 -4.2\t5.0 37.8 -3.1\t5.3 20.1 -2.7\t5.4 3.1 -4.2"
)


def test_sample_vicon_positions(tmp_path):
    path = tmp_path / "gt_skel_gbl_pos.txt"
    path.write_text(f"{POS_HEADER}\n{POS_ROW}\n{POS_ROW}\n")
    gt = tc.read_vicon_positions(path)
    assert gt.names == tc.VICON_JOINTS
    assert gt.joints_TxJx3.shape == (2, J, 3) and gt.joints_TxJx3.dtype == np.float32
    head = gt.joints_TxJx3[0, gt.names.index("Head")]
    np.testing.assert_allclose(head, np.array([1.3, 66.9, -1.9]) * 0.0254, rtol=1e-6)
    assert head[1] == pytest.approx(1.699, abs=1e-3)  # metres, not inches
    assert gt.valid_T.all()


def test_sample_vicon_orientations_xyzw(tmp_path):
    path = tmp_path / "gt_skel_gbl_ori.txt"
    # The file stores x y z w: 90° about +y for every joint is "0 0.707107 0 0.707107".
    row = "\t".join(["0 0.707107 0 0.707107"] * J)
    path.write_text(f"{POS_HEADER}\n{row}\n")
    ori = tc.read_vicon_orientations(path)
    np.testing.assert_allclose(ori.quat_wxyz_TxJx4[0, 0], [0.707107, 0, 0.707107, 0], rtol=1e-6)


XSENS_FRAME = """\
Head\t0.707107\t0\t0\t0.707107\t0.12\t9.79\t-0.31
Sternum\t0.84\t0.08\t0.24\t0.48\t0.1\t9.81\t0.05
Pelvis\t1\t0\t0\t0\t0\t9.8\t0
L_UpArm\t0.5\t0.5\t0.5\t0.5\t-9.8\t0.2\t0.1
R_UpArm\t0.5\t-0.5\t0.5\t-0.5\t9.8\t0.2\t0.1
L_LowArm\t0.5\t0.5\t0.5\t0.5\t-9.7\t0.3\t0.2
R_LowArm\t0.5\t-0.5\t0.5\t-0.5\t9.7\t0.3\t0.2
L_UpLeg\t0\t0\t1\t0\t0.2\t-9.8\t0.1
R_UpLeg\t0\t0\t1\t0\t0.2\t-9.8\t0.1
L_LowLeg\t0\t0\t1\t0\t0.1\t-9.8\t0.3
R_LowLeg\t0\t0\t1\t0\t0.1\t-9.8\t0.3
L_Foot\t0.707107\t0.707107\t0\t0\t0\t0.1\t9.8
R_Foot\t0.707107\t0.707107\t0\t0\t0\t0.1\t9.8
"""


def test_sample_xsens_is_wxyz(tmp_path):
    path = tmp_path / "s1_walking2_Xsens.sensors"
    path.write_text(f"13\t2\n1\n{XSENS_FRAME}2\n{XSENS_FRAME}")
    imu = tc.read_xsens(path)
    assert imu.names == tc.XSENS_SITES
    assert imu.quat_wxyz_TxSx4.shape == (2, S, 4) and imu.acc_TxSx3.shape == (2, S, 3)
    # "Sternum 0.84 0.08 0.24 0.48": scalar first in the file already, so it comes back unchanged.
    np.testing.assert_allclose(imu.quat_wxyz_TxSx4[1, 1], [0.84, 0.08, 0.24, 0.48], rtol=1e-6)
    np.testing.assert_allclose(imu.acc_TxSx3[0, 0], [0.12, 9.79, -0.31], rtol=1e-6)


def test_sample_xsens_aux(tmp_path):
    path = tmp_path / "Walking2_Xsens_AuxFields.sensors"
    lines = [
        f"{name}\t0.84\t0.08\t0.24\t0.48\t0\t9.8\t0\t0.01\t-0.02\t0.03\t0.4\t0.1\t-0.8"
        for name in tc.XSENS_SITES
    ]
    path.write_text("13\t1\n1\n" + "\n".join(lines) + "\n")
    aux = tc.read_xsens_aux(path)
    np.testing.assert_allclose(aux.quat_wxyz_TxSx4[0, 4], [0.84, 0.08, 0.24, 0.48], rtol=1e-6)
    np.testing.assert_allclose(aux.gyro_TxSx3[0, 4], [0.01, -0.02, 0.03], rtol=1e-6)
    np.testing.assert_allclose(aux.mag_TxSx3[0, 12], [0.4, 0.1, -0.8], rtol=1e-6)


CALIB_REF = """\
13
Head 0.0163 -0.0087 0.7127 0.7012
Sternum 0.08 0.24 0.48 0.84
Pelvis 0 0 0 1
L_UpArm 0 0 0 1
R_UpArm 0 0 0 1
L_LowArm 0 0 0 1
R_LowArm 0 0 0 1
L_UpLeg 0 0 0 1
R_UpLeg 0 0 0 1
L_LowLeg 0 0 0 1
R_LowLeg 0 0 0 1
L_Foot 0 0 0 1
R_Foot 0 0 0 1
"""


def test_sample_calib_imu_is_xyzw(tmp_path):
    path = tmp_path / "s1_walking2_calib_imu_ref.txt"
    path.write_text(CALIB_REF)
    ref = tc.read_imu_calibration(path)
    assert ref.names == tc.XSENS_SITES and ref.quat_wxyz_Sx4.shape == (S, 4)
    # "Sternum 0.08 0.24 0.48 0.84" is x y z w, unlike the sensor file's similar-looking line.
    np.testing.assert_allclose(ref.quat_wxyz_Sx4[1], [0.84, 0.08, 0.24, 0.48], rtol=1e-6)
    np.testing.assert_allclose(ref.quat_wxyz_Sx4[2], [1, 0, 0, 0])


# ----------------------------------------------------------------------------- round trips


def floats32(lo: float = -1e4, hi: float = 1e4) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, width=32, allow_nan=False, allow_infinity=False)


@pytest.mark.parametrize(
    "write, read, group, field",
    [
        (tc.write_vicon_positions, tc.read_vicon_positions, 3, "joints_TxJx3"),
        (tc.write_vicon_orientations, tc.read_vicon_orientations, 4, "quat_wxyz_TxJx4"),
    ],
)
@FAST
@given(data=st.data())
def test_vicon_round_trip(write, read, group, field, data):
    shape = (data.draw(st.integers(1, 6)), J, group)
    values = data.draw(hnp.arrays(np.float32, shape, elements=floats32(-10, 10)))
    if group == 4:
        # Unit to float32 precision: the reader must keep every bit (no renormalisation).
        values = unit_quats(values)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "gt.txt"
        write(path, values)
        back = read(path)
    np.testing.assert_array_equal(getattr(back, field), values)
    assert back.names == tc.VICON_JOINTS and back.valid_T.all()


@FAST
@given(t=st.integers(1, 5), seed=st.integers(0, 2**31))
def test_xsens_round_trip(t, seed):
    rng = np.random.default_rng(seed)
    quat = unit_quats(rng.normal(size=(t, S, 4)))
    acc = (rng.normal(size=(t, S, 3)) * 20).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s1_rom1_Xsens.sensors"
        tc.write_xsens(path, quat, acc)
        back = tc.read_xsens(path)
    np.testing.assert_array_equal(back.quat_wxyz_TxSx4, quat)
    np.testing.assert_array_equal(back.acc_TxSx3, acc)
    assert back.valid_T.shape == (t,) and back.valid_T.all()


@FAST
@given(t=st.integers(1, 5), seed=st.integers(0, 2**31))
def test_xsens_aux_round_trip(t, seed):
    rng = np.random.default_rng(seed)
    parts = [rng.normal(size=(t, S, k)).astype(np.float32) for k in (4, 3, 3, 3)]
    parts[0] = unit_quats(parts[0])
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "Rom1_Xsens_AuxFields.sensors"
        tc.write_xsens_aux(path, *parts)
        back = tc.read_xsens_aux(path)
    got = [back.quat_wxyz_TxSx4, back.acc_TxSx3, back.gyro_TxSx3, back.mag_TxSx3]
    for a, b in zip(parts, got, strict=True):
        np.testing.assert_array_equal(b, a)


@FAST
@given(quat=hnp.arrays(np.float32, (S, 4), elements=floats32(-1, 1)))
def test_imu_calibration_round_trip(quat):
    quat = unit_quats(quat)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s1_rom1_calib_imu_bone.txt"
        tc.write_imu_calibration(path, quat)
        back = tc.read_imu_calibration(path)
    np.testing.assert_array_equal(back.quat_wxyz_Sx4, quat)


# ----------------------------------------------------------------------------- pitfalls


def test_inches_in_the_file_metres_outside(tmp_path):
    joints = np.zeros((1, J, 3), np.float32)
    joints[0, tc.VICON_JOINTS.index("Head"), 1] = 1.8
    path = tmp_path / "gt_skel_gbl_pos.txt"
    tc.write_vicon_positions(path, joints)
    head = path.read_text().splitlines()[1].split("\t")[tc.VICON_JOINTS.index("Head")]
    assert float(head.split()[1]) == pytest.approx(70.866, abs=1e-3)  # 1.8 m is ~70.9 inches
    assert tc.read_vicon_positions(path).joints_TxJx3[0, 6, 1] == np.float32(1.8)


def test_quaternion_order_in_each_file(tmp_path):
    """The same wxyz quaternion appears scalar-last in ori/calib files, scalar-first in sensors."""
    w, x, y, z = 0.84, 0.08, 0.24, 0.48  # a unit quaternion
    q = np.array([w, x, y, z], np.float32)
    xyzw = [np.float32(v) for v in (x, y, z, w)]
    wxyz = [np.float32(v) for v in (w, x, y, z)]

    tc.write_vicon_orientations(tmp_path / "ori.txt", np.tile(q, (1, J, 1)))
    group = (tmp_path / "ori.txt").read_text().splitlines()[1].split("\t")[0]
    assert [np.float32(v) for v in group.split()] == xyzw

    tc.write_imu_calibration(tmp_path / "ref.txt", np.tile(q, (S, 1)))
    line = (tmp_path / "ref.txt").read_text().splitlines()[1].split()
    assert line[0] == "Head" and [np.float32(v) for v in line[1:]] == xyzw

    tc.write_xsens(tmp_path / "x.sensors", np.tile(q, (1, S, 1)), np.zeros((1, S, 3)))
    line = (tmp_path / "x.sensors").read_text().splitlines()[2].split()
    assert line[0] == "Head" and [np.float32(v) for v in line[1:5]] == wxyz

    tc.write_xsens_aux(tmp_path / "a.sensors", np.tile(q, (1, S, 1)), *[np.zeros((1, S, 3))] * 3)
    line = (tmp_path / "a.sensors").read_text().splitlines()[2].split()
    assert [np.float32(v) for v in line[1:5]] == wxyz

    for reader, name, field in [
        (tc.read_vicon_orientations, "ori.txt", "quat_wxyz_TxJx4"),
        (tc.read_imu_calibration, "ref.txt", "quat_wxyz_Sx4"),
        (tc.read_xsens, "x.sensors", "quat_wxyz_TxSx4"),
        (tc.read_xsens_aux, "a.sensors", "quat_wxyz_TxSx4"),
    ]:
        got = getattr(reader(tmp_path / name), field).reshape(-1, 4)[0]
        np.testing.assert_array_equal(got, q, err_msg=name)


def test_sensor_file_layout_matches_real_syntax(tmp_path):
    path = tmp_path / "s1_acting1_Xsens.sensors"
    tc.write_xsens(path, np.tile([1.0, 0, 0, 0], (2, S, 1)), np.tile([0, 9.81, 0], (2, S, 1)))
    lines = path.read_text().splitlines()
    assert lines[0] == f"{S}\t2" and lines[1] == "1" and lines[2 + S] == "2"
    assert lines[2] == "Head\t1\t0\t0\t0\t0\t9.81000042\t0"
    assert len(lines) == 1 + 2 * (S + 1)


def test_writer_creates_no_partial_sensor_file(tmp_path, monkeypatch):
    """A crash half-way through writing the lines leaves nothing behind."""
    path = tmp_path / "s1_rom1_Xsens.sensors"
    real = files.write_lines

    def crash(p, lines):
        def some():
            yield from list(lines)[:3]
            raise OSError("disk full")

        return real(p, some())

    monkeypatch.setattr(files, "write_lines", crash)
    with pytest.raises(OSError, match="disk full"):
        tc.write_xsens(path, np.ones((2, S, 4)), np.ones((2, S, 3)))
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- bad input


def write_pos(tmp_path: Path, t: int = 3) -> Path:
    path = tmp_path / "gt_skel_gbl_pos.txt"
    tc.write_vicon_positions(path, np.ones((t, J, 3), np.float32))
    return path


def test_positions_wrong_count_names_line(tmp_path):
    path = write_pos(tmp_path)
    edit_line(path, 3, lambda s: s.rsplit(" ", 1)[0])
    with pytest.raises(tc.FormatError, match=where(path, 3) + ".*expected 63 numbers.*found 62"):
        tc.read_vicon_positions(path)


def test_positions_malformed_number_names_line(tmp_path):
    path = write_pos(tmp_path)
    edit_line(path, 4, lambda s: s.replace("39.37", "3x.37", 1))
    with pytest.raises(tc.FormatError, match=where(path, 4) + " not a number: '3x"):
        tc.read_vicon_positions(path)


def test_positions_nan_rejected_or_masked(tmp_path):
    path = write_pos(tmp_path)
    edit_line(path, 3, lambda s: "nan" + s[s.index(" ") :])
    with pytest.raises(tc.FormatError, match=where(path, 3) + " NaN"):
        tc.read_vicon_positions(path)
    gt = tc.read_vicon_positions(path, allow_nan=True)
    np.testing.assert_array_equal(gt.valid_T, [True, False, True])
    assert np.isnan(gt.joints_TxJx3[1, 0, 0]) and np.isfinite(gt.joints_TxJx3[[0, 2]]).all()


def test_joint_names_out_of_order(tmp_path):
    path = write_pos(tmp_path)
    edit_line(
        path,
        1,
        lambda s: (
            s.replace("RightArm", "TMP").replace("LeftArm", "RightArm").replace("TMP", "LeftArm")
        ),
    )
    with pytest.raises(
        tc.FormatError, match=where(path, 1) + " joint names out of order.*RightArm"
    ):
        tc.read_vicon_positions(path)
    assert tc.read_vicon_positions(path, expected_names=None).names[8] == "LeftArm"


def test_orientations_wrong_count(tmp_path):
    path = tmp_path / "gt_skel_gbl_ori.txt"
    tc.write_vicon_orientations(path, np.tile(np.float32([1, 0, 0, 0]), (2, J, 1)))
    edit_line(path, 2, lambda s: s + " 1")
    with pytest.raises(tc.FormatError, match=where(path, 2) + ".*expected 84 numbers"):
        tc.read_vicon_orientations(path)


def write_imu(tmp_path: Path, t: int = 3) -> Path:
    path = tmp_path / "s1_walking2_Xsens.sensors"
    tc.write_xsens(path, np.tile(np.float32([1, 0, 0, 0]), (t, S, 1)), np.zeros((t, S, 3)))
    return path


def test_sensors_missing_line_names_next_index_line(tmp_path):
    path = write_imu(tmp_path)
    lines = path.read_text().splitlines()
    del lines[5]  # a sensor line of frame 1 (line 6)
    path.write_text("\n".join(lines) + "\n")
    # Frame 2's index was on line 16; the next index line expected there now holds a sensor.
    with pytest.raises(tc.FormatError, match=where(path, 16) + " expected frame index line '2'"):
        tc.read_xsens(path)


def test_sensors_header_count_disagrees(tmp_path):
    path = write_imu(tmp_path)
    edit_line(path, 1, lambda s: f"{S}\t4")
    with pytest.raises(tc.FormatError, match=where(path, 1) + " header says 4 frames.*holds 3"):
        tc.read_xsens(path)


def test_sensors_truncated(tmp_path):
    path = write_imu(tmp_path)
    lines = path.read_text().splitlines()[:-2]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(tc.FormatError, match=where(path, 30) + " truncated frame: 11 of 13"):
        tc.read_xsens(path)


def test_sensors_nan_and_names(tmp_path):
    path = write_imu(tmp_path)
    # Frame 2, sensor 3 (Pelvis) is line 1 + 14 + 1 + 3 = 19.
    edit_line(path, 19, lambda s: s.replace("\t1\t", "\tnan\t", 1))
    with pytest.raises(tc.FormatError, match=where(path, 19) + " NaN.*repair the value"):
        tc.read_xsens(path)
    edit_line(path, 19, lambda s: s.replace("Pelvis", "Sternum"))
    with pytest.raises(tc.FormatError, match=where(path, 19) + " sensor names out of order"):
        tc.read_xsens(path)


def test_only_vicon_positions_can_mask_nan():
    """The builder cannot pass ``allow_nan``; the readers it calls have no such option, so a
    NaN never suggests a remedy the command line cannot reach."""
    assert "allow_nan" in inspect.signature(tc.read_vicon_positions).parameters
    for reader in (tc.read_vicon_orientations, tc.read_xsens, tc.read_xsens_aux):
        assert "allow_nan" not in inspect.signature(reader).parameters, reader.__name__


def test_sensors_malformed_line(tmp_path):
    path = write_imu(tmp_path)
    edit_line(path, 5, lambda s: s + "\t0.5")
    with pytest.raises(tc.FormatError, match=where(path, 5) + ".*expected 7 numbers.*found 8"):
        tc.read_xsens(path)
    with pytest.raises(tc.FormatError, match=where(path, 3) + ".*expected 13 numbers"):
        tc.read_xsens_aux(path)  # an Xsens file read as AuxFields fails on its first sensor line


def test_calib_imu_bad_input(tmp_path):
    path = tmp_path / "s1_walking2_calib_imu_bone.txt"
    tc.write_imu_calibration(path, np.tile([1.0, 0, 0, 0], (S, 1)))
    text = path.read_text()
    path.write_text(text.replace("L_Foot", "R_Foot", 1))
    with pytest.raises(tc.FormatError, match=where(path, 13) + " sensor names out of order"):
        tc.read_imu_calibration(path)
    path.write_text("\n".join(text.splitlines()[:-1]) + "\n")
    with pytest.raises(tc.FormatError, match=where(path, 1) + " header says 13 sensors.*12"):
        tc.read_imu_calibration(path)
    path.write_text(text.replace("Head\t0\t0\t0\t1", "Head\t0\t0\t1"))
    with pytest.raises(tc.FormatError, match=where(path, 2) + ".*expected 4 numbers"):
        tc.read_imu_calibration(path)
