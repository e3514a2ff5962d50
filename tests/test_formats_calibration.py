"""tcjax.formats.totalcapture: the camera calibration file, and FormatError itself."""

from __future__ import annotations

import pickle
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import Camera
from tests.formats_helpers import FAST, random_camera, where

# ----------------------------------------------------------------------------- real-syntax sample


CALIBRATION_CAL = """\
2 1
0 1079 0 1919
1284.32 1286.38 959.5 539.5
1.40869e-05
-0.0397818 -0.00578469 -0.999192
0.0155426 0.99985 -0.00640711
0.999088 -0.0157846 -0.0396863
0.820506 0.59704 5.33591
0 1079 0 1919
1139.25 1140.71 966.238 545.891
-0.0164917
0.794433 -0.00640347 0.607318
-0.0127497 0.999555 0.0272176
-0.607218 -0.0293738 0.793989
-0.216035 1.09813 4.71508
"""


def test_sample_calibration(tmp_path):
    path = tmp_path / "calibration.cal"
    path.write_text(CALIBRATION_CAL)
    cams = tc.read_calibration(path)
    assert len(cams) == 2
    c0, c1 = cams
    assert (c0.width, c0.height) == (1920, 1080)
    np.testing.assert_allclose([c0.fx, c0.fy, c0.cx, c0.cy], [1284.32, 1286.38, 959.5, 539.5])
    np.testing.assert_allclose(c0.dist, [1.40869e-05, 0, 0, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(c1.dist[0], -0.0164917, rtol=1e-6)
    np.testing.assert_allclose(c0.t, [0.820506, 0.59704, 5.33591], rtol=1e-6)
    np.testing.assert_allclose(c1.R[0], [0.794433, -0.00640347, 0.607318], rtol=1e-6)
    assert c0.R.dtype == np.float32 and c0.R.shape == (3, 3)
    # x_cam = R X + t with X in metres: the world origin sits ~5.4 m in front of camera 1.
    assert float((c0.R @ np.zeros(3) + c0.t)[2]) == pytest.approx(5.33591, rel=1e-6)


# ----------------------------------------------------------------------------- round trips


@FAST
@given(seed=st.integers(0, 2**31), n=st.integers(1, 8), order=st.integers(1, 3))
def test_calibration_round_trip(seed, n, order):
    rng = np.random.default_rng(seed)
    cams = [random_camera(rng, tuple(rng.normal(size=order) * 0.1)) for _ in range(n)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "calibration.cal"
        tc.write_calibration(path, cams)
        back = tc.read_calibration(path)
    assert len(back) == n
    for a, b in zip(cams, back, strict=True):
        assert (a.width, a.height) == (b.width, b.height)
        for field in ("fx", "fy", "cx", "cy", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(b, field), getattr(a, field), err_msg=field)


def test_calibration_writer_refuses_tangential(tmp_path):
    cam = random_camera(np.random.default_rng(0), (0.1,))
    cam = Camera(**{**cam.__dict__, "dist": np.array([0.1, 0, 0.01, 0, 0], np.float32)})
    with pytest.raises(ValueError, match=r"cameras\[0\]\.dist"):
        tc.write_calibration(tmp_path / "calibration.cal", [cam])


# ----------------------------------------------------------------------------- bad input


def test_calibration_bad_input(tmp_path):
    path = tmp_path / "calibration.cal"
    path.write_text(CALIBRATION_CAL.replace("2 1\n", "3 1\n", 1))
    with pytest.raises(tc.FormatError, match=where(path, 1) + " header says 3 cameras"):
        tc.read_calibration(path)
    path.write_text(CALIBRATION_CAL.replace("1139.25", "1139,25"))
    with pytest.raises(tc.FormatError, match=where(path, 10) + " not a number: '1139,25'"):
        tc.read_calibration(path)
    path.write_text(CALIBRATION_CAL.replace("0.820506", "nan"))
    with pytest.raises(tc.FormatError, match=where(path, 2) + " camera 1 holds a NaN"):
        tc.read_calibration(path)
    path.write_text(CALIBRATION_CAL.replace("1139.25 1140.71", "1139.25", 1))
    with pytest.raises(tc.FormatError, match=where(path, 10) + " expected 4 numbers.*found 3"):
        tc.read_calibration(path)
    path.write_text(CALIBRATION_CAL.replace("0 1079 0 1919", "0 1079 0", 1))
    with pytest.raises(tc.FormatError, match=where(path, 2) + " expected 'min_row"):
        tc.read_calibration(path)


CAM2_R_LINES = (12, 13, 14)  # camera 2's rotation in CALIBRATION_CAL


def with_cam2_rotation(R_3x3: np.ndarray) -> str:
    """CALIBRATION_CAL with camera 2's rotation replaced by ``R_3x3``."""
    lines = CALIBRATION_CAL.splitlines()
    for lineno, row in zip(CAM2_R_LINES, R_3x3, strict=True):
        lines[lineno - 1] = " ".join(f"{v:.9g}" for v in row)
    return "\n".join(lines) + "\n"


def cam2_rotation() -> np.ndarray:
    lines = CALIBRATION_CAL.splitlines()
    return np.array([lines[k - 1].split() for k in CAM2_R_LINES], np.float64)


@pytest.mark.parametrize(
    "what",
    ["scaled", "mirrored", "singular", "sheared", "transposed row"],
)
def test_calibration_rejects_non_rotations(tmp_path, what):
    R = cam2_rotation()
    bad = {
        "scaled": R * 1.01,
        "mirrored": R * [[-1], [1], [1]],  # orthonormal, det -1
        "singular": np.stack([R[0], R[1], np.zeros(3)]),
        "sheared": np.stack([R[0] + 0.05 * R[1], R[1], R[2]]),
        "transposed row": np.stack([R[:, 0], R[1], R[2]]),
    }[what]
    path = tmp_path / "calibration.cal"
    path.write_text(with_cam2_rotation(bad))
    with pytest.raises(
        tc.FormatError,
        match=where(path, 12) + r" camera 2: rotation \(lines 12-14\) is not a rotation: "
        r"max \|R Rᵀ - I\| = .*, det R = .*expected orthonormal rows and det \+1",
    ):
        tc.read_calibration(path)


@pytest.mark.parametrize("off, ok", [(0.8, True), (1.2, False)])
def test_calibration_rotation_tolerance_both_sides(tmp_path, off, ok):
    """R scaled so that det R = 1 + off × ROTATION_TOLERANCE (R Rᵀ is then off by ~2/3 of it)."""
    R = cam2_rotation() * (1 + off * tc.ROTATION_TOLERANCE) ** (1 / 3)
    path = tmp_path / "calibration.cal"
    path.write_text(with_cam2_rotation(R))
    if ok:
        # Accepted as read: the reader does not orthonormalise.
        np.testing.assert_array_equal(tc.read_calibration(path)[1].R, R.astype(np.float32))
    else:
        with pytest.raises(tc.FormatError, match=where(path, 12) + " camera 2: rotation"):
            tc.read_calibration(path)


def test_missing_files_are_format_errors(tmp_path):
    for reader in (
        tc.read_calibration,
        tc.read_vicon_positions,
        tc.read_vicon_orientations,
        tc.read_xsens,
        tc.read_xsens_aux,
        tc.read_imu_calibration,
        tc.read_video,
        tc.read_mattes,
        tc.read_clean_plate,
        tc.video_frame_count,
    ):
        path = tmp_path / "absent.file"
        with pytest.raises(tc.FormatError, match=where(path, None) + " file not found"):
            reader(path)


def test_format_error_pickles():
    e = pickle.loads(pickle.dumps(tc.FormatError("/x/gt_skel_gbl_pos.txt", 7, "bad")))
    assert isinstance(e, ValueError) and (e.path, e.line) == (Path("/x/gt_skel_gbl_pos.txt"), 7)
    assert str(e) == "/x/gt_skel_gbl_pos.txt:7: bad"
