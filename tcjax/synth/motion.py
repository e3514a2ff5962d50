"""Synthetic motions in TotalCapture's four families: joint-angle trajectories within joint limits.

A motion is three anatomical angles per joint and frame (``JOINT_LIMITS``: flexion, abduction,
twist about the axes listed for that joint), a heading (the turn of the body about world +y) and
a root path on the floor. Every trajectory is a sum of smooth pieces (low-frequency sinusoids,
C²-smooth bumps, a gait cycle whose phase integrates the walking speed) passed through a smooth
saturation into the joint's range, so it is smooth, within limits and deterministic per seed.

Layers, mixed per family (``FAMILIES``):
- locomotion: speed and turn rate drawn smooth, the path steered back towards the centre of the
  capture area; a gait cycle (hips, knees, ankles, arm swing, pelvis) whose amplitude follows speed;
- expression: every angle wanders around its neutral by a fraction of its range;
- range of motion (rom): each listed joint axis in turn goes to its upper, then its lower limit;
- gestures (acting): arm raises, reaches and head turns as smooth bumps.
Feet are put on the floor (y = 0) by ``pose_on_floor``.
"""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

from tcjax.geometry import rotations
from tcjax.geometry.kinematics import forward_kinematics_frames
from tcjax.geometry.skeleton import REST_ROOT_ROTATION, TOTALCAPTURE_21, Skeleton
from tcjax.synth.checks import check_shape
from tcjax.synth.subjects import FOOT_CAPSULES, FORWARD, RIGHT, UP, Body

SEQUENCES: tuple[str, ...] = tuple(
    f"{family}{take}" for family in ("rom", "walking", "acting", "freestyle") for take in (1, 2, 3)
)
"""The 12 TotalCapture sequence names, lower case."""

_AXES = {"r": RIGHT, "u": UP, "f": FORWARD}

# joint: (axes, lower limits, upper limits, neutral), degrees, for the right side and the midline.
# R_local = Rot(axis0, a0) @ Rot(axis1, a1) @ Rot(axis2, a2), axes in the joint's local frame
# (r right, u up, f forward). Signs: about r, + turns forward → up (hip flexion +, knee flexion −,
# spine extension +); about f, + turns up → right (right arm down +); about u, + turns right →
# forward (elbow flexion +). Left joints mirror the right: the angles about f and u change sign.
_LIMITS_RIGHT: dict[str, tuple[str, tuple, tuple, tuple]] = {
    "Hips": ("rfu", (-15, -10, -25), (20, 10, 25), (0, 0, 0)),
    "Spine": ("rfu", (-20, -10, -12), (8, 10, 12), (0, 0, 0)),
    "Spine1": ("rfu", (-20, -10, -12), (8, 10, 12), (0, 0, 0)),
    "Spine2": ("rfu", (-20, -10, -12), (8, 10, 12), (0, 0, 0)),
    "Spine3": ("rfu", (-15, -8, -10), (8, 8, 10), (0, 0, 0)),
    "Neck": ("rfu", (-25, -15, -30), (20, 15, 30), (0, 0, 0)),
    "Head": ("rfu", (-25, -15, -35), (20, 15, 35), (0, 0, 0)),
    "RightShoulder": ("ufr", (-15, -20, -5), (15, 8, 5), (0, 0, 0)),
    "RightArm": ("rfu", (-50, -80, -30), (110, 95, 80), (0, 75, 0)),
    "RightForeArm": ("ufr", (0, -5, -60), (140, 5, 60), (15, 0, 0)),
    "RightHand": ("fur", (-50, -20, -10), (50, 25, 10), (0, 0, 0)),
    "RightUpLeg": ("rfu", (-25, -40, -30), (100, 15, 30), (0, 0, 0)),
    "RightLeg": ("rfu", (-135, -3, -10), (0, 3, 10), (-5, 0, 0)),
    "RightFoot": ("rfu", (-35, -15, -10), (20, 15, 10), (0, 0, 0)),
}


@dataclasses.dataclass(frozen=True, eq=False)
class JointLimits:
    """Per joint of TOTALCAPTURE_21 (J = 21): the three rotation axes and their ranges.

    Attributes:
      axes_Jx3x3: float64, ``axes_Jx3x3[j, i]`` the unit axis (local frame) of angle i of joint j.
      lower_Jx3, upper_Jx3, neutral_Jx3: float64 radians.
    """

    axes_Jx3x3: np.ndarray
    lower_Jx3: np.ndarray
    upper_Jx3: np.ndarray
    neutral_Jx3: np.ndarray


def _joint_limits() -> JointLimits:
    names = TOTALCAPTURE_21.names
    axes = np.zeros((len(names), 3, 3))
    lower, upper, neutral = (np.zeros((len(names), 3)) for _ in range(3))
    for j, name in enumerate(names):
        left = name.startswith("Left")
        order, lo, hi, mid = _LIMITS_RIGHT[name.replace("Left", "Right", 1)]
        # Mirroring through the sagittal plane keeps rotations about r and flips those about f, u.
        signs = np.array([1.0 if (a == "r" or not left) else -1.0 for a in order])
        axes[j] = np.stack([_AXES[a] for a in order]) * signs[:, None]
        lower[j], upper[j], neutral[j] = np.deg2rad(lo), np.deg2rad(hi), np.deg2rad(mid)
    return JointLimits(axes, lower, upper, neutral)


JOINT_LIMITS = _joint_limits()
"""The anatomical axes and ranges of motion every synthetic motion keeps to."""


@dataclasses.dataclass(frozen=True)
class Family:
    """How much of each layer a motion family mixes in.

    Attributes:
      speed_mps: (low, high) of the smooth walking speed; the gait amplitude follows it.
      standing: if True the performer stays on one spot and turns (ROM), no locomotion.
      turn_rate: peak random turn rate, rad/s.
      expression: fraction of each half-range the angles wander around neutral.
      expression_hz: (low, high) frequency band of that wandering.
      gestures_per_s: mean rate of arm/head gestures.
    """

    speed_mps: tuple[float, float]
    standing: bool
    turn_rate: float
    expression: float
    expression_hz: tuple[float, float]
    gestures_per_s: float


FAMILIES: dict[str, Family] = {
    "rom": Family((0.0, 0.0), True, 0.0, 0.04, (0.1, 0.3), 0.0),
    "walking": Family((0.6, 1.5), False, 0.9, 0.08, (0.1, 0.5), 0.0),
    "acting": Family((0.0, 0.8), False, 1.0, 0.3, (0.1, 0.7), 0.6),
    "freestyle": Family((0.0, 1.5), False, 2.0, 0.6, (0.2, 1.0), 0.0),
}

# ROM takes: which (joint, axis) pairs each take sweeps through their range, in order. Legs go
# one side at a time so that the other foot carries the body.
_ARM_JOINTS = ("Shoulder", "Arm", "ForeArm", "Hand")
_ROM_TAKES: dict[int, tuple[tuple[tuple[str, ...], int], ...]] = {
    1: tuple(((f"Right{j}", f"Left{j}"), a) for j in _ARM_JOINTS for a in range(3)),
    2: tuple(
        ((f"{side}{j}",), a)
        for side in ("Right", "Left")
        for j in ("UpLeg", "Leg", "Foot")
        for a in range(3)
    ),
    3: tuple(
        (joints, a)
        for joints in (("Hips",), ("Spine", "Spine1", "Spine2", "Spine3"), ("Neck",), ("Head",))
        for a in range(3)
    ),
}

CAPTURE_HALF_EXTENT_M = 2.0
"""The capture area is the square |x|, |z| <= this (metres); roots are steered to stay well
inside it (``_STEER_RADIUS_M``), so that limbs stay in it too."""
_STEER_RADIUS_M = 1.1
_STEER_LOOKAHEAD_S = 1.2
_STEER_GAIN = 2.0  # rad/s
_SOFT_MARGIN_RAD = np.deg2rad(5.0)
_FLOOR_SMOOTHING_S = 0.05  # the floor contact (lowest foot point) is smoothed over this time


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """One take's joint-angle trajectory.

    Attributes:
      sequence: e.g. 'walking2'.
      fps: frames per second.
      angles_TxJx3: float64 radians, within ``JOINT_LIMITS``; row ``Hips`` is the pelvis relative
        to the heading.
      heading_T: float64 radians about world +y; 0 faces world +z.
      root_xz_Tx2: float64 metres, the root's path on the floor (world x, z).
    """

    sequence: str
    fps: float
    angles_TxJx3: np.ndarray
    heading_T: np.ndarray
    root_xz_Tx2: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.heading_T)


@dataclasses.dataclass(frozen=True, eq=False)
class Pose:
    """Forward kinematics of a motion on a subject, feet on the floor.

    Attributes:
      R_global_TxJx3x3: float32 joint global rotations (the Vicon orientations).
      positions_TxJx3: float32 metres, joint positions (the Vicon positions).
    """

    R_global_TxJx3x3: np.ndarray
    positions_TxJx3: np.ndarray


def parse_sequence(sequence: str) -> tuple[str, int]:
    """'walking2' → ('walking', 2); ValueError for names outside ``SEQUENCES``."""
    m = re.fullmatch(r"([a-z]+)([1-3])", sequence.lower())
    if m is None or m.group(1) not in FAMILIES:
        raise ValueError(f"sequence: expected one of {SEQUENCES}, got {sequence!r}")
    return m.group(1), int(m.group(2))


def smooth_signals(
    rng: np.random.Generator, num_frames: int, fps: float, band_hz: tuple[float, float], n: int
) -> np.ndarray:
    """``(T, n)`` independent smooth signals in [-1, 1]: each a sum of 4 sinusoids with random
    frequencies in ``band_hz``, phases and weights (weights sum to 1, so |signal| <= 1)."""
    t = np.arange(num_frames)[:, None, None] / fps
    freq = rng.uniform(*band_hz, size=(n, 4))
    phase = rng.uniform(0.0, 2 * np.pi, size=(n, 4))
    weight = rng.uniform(0.5, 1.0, size=(n, 4))
    weight /= weight.sum(axis=-1, keepdims=True)
    return np.sum(weight * np.sin(2 * np.pi * freq * t + phase), axis=-1)


def bump(x: np.ndarray) -> np.ndarray:
    """C²-smooth bump: sin⁴(πx) on [0, 1], 0 outside; peak 1 at x = 0.5."""
    inside = (x > 0) & (x < 1)
    return np.where(inside, np.sin(np.pi * np.clip(x, 0, 1)) ** 4, 0.0)


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def soft_clip(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Smooth saturation into [lower, upper]: the identity well inside, bending into the limits
    within a margin of min(5°, range/10); infinitely differentiable."""
    m = np.minimum(_SOFT_MARGIN_RAD, (upper - lower) / 10.0)
    y = lower + m * _softplus((x - lower) / m)
    return upper - m * _softplus((upper - y) / m)


def _gait(phase: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Gait-cycle angle offsets ``(T, J, 3)`` radians for phase (T,) and amplitude (T,) ~ speed."""
    J = TOTALCAPTURE_21.index
    out = np.zeros((len(phase), TOTALCAPTURE_21.num_joints, 3))
    a, deg = amplitude, np.deg2rad
    for side, p in (("Right", phase), ("Left", phase + np.pi)):
        out[:, J(f"{side}UpLeg"), 0] = a * (deg(25) * np.sin(p) + deg(5))
        # The knee flexes in the swing, just before the hip's forward peak (a smooth single peak).
        swing = ((1 + np.cos(p - (np.pi / 2 - 0.6))) / 2) ** 3
        out[:, J(f"{side}Leg"), 0] = -a * deg(55) * swing
        out[:, J(f"{side}Foot"), 0] = a * deg(10) * np.sin(p - 0.5)
        # Arms swing against the leg of their side.
        out[:, J(f"{side}Arm"), 0] = -a * deg(20) * np.sin(p)
        out[:, J(f"{side}ForeArm"), 0] = a * deg(10) * (1 - np.sin(p))
    out[:, J("Hips"), 2] = a * deg(6) * np.sin(phase)
    out[:, J("Hips"), 1] = a * deg(3) * np.sin(2 * phase)
    out[:, J("Spine1"), 2] = -a * deg(5) * np.sin(phase)
    return out


_ROM_PEAK_SPEED = np.deg2rad(200.0)  # rad/s at the fastest point of a sweep
_ROM_TURN_RATE = np.deg2rad(30.0)  # rad/s, the performer turns slowly on the spot
_BUMP_PEAK_SLOPE = 4.08  # max |d/dx sin⁴(πx)|, at sin²(πx) = 3/4


def _rom_layer(take: int, num_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Offsets ``(T, J, 3)`` that take each (joints, axis) of the ROM take towards its upper,
    then its lower limit, at a human pace (peak ``_ROM_PEAK_SPEED``), about two sweeps under way
    at a time (never two on the same axis), starting at a random entry of the take's list and
    cycling through it; a take too short for the whole list sweeps the part that fits."""
    entries = _ROM_TAKES[take]
    first = rng.integers(len(entries))
    entries = entries[first:] + entries[:first]
    out = np.zeros((num_frames, TOTALCAPTURE_21.num_joints, 3))
    t = np.arange(num_frames) / fps
    start, step = 0.0, 0.0
    free_at: dict[tuple, float] = {}
    while start < t[-1]:
        for joints, axis in entries:
            for limits in (JOINT_LIMITS.upper_Jx3, JOINT_LIMITS.lower_Jx3):
                idx = list(TOTALCAPTURE_21.indices(joints))
                target = 0.95 * (limits[idx, axis] - JOINT_LIMITS.neutral_Jx3[idx, axis])
                length = max(np.abs(target).max() * _BUMP_PEAK_SLOPE / _ROM_PEAK_SPEED, 0.5)
                start = max(start + step, free_at.get((joints, axis), 0.0))
                out[:, idx, axis] += target[None, :] * bump((t - start) / length)[:, None]
                free_at[(joints, axis)] = start + length
                step = length / 2
    return out


def _gesture_layer(rng: np.random.Generator, num_frames: int, fps: float, rate: float):
    """Acting gestures: arm raises/reaches and head turns as bumps of 1–2.5 s, ``(T, J, 3)``."""
    out = np.zeros((num_frames, TOTALCAPTURE_21.num_joints, 3))
    J = TOTALCAPTURE_21.index
    t = np.arange(num_frames) / fps
    n = rng.poisson(rate * num_frames / fps)
    for _ in range(n):
        start = rng.uniform(-1.0, num_frames / fps)
        length = rng.uniform(1.0, 2.5)
        b = bump((t - start) / length)
        kind = rng.integers(3)
        side = ("Right", "Left")[rng.integers(2)]
        if kind == 0:  # raise the arm sideways / overhead
            out[:, J(f"{side}Arm"), 1] += np.deg2rad(rng.uniform(-140, -60)) * b
        elif kind == 1:  # reach forward, bending the elbow
            out[:, J(f"{side}Arm"), 0] += np.deg2rad(rng.uniform(50, 100)) * b
            out[:, J(f"{side}ForeArm"), 0] += np.deg2rad(rng.uniform(20, 90)) * b
        else:  # look around
            out[:, J("Neck"), 2] += np.deg2rad(rng.uniform(-25, 25)) * b
            out[:, J("Head"), 2] += np.deg2rad(rng.uniform(-25, 25)) * b
    return out


def _path(rng: np.random.Generator, family: Family, num_frames: int, fps: float):
    """Speed (T,), heading (T,), root x, z (T, 2) and gait phase (T,) of a walk that wanders with
    a smooth random speed and turn rate, steered back towards the centre whenever the point it
    is heading for (``_STEER_LOOKAHEAD_S`` ahead) lies beyond ``_STEER_RADIUS_M``."""
    s = smooth_signals(rng, num_frames, fps, (0.05, 0.35), 2)
    lo, hi = family.speed_mps
    speed = lo + (hi - lo) * ((1 + s[:, 0]) / 2) ** 2 if hi > 0 else np.zeros(num_frames)
    turn = family.turn_rate * s[:, 1]
    heading = np.empty(num_frames)
    xz = np.empty((num_frames, 2))
    heading[0] = rng.uniform(-np.pi, np.pi)
    xz[0] = rng.uniform(-0.8, 0.8, size=2)
    dt = 1.0 / fps
    for i in range(1, num_frames):
        p, h = xz[i - 1], heading[i - 1]
        ahead = p + _STEER_LOOKAHEAD_S * max(speed[i - 1], 0.3) * np.array([np.sin(h), np.cos(h)])
        # Turn towards the centre; sin + (1 - cos) keeps turning even when the centre is straight
        # behind, and the whole law is smooth in position and heading.
        diff = np.arctan2(-ahead[0], -ahead[1]) - h
        outside = np.clip((np.hypot(*ahead) - _STEER_RADIUS_M) / 0.5, 0.0, 1.0)
        steer = outside**2 * (3 - 2 * outside) * (np.sin(diff) + 0.5 * (1 - np.cos(diff)))
        heading[i] = h + dt * (turn[i - 1] + _STEER_GAIN * steer)
        xz[i] = p + dt * speed[i - 1] * np.array([np.sin(heading[i]), np.cos(heading[i])])
    stride_hz = 0.45 + 0.33 * speed
    phase = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.cumsum(stride_hz) * dt
    return speed, heading, xz, phase


def make_motion(sequence: str, num_frames: int, fps: float, rng: np.random.Generator) -> Motion:
    """The joint-angle trajectory of one take of ``sequence`` (e.g. 'acting3'), from ``rng``."""
    family_name, take = parse_sequence(sequence)
    if num_frames < 2:
        raise ValueError(f"num_frames: expected at least 2, got {num_frames}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    family = FAMILIES[family_name]
    J = TOTALCAPTURE_21.num_joints
    half = (JOINT_LIMITS.upper_Jx3 - JOINT_LIMITS.lower_Jx3) / 2
    wander = smooth_signals(rng, num_frames, fps, family.expression_hz, J * 3).reshape(-1, J, 3)
    offsets = family.expression * half * wander
    if family.standing:
        turn = _ROM_TURN_RATE * rng.choice([-1.0, 1.0])
        heading = rng.uniform(-np.pi, np.pi) + turn * np.arange(num_frames) / fps
        xz = np.tile(rng.uniform(-0.8, 0.8, size=2), (num_frames, 1))
        offsets = offsets + _rom_layer(take, num_frames, fps, rng)
    else:
        speed, heading, xz, phase = _path(rng, family, num_frames, fps)
        offsets = offsets + _gait(phase, speed / 1.4)
        offsets = offsets + _gesture_layer(rng, num_frames, fps, family.gestures_per_s)
    angles = soft_clip(
        JOINT_LIMITS.neutral_Jx3 + offsets, JOINT_LIMITS.lower_Jx3, JOINT_LIMITS.upper_Jx3
    )
    return Motion(sequence.lower(), float(fps), angles, heading, xz)


@jax.jit
def _local_rotations(angles_TxJx3: jax.Array, heading_T: jax.Array, axes_Jx3x3: jax.Array):
    R = [
        rotations.axis_angle_to_matrix(axes_Jx3x3[:, i] * angles_TxJx3[..., i, None])
        for i in range(3)
    ]
    R_local = R[0] @ R[1] @ R[2]
    rest = jnp.asarray(REST_ROOT_ROTATION, R_local.dtype)
    root = rotations.vertical_rotation(heading_T) @ rest @ R_local[:, 0]
    return R_local.at[:, 0].set(root)


_forward_kinematics = jax.jit(forward_kinematics_frames, static_argnames="parents")


def local_rotations(motion: Motion) -> np.ndarray:
    """``(T, J, 3, 3)`` float32 local rotations; the root's is its global rotation
    (heading about +y, then the upright rest rotation, then the pelvis angles)."""
    return np.asarray(
        _local_rotations(
            jnp.asarray(motion.angles_TxJx3, jnp.float32),
            jnp.asarray(motion.heading_T, jnp.float32),
            jnp.asarray(JOINT_LIMITS.axes_Jx3x3, jnp.float32),
        )
    )


def capsule_endpoints(
    R_global_TxJx3x3: np.ndarray, positions_TxJx3: np.ndarray, body: Body
) -> tuple[np.ndarray, np.ndarray]:
    """World end points ``(T, K, 3)`` metres of the body's capsules in a posed skeleton."""
    p = check_shape("positions_TxJx3", positions_TxJx3, (None, None, 3))
    R = check_shape("R_global_TxJx3x3", R_global_TxJx3x3, p.shape[:2] + (3, 3))
    a = p[:, body.joint_a_K] + np.einsum("tkij,kj->tki", R[:, body.joint_a_K], body.offset_a_Kx3)
    b = p[:, body.joint_b_K] + np.einsum("tkij,kj->tki", R[:, body.joint_b_K], body.offset_b_Kx3)
    return a.astype(np.float32), b.astype(np.float32)


def gaussian_smooth(x_T: np.ndarray, sigma_frames: float) -> np.ndarray:
    """``x_T`` (T,) convolved with a unit-sum Gaussian of ``sigma_frames``, ends mirrored."""
    radius = int(np.ceil(4 * sigma_frames))
    if radius == 0:
        return np.asarray(x_T, np.float64)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    padded = np.pad(
        np.asarray(x_T, np.float64), radius, mode="reflect" if len(x_T) > radius else "edge"
    )
    return np.convolve(padded, k / k.sum(), mode="valid")


def pose_on_floor(motion: Motion, skeleton: Skeleton, body: Body) -> Pose:
    """Forward kinematics of ``motion`` on ``skeleton``, the root lifted so that the lowest foot
    capsule surface rests on the floor y = 0. The lowest point switches between feet with a kink,
    so the lift is smoothed over ``_FLOOR_SMOOTHING_S`` (feet hover or sink by about a centimetre
    around the switch) to keep the root's acceleration, which the IMUs measure, bounded."""
    if skeleton.names != TOTALCAPTURE_21.names:
        raise ValueError(f"skeleton: expected the TotalCapture 21 joints, got {skeleton.names}")
    R_local = local_rotations(motion)
    T = motion.num_frames
    root = np.zeros((T, 3), np.float32)
    root[:, 0], root[:, 2] = motion.root_xz_Tx2[:, 0], motion.root_xz_Tx2[:, 1]
    offsets = np.asarray(skeleton.offsets, np.float32)
    R_global, positions = _forward_kinematics(R_local, root, offsets, skeleton.parents)
    R_global, positions = np.asarray(R_global), np.asarray(positions, np.float64)
    a, b = capsule_endpoints(R_global, positions, body)
    feet = np.array(FOOT_CAPSULES)
    r = body.radius_K[feet]
    lowest = np.concatenate([a[:, feet, 1] - r, b[:, feet, 1] - r], axis=1)
    lift = -gaussian_smooth(lowest.min(axis=1), _FLOOR_SMOOTHING_S * motion.fps)
    positions[..., 1] += lift[:, None]
    return Pose(R_global.astype(np.float32), positions.astype(np.float32))
