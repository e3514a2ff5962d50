"""Positive controls: the learned later stages learn when there is something to learn.

Without these, "the LSTM cannot help on this capture" and "the LSTM is broken" look the same.
Each control trains the pipeline's own task (``tcjax.training.stages``) through the one trainer
on records built here with a known answer, small enough to run in seconds:

- a temporal LSTM fed the ground truth plus i.i.d. noise (30 mm per coordinate) over slow
  motion must remove a good part of it (at least 30 % of its MPJPE; averaging its 5-frame
  look-back would remove more than half), reading its window's motion (``lstm.inputs``);
- a temporal LSTM fed the ground truth plus a constant offset per take, where validation takes
  are offset the other way, has nothing that transfers to learn: with the step-0 candidate it
  keeps its input and is no worse than it;
- a fusion layer fed two streams whose noise sits on different joints beats both, and one fed
  an exact stream and a noisy one comes close to the exact one, when it can weight a stream
  per joint (``fusion.model.gate``).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from tcjax.geometry import metrics
from tcjax.training import stages, trainer
from tests.helpers import tiny_config

J = 21
LOOK_BACK = 5
FPS = 60.0


def smooth_motion(num_takes: int, frames: int, rng: np.random.Generator) -> np.ndarray:
    """``(takes, frames, J, 3)`` metres: each joint about its own rest point, a sum of three
    sinusoids of 0.1-0.3 Hz and 5-10 cm per axis (a slow sway: over 5 frames a joint moves a
    few mm, so the look-back's frames see nearly one pose)."""
    t = np.arange(frames) / FPS
    rest = rng.normal(scale=0.3, size=(num_takes, 1, J, 3))
    freq = rng.uniform(0.1, 0.3, size=(num_takes, 3, J, 3))
    amp = rng.uniform(0.05, 0.1, size=(num_takes, 3, J, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(num_takes, 3, J, 3))
    waves = amp[:, :, None] * np.sin(2 * np.pi * freq[:, :, None] * t[None, None, :, None, None]
                                     + phase[:, :, None])
    return (rest + waves.sum(axis=1)).astype(np.float32)


def window_records(truth_TxFxJx3: np.ndarray, estimate_TxFxJx3: np.ndarray) -> list[dict]:
    """The LSTM stage's records: every ``LOOK_BACK``-frame window of each take's estimates
    (``inputs (LOOK_BACK, 1, J, 3)``) and its last frame's ground truth (``targets``)."""
    out = []
    for truth, estimate in zip(truth_TxFxJx3, estimate_TxFxJx3, strict=True):
        for end in range(LOOK_BACK, len(truth) + 1):
            out.append({"inputs": estimate[end - LOOK_BACK:end, None],
                        "targets": truth[end - 1]})
    return out


def fit_lstm(tmp_path, train: list[dict], val: list[dict], num_steps: int,
             inputs: str = "motion") -> dict:
    config = tiny_config()
    config.lstm.inputs = inputs
    config.lstm.model.update(hidden_size=64, num_layers=2, residual=True)
    config.lstm.train.update(optimizer="adam", learning_rate=3e-3, batch_size=32,
                             eval_batch_size=64, num_steps=num_steps,
                             eval_every_steps=num_steps // 2)
    keys = tuple(jax.random.split(jax.random.key(0), 3))
    return trainer.fit(stages.lstm_task(config.lstm, J), trainer.Data(train, val),
                       config.lstm.train, tmp_path / "lstm", keys, trainer.make_mesh())


def _mpjpe_mm(records: list[dict], key: str = "last") -> float:
    last = np.stack([r["inputs"][-1, 0] for r in records])
    truth = np.stack([r["targets"] for r in records])
    return metrics.mpjpe(last, truth)


def test_an_lstm_removes_iid_noise_from_its_look_back(tmp_path):
    rng = np.random.default_rng(0)
    truth = smooth_motion(12, 60, rng)
    noisy = truth + rng.normal(scale=0.03, size=truth.shape).astype(np.float32)
    train, val = window_records(truth[:10], noisy[:10]), window_records(truth[10:], noisy[10:])
    before = _mpjpe_mm(val)
    result = fit_lstm(tmp_path, train, val, num_steps=600)
    assert 40.0 < before < 55.0  # 30 mm per coordinate: about 47 mm per joint
    assert result["val_mpjpe_mm_at_start"] == pytest.approx(before, rel=1e-4)
    assert result["best_step"] > 0
    assert result["val_mpjpe_mm"] < 0.7 * before, (result, before)


def test_an_lstm_with_nothing_to_learn_keeps_its_input(tmp_path):
    """Training takes are offset by +4 cm along x, validation takes by −4 cm: a correction
    learnt on the former makes the latter worse, so the step-0 candidate wins."""
    rng = np.random.default_rng(1)
    truth = smooth_motion(8, 40, rng)
    shifted = truth.copy()
    shifted[:6, ..., 0] += 0.04
    shifted[6:, ..., 0] -= 0.04
    train, val = window_records(truth[:6], shifted[:6]), window_records(truth[6:], shifted[6:])
    before = _mpjpe_mm(val)
    result = fit_lstm(tmp_path, train, val, num_steps=200)
    assert before == pytest.approx(40.0, rel=1e-3)
    assert result["val_mpjpe_mm"] <= before + 1e-3
    assert result["best_step"] == 0


def fusion_records(truth_NxJx3: np.ndarray, vision_NxJx3: np.ndarray, imu_NxJx3: np.ndarray
                   ) -> list[dict]:
    """The fusion stage's records: ``inputs (1, 2, J, 3)`` (vision, IMU) and ``targets``."""
    return [{"inputs": np.stack([v, i])[None], "targets": t}
            for t, v, i in zip(truth_NxJx3, vision_NxJx3, imu_NxJx3, strict=True)]


def fit_fusion(tmp_path, train: list[dict], val: list[dict], gate: str) -> dict:
    """The fusion layer at the paper's optimiser and rate (RMSprop 1e-4), for a quarter of the
    demo's 2,000 steps of batch 64."""
    config = tiny_config()
    config.fusion.model.update(hidden_size=64, residual=True, gate=gate)
    config.fusion.train.update(optimizer="rmsprop", learning_rate=1e-4, batch_size=64,
                               eval_batch_size=64, num_steps=500, eval_every_steps=250)
    keys = tuple(jax.random.split(jax.random.key(0), 3))
    return trainer.fit(stages.fusion_task(config.fusion, J), trainer.Data(train, val),
                       config.fusion.train, tmp_path / f"fusion_{gate}", keys,
                       trainer.make_mesh())


def _poses(n: int, rng: np.random.Generator) -> np.ndarray:
    return smooth_motion(1, n, rng)[0]


def _split(records: list[dict]) -> tuple[list[dict], list[dict]]:
    return records[: 3 * len(records) // 4], records[3 * len(records) // 4:]


def test_a_gated_fusion_trusts_each_stream_where_it_is_right(tmp_path):
    """Vision is noisy (40 mm per coordinate) on the first 10 joints, the IMUs on the others:
    each input, and their average, is off by half the noise on average; a fusion that can
    weight one stream per joint beats both."""
    rng = np.random.default_rng(2)
    truth = _poses(800, rng)
    noise = rng.normal(scale=0.04, size=truth.shape).astype(np.float32)
    vision, imu = truth.copy(), truth.copy()
    vision[:, :10] += noise[:, :10]
    imu[:, 10:] += noise[:, 10:]
    train, val = _split(fusion_records(truth, vision, imu))
    best_input = min(_input_mpjpe(val, 0), _input_mpjpe(val, 1))
    result = fit_fusion(tmp_path, train, val, gate="per_joint")
    assert result["val_mpjpe_mm"] < 0.5 * best_input, (result, best_input)


def test_a_gated_fusion_fed_one_exact_stream_comes_close_to_it(tmp_path):
    """Vision exact, the IMUs noisy everywhere: the fused error ends below a tenth of the noisy
    stream's (the average keeps half of it)."""
    rng = np.random.default_rng(3)
    truth = _poses(800, rng)
    imu = truth + rng.normal(scale=0.04, size=truth.shape).astype(np.float32)
    train, val = _split(fusion_records(truth, truth, imu))
    result = fit_fusion(tmp_path, train, val, gate="per_joint")
    assert result["val_mpjpe_mm"] < 0.1 * _input_mpjpe(val, 1), result


def _input_mpjpe(records: list[dict], stream: int) -> float:
    return metrics.mpjpe(np.stack([r["inputs"][-1, stream] for r in records]),
                         np.stack([r["targets"] for r in records]))
