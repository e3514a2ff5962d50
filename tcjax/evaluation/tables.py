"""The paper's Table 3: MPJPE per stream on the seen and unseen test sequences, and its files.

``paper_table`` scores every stream in the layout of Trumble et al. (BMVC 2017) Table 3: MPJPE in
mm (``tcjax.geometry.metrics``) on the test sequences walking2 (W2), freestyle3 (FS3) and acting3
(A3), split into seen subjects (S1–S3 by default) and unseen ones (all others), and a ``mean``
column: the frame-weighted mean over all test frames of the table (every frame counts once, so a
long sequence weighs more than a short one — the paper's "mean" over the test set). A column with no
frames is NaN; ``format_table`` shows it as ``–`` and ``metrics.json`` as ``null``.
``write_tables`` writes ``table.md``, ``table.csv`` and ``metrics.json``, each atomically
(``tcjax.util.files``: a killed run never leaves half a file).

The streams (``STREAMS``) and the input checks (``check_joints``, ``check_predictions``) are shared
with the pictures of ``tcjax.evaluation.figures``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from tcjax.geometry import metrics
from tcjax.util import files

STREAMS: tuple[str, ...] = ("pvh", "pvh_tsp", "imu", "imu_tsp", "average", "fused", "tri_cpm",
                            "tri_cpm_tsp", "fused_tricpm", "mean_pose")
"""Table 3's rows in order, the keys of ``metrics.json``: the paper's six estimates, Tri-CPM's
(the paper's other vision system, §4.1), our fusion of Tri-CPM-TSP with IMU-TSP
(``fused_tricpm``, not in the paper), then our floor ``mean_pose`` (the training frames' mean
pose at each frame's volume centre, no learning)."""

OPTIONAL_STREAMS: tuple[str, ...] = ("tri_cpm", "tri_cpm_tsp", "fused_tricpm")
"""The streams only the Tri-CPM runs make (``config.stages``' ``tricpm``): their absence is no
warning."""

STREAM_NAMES: Mapping[str, str] = {
    "pvh": "PVH",
    "pvh_tsp": "PVH-TSP",
    "tri_cpm": "Tri-CPM",
    "tri_cpm_tsp": "Tri-CPM-TSP",
    "imu": "IMU",
    "imu_tsp": "IMU-TSP",
    "average": "Average",
    "fused": "Fused",
    "fused_tricpm": "Fused (Tri-CPM)",
    "mean_pose": "Mean pose",
}
"""Display name of each stream, as the paper writes it (``Mean pose`` and ``Fused (Tri-CPM)``
are not in the paper)."""

TEST_SEQUENCES: Mapping[str, str] = {"walking2": "W2", "freestyle3": "FS3", "acting3": "A3"}
"""Test sequence (lower case, as in the dataset) → its column abbreviation."""

COLUMNS: tuple[str, ...] = (
    *(f"seen/{a}" for a in TEST_SEQUENCES.values()),
    *(f"unseen/{a}" for a in TEST_SEQUENCES.values()),
    "mean",
)
"""Table 3's columns: seen W2, FS3, A3; unseen W2, FS3, A3; mean."""

Table = dict[str, dict[str, float]]
"""``{stream: {column: MPJPE mm}}``, rows in ``STREAMS`` order, ``COLUMNS`` in each row."""


# --- checks at the edge --------------------------------------------------------------------------


def check_joints(
    x: np.ndarray, name: str, shape: tuple[int | None, ...] | None = None
) -> np.ndarray:
    """``x`` as float64 of shape ``(_, J, 3)`` (or ``shape``, None = any size); ValueError naming
    ``name`` else."""
    a = np.asarray(x)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name}: expected a real array, got dtype {a.dtype}")
    want = shape if shape is not None else (None, None, 3)
    ok = a.ndim == len(want) and all(
        w is None or w == s for w, s in zip(want, a.shape, strict=True)
    )
    if not ok:
        spelled = "(" + ", ".join("_" if w is None else str(w) for w in want) + ")"
        raise ValueError(f"{name}: expected shape {spelled}, got {a.shape}")
    return a.astype(np.float64)


def check_predictions(
    predictions: Mapping[str, np.ndarray], truth_TxJx3: np.ndarray
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Predictions in ``STREAMS`` order, each of truth's shape ``(T, J, 3)``, and the truth, as
    float64; ValueError naming the stream or shape that is wrong."""
    truth = check_joints(truth_TxJx3, "truth_TxJx3")
    unknown = [s for s in predictions if s not in STREAMS]
    if unknown:
        raise ValueError(f"predictions: unknown streams {unknown}; expected some of {STREAMS}")
    if not predictions:
        raise ValueError(f"predictions: expected at least one of {STREAMS}, got none")
    checked = {
        s: check_joints(predictions[s], f"predictions[{s!r}]", truth.shape)
        for s in STREAMS
        if s in predictions
    }
    return checked, truth


def _check_table(table: Mapping[str, Mapping[str, float]],
                 columns: Sequence[str] = COLUMNS) -> Table:
    """``table`` with rows in ``STREAMS`` order and exactly ``columns`` each; ValueError else."""
    unknown = [s for s in table if s not in STREAMS]
    if unknown:
        raise ValueError(f"table: unknown streams {unknown}; expected some of {STREAMS}")
    out: Table = {}
    for s in STREAMS:
        if s not in table:
            continue
        if tuple(table[s]) != tuple(columns):
            raise ValueError(f"table[{s!r}]: expected columns {tuple(columns)}, got "
                             f"{tuple(table[s])}")
        out[s] = {c: float(table[s][c]) for c in columns}
    return out


# --- the table -----------------------------------------------------------------------------------


def column_labels(
    subjects_T: np.ndarray, sequences_T: Sequence[str], seen_subjects: Sequence[int] = (1, 2, 3)
) -> np.ndarray:
    """``(T,)`` column of each frame, e.g. ``'unseen/FS3'``, from its subject and sequence.

    ``subjects_T``: integer subject numbers; ``sequences_T``: lower-case test sequence names.
    A subject is seen when it is in ``seen_subjects``, unseen otherwise. A sequence outside
    ``TEST_SEQUENCES`` is a ValueError naming it (the table has no place for it; filter first).
    """
    subjects = np.asarray(subjects_T)
    sequences = np.asarray(sequences_T, dtype=object)
    if subjects.ndim != 1 or not np.issubdtype(subjects.dtype, np.integer):
        raise ValueError(
            f"subjects_T: expected shape (T,) integers, got {subjects.shape} {subjects.dtype}"
        )
    if sequences.shape != subjects.shape:
        raise ValueError(f"sequences_T: expected shape {subjects.shape}, got {sequences.shape}")
    others = sorted({str(s) for s in sequences.tolist()} - set(TEST_SEQUENCES))
    if others:
        raise ValueError(
            f"sequences_T: {others} are not test sequences of the table; "
            f"expected only {list(TEST_SEQUENCES)}"
        )
    seen = np.isin(subjects, np.asarray(seen_subjects, dtype=np.int64))
    abbrev = np.array([TEST_SEQUENCES[s] for s in sequences.tolist()], dtype=object)
    return np.where(seen, "seen/", "unseen/").astype(object) + abbrev


def paper_table(
    predictions: Mapping[str, np.ndarray],
    truth_TxJx3: np.ndarray,
    subjects_T: np.ndarray,
    sequences_T: Sequence[str],
    seen_subjects: Sequence[int] = (1, 2, 3),
    joint_indices: Sequence[int] | None = None,
) -> Table:
    """``{stream: {column: MPJPE mm}}`` in Table 3's layout (``COLUMNS``), rows in ``STREAMS``.

    Args:
      predictions: ``{stream: joints (T, J, 3) metres}`` for some of ``STREAMS``.
      truth_TxJx3: ground-truth joints, metres.
      subjects_T: ``(T,)`` integer subject of each frame; sequences_T: its sequence ('walking2').
      seen_subjects: the subjects the models trained on (the paper's S1–S3).
      joint_indices: score only these joints (e.g. ``TOTALCAPTURE_21.indices(EVAL_16)``).

    A cell is ``metrics.mpjpe`` over its frames (via ``metrics.per_group_mpjpe``); ``mean`` is the
    MPJPE over all T frames; a cell without frames is NaN. NaN in a prediction propagates to the
    cells of its frames (drop invalid frames before, if that is not wanted).
    """
    preds, truth = check_predictions(predictions, truth_TxJx3)
    labels = column_labels(subjects_T, sequences_T, seen_subjects)
    if labels.shape != truth.shape[:1]:
        raise ValueError(
            f"subjects_T: expected {truth.shape[:1]} (one per frame of truth_TxJx3), "
            f"got {labels.shape}"
        )
    if joint_indices is not None:
        truth = metrics.select_joints(truth, joint_indices)
    table: Table = {}
    for stream, pred in preds.items():
        if joint_indices is not None:
            pred = metrics.select_joints(pred, joint_indices)
        cells = metrics.per_group_mpjpe(pred, truth, labels.tolist()) if len(truth) else {}
        mean = metrics.mpjpe(pred, truth) if len(truth) else math.nan
        table[stream] = {c: cells.get(c, math.nan) for c in COLUMNS[:-1]} | {"mean": mean}
    return table


# --- its files -----------------------------------------------------------------------------------


def _cell(mm: float) -> str:
    return "–" if math.isnan(mm) else f"{mm:.1f}"


def format_table(table: Mapping[str, Mapping[str, float]], columns: Sequence[str] = COLUMNS,
                 headers: Sequence[str] | None = None,
                 reference: Mapping[str, Sequence[float]] | None = None) -> str:
    """Markdown of a ``paper_table`` (or any table of ``columns``): one row per stream (display
    names), in mm with one decimal, ``–`` where a column has no frames; ``headers``: the
    columns' titles (default their names); ``reference``: more rows after them, ``{label:
    values in column order}`` (a paper's published numbers). Ends with a newline."""
    table = _check_table(table, columns)
    lines = [
        "| MPJPE (mm) | " + " | ".join(headers or columns) + " |",
        "| --- |" + " ---: |" * len(columns),
    ]
    for stream, row in table.items():
        cells = " | ".join(_cell(row[c]) for c in columns)
        lines.append(f"| {STREAM_NAMES[stream]} | {cells} |")
    for label, values in (reference or {}).items():
        lines.append(f"| {label} | " + " | ".join(_cell(v) for v in values) + " |")
    return "\n".join(lines) + "\n"


def table_to_json(table: Mapping[str, Mapping[str, float]], columns: Sequence[str] = COLUMNS
                  ) -> dict[str, dict[str, float | None]]:
    """The ``metrics.json`` object: ``{stream: {column: mm}}`` with NaN → None (JSON null)."""
    return {
        s: {c: None if math.isnan(v) else v for c, v in row.items()}
        for s, row in _check_table(table, columns).items()
    }


def _table_csv(table: Table, columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["stream", *columns])
    for stream, row in table.items():
        # repr-exact floats for machines; an empty cell where there were no frames.
        writer.writerow([stream, *("" if math.isnan(row[c]) else repr(row[c]) for c in columns)])
    return buf.getvalue()


def write_tables(
    table: Mapping[str, Mapping[str, float]], out_dir: files.PathLike,
    columns: Sequence[str] = COLUMNS, headers: Sequence[str] | None = None,
    reference: Mapping[str, Sequence[float]] | None = None,
) -> dict[str, Path]:
    """Writes ``table.md`` (``format_table`` with ``headers`` and ``reference`` rows),
    ``table.csv`` and ``metrics.json`` into ``out_dir`` (made if needed).

    Returns ``{file name: path}``. ``metrics.json`` is ``table_to_json(table)``; the CSV has a
    ``stream`` column (the ``STREAMS`` key) and ``columns`` in mm, empty where NaN.
    """
    checked = _check_table(table, columns)
    out = Path(out_dir)
    contents = {
        "table.md": format_table(checked, columns, headers, reference),
        "table.csv": _table_csv(checked, columns),
        "metrics.json": json.dumps(table_to_json(checked, columns), indent=2,
                                   allow_nan=False) + "\n",
    }
    return {name: files.write_text(out / name, text) for name, text in contents.items()}
