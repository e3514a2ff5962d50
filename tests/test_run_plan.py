"""tcjax.training.run_plan: which runs the stages take, what they wait for, which rows they use."""

from __future__ import annotations

import dataclasses

import jax
import ml_collections
import numpy as np
import pytest

from experiments import demo
from tcjax.data.input import FrameIndex
from tcjax.training import folds, stages
from tcjax.training.run_plan import Run, RunPlan, split_names

BY_NAME = {stage.name: stage for stage in stages.STAGES}
ALL = stages.parse_stages(stages.SELECTORS)

# Ten training rows: 0–3 validate; rows 4–9 train, in folds 0, 1, 0, 1, 0, 1.
HELD_OUT = np.array([True] * 4 + [False] * 6)
FOLD_ID = np.array([folds.NOT_IN_A_FOLD] * 4 + [0, 1, 0, 1, 0, 1])


def plan(num_folds=2, imu_on_vision=True, with_imu=True, eval_splits=("test",)):
    return RunPlan(
        stages=tuple(s for s in stages.STAGES if with_imu or not stages.needs_imu(s)),
        train_split="train", eval_splits=eval_splits, held_out=HELD_OUT,
        fold_id=FOLD_ID if num_folds else np.full(10, folds.NOT_IN_A_FOLD),
        num_folds=num_folds, imu_on_vision=imu_on_vision)


def names(runs):
    return [run.name for run in runs]


def test_the_stages_read_later_are_cross_fitted_and_train_their_folds_first():
    p = plan()
    assert names(p.runs_of(ALL)) == [
        "pvh/fold0", "pvh/fold1", "pvh",
        "lstm_pvh/fold0", "lstm_pvh/fold1", "lstm_pvh",
        "lstm_imu/fold0", "lstm_imu/fold1", "lstm_imu",
        "fusion",
        "cpm/fold0", "cpm/fold1", "cpm",
        "lstm_tricpm/fold0", "lstm_tricpm/fold1", "lstm_tricpm",
        "fusion_tricpm"]
    assert not p.read_later(BY_NAME["fusion"]) and not p.cross_fitted(BY_NAME["fusion"])
    # No folds: every stage trains once, and what is read later still is.
    none = plan(num_folds=0)
    assert names(none.runs_of(ALL)) == [s.name for s in ALL]
    assert none.read_later(BY_NAME["pvh"]) and not none.cross_fitted(BY_NAME["pvh"])


def test_without_imus_the_convnet_is_read_by_its_lstm_alone():
    p = plan(with_imu=False, imu_on_vision=False)
    assert BY_NAME["lstm_imu"] not in p.stages
    assert p.cross_fitted(BY_NAME["pvh"])  # lstm_pvh reads it
    assert not p.read_later(BY_NAME["lstm_pvh"])  # the fusion layer, its reader, needs IMUs


def test_the_imu_stream_placed_on_vision_waits_for_the_convnet():
    on_vision = plan(imu_on_vision=True).prerequisites(ALL)
    assert on_vision == {
        "pvh": set(), "lstm_pvh": {"pvh"}, "lstm_imu": {"pvh"},
        "fusion": {"lstm_pvh", "lstm_imu"}, "cpm": set(), "lstm_tricpm": {"cpm"},
        "fusion_tricpm": {"lstm_tricpm", "lstm_imu"}}
    assert plan(imu_on_vision=False).prerequisites(ALL)["lstm_imu"] == set()
    assert plan(imu_on_vision=True).reads(BY_NAME["lstm_imu"]) == {stages.Stream.IMU,
                                                                    stages.Stream.PVH}


def test_a_stream_whose_writer_is_not_selected_is_read_from_the_workdir():
    tricpm = stages.parse_stages(("tricpm",))
    assert plan().prerequisites(tricpm) == {"cpm": set(), "lstm_tricpm": {"cpm"},
                                            "fusion_tricpm": {"lstm_tricpm"}}


def test_no_run_predicts_a_row_it_trains_on_and_the_folds_cover_the_training_rows():
    p = plan()
    pvh = BY_NAME["pvh"]
    np.testing.assert_array_equal(p.train_rows, np.arange(4, 10))
    np.testing.assert_array_equal(p.val_rows, np.arange(4))
    covered = []
    for run in p.runs(pvh)[:-1]:
        (predicted,) = p.estimate_rows(run).values()
        assert set(p.estimate_rows(run)) == {"train"}
        assert not set(predicted) & set(p.trained_rows(run)), run.name
        assert not set(predicted) & set(p.val_rows)
        covered += list(predicted)
    assert sorted(covered) == list(p.train_rows)
    full = Run(pvh)
    np.testing.assert_array_equal(p.trained_rows(full), p.train_rows)
    rows = p.estimate_rows(full)
    assert list(rows) == ["test", "train"] and rows["test"] is None
    np.testing.assert_array_equal(rows["train"], p.val_rows)  # the folds predict the rest


def test_a_stream_read_later_without_folds_is_predicted_on_all_training_rows():
    rows = plan(num_folds=0).estimate_rows(Run(BY_NAME["pvh"]))
    assert rows == {"test": None, "train": None}
    # Nothing reads the fusion layer's stream: it is made on the evaluation splits alone.
    assert plan().estimate_rows(Run(BY_NAME["fusion"])) == {"test": None}
    # An evaluation split that is the training split is predicted whole.
    both = plan(eval_splits=("test", "train")).estimate_rows(Run(BY_NAME["pvh"]))
    assert both == {"test": None, "train": None}


def test_a_fold_run_trains_for_its_share_of_the_steps_by_fold_steps():
    train = ml_collections.ConfigDict({"num_steps": 1000, "batch_size": 8})
    p = plan()
    fold = Run(BY_NAME["pvh"], 0)
    assert p.train_config(Run(BY_NAME["pvh"]), train) is train
    assert p.train_config(fold, train).num_steps == 500  # ⌈1000·(2−1)/2⌉
    assert p.train_config(fold, train).batch_size == 8 and train.num_steps == 1000
    same = dataclasses.replace(p, fold_steps="same_steps")
    assert same.train_config(fold, train).num_steps == 1000


def test_each_run_has_its_own_keys_from_its_stage_and_fold():
    keys = tuple(jax.random.split(jax.random.key(0), 3))
    pvh, lstm = BY_NAME["pvh"], BY_NAME["lstm_pvh"]
    full = Run(pvh).keys(keys)
    expect = jax.random.fold_in(keys[0], stages.STAGES.index(pvh))
    np.testing.assert_array_equal(jax.random.key_data(full[0]), jax.random.key_data(expect))
    datas = {jax.random.key_data(run.keys(keys)[1]).tobytes()
             for run in (Run(pvh), Run(pvh, 0), Run(pvh, 1), Run(lstm))}
    assert len(datas) == 4
    assert Run(pvh, 1).name == "pvh/fold1" and Run(lstm).name == "lstm_pvh"


def test_the_plan_of_a_config_holds_out_its_validation_takes():
    config = demo.get_config("runlocal")
    config.data.val_takes = ("s1/acting1",)
    subject = np.repeat([1, 1, 2, 2], 3)
    sequence = np.repeat(["walking1", "acting1", "walking1", "acting1"], 3)
    index = FrameIndex(subject, sequence, np.tile(np.arange(3), 4))
    p = RunPlan.from_config(config, index, np.full(12, 3), with_imu=True)
    np.testing.assert_array_equal(p.val_rows, [3, 4, 5])
    assert set(p.fold_id[p.train_rows]) == {0, 1} and (p.fold_id[p.val_rows] == -1).all()
    assert p.imu_on_vision == (config.imu.placement == "vision")
    config.data.val_takes = ("s9/walking1",)
    with pytest.raises(ValueError, match="'s9/walking1' is not a training take"):
        RunPlan.from_config(config, index, np.full(12, 3), with_imu=True)


def test_split_names_refuse_one_string_and_commas():
    assert split_names("eval_splits", ("a", "b")) == ("a", "b")
    for bad in ("test", ("test,val",)):
        with pytest.raises(ValueError, match="--config.data.eval_splits=a"):
            split_names("eval_splits", bad)
