"""tcjax.training.folds (validation takes, cross-fitting folds) and
tcjax.streams.imu.place_on_vision."""

from __future__ import annotations

import numpy as np
import pytest

from tcjax.data.input import FrameIndex
from tcjax.streams import imu
from tcjax.training import folds


def _index(takes: dict[tuple[int, str], int]) -> tuple[FrameIndex, np.ndarray]:
    """Rows of the given takes ((subject, sequence) → frames), shuffled as a split's rows are;
    and each row's take length."""
    rows = [(s, q, f, n) for (s, q), n in takes.items() for f in range(n)]
    rows = [rows[i] for i in np.random.default_rng(0).permutation(len(rows))]
    subject, sequence, frame, length = (np.array(c) for c in zip(*rows, strict=True))
    return FrameIndex(subject, sequence.astype(str), frame), length


TRAIN = {(s, q): 4 for s in (1, 2, 3) for q in ("acting1", "acting2", "rom1", "walking1")}


def test_named_takes_validate_whole_and_a_bare_sequence_names_it_for_every_subject():
    index, length = _index(TRAIN)
    labels = folds.take_labels(index)
    held = folds.validation_mask(index, length, "takes", ("s2/rom1", "acting2"))
    assert sorted(set(labels[held])) == ["s1/acting2", "s2/acting2", "s2/rom1", "s3/acting2"]
    # Whole takes: every frame of a chosen take, none of any other.
    for take in set(labels):
        assert held[labels == take].all() or not held[labels == take].any()
    assert held.sum() == 4 * 4


def test_the_tail_rule_holds_out_the_end_of_every_take():
    index, length = _index(TRAIN)
    held = folds.validation_mask(index, length, "tail", fraction=0.25)
    np.testing.assert_array_equal(held, index.frame == 3)


@pytest.mark.parametrize("rule, takes, message", [
    ("takes", ("s4/rom1",), r"'s4/rom1' is not a training take; the training split has \["),
    ("takes", ("running1",), "'running1' is not a training take"),
    ("takes", (), "expected a non-empty tuple"),
    ("takes", "s1/rom1", "expected a non-empty tuple"),
    ("takes", ("acting1", "acting2", "rom1", "walking1"), "leaves no training frames"),
    ("random", (), r"data.val_rule: expected one of \('takes', 'tail'\)"),
])
def test_a_validation_rule_that_cannot_work_is_refused(rule, takes, message):
    index, length = _index(TRAIN)
    with pytest.raises(ValueError, match=message):
        folds.validation_mask(index, length, rule, takes)


def test_folds_deal_training_takes_round_robin_and_leave_validation_out():
    index, length = _index(TRAIN)
    held = folds.validation_mask(index, length, "takes", ("acting2",))
    ids = folds.fold_ids(index, held, 3)
    labels = folds.take_labels(index)
    assert (ids[held] == folds.NOT_IN_A_FOLD).all()
    assert (ids[~held] >= 0).all()
    fold_of = {t: set(ids[labels == t]) for t in set(labels[~held])}
    assert all(len(f) == 1 for f in fold_of.values())  # one fold per take
    # In (subject, sequence) order: s1/acting1 0, s1/rom1 1, s1/walking1 2, s2/acting1 0, …
    order = sorted(fold_of, key=lambda t: (int(t[1:].split("/")[0]), t))
    assert [fold_of[t].pop() for t in order] == [0, 1, 2] * 3
    assert (folds.fold_ids(index, held, 0) == folds.NOT_IN_A_FOLD).all()


def test_subject_numbers_sort_as_numbers_when_dealing():
    index, length = _index({(10, "rom1"): 2, (2, "rom1"): 2, (1, "rom1"): 2})
    ids = folds.fold_ids(index, np.zeros(len(index), bool), 2)
    by_subject = {int(s): int(f) for s, f in zip(index.subject, ids, strict=True)}
    assert by_subject == {1: 0, 2: 1, 10: 0}


@pytest.mark.parametrize("k, message", [(1, "0 .no cross-fitting. or at least 2"),
                                        (-2, "at least 2"), (13, "only 12 training takes")])
def test_impossible_fold_counts_are_refused(k, message):
    index, length = _index(TRAIN)
    with pytest.raises(ValueError, match=message):
        folds.fold_ids(index, np.zeros(len(index), bool), k)


# ----------------------------------------------------------------------------- place_on_vision


def test_the_imu_pose_moves_to_the_least_squares_fit_of_the_vision_estimate():
    rng = np.random.default_rng(1)
    imu_NxJx3 = rng.normal(size=(5, 21, 3))
    shift_Nx3 = rng.normal(size=(5, 3))
    noise = rng.normal(scale=0.05, size=(5, 21, 3))
    noise -= noise.mean(axis=1, keepdims=True)  # zero-mean over joints: the fit is exact
    vision = imu_NxJx3 + shift_Nx3[:, None] + noise
    placed = imu.place_on_vision(imu_NxJx3, vision)
    assert placed.dtype == np.float32
    np.testing.assert_allclose(placed, imu_NxJx3 + shift_Nx3[:, None], atol=1e-5)
    # The fit minimises the squared distance: any other translation is farther.
    for delta in np.eye(3) * 0.01:
        assert (np.square(placed + delta - vision).sum() > np.square(placed - vision).sum())


def test_lost_imu_joints_do_not_move_the_fit_and_no_vision_gives_nan():
    imu_NxJx3 = np.zeros((2, 4, 3))
    vision = np.ones((2, 4, 3))
    imu_NxJx3[0, 3] = np.nan
    vision[0, 2] = 100.0  # a far joint does move a least-squares fit…
    vision[1, :] = np.nan  # …and no vision estimate leaves nothing to fit
    placed = imu.place_on_vision(imu_NxJx3, vision)
    np.testing.assert_allclose(placed[0, :3], np.full((3, 3), (1 + 1 + 100) / 3), rtol=1e-6)
    assert np.isnan(placed[0, 3]).all() and np.isnan(placed[1]).all()
    with pytest.raises(ValueError, match=r"expected two \(N, J, 3\) arrays"):
        imu.place_on_vision(imu_NxJx3, vision[:, :3])


def test_a_fold_run_makes_as_many_passes_as_the_full_run_under_same_epochs():
    # K folds: a fold run sees (K−1)/K of the takes, so (K−1)/K of the steps, rounded up.
    assert folds.fold_num_steps(1000, 2, "same_epochs") == 500
    assert folds.fold_num_steps(1000, 3, "same_epochs") == 667
    assert folds.fold_num_steps(1, 2, "same_epochs") == 1
    assert folds.fold_num_steps(1000, 2, "same_steps") == 1000
    with pytest.raises(ValueError, match="data.fold_steps: expected one of"):
        folds.fold_num_steps(1000, 2, "half")
    with pytest.raises(ValueError, match="num_folds: expected at least 2"):
        folds.fold_num_steps(1000, 0, "same_epochs")
