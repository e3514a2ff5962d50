"""tcjax.training.pipeline, tcjax.training.stages and tcjax.training.trainer: every stage for real
on tiny data, resume,
determinism, NaN stop, sharding."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tcjax.data import input as tcinput
from tcjax.geometry import metrics
from tcjax.training import folds, pipeline, stages, trainer
from tcjax.training.checkpoint import LayoutMismatchError, StageCheckpoints
from tests.fake_capture import FakeCapture
from tests.helpers import (
    PAPER_STAGES,
    array_values,
    fake_sources,
    fusion_fit,
    restore_state,
    stage_tasks,
    step_lines,
    tiny_config,
)

REPO = Path(__file__).resolve().parents[1]
STREAMS = ("pvh", "imu", "pvh_tsp", "imu_tsp", "average", "fused", "mean_pose")
# The predictions file's keys in the order written: an appended stream keeps the others' places.
NPZ_KEYS = ("subject", "sequence", "frame", "joints", "centre",
            "imu", "pvh", "pvh_tsp", "imu_tsp", "fused", "average", "mean_pose", "cameras")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """All three stages, two steps each, in one workdir; and, counted right after that run on
    Trainers it made itself, how many Trainers it made and each one's compilations. 20 s on 2
    cores (49 compilations, ten runs): the tests that read it are marked heavy."""
    workdir = tmp_path_factory.mktemp("all")
    sources = fake_sources()
    trainer.trainer_for.cache_clear()
    summary = pipeline.train_and_evaluate(tiny_config(), workdir, sources.__getitem__)
    mesh = trainer.make_mesh()
    compiled = {name: (trainer.trainer_for(task, mesh).train_step._cache_size(),
                       trainer.trainer_for(task, mesh).predict._cache_size())
                for name, task in stage_tasks(tiny_config()).items()}
    trainers = trainer.trainer_for.cache_info().currsize
    return workdir, summary, sources, (compiled, trainers)


@pytest.mark.heavy
def test_all_stages_train_and_leave_checkpoints_metrics_and_predictions(trained):
    workdir, summary, sources, _ = trained
    # Cross-fitted: the stages whose streams later stages read also ran on each of two folds.
    folds = {f"{name}/fold{k}" for name in ("pvh", "lstm_pvh", "lstm_imu") for k in (0, 1)}
    assert set(summary["stages"]) == {"pvh", "lstm_pvh", "lstm_imu", "fusion"} | folds
    for name, result in summary["stages"].items():
        # data.fold_steps="same_epochs": a fold run trains ⌈2·(2−1)/2⌉ = 1 of the 2 steps.
        steps = 1 if name in folds else 2
        # The residual stages (LSTMs, fusion) validate their step 0 too, and may keep it.
        residual = not name.startswith("pvh")
        assert result["best_step"] in ((0, steps) if residual else (steps,)), name
        assert np.isfinite(result["val_mpjpe_mm"]) and result["val_mpjpe_mm"] > 0
        lines = [json.loads(x) for x in (workdir / name / "metrics.jsonl").read_text().splitlines()]
        assert [x["step"] for x in lines if "loss" in x] == list(range(1, steps + 1))
        validated = [x for x in lines if "val_mpjpe_mm" in x]
        assert [x["step"] for x in validated] == ([0, steps] if residual else [steps])
        assert result["val_mpjpe_mm_at_start"] == (
            pytest.approx(validated[0]["val_mpjpe_mm"]) if residual else None)
        assert result["val_mpjpe_mm"] == pytest.approx(min(x["val_mpjpe_mm"] for x in validated))
    assert summary["val_mpjpe_mm"] == summary["stages"]["fusion"]["val_mpjpe_mm"]
    predictions = np.load(workdir / "predictions" / "test.npz")
    n = len(sources["test"])
    for stream in STREAMS:
        assert predictions[stream].shape == (n, 21, 3)
        assert np.all(np.isfinite(predictions[stream]))
    np.testing.assert_allclose(predictions["average"],
                               (predictions["pvh_tsp"] + predictions["imu_tsp"]) / 2, atol=1e-6)
    assert set(predictions["subject"]) == {4}
    assert tuple(predictions.files) == NPZ_KEYS
    mean = np.load(workdir / "mean_pose.npy")
    assert mean.shape == (21, 3) and mean.dtype == np.float32
    np.testing.assert_allclose(predictions["mean_pose"],
                               mean + predictions["centre"][:, None, :], atol=1e-6)


def _record_rows(records) -> np.ndarray:
    """The training-split rows a run's records are of (a volume's row, a window's last frame)."""
    return records.rows if isinstance(records, tcinput.SubsetSource) else records.windows[:, -1]


@pytest.mark.heavy
def test_cross_fitting_no_model_predicts_a_take_it_trained_on(trained):
    workdir, _, sources, _ = trained
    pipe = pipeline._Pipeline(tiny_config(), workdir, sources)
    plan = pipe.plan
    labels = folds.take_labels(pipe.feed.frames["train"].index())
    validation = set(labels[plan.val_rows])
    training = set(labels) - validation
    assert validation == {"s1/acting1"} and len(training) == 3
    for stage in PAPER_STAGES:
        assert plan.cross_fitted(stage) == (stage.name != "fusion")
        predicted_by_folds = set()
        for run in plan.runs(stage):
            data = pipe.data(run)
            trained_on = set(labels[_record_rows(data.train)])
            assert set(labels[_record_rows(data.val)]) == validation
            estimates = list((run.directory(workdir) / "estimates").glob("train.step*.npy"))
            assert len(estimates) == plan.read_later(stage)  # fused: never on training takes
            predicted = set(labels[np.isfinite(np.load(estimates[0])).all(axis=(1, 2))]
                            ) if estimates else set()
            assert not trained_on & predicted, run.name  # no take it trained on
            if run.fold is not None:
                predicted_by_folds |= predicted
                assert trained_on | predicted == training, run.name
            elif plan.cross_fitted(stage):
                assert trained_on == training and predicted == validation
            else:
                assert trained_on == training and not predicted
        assert predicted_by_folds == (training if plan.cross_fitted(stage) else set())
    # The training split's streams are the folds' predictions: complete, and equal to them.
    for stage in stages.STAGES[:3]:
        stream = pipe.store.stream(stage.writes)["train"]
        assert np.isfinite(stream).all()
        for run in plan.runs(stage)[:-1]:
            (path,) = (run.directory(workdir) / "estimates").glob("train.step*.npy")
            mine = np.isfinite(np.load(path)).all(axis=(1, 2))
            np.testing.assert_array_equal(np.asarray(stream)[mine], np.load(path)[mine])


@pytest.mark.heavy
def test_each_step_and_prediction_compiles_once(trained):
    # Padded evaluation batches and fixed training batches: one shape each, so one compilation.
    # The two streams' LSTMs share a trainer: three trainers for four runs.
    *_, (compiled, trainers) = trained
    assert compiled == {name: (1, 1) for name in ("pvh", "lstm_pvh", "lstm_imu", "fusion")}
    assert trainers == 3


@pytest.mark.heavy
def test_rerun_skips_finished_stages(trained):
    workdir, summary, sources, _ = trained
    logs = {name: (workdir / name / "metrics.jsonl").read_text() for name in summary["stages"]}
    again = pipeline.train_and_evaluate(tiny_config(), workdir, sources.__getitem__)
    assert again["stages"] == summary["stages"]
    for name, text in logs.items():
        assert (workdir / name / "metrics.jsonl").read_text() == text


def test_a_later_stage_without_its_predecessor_says_so(tmp_path):
    config = tiny_config()
    config.stages = ("lstm",)
    with pytest.raises(FileNotFoundError, match="pvh: no checkpoint"):
        pipeline.train_and_evaluate(config, tmp_path, fake_sources().__getitem__)


def test_a_comma_in_a_split_name_says_how_to_give_several(tmp_path):
    config = tiny_config()
    config.data.eval_splits = ("test_seen,test_unseen",)
    with pytest.raises(ValueError, match="--config.data.eval_splits=a --config.data.eval_splits=b"):
        pipeline.train_and_evaluate(config, tmp_path, fake_sources().__getitem__)


def test_parse_stages_gives_the_runs_in_training_order():
    def names(sections):
        return [stage.name for stage in stages.parse_stages(sections)]

    assert names(("fusion", "pvh")) == ["pvh", "fusion"]
    assert names(("lstm",)) == ["lstm_pvh", "lstm_imu"]
    assert names(("tricpm", "pvh")) == ["pvh", "cpm", "lstm_tricpm", "fusion_tricpm"]
    for bad in (("pvh", "cnn"), ("pvh,lstm",), ()):
        with pytest.raises(ValueError, match="--config.stages=pvh --config.stages=lstm"):
            stages.parse_stages(bad)


def test_every_run_reads_streams_made_before_it():
    made = set(stages.UNTRAINED)
    assert made.isdisjoint(stages.WRITERS)
    for stage in stages.STAGES:
        assert set(stage.reads) <= made, stage.name
        made.add(stage.writes)
    assert made == set(stages.Stream)


class _Posed:
    """A source whose ground truth is moved off the volume centre by ``offset(example)`` metres
    (3,), or NaN where that is NaN: a pose that differs between parts of a split."""

    def __init__(self, source, offset):
        self.source, self.offset = source, offset

    def __len__(self):
        return len(self.source)

    def __getitem__(self, i):
        example = self.source[i]
        return dict(example, joints=(example["joints"] + self.offset(example)).astype(np.float32))


def _train_offset(example):
    """Validation frames (the last 2 of 8 at val_fraction 0.25) stand 0.5 m off; one training
    frame has no ground truth."""
    if (int(example["subject"]), example["sequence"], int(example["frame"])) == (1, b"acting1", 2):
        return np.full(3, np.nan)
    return np.array([0.5, 0.0, 0.0]) if example["frame"] >= 6 else np.zeros(3)


def test_the_mean_pose_is_the_training_frames_mean_at_each_frames_centre(tmp_path):
    sources = {"train": _Posed(FakeCapture(subjects=(1, 2), num_frames=8, seed=0), _train_offset),
               "test": _Posed(FakeCapture(subjects=(4,), num_frames=7, seed=1),
                              lambda example: np.array([0.0, 0.0, -0.7]))}
    relative = {"train": [], "val": []}  # joints − centre of the frames with ground truth
    for x in (sources["train"][i] for i in range(len(sources["train"]))):
        if np.isfinite(x["joints"]).all():
            relative["val" if x["frame"] >= 6 else "train"].append(
                x["joints"].astype(np.float64) - x["volume_centre"])
    assert len(relative["train"]) == 2 * 2 * 6 - 1 and len(relative["val"]) == 2 * 2 * 2
    expected = np.mean(relative["train"], axis=0)
    with_val = np.mean(relative["train"] + relative["val"], axis=0)
    assert np.abs(with_val - expected).max() > 0.1  # counting validation frames would show
    config = tiny_config()
    config.data.update(val_rule="tail", val_fraction=0.25)
    config.imu.placement = "joint_mean"  # an IMU stream without a trained ConvNet
    pipe = pipeline._Pipeline(config, tmp_path, sources)
    (path,) = pipe.write_predictions()
    np.testing.assert_allclose(np.load(tmp_path / "mean_pose.npy"), expected, atol=1e-6)
    predictions = np.load(path)
    assert tuple(predictions.files) == ("subject", "sequence", "frame", "joints", "centre",
                                        "imu", "mean_pose", "cameras")
    test = [sources["test"][i] for i in range(len(sources["test"]))]
    np.testing.assert_allclose(predictions["centre"], [x["volume_centre"] for x in test])
    np.testing.assert_allclose(predictions["mean_pose"],
                               expected + predictions["centre"][:, None, :], atol=1e-6)


def test_l2_loss_is_eq5_summed_over_coordinates_averaged_over_joints():
    pred = np.zeros((2, 3, 3), np.float32)
    target = np.zeros((2, 3, 3), np.float32)
    target[0, 0] = [1.0, 2.0, 2.0]  # squared distance 9 on one of 6 joints
    assert float(trainer.l2_loss(pred, target)) == pytest.approx(9.0 / 6)
    assert float(trainer.batch_mpjpe_mm(pred, target)) == pytest.approx(3000.0 / 6)
    assert float(trainer.batch_mpjpe_mm(pred, target)) == pytest.approx(metrics.mpjpe(pred, target))


@pytest.mark.heavy  # 10 s on 2 cores: the pipeline again, stopped and resumed
def test_resume_and_a_second_run_with_one_seed_repeat_every_step(trained, tmp_path):
    # The ConvNet is stopped after step 1 and resumed (parameters, optimiser state, the data
    # iterator, and keys that depend on the step only); the later stages then run afresh.
    # Everything must match the uninterrupted run bit for bit (CPU).
    workdir, summary, sources, _ = trained
    config = tiny_config()
    config.stages = ("pvh",)
    config.pvh.train.num_steps = 1
    pipeline.train_and_evaluate(config, tmp_path, sources.__getitem__)
    assert step_lines(tmp_path / "pvh")[-1]["step"] == 1
    resumed = pipeline.train_and_evaluate(tiny_config(), tmp_path, sources.__getitem__)
    assert resumed["stages"] == summary["stages"]
    for name, task in stage_tasks(tiny_config()).items():
        # The interrupted ConvNet also validated at its early stop (step 1); the rest is equal
        # (the residual stages' step-0 validation included).
        lines = [x for x in step_lines(tmp_path / name) if "loss" in x or x["step"] in (0, 2)]
        assert lines == step_lines(workdir / name), name
        a, b = restore_state(workdir / name, task, 2), restore_state(tmp_path / name, task, 2)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(array_values(x), array_values(y), err_msg=name)
    for stream in STREAMS:
        np.testing.assert_array_equal(np.load(tmp_path / "predictions" / "test.npz")[stream],
                                      np.load(workdir / "predictions" / "test.npz")[stream])


class _NaNTargets:
    """A source whose ground truth is NaN."""

    def __init__(self, source):
        self.source = source

    def __len__(self):
        return len(self.source)

    def __getitem__(self, i):
        return dict(self.source[i], joints=np.full((21, 3), np.nan, np.float32))


def test_a_nan_loss_stops_the_run_naming_the_step(tmp_path):
    config = tiny_config()
    source = _NaNTargets(FakeCapture(subjects=(1,), num_frames=6))
    data = trainer.Data(tcinput.SubsetSource(source, np.arange(4)),
                      tcinput.SubsetSource(source, np.arange(4, 6)), (tcinput.VolumeRecord(),))
    keys = tuple(jax.random.split(jax.random.key(0), 3))
    with pytest.raises(FloatingPointError, match="pvh: loss is nan at step 1"):
        trainer.fit(stages.pvh_task(config.pvh, 21), data, config.pvh.train, tmp_path, keys,
                    trainer.make_mesh())
    assert StageCheckpoints(tmp_path / "checkpoints").latest_step() is None
    kept = np.load(tmp_path / "nonfinite_batch_step1.npz")
    assert kept["volume"].shape == (2, 30, 30, 30) and np.isnan(kept["targets"]).all()


def test_checkpoints_in_a_relative_directory(tmp_path, monkeypatch):
    # `make train` passes --workdir=work/<experiment>; orbax refuses relative paths.
    monkeypatch.chdir(tmp_path)
    checkpoints = StageCheckpoints("work/demo/pvh/checkpoints")
    state = {"w": jnp.arange(3.0)}
    checkpoints.save(1, state, 12.5)
    assert checkpoints.latest_step() == 1 and checkpoints.best_metric() == 12.5
    np.testing.assert_array_equal(checkpoints.restore(1, state)["w"], state["w"])
    checkpoints.close()
    assert (tmp_path / "work" / "demo" / "pvh" / "checkpoints" / "1").is_dir()


def test_a_checkpoint_of_another_tree_is_refused_naming_the_paths(tmp_path):
    checkpoints = StageCheckpoints(tmp_path / "checkpoints")
    checkpoints.save(1, {"w": jnp.arange(3.0), "b": jnp.zeros(2)}, 12.5)
    with pytest.raises(LayoutMismatchError, match=r"checkpoints/1: .*\(w only in the checkpoint; "
                       r"v only in this code's\)") as caught:
        checkpoints.restore(1, {"v": jnp.arange(3.0), "b": jnp.zeros(2)})
    checkpoints.close()
    assert (caught.value.only_saved, caught.value.only_expected) == (["w"], ["v"])


def test_a_run_saved_before_the_optimiser_kept_its_learning_rate_is_refused(tmp_path):
    # A checkpoint of the plain optax optimiser, as tcjax saved them before stages injected the
    # learning rate into the optimiser state: neither resumed nor predicted from, and the error
    # says which run to redo.
    config = tiny_config()
    config.fusion.train.num_steps = 4
    task = stages.fusion_task(config.fusion, 21)
    plain = dataclasses.replace(task, key=("plain", task.key), optimizer=optax.rmsprop(1e-4))
    mesh = trainer.make_mesh()
    run = tmp_path / "fusion"
    checkpoints = StageCheckpoints(run / "checkpoints")
    checkpoints.save(2, trainer.trainer_for(plain, mesh).init(jax.random.key(0)), 50.0)
    checkpoints.close()
    refused = (rf"fusion: the checkpoint {run}/checkpoints/2 was saved by another version of "
               rf"tcjax: its optimiser state changed layout .* delete {run} \(rm -r {run}\)")
    with pytest.raises(ValueError, match=refused):
        trainer.load_state(task, run, mesh)
    with pytest.raises(ValueError, match=refused):
        trainer.fit(task, trainer.Data([], [None]), config.fusion.train, run, (None,) * 3, mesh)


def test_batch_size_must_split_over_devices(tmp_path):
    config = tiny_config()
    config.pvh.train.update(batch_size=4, eval_batch_size=6)
    three_devices = types.SimpleNamespace(devices=np.empty(3))
    with pytest.raises(ValueError, match="batch_size=4 is not a multiple of the 3 devices"):
        trainer.fit(stages.pvh_task(config.pvh, 21), trainer.Data([], [None]),
                    config.pvh.train, tmp_path, None, three_devices)
    with pytest.raises(ValueError, match="no validation records"):
        trainer.fit(stages.pvh_task(config.pvh, 21), trainer.Data([], []), config.pvh.train,
                    tmp_path, None, three_devices)


_SHARDED = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    import jax
    from tests import helpers
    assert jax.device_count() == 2, jax.devices()
    print(json.dumps(helpers.fusion_fit(Path(sys.argv[1]))))
""")


@pytest.mark.heavy
def test_two_devices_split_the_batch_and_agree_with_one(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _SHARDED, str(tmp_path / "two")], env=env,
                         capture_output=True, text=True, check=False, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    two = json.loads(out.stdout.strip().splitlines()[-1])
    one = fusion_fit(tmp_path / "one")
    assert [x["step"] for x in two] == [x["step"] for x in one] == [0, 1, 2, 2]
    for a, b in zip(one, two, strict=True):
        for key in a:
            np.testing.assert_allclose(a[key], b[key], rtol=1e-5, err_msg=key)
