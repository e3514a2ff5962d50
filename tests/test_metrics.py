"""The scorer: units (metres in, millimetres out), Procrustes alignment, grouping, subsets."""

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from tcjax.geometry import metrics


def _pose(rng, frames=4, joints=21):
    return rng.normal(scale=0.4, size=(frames, joints, 3))


def test_mpjpe_is_in_millimetres():
    true = np.zeros((2, 3, 3))
    pred = true.copy()
    pred[..., 0] += 0.01  # one centimetre along x on every joint
    assert metrics.mpjpe(pred, true) == pytest.approx(10.0)


def test_mpjpe_is_the_mean_euclidean_distance_over_joints_and_frames():
    # 3-4-5 and 5-12-13 triangles (millimetres), one joint exact: (5 + 10 + 13 + 0) / 4 = 7.
    true = np.full((2, 2, 3), 0.5)
    pred = true + 1e-3 * np.array([[[3.0, 4.0, 0.0], [0.0, 6.0, 8.0]],
                                   [[12.0, 0.0, 5.0], [0.0, 0.0, 0.0]]])  # fmt: skip
    assert metrics.mpjpe(pred, true) == pytest.approx(7.0)
    assert metrics.mpjpe(true, pred) == pytest.approx(7.0)


def test_root_relative_ignores_a_global_shift_but_mpjpe_does_not():
    rng = np.random.default_rng(1)
    true = _pose(rng)
    shifted = true + np.array([0.3, -0.1, 2.0])
    assert metrics.root_relative_mpjpe(shifted, true) == pytest.approx(0.0, abs=1e-9)
    assert metrics.mpjpe(shifted, true) > 1000


def test_pa_mpjpe_removes_a_similarity_transform():
    rng = np.random.default_rng(2)
    true = _pose(rng)
    rot = Rotation.random(random_state=3).as_matrix()
    moved = 1.3 * true @ rot.T + np.array([1.0, 0.5, -0.2])
    assert metrics.pa_mpjpe(moved, true) == pytest.approx(0.0, abs=1e-6)
    assert metrics.mpjpe(moved, true) > 100


def test_procrustes_align_is_scipys_orthogonal_procrustes_where_no_reflection_fits_better():
    rng = np.random.default_rng(6)
    true = _pose(rng, frames=3)
    rot = Rotation.random(3, random_state=7).as_matrix()
    pred = 0.8 * true @ rot + rng.normal(scale=0.05, size=true.shape) + 0.3
    aligned = metrics.procrustes_align(pred, true)
    for f in range(3):
        p, t = pred[f] - pred[f].mean(0), true[f] - true[f].mean(0)
        R, sum_singular = scipy.linalg.orthogonal_procrustes(p, t)  # min |p R − t|, R orthogonal
        assert np.linalg.det(R) > 0  # a proper rotation, so the two problems coincide
        expected = sum_singular / np.sum(p**2) * p @ R + true[f].mean(0)
        np.testing.assert_allclose(aligned[f], expected, atol=1e-12)


def test_pa_never_reflects():
    rng = np.random.default_rng(4)
    true = _pose(rng, frames=1)
    mirrored = true * np.array([-1.0, 1.0, 1.0])
    aligned = metrics.procrustes_align(mirrored, true)
    # A reflection would fit exactly; a proper rotation cannot, so some error must remain.
    assert metrics.mpjpe(aligned, true) > 1.0
    # The map applied is a positive-determinant similarity of the mirrored input.
    src = mirrored[0] - mirrored[0].mean(0)
    dst = aligned[0] - aligned[0].mean(0)
    linear = np.linalg.lstsq(src, dst, rcond=None)[0]
    assert np.linalg.det(linear) > 0


def test_pa_is_no_worse_than_root_relative():
    rng = np.random.default_rng(5)
    true = _pose(rng)
    pred = true + rng.normal(scale=0.05, size=true.shape)
    assert metrics.pa_mpjpe(pred, true) <= metrics.root_relative_mpjpe(pred, true) + 1e-9


def test_per_joint_and_per_group():
    true = np.zeros((4, 2, 3))
    pred = true.copy()
    pred[:, 1, 2] = 0.02
    pred[2:, 0, 0] = 0.04
    per_joint = metrics.per_joint_mpjpe(pred, true, ["a", "b"])
    assert per_joint == pytest.approx({"a": 20.0, "b": 20.0})
    groups = metrics.per_group_mpjpe(pred, true, ["x", "x", "y", "y"])
    assert groups == pytest.approx({"x": 10.0, "y": 30.0})


def test_subset_selects_joints_in_the_order_given():
    joints = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]],
                       [[3.0, 3.0, 3.0], [4.0, 4.0, 4.0], [5.0, 5.0, 5.0]]])  # fmt: skip
    np.testing.assert_array_equal(
        metrics.select_joints(joints, [2, 0]),
        [[[2.0, 2.0, 2.0], [0.0, 0.0, 0.0]], [[5.0, 5.0, 5.0], [3.0, 3.0, 3.0]]],
    )


@pytest.mark.parametrize("shape", [(3, 21, 2), (21,)])
def test_bad_shapes_name_the_argument(shape):
    with pytest.raises(ValueError, match="true"):
        metrics.mpjpe(np.zeros(shape), np.zeros(shape))
    with pytest.raises(ValueError, match="pred"):
        metrics.mpjpe(np.zeros((3, 21, 3)), np.zeros((3, 20, 3)))
