"""Scoring a trained workdir: the paper's Table 3, extra metrics, its claims, and pictures.

    python -m tcjax.evaluate --workdir=work/demo [--out=results/demo] [--capture=data/synth] \
        [--config=experiments/demo.py] [--data_dir=data/tfds] [--nopictures]

Reads the test predictions that ``tcjax.train`` writes, ``<workdir>/predictions/test.npz`` (else
``test_seen.npz`` and ``test_unseen.npz`` together): per frame ``subject``, ``sequence``, ``frame``,
the ground truth ``joints`` and one array per trained stream (``report.STREAMS``), world metres.
A stream whose stage was not trained is absent from the file; it is left out of every table and
picture, with a logged line naming the stage to train.

Scored frames: those where the truth and every present stream are finite (a lost IMU frame has no
FK estimate); all streams are scored on the same frames, so rows compare. The frames left out are
counted in the log and in ``extra_metrics.json``. Seen subjects are the protocol's ``test_seen``
ones (``tcjax.dataset.PROTOCOL``); the others are unseen. Only the scorer (``tcjax.metrics`` via
``tcjax.report``) reads the ground truth; the frames shown in pictures are chosen by frame number.

Writes into ``--out`` (default ``results/<workdir name>``):
  table.md, table.csv, metrics.json    Table 3 on the 21 joints, ``{stream: {column: mm}}``
  joints16/…                           the same three files on the 16-joint subset (EVAL_16)
  extra_metrics.json                   per stream MPJPE, root-relative and PA-MPJPE (mm) over
                                       seen, unseen and all frames, on 21 and 16 joints
  claims.json                          the paper's claims on unseen subjects, as measured
  evaluation.md                        all of the above as text: what this command prints
  per_joint_errors.png                 per-joint MPJPE bars of every stream
  error_over_time.png                  per-frame error along one unseen test sequence
  skeletons_on_frames.png              truth and estimate on camera frames (needs ``--capture``)
  pvh_volume.png                       a PVH volume's max-projections with joints (needs the
                                       tfds dataset)
A picture this run could not make (no capture, no dataset) is removed if an earlier run left one,
so the folder shows one run; ``--nopictures`` makes none and leaves earlier ones alone.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tcjax import metrics, report
from tcjax.cameras import Camera, stack_cameras
from tcjax.dataset import PROTOCOL
from tcjax.formats import totalcapture as tc
from tcjax.skeleton import EVAL_16, TOTALCAPTURE_21

logger = logging.getLogger("tcjax.evaluate")  # not "__main__" under python -m

Source = Sequence[Mapping[str, Any]]
SourceFn = Callable[[str], Source]

DEFAULT_DATASET = "total_capture/pvh"
DEFAULT_DATA_DIR = "data/tfds"
TEST_SPLITS: tuple[str, ...] = ("test_seen", "test_unseen")
"""Read together when ``predictions/test.npz`` (their union) is absent."""

SEEN_SUBJECTS: tuple[int, ...] = tuple(PROTOCOL["test_seen"][0])
STAGE_OF_STREAM: Mapping[str, str] = {
    "pvh": "pvh",
    "pvh_tsp": "lstm",
    "imu": "none (the FK solve needs no training)",
    "imu_tsp": "lstm",
    "average": "lstm",
    "fused": "fusion",
}
"""The training stage (``--stages``) that makes each stream."""

CLAIMS: tuple[tuple[str, str], ...] = (
    ("pvh_tsp", "pvh"),
    ("imu_tsp", "imu"),
    ("fused", "pvh_tsp"),
    ("fused", "imu_tsp"),
    ("fused", "average"),
)
"""The paper's claims (§5 of issue 6) as (stream, baseline): stream has the lower unseen MPJPE."""

ESTIMATE_PREFERENCE: tuple[str, ...] = ("fused", "pvh_tsp", "imu_tsp", "average", "pvh", "imu")
"""The stream drawn as "the estimate" in pictures: the first present."""

PICTURES: tuple[str, ...] = (
    "per_joint_errors.png",
    "error_over_time.png",
    "skeletons_on_frames.png",
    "pvh_volume.png",
)
GROUPS: tuple[str, ...] = ("seen", "unseen", "all")
EXTRA_METRICS: Mapping[str, Callable[[np.ndarray, np.ndarray], float]] = {
    "mpjpe": metrics.mpjpe,
    "root_relative_mpjpe": metrics.root_relative_mpjpe,
    "pa_mpjpe": metrics.pa_mpjpe,
}
EXTRA_NAMES: Mapping[str, str] = {
    "mpjpe": "MPJPE",
    "root_relative_mpjpe": "root-rel.",
    "pa_mpjpe": "PA-MPJPE",
}
# How close (metres) the capture's ground truth must be to the predictions' to trust the frames.
_GT_MATCH_M = 1e-3
_FRAMES_SHOWN = 3
_CAMERAS_SHOWN = 4


# --- predictions ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Predictions:
    """The test frames of a workdir, in file order (``N`` frames).

    Attributes:
      subject_N, sequence_N, frame_N: which frame each row is (int, lower-case str, int).
      truth_NxJx3: ground truth, world metres.
      streams: ``{stream: (N, J, 3) world metres}`` in ``report.STREAMS`` order, present ones only.
      split_N, row_N: the tfds split and the row in it that each frame came from.
      missing: the streams of ``report.STREAMS`` absent from the files.
    """

    subject_N: np.ndarray
    sequence_N: np.ndarray
    frame_N: np.ndarray
    truth_NxJx3: np.ndarray
    streams: dict[str, np.ndarray]
    split_N: np.ndarray
    row_N: np.ndarray
    missing: tuple[str, ...]

    def subset(self, mask_N: np.ndarray) -> Predictions:
        """The rows where ``mask_N`` is True (or at the integer indices it holds)."""
        return dataclasses.replace(
            self,
            subject_N=self.subject_N[mask_N],
            sequence_N=self.sequence_N[mask_N],
            frame_N=self.frame_N[mask_N],
            truth_NxJx3=self.truth_NxJx3[mask_N],
            streams={s: a[mask_N] for s, a in self.streams.items()},
            split_N=self.split_N[mask_N],
            row_N=self.row_N[mask_N],
        )

    def __len__(self) -> int:
        return len(self.frame_N)


def prediction_files(workdir: Path) -> dict[str, Path]:
    """``{split: path}`` of the test predictions in ``workdir``: ``test``, else the seen/unseen
    halves. FileNotFoundError naming the paths looked for when there are none."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        raise FileNotFoundError(f"workdir {workdir}: no such directory")
    directory = workdir / "predictions"
    union = directory / "test.npz"
    if union.is_file():
        return {"test": union}
    halves = {s: directory / f"{s}.npz" for s in TEST_SPLITS}
    found = {s: p for s, p in halves.items() if p.is_file()}
    if not found:
        raise FileNotFoundError(
            f"workdir {workdir}: no test predictions: none of {union}, "
            f"{', '.join(str(p) for p in halves.values())}. Train first "
            f"(python -m tcjax.main --config=... --workdir={workdir}; data.eval_splits must "
            "include test)"
        )
    if len(found) < len(halves):
        logger.warning("only %s found: the table covers those subjects alone",
                       ", ".join(map(str, found.values())))
    return found


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], int]:
    """The arrays of one predictions file, checked; and its frame count."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key in ("subject", "sequence", "frame", "joints"):
        if key not in arrays:
            raise ValueError(f"{path}: missing array {key!r}; has {sorted(arrays)}")
    truth = arrays["joints"]
    if truth.ndim != 3 or truth.shape[2] != 3:
        raise ValueError(f"{path}: joints: expected shape (N, J, 3), got {truth.shape}")
    n = truth.shape[0]
    for key in ("subject", "sequence", "frame"):
        if arrays[key].shape != (n,):
            raise ValueError(f"{path}: {key}: expected shape ({n},), got {arrays[key].shape}")
    for stream in report.STREAMS:
        if stream in arrays and arrays[stream].shape != truth.shape:
            raise ValueError(
                f"{path}: {stream}: expected shape {truth.shape} (as joints), "
                f"got {arrays[stream].shape}"
            )
    if n == 0:
        raise ValueError(f"{path}: holds no frames")
    return arrays, n


def load_predictions(workdir: str | Path) -> Predictions:
    """The test predictions of ``workdir`` (see the module docstring), streams that some file
    lacks left out with a logged line naming the stage that makes them."""
    files = prediction_files(Path(workdir))
    parts = {split: _read_npz(path) for split, path in files.items()}
    present = [s for s in report.STREAMS if all(s in arrays for arrays, _ in parts.values())]
    for stream in report.STREAMS:
        if stream not in present:
            where = [str(files[split]) for split, (arrays, _) in parts.items()
                     if stream not in arrays]
            logger.warning(
                "stream %s (%s) is not in %s: not trained (stage: %s); left out of the tables",
                stream, report.STREAM_NAMES[stream], ", ".join(where), STAGE_OF_STREAM[stream])
    if not present:
        raise ValueError(f"{', '.join(map(str, files.values()))}: no stream of {report.STREAMS}")

    def cat(key: str) -> np.ndarray:
        return np.concatenate([arrays[key] for arrays, _ in parts.values()])

    return Predictions(
        subject_N=cat("subject").astype(np.int64),
        sequence_N=np.char.lower(cat("sequence").astype(str)),
        frame_N=cat("frame").astype(np.int64),
        truth_NxJx3=cat("joints").astype(np.float64),
        streams={s: cat(s).astype(np.float64) for s in present},
        split_N=np.concatenate([np.full(n, split) for split, (_, n) in parts.items()]),
        row_N=np.concatenate([np.arange(n) for _, n in parts.values()]),
        missing=tuple(s for s in report.STREAMS if s not in present),
    )


def scored_frames(preds: Predictions) -> tuple[np.ndarray, dict[str, int]]:
    """Bool ``(N,)``: frames of the table's test sequences where truth and every stream are
    finite; and how many frames each reason removed (``{"truth" | stream | "sequence": n}``)."""
    def finite(a: np.ndarray) -> np.ndarray:
        return np.all(np.isfinite(a), axis=(1, 2))

    in_table = np.isin(preds.sequence_N, list(report.TEST_SEQUENCES))
    checks = {"sequence": in_table, "truth": finite(preds.truth_NxJx3)}
    checks |= {s: finite(a) for s, a in preds.streams.items()}
    dropped = {name: int((~ok).sum()) for name, ok in checks.items() if not ok.all()}
    keep = np.logical_and.reduce(list(checks.values()))
    if dropped:
        logger.warning("%d of %d test frames left out of scoring (not finite, or not a test "
                       "sequence of the table): %s", int((~keep).sum()), len(keep), dropped)
    return keep, dropped


# --- scores --------------------------------------------------------------------------------------


def subject_groups(subject_N: np.ndarray) -> np.ndarray:
    """``(N,)`` ``'seen'`` / ``'unseen'`` of each frame's subject (``SEEN_SUBJECTS``)."""
    return np.where(np.isin(subject_N, SEEN_SUBJECTS), "seen", "unseen")


def extra_metrics(
    streams: Mapping[str, np.ndarray], truth_NxJx3: np.ndarray, groups_N: np.ndarray
) -> dict[str, dict[str, dict[str, float | None]]]:
    """``{stream: {metric: {group: mm}}}``: ``EXTRA_METRICS`` over the seen, unseen and all frames
    (``groups_N``: ``'seen'`` / ``'unseen'`` per frame); None where a group has no frames."""
    masks = {"seen": groups_N == "seen", "unseen": groups_N == "unseen",
             "all": np.ones(len(groups_N), bool)}
    return {
        stream: {
            name: {g: fn(pred[m], truth_NxJx3[m]) if m.any() else None for g, m in masks.items()}
            for name, fn in EXTRA_METRICS.items()
        }
        for stream, pred in streams.items()
    }


def claims_check(unseen_mm: Mapping[str, float | None]) -> list[dict[str, Any]]:
    """The paper's claims (``CLAIMS``) on unseen subjects as data: for each (stream, baseline),
    both MPJPEs (mm, from ``unseen_mm``: stream → mm or None), ``margin_mm`` (baseline − stream)
    and ``holds`` (True when the stream's error is lower; None when either stream is absent or
    there are no unseen frames)."""
    out = []
    for stream, baseline in CLAIMS:
        a, b = unseen_mm.get(stream), unseen_mm.get(baseline)
        out.append({
            "claim": f"{report.STREAM_NAMES[stream]} beats {report.STREAM_NAMES[baseline]}",
            "stream": stream,
            "baseline": baseline,
            "stream_mm": a,
            "baseline_mm": b,
            "margin_mm": None if a is None or b is None else b - a,
            "holds": None if a is None or b is None else bool(a < b),
        })
    return out


@dataclasses.dataclass(frozen=True)
class Scores:
    """Everything the tables say: Table 3 on 21 and 16 joints, the extra metrics, the claims."""

    table21: report.Table
    table16: report.Table
    extra: dict[str, Any]
    claims: dict[str, Any]
    frames: Predictions
    """The scored frames."""


def score(preds: Predictions) -> Scores:
    """Scores ``preds`` on the frames of ``scored_frames``; ValueError when none is left."""
    keep, dropped = scored_frames(preds)
    if not keep.any():
        raise ValueError(f"no test frame can be scored: of {len(keep)} frames, {dropped} are "
                         "not finite or not a test sequence of the table")
    p = preds.subset(keep)
    idx16 = TOTALCAPTURE_21.indices(EVAL_16) if p.truth_NxJx3.shape[1] == 21 else None
    table21 = report.paper_table(p.streams, p.truth_NxJx3, p.subject_N, p.sequence_N.tolist(),
                                 SEEN_SUBJECTS)
    table16 = (
        report.paper_table(p.streams, p.truth_NxJx3, p.subject_N, p.sequence_N.tolist(),
                           SEEN_SUBJECTS, joint_indices=idx16)
        if idx16 is not None else {}
    )
    groups = subject_groups(p.subject_N)
    extra = {
        "frames": {"scored": int(keep.sum()), "total": len(keep), "left_out": dropped,
                   "seen": int((groups == "seen").sum()),
                   "unseen": int((groups == "unseen").sum())},
        "seen_subjects": list(SEEN_SUBJECTS),
        "missing_streams": list(preds.missing),
        "joints21": extra_metrics(p.streams, p.truth_NxJx3, groups),
    }
    if idx16 is not None:
        extra["joints16"] = extra_metrics(
            {s: metrics.select_joints(a, idx16) for s, a in p.streams.items()},
            metrics.select_joints(p.truth_NxJx3, idx16), groups)
    unseen = {s: m["mpjpe"]["unseen"] for s, m in extra["joints21"].items()}
    claims = {
        "on": "unseen subjects, 21 joints, MPJPE (mm), frames of extra_metrics.json",
        "frames": extra["frames"]["unseen"],
        "claims": claims_check(unseen),
    }
    return Scores(table21, table16, extra, claims, p)


# --- text ----------------------------------------------------------------------------------------


def _mm(v: float | None) -> str:
    return "–" if v is None or math.isnan(v) else f"{v:.1f}"


def format_extra(extra_joints: Mapping[str, Mapping[str, Mapping[str, float | None]]]) -> str:
    """Markdown of one ``extra_metrics`` result: a row per stream, a column per metric × group."""
    head = [f"{EXTRA_NAMES[m]} {g}" for m in EXTRA_METRICS for g in GROUPS]
    lines = ["| mm | " + " | ".join(head) + " |", "| --- |" + " ---: |" * len(head)]
    for stream, row in extra_joints.items():
        cells = [_mm(row[m][g]) for m in EXTRA_METRICS for g in GROUPS]
        lines.append(f"| {report.STREAM_NAMES[stream]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_claims(claims: Mapping[str, Any]) -> str:
    """One line per claim: both errors and whether it holds (``n/a`` when it cannot be told)."""
    lines = [f"The paper's claims on {claims['on']} ({claims['frames']} frames):"]
    for c in claims["claims"]:
        verdict = {True: "holds", False: "does NOT hold", None: "n/a"}[c["holds"]]
        lines.append(f"- {c['claim']}: {_mm(c['stream_mm'])} vs {_mm(c['baseline_mm'])} mm "
                     f"— {verdict}")
    return "\n".join(lines) + "\n"


def format_evaluation(scores: Scores, workdir: Path, pictures: Sequence[Path]) -> str:
    """The whole evaluation as Markdown: what ``main`` prints and writes to ``evaluation.md``."""
    f = scores.extra["frames"]
    parts = [
        f"# Evaluation of {workdir}\n",
        f"{f['scored']} of {f['total']} test frames scored ({f['seen']} of seen subjects "
        f"{scores.extra['seen_subjects']}, {f['unseen']} unseen).\n",
    ]
    if scores.extra["missing_streams"]:
        parts.append("Not trained, so not in the tables: "
                     + ", ".join(report.STREAM_NAMES[s] for s in scores.extra["missing_streams"])
                     + ".\n")
    parts += ["## Table 3: MPJPE (mm), 21 joints\n", report.format_table(scores.table21)]
    if scores.table16:
        parts += ["## MPJPE (mm), 16 joints\n", report.format_table(scores.table16)]
    parts += ["## Root-relative and PA-MPJPE, 21 joints\n",
              format_extra(scores.extra["joints21"])]
    parts.append(format_claims(scores.claims))
    if pictures:
        parts.append("Pictures:\n" + "".join(f"- {p}\n" for p in pictures))
    return "\n".join(parts)


def _write_json(path: Path, obj: Any) -> Path:
    return _write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def _write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)  # atomic: a killed run never leaves half a file
    return path


# --- pictures ------------------------------------------------------------------------------------


def shown_sequence(preds: Predictions) -> tuple[int, str]:
    """The (subject, sequence) the per-sequence pictures follow: the first unseen subject's first
    test sequence in Table 3's order (the first seen one when no subject is unseen)."""
    order = list(report.TEST_SEQUENCES)
    keys = sorted({(int(s), str(q)) for s, q in zip(preds.subject_N, preds.sequence_N,
                                                     strict=True)},
                  key=lambda k: (k[0] in SEEN_SUBJECTS, k[0], order.index(k[1])))
    if keys[0][0] in SEEN_SUBJECTS:
        logger.info("no unseen subject among the test frames; pictures follow S%d %s", *keys[0])
    return keys[0]


def _estimate_stream(preds: Predictions) -> str:
    return next(s for s in ESTIMATE_PREFERENCE if s in preds.streams)


def _spread(n: int, k: int) -> np.ndarray:
    """``min(k, n)`` indices spread evenly inside ``0..n-1`` (quantiles, ends excluded)."""
    k = min(k, n)
    return np.unique(np.floor((np.arange(k) + 1) * n / (k + 1)).astype(int))


def capture_frames(
    capture_root: Path, subject: int, sequence: str, frames_F: np.ndarray,
    truth_FxJx3: np.ndarray, num_frames: int, num_cameras: int = _CAMERAS_SHOWN,
) -> tuple[np.ndarray, Camera, list[int]] | None:
    """Camera frames ``(F, C, H, W, 3)`` uint8 BGR of aligned ``frames_F`` of one sequence, the
    ``C`` stacked cameras and their 1-based numbers; None (logged) when the capture lacks them.

    The dataset cut every stream to ``num_frames`` at its start or its end (``tc.align_streams``);
    which one is found by matching the capture's ground truth to ``truth_FxJx3`` (metres), which
    also catches a capture that is not the one the dataset was built from.
    """
    index = tc.index_capture(capture_root)
    try:
        entry = index.get(subject, sequence)
    except KeyError as e:
        logger.warning("no camera frames drawn: %s", e.args[0])
        return None
    if index.calibration is None or "gt_pos" not in entry.files:
        logger.warning("no camera frames drawn: %s lacks calibration.cal or %s's ground truth",
                       capture_root, entry.directory)
        return None
    gt = tc.read_vicon_positions(entry.files["gt_pos"], allow_nan=True).joints_TxJx3
    policy = None
    for name in tc.ALIGN_POLICIES:
        offset = 0 if name == "start" else len(gt) - num_frames
        rows = frames_F + offset
        if rows.min() >= 0 and rows.max() < len(gt) and np.allclose(
                gt[rows], truth_FxJx3, atol=_GT_MATCH_M):
            policy = name
            break
    if policy is None:
        logger.warning("no camera frames drawn: the ground truth in %s does not match the "
                       "predictions' (is --capture the capture the dataset was built from?)",
                       entry.files["gt_pos"])
        return None
    calib = tc.read_calibration(index.calibration)
    usable = [k for k in entry.videos if k <= len(calib)]
    if not usable:
        logger.warning("no camera frames drawn: %s has no video", entry.directory)
        return None
    cams = usable[:num_cameras]
    images = []
    for k in cams:
        offset = 0 if policy == "start" else entry.frame_counts[f"cam{k}"] - num_frames
        # One frame per call: frames before it are only grabbed, and no more than one frame
        # of a (real, 1080p, minutes long) video is ever held.
        images.append(np.stack([tc.read_video(entry.videos[k], int(f), int(f) + 1)[0]
                                for f in frames_F + offset]))
    return np.stack(images, axis=1), stack_cameras([calib[k - 1] for k in cams]), cams


def _volume_example(source_fn: SourceFn, split: str, row: int, key: tuple[int, str, int]
                    ) -> Mapping[str, Any] | None:
    """The dataset example of one prediction row, None (logged) if it is not the same frame."""
    example = source_fn(split)[row]
    sequence = example["sequence"]
    sequence = sequence.decode() if isinstance(sequence, bytes) else str(sequence)
    found = (int(example["subject"]), sequence.lower(), int(example["frame"]))
    if found != key:
        logger.warning("no volume picture: row %d of split %s is S%d %s #%d, the predictions "
                       "say S%d %s #%d (was the dataset rebuilt after training?)",
                       row, split, *found, *key)
        return None
    if "volume" not in example:
        logger.warning("no volume picture: the dataset's examples have no 'volume' (config "
                       "mattes?); has %s", sorted(example))
        return None
    return example


def tfds_source_fn(name: str, data_dir: str | Path) -> SourceFn | None:
    """``split → tfds.data_source(name, split)`` in ``data_dir``; None when it is not built."""
    if not (Path(data_dir) / name).is_dir():
        logger.info("no volume picture: dataset %s is not built in %s", name, data_dir)
        return None
    from tcjax import input as tcinput  # deferred: tfds costs seconds to import

    return lambda split: tcinput.open_source(name, split, str(data_dir))


def make_pictures(
    preds: Predictions,
    out_dir: Path,
    capture_root: Path | None = None,
    source_fn: SourceFn | None = None,
) -> list[Path]:
    """Writes the pictures of the module docstring for the scored frames ``preds``; returns their
    paths. A picture that cannot be made (no capture, no dataset) is logged and skipped."""
    paths = [report.plot_per_joint_errors(
        preds.streams, preds.truth_NxJx3, out_dir / "per_joint_errors.png",
        title=f"Per-joint MPJPE over {len(preds)} test frames")]
    subject, sequence = shown_sequence(preds)
    seen = "seen" if subject in SEEN_SUBJECTS else "unseen"
    label = f"S{subject} {sequence} ({seen})"
    rows = np.flatnonzero((preds.subject_N == subject) & (preds.sequence_N == sequence))
    rows = rows[np.argsort(preds.frame_N[rows], kind="stable")]
    one = preds.subset(rows)
    paths.append(report.plot_error_over_time(
        one.streams, one.truth_NxJx3, out_dir / "error_over_time.png", one.frame_N,
        title=f"Error over time, {label}"))
    estimate = _estimate_stream(preds)
    shown = _spread(len(one), _FRAMES_SHOWN)
    if capture_root is not None:
        # The aligned length of the sequence: the test split holds all of its frames.
        got = capture_frames(capture_root, subject, sequence, one.frame_N[shown],
                             one.truth_NxJx3[shown], int(one.frame_N.max()) + 1)
        if got is not None:
            images, cams, numbers = got
            paths.append(report.draw_skeletons_on_frames(
                images, cams, one.truth_NxJx3[shown], one.streams[estimate][shown],
                out_dir / "skeletons_on_frames.png",
                labels_F=[f"S{subject} {sequence} #{f} {report.STREAM_NAMES[estimate]}"
                          for f in one.frame_N[shown]],
                tile_width=360, camera_numbers=numbers))
            logger.info("skeletons drawn on cameras %s", numbers)
    if source_fn is not None:
        mid = len(one) // 2
        key = (subject, sequence, int(one.frame_N[mid]))
        example = _volume_example(source_fn, str(one.split_N[mid]), int(one.row_N[mid]), key)
        if example is not None:
            paths.append(report.plot_volume_projections(
                np.asarray(example["volume"]), np.asarray(example["volume_centre"]),
                float(example["volume_extent"]), out_dir / "pvh_volume.png",
                one.truth_NxJx3[mid], one.streams[estimate][mid],
                title=f"PVH of {label} #{key[2]}, {report.STREAM_NAMES[estimate]} in red"))
    for name in PICTURES:
        stale = out_dir / name
        if stale not in paths and stale.exists():
            logger.info("removing %s, left by an earlier run (not made this time)", stale)
            stale.unlink()
    return paths


# --- the whole evaluation ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What ``evaluate`` wrote: the scores, the files by name, the pictures, the printed text."""

    scores: Scores
    files: dict[str, Path]
    pictures: list[Path]
    text: str


def evaluate(
    workdir: str | Path,
    out_dir: str | Path | None = None,
    capture_root: str | Path | None = None,
    source_fn: SourceFn | None = None,
    pictures: bool = True,
) -> Evaluation:
    """Scores the test predictions of ``workdir`` and writes tables and pictures to ``out_dir``
    (default ``results/<workdir name>``); see the module docstring.

    ``capture_root``: the TotalCapture layout the dataset was built from, for skeletons on camera
    frames; ``source_fn(split)``: the dataset's random-access source, for the PVH picture. Either
    may be None, and its picture is skipped. ``pictures=False`` makes none (the tables alone
    take a fraction of the time), and leaves the pictures of earlier runs in place.
    Raises FileNotFoundError naming the path when ``workdir`` holds no test predictions.
    """
    workdir = Path(workdir)
    out = Path(out_dir) if out_dir is not None else Path("results") / workdir.resolve().name
    scores = score(load_predictions(workdir))
    made = make_pictures(scores.frames, out,
                         None if capture_root is None else Path(capture_root),
                         source_fn) if pictures else []
    text = format_evaluation(scores, workdir, made)
    files = {"extra_metrics.json": _write_json(out / "extra_metrics.json", scores.extra),
             "claims.json": _write_json(out / "claims.json", scores.claims),
             "evaluation.md": _write_text(out / "evaluation.md", text)}
    if scores.table16:
        files |= {f"joints16/{n}": p
                  for n, p in report.write_tables(scores.table16, out / "joints16").items()}
    # metrics.json last: its presence marks a finished evaluation (the Makefile's stamp).
    files |= report.write_tables(scores.table21, out)
    return Evaluation(scores, files, made, text)


def _parse_flags(argv: Sequence[str]):
    """Flags on a FlagValues of their own, so that parsing never touches absl's global FLAGS
    (which tcjax.main's flags of the same names live in)."""
    from absl import flags
    from ml_collections import config_flags

    fv = flags.FlagValues()
    flags.DEFINE_string("workdir", None, "Training workdir holding predictions/.", flag_values=fv)
    flags.DEFINE_string("out", None, "Output folder; default results/<workdir name>.",
                        flag_values=fv)
    flags.DEFINE_string("capture", None, "TotalCapture-layout root the dataset was built from, "
                        "to draw skeletons on its camera frames.", flag_values=fv)
    config_flags.DEFINE_config_file(
        "config", None, "The experiment config the workdir was trained with; its data.name and "
        "data.data_dir locate the dataset for the PVH picture.", flag_values=fv,
        sys_argv=list(argv))
    flags.DEFINE_string("data_dir", None, f"tfds data dir; default the config's, else "
                        f"{DEFAULT_DATA_DIR}.", flag_values=fv)
    flags.DEFINE_bool("pictures", True, "Draw the pictures (--nopictures: the tables only).",
                      flag_values=fv)
    flags.mark_flag_as_required("workdir", flag_values=fv)
    fv(list(argv))
    return fv


def main(argv: Sequence[str]) -> int:
    """The command line (see the module docstring); prints the evaluation; returns the exit code.

    A workdir without predictions, or bad data, ends with one line naming the problem (code 1).
    """
    from absl import flags

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        fv = _parse_flags(argv)
    except flags.Error as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 2
    config = fv["config"].value
    name = config.data.name if config is not None else DEFAULT_DATASET
    data_dir = fv["data_dir"].value or (config.data.data_dir if config is not None
                                        else DEFAULT_DATA_DIR)
    try:
        result = evaluate(fv["workdir"].value, fv["out"].value, fv["capture"].value,
                          tfds_source_fn(name, data_dir) if fv["pictures"].value else None,
                          fv["pictures"].value)
    except (FileNotFoundError, ValueError) as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 1
    print(result.text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
