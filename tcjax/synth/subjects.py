"""Synthetic subjects: per-subject bone lengths, limb girth and clothing, drawn from a seed.

A subject is the TotalCapture 21-joint tree (``tcjax.geometry.skeleton.TOTALCAPTURE_21``) with its
own rest offsets, plus a volumetric body of K capsules hung on the joints. Each capsule end is a
joint plus an offset in that joint's local frame (the rest frame of ``tcjax.geometry.skeleton``: +x
the subject's left, −z up, +y forward), so the body follows any pose from forward kinematics.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tcjax.geometry.skeleton import TOTALCAPTURE_21, Skeleton
from tcjax.synth import seeding

# Local-frame directions at rest (tcjax.geometry.skeleton): +x left, −z up, +y forward.
LEFT = np.array([1.0, 0.0, 0.0])
UP = np.array([0.0, 0.0, -1.0])
FORWARD = np.array([0.0, 1.0, 0.0])
RIGHT, DOWN = -LEFT, -UP

MATERIALS: tuple[str, ...] = ("skin", "shirt", "trousers", "shoes", "hair")
"""Material names; ``Subject.albedo_Mx3_bgr`` has one row per entry, in this order."""

_ZERO = (0.0, 0.0, 0.0)


def _v(*terms: tuple[float, np.ndarray]) -> tuple[float, float, float]:
    """Sum of ``scale * direction`` terms as a plain tuple (metres, at the template's size)."""
    total = sum((s * d for s, d in terms), np.zeros(3))
    return tuple(float(x) for x in total)


# name, (joint, local offset) of end a, (joint, local offset) of end b, radius (m), material.
# Offsets and radii are for the template adult (1.75 m); subjects scale them.
_CAPSULES: tuple[tuple[str, tuple[str, tuple], tuple[str, tuple], float, str], ...] = (
    ("pelvis", ("RightUpLeg", _ZERO), ("LeftUpLeg", _ZERO), 0.100, "trousers"),
    ("abdomen", ("Hips", _v((0.03, UP))), ("Spine2", _ZERO), 0.120, "shirt"),
    ("chest", ("Spine2", _ZERO), ("Spine3", _ZERO), 0.125, "shirt"),
    (
        "shoulders",
        ("Spine3", _v((0.08, RIGHT), (0.03, DOWN))),
        ("Spine3", _v((0.08, LEFT), (0.03, DOWN))),
        0.100,
        "shirt",
    ),
    ("r_clavicle", ("RightShoulder", _ZERO), ("RightArm", _ZERO), 0.055, "shirt"),
    ("l_clavicle", ("LeftShoulder", _ZERO), ("LeftArm", _ZERO), 0.055, "shirt"),
    ("neck", ("Neck", _ZERO), ("Head", _ZERO), 0.050, "skin"),
    ("head", ("Head", _v((0.07, UP))), ("Head", _v((0.09, UP), (0.02, FORWARD))), 0.100, "hair"),
    ("r_upper_arm", ("RightArm", _ZERO), ("RightForeArm", _ZERO), 0.048, "shirt"),
    ("l_upper_arm", ("LeftArm", _ZERO), ("LeftForeArm", _ZERO), 0.048, "shirt"),
    ("r_forearm", ("RightForeArm", _ZERO), ("RightHand", _ZERO), 0.038, "skin"),
    ("l_forearm", ("LeftForeArm", _ZERO), ("LeftHand", _ZERO), 0.038, "skin"),
    ("r_hand", ("RightHand", _v((0.02, RIGHT))), ("RightHand", _v((0.12, RIGHT))), 0.035, "skin"),
    ("l_hand", ("LeftHand", _v((0.02, LEFT))), ("LeftHand", _v((0.12, LEFT))), 0.035, "skin"),
    ("r_thigh", ("RightUpLeg", _ZERO), ("RightLeg", _ZERO), 0.070, "trousers"),
    ("l_thigh", ("LeftUpLeg", _ZERO), ("LeftLeg", _ZERO), 0.070, "trousers"),
    ("r_shin", ("RightLeg", _ZERO), ("RightFoot", _ZERO), 0.050, "trousers"),
    ("l_shin", ("LeftLeg", _ZERO), ("LeftFoot", _ZERO), 0.050, "trousers"),
    (
        "r_foot",
        ("RightFoot", _v((0.03, -FORWARD), (0.035, DOWN))),
        ("RightFoot", _v((0.14, FORWARD), (0.04, DOWN))),
        0.040,
        "shoes",
    ),
    (
        "l_foot",
        ("LeftFoot", _v((0.03, -FORWARD), (0.035, DOWN))),
        ("LeftFoot", _v((0.14, FORWARD), (0.04, DOWN))),
        0.040,
        "shoes",
    ),
)

CAPSULE_NAMES: tuple[str, ...] = tuple(c[0] for c in _CAPSULES)
"""The K = 20 body capsules, in the order of every ``Body`` array."""

FOOT_CAPSULES: tuple[int, ...] = (CAPSULE_NAMES.index("r_foot"), CAPSULE_NAMES.index("l_foot"))
"""Indices of the capsules that touch the floor when standing."""

# Which template offsets each proportion factor scales (joint names whose offset from the parent).
_SEGMENTS: dict[str, tuple[str, ...]] = {
    "torso": ("Spine", "Spine1", "Spine2", "Spine3", "Neck"),
    "head": ("Head",),
    "shoulder": ("RightShoulder", "RightArm", "LeftShoulder", "LeftArm"),
    "upper_arm": ("RightForeArm", "LeftForeArm"),
    "forearm": ("RightHand", "LeftHand"),
    "hip": ("RightUpLeg", "LeftUpLeg"),
    "thigh": ("RightLeg", "LeftLeg"),
    "shin": ("RightFoot", "LeftFoot"),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Body:
    """A body of K capsules hung on a skeleton's joints (numpy; see ``capsule_endpoints``).

    Attributes:
      joint_a_K, joint_b_K: int joint index of each capsule end.
      offset_a_Kx3, offset_b_Kx3: float64 metres, the end's offset in that joint's local frame.
      radius_K: float64 metres.
      material_K: int index into ``MATERIALS``.
    """

    joint_a_K: np.ndarray
    joint_b_K: np.ndarray
    offset_a_Kx3: np.ndarray
    offset_b_Kx3: np.ndarray
    radius_K: np.ndarray
    material_K: np.ndarray

    @property
    def num_capsules(self) -> int:
        return len(self.radius_K)


@dataclasses.dataclass(frozen=True, eq=False)
class Subject:
    """One synthetic performer.

    Attributes:
      number: 1-based subject number (the ``sN`` of the layout).
      skeleton: the 21-joint tree with this subject's rest offsets (metres).
      body: the capsules, sized for this subject.
      albedo_Mx3_bgr: float64 in [0, 255], the colour of each of ``MATERIALS`` (BGR, OpenCV order).
      stature_m: standing height, sole to the top of the head capsule, metres.
      scale, girth: the build factors it was made with (1, 1 is the template adult).
    """

    number: int
    skeleton: Skeleton
    body: Body
    albedo_Mx3_bgr: np.ndarray
    stature_m: float
    scale: float
    girth: float


def _hsv_to_bgr(h: float, s: float, v: float) -> np.ndarray:
    """One colour, h in [0, 1), s and v in [0, 1] → BGR float in [0, 255]."""
    rgb = np.clip(np.abs(((h * 6.0 + np.array([0.0, 4.0, 2.0])) % 6.0) - 3.0) - 1.0, 0.0, 1.0)
    return (v * (1.0 - s + s * rgb))[::-1] * 255.0


def _draw_albedo(rng: np.random.Generator) -> np.ndarray:
    """Colours of ``MATERIALS``: skin tones, saturated clothes (so mattes are not trivial nor
    hopeless), dark shoes and hair."""
    skin = _hsv_to_bgr(rng.uniform(0.03, 0.09), rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.95))
    shirt = _hsv_to_bgr(rng.uniform(0.0, 1.0), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.95))
    trousers = _hsv_to_bgr(rng.uniform(0.0, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.25, 0.7))
    shoes = _hsv_to_bgr(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.4), rng.uniform(0.1, 0.35))
    hair = _hsv_to_bgr(rng.uniform(0.02, 0.12), rng.uniform(0.3, 0.8), rng.uniform(0.08, 0.5))
    return np.stack([skin, shirt, trousers, shoes, hair])


def make_body(skeleton: Skeleton, scale: float, girth: float) -> Body:
    """The capsule body for a skeleton: template offsets times ``scale``, radii times
    ``scale * girth`` (girth 1 is the template's build)."""
    if scale <= 0 or girth <= 0:
        raise ValueError(f"scale, girth: expected positive factors, got {scale}, {girth}")
    idx = skeleton.index
    return Body(
        joint_a_K=np.array([idx(c[1][0]) for c in _CAPSULES]),
        joint_b_K=np.array([idx(c[2][0]) for c in _CAPSULES]),
        offset_a_Kx3=np.array([c[1][1] for c in _CAPSULES]) * scale,
        offset_b_Kx3=np.array([c[2][1] for c in _CAPSULES]) * scale,
        radius_K=np.array([c[3] for c in _CAPSULES]) * scale * girth,
        material_K=np.array([MATERIALS.index(c[4]) for c in _CAPSULES]),
    )


def standing_stature(skeleton: Skeleton, body: Body) -> float:
    """Height (m) from the lowest to the highest capsule surface in the upright rest pose."""
    # At rest every joint frame equals the Hips frame, so positions are sums of offsets.
    positions = np.zeros((skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            positions[j] = positions[p] + skeleton.offsets[j]
    up = np.concatenate(
        [
            (positions[body.joint_a_K] + body.offset_a_Kx3) @ UP,
            (positions[body.joint_b_K] + body.offset_b_Kx3) @ UP,
        ]
    )
    radius = np.concatenate([body.radius_K, body.radius_K])
    return float(np.max(up + radius) - np.min(up - radius))


SCALE_RANGE = (0.9, 1.1)
GIRTH_RANGE = (0.85, 1.3)
_STRATA = 5  # builds are spread over this many strata, so that any 5 subjects differ clearly


def _stratum_value(stratum: int, jitter: float, value_range: tuple[float, float]) -> float:
    """A value in stratum ``stratum`` of ``_STRATA`` equal parts of ``value_range``, placed
    ``jitter`` in [-1, 1] about the stratum's centre by at most 30 % of its width."""
    lo, hi = value_range
    width = (hi - lo) / _STRATA
    return lo + width * (stratum + 0.5 + 0.3 * jitter)


def make_subject(number: int, rng: np.random.Generator, scale: float, girth: float) -> Subject:
    """One subject of overall size ``scale`` (1 is the 1.75 m template) and limb ``girth`` (1 is
    the template's build), with the rest drawn from ``rng``: each segment group (torso, head,
    shoulders, upper arms, forearms, hip width, thighs, shins) a further ×[0.93, 1.07], and the
    clothing colours."""
    if number < 1:
        raise ValueError(f"number: expected a 1-based subject number, got {number}")
    factors = {name: rng.uniform(0.93, 1.07) for name in _SEGMENTS}
    per_joint = np.full(TOTALCAPTURE_21.num_joints, scale)
    for segment, joints in _SEGMENTS.items():
        for j in TOTALCAPTURE_21.indices(joints):
            per_joint[j] *= factors[segment]
    skeleton = TOTALCAPTURE_21.with_offsets(TOTALCAPTURE_21.offsets * per_joint[:, None])
    body = make_body(skeleton, scale, girth)
    return Subject(
        number=number,
        skeleton=skeleton,
        body=body,
        albedo_Mx3_bgr=_draw_albedo(rng),
        stature_m=standing_stature(skeleton, body),
        scale=float(scale),
        girth=float(girth),
    )


def make_subjects(num_subjects: int, seed: int) -> tuple[Subject, ...]:
    """Subjects 1..num_subjects; subject n depends only on (seed, n), not on how many are made.

    Sizes (``SCALE_RANGE``, about 1.6–1.95 m) and girths (``GIRTH_RANGE``) are stratified: a
    seeded permutation gives each of every 5 consecutive subjects its own fifth of each range,
    so seen and unseen subjects differ in build as well as in proportions.
    """
    if num_subjects < 1:
        raise ValueError(f"num_subjects: expected at least 1, got {num_subjects}")
    subjects = []
    for n in range(1, num_subjects + 1):
        block = (n - 1) // _STRATA  # each block of 5 subjects has its own permutations
        perms = seeding.stream(seed, seeding.SUBJECT, 0, block)
        scale_strata, girth_strata = perms.permutation(_STRATA), perms.permutation(_STRATA)
        rng = seeding.stream(seed, seeding.SUBJECT, n)
        k = (n - 1) % _STRATA
        scale = _stratum_value(scale_strata[k], rng.uniform(-1, 1), SCALE_RANGE)
        girth = _stratum_value(girth_strata[k], rng.uniform(-1, 1), GIRTH_RANGE)
        subjects.append(make_subject(n, rng, scale, girth))
    return tuple(subjects)
