"""tcjax.synth.imu_sim's error model: each term alone stays within its own bound and is really
there; the rate and acceleration terms vanish at rest and grow with motion; the magnetic
disturbance is zero at the start, grows with the fusion's lag and is larger near the floor."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tcjax.geometry import rotations
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.streams import imu
from tcjax.synth import __main__ as cli
from tcjax.synth import capture, imu_sim
from tcjax.synth.imu_sim import IMU_TERMS, ImuNoise
from tcjax.synth.motion import Pose
from tcjax.synth.subjects import make_subjects

FPS = 60.0
SUBJECT = make_subjects(1, 0)[0]
RIG = imu_sim.make_imu_rig(SUBJECT, np.random.default_rng(1))
ORIENTATION_TERMS = tuple(t for t in IMU_TERMS if t != "raw")


def _only(term: str) -> ImuNoise:
    return ImuNoise().without(*(t for t in IMU_TERMS if t != term))


def _errors_deg(pose: Pose, noise: ImuNoise, seed: int = 2) -> np.ndarray:
    """(T, S) angle between the bones recovered from the simulated readings and calibration
    and the pose's own, as the convention test computes it from the files."""
    readings = imu_sim.simulate_imus(pose, RIG, FPS, noise, np.random.default_rng(seed))
    q_bone, q_ref = imu_sim.calibration_with_error(RIG, noise, np.random.default_rng(seed + 1))
    R_imu = imu.bone_orientations(readings.q_imu_TxSx4, q_bone, q_ref)
    R_true = pose.R_global_TxJx3x3[:, RIG.joint_S]
    return np.rad2deg(np.asarray(rotations.rotation_geodesic_angle(R_imu, R_true)))


def _rigid_pose(R_TxJx3x3: np.ndarray, p_TxJx3: np.ndarray) -> Pose:
    return Pose(np.float32(R_TxJx3x3), np.float32(p_TxJx3))


@pytest.fixture(scope="module")
def take() -> Pose:
    config = capture.SynthConfig(subjects=1, frames=240, sequences=("freestyle1",))
    return capture.take_pose(SUBJECT, "freestyle1", config)


@pytest.mark.parametrize("term", ORIENTATION_TERMS)
def test_each_term_alone_is_there_and_within_its_bound(take, term):
    noise = _only(term)
    errors, bound = _errors_deg(take, noise), noise.orientation_error_bound_deg(240 / FPS)
    assert errors.max() <= bound
    # The term really spoils the orientation (the magnetic one, lagging 20 s, least in 4 s).
    assert errors.max() > 0.02 * bound


def test_no_term_no_error(take):
    assert _errors_deg(take, ImuNoise().without(*IMU_TERMS)).max() < 1e-3


def test_rate_and_acceleration_terms_vanish_at_rest_and_grow_with_motion():
    T, J = 90, TOTALCAPTURE_21.num_joints
    eye = np.broadcast_to(np.eye(3), (T, J, 3, 3))
    still = _rigid_pose(eye, np.zeros((T, J, 3)))
    dynamic, tissue = _only("dynamic"), _only("soft_tissue")
    assert _errors_deg(still, dynamic).max() < 1e-3
    assert _errors_deg(still, tissue).max() < 1e-3
    # A steady turn about +y at 4 rad/s (beyond dynamic_rate_deg_s): the full dynamic error.
    turn = np.asarray(rotations.vertical_rotation(4.0 * np.arange(T) / FPS))
    spinning = _rigid_pose(np.broadcast_to(turn[:, None], (T, J, 3, 3)), np.zeros((T, J, 3)))
    assert 0.3 < _errors_deg(spinning, dynamic).max() <= dynamic.orientation_error_bound_deg(1.5)
    # The whole body pushed along x: the strap turns more the harder it is pushed, up to its cap.
    t = np.arange(T) / FPS
    peaks = []
    for accel in (1.0, 5.0, 200.0):
        p = np.zeros((T, J, 3))
        p[..., 0] = 0.5 * accel * t[:, None] ** 2
        peaks.append(np.median(_errors_deg(_rigid_pose(eye, p), tissue), axis=0))
    assert np.all(peaks[0] < peaks[1]) and np.all(peaks[1] < peaks[2])
    assert peaks[2].max() <= tissue.sta_max_deg + 1e-3 and peaks[2].max() > 0.9 * tissue.sta_max_deg


def test_magnetic_heading_error_is_lagged_and_larger_near_the_floor():
    noise = ImuNoise()
    T = 1200
    x = np.linspace(-1.5, 1.5, T)  # walking 3 m across the room in 20 s
    heights = np.array([0.1, 1.5])
    site = np.stack([np.broadcast_to(x[:, None], (T, 2)), np.broadcast_to(heights, (T, 2)),
                     np.zeros((T, 2))], axis=-1)
    error = np.rad2deg(imu_sim.magnetic_heading_error(noise, RIG, site, FPS))
    assert np.all(error[0] == 0)  # the reference calibration absorbs the start
    bound = 2 * imu_sim.UNIT_RMS_PEAK * noise.magnetic_sigma_deg(heights)
    assert np.all(np.abs(error[:60]).max(axis=0) <= 0.05 * bound)  # 1 s is little of a 20 s lag
    assert np.all(np.abs(error).max(axis=0) <= (1 - np.exp(-1)) * bound)
    low, high = np.sqrt(np.mean(error**2, axis=0))
    assert low > 3 * high > 0
    assert noise.magnetic_sigma_deg(0.05) == pytest.approx(29.0)
    assert noise.magnetic_sigma_deg(1.0) == pytest.approx(3.0, abs=0.05)


def test_terms_switch_off_by_name(capsys):
    noise = ImuNoise().without("magnetic", "soft_tissue")
    changed = {f.name for f in dataclasses.fields(ImuNoise)
               if getattr(noise, f.name) != getattr(ImuNoise(), f.name)}
    assert changed == {"magnetic_heading_deg", "magnetic_floor_deg", "sta_max_deg"}
    assert all(getattr(noise, f) == 0 for f in changed)
    with pytest.raises(KeyError, match="magnetism"):
        ImuNoise().without("magnetism")
    flag_values = cli.parse_flags([cli.PROGRAM, "--out", "x", "--imu_off", "drift,white"])
    assert flag_values["imu_off"].value == ["drift", "white"]
    assert cli.run([cli.PROGRAM, "--out", "x", "--imu_off", "magnetism"]) == 2
    assert "--imu_off" in capsys.readouterr().err
