"""Where every stream's per-frame estimates live, and how they are read, made once and written.

A stream (tcjax.training.stages.Stream) is world joints ``(N, J, 3)`` metres on each split:

  imu        the FK solve of the IMU readings at the volume centre, cached in the frame cache
             as ``imu_at_<placement>[_spine_<spine>].npy``; for ``imu.placement`` ``vision``
             moved onto the ``pvh`` stream (tcjax.streams.imu.place_on_vision).
  mean_pose  the training rows' mean of ``joints − centre`` (``<workdir>/mean_pose.npy``)
             placed at each frame's volume centre.
  the others the estimates of the best checkpoint of the run that writes them, on the rows of
             :meth:`tcjax.training.run_plan.RunPlan.estimate_rows`: on the training split of
             a cross-fitted stage out of fold (each training row from the fold run that did
             not train on it, the validation rows from the full run).

A run's estimates live in its own directory, ``<run>/estimates/<split>.step<N>.npy`` (NaN in
the rows it does not predict), so that deleting a run to retrain it takes them along, and named
by the checkpoint's step, so that a run trained further never hands on stale ones. A stage whose
records hold a frame's views (tcjax.training.records.Source.CROPS) also keeps, from its full run
on each evaluation split, ``<run>/estimates/<split>.step<N>.views.npz``: the frames' rows
(``row``) and their views (tcjax.training.tricpm_views), the camera numbers and the sigmoid's
``a``, ``b``. Both are made once, by the ``predict`` function the store is given, in one pass,
and read back after; views missing beside existing estimates (a workdir trained before views
were kept) are made when asked for (:meth:`StreamStore.views`), not for the estimates alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path

import numpy as np

from tcjax.data import input as tcinput
from tcjax.streams import imu
from tcjax.training import distributed
from tcjax.training.run_plan import Run, RunPlan
from tcjax.training.stages import WRITERS, Stage, Stream
from tcjax.training.trainer import best_step
from tcjax.util import files

PerSplit = dict[str, tcinput.NpyArray | np.ndarray]
"""One stream's per-frame world estimates ``(N, J, 3)`` on each split."""

MEAN_POSE_FILE = "mean_pose.npy"


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A run's estimates of one split: ``world`` ``(N, J, 3)`` float32 metres, NaN in the rows
    not predicted; ``views``, when asked for, the arrays of the views file (module
    docstring)."""

    world: np.ndarray
    views: Mapping[str, np.ndarray] | None = None


Predict = Callable[[Run, Mapping[str, np.ndarray | None], Sequence[PerSplit], Collection[str]],
                   Mapping[str, Estimate]]
"""``predict(run, rows, inputs, views)``: ``run``'s best checkpoint's :class:`Estimate` of each
split of ``rows`` (its rows; None: all), ``inputs`` the streams its stage reads, with views on
the splits ``views`` names."""


def estimates_path(run_dir: Path, split: str, step: int) -> Path:
    """Where a run's per-frame estimates of ``split`` from its checkpoint ``step`` live."""
    return run_dir / "estimates" / f"{split}.step{step}.npy"


def views_path(run_dir: Path, split: str, step: int) -> Path:
    """Where a run's views of ``split`` from its checkpoint ``step`` live."""
    return run_dir / "estimates" / f"{split}.step{step}.views.npz"


def _remove_stale(path: Path, suffix: str) -> None:
    """Deletes the files beside ``path`` of the same split and other steps (``<split>.step*``
    + ``suffix``)."""
    split = path.name.rsplit(".step", 1)[0]
    for stale in path.parent.glob(f"{split}.step*{suffix}"):
        if stale != path:
            stale.unlink()


def training_mean_pose(joints_NxJx3: np.ndarray, centre_Nx3: np.ndarray, rows: np.ndarray
                       ) -> np.ndarray:
    """The mean pose ``(J, 3)`` float64, metres: the mean of ``joints − centre`` over the frames
    ``rows`` whose ground truth and volume centre are finite; ValueError when none is."""
    joints, centre = np.asarray(joints_NxJx3)[rows], np.asarray(centre_Nx3)[rows]
    finite = np.isfinite(joints).all(axis=(1, 2)) & np.isfinite(centre).all(axis=1)
    if not finite.any():
        raise ValueError(f"no training frame of {len(rows)} has finite ground truth and centre: "
                         "the mean pose is undefined")
    return (joints[finite].astype(np.float64) - centre[finite, None, :]).mean(axis=0)


def place_mean_pose(mean_Jx3: np.ndarray, centre_Nx3: np.ndarray) -> np.ndarray:
    """The stream ``mean_pose`` ``(N, J, 3)`` float32, world metres: the mean pose at each frame's
    volume centre."""
    return (np.asarray(centre_Nx3, np.float64)[:, None, :] + mean_Jx3).astype(np.float32)


class StreamStore:
    """Every stream of one workdir on each split, read from its files or made once (module
    docstring).

    Args:
      workdir: the workdir; runs' directories and ``mean_pose.npy`` lie in it.
      frames: split → its frame cache (every split the config reads).
      plan: which rows each run predicts and trains on.
      imu_placement, imu_spine: ``config.imu.placement`` and ``config.imu.spine``.
      predict: makes a run's missing estimates (:data:`Predict`).
    """

    def __init__(self, workdir: Path, frames: Mapping[str, tcinput.FrameArrays], plan: RunPlan,
                 imu_placement: str, imu_spine: str, predict: Predict):
        self.workdir = workdir
        self.frames = dict(frames)
        self.plan = plan
        self.imu_placement, self.imu_spine = imu_placement, imu_spine
        self.predict = predict
        self._streams: dict[Stream, PerSplit] = {}

    def stream(self, stream: Stream) -> PerSplit:
        """Per-frame world estimates ``(N, J, 3)`` of ``stream`` on every split it has, made once.

        A trained stream needs the runs that write it trained (FileNotFoundError naming the
        run otherwise).
        """
        if stream not in self._streams:
            if stream is Stream.IMU:
                self._streams[stream] = self._imu_stream()
            elif stream is Stream.MEAN_POSE:
                self._streams[stream] = self._mean_pose_stream()
            else:
                self._streams[stream] = self._trained_stream(WRITERS[stream])
        return self._streams[stream]

    def keeps_views(self, run: Run, split: str) -> bool:
        """Whether ``run`` keeps its views of ``split``: the full run of a stage whose records
        hold views, on an evaluation split."""
        return (run.stage.source.has_views and run.fold is None
                and split in self.plan.eval_splits)

    def _best_step(self, run: Run) -> int:
        step = best_step(run.directory(self.workdir))
        if step is None:
            raise FileNotFoundError(f"{run.name}: no checkpoint in "
                                    f"{run.directory(self.workdir)}; run that stage first "
                                    "(--stages)")
        return step

    def run_estimates(self, run: Run) -> dict[str, tcinput.NpyArray]:
        """``run``'s best checkpoint's estimates on each split of its estimate rows (NaN in the
        others): read from its directory, or made and written there (with its views, where it
        keeps them) when missing."""
        directory, step = run.directory(self.workdir), self._best_step(run)
        paths = {s: estimates_path(directory, s, step) for s in self.plan.estimate_rows(run)}
        there = distributed.primary_says([p.exists() for p in paths.values()])
        self._make(run, [s for s, ok in zip(paths, there, strict=True) if not ok])
        return {s: tcinput.NpyArray(p) for s, p in paths.items()}

    def has_views(self, run: Run, split: str) -> bool:
        """Whether ``run``'s views of ``split`` from its best checkpoint are in its directory."""
        path = views_path(run.directory(self.workdir), split, self._best_step(run))
        return bool(distributed.primary_says([path.exists()])[0])

    def views(self, run: Run, split: str) -> Path:
        """The file of ``run``'s views of ``split``; made (with the split's estimates, written
        again) when missing, as in a workdir trained before views were kept."""
        if not self.keeps_views(run, split):
            raise ValueError(f"{run.name}: keeps no views of split {split}")
        if not self.has_views(run, split):
            self._make(run, [split])
        return views_path(run.directory(self.workdir), split, self._best_step(run))

    def _make(self, run: Run, splits: Sequence[str]) -> None:
        """Predicts ``run``'s estimates of ``splits`` (with its views, where it keeps them) and
        writes them, removing those of other steps."""
        if not splits:
            return
        inputs = [self.stream(read) for read in run.stage.reads]
        directory, step = run.directory(self.workdir), self._best_step(run)
        rows = self.plan.estimate_rows(run)
        views = [s for s in splits if self.keeps_views(run, s)]
        made = self.predict(run, {s: rows[s] for s in splits}, inputs, views)
        for split in splits:

            def write(split=split, estimate=made[split]) -> None:
                path = estimates_path(directory, split, step)
                files.write_npy(path, estimate.world)
                _remove_stale(path, ".npy")
                if split in views:
                    path = views_path(directory, split, step)
                    files.write_npz(path, **estimate.views)
                    _remove_stale(path, ".views.npz")

            distributed.on_primary(f"{run.name} estimates", write)

    def _trained_stream(self, stage: Stage) -> PerSplit:
        """The stream on the evaluation splits and, when a later input reads it, the training
        split: the full run's predictions, out-of-fold on the training takes if cross-fitted
        (else in-sample there)."""
        streams = self.run_estimates(Run(stage))
        if not self.plan.cross_fitted(stage):
            return streams
        train = self.plan.train_split
        out_of_fold = np.array(streams[train][:])
        for k in range(self.plan.num_folds):
            fold_rows = self.plan.fold_rows(k)
            out_of_fold[fold_rows] = self.run_estimates(Run(stage, k))[train][fold_rows]
        return {**streams, train: out_of_fold}

    def _imu_stream(self) -> PerSplit:
        """The FK solve at the volume centre (cached in the frame cache per placement), or,
        for ``vision``, moved onto the ``pvh`` stream (tcjax.streams.imu.place_on_vision)."""
        placement, spine = self.imu_placement, self.imu_spine
        at_centre = "joint_mean" if placement == "vision" else placement
        key = f"imu_at_{at_centre}" + ("" if spine == "fixed" else f"_spine_{spine}")

        def solve() -> None:
            for frames in self.frames.values():
                if not frames.has(key):
                    frames.put(key, imu.imu_estimates(frames, placement=at_centre, spine=spine))

        distributed.on_primary("imu_estimates", solve)
        streams = {s: frames[key] for s, frames in self.frames.items()}
        if placement != "vision":
            return streams
        vision = self.stream(Stream.PVH)
        return {s: imu.place_on_vision(streams[s][:], vision[s][:]) for s in self.frames}

    def _mean_pose_stream(self) -> dict[str, np.ndarray]:
        """The mean pose over the training rows (never validation or evaluation frames), written
        to ``<workdir>/mean_pose.npy``, placed at each frame's centre on every split."""
        train = self.frames[self.plan.train_split]
        mean = training_mean_pose(train["joints"][:], train["centre"][:], self.plan.train_rows)
        distributed.on_primary("mean_pose", lambda: files.write_npy(
            self.workdir / MEAN_POSE_FILE, mean.astype(np.float32)))
        return {s: place_mean_pose(mean, frames["centre"][:]) for s, frames in self.frames.items()}
