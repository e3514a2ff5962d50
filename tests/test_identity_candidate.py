"""The residual stages' step 0 as a checkpoint candidate (``train.validate_at_start``).

A fusion layer trained where its training inputs carry an error its validation inputs lack
learns a correction that validation shows to be harmful: with the step-0 candidate the run keeps
its input (the average of the two streams) and says by how much training missed it; without
it, the trained layer ships.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from tcjax.data import input as tcinput
from tcjax.training import stages, trainer
from tcjax.util import files
from tests.fake_capture import FakeCapture
from tests.helpers import step_lines, tiny_config

OFFSET_M = 0.05
"""The error of both streams on the training rows only, along x, metres."""


def _shifted_data(workdir):
    """Two streams equal to the ground truth, plus ``OFFSET_M`` on the 16 training rows."""
    frames = tcinput.FrameArrays(workdir / "cache")
    tcinput.cache_frames(FakeCapture(subjects=(1,), num_frames=12), frames)
    joints = np.array(frames["joints"][:], np.float32)
    shifted = joints.copy()
    shifted[:16, :, 0] += OFFSET_M
    streams = []
    for name in ("a", "b"):
        files.write_npy(workdir / f"{name}.npy", shifted)
        streams.append(tcinput.NpyArray(workdir / f"{name}.npy"))
    rows = np.arange(len(joints))[:, None]
    return trainer.Data(tcinput.WindowSource(frames, streams, rows[:16]),
                        tcinput.WindowSource(frames, streams, rows[16:]))


def _fit(workdir, validate_at_start):
    config = tiny_config()
    config.fusion.model.hidden_size = 16
    config.fusion.train.update(optimizer="adam", learning_rate=3e-2, batch_size=8,
                               eval_batch_size=8, num_steps=60, eval_every_steps=30,
                               validate_at_start=validate_at_start)
    keys = tuple(jax.random.split(jax.random.key(0), 3))
    return trainer.fit(stages.fusion_task(config.fusion, 21), _shifted_data(workdir),
                       config.fusion.train, workdir / "fusion", keys, trainer.make_mesh())


@pytest.mark.parametrize("validate_at_start", [True, False])
def test_a_harmful_correction_is_not_kept_when_step_0_is_a_candidate(tmp_path, validate_at_start):
    result = _fit(tmp_path, validate_at_start)
    logged = {x["step"]: x["val_mpjpe_mm"] for x in step_lines(tmp_path / "fusion")
              if "val_mpjpe_mm" in x}
    if validate_at_start:
        # Step 0 is the average of two exact streams; training learnt to undo a shift that the
        # validation rows do not have.
        assert logged[0] == pytest.approx(0.0, abs=1e-3)
        assert min(logged[30], logged[60]) > 10.0
        assert result["best_step"] == 0
        assert result["val_mpjpe_mm"] == pytest.approx(0.0, abs=1e-3)
        assert result["val_mpjpe_mm_at_start"] == pytest.approx(0.0, abs=1e-3)
    else:
        assert 0 not in logged
        assert result["best_step"] in (30, 60) and result["val_mpjpe_mm"] > 10.0
        assert result["val_mpjpe_mm_at_start"] is None


def test_a_resumed_run_keeps_its_step_0(tmp_path):
    """A rerun of a finished run returns the same choice, step 0's error included."""
    first = _fit(tmp_path, True)
    assert _fit(tmp_path, True) == first
