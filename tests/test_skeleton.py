"""tcjax.geometry.skeleton: validation, lookups, and the TotalCapture constants: their documented
layout and the geometry of the rest pose."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tcjax.geometry import skeleton as sk
from tcjax.geometry.skeleton import Skeleton
from tests.oracles.kinematics_numpy import rest_positions

DATASET_PAGE = Path(__file__).resolve().parents[1] / "docs" / "totalcapture.md"
"""The page that states TotalCapture's file layout: its joint table and its IMU site list."""


def chain() -> Skeleton:
    return Skeleton(("a", "b", "c", "d"), (-1, 0, 1, 1), np.arange(12.0).reshape(4, 3))


# --- the class -----------------------------------------------------------------------------------


def test_lookups():
    s = chain()
    assert s.num_joints == 4
    assert s.index("c") == 2
    assert s.indices(["d", "a"]) == (3, 0)
    assert s.children(1) == (2, 3)
    assert s.children(3) == ()
    np.testing.assert_allclose(s.bone_lengths(), np.linalg.norm(s.offsets, axis=1))


def test_unknown_name_lists_known_ones():
    with pytest.raises(ValueError, match="'zz'.*'a'"):
        chain().index("zz")
    with pytest.raises(ValueError, match="names"):
        chain().indices("abc")
    with pytest.raises(ValueError, match="j"):
        chain().children(4)


@pytest.mark.parametrize(
    "names, parents, offsets, arg",
    [
        (("a", "b"), (-1, 1), np.zeros((2, 3)), "parents"),  # own parent
        (("a", "b", "c"), (-1, 2, 0), np.zeros((3, 3)), "parents"),  # child before parent
        (("a", "b"), (0, -1), np.zeros((2, 3)), "parents"),  # root not first
        (("a", "b"), (-1, -1), np.zeros((2, 3)), "parents"),  # two roots
        (("a", "b"), (-1,), np.zeros((2, 3)), "parents"),
        (("a", "a"), (-1, 0), np.zeros((2, 3)), "names"),
        ((), (), np.zeros((0, 3)), "names"),
        (("a", "b"), (-1, 0), np.zeros((2, 2)), r"offsets.*\(2, 3\).*\(2, 2\)"),
        (("a", "b"), (-1, 0), np.full((2, 3), np.nan), "offsets"),
    ],
)
def test_validation_names_the_argument(names, parents, offsets, arg):
    with pytest.raises(ValueError, match=arg):
        Skeleton(names, parents, offsets)


def test_frozen_value_semantics_and_private_offsets():
    offsets = np.arange(12.0).reshape(4, 3)
    s = Skeleton(("a", "b", "c", "d"), (-1, 0, 1, 1), offsets)
    offsets[1, 0] = 99.0  # the caller's array is copied, so this does not reach s
    assert s == chain() and hash(s) == hash(chain())
    with pytest.raises(ValueError):
        s.offsets[0, 0] = 1.0
    with pytest.raises(AttributeError):
        s.names = ("x",)  # type: ignore[misc]
    moved = s.with_offsets(2 * s.offsets)
    assert moved != s and moved.names == s.names and moved.parents == s.parents
    np.testing.assert_allclose(moved.bone_lengths(), 2 * s.bone_lengths())
    with pytest.raises(ValueError, match="offsets"):
        s.with_offsets(np.zeros((3, 3)))


def test_a_non_totalcapture_tree_fits_the_class():
    # Human3.6M-style 17 joints: nothing in the class is TotalCapture-specific.
    parents = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)
    names = tuple(f"j{i}" for i in range(17))
    s = Skeleton(names, parents, np.ones((17, 3)))
    assert s.children(8) == (9, 11, 14)


# --- TotalCapture constants ----------------------------------------------------------------------


def test_the_joints_parents_and_imu_sites_are_the_documented_ones():
    # The committed dummy capture cannot check these: tcjax.synth wrote its files from these very
    # constants. docs/totalcapture.md states the real release's layout, written by hand: the joint
    # table ("| # | joint | parent |", twice per row) and the sentence listing the sites.
    page = DATASET_PAGE.read_text()
    section = page.partition("### The 21 joints, in file order, and their parents")[2]
    assert section, f"{DATASET_PAGE}: no section on the 21 joints"
    cells = re.findall(r"\| (\d+) \| (\w+) \| (\w+|— \(root\)) ", section.split("\n\n")[1])
    table = {int(k): (name, parent) for k, name, parent in cells}
    assert sorted(table) == list(range(21)), f"{DATASET_PAGE}: the joint table's rows"
    s = sk.TOTALCAPTURE_21
    assert [table[k][0] for k in range(21)] == list(s.names)
    assert [table[k][1] for k in range(21)] == ["— (root)"] + [s.names[p] for p in s.parents[1:]]
    listed = re.search(r"Sites, in the order of every IMU file: ([^(]+) \(", page)
    assert listed, f"{DATASET_PAGE}: no sentence listing the IMU sites"
    assert tuple(re.split(r",\s+", listed.group(1).strip())) == sk.IMU_SITES


def test_rest_offsets_lie_on_the_documented_local_axes():
    s = sk.TOTALCAPTURE_21
    for j, name in enumerate(s.names[1:], start=1):
        off = s.offsets[j]
        axis = int(np.argmax(np.abs(off)))
        assert np.count_nonzero(off) == 1, name
        if name.startswith(("Spine", "Neck", "Head")):
            assert axis == 2 and off[2] < 0, name
        elif name in ("LeftLeg", "LeftFoot", "RightLeg", "RightFoot"):
            assert axis == 2 and off[2] > 0, name
        else:  # shoulders, arm bones and the hip joints are lateral: +x left, −x right
            assert axis == 0 and np.sign(off[0]) == (1 if name.startswith("Left") else -1), name


def test_left_and_right_are_mirror_images():
    s = sk.TOTALCAPTURE_21
    mirror = np.array([-1.0, 1.0, 1.0])
    for j, name in enumerate(s.names):
        if name.startswith("Left"):
            right = s.index("Right" + name[4:])
            np.testing.assert_allclose(s.offsets[j], mirror * s.offsets[right])


def test_rest_root_rotation_stands_the_tpose_upright():
    R = sk.REST_ROOT_ROTATION
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R @ [0.0, 0.0, -1.0], [0.0, 1.0, 0.0])
    s = sk.TOTALCAPTURE_21
    p = rest_positions(s.offsets, s.parents, R)
    y = p[:, 1]
    head, hips = y[s.index("Head")], y[s.index("Hips")]
    feet = y[list(s.indices(["LeftFoot", "RightFoot"]))]
    assert head > y[s.index("Neck")] > y[s.index("Spine3")] > hips > feet.max()
    # Plausible adult: ankle to head joint ~1.5 m (head top and heel add ~0.25 m), arms level.
    assert 1.3 < head - feet.min() < 1.7
    hands = s.indices(["LeftHand", "RightHand"])
    assert p[hands[0], 0] > 0.5 and p[hands[1], 0] < -0.5
    np.testing.assert_allclose(p[list(hands), 1], y[s.index("Spine3")])
    span = p[hands[0], 0] - p[hands[1], 0]
    assert 1.2 < span < 1.7  # wrist to wrist; the arm span with hands is about the height


def test_imu_bones_run_from_a_joint_to_its_child():
    s = sk.TOTALCAPTURE_21
    assert set(sk.IMU_SITES) == set(sk.IMU_BONES)
    # Each bone runs from a joint to one of its children (or to the missing ToeBase).
    for site in sk.IMU_SITES:
        start, end = sk.IMU_BONES[site]
        if end is not None:
            assert s.parents[s.index(end)] == s.index(start), site
        if site.startswith(("L_", "R_")):
            assert start.startswith({"L": "Left", "R": "Right"}[site[0]]), site


def test_imu_joint_indices_rejects_unknown_and_repeated():
    with pytest.raises(ValueError, match="sites"):
        sk.imu_joint_indices(sk.TOTALCAPTURE_21, sites=("Head", "Tail"))
    twice = dict(sk.IMU_BONES, Sternum=("Neck", "Head"))
    with pytest.raises(ValueError, match="same joint"):
        sk.imu_joint_indices(sk.TOTALCAPTURE_21, bones=twice)
    with pytest.raises(ValueError, match="'Neck'"):
        sk.imu_joint_indices(chain())  # none of the joints exist in another tree


def test_eval_16_is_a_subset():
    idx = sk.TOTALCAPTURE_21.indices(sk.EVAL_16)
    assert len(set(idx)) == 16 and idx[0] == 0
