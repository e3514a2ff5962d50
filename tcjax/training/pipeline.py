"""The paper's pipeline: the runs of tcjax.training.stages trained in order, each on its streams'
estimates.

:func:`train_and_evaluate` walks :data:`tcjax.training.stages.STAGES`: a stage trains on the streams
it reads, taken from the best checkpoints of the runs that write them, and its own best checkpoint
then writes its stream on every split.

Honest inputs (tcjax.training.folds): validation is by whole held-out takes (``data.val_rule``), and
with ``data.folds`` = K ≥ 2 every stage whose stream another stage reads (pvh, both LSTMs) is
cross-fitted: besides the run on all training takes, K fold runs each train without one fold of
takes and predict it. On the training split a stream is then out-of-fold (no model predicts a
take it trained on), on validation takes and evaluation splits it is the full run's. The
fusion layer's stream is read by nothing, so it trains once. A fold run trains for its stage's
steps scaled by ``data.fold_steps`` (tcjax.training.folds.fold_num_steps: by default (K−1)/K of
them).

The pieces, each in its own module:

  tcjax.training.run_plan      which runs the selected stages take, what each waits for, and
                               which rows each trains on and predicts (pure)
  tcjax.training.records       what a stage's records are (its ``Source``) and the splits they
                               are made from (``Feed``)
  tcjax.training.stream_store  where each stream's estimates live, read back or made once
  tcjax.training.tricpm_views  Tri-CPM's per-view detections, made with its stream
  tcjax.training.concurrent_runs  runs that do not read each other trained at once (``jobs``)

This module checks the config, opens the data, trains the runs and writes the predictions.

Workdir layout (``<stage>`` is one of pvh, lstm_pvh, lstm_imu, fusion, and with Tri-CPM cpm,
lstm_tricpm, fusion_tricpm; a run ``<run>`` is ``<stage>``, trained on all training takes, or
``<stage>/fold<k>``)::

  <workdir>/cache/<split>/*.npy                 per frame: index, ground truth, volume centre,
                                                IMU readings and the IMU stream at the volume
                                                centre, ``imu_at_<placement>[_spine_spread].npy``
  <workdir>/cache/crops/<split>/*.npy           the crops dataset's frames (Tri-CPM runs)
  <workdir>/<run>/checkpoints/                  orbax: the latest and the best by val. MPJPE
  <workdir>/<run>/metrics.jsonl                 one line per log interval and per validation
  <workdir>/<run>/estimates/<split>.step<N>.npy the best checkpoint's (step N) estimates, world
                                                m; NaN in the rows the run does not predict (a
                                                fold run: the other folds' takes; a cross-fitted
                                                full run: the training split's training takes)
  <workdir>/cpm/estimates/<split>.step<N>.views.npz  the CPM's per-view detections of an
                                                evaluation split (tcjax.training.stream_store)
  <workdir>/mean_pose.npy                       (J, 3) the training frames' mean of joints −
                                                centre, world m (stream ``mean_pose``)
  <workdir>/predictions/<split>.npz             every stream on the evaluation splits, world m
  <workdir>/predictions/<split>.tri_cpm_views.npz  the CPM's per-view detections of the split's
                                                frames and their triangulation, for pictures
  <workdir>/summary.json                        per run: best step and validation MPJPE (mm)
  <workdir>/fingerprint.json                    the dataset and config that made all of the
                                                above (tcjax.training.workdir); another one is
                                                refused

(docs/conventions.md, "Training outputs", gives the files the evaluation reads.) Before anything
is written the config is checked (:func:`check_config`), the dataset opened and the workdir's
fingerprint compared, so a bad value, a missing dataset or a workdir made from other data leaves
nothing behind.

Validation rows pick every run's best checkpoint and are never trained on.

On a CPU machine ``jobs`` > 1 trains the runs that do not read each other at once, in worker
processes on their own cores (tcjax.training.concurrent_runs, which calls
:func:`fit_run_in_process` there); the workdir and its files are the same.

Many JAX processes (tcjax.training.distributed): every process walks the same runs; process 0 alone
writes the files above, and the others wait for what they then read.

Randomness: the config's seed is split once into init, data and loop keys; each run folds in its
stage's position in STAGES, and a fold run then its fold's number plus one
(tcjax.training.run_plan.Run.keys; tcjax.training.trainer for the steps).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import numbers
import pickle
import shutil
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np

from tcjax import models
from tcjax.data import input as tcinput
from tcjax.data import protocol
from tcjax.models.conv3d import CONV_IMPLS
from tcjax.models.fusion import GATES
from tcjax.models.pvh_net import KERNEL_INITS
from tcjax.streams import imu
from tcjax.training import concurrent_runs, distributed, folds, tricpm_views
from tcjax.training import workdir as tcworkdir
from tcjax.training.records import Feed, cache_splits
from tcjax.training.run_plan import Run, RunPlan, split_names
from tcjax.training.stages import (
    LSTM_INPUTS,
    OPTIMIZERS,
    SECTIONS,
    Stage,
    Stream,
    needs_imu,
    parse_stages,
)
from tcjax.training.stream_store import Estimate, PerSplit, StreamStore
from tcjax.training.trainer import Data, Task, best_step, fit, load_state, make_mesh, run_result
from tcjax.util import files

SourceFn = Callable[[str], Sequence[Any]]

logger = logging.getLogger(__name__)

# Per stage section: the train settings that count things, each a positive integer.
_COUNTS = ("batch_size", "eval_batch_size", "num_steps", "eval_every_steps", "log_every_steps")

VIEWS_SUFFIX = "_views.npz"
"""``predictions/<split>.<stream>`` + this: the per-view detections behind ``<stream>``."""


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _expect(ok: bool, key: str, expected: str, value: Any) -> None:
    if not ok:
        raise ValueError(f"{key}: expected {expected}, got {value!r}")


def check_config(config: ml_collections.ConfigDict) -> None:
    """Raises ValueError naming the first config key whose value cannot make sense: sizes and
    counts (batch sizes, steps, intervals, look-back, volume size, cache batch) that are not
    positive integers, batch sizes that the devices of all processes cannot split evenly, an
    unknown optimiser, a learning rate that is not positive, RMSprop's decay outside [0, 1) or
    epsilon below 0, a ``pvh.shift_m`` that is not three metres >= 0, a ``pvh.scale_jitter``
    outside [0, 1), a ``pvh.heading_band_m`` that is not (low, high) metres, an unknown
    ``pvh.model.kernel_init`` or ``conv_impl``, ``data.val_rule`` or ``data.fold_steps``,
    ``data.val_fraction`` outside (0, 1) for the ``tail`` rule, ``data.folds`` not 0 or at
    least 2, an unknown ``lstm.inputs``, ``fusion.model.gate``, ``imu.placement`` or
    ``imu.spine``, a negative ``data.worker_count``,
    an unknown stage, or split names given as one string (the takes that ``data.val_takes``
    names are checked against the data, by tcjax.training.folds)."""
    for section in SECTIONS:
        train = config[section].train
        for key in _COUNTS:
            _expect(_is_int(train[key]) and train[key] > 0, f"{section}.train.{key}",
                    "a positive integer", train[key])
        for key in ("batch_size", "eval_batch_size"):  # global batches, split over all devices
            _expect(train[key] % jax.device_count() == 0, f"{section}.train.{key}",
                    f"a multiple of the {jax.device_count()} devices of the "
                    f"{jax.process_count()} processes", train[key])
        _expect(train.optimizer in OPTIMIZERS, f"{section}.train.optimizer",
                f"one of {OPTIMIZERS}", train.optimizer)
        rate, decay, eps = train.learning_rate, train.rmsprop_decay, train.rmsprop_eps
        _expect(_is_real(rate) and rate > 0, f"{section}.train.learning_rate",
                "a positive number", rate)
        _expect(_is_real(decay) and 0 <= decay < 1, f"{section}.train.rmsprop_decay",
                "a number in [0, 1)", decay)
        _expect(_is_real(eps) and eps >= 0, f"{section}.train.rmsprop_eps",
                "a number >= 0", eps)
    for key, value in (("lstm.look_back", config.lstm.look_back),
                       ("pvh.model.volume_size", config.pvh.model.volume_size),
                       ("data.cache_batch_size", config.data.cache_batch_size)):
        _expect(_is_int(value) and value > 0, key, "a positive integer", value)
    fraction, workers = config.data.val_fraction, config.data.worker_count
    rule, num_folds = config.data.val_rule, config.data.folds
    _expect(rule in folds.VAL_RULES, "data.val_rule", f"one of {folds.VAL_RULES}", rule)
    if rule == "tail":
        _expect(_is_real(fraction) and 0 < fraction < 1, "data.val_fraction",
                "a fraction in (0, 1), the share of each training sequence that validates",
                fraction)
    _expect(_is_int(num_folds) and (num_folds == 0 or num_folds >= 2), "data.folds",
            "0 (no cross-fitting) or an integer >= 2", num_folds)
    _expect(config.data.fold_steps in folds.FOLD_STEPS, "data.fold_steps",
            f"one of {folds.FOLD_STEPS}", config.data.fold_steps)
    shift = config.pvh.shift_m
    _expect(isinstance(shift, (tuple, list)) and len(shift) == 3
            and all(_is_real(v) and v >= 0 for v in shift), "pvh.shift_m",
            "three numbers of metres >= 0 (world x, y, z)", shift)
    jitter = config.pvh.scale_jitter
    _expect(_is_real(jitter) and 0 <= jitter < 1, "pvh.scale_jitter", "a fraction in [0, 1)",
            jitter)
    band = config.pvh.heading_band_m
    _expect(isinstance(band, (tuple, list)) and len(band) == 2
            and all(_is_real(v) for v in band) and band[0] < band[1], "pvh.heading_band_m",
            "(low, high) metres above the volume centre with low < high", band)
    for key, value, known in (("kernel_init", config.pvh.model.kernel_init, KERNEL_INITS),
                              ("conv_impl", config.pvh.model.conv_impl, CONV_IMPLS)):
        _expect(value in known, f"pvh.model.{key}", f"one of {tuple(known)}", value)
    _expect(config.lstm.get("inputs", "window") in LSTM_INPUTS, "lstm.inputs",
            f"one of {LSTM_INPUTS}", config.lstm.get("inputs"))
    _expect(config.fusion.model.get("gate", "none") in GATES, "fusion.model.gate",
            f"one of {GATES}", config.fusion.model.get("gate"))
    _expect(config.imu.placement in imu.IMU_PLACEMENTS, "imu.placement",
            f"one of {imu.IMU_PLACEMENTS}", config.imu.placement)
    _expect(config.imu.get("spine") in imu.SPINE_MODES, "imu.spine",
            f"one of {imu.SPINE_MODES}", config.imu.get("spine"))
    _expect(_is_int(workers) and workers >= 0, "data.worker_count",
            "an integer >= 0 (0: read in the main process)", workers)
    parse_stages(config.stages)
    split_names("eval_splits", config.data.eval_splits)


def _read_summary(path: Path) -> dict[str, Any]:
    """The summary of earlier runs in ``path``; a missing or unreadable one (logged) as empty."""
    empty: dict[str, Any] = {"stages": {}}
    if not path.exists():
        return empty
    try:
        summary = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        problem = f"not JSON ({e})"
    else:
        if isinstance(summary, dict) and isinstance(summary.get("stages"), dict):
            return summary
        problem = "not a summary (no 'stages' mapping)"
    logger.warning("%s: %s; starting it afresh. Runs listed there and not run now are left out "
                   "of it: rerun them with --stages (a finished run is only read back).",
                   path, problem)
    return empty


def _open_sources(config: ml_collections.ConfigDict, source_fn: SourceFn
                  ) -> dict[str, Sequence[Any]]:
    """Every split the config reads (training, then evaluation) → its source; checks that the
    training split's volumes have the size the ConvNet is built for."""
    splits = (config.data.train_split, *split_names("eval_splits", config.data.eval_splits))
    sources = {s: source_fn(s) for s in dict.fromkeys(splits)}
    volume_shape = np.shape(sources[config.data.train_split][0]["volume"])
    expected = (config.pvh.model.volume_size,) * 3
    if volume_shape != expected:
        raise ValueError(f"pvh.model.volume_size: the data's volumes are {volume_shape}, "
                         f"the config expects {expected}")
    return sources


def runnable_stages(selected: Sequence[Stage], with_imu: bool) -> tuple[Stage, ...]:
    """The ``selected`` runs that the data can train: all of them when its examples carry IMU
    readings; else those that need no IMU stream (``lstm`` then trains ``lstm_pvh`` alone).

    Raises ValueError when that leaves a selected section with no run (``fusion`` on a dataset
    without IMUs), naming ``config.stages``.
    """
    if with_imu:
        return tuple(selected)
    kept = tuple(stage for stage in selected if not needs_imu(stage))
    lost = [s for s in dict.fromkeys(stage.selector for stage in selected)
            if s not in {stage.selector for stage in kept}]
    if lost:
        raise ValueError(f"stages: {lost} need the IMU stream, and the dataset's examples have "
                         "no IMU readings (a vision-only dataset, e.g. human36m): select pvh, "
                         "lstm and tricpm only")
    skipped = [stage.name for stage in selected if stage not in kept]
    if skipped:
        logger.info("the dataset has no IMU readings: %s not trained", ", ".join(skipped))
    return kept


class _Pipeline:
    """One workdir's run plan, records, tasks and streams, and how a run's estimates are made."""

    def __init__(self, config: ml_collections.ConfigDict, workdir: Path,
                 sources: Mapping[str, Sequence[Any]],
                 crop_sources: Mapping[str, Sequence[Any]] | None = None):
        self.config = config
        self.workdir = workdir
        self.mesh = make_mesh()
        self.workers = config.data.worker_count
        data = config.data
        frames = cache_splits(workdir / "cache", sources, batch_size=data.cache_batch_size,
                              worker_count=self.workers, what="cache_frames")
        train = frames[data.train_split]
        self.with_imu = train.has(tcinput.IMU_KEYS[0])
        self.plan = RunPlan.from_config(config, train.index(), train["num_frames"][:],
                                        self.with_imu)
        # The crops dataset (Tri-CPM's input): its frames cached apart.
        crop_frames = cache_splits(workdir / "cache" / "crops", dict(crop_sources or {}),
                                   batch_size=data.cache_batch_size, worker_count=self.workers,
                                   what="cache_crops")
        self.feed = Feed(sources, frames, self.plan.train_split, self.plan.held_out,
                         crop_sources, crop_frames, config.cpm.dataset)
        self.store = StreamStore(workdir, frames, self.plan, config.imu.placement,
                                 config.imu.spine, self.predict)
        self.num_joints = train["joints"].shape[1]
        self._tasks: dict[str, Task] = {}

    def task(self, stage: Stage) -> Task:
        """``stage``'s task for this data's joints (made once: the CPM's only when asked for)."""
        if stage.name not in self._tasks:
            self._tasks[stage.name] = stage.task(self.config, self.num_joints)
        return self._tasks[stage.name]

    def records(self, stage: Stage, split: str, arrays: Sequence[tcinput.NpyArray],
                rows: np.ndarray | None = None, training: bool = False) -> Sequence[Any]:
        """``stage``'s records on ``split`` for the frames ``rows`` (all when None), ``arrays``
        the streams it reads there (tcjax.training.records.Source.records)."""
        return stage.source.records(self.feed, split, rows,
                                    look_back=stage.look_back(self.config), arrays=arrays,
                                    training=training)

    def predict(self, run: Run, rows: Mapping[str, np.ndarray | None],
                inputs: Sequence[PerSplit], views: Collection[str]) -> dict[str, Estimate]:
        """``run``'s best checkpoint's estimates, world metres, on each split of ``rows``: of
        the rows given (None: all) that have a record, NaN in the others; with the views on the
        splits ``views`` names (tcjax.training.stream_store.Predict)."""
        stage = run.stage
        task = self.task(stage)
        trainer, state, _ = load_state(task, run.directory(self.workdir), self.mesh)
        batch_size = self.config[stage.section].train.eval_batch_size
        made = {}
        for split, chosen in rows.items():
            centre = self.feed.frames[split]["centre"][:]
            chosen = np.arange(len(centre)) if chosen is None else chosen
            chosen = chosen[stage.source.has_record(self.feed, split)[chosen]]
            source = self.records(stage, split, [arrays[split] for arrays in inputs], chosen)
            seen = None
            if split in views:
                pred, seen = tricpm_views.predict_views(
                    trainer, state, source, a=task.key.a, b=task.key.b, batch_size=batch_size,
                    worker_count=self.workers)
                first = self.feed.crops(split)[int(self.feed.crop_rows[split][chosen[0]])]
                seen |= {"row": chosen.astype(np.int64),
                         "camera_numbers": np.asarray(protocol.camera_numbers(first), np.int32),
                         "a": np.float32(task.key.a), "b": np.float32(task.key.b)}
            else:
                pred, _ = trainer.predict_source(state, source, stage.source.operations,
                                                 batch_size=batch_size,
                                                 worker_count=self.workers)
            world = np.full((len(centre), self.num_joints, 3), np.nan, np.float32)
            world[chosen] = pred + centre[chosen, None, :]
            made[split] = Estimate(world, seen)
        return made

    def train_config(self, run: Run) -> ml_collections.ConfigDict:
        """``run``'s loop settings: its stage's, with a fold run's steps by ``data.fold_steps``."""
        return self.plan.train_config(run, self.config[run.stage.section].train)

    def data(self, run: Run) -> Data:
        """One run's training and validation records: rows of the training split that have a
        record and whose window, streams and ground truth are all finite (a lost IMU frame is
        left out, never patched); a fold run trains without its fold's takes. Every run
        validates on the validation rows."""
        stage, split = run.stage, self.plan.train_split
        frames = self.feed.frames[split]
        arrays = [self.store.stream(read)[split] for read in stage.reads]
        windows = self.feed.windows(split, stage.look_back(self.config))
        keep = tcinput.finite_rows(windows, frames["joints"], *arrays)
        keep = keep[stage.source.has_record(self.feed, split)[keep]]
        train, val = (np.intersect1d(rows, keep)
                      for rows in (self.plan.trained_rows(run), self.plan.val_rows))
        return Data(self.records(stage, split, arrays, train, training=True),
                    self.records(stage, split, arrays, val),
                    stage.source.operations, self.workers)

    def write_predictions(self) -> list[Path]:
        """``predictions/<split>.npz`` for each evaluation split: index, ground truth, ``imu``
        (when the data has IMUs; placed on vision: once ``pvh`` is trained), every stream whose
        run has been trained, ``average`` (the mean of the two TSP streams), ``mean_pose``,
        ``cameras`` (C,) the camera numbers of the split's examples, and ``action`` when the
        examples have one (Human3.6M); and, beside it, ``<split>.<stream>_views.npz`` for each
        trained stream whose run keeps views (docs/conventions.md, "Training outputs").
        Returns the paths written, in that order."""
        trained = [stage for stage in self.plan.stages
                   if best_step(Run(stage).directory(self.workdir)) is not None]
        streams = [stage.writes for stage in trained]
        needs_vision = self.config.imu.placement == "vision"
        imu_ready = self.with_imu and (not needs_vision or Stream.PVH in streams)
        available = [*([Stream.IMU] if imu_ready else []), *streams]
        written = []
        for split in self.plan.eval_splits:
            frames = self.feed.frames[split]
            index = {k: frames[k][:] for k in ("subject", "sequence", "frame")}
            arrays = index | {k: frames[k][:] for k in ("joints", "centre")}
            arrays |= {str(stream): self.store.stream(stream)[split][:] for stream in available}
            if Stream.PVH_TSP in arrays and Stream.IMU_TSP in arrays:
                arrays["average"] = np.asarray(
                    models.average_fusion(arrays[Stream.PVH_TSP], arrays[Stream.IMU_TSP]))
            arrays[str(Stream.MEAN_POSE)] = self.store.stream(Stream.MEAN_POSE)[split][:]
            # The views the vision stream saw on this split (a camera protocol tests on others).
            arrays["cameras"] = np.asarray(protocol.camera_numbers(self.feed.sources[split][0]),
                                           np.int32)
            if frames.has("action"):
                arrays["action"] = frames["action"][:]
            path = self.workdir / "predictions" / f"{split}.npz"
            distributed.on_primary("predictions",
                                   lambda path=path, arrays=arrays: files.write_npz(path, **arrays))
            written.append(path)
            for run in (Run(stage) for stage in trained):
                if not self.store.keeps_views(run, split):
                    continue
                # Made with the estimates; made afresh only where the crops dataset is open.
                if split in self.feed.crop_sources or self.store.has_views(run, split):
                    written.append(self._write_views(run, split, index))
                else:
                    logger.info("%s: no views of split %s to write (select the Tri-CPM runs, "
                                "--stages=...,tricpm, to make them)", run.name, split)
        return written

    def _write_views(self, run: Run, split: str, index: Mapping[str, np.ndarray]) -> Path:
        """``predictions/<split>.<stream>_views.npz``: ``run``'s views of ``split``, each frame
        named by its ``subject``, ``sequence`` and ``frame`` besides its ``row``."""
        made = self.store.views(run, split)
        path = self.workdir / "predictions" / f"{split}.{run.stage.writes}{VIEWS_SUFFIX}"

        def write() -> None:
            with np.load(made, allow_pickle=False) as npz:
                views = {k: npz[k] for k in npz.files}
            named = {k: index[k][views["row"]] for k in ("subject", "sequence", "frame")}
            files.write_npz(path, **named, **views)

        distributed.on_primary("views", write)
        return path


def _start_pipeline(config: ml_collections.ConfigDict, workdir: Path,
                    sources: Mapping[str, Sequence[Any]],
                    crop_sources: Mapping[str, Sequence[Any]] | None = None) -> _Pipeline:
    """The workdir's pipeline, after its fingerprint is checked and recorded. A setting that
    only the data can refuse (a validation take the training split lacks, too few takes for
    the folds) raises ValueError; a workdir that had no fingerprint is then left as it was."""
    fresh = not (workdir / tcworkdir.FILENAME).exists()
    every = {**sources, **{f"crops:{s}": c for s, c in (crop_sources or {}).items()}}
    fingerprint = tcworkdir.fingerprint(config, every)
    distributed.on_primary("fingerprint", lambda: tcworkdir.check_and_record(workdir, fingerprint))
    try:
        return _Pipeline(config, workdir, sources, crop_sources)
    except ValueError:
        if fresh and distributed.is_primary():
            shutil.rmtree(workdir / "cache", ignore_errors=True)
            (workdir / tcworkdir.FILENAME).unlink(missing_ok=True)
            if not any(workdir.iterdir()):
                workdir.rmdir()
        raise


@dataclasses.dataclass(frozen=True)
class TfdsSources:
    """``split → tfds.data_source(name, split)`` in ``data_dir``: the default source function,
    a plain object so that a run's own process (``--jobs``) can be handed it."""

    name: str
    data_dir: str

    def __call__(self, split: str) -> Sequence[Any]:
        return tcinput.open_source(self.name, split, self.data_dir)


def _open_pipeline(config: ml_collections.ConfigDict, workdir: Path, source_fn: SourceFn,
                   crops_source_fn: SourceFn, record_fingerprint: bool = True
                   ) -> tuple[_Pipeline, tuple[Stage, ...]]:
    """The workdir's pipeline and the selected runs' stages that its data can train."""
    sources = _open_sources(config, source_fn)
    selected = runnable_stages(parse_stages(config.stages),
                               tcinput.has_imu(sources[config.data.train_split][0]))
    crop_sources = ({s: crops_source_fn(s) for s in sources}
                    if any(stage.source.needs_crops for stage in selected) else None)
    if not record_fingerprint:  # a run's own process: the parent has checked it
        return _Pipeline(config, workdir, sources, crop_sources), selected
    return _start_pipeline(config, workdir, sources, crop_sources), selected


def _fit_run(pipe: _Pipeline, run: Run) -> dict[str, Any]:
    """Trains ``run`` (or reads back its result when it is trained)."""
    keys = tuple(jax.random.split(jax.random.key(pipe.config.seed), 3))  # init, data, loop
    task = dataclasses.replace(pipe.task(run.stage), name=run.name)  # for its logs
    return fit(task, pipe.data(run), pipe.train_config(run), run.directory(pipe.workdir),
               run.keys(keys), pipe.mesh)


@dataclasses.dataclass(frozen=True)
class RunPayload:
    """What a run's own process (``--jobs`` > 1, tcjax.training.concurrent_runs) needs to train
    it."""

    config: ml_collections.ConfigDict
    workdir: Path
    run_name: str
    source_fn: SourceFn
    crops_source_fn: SourceFn


def fit_run_in_process(payload: RunPayload) -> None:
    """Trains the payload's run in this process (tcjax.training.concurrent_runs' entry point), then
    writes its estimates: the workdir's pipeline opened again, its input estimates read from
    the workdir."""
    pipe, selected = _open_pipeline(payload.config, payload.workdir, payload.source_fn,
                                    payload.crops_source_fn, record_fingerprint=False)
    runs = {run.name: run for run in pipe.plan.runs_of(selected)}
    run = runs[payload.run_name]
    _fit_run(pipe, run)
    # Here, beside the other runs, rather than in the parent when a later run asks for them.
    pipe.store.run_estimates(run)


def _check_jobs(jobs: int, source_fn: SourceFn, crops_source_fn: SourceFn) -> None:
    """``jobs`` > 1 needs one CPU-only JAX process and source functions that pickle."""
    if jobs < 1:
        raise ValueError(f"jobs: expected at least 1, got {jobs}")
    if jobs == 1:
        return
    if jax.process_count() > 1:
        raise ValueError(f"jobs={jobs}: runs at once are for one process on CPU; with "
                         f"{jax.process_count()} JAX processes every process trains each run")
    if jax.default_backend() != "cpu":
        raise ValueError(f"jobs={jobs}: runs at once are for CPU cores; on "
                         f"{jax.default_backend()} they would share one device: use --jobs=1")
    for name, fn in (("source_fn", source_fn), ("crops_source_fn", crops_source_fn)):
        try:
            pickle.dumps(fn)
        except (pickle.PicklingError, AttributeError, TypeError) as e:
            raise ValueError(f"jobs={jobs}: {name} cannot be handed to a run's process "
                             f"({e}); give a module-level function or object") from e


def train_and_evaluate(
    config: ml_collections.ConfigDict,
    workdir: str | Path,
    source_fn: SourceFn | None = None,
    crops_source_fn: SourceFn | None = None,
    jobs: int = 1,
) -> dict[str, Any]:
    """Runs the runs of ``config.stages`` in order in ``workdir``; finished runs are skipped.

    ``source_fn(split)`` gives a split's random-access source of dataset examples; by default the
    tfds data source ``config.data.name`` in ``config.data.data_dir``; ``crops_source_fn``
    likewise the crops dataset's (``config.cpm.dataset``), opened only when the Tri-CPM runs
    are selected. ``jobs`` > 1 trains up to that many runs whose inputs are ready at once, each
    in its own process on its share of the CPU cores (tcjax.training.concurrent_runs; the same
    results). Nothing is written before
    the config, the dataset and the workdir's fingerprint have been checked (ValueError, or
    FileNotFoundError for a dataset that is not built). Returns (and writes to
    ``summary.json``) each run's best step and validation MPJPE (mm), and ``val_mpjpe_mm`` of
    the last run; writes the evaluation splits' predictions under ``predictions/`` (and, with
    the Tri-CPM runs, the CPM's per-view detections beside them).
    """
    workdir = Path(workdir)
    check_config(config)
    source_fn = source_fn or TfdsSources(config.data.name, str(config.data.data_dir))
    crops_source_fn = crops_source_fn or TfdsSources(config.cpm.dataset,
                                                     str(config.data.data_dir))
    _check_jobs(jobs, source_fn, crops_source_fn)
    pipe, selected = _open_pipeline(config, workdir, source_fn, crops_source_fn)
    summary_path = workdir / "summary.json"
    summary = _read_summary(summary_path)
    runs = pipe.plan.runs_of(selected)

    def save_summary() -> None:
        distributed.on_primary("summary", lambda: files.write_text(
            summary_path, json.dumps(summary, indent=2)))

    def record(run: Run, result: dict[str, Any]) -> None:
        summary["stages"][run.name] = result
        summary["val_mpjpe_mm"] = result["val_mpjpe_mm"]
        save_summary()

    if jobs == 1:
        for run in runs:
            record(run, _fit_run(pipe, run))
    else:
        concurrent_runs.train_concurrently(
            runs, stage_of=lambda run: run.stage.name, needs=pipe.plan.prerequisites(selected),
            steps_of=lambda run: pipe.train_config(run).num_steps, prepare=pipe.data,
            target=fit_run_in_process,
            payload=lambda run: RunPayload(config, workdir, run.name, source_fn,
                                           crops_source_fn),
            finished=lambda run: record(run, run_result(run.directory(workdir))),
            jobs=jobs)
        # In training order, with the last run's validation error, as one after another
        # would leave them (they finished in another order).
        if runs:
            ordered = {run.name: summary["stages"].pop(run.name) for run in runs}
            summary["stages"] = {**summary["stages"], **ordered}
            summary["val_mpjpe_mm"] = ordered[runs[-1].name]["val_mpjpe_mm"]
            save_summary()
    pipe.write_predictions()
    return summary
