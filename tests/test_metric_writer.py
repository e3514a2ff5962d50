"""tcjax.training.metric_writer through the real trainer: TensorBoard's event files, read back by
TensorFlow's reader, hold what metrics.jsonl holds, across an interrupted and resumed run; and
without tensorboardX only the JSON lines are written."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments import demo
from tcjax.training import stages, trainer
from tcjax.training.metric_writer import JSONL_NAME, TENSORBOARD_DIR, MetricWriter
from tests.helpers import fusion_data

TAGS = {"loss", "mpjpe_mm", "learning_rate", "examples_per_s", "val_mpjpe_mm"}


class _Killed(Exception):
    """Stands for a kill of the training process."""


def _fit_fusion(workdir: Path) -> Path:
    """Four fusion steps (a log line each, validation at 2 and 4); returns the run directory."""
    config = demo.get_config("runlocal")
    config.fusion.train.update(batch_size=4, eval_batch_size=4, num_steps=4,
                               eval_every_steps=2, log_every_steps=1)
    keys = tuple(jax.random.split(jax.random.key(3), 3))
    run = workdir / "fusion"
    trainer.fit(stages.fusion_task(config.fusion, 21), fusion_data(workdir),
                config.fusion.train, run, keys, trainer.make_mesh())
    return run


def _jsonl_points(run: Path) -> dict[str, dict[int, float]]:
    """``{tag: {step: value}}`` of metrics.jsonl."""
    points: dict[str, dict[int, float]] = {}
    for line in (run / JSONL_NAME).read_text().splitlines():
        entry = json.loads(line)
        step = entry.pop("step")
        for tag, value in entry.items():
            assert step not in points.setdefault(tag, {}), (tag, step)
            points[tag][step] = value
    return points


def _events(run: Path) -> list[list]:
    """Every event of every event file, files in name order (TensorBoard's), read by TensorFlow's
    own reader (slow to import: this module's one test that needs it imports it)."""
    import tensorflow as tf

    paths = sorted((run / TENSORBOARD_DIR).glob("events.out.tfevents.*"))
    return [list(tf.compat.v1.train.summary_iterator(str(path))) for path in paths]


def _shown_points(event_files: list[list]) -> dict[str, dict[int, float]]:
    """``{tag: {step: value}}`` as TensorBoard shows the files: a step written again replaces
    the points from it on, and a ``SessionLog.START`` (tensorboardX's purge_step) hides the
    points from its step on."""
    from tensorboardX.proto.event_pb2 import SessionLog

    shown: dict[str, dict[int, float]] = {}

    def purge(points: dict[int, float], step: int) -> None:
        for s in [s for s in points if s >= step]:
            del points[s]

    for events in event_files:
        for event in events:
            if event.HasField("session_log") and event.session_log.status == SessionLog.START:
                for points in shown.values():
                    purge(points, event.step)
            for value in event.summary.value:
                points = shown.setdefault(value.tag, {})
                purge(points, event.step)
                points[event.step] = value.simple_value
    return shown


def test_tensorboard_shows_what_metrics_jsonl_holds_across_a_resume(tmp_path, monkeypatch):
    # The first run validates its initial state (step 0: the fusion layer's validate_at_start),
    # logs steps 1-3 (a checkpoint at 2) and is killed at step 4, before its validation; the
    # rerun resumes from step 2 and redoes step 3.
    check_finite = trainer._check_finite

    def killed_at_step_4(name, step, *args):
        if step == 4:
            raise _Killed
        check_finite(name, step, *args)

    monkeypatch.setattr(trainer, "_check_finite", killed_at_step_4)
    with pytest.raises(_Killed):
        _fit_fusion(tmp_path)
    run = tmp_path / "fusion"
    assert max(_jsonl_points(run)["loss"]) == 3
    monkeypatch.undo()
    _fit_fusion(tmp_path)

    logged = _jsonl_points(run)
    assert set(logged) == TAGS
    for tag in TAGS - {"val_mpjpe_mm"}:
        assert sorted(logged[tag]) == [1, 2, 3, 4], tag
    assert sorted(logged["val_mpjpe_mm"]) == [0, 2, 4]
    assert all(lr == pytest.approx(1e-4) for lr in logged["learning_rate"].values())

    event_files = _events(run)
    assert len(event_files) == 2  # one per process run; the killed one's closed on the error
    first, second = ([(e.step, v.tag, v.simple_value) for e in events for v in e.summary.value]
                     for events in event_files)
    assert {(step, tag) for step, tag, _ in first if step == 3} == {
        (3, tag) for tag in TAGS - {"val_mpjpe_mm"}}  # the killed run's step 3, redone
    assert min(step for step, _, _ in second) == 3
    markers = [e.step for e in event_files[1] if e.HasField("session_log")]
    assert markers == [3]  # purge_step: the steps from 3 on are the rerun's

    shown = _shown_points(event_files)
    assert set(shown) == set(logged)
    for tag, points in logged.items():
        assert sorted(shown[tag]) == sorted(points), tag
        for step, value in points.items():
            assert shown[tag][step] == np.float32(value), (tag, step)  # events hold float32


def test_without_tensorboardx_only_the_json_lines_are_written(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import raises ImportError
    with MetricWriter(tmp_path, 0) as writer:
        assert writer.tensorboard is None and writer.tensorboard_dir is None
        writer.write(1, {"loss": 0.5})
    assert [p.name for p in tmp_path.iterdir()] == [JSONL_NAME]
    assert json.loads((tmp_path / JSONL_NAME).read_text()) == {"step": 1, "loss": 0.5}
