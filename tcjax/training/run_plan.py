"""Which runs the stages take, what each run waits for, and which rows it trains on and predicts.

Pure: arrays and the stage table in, runs and rows out; nothing is read or written.

A stage (tcjax.training.stages) trains once on every training take (its full run, ``<stage>``)
and, when it is cross-fitted, once more per fold without that fold's takes (``<stage>/fold<k>``,
tcjax.training.folds). A stage is cross-fitted when ``data.folds`` = K ≥ 2 and its stream is
read later: by a stage's window, or by the IMU stream placed on the ConvNet's (``imu.placement``
``vision``). Then every training row of the stream is predicted by the fold run that did not
train on its take (out-of-fold), and the validation rows by the full run. A stream nothing reads
(the fusion layers') is made on the evaluation splits alone, by the full run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import jax
import ml_collections
import numpy as np

from tcjax.data.input import FrameIndex
from tcjax.training import folds
from tcjax.training.stages import STAGES, Stage, Stream, needs_imu


def split_names(name: str, value: Sequence[str]) -> tuple[str, ...]:
    """``config.data.<name>`` as a tuple of split names; a string, or a comma inside a name,
    is refused with the command line's way to give several."""
    splits = (value,) if isinstance(value, str) else tuple(value)
    if isinstance(value, str) or any("," in s for s in splits):
        raise ValueError(f"data.{name}: expected a tuple of split names, got {splits!r}; on the "
                         f"command line repeat the flag: --config.data.{name}=a "
                         f"--config.data.{name}=b")
    return splits


@dataclasses.dataclass(frozen=True)
class Run:
    """One training of a stage: on every training take (``fold`` None) or without fold
    ``fold`` (cross-fitting)."""

    stage: Stage
    fold: int | None = None

    @property
    def name(self) -> str:
        return self.stage.name if self.fold is None else f"{self.stage.name}/fold{self.fold}"

    def directory(self, workdir: Path) -> Path:
        return workdir / self.name

    def keys(self, keys: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
        """The run's (init, data, loop) keys from the config's: each folds in its stage's
        position in STAGES, and a fold run then its fold's number plus one."""
        keys = tuple(jax.random.fold_in(k, STAGES.index(self.stage)) for k in keys)
        if self.fold is None:
            return keys
        return tuple(jax.random.fold_in(k, self.fold + 1) for k in keys)


@dataclasses.dataclass(frozen=True, eq=False)
class RunPlan:
    """The runs of one dataset and config, and the training split's rows they use.

    Attributes:
      stages: the stages the data can train (a dataset without IMUs: those that need none);
        what they read decides which streams are read later.
      train_split, eval_splits: the split names of ``config.data``.
      held_out: ``(N,)`` bool, the training split's rows that validate (tcjax.training.folds).
      fold_id: ``(N,)`` int, each training row's fold, ``folds.NOT_IN_A_FOLD`` for validation
        rows (and for all when ``num_folds`` is 0).
      num_folds: ``data.folds`` (0: no cross-fitting).
      fold_steps: ``data.fold_steps``, a fold run's length (tcjax.training.folds).
      imu_on_vision: whether the IMU stream is placed on the ``pvh`` stream (the data has IMUs
        and ``imu.placement`` is ``vision``), so that whatever reads ``imu`` waits for ``pvh``.
    """

    stages: tuple[Stage, ...]
    train_split: str
    eval_splits: tuple[str, ...]
    held_out: np.ndarray
    fold_id: np.ndarray
    num_folds: int
    fold_steps: str = "same_epochs"
    imu_on_vision: bool = False

    @classmethod
    def from_config(cls, config: ml_collections.ConfigDict, index: FrameIndex,
                    num_frames: np.ndarray, with_imu: bool) -> RunPlan:
        """The plan of ``config`` on a training split of frames ``index`` (and each frame's
        take length ``num_frames``); ``with_imu``: whether its examples carry IMU readings.
        ValueError when the data cannot follow ``config.data`` (a validation take it lacks,
        fewer takes than folds)."""
        data = config.data
        held_out = folds.validation_mask(index, num_frames, data.val_rule, data.val_takes,
                                         data.val_fraction)
        return cls(
            stages=tuple(s for s in STAGES if with_imu or not needs_imu(s)),
            train_split=data.train_split,
            eval_splits=split_names("eval_splits", data.eval_splits),
            held_out=held_out,
            fold_id=folds.fold_ids(index, held_out, data.folds),
            num_folds=data.folds,
            fold_steps=data.fold_steps,
            imu_on_vision=with_imu and config.imu.placement == "vision",
        )

    @property
    def train_rows(self) -> np.ndarray:
        """The training split's rows that train (not held out), ascending."""
        return np.flatnonzero(~self.held_out)

    @property
    def val_rows(self) -> np.ndarray:
        """The training split's rows that validate, ascending."""
        return np.flatnonzero(self.held_out)

    def fold_rows(self, fold: int) -> np.ndarray:
        """The training split's rows of fold ``fold``, ascending."""
        return np.flatnonzero(self.fold_id == fold)

    def reads(self, stage: Stage) -> set[Stream]:
        """The streams ``stage``'s inputs are made from: those it reads and, when it reads the
        IMU stream placed on vision, ``pvh``."""
        streams = set(stage.reads)
        if Stream.IMU in streams and self.imu_on_vision:
            streams.add(Stream.PVH)
        return streams

    def read_later(self, stage: Stage) -> bool:
        """Whether a training input reads ``stage``'s stream: a stage's, or the IMU stream's
        when it is placed on vision."""
        read = {stream for s in self.stages for stream in self.reads(s)}
        return stage.writes in read

    def cross_fitted(self, stage: Stage) -> bool:
        """Whether ``stage`` has fold runs: cross-fitting is on and its stream is read later."""
        return self.num_folds > 0 and self.read_later(stage)

    def runs(self, stage: Stage) -> tuple[Run, ...]:
        """``stage``'s runs in training order: its fold runs, then the run on all takes."""
        fold_runs = tuple(Run(stage, k) for k in range(self.num_folds))
        return (*(fold_runs if self.cross_fitted(stage) else ()), Run(stage))

    def runs_of(self, selected: Sequence[Stage]) -> list[Run]:
        """Every run of the ``selected`` stages, in training order."""
        return [run for stage in selected for run in self.runs(stage)]

    def prerequisites(self, selected: Sequence[Stage]) -> dict[str, set[str]]:
        """Per selected stage, the selected stages whose runs must all be trained before its
        runs start (tcjax.training.concurrent_runs): those writing the streams it reads
        (:meth:`reads`). A stream whose writer is not selected is taken as there already: its
        estimates are read from the workdir."""
        writers = {stage.writes: stage.name for stage in selected}
        return {stage.name: {writers[s] for s in self.reads(stage)
                             if s in writers and writers[s] != stage.name}
                for stage in selected}

    def trained_rows(self, run: Run) -> np.ndarray:
        """The training split's rows ``run`` may train on (before its inputs' finiteness is
        asked): the training rows, without its fold's for a fold run."""
        rows = self.train_rows
        return rows if run.fold is None else rows[self.fold_id[rows] != run.fold]

    def estimate_rows(self, run: Run) -> dict[str, np.ndarray | None]:
        """The rows ``run``'s estimates are made for, per split (None: all): a fold run its
        fold's training takes; the full run every evaluation split and, when a later input
        reads its stream, the training split (only its validation takes if cross-fitted)."""
        if run.fold is not None:
            return {self.train_split: self.fold_rows(run.fold)}
        rows: dict[str, np.ndarray | None] = {s: None for s in self.eval_splits}
        if self.read_later(run.stage) and self.train_split not in rows:
            rows[self.train_split] = self.val_rows if self.cross_fitted(run.stage) else None
        return rows

    def train_config(self, run: Run, train: ml_collections.ConfigDict
                     ) -> ml_collections.ConfigDict:
        """``run``'s loop settings from its stage's ``train`` section: a fold run's steps by
        ``fold_steps`` (tcjax.training.folds.fold_num_steps), the rest as they are."""
        if run.fold is None:
            return train
        out = ml_collections.ConfigDict(train.to_dict())
        out.num_steps = folds.fold_num_steps(train.num_steps, self.num_folds, self.fold_steps)
        return out
