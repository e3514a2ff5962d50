"""tcjax.training.stream_store: where the streams' estimates live, made once, read back, out of
fold on the training split; with a stand-in ``predict`` whose estimates say which run made them."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import demo
from tcjax.data import input as tcinput
from tcjax.streams import imu
from tcjax.training import stages, stream_store
from tcjax.training.checkpoint import StageCheckpoints
from tcjax.training.run_plan import Run, RunPlan
from tcjax.training.stream_store import Estimate, StreamStore
from tests.fake_capture import FakeCapture

BY_NAME = {stage.name: stage for stage in stages.STAGES}
PVH, CPM = BY_NAME["pvh"], BY_NAME["cpm"]


def mark(run: Run) -> float:
    """The value every estimate of ``run`` holds: 10 for a full run, the fold's number else."""
    return 10.0 if run.fold is None else float(run.fold)


class Predictor:
    """A stand-in for the pipeline's predict: each estimate is :func:`mark` of its run on the
    rows asked for (NaN elsewhere); the calls are kept."""

    def __init__(self, frames):
        self.frames, self.calls = frames, []

    def __call__(self, run, rows, inputs, views):
        self.calls.append((run.name, {s: None if r is None else list(r) for s, r in rows.items()},
                           list(views)))
        made = {}
        for split, chosen in rows.items():
            world = np.full((len(self.frames[split]), 21, 3), np.nan, np.float32)
            world[slice(None) if chosen is None else chosen] = mark(run)
            seen = ({"row": np.arange(len(world)), "detections": np.zeros((len(world), 4, 21, 3))}
                    if split in views else None)
            made[split] = Estimate(world, seen)
        return made


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for split, source in (("train", FakeCapture(subjects=(1, 2), num_frames=8, seed=0)),
                          ("test", FakeCapture(subjects=(4,), num_frames=7, seed=1))):
        out[split] = tcinput.FrameArrays(cache / split)
        tcinput.cache_frames(source, out[split])
    return out


def config():
    config = demo.get_config("runlocal")
    config.data.val_takes = ("s1/acting1",)
    return config


def store(workdir, frames, placement="vision"):
    train = frames["train"]
    plan = RunPlan.from_config(config(), train.index(), train["num_frames"][:], with_imu=True)
    predictor = Predictor(frames)
    return StreamStore(workdir, frames, plan, placement, "fixed", predictor), predictor


def checkpoint(workdir, run: Run, step: int, val_mpjpe_mm: float = 50.0) -> None:
    checkpoints = StageCheckpoints(run.directory(workdir) / "checkpoints")
    checkpoints.save(step, {"w": jnp.zeros(2)}, val_mpjpe_mm)
    checkpoints.close()


def test_a_runs_estimates_are_made_once_and_named_by_its_best_step(tmp_path, frames):
    checkpoint(tmp_path, Run(PVH), 3)
    first, predictor = store(tmp_path, frames)
    got = first.run_estimates(Run(PVH))
    val_rows = list(first.plan.val_rows)
    assert predictor.calls == [("pvh", {"test": None, "train": val_rows}, [])]
    estimates = tmp_path / "pvh" / "estimates"
    assert sorted(p.name for p in estimates.iterdir()) == ["test.step3.npy", "train.step3.npy"]
    assert np.all(got["test"][:] == 10.0)
    train = got["train"][:]
    assert np.all(train[val_rows] == 10.0) and np.isnan(np.delete(train, val_rows, 0)).all()
    again, predictor = store(tmp_path, frames)
    np.testing.assert_array_equal(again.run_estimates(Run(PVH))["test"][:], got["test"][:])
    assert predictor.calls == []  # read back, not made again
    # A better checkpoint: its estimates are made, and the earlier step's go.
    checkpoint(tmp_path, Run(PVH), 5, val_mpjpe_mm=40.0)
    later, predictor = store(tmp_path, frames)
    later.run_estimates(Run(PVH))
    assert len(predictor.calls) == 1
    assert sorted(p.name for p in estimates.iterdir()) == ["test.step5.npy", "train.step5.npy"]


def test_the_training_split_stream_is_out_of_fold(tmp_path, frames):
    for run in (Run(PVH, 0), Run(PVH, 1), Run(PVH)):
        checkpoint(tmp_path, run, 2)
    s, predictor = store(tmp_path, frames)
    stream = s.stream(stages.Stream.PVH)
    plan = s.plan
    train = np.asarray(stream["train"])
    for k in (0, 1):
        assert np.all(train[plan.fold_rows(k)] == k)
    assert np.all(train[plan.val_rows] == 10.0) and np.all(stream["test"][:] == 10.0)
    assert [name for name, *_ in predictor.calls] == ["pvh", "pvh/fold0", "pvh/fold1"]
    assert s.stream(stages.Stream.PVH) is stream  # made once


def test_a_run_without_a_checkpoint_names_itself(tmp_path, frames):
    s, _ = store(tmp_path, frames)
    with pytest.raises(FileNotFoundError, match="pvh: no checkpoint in .*run that stage first"):
        s.stream(stages.Stream.PVH)


def test_the_cpm_keeps_its_views_of_the_evaluation_splits(tmp_path, frames):
    checkpoint(tmp_path, Run(CPM), 2)
    s, predictor = store(tmp_path, frames)
    assert s.keeps_views(Run(CPM), "test") and not s.keeps_views(Run(CPM), "train")
    assert not s.keeps_views(Run(CPM, 0), "test") and not s.keeps_views(Run(PVH), "test")
    s.run_estimates(Run(CPM))
    assert [(name, list(rows), views) for name, rows, views in predictor.calls] == [
        ("cpm", ["test", "train"], ["test"])]
    path = s.views(Run(CPM), "test")
    assert path == tmp_path / "cpm" / "estimates" / "test.step2.views.npz"
    assert len(predictor.calls) == 1  # made with the estimates
    with np.load(path) as npz:
        assert npz["detections"].shape == (len(frames["test"]), 4, 21, 3)
    # A views file gone (a workdir trained before they were kept): the estimates alone do not
    # need it; asked for, it is made again with its split's estimates.
    path.unlink()
    again, predictor = store(tmp_path, frames)
    assert not again.has_views(Run(CPM), "test")
    again.run_estimates(Run(CPM))
    assert predictor.calls == [] and not path.exists()
    assert again.views(Run(CPM), "test") == path and again.has_views(Run(CPM), "test")
    assert [(name, list(rows), views) for name, rows, views in predictor.calls] == [
        ("cpm", ["test"], ["test"])]
    with pytest.raises(ValueError, match="pvh: keeps no views of split test"):
        s.views(Run(PVH), "test")


def test_the_imu_stream_is_the_fk_solve_moved_onto_the_convnets(tmp_path, frames):
    checkpoint(tmp_path, Run(PVH, 0), 2)
    checkpoint(tmp_path, Run(PVH, 1), 2)
    checkpoint(tmp_path, Run(PVH), 2)
    at_centre, _ = store(tmp_path, frames, placement="joint_mean")
    solved = at_centre.stream(stages.Stream.IMU)
    assert frames["test"].has("imu_at_joint_mean")  # cached with the frames
    on_vision, _ = store(tmp_path, frames)
    moved = on_vision.stream(stages.Stream.IMU)
    pvh = on_vision.stream(stages.Stream.PVH)
    for split in ("train", "test"):
        np.testing.assert_allclose(moved[split], imu.place_on_vision(solved[split][:],
                                                                      pvh[split][:]))


def test_the_mean_pose_stream_is_written_and_placed_at_each_centre(tmp_path, frames):
    s, _ = store(tmp_path, frames)
    stream = s.stream(stages.Stream.MEAN_POSE)
    mean = np.load(tmp_path / stream_store.MEAN_POSE_FILE)
    train = frames["train"]
    expected = stream_store.training_mean_pose(train["joints"][:], train["centre"][:],
                                               s.plan.train_rows)
    np.testing.assert_allclose(mean, expected, atol=1e-6)
    np.testing.assert_allclose(stream["test"], frames["test"]["centre"][:][:, None] + expected,
                               atol=1e-6)


def test_training_mean_pose_counts_only_the_rows_given_with_finite_values():
    joints = np.arange(4 * 2 * 3, dtype=np.float64).reshape(4, 2, 3)
    centre = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [9.0, 9.0, 9.0]])
    joints[1, 0, 0] = np.nan
    got = stream_store.training_mean_pose(joints, centre, np.array([0, 1, 2]))
    np.testing.assert_allclose(got, (joints[0] - centre[0] + joints[2] - centre[2]) / 2)
    centre[0, 1] = np.nan
    with pytest.raises(ValueError, match="no training frame of 2"):
        stream_store.training_mean_pose(joints, centre, np.array([0, 1]))
