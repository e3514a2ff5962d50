"""Evaluating a trained workdir: the paper's Table 3, extra metrics, its claims, and pictures.

    python -m tcjax.evaluate --workdir=work/demo [--out=results/demo] [--capture=data/synth] \
        [--config=experiments/demo.py] [--data_dir=data/tfds] [--nopictures] \
        [--bootstrap_resamples=2000] [--bootstrap_seed=0] [--split=pvh_cams2468/test]

Reads only files: the test predictions that ``tcjax.training.pipeline`` writes (and, for the
Tri-CPM pictures, the CPM's per-view detections it writes beside them), the dataset's examples
and the capture's videos for pictures. It scores the predictions
(``tcjax.evaluation.scoring``: which files, which frames, which subjects are seen), writes the
tables (``tcjax.evaluation.tables``) and draws the pictures (``tcjax.evaluation.figures``). Only the
scorer reads the ground truth; the frames shown in pictures are chosen by frame number.

``--split`` scores one evaluation split of the config (``predictions/<split>.npz``) instead of
``test``: under a camera protocol (experiments/cameras.py), ``pvh_cams2468/test`` is the same test
frames seen through the unseen cameras. Every table names the cameras its vision stream saw.

Writes into ``--out`` (default ``results/<workdir name>``):
  table.md, table.csv, metrics.json    Table 3 on the 21 joints, ``{stream: {column: mm}}``
  joints16/…                           the same three files on the 16-joint subset (EVAL_16)
  extra_metrics.json                   per stream MPJPE, root-relative and PA-MPJPE (mm) over
                                       seen, unseen and all frames, on 21 and 16 joints
  claims.json                          the paper's claims on unseen subjects, as measured:
                                       per claim both MPJPEs, margin_mm (baseline − stream),
                                       interval_mm (95 % t-interval over whole test takes)
                                       and its verdict (holds / fails / not resolved), the
                                       percentile bootstrap's beside it, takes, resamples
                                       (``tcjax.evaluation.scoring``'s docstring)
  evaluation.md                        all of the above as text: what this command prints
  per_joint_errors.png                 per-joint MPJPE bars of every stream
  error_over_time.png                  per-frame error along one unseen test sequence
  skeletons_on_frames.png              truth and estimate on camera frames (needs ``--capture``
                                       for the videos and the tfds dataset for the cameras)
  pvh_volume.png                       a PVH volume's max-projections with joints (needs the
                                       tfds dataset)
  tri_cpm_rejection.png                Tri-CPM's re-projection errors against the paper's
                                       sigmoid weight over the pictured test take (needs the
                                       Tri-CPM runs trained: the CPM's detections in
                                       ``predictions/<split>.tri_cpm_views.npz``)
  tri_cpm_views.png                    one frame's CPM detections on its views, kept ones
                                       green, rejected ones red (needs --capture too)
A picture this run could not make (no capture, no dataset) is removed if an earlier run left one,
so the folder shows one run; ``--nopictures`` makes none and leaves earlier ones alone.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from absl import app, flags
from ml_collections import config_flags

from tcjax.data import protocol, protocol_h36m
from tcjax.data.input import open_source
from tcjax.data.protocol import SEEN_SUBJECTS
from tcjax.evaluation import figures, scoring, table2, tables, tricpm_views
from tcjax.evaluation.scoring import Predictions, Scores
from tcjax.evaluation.tables import STREAM_NAMES
from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import Camera, num_cameras, scale_image
from tcjax.util import files

logger = logging.getLogger("tcjax.evaluate")  # not "__main__" under python -m

Source = Sequence[Mapping[str, Any]]
SourceFn = Callable[[str], Source]

DEFAULT_DATASET = "total_capture/pvh"
DEFAULT_DATA_DIR = "data/tfds"

ESTIMATE_PREFERENCE: tuple[str, ...] = ("fused", "pvh_tsp", "imu_tsp", "average", "pvh", "imu")
"""The stream drawn as "the estimate" in pictures: the first present."""

PICTURES: tuple[str, ...] = (
    "per_joint_errors.png",
    "error_over_time.png",
    "skeletons_on_frames.png",
    "pvh_volume.png",
    "tri_cpm_views.png",
    "tri_cpm_rejection.png",
)
# How close (metres) the capture's ground truth must be to the predictions' to trust the frames.
_GT_MATCH_M = 1e-3
_FRAMES_SHOWN = 3
_TRICPM_FRAMES = 60
_CAMERAS_SHOWN = 4


def views_label(cameras: Sequence[int] | None) -> str:
    """'cameras 1, 3, 5, 7': the views a table's vision stream used ('' when unknown)."""
    return "" if cameras is None else "cameras " + ", ".join(str(k) for k in cameras)


def format_evaluation(scores: Scores, workdir: Path, pictures: Sequence[Path],
                      split: str = "test") -> str:
    """The whole evaluation as Markdown: what the command prints and writes to ``evaluation.md``."""
    f = scores.extra["frames"]
    views = views_label(scores.extra.get("cameras"))
    on = f", {views}" if views else ""
    parts = [
        f"# Evaluation of {workdir}" + ("" if split == "test" else f", split {split}") + "\n",
        f"{f['scored']} of {f['total']} test frames scored ({f['seen']} of seen subjects "
        f"{scores.extra['seen_subjects']}, {f['unseen']} unseen)"
        + (f"; every column's vision stream saw {views}" if views else "") + ".\n",
    ]
    if scores.extra["missing_streams"]:
        parts.append("Not in the predictions, so not in the tables: "
                     + ", ".join(STREAM_NAMES[s] for s in scores.extra["missing_streams"])
                     + ".\n")
    parts += [f"## Table 3: MPJPE (mm), 21 joints{on}\n", tables.format_table(scores.table21)]
    if scores.table16:
        parts += [f"## MPJPE (mm), 16 joints{on}\n", tables.format_table(scores.table16)]
    parts += ["## Root-relative and PA-MPJPE, 21 joints\n",
              scoring.format_extra(scores.extra["joints21"])]
    parts.append(scoring.format_claims(scores.claims))
    if pictures:
        parts.append("Pictures:\n" + "".join(f"- {p}\n" for p in pictures))
    return "\n".join(parts)


# --- what the pictures show ----------------------------------------------------------------------


def shown_sequence(preds: Predictions) -> tuple[int, str]:
    """The (subject, sequence) the per-sequence pictures follow: the first unseen subject's first
    test sequence in Table 3's order (the first seen one when no subject is unseen)."""
    order = list(tables.TEST_SEQUENCES)
    keys = sorted({(int(s), str(q)) for s, q in zip(preds.subject_N, preds.sequence_N,
                                                     strict=True)},
                  key=lambda k: (k[0] in SEEN_SUBJECTS, k[0], order.index(k[1])))
    if keys[0][0] in SEEN_SUBJECTS:
        logger.info("no unseen subject among the test frames; pictures follow S%d %s", *keys[0])
    return keys[0]


def _sequence_frames(preds: Predictions, subject: int, sequence: str) -> Predictions:
    """The frames of one sequence, in ascending frame number."""
    rows = np.flatnonzero((preds.subject_N == subject) & (preds.sequence_N == sequence))
    return preds.subset(rows[np.argsort(preds.frame_N[rows], kind="stable")])


def _estimate_stream(preds: Predictions) -> str:
    return next(s for s in ESTIMATE_PREFERENCE if s in preds.streams)


def _spread(n: int, k: int) -> np.ndarray:
    """``min(k, n)`` indices spread evenly inside ``0..n-1`` (quantiles, ends excluded)."""
    k = min(k, n)
    return np.unique(np.floor((np.arange(k) + 1) * n / (k + 1)).astype(int))


# --- camera frames from the capture --------------------------------------------------------------


def _alignment_policy(gt_TxJx3: np.ndarray, frames_F: np.ndarray, truth_FxJx3: np.ndarray,
                      num_frames: int) -> str | None:
    """The ``tc.ALIGN_POLICIES`` entry under which the capture's ground truth ``gt_TxJx3`` holds
    ``truth_FxJx3`` at the aligned ``frames_F`` of a ``num_frames`` long sequence; None if none."""
    for name in tc.ALIGN_POLICIES:
        offset = 0 if name == "start" else len(gt_TxJx3) - num_frames
        rows = frames_F + offset
        if rows.min() >= 0 and rows.max() < len(gt_TxJx3) and np.allclose(
                gt_TxJx3[rows], truth_FxJx3, atol=_GT_MATCH_M):
            return name
    return None


def _cameras_for_video(cameras: Camera, height: int, width: int) -> Camera:
    """``cameras`` for video frames of ``height`` × ``width`` pixels: as they are when they
    describe that grid (a ``pvh`` dataset), rescaled when they describe a matte grid (a
    ``mattes`` dataset)."""
    if (cameras.height, cameras.width) == (height, width):
        return cameras
    return scale_image(cameras, width / cameras.width, height / cameras.height)


def capture_frames(
    capture_root: Path, subject: int, sequence: str, frames_F: np.ndarray,
    truth_FxJx3: np.ndarray, num_frames: int, cameras: Camera,
    camera_numbers: Sequence[int] | None = None, num_shown: int = _CAMERAS_SHOWN,
) -> tuple[np.ndarray, Camera, list[int]] | None:
    """Camera frames ``(F, C, H, W, 3)`` uint8 BGR of aligned ``frames_F`` of one sequence, the
    ``C`` stacked cameras that filmed them and their 1-based numbers; None (logged) when the
    capture lacks them.

    ``cameras``: the stacked cameras as the dataset's examples carry them
    (``protocol.cameras_from_example``), and ``camera_numbers`` their numbers in the capture
    (``protocol.camera_numbers``; default 1..C). The frames are :func:`capture_images`'.
    """
    numbers_C = (list(range(1, num_cameras(cameras) + 1)) if camera_numbers is None
                 else [int(k) for k in camera_numbers])
    if len(numbers_C) != num_cameras(cameras):
        raise ValueError(f"camera_numbers: expected {num_cameras(cameras)} numbers, one per "
                         f"camera, got {numbers_C}")
    got = capture_images(capture_root, subject, sequence, frames_F, truth_FxJx3, num_frames,
                         numbers_C, num_shown)
    if got is None:
        return None
    images_FxCxHxWx3, numbers = got
    shown = figures.camera_at(cameras, np.array([numbers_C.index(k) for k in numbers]))
    return (images_FxCxHxWx3, _cameras_for_video(shown, *images_FxCxHxWx3.shape[2:4]),
            numbers)


def capture_images(
    capture_root: Path, subject: int, sequence: str, frames_F: np.ndarray,
    truth_FxJx3: np.ndarray, num_frames: int, camera_numbers: Sequence[int],
    num_shown: int = _CAMERAS_SHOWN,
) -> tuple[np.ndarray, list[int]] | None:
    """Camera frames ``(F, C, H, W, 3)`` uint8 BGR of aligned ``frames_F`` of one sequence, from
    the videos of the first ``num_shown`` of ``camera_numbers`` (1-based) that the capture has,
    and those cameras' numbers; None (logged) when the capture lacks them.

    The dataset cut every stream to ``num_frames`` at its start or its end
    (``tc.align_streams``); which one is found by matching the capture's ground truth to
    ``truth_FxJx3`` (metres), which also catches a capture that is not the one the dataset was
    built from.
    """
    index = tc.index_capture(capture_root)
    try:
        entry = index.get(subject, sequence)
    except KeyError as e:
        logger.warning("no camera frames drawn: %s", e.args[0])
        return None
    if "gt_pos" not in entry.files:
        logger.warning("no camera frames drawn: %s has no ground truth", entry.directory)
        return None
    gt = tc.read_vicon_positions(entry.files["gt_pos"], allow_nan=True).joints_TxJx3
    policy = _alignment_policy(gt, frames_F, truth_FxJx3, num_frames)
    if policy is None:
        logger.warning("no camera frames drawn: the ground truth in %s does not match the "
                       "predictions' (is --capture the capture the dataset was built from?)",
                       entry.files["gt_pos"])
        return None
    numbers_C = [int(k) for k in camera_numbers]
    usable = [k for k in numbers_C if k in entry.videos]
    if not usable:
        logger.warning("no camera frames drawn: %s has no video of cameras %s",
                       entry.directory, numbers_C)
        return None
    numbers = usable[:num_shown]
    images = []
    for k in numbers:
        offset = 0 if policy == "start" else entry.frame_counts[f"cam{k}"] - num_frames
        # One frame per call: frames before it are only grabbed, and no more than one frame
        # of a (real, 1080p, minutes long) video is ever held.
        images.append(np.stack([tc.read_video(entry.videos[k], int(f), int(f) + 1)[0]
                                for f in frames_F + offset]))
    return np.stack(images, axis=1), numbers


# --- the dataset's examples ----------------------------------------------------------------------


def tfds_source_fn(name: str, data_dir: str | Path) -> SourceFn | None:
    """``split → tfds.data_source(name, split)`` in ``data_dir``; None when it is not built."""
    if not (Path(data_dir) / name).is_dir():
        logger.info("no skeleton or volume picture: dataset %s is not built in %s",
                    name, data_dir)
        return None
    return lambda split: open_source(name, split, str(data_dir))


def _dataset_example(source_fn: SourceFn, split: str, row: int, key: tuple[int, str, int]
                     ) -> Mapping[str, Any] | None:
    """The dataset example of one prediction row, None (logged) if it is not the same frame."""
    example = source_fn(split)[row]
    sequence = example["sequence"]
    sequence = sequence.decode() if isinstance(sequence, bytes) else str(sequence)
    found = (int(example["subject"]), sequence.lower(), int(example["frame"]))
    if found != key:
        logger.warning("no skeleton or volume picture: row %d of split %s is S%d %s #%d, the "
                       "predictions say S%d %s #%d (was the dataset rebuilt after training?)",
                       row, split, *found, *key)
        return None
    return example


# --- the pictures --------------------------------------------------------------------------------


def _draw_on_camera_frames(one: Predictions, estimate: str, capture_root: Path,
                           example: Mapping[str, Any] | None, out_dir: Path) -> Path | None:
    """``skeletons_on_frames.png`` of the sequence ``one`` with the cameras of ``example``;
    None (logged) when it cannot be drawn."""
    if example is None:
        logger.warning("no camera frames drawn: their cameras come from the dataset's examples, "
                       "and there is none for this frame (is the dataset built?)")
        return None
    subject, sequence = int(one.subject_N[0]), str(one.sequence_N[0])
    shown = _spread(len(one), _FRAMES_SHOWN)
    # The aligned length of the sequence: the test split holds all of its frames.
    got = capture_frames(capture_root, subject, sequence, one.frame_N[shown],
                         one.truth_NxJx3[shown], int(one.frame_N.max()) + 1,
                         protocol.cameras_from_example(example), protocol.camera_numbers(example))
    if got is None:
        return None
    images, cams, numbers = got
    path = figures.draw_skeletons_on_frames(
        images, cams, one.truth_NxJx3[shown], one.streams[estimate][shown],
        out_dir / "skeletons_on_frames.png",
        labels_F=[f"S{subject} {sequence} #{f} {STREAM_NAMES[estimate]}"
                  for f in one.frame_N[shown]],
        tile_width=360, camera_numbers=numbers)
    logger.info("skeletons drawn on cameras %s", numbers)
    return path


def _plot_volume(one: Predictions, mid: int, estimate: str, example: Mapping[str, Any],
                 label: str, out_dir: Path) -> Path | None:
    """``pvh_volume.png`` of frame ``mid`` of ``one``; None (logged) when the example has no
    volume."""
    if "volume" not in example:
        logger.warning("no volume picture: the dataset's examples have no 'volume' (config "
                       "mattes?); has %s", sorted(example))
        return None
    return figures.plot_volume_projections(
        np.asarray(example["volume"]), np.asarray(example["volume_centre"]),
        float(example["volume_extent"]), out_dir / "pvh_volume.png",
        one.truth_NxJx3[mid], one.streams[estimate][mid],
        title=f"PVH of {label} #{int(one.frame_N[mid])}, {STREAM_NAMES[estimate]} in red")


def _tricpm_pictures(one: Predictions, workdir: Path, capture_root: Path | None,
                     out_dir: Path) -> list[Path]:
    """``tri_cpm_rejection.png`` (re-projection errors against the sigmoid weight over the
    shown sequence) and ``tri_cpm_views.png`` (one frame's detections on its views, kept and
    rejected), from the CPM's views that training wrote (tcjax.evaluation.tricpm_views); none
    (logged when the predictions have the Tri-CPM stream) when there are none."""
    path = tricpm_views.views_path(workdir, str(one.split_N[0]))
    if not path.is_file():
        if "tri_cpm" in one.streams:
            logger.warning("no Tri-CPM picture: %s is missing (a workdir trained before it was "
                           "written: rerun python -m tcjax.main on it to write it)", path)
        return []
    views = tricpm_views.read_views(path)
    subject, sequence = int(one.subject_N[0]), str(one.sequence_N[0])
    rows = views.rows_of(subject, sequence, one.frame_N)
    # At most _TRICPM_FRAMES frames of the take, spread over it: one scatter stays readable.
    rows = rows[_spread(len(rows), _TRICPM_FRAMES)] if len(rows) > _TRICPM_FRAMES else rows
    if not len(rows):
        logger.warning("no Tri-CPM picture: the crops dataset has no frame of S%d %s",
                       subject, sequence)
        return []
    made = [figures.plot_rejection(
        views.reprojection_px_FxJxC[rows], views.weights_FxJxC[rows], views.a, views.b,
        out_dir / "tri_cpm_rejection.png",
        title=f"Tri-CPM: re-projection error against the sigmoid weight, S{subject} {sequence}")]
    mid = int(rows[len(rows) // 2])
    frame = int(views.frame_F[mid])
    if capture_root is not None:
        truth = one.truth_NxJx3[list(one.frame_N).index(frame)][None]
        got = capture_images(capture_root, subject, sequence, np.array([frame]), truth,
                             int(one.frame_N.max()) + 1, views.camera_numbers, num_shown=8)
        if got is not None:
            images, numbers = got
            shown = [views.camera_numbers.index(k) for k in numbers]
            found = views.detections_FxCxJx3[mid, shown]
            inliers = views.inliers_FxJxC[mid].swapaxes(0, 1)[shown]
            made.append(figures.draw_detections_on_frames(
                images[0], found[..., :2], found[..., 2], inliers,
                out_dir / "tri_cpm_views.png",
                labels_C=[f"S{subject} {sequence} #{frame} cam {k}" if i == 0 else f"cam {k}"
                          for i, k in enumerate(numbers)]))
    return made


def _remove_stale_pictures(out_dir: Path, made: Sequence[Path]) -> None:
    for name in PICTURES:
        stale = out_dir / name
        if stale not in made and stale.exists():
            logger.info("removing %s, left by an earlier run (not made this time)", stale)
            stale.unlink()


def make_pictures(
    preds: Predictions,
    out_dir: Path,
    capture_root: Path | None = None,
    source_fn: SourceFn | None = None,
    workdir: Path | None = None,
) -> list[Path]:
    """Writes the pictures of the module docstring for the scored frames ``preds``; returns their
    paths. A picture that cannot be made (no capture, no dataset) is logged and skipped. The
    Tri-CPM pictures need the ``workdir`` whose predictions they are, with the CPM's views
    (tcjax.evaluation.tricpm_views)."""
    paths: list[Path | None] = [figures.plot_per_joint_errors(
        preds.streams, preds.truth_NxJx3, out_dir / "per_joint_errors.png",
        title=f"Per-joint MPJPE over {len(preds)} test frames")]
    subject, sequence = shown_sequence(preds)
    label = f"S{subject} {sequence} ({'seen' if subject in SEEN_SUBJECTS else 'unseen'})"
    one = _sequence_frames(preds, subject, sequence)
    paths.append(figures.plot_error_over_time(
        one.streams, one.truth_NxJx3, out_dir / "error_over_time.png", one.frame_N,
        title=f"Error over time, {label}"))
    estimate = _estimate_stream(preds)
    mid = len(one) // 2
    example = None if source_fn is None else _dataset_example(
        source_fn, str(one.split_N[mid]), int(one.row_N[mid]),
        (subject, sequence, int(one.frame_N[mid])))
    if capture_root is not None:
        paths.append(_draw_on_camera_frames(one, estimate, capture_root, example, out_dir))
    if example is not None:
        paths.append(_plot_volume(one, mid, estimate, example, label, out_dir))
    if workdir is not None:
        paths += _tricpm_pictures(one, workdir, capture_root, out_dir)
    made = [p for p in paths if p is not None]
    _remove_stale_pictures(out_dir, made)
    return made


# --- the whole evaluation ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ActionScores:
    """Table 2 of an action dataset (Human3.6M): the table, its claims, the frames scored."""

    table: tables.Table
    claims: dict[str, Any]
    frames: dict[str, int]


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What ``evaluate`` wrote: the scores, the files by name, the pictures, the printed text."""

    scores: Scores | ActionScores
    files: dict[str, Path]
    pictures: list[Path]
    text: str


def evaluate(
    workdir: str | Path,
    out_dir: str | Path | None = None,
    capture_root: str | Path | None = None,
    source_fn: SourceFn | None = None,
    pictures: bool = True,
    resamples: int = scoring.BOOTSTRAP_RESAMPLES,
    seed: int = scoring.BOOTSTRAP_SEED,
    split: str | None = None,
) -> Evaluation:
    """Scores the test predictions of ``workdir`` and writes tables and pictures to ``out_dir``
    (default ``results/<workdir name>``); see the module docstring.

    ``capture_root``: the TotalCapture layout the dataset was built from, for skeletons on camera
    frames; ``source_fn(split)``: the dataset's random-access source, for the cameras of those
    frames and the PVH picture. Either may be None, and the pictures that need it are skipped.
    ``pictures=False`` makes none (the tables alone take a fraction of the time), and leaves the
    pictures of earlier runs in place. ``resamples``, ``seed``: the claims' bootstrap.
    Raises FileNotFoundError naming the path when ``workdir`` holds no test predictions.
    """
    workdir = Path(workdir)
    out = Path(out_dir) if out_dir is not None else Path("results") / workdir.resolve().name
    found = scoring.prediction_files(workdir, split)
    if len(found) == 1:
        (name, path), = found.items()
        arrays, _ = scoring.read_predictions_file(path)
        if "action" in arrays:
            return evaluate_actions(arrays, workdir, out, pictures, resamples, seed, name)
    scores = scoring.score(scoring.load_predictions(workdir, split), resamples, seed)
    made = make_pictures(scores.frames, out,
                         None if capture_root is None else Path(capture_root),
                         source_fn, workdir) if pictures else []
    text = format_evaluation(scores, workdir, made, split or "test")
    written = {"extra_metrics.json": files.write_json(out / "extra_metrics.json", scores.extra),
               "claims.json": files.write_json(out / "claims.json", scores.claims),
               "evaluation.md": files.write_text(out / "evaluation.md", text)}
    if scores.table16:
        written |= {f"joints16/{n}": p
                    for n, p in tables.write_tables(scores.table16, out / "joints16").items()}
    # metrics.json last: its presence marks a finished evaluation (the Makefile's stamp).
    written |= tables.write_tables(scores.table21, out)
    return Evaluation(scores, written, made, text)


def evaluate_actions(arrays: Mapping[str, np.ndarray], workdir: Path, out: Path,
                     pictures: bool = True, resamples: int = scoring.BOOTSTRAP_RESAMPLES,
                     seed: int = scoring.BOOTSTRAP_SEED, split: str = "test") -> Evaluation:
    """Table 2 (``tcjax.evaluation.table2``) of an action dataset's predictions file ``arrays``
    (Human3.6M: per frame its ``action``), its claims and two pictures (per-joint errors, the error
    over one test take), written to ``out`` as ``evaluate``'s files are; frames where the truth or a
    stream is not finite are left out (counted)."""
    present = {s: arrays[s].astype(np.float64) for s in tables.STREAMS if s in arrays}
    if not present:
        raise ValueError(f"{workdir}: the {split} predictions hold no stream of {tables.STREAMS}")
    truth = arrays["joints"].astype(np.float64)
    keep = np.all(np.isfinite(truth), axis=(1, 2))
    for a in present.values():
        keep &= np.all(np.isfinite(a), axis=(1, 2))
    if not keep.any():
        raise ValueError(f"{workdir}: no {split} frame has finite truth and streams")
    streams = {s: a[keep] for s, a in present.items()}
    truth, actions = truth[keep], arrays["action"][keep].astype(str)
    subjects, takes = arrays["subject"][keep], arrays["sequence"][keep].astype(str)
    frames = {"scored": int(keep.sum()), "total": len(keep)}
    scores = ActionScores(
        table2.action_table(streams, truth, actions),
        table2.claims(streams, truth, scoring.take_labels(subjects, takes), resamples, seed),
        frames)
    made = []
    if pictures:
        made.append(figures.plot_per_joint_errors(
            streams, truth, out / "per_joint_errors.png",
            joint_names=(protocol_h36m.H36M_17.names
                         if truth.shape[1] == protocol_h36m.NUM_JOINTS
                         else [f"joint {j}" for j in range(truth.shape[1])]),
            title=f"Per-joint MPJPE over {frames['scored']} test frames"))
        subject, take = int(subjects[0]), str(takes[0])
        rows = np.flatnonzero((subjects == subject) & (takes == take))
        rows = rows[np.argsort(arrays["frame"][keep][rows], kind="stable")]
        made.append(figures.plot_error_over_time(
            {s: a[rows] for s, a in streams.items()}, truth[rows], out / "error_over_time.png",
            arrays["frame"][keep][rows], title=f"Error over time, S{subject} {take}"))
    text = "\n".join([
        f"# Evaluation of {workdir}" + ("" if split == "test" else f", split {split}") + "\n",
        f"{frames['scored']} of {frames['total']} test frames scored.\n",
        f"## Table 2: MPJPE (mm) per action, {truth.shape[1]} joints; the paper's rows "
        "as printed\n",
        tables.format_table(scores.table, table2.COLUMNS, table2.HEADERS, table2.PAPER),
        scoring.format_claims(scores.claims),
        *(["Pictures:\n" + "".join(f"- {p}\n" for p in made)] if made else []),
    ])
    written = {"claims.json": files.write_json(out / "claims.json", scores.claims),
               "evaluation.md": files.write_text(out / "evaluation.md", text)}
    # metrics.json last: its presence marks a finished evaluation (the Makefile's stamp).
    written |= tables.write_tables(scores.table, out, table2.COLUMNS, table2.HEADERS,
                                   table2.PAPER)
    return Evaluation(scores, written, made, text)


# --- the command line ----------------------------------------------------------------------------


def define_flags(flag_values: flags.FlagValues = flags.FLAGS,
                 sys_argv: Sequence[str] | None = None) -> None:
    """Defines the command's flags on ``flag_values``; ``sys_argv``: the argv they will parse, for
    the config flag's overrides (default ``sys.argv``)."""
    flags.DEFINE_string("workdir", None, "Training workdir holding predictions/.",
                        flag_values=flag_values, required=True)
    flags.DEFINE_string("out", None, "Output folder; default results/<workdir name>.",
                        flag_values=flag_values)
    flags.DEFINE_string("capture", None, "TotalCapture-layout root the dataset was built from, "
                        "to draw skeletons on its camera frames.", flag_values=flag_values)
    config_flags.DEFINE_config_file(
        "config", None, "The experiment config the workdir was trained with; its data.name and "
        "data.data_dir locate the dataset for the skeleton and PVH pictures.",
        flag_values=flag_values, sys_argv=None if sys_argv is None else list(sys_argv))
    flags.DEFINE_string("data_dir", None, f"tfds data dir; default the config's, else "
                        f"{DEFAULT_DATA_DIR}.", flag_values=flag_values)
    flags.DEFINE_bool("pictures", True, "Draw the pictures (--nopictures: the tables only).",
                      flag_values=flag_values)
    flags.DEFINE_integer("bootstrap_resamples", scoring.BOOTSTRAP_RESAMPLES,
                         "Bootstrap resamples (of whole test takes) behind each claim's "
                         "interval.", lower_bound=1, flag_values=flag_values)
    flags.DEFINE_integer("bootstrap_seed", scoring.BOOTSTRAP_SEED,
                         "Seed of the claims' bootstrap.", flag_values=flag_values)
    flags.DEFINE_string("split", None, "The evaluation split to score (one of the config's "
                        "data.eval_splits, e.g. pvh_cams2468/test); default test, else its "
                        "seen/unseen halves.", flag_values=flag_values)


def _evaluate_flags(flag_values: flags.FlagValues) -> int:
    """The evaluation the parsed ``flag_values`` ask for; prints it; returns the exit code: 1 with
    one line naming the problem when the workdir holds no predictions or the data is bad."""
    config = flag_values["config"].value
    name = config.data.name if config is not None else DEFAULT_DATASET
    data_dir = flag_values["data_dir"].value or (config.data.data_dir if config is not None
                                                 else DEFAULT_DATA_DIR)
    draw = flag_values["pictures"].value
    try:
        result = evaluate(flag_values["workdir"].value, flag_values["out"].value,
                          flag_values["capture"].value,
                          tfds_source_fn(name, data_dir) if draw else None, draw,
                          flag_values["bootstrap_resamples"].value,
                          flag_values["bootstrap_seed"].value, flag_values["split"].value)
    except (FileNotFoundError, ValueError) as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 1
    print(result.text)
    # On stderr: `make eval` discards the text above (it prints evaluation.md itself).
    print(f"evaluate: {len(result.files)} files and {len(result.pictures)} pictures written to "
          f"{result.files['metrics.json'].parent}", file=sys.stderr)
    return 0


def main(argv: Sequence[str]) -> int:
    """absl.app's main: evaluates as the flags (module docstring) say; returns the exit code."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {list(argv[1:])}")
    return _evaluate_flags(flags.FLAGS)


def run(argv: Sequence[str]) -> int:
    """The command line as a call: ``argv`` (program name first, as ``sys.argv``) is parsed into
    flags of its own, so that it runs beside ``tcjax.main``'s or ``tcjax.sweep``'s flags of the
    same names in one process (tests, notebooks). Logs at INFO; a bad flag is one line naming it
    (code 2); then as ``main``."""
    flag_values = flags.FlagValues()
    define_flags(flag_values, sys_argv=argv)
    try:
        rest = flag_values(list(argv))
    except flags.Error as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 2
    if len(rest) > 1:
        print(f"evaluate: unexpected arguments: {rest[1:]}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return _evaluate_flags(flag_values)


if __name__ == "__main__":
    define_flags()
    app.run(main)
