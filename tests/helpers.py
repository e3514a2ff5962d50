"""Helpers shared by several test files: the tiny training config and its fake capture, reading
runs back (checkpoints, metrics), and a fake workdir of predictions with known errors.

Fixtures live in tests/conftest.py; the fake dataset examples in tests/fake_capture.py; the
formats tests' helpers in tests/formats_helpers.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from experiments import demo
from tcjax.data import input as tcinput
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.training import stages, trainer
from tcjax.training.checkpoint import StageCheckpoints
from tcjax.util import files
from tests.fake_capture import FakeCapture

# --- training on the fake capture --------------------------------------------------------------

PAPER_STAGES = [stage for stage in stages.STAGES if stage.selector != "tricpm"]
"""The runs of the demo's config.stages (the Tri-CPM runs: tests/test_tricpm.py)."""


def tiny_config():
    """The demo's protocol (whole validation takes, two folds, the IMU placed on vision) on
    ``fake_sources``: s1/acting1 validates, three takes train."""
    config = demo.get_config("runlocal")
    config.data.val_takes = ("s1/acting1",)
    return config


def fake_sources() -> dict[str, FakeCapture]:
    """The splits ``tiny_config`` trains and tests on: subjects 1 and 2 (8 frames a take) train,
    subject 4 (7 frames a take, 14 in all: a padded evaluation batch) tests."""
    return {"train": FakeCapture(subjects=(1, 2), num_frames=8, seed=0),
            "test": FakeCapture(subjects=(4,), num_frames=7, seed=1)}


def stage_tasks(config) -> dict[str, trainer.Task]:
    """The trainer task of each of the paper's runs under ``config`` (21 joints), by run name."""
    return {stage.name: stage.task(config, 21) for stage in PAPER_STAGES}


def restore_state(workdir: Path, task: trainer.Task, step: int):
    """The training state of the run in ``workdir`` at ``step``, from its checkpoints."""
    checkpoints = StageCheckpoints(workdir / "checkpoints")
    try:
        return checkpoints.restore(
            step, trainer.abstract_state(trainer.trainer_for(task, trainer.make_mesh())))
    finally:
        checkpoints.close()


def array_values(x: jax.Array) -> np.ndarray:
    """An array's values; RNG keys (an RNN's carry stream) as their raw data."""
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x)


def step_lines(workdir: Path) -> list[dict]:
    """The metrics a run logged (its metrics.jsonl), without wall-clock throughput."""
    lines = [json.loads(x) for x in (workdir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in x.items() if k != "examples_per_s"} for x in lines]


def fusion_data(workdir: Path) -> trainer.Data:
    """Windows of two noisy copies of a fake capture's joints, as the fusion layer reads them:
    16 training rows, the rest for validation (files under ``workdir``, written when missing:
    a second call, or another process after the first, only reads them)."""
    frames = tcinput.FrameArrays(workdir / "cache")
    tcinput.cache_frames(FakeCapture(subjects=(1,), num_frames=12), frames)
    rng = np.random.default_rng(0)
    streams = []
    for name in ("a", "b"):
        noise = rng.normal(scale=0.05, size=frames["joints"].shape).astype(np.float32)
        if not (workdir / f"{name}.npy").exists():
            files.write_npy(workdir / f"{name}.npy", frames["joints"][:] + noise)
        streams.append(tcinput.NpyArray(workdir / f"{name}.npy"))
    rows = np.arange(len(frames))[:, None]
    return trainer.Data(tcinput.WindowSource(frames, streams, rows[:16]),
                        tcinput.WindowSource(frames, streams, rows[16:]))


def fusion_fit(workdir: Path) -> list[dict]:
    """Two fusion steps of batch 4 on ``fusion_data``; returns the logged metrics."""
    data = fusion_data(workdir)
    config = tiny_config()
    config.fusion.train.update(batch_size=4, eval_batch_size=4)
    keys = tuple(jax.random.split(jax.random.key(3), 3))
    trainer.fit(stages.fusion_task(config.fusion, 21), data, config.fusion.train,
                workdir / "fusion", keys, trainer.make_mesh())
    return step_lines(workdir / "fusion")


# --- a workdir of predictions with known errors ------------------------------------------------

J = TOTALCAPTURE_21.num_joints
FRAMES = 5
"""Frames of each test take in ``pred_arrays``."""
KEYS = [(s, q) for s in (1, 4) for q in ("walking2", "acting3")]
"""The (subject, sequence) takes of ``pred_arrays``: subject 1 seen, subject 4 unseen."""
OFFSET_MM = {"pvh": 50.0, "pvh_tsp": 30.0, "imu": 40.0, "imu_tsp": 45.0, "average": 35.0,
             "fused": 20.0, "mean_pose": 150.0}
"""Each stream's error: a constant offset of this many mm along x, so its MPJPE is exactly that
(the IMU stream's has noise added, so one stream's error varies by joint and frame)."""


def _index():
    subject = np.array([s for s, _ in KEYS for _ in range(FRAMES)], np.int32)
    sequence = np.array([q for _, q in KEYS for _ in range(FRAMES)])
    frame = np.tile(np.arange(FRAMES, dtype=np.int32), len(KEYS))
    return subject, sequence, frame


def pred_arrays(streams=tuple(OFFSET_MM), seed=0) -> dict[str, np.ndarray]:
    """A predictions file's arrays for ``KEYS`` × ``FRAMES`` frames: random ground truth
    ``joints`` (N, J, 3) metres, its ``centre`` (N, 3), and each of ``streams`` off it by
    ``OFFSET_MM``."""
    rng = np.random.default_rng(seed)
    subject, sequence, frame = _index()
    n = len(frame)
    truth = (rng.normal(size=(n, J, 3)) * 0.3 + [0.0, 1.0, 0.0]).astype(np.float32)
    arrays = {"subject": subject, "sequence": sequence, "frame": frame, "joints": truth,
              "centre": truth.mean(axis=1)}
    for s in streams:
        noise = rng.normal(size=(n, J, 3)) * 0.01 if s == "imu" else 0.0  # one non-constant
        arrays[s] = (truth + [OFFSET_MM[s] / 1000, 0.0, 0.0] + noise).astype(np.float32)
    return arrays


def pred_workdir(tmp_path: Path, arrays: dict, name: str = "test") -> Path:
    """A workdir under ``tmp_path`` holding ``arrays`` as its predictions/<name>.npz."""
    workdir = tmp_path / "work" / "run1"
    (workdir / "predictions").mkdir(parents=True, exist_ok=True)
    np.savez(workdir / "predictions" / f"{name}.npz", **arrays)
    return workdir
