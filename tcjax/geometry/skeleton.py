"""Skeletons as data: joint names, parents in topological order and rest bone offsets.

``Skeleton`` is generic (any dataset's tree); the TotalCapture constants follow it below.

TotalCapture rest frame (our choice, used by every constant here). The Vicon ori files put each
bone's direction to its child on a local axis (±x arms, +z legs, −z spine/neck/head), but which
arm is +x is not documented. We choose, in every joint's local frame at rest:

- ``+x`` = the subject's LEFT: left shoulder, arm, forearm, hand offsets point along +x, right −x;
- ``−z`` = up: spine, neck and head offsets point along −z, leg offsets along +z (down);
- ``+y`` = forward (right-handed: y = z × x).

With identity local rotations every joint shares the Hips frame, so the skeleton is a T-pose;
``REST_ROOT_ROTATION`` (a +90° turn about world x) stands it upright in the +y-up Vicon world,
facing world +z with its left hand toward world +x. If real data shows the mirror choice, flip the
sign of x in the arm, shoulder and hip offsets here; nothing else depends on it.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping, Sequence

import numpy as np


def validate_parents(parents: Sequence[int], num_joints: int | None = None) -> tuple[int, ...]:
    """``parents`` as a tuple of ints, checked: one root (-1) at index 0, every parent before its
    child, and (if given) ``num_joints`` entries. ValueError naming ``parents`` otherwise."""
    parents = tuple(int(p) for p in parents)
    if num_joints is not None and len(parents) != num_joints:
        raise ValueError(f"parents: expected length {num_joints}, got {len(parents)}")
    if not parents or parents[0] != -1 or -1 in parents[1:]:
        raise ValueError(f"parents: expected exactly one root (-1) at index 0, got {parents}")
    bad = [j for j, p in enumerate(parents[1:], start=1) if not 0 <= p < j]
    if bad:
        raise ValueError(
            f"parents: expected each parent to precede its child (topological order); "
            f"joints {bad} break it, got {parents}"
        )
    return parents


@dataclasses.dataclass(frozen=True, eq=False)
class Skeleton:
    """A kinematic tree.

    Attributes:
      names: joint names, length J, unique.
      parents: parent index of each joint, length J; the root is -1 and comes first, and every
        parent precedes its children (topological order), as forward kinematics needs.
      offsets: (J, 3) float64 metres, read-only: the rest offset of joint j from its parent, in the
        parent's local frame. The root's row is unused by FK (its position is given) and usually 0.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        offsets = np.array(self.offsets, dtype=np.float64)  # a private copy, then frozen
        n = len(names)
        if n == 0:
            raise ValueError("names: expected at least one joint, got none")
        if len(set(names)) != n:
            dupes = sorted({x for x in names if names.count(x) > 1})
            raise ValueError(f"names: expected unique names, got duplicates {dupes}")
        parents = validate_parents(self.parents, n)
        if offsets.shape != (n, 3):
            raise ValueError(f"offsets: expected shape ({n}, 3), got {offsets.shape}")
        if not np.all(np.isfinite(offsets)):
            raise ValueError("offsets: expected finite values, got NaN or inf")
        offsets.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)

    # Value semantics (the generated ones would compare/hash the array by identity or fail), so a
    # Skeleton can be a static argument to jax.jit.
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        return (
            self.names == other.names
            and self.parents == other.parents
            and np.array_equal(self.offsets, other.offsets)
        )

    def __hash__(self) -> int:
        return hash((self.names, self.parents, self.offsets.tobytes()))

    @property
    def num_joints(self) -> int:
        """J, the number of joints."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; ValueError listing the known names otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"name: no joint {name!r}; joints are {list(self.names)}") from None

    def indices(self, names: Sequence[str]) -> tuple[int, ...]:
        """Indices of ``names``, in the order given (e.g. an evaluation subset)."""
        if isinstance(names, str):
            raise ValueError(f"names: expected a sequence of joint names, got the string {names!r}")
        return tuple(self.index(n) for n in names)

    def children(self, j: int) -> tuple[int, ...]:
        """Indices of the joints whose parent is ``j``, ascending."""
        if not 0 <= j < self.num_joints:
            raise ValueError(f"j: expected a joint index in [0, {self.num_joints}), got {j}")
        return tuple(c for c, p in enumerate(self.parents) if p == j)

    def with_offsets(self, offsets: np.ndarray) -> Skeleton:
        """The same tree with other rest offsets ``(J, 3)`` metres (e.g. one subject's)."""
        return Skeleton(self.names, self.parents, offsets)

    def bone_lengths(self) -> np.ndarray:
        """``(J,)`` metres: length of the bone from each joint's parent (the root: its offset)."""
        return np.linalg.norm(self.offsets, axis=-1)


# --- TotalCapture (Vicon, 21 joints; docs/totalcapture.md) ---------------------------------------

_TC_JOINTS: tuple[tuple[str, str | None, tuple[float, float, float]], ...] = (
    # name, parent, rest offset from the parent (metres, parent frame): an adult of about 1.75 m.
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.0, 0.0, -0.10)),
    ("Spine1", "Spine", (0.0, 0.0, -0.10)),
    ("Spine2", "Spine1", (0.0, 0.0, -0.12)),
    ("Spine3", "Spine2", (0.0, 0.0, -0.14)),
    ("Neck", "Spine3", (0.0, 0.0, -0.08)),
    ("Head", "Neck", (0.0, 0.0, -0.10)),
    ("RightShoulder", "Spine3", (-0.03, 0.0, 0.0)),
    ("RightArm", "RightShoulder", (-0.16, 0.0, 0.0)),
    ("RightForeArm", "RightArm", (-0.28, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-0.26, 0.0, 0.0)),
    ("LeftShoulder", "Spine3", (0.03, 0.0, 0.0)),
    ("LeftArm", "LeftShoulder", (0.16, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", (0.28, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (0.26, 0.0, 0.0)),
    ("RightUpLeg", "Hips", (-0.09, 0.0, 0.0)),
    ("RightLeg", "RightUpLeg", (0.0, 0.0, 0.43)),
    ("RightFoot", "RightLeg", (0.0, 0.0, 0.42)),
    ("LeftUpLeg", "Hips", (0.09, 0.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, 0.0, 0.43)),
    ("LeftFoot", "LeftLeg", (0.0, 0.0, 0.42)),
)


def _skeleton_from_table(table: Sequence[tuple[str, str | None, Sequence[float]]]) -> Skeleton:
    names = tuple(row[0] for row in table)
    parents = tuple(-1 if row[1] is None else names.index(row[1]) for row in table)
    return Skeleton(names, parents, np.array([row[2] for row in table]))


TOTALCAPTURE_21 = _skeleton_from_table(_TC_JOINTS)
"""The 21 Vicon joints in gt_skel_gbl_* file order, with generic adult rest offsets (metres)."""

REST_ROOT_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""(3, 3) global rotation of Hips that stands the rest skeleton upright in the +y-up world: local
−z (up the spine) → world +y, local +x (left) → world +x, local +y (forward) → world +z."""
REST_ROOT_ROTATION.setflags(write=False)

IMU_SITES: tuple[str, ...] = (
    "Head",
    "Sternum",
    "Pelvis",
    "L_UpArm",
    "R_UpArm",
    "L_LowArm",
    "R_LowArm",
    "L_UpLeg",
    "R_UpLeg",
    "L_LowLeg",
    "R_LowLeg",
    "L_Foot",
    "R_Foot",
)
"""The 13 Xsens sites in TotalCapture's file order."""

IMU_BONES: Mapping[str, tuple[str, str | None]] = types.MappingProxyType(
    {
        "Head": ("Neck", "Head"),
        "Sternum": ("Spine3", "Neck"),  # unsure in the sources
        "Pelvis": ("Hips", "Spine"),  # sources differ (Hips or Spine → Spine1); the root by default
        "L_UpArm": ("LeftArm", "LeftForeArm"),
        "R_UpArm": ("RightArm", "RightForeArm"),
        "L_LowArm": ("LeftForeArm", "LeftHand"),
        "R_LowArm": ("RightForeArm", "RightHand"),
        "L_UpLeg": ("LeftUpLeg", "LeftLeg"),
        "R_UpLeg": ("RightUpLeg", "RightLeg"),
        "L_LowLeg": ("LeftLeg", "LeftFoot"),
        "R_LowLeg": ("RightLeg", "RightFoot"),
        "L_Foot": ("LeftFoot", None),  # → ToeBase, which the 21-joint skeleton lacks
        "R_Foot": ("RightFoot", None),
    }
)
"""IMU site → (start, end) joint of the bone it is strapped to; it measures the start's rotation."""

EVAL_16: tuple[str, ...] = (
    "Hips",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "Spine",
    "Neck",
    "Head",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightArm",
    "RightForeArm",
    "RightHand",
)
"""The 16-joint evaluation subset of later work (Zhang et al. 2020), in Human3.6M-like order."""


def imu_joint_indices(
    skeleton: Skeleton,
    sites: Sequence[str] = IMU_SITES,
    bones: Mapping[str, tuple[str, str | None]] = IMU_BONES,
) -> tuple[int, ...]:
    """Index in ``skeleton`` of the joint whose global rotation each IMU site measures (the start
    joint of its bone), in ``sites`` order. ValueError if a site or joint is unknown or repeated."""
    unknown = [s for s in sites if s not in bones]
    if unknown:
        raise ValueError(f"sites: no bone for {unknown}; known sites are {list(bones)}")
    indices = skeleton.indices([bones[s][0] for s in sites])
    if len(set(indices)) != len(indices):
        pairs = dict(zip(sites, indices, strict=True))
        raise ValueError(f"bones: two sites measure the same joint, {pairs}")
    return indices
