"""Simulated Xsens IMUs: 13 sensors strapped on the bones of a synthetic subject.

TotalCapture's convention (docs/conventions.md, tcjax.streams.imu): the file stores ``q_imu``
(sensor → IMU world), and the bone's Vicon orientation is ``q_bone_world = q_ref ⊗ q_imu ⊗
conj(q_bone)``, with ``q_bone`` the sensor → bone mounting and ``q_ref`` the IMU world → Vicon world
offset. So a sensor reads ``q_imu = conj(q_ref) ⊗ E_world ⊗ q_bone_world ⊗ q_bone ⊗ E_sensor``:
``E_world`` is the sensor fusion's error (roll/pitch about the horizontal axes, heading about Vicon
+y: a slow part, a part that grows with the angular rate, the magnetic disturbance of the room, the
gyro's residual heading drift), ``E_sensor`` the strap's soft-tissue motion on the bone (growing
with the segment's acceleration) and a per-frame white noise. Every term is a parameter of
``ImuNoise`` with its source; docs/synthetic_imu.md explains the model. Acceleration is the second
derivative of the sensor's own world trajectory plus gravity's reaction (+9.81 m/s² up at rest),
gyroscope the angular velocity, magnetometer a fixed world field; all three in the sensor frame,
from the true orientation (the magnetometer channel does not see the room's disturbance).

Every noise term is bounded (``ImuNoise.orientation_error_bound_deg``) so tests can check the
convention against the ground truth. The calibration written to the files differs from the true
mounting by a small rotation (``calibration_with_error``), as a real calibration would.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy import signal

from tcjax.geometry import rotations
from tcjax.geometry.skeleton import IMU_BONES, IMU_SITES, imu_joint_indices
from tcjax.synth.checks import check_shape
from tcjax.synth.motion import Pose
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

_WAVES = 4
UNIT_RMS_PEAK = float(np.sqrt(2 * _WAVES))
"""Peak of a ``unit_rms_signals`` signal: RMS 1 (over a long take), |signal| <= this."""
_SLOW_BAND_HZ = (0.05, 0.5)  # the fusion's slow error, below its ~1 Hz crossover
_DYNAMIC_BAND_HZ = (0.2, 2.0)  # the rate-dependent error, up to the motion's own band
_ROOM_WAVELENGTH_M = (1.0, 4.0)  # the magnetic disturbance's spatial scale (an assumption)
_MAGNETIC_FLOOR_HEIGHT_M = 0.05  # de Vries et al. measured their lowest level 5 cm up


IMU_TERMS: dict[str, tuple[str, ...]] = {
    "slow": ("tilt_deg", "heading_deg"),
    "dynamic": ("dynamic_tilt_deg", "dynamic_heading_deg"),
    "white": ("white_deg",),
    "magnetic": ("magnetic_heading_deg", "magnetic_floor_deg"),
    "drift": ("drift_rate_deg_s",),
    "soft_tissue": ("sta_max_deg",),
    "calibration": ("calib_bone_deg", "calib_ref_deg"),
    "raw": ("acc_sigma", "acc_bias", "gyro_sigma", "gyro_bias", "mag_sigma"),
}
"""The error terms of ``ImuNoise`` by name, and the amplitudes that switch each off at 0."""


@dataclasses.dataclass(frozen=True)
class ImuNoise:
    """Bounded imperfections of the simulated sensors, each 0 to switch it off (degrees, m/s²,
    rad/s, field units). "RMS" amplitudes drive ``unit_rms_signals``, whose peak is
    ``UNIT_RMS_PEAK`` (2.83) times the RMS; the bound uses the peak.

    Sources: [MTx] Xsens, "MTi and MTx User Manual and Technical Documentation", document
    MT0100P: static accuracy roll/pitch 0.5°, heading 1.0° (homogeneous magnetic field), dynamic
    accuracy 2° RMS ("may depend on type of motion"), angular resolution 0.05°. [MTw] Xsens,
    "MTw Awinda User Manual", document MW0502P: static roll/pitch 0.5°, heading 1°, dynamic
    roll/pitch 0.75° RMS, heading 1.5° RMS; gyroscope in-run bias stability 10°/h. [MTi] Xsens,
    "MTi User Manual", document MT0605P: with the magnetometer rejected, attitude and heading from
    the gyroscopes "degrade slowly (typically a degree every minute)". [dV09] de Vries, Veeger,
    Baten, van der Helm 2009, "Magnetic distortion in motion labs, implications for validating
    inertial magnetic sensors", Gait & Posture 29(4): SD of the field's heading 29° at 5 cm above
    the floor, 3° above 100 cm; the Kalman filter's orientation deteriorates after 20–30 s in a
    distorted field. [Ba04] Bachmann, Yun, Peterson 2004, "An investigation of the effects of
    magnetic variations on inertial/magnetic orientation sensors", IEEE ICRA: the error depends on
    the distance to ferrous objects (so on position in the room). [Le05] Leardini, Chiari, Della
    Croce, Cappozzo 2005, "Human movement analysis using stereophotogrammetry. Part 3. Soft tissue
    artifact assessment and compensation", Gait & Posture 21(2): the artefact is largest at the
    thigh, with a frequency content like the bone's motion. [An21] Ancillao, Aertbeliën, De
    Schutter 2021, "Effect of the soft tissue artifact on marker measurements and on the
    calculation of the helical axis of the knee during a gait cycle", Human Movement Science 80:
    rigid soft-tissue motion ~10° at the thigh, ~7° at the shank in swing. [Bo15] Bouvier et al.
    2015, "Upper limb kinematics using inertial and magnetic sensors: comparison of
    sensor-to-segment calibrations", Sensors 15(8): static-pose calibrations leave errors of a
    few degrees.

    Attributes:
      tilt_deg, heading_deg: RMS of the fusion's slowly varying error, roll/pitch (each
        horizontal axis) and heading: the static accuracy, 0.5° and 1° [MTx, MTw].
      dynamic_tilt_deg, dynamic_heading_deg: RMS of the extra error at full angular rate,
        sqrt(dynamic² − static²) of [MTw]: sqrt(0.75² − 0.5²) = 0.56°, sqrt(1.5² − 1²) = 1.12°.
      dynamic_rate_deg_s: angular rate at which that extra error is full; it grows linearly up to
        it (an assumption: the datasheets give no rate; 180°/s is a brisk limb swing).
      white_deg: per-frame white orientation noise, σ per sensor axis, clipped at 3σ: the
        angular resolution 0.05° [MTx].
      magnetic_heading_deg, magnetic_floor_deg: RMS of the room's field heading disturbance
        above 1 m (3°) and 5 cm above the floor (29°) [dV09], in between falling exponentially
        over ``magnetic_decay_m``; a smooth field of the sensor's position [Ba04].
      magnetic_decay_m: 0.15 m, so that the profile meets both of [dV09]'s levels (29° at 5 cm,
        3.05° at 1 m).
      magnetic_time_constant_s: the fusion follows the field it passes through with this lag,
        20 s [dV09]; the per-sensor reference calibration absorbs the field at the take's start,
        so the heading error is the filtered field minus its start value.
      drift_rate_deg_s: the gyro bias the fusion leaves, a constant heading rate per sensor in
        ±this: a degree a minute [MTi] (the raw in-run bias stability, 10°/h, is its floor [MTw]).
      sta_max_deg: the strap's soft-tissue rotation on the bone at large accelerations, 10° (the
        thigh of [An21]; [Le05]); the same for every sensor.
      sta_accel_mps2: the segment acceleration (gravity excluded) at which the soft-tissue
        rotation reaches tanh(1) = 76 % of its maximum: 1 g, the order of a limb's acceleration in
        gait, where [An21] measured (an assumption).
      acc_sigma, acc_bias: white noise σ and constant bias bound (per axis) of the accelerometer.
      gyro_sigma, gyro_bias: the same for the gyroscope, rad/s.
      mag_sigma: white noise σ of the magnetometer (field normalised to 1).
      calib_bone_deg, calib_ref_deg: bound of the angle of the error in the written q_bone /
        q_ref: a few degrees [Bo15], 5° and 3°.
    """

    tilt_deg: float = 0.5
    heading_deg: float = 1.0
    dynamic_tilt_deg: float = 0.56
    dynamic_heading_deg: float = 1.12
    dynamic_rate_deg_s: float = 180.0
    white_deg: float = 0.05
    magnetic_heading_deg: float = 3.0
    magnetic_floor_deg: float = 29.0
    magnetic_decay_m: float = 0.15
    magnetic_time_constant_s: float = 20.0
    drift_rate_deg_s: float = 1.0 / 60.0
    sta_max_deg: float = 10.0
    sta_accel_mps2: float = 9.81
    acc_sigma: float = 0.05
    acc_bias: float = 0.05
    gyro_sigma: float = 0.01
    gyro_bias: float = 0.005
    mag_sigma: float = 0.01
    calib_bone_deg: float = 5.0
    calib_ref_deg: float = 3.0

    def without(self, *terms: str) -> ImuNoise:
        """This noise with the named ``IMU_TERMS`` switched off; KeyError names an unknown one."""
        unknown = [t for t in terms if t not in IMU_TERMS]
        if unknown:
            raise KeyError(f"terms: expected names from {tuple(IMU_TERMS)}, got {unknown}")
        return dataclasses.replace(self, **{f: 0.0 for t in terms for f in IMU_TERMS[t]})

    def magnetic_sigma_deg(self, height_m: np.ndarray | float) -> np.ndarray:
        """RMS of the room's heading disturbance at ``height_m`` metres above the floor."""
        above = np.maximum(np.asarray(height_m, np.float64), _MAGNETIC_FLOOR_HEIGHT_M)
        decay = max(self.magnetic_decay_m, 1e-9)
        fall = np.exp(-(above - _MAGNETIC_FLOOR_HEIGHT_M) / decay)
        high, floor = self.magnetic_heading_deg, self.magnetic_floor_deg
        return high + (floor - high) * fall

    def orientation_error_bound_deg(self, duration_s: float, lowest_site_m: float = 0.0) -> float:
        """Largest angle between a bone orientation recovered from the written files and the
        Vicon one, over a take of ``duration_s`` whose sensors stay at least ``lowest_site_m``
        above the floor: the sum of every term's bound."""
        tilt = UNIT_RMS_PEAK * (self.tilt_deg + self.dynamic_tilt_deg)
        sigma = max(float(np.max(self.magnetic_sigma_deg(np.array([lowest_site_m, 1e3])))), 0.0)
        settled = _settled_fraction(duration_s, self.magnetic_time_constant_s)
        heading = (
            UNIT_RMS_PEAK * (self.heading_deg + self.dynamic_heading_deg)
            + settled * 2 * UNIT_RMS_PEAK * sigma
            + self.drift_rate_deg_s * duration_s
        )
        fusion = np.sqrt(2 * tilt**2 + heading**2)
        white = np.sqrt(3) * 3 * self.white_deg
        return float(fusion + white + self.sta_max_deg + self.calib_bone_deg + self.calib_ref_deg)


def _settled_fraction(duration_s: float, time_constant_s: float) -> float:
    """How far a first-order lag of ``time_constant_s`` moves towards a new value in
    ``duration_s`` (1 for no lag)."""
    if time_constant_s <= 0:
        return 1.0
    return float(1.0 - np.exp(-duration_s / time_constant_s))


@dataclasses.dataclass(frozen=True, eq=False)
class ImuRig:
    """How one subject's 13 sensors are worn, and the room they are worn in (the truth, per
    subject).

    Attributes:
      joint_S: (S,) index of the joint whose global rotation each sensor's bone has.
      site_offset_Sx3: (S, 3) metres, the sensor's position in that joint's local frame.
      q_bone_Sx4: (S, 4) wxyz, sensor → bone rotation (the strap's orientation).
      q_ref_Sx4: (S, 4) wxyz, each sensor's IMU world → Vicon world rotation.
      magnetic_field_3: (3,) the Earth field in the Vicon world, norm 1.
      room_wave_Wx3: (W, 3) rad/m, wave vectors of the room's magnetic heading disturbance.
      room_phase_W: (W,) radians, their phases.
      sta_axis_Sx3, sta_push_Sx3: (S, 3) unit vectors in the sensor frame: the axis the strap
        turns about on the soft tissue, and the direction of acceleration that turns it.
    """

    joint_S: np.ndarray
    site_offset_Sx3: np.ndarray
    q_bone_Sx4: np.ndarray
    q_ref_Sx4: np.ndarray
    magnetic_field_3: np.ndarray
    room_wave_Wx3: np.ndarray
    room_phase_W: np.ndarray
    sta_axis_Sx3: np.ndarray
    sta_push_Sx3: np.ndarray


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


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 3)`` uniformly distributed directions."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 4)`` wxyz uniformly distributed rotations, w >= 0."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def small_rotations(rng: np.random.Generator, n: int, max_angle_deg: float) -> np.ndarray:
    """``(n, 4)`` wxyz rotations about random axes by angles uniform in [0, max_angle_deg]."""
    axis = _unit_vectors(rng, n)
    angle = np.deg2rad(rng.uniform(0.0, max_angle_deg, size=(n, 1)))
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def unit_rms_signals(
    rng: np.random.Generator, num_frames: int, fps: float, band_hz: tuple[float, float], n: int
) -> np.ndarray:
    """``(T, n)`` independent smooth signals, each ``sqrt(2/W)`` times a sum of W = 4 unit
    sinusoids with random frequencies in ``band_hz`` and phases: RMS 1 over a long take, and
    |signal| <= ``UNIT_RMS_PEAK``."""
    t = np.arange(num_frames)[:, None, None] / fps
    freq = rng.uniform(*band_hz, size=(n, _WAVES))
    phase = rng.uniform(0.0, 2 * np.pi, size=(n, _WAVES))
    return np.sqrt(2 / _WAVES) * np.sum(np.sin(2 * np.pi * freq * t + phase), axis=-1)


def _about_y(angle: np.ndarray) -> np.ndarray:
    """wxyz rotations (..., 4) about +y by ``angle`` (...) radians."""
    zero = np.zeros_like(angle)
    return np.stack([np.cos(angle / 2), zero, np.sin(angle / 2), zero], axis=-1)


_quat_multiply = jax.jit(rotations.quat_multiply)
_quat_rotate = jax.jit(rotations.quat_rotate)


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.asarray(_quat_multiply(np.float32(p), np.float32(q)), np.float64)


def _site_offsets(subject: Subject) -> np.ndarray:
    """``(S, 3)`` metres: each sensor's site in its joint's frame (``_SITE_PLACEMENT``)."""
    skeleton, body = subject.skeleton, subject.body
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
    return offsets


def make_imu_rig(subject: Subject, rng: np.random.Generator) -> ImuRig:
    """How ``subject`` wears the 13 sensors: sites on the bones (``_SITE_PLACEMENT``), random
    strap orientations, and an IMU world that is Xsens' (z up, x magnetic north) turned by a
    random heading, per sensor a further ±2° heading and ±0.3° tilt; then the room's magnetic
    disturbance (plane waves of wavelengths in ``_ROOM_WAVELENGTH_M``) and the straps'
    soft-tissue axes."""
    S = len(IMU_SITES)
    heading = rng.uniform(-np.pi, np.pi)
    # Xsens world z (up) → Vicon +y: a −90° turn about x, then the heading about +y.
    z_up_to_y_up = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    per_sensor = _qmul(
        _about_y(heading + np.deg2rad(rng.uniform(-2, 2, size=S))), small_rotations(rng, S, 0.3)
    )
    q_ref = _qmul(per_sensor, np.broadcast_to(z_up_to_y_up, per_sensor.shape))
    dip = np.deg2rad(MAGNETIC_DIP_DEG)
    north_down = np.array([np.cos(dip), 0.0, -np.sin(dip)])  # in the IMU world
    base_ref = _qmul(_about_y(np.array(heading)), z_up_to_y_up)
    field = np.asarray(_quat_rotate(np.float32(base_ref), np.float32(north_down)), np.float64)
    q_bone = _random_unit_quaternions(rng, S)
    wavelength = rng.uniform(*_ROOM_WAVELENGTH_M, size=(_WAVES, 1))
    return ImuRig(
        joint_S=np.array(imu_joint_indices(subject.skeleton)),
        site_offset_Sx3=_site_offsets(subject),
        q_bone_Sx4=q_bone,
        q_ref_Sx4=q_ref,
        magnetic_field_3=field,
        room_wave_Wx3=2 * np.pi / wavelength * _unit_vectors(rng, _WAVES),
        room_phase_W=rng.uniform(0.0, 2 * np.pi, size=_WAVES),
        sta_axis_Sx3=_unit_vectors(rng, S),
        sta_push_Sx3=_unit_vectors(rng, S),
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
def _sensor_physics(R_bone, p_joint, site_offset, q_bone, field, fps):
    """Noise-free sensors, (T, S): their Vicon-world orientation (wxyz), site (m), linear
    acceleration (m/s², gravity excluded, sensor frame), specific force, angular velocity and
    field (sensor frame)."""
    q_sensor_vicon = rotations.quat_multiply(rotations.matrix_to_quat_wxyz(R_bone), q_bone)
    R_sensor = rotations.quat_wxyz_to_matrix(q_sensor_vicon)
    site = p_joint + jnp.einsum("tsij,sj->tsi", R_bone, site_offset)
    linear = _second_derivative(site, fps)
    to_sensor = lambda v: jnp.einsum("tsji,tsj->tsi", R_sensor, v)  # noqa: E731
    gravity = jnp.array([0.0, GRAVITY_MPS2, 0.0])
    gyro = _body_angular_velocity(R_sensor, fps)
    mag = jnp.einsum("tsji,j->tsi", R_sensor, field)
    return q_sensor_vicon, site, to_sensor(linear), to_sensor(linear + gravity), gyro, mag


@jax.jit
def _measured(q_sensor_vicon, q_ref, world_error_aa, sensor_error_aa):
    """``q_imu = conj(q_ref) ⊗ exp(world error) ⊗ q_sensor_vicon ⊗ exp(sensor error)``."""
    to_quat = lambda aa: rotations.matrix_to_quat_wxyz(rotations.axis_angle_to_matrix(aa))  # noqa: E731
    q = rotations.quat_multiply(
        to_quat(world_error_aa),
        rotations.quat_multiply(q_sensor_vicon, to_quat(sensor_error_aa)),
    )
    return _canonical(rotations.quat_multiply(rotations.quat_conjugate(q_ref), q))


def magnetic_heading_error(
    noise: ImuNoise, rig: ImuRig, site_TxSx3: np.ndarray, fps: float
) -> np.ndarray:
    """``(T, S)`` radians about Vicon +y: the room's disturbance at each sensor's site (RMS
    ``noise.magnetic_sigma_deg`` of its height), followed with the fusion's lag, minus its value
    at the first frame (which the reference calibration absorbs)."""
    waves = np.cos(site_TxSx3 @ rig.room_wave_Wx3.T + rig.room_phase_W)
    sigma = np.deg2rad(noise.magnetic_sigma_deg(site_TxSx3[..., 1]))
    raw = sigma * np.sqrt(2 / _WAVES) * waves.sum(axis=-1)
    tau = noise.magnetic_time_constant_s * fps
    keep = float(np.exp(-1.0 / tau)) if tau > 0 else 0.0
    followed = signal.lfilter([1 - keep], [1, -keep], raw, axis=0, zi=keep * raw[:1])[0]
    return followed - raw[:1]


def fusion_error(
    noise: ImuNoise, rate_TxS: np.ndarray, fps: float, rng: np.random.Generator
) -> np.ndarray:
    """``(T, S, 3)`` Vicon-world rotation vectors (radians) of the fusion's slow and
    rate-dependent errors and its heading drift: x, z the roll/pitch, y the heading."""
    T, S = rate_TxS.shape
    slow = unit_rms_signals(rng, T, fps, _SLOW_BAND_HZ, 3 * S).reshape(T, S, 3)
    quick = unit_rms_signals(rng, T, fps, _DYNAMIC_BAND_HZ, 3 * S).reshape(T, S, 3)
    per_axis = lambda tilt, heading: np.deg2rad(np.array([tilt, heading, tilt]))  # noqa: E731
    full_rate = np.deg2rad(noise.dynamic_rate_deg_s)
    fraction = np.clip(rate_TxS / full_rate, 0.0, 1.0) if full_rate > 0 else np.ones((T, S))
    error = slow * per_axis(noise.tilt_deg, noise.heading_deg)
    error = error + quick * fraction[..., None] * per_axis(
        noise.dynamic_tilt_deg, noise.dynamic_heading_deg
    )
    drift = np.deg2rad(rng.uniform(-noise.drift_rate_deg_s, noise.drift_rate_deg_s, size=S))
    error[..., 1] += drift * (np.arange(T) / fps)[:, None]
    return error


def soft_tissue_error(noise: ImuNoise, rig: ImuRig, linear_TxSx3: np.ndarray) -> np.ndarray:
    """``(T, S, 3)`` sensor-frame rotation vectors (radians) of the strap on the soft tissue:
    about ``rig.sta_axis_Sx3`` by ``sta_max_deg · tanh(a · push / sta_accel_mps2)``, a the
    segment's linear acceleration in the sensor frame; |angle| <= ``sta_max_deg``."""
    push = np.einsum("tsi,si->ts", linear_TxSx3, rig.sta_push_Sx3)
    scale = max(noise.sta_accel_mps2, 1e-9)
    angle = np.deg2rad(noise.sta_max_deg) * np.tanh(push / scale)
    return angle[..., None] * rig.sta_axis_Sx3


def simulate_imus(
    pose: Pose, rig: ImuRig, fps: float, noise: ImuNoise, rng: np.random.Generator
) -> ImuReadings:
    """The 13 sensors' readings over one take (see the module docstring for the model)."""
    p = check_shape("pose.positions_TxJx3", pose.positions_TxJx3, (None, None, 3))
    R = check_shape("pose.R_global_TxJx3x3", pose.R_global_TxJx3x3, p.shape[:2] + (3, 3))
    R, p = R.astype(np.float32), p.astype(np.float32)
    T, S = R.shape[0], len(rig.joint_S)
    if T < 3:
        raise ValueError(f"pose: expected at least 3 frames to differentiate, got {T}")
    q_sensor, site, linear, acc, gyro, mag = (
        np.asarray(x, np.float64)
        for x in _sensor_physics(
            R[:, rig.joint_S],
            p[:, rig.joint_S],
            np.asarray(rig.site_offset_Sx3, np.float32),
            np.asarray(rig.q_bone_Sx4, np.float32),
            np.asarray(rig.magnetic_field_3, np.float32),
            np.float32(fps),
        )
    )
    world = fusion_error(noise, np.linalg.norm(gyro, axis=-1), fps, rng)
    world[..., 1] += magnetic_heading_error(noise, rig, site, fps)
    white = np.clip(rng.normal(size=(T, S, 3)), -3, 3) * np.deg2rad(noise.white_deg)
    sensor = soft_tissue_error(noise, rig, linear) + white
    q_imu = np.asarray(
        _measured(
            np.float32(q_sensor),
            np.asarray(rig.q_ref_Sx4, np.float32),
            np.float32(world),
            np.float32(sensor),
        ),
        np.float64,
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
