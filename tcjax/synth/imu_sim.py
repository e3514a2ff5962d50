"""Simulated Xsens IMUs: 13 sensors strapped on the bones of a synthetic subject.

TotalCapture's convention (docs/conventions.md, tcjax.imu): the file stores ``q_imu`` (sensor →
IMU world), and the bone's Vicon orientation is ``q_bone_world = q_ref ⊗ q_imu ⊗ conj(q_bone)``,
with ``q_bone`` the sensor → bone mounting and ``q_ref`` the IMU world → Vicon world offset. So a
sensor reads ``q_imu = conj(q_ref) ⊗ q_bone_world ⊗ q_bone``, spoilt by a slow heading drift about
Vicon +y and a small orientation noise. Acceleration is the second derivative of the sensor's own
world trajectory plus gravity's reaction (+9.81 m/s² up at rest), gyroscope the angular velocity,
magnetometer a fixed world field; all three in the sensor frame, from the true orientation.

Every noise term is bounded (``ImuNoise.orientation_error_bound_deg``) so tests can check the
convention against the ground truth. The calibration written to the files differs from the true
mounting by a small rotation (``calibration_with_error``), as a real calibration would.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tcjax import rotations
from tcjax.skeleton import IMU_BONES, IMU_SITES, imu_joint_indices
from tcjax.synth.checks import check_shape
from tcjax.synth.motion import Pose, smooth_signals
from tcjax.synth.subjects import CAPSULE_NAMES, FORWARD, LEFT, RIGHT, UP, Subject

GRAVITY_MPS2 = 9.81
MAGNETIC_DIP_DEG = 60.0
"""Inclination of the simulated Earth field below the horizontal (IMU world: x north, z up)."""

# Where each sensor sits: fraction along its bone, then outwards by the capsule's radius.
_SITE_PLACEMENT: dict[str, tuple[float, str, np.ndarray]] = {
    "Head": (1.0, "head", FORWARD),
    "Sternum": (0.5, "chest", FORWARD),
    "Pelvis": (0.3, "abdomen", -FORWARD),
    "L_UpArm": (0.5, "l_upper_arm", UP),
    "R_UpArm": (0.5, "r_upper_arm", UP),
    "L_LowArm": (0.7, "l_forearm", UP),
    "R_LowArm": (0.7, "r_forearm", UP),
    "L_UpLeg": (0.5, "l_thigh", LEFT),
    "R_UpLeg": (0.5, "r_thigh", RIGHT),
    "L_LowLeg": (0.4, "l_shin", FORWARD),
    "R_LowLeg": (0.4, "r_shin", FORWARD),
    "L_Foot": (0.0, "l_foot", UP),
    "R_Foot": (0.0, "r_foot", UP),
}
_FOOT_SITE_FORWARD_M = 0.08  # foot sensors sit on the instep, this far ahead of the ankle


@dataclasses.dataclass(frozen=True)
class ImuNoise:
    """Bounded imperfections of the simulated sensors (degrees, m/s², rad/s, field units).

    Attributes:
      orientation_deg: amplitude of the smooth orientation noise, per axis (0.5–4 Hz wander).
      orientation_white_deg: per-frame white orientation noise, σ per axis, clipped at 3σ.
      drift_rate_deg_s: heading drift about Vicon +y, a constant rate per sensor in ±this...
      drift_wander_deg: ... plus a slow wander of up to this amplitude.
      acc_sigma, acc_bias: white noise σ and constant bias bound (per axis) of the accelerometer.
      gyro_sigma, gyro_bias: the same for the gyroscope, rad/s.
      mag_sigma: white noise σ of the magnetometer (field normalised to 1).
      calib_bone_deg, calib_ref_deg: angle of the error in the written q_bone / q_ref.
    """

    orientation_deg: float = 0.5
    orientation_white_deg: float = 0.1
    drift_rate_deg_s: float = 0.3
    drift_wander_deg: float = 0.5
    acc_sigma: float = 0.05
    acc_bias: float = 0.05
    gyro_sigma: float = 0.01
    gyro_bias: float = 0.005
    mag_sigma: float = 0.01
    calib_bone_deg: float = 1.5
    calib_ref_deg: float = 1.0

    def orientation_error_bound_deg(self, duration_s: float) -> float:
        """Largest angle between a bone orientation recovered from the written files and the
        Vicon one, over a take of ``duration_s``: the sum of every term's bound."""
        noise = np.sqrt(3) * (self.orientation_deg + 3 * self.orientation_white_deg)
        drift = self.drift_rate_deg_s * duration_s + self.drift_wander_deg
        return float(noise + drift + self.calib_bone_deg + self.calib_ref_deg)


@dataclasses.dataclass(frozen=True, eq=False)
class ImuRig:
    """How one subject's 13 sensors are worn (the truth, per subject).

    Attributes:
      joint_S: (S,) index of the joint whose global rotation each sensor's bone has.
      site_offset_Sx3: (S, 3) metres, the sensor's position in that joint's local frame.
      q_bone_Sx4: (S, 4) wxyz, sensor → bone rotation (the strap's orientation).
      q_ref_Sx4: (S, 4) wxyz, each sensor's IMU world → Vicon world rotation.
      magnetic_field_3: (3,) the Earth field in the Vicon world, norm 1.
    """

    joint_S: np.ndarray
    site_offset_Sx3: np.ndarray
    q_bone_Sx4: np.ndarray
    q_ref_Sx4: np.ndarray
    magnetic_field_3: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ImuReadings:
    """One take of the 13 sensors, float32, IMU_SITES order.

    Attributes:
      q_imu_TxSx4: wxyz sensor → IMU world, as stored in ``*_Xsens.sensors``.
      acc_TxSx3: m/s², gravity included, sensor frame.
      gyro_TxSx3: rad/s, sensor frame.
      mag_TxSx3: normalised field, sensor frame.
    """

    q_imu_TxSx4: np.ndarray
    acc_TxSx3: np.ndarray
    gyro_TxSx3: np.ndarray
    mag_TxSx3: np.ndarray


def _random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 4)`` wxyz uniformly distributed rotations, w >= 0."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def small_rotations(rng: np.random.Generator, n: int, max_angle_deg: float) -> np.ndarray:
    """``(n, 4)`` wxyz rotations about random axes by angles uniform in [0, max_angle_deg]."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.deg2rad(rng.uniform(0.0, max_angle_deg, size=(n, 1)))
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def _about_y(angle: np.ndarray) -> np.ndarray:
    """wxyz rotations (..., 4) about +y by ``angle`` (...) radians."""
    zero = np.zeros_like(angle)
    return np.stack([np.cos(angle / 2), zero, np.sin(angle / 2), zero], axis=-1)


_quat_multiply = jax.jit(rotations.quat_multiply)
_quat_rotate = jax.jit(rotations.quat_rotate)


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.asarray(_quat_multiply(np.float32(p), np.float32(q)), np.float64)


def make_imu_rig(subject: Subject, rng: np.random.Generator) -> ImuRig:
    """Where and how ``subject`` wears the 13 sensors: sites on the bones (``_SITE_PLACEMENT``),
    random strap orientations, and an IMU world that is Xsens' (z up, x magnetic north) turned by
    a random heading, per sensor a further ±2° heading and ±0.3° tilt."""
    skeleton, body = subject.skeleton, subject.body
    joints = np.array(imu_joint_indices(skeleton))
    offsets = np.zeros((len(IMU_SITES), 3))
    scale = subject.stature_m / 1.75
    for s, site in enumerate(IMU_SITES):
        fraction, capsule, outward = _SITE_PLACEMENT[site]
        end = IMU_BONES[site][1]
        along = (
            skeleton.offsets[skeleton.index(end)]
            if end is not None
            else _FOOT_SITE_FORWARD_M * scale * FORWARD
        )
        radius = body.radius_K[CAPSULE_NAMES.index(capsule)]
        offsets[s] = fraction * along + radius * outward
    heading = rng.uniform(-np.pi, np.pi)
    # Xsens world z (up) → Vicon +y: a −90° turn about x, then the heading about +y.
    z_up_to_y_up = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    per_sensor = _qmul(
        _about_y(heading + np.deg2rad(rng.uniform(-2, 2, size=len(IMU_SITES)))),
        small_rotations(rng, len(IMU_SITES), 0.3),
    )
    q_ref = _qmul(per_sensor, np.broadcast_to(z_up_to_y_up, per_sensor.shape))
    dip = np.deg2rad(MAGNETIC_DIP_DEG)
    north_down = np.array([np.cos(dip), 0.0, -np.sin(dip)])  # in the IMU world
    base_ref = _qmul(_about_y(np.array(heading)), z_up_to_y_up)
    field = np.asarray(_quat_rotate(np.float32(base_ref), np.float32(north_down)), np.float64)
    return ImuRig(
        joint_S=joints,
        site_offset_Sx3=offsets,
        q_bone_Sx4=_random_unit_quaternions(rng, len(IMU_SITES)),
        q_ref_Sx4=q_ref,
        magnetic_field_3=field,
    )


def _second_derivative(x_T: jax.Array, fps: float) -> jax.Array:
    """d²x/dt² along axis 0 by central differences; the end frames repeat their neighbours."""
    inner = (x_T[2:] - 2 * x_T[1:-1] + x_T[:-2]) * fps**2
    return jnp.concatenate([inner[:1], inner, inner[-1:]])


def _body_angular_velocity(R_TxSx3x3: jax.Array, fps: float) -> jax.Array:
    """ω (T, S, 3) rad/s in the rotating frame, ``vee(Rᵀ Ṙ)``, from central differences
    (one-sided at the ends)."""
    before = jnp.concatenate([R_TxSx3x3[:1], R_TxSx3x3[:-1]])
    after = jnp.concatenate([R_TxSx3x3[1:], R_TxSx3x3[-1:]])
    steps = jnp.full(len(R_TxSx3x3), 2.0).at[0].set(1.0).at[-1].set(1.0)
    omega = rotations.matrix_to_axis_angle(jnp.swapaxes(before, -1, -2) @ after)
    return omega * (fps / steps)[:, None, None]


def _canonical(q: jax.Array) -> jax.Array:
    return jnp.where(q[..., :1] < 0, -q, q)


@jax.jit
def _sensor_model(R_bone, p_joint, site_offset, q_bone, q_ref, field, drift, noise_aa, fps):
    """Noise-free physics plus the orientation error model, for (T, S) sensors: returns
    (q_imu, specific force, angular velocity, field), the last three in the sensor frame."""
    q_sensor_vicon = rotations.quat_multiply(rotations.matrix_to_quat_wxyz(R_bone), q_bone)
    R_sensor = rotations.quat_wxyz_to_matrix(q_sensor_vicon)
    half = drift / 2
    q_drift = jnp.stack(
        [jnp.cos(half), jnp.zeros_like(half), jnp.sin(half), jnp.zeros_like(half)], axis=-1
    )
    q_noise = rotations.matrix_to_quat_wxyz(rotations.axis_angle_to_matrix(noise_aa))
    q_measured = rotations.quat_multiply(q_drift, rotations.quat_multiply(q_sensor_vicon, q_noise))
    q_imu = _canonical(rotations.quat_multiply(rotations.quat_conjugate(q_ref), q_measured))
    site = p_joint + jnp.einsum("tsij,sj->tsi", R_bone, site_offset)
    force = _second_derivative(site, fps) + jnp.array([0.0, GRAVITY_MPS2, 0.0])
    acc = jnp.einsum("tsji,tsj->tsi", R_sensor, force)
    gyro = _body_angular_velocity(R_sensor, fps)
    mag = jnp.einsum("tsji,j->tsi", R_sensor, field)
    return q_imu, acc, gyro, mag


def simulate_imus(
    pose: Pose, rig: ImuRig, fps: float, noise: ImuNoise, rng: np.random.Generator
) -> ImuReadings:
    """The 13 sensors' readings over one take (see the module docstring for the model)."""
    p = check_shape("pose.positions_TxJx3", pose.positions_TxJx3, (None, None, 3))
    R = check_shape("pose.R_global_TxJx3x3", pose.R_global_TxJx3x3, p.shape[:2] + (3, 3))
    R, p = R.astype(np.float32), p.astype(np.float32)
    T = R.shape[0]
    S = len(rig.joint_S)
    if T < 3:
        raise ValueError(f"pose: expected at least 3 frames to differentiate, got {T}")
    # Heading drift (world +y) and orientation noise (sensor frame), all bounded.
    t = np.arange(T) / fps
    rate = np.deg2rad(rng.uniform(-noise.drift_rate_deg_s, noise.drift_rate_deg_s, size=S))
    wander = np.deg2rad(noise.drift_wander_deg) * smooth_signals(rng, T, fps, (0.02, 0.1), S)
    drift = rate[None, :] * t[:, None] + wander
    wobble = np.deg2rad(noise.orientation_deg) * smooth_signals(rng, T, fps, (0.5, 4.0), 3 * S)
    white = np.clip(rng.normal(size=(T, 3 * S)), -3, 3) * np.deg2rad(noise.orientation_white_deg)
    q_imu, acc, gyro, mag = (
        np.asarray(x, np.float64)
        for x in _sensor_model(
            R[:, rig.joint_S],
            p[:, rig.joint_S],
            np.asarray(rig.site_offset_Sx3, np.float32),
            np.asarray(rig.q_bone_Sx4, np.float32),
            np.asarray(rig.q_ref_Sx4, np.float32),
            np.asarray(rig.magnetic_field_3, np.float32),
            drift.astype(np.float32),
            (wobble + white).reshape(T, S, 3).astype(np.float32),
            np.float32(fps),
        )
    )
    acc += rng.uniform(-noise.acc_bias, noise.acc_bias, size=(1, S, 3))
    acc += rng.normal(0.0, noise.acc_sigma, size=acc.shape)
    gyro += rng.uniform(-noise.gyro_bias, noise.gyro_bias, size=(1, S, 3))
    gyro += rng.normal(0.0, noise.gyro_sigma, size=gyro.shape)
    mag += rng.normal(0.0, noise.mag_sigma, size=mag.shape)
    return ImuReadings(
        q_imu_TxSx4=q_imu.astype(np.float32),
        acc_TxSx3=acc.astype(np.float32),
        gyro_TxSx3=gyro.astype(np.float32),
        mag_TxSx3=mag.astype(np.float32),
    )


def calibration_with_error(
    rig: ImuRig, noise: ImuNoise, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The calibration a take's files hold: ``(q_bone_Sx4, q_ref_Sx4)`` wxyz float32, each the
    truth turned by a random rotation of at most ``calib_bone_deg`` / ``calib_ref_deg``."""
    S = len(rig.joint_S)
    q_bone = _qmul(rig.q_bone_Sx4, small_rotations(rng, S, noise.calib_bone_deg))
    q_ref = _qmul(small_rotations(rng, S, noise.calib_ref_deg), rig.q_ref_Sx4)
    canon = lambda q: q * np.where(q[:, :1] < 0, -1.0, 1.0)  # noqa: E731
    return canon(q_bone).astype(np.float32), canon(q_ref).astype(np.float32)
