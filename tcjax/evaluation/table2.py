"""The paper's Table 2: MPJPE per Human3.6M action on the test subjects S9 and S11, 17 joints.

Trumble et al. (BMVC 2017) §4.1 train the vision stream alone on S1, S5, S6, S7, S8 of
Human3.6M (which has no IMUs) and test on S9 and S11, reporting the mean Euclidean joint error
over the 17 joints per action. ``action_table`` scores every present stream in that layout
(``COLUMNS``: the 15 actions, then ``mean``), from the predictions file that
``tcjax.training.pipeline`` writes for an action dataset (``predictions/test.npz`` with an
``action`` array).

``mean`` is the mean of the action columns that have frames, each action weighing the same,
as the paper's mean row is: its Tri-CPM row's cells average to its 124.0 mm. (Its PVH-TSP cells
average to 88.0 mm, where it prints 87.3; we copy its numbers as printed.) A frame-weighted mean
would weigh the long actions more.

The claim (``claims``): PVH-TSP beats PVH on the test frames, with the 95 % bootstrap interval
over whole test takes of ``tcjax.evaluation.scoring``; and each learned stream against the mean
pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tcjax.data import protocol_h36m
from tcjax.evaluation import scoring, tables
from tcjax.evaluation.tables import STREAM_NAMES
from tcjax.geometry import metrics

ACTIONS: tuple[str, ...] = protocol_h36m.ACTIONS
"""Human3.6M's 15 actions by their canonical names (the builder's ``action``), in Table 2's
order."""

HEADERS: tuple[str, ...] = (
    "Direct.", "Discus", "Eat", "Greet.", "Phone", "Photo", "Pose", "Purch.", "Sit.", "SitD",
    "Smoke", "Wait", "W.Dog", "Walk", "W.Toget.", "Mean",
)  # fmt: skip
"""The column titles as the paper prints them."""

COLUMNS: tuple[str, ...] = (*ACTIONS, "mean")
"""``metrics.json``'s keys per stream: ``{stream: {action: mm, "mean": mm}}``."""

PAPER: Mapping[str, tuple[float, ...]] = {
    "Lin [19] (paper)": (132.7, 183.6, 132.4, 164.4, 162.1, 205.9, 150.6, 171.3, 151.6, 243.0,
                         162.1, 170.7, 177.1, 96.6, 127.9, 162.1),
    "Tekin [29] (paper)": (85.0, 108.8, 84.4, 98.9, 119.4, 95.7, 98.5, 93.8, 73.8, 170.4, 85.1,
                           116.9, 113.7, 62.1, 94.8, 100.1),
    "Tome [30] (paper)": (65.0, 73.5, 76.8, 86.4, 86.3, 110.7, 68.9, 74.8, 110.2, 173.9, 85.0,
                          85.8, 86.3, 71.4, 73.1, 88.4),
    "Tri-CPM (paper)": (125.0, 111.4, 101.9, 142.2, 125.4, 147.6, 109.1, 133.1, 135.7, 142.1,
                        116.8, 128.9, 111.2, 105.2, 124.2, 124.0),
    "Tri-CPM-TSP (paper)": (67.4, 71.9, 65.1, 108.8, 88.9, 112.0, 55.6, 77.5, 92.7, 110.2, 80.3,
                            100.6, 71.7, 57.2, 77.6, 88.1),
    "PVH-TSP (paper)": (92.7, 85.9, 72.3, 93.2, 86.2, 101.2, 75.1, 78.0, 83.5, 94.8, 85.8, 82.0,
                        114.6, 94.9, 79.7, 87.3),
}
"""Table 2 of the paper as printed (mm; ``HEADERS`` order), the reference rows of ours."""

CLAIMS: tuple[tuple[str, str], ...] = (
    ("pvh_tsp", "pvh"),
    ("pvh", "mean_pose"),
    ("pvh_tsp", "mean_pose"),
)
"""(stream, baseline) pairs, each meaning "stream has the lower MPJPE on the test subjects": the
paper's temporal model helps, and each learned stream beats the floor of no learning."""


def action_table(streams: Mapping[str, np.ndarray], truth_NxJx3: np.ndarray,
                 actions_N: Sequence[str]) -> tables.Table:
    """``{stream: {action: MPJPE mm, "mean": mm}}`` in ``COLUMNS``, rows in ``tables.STREAMS``
    order.

    Args:
      streams: ``{stream: (N, J, 3) metres}``, some of ``tables.STREAMS``.
      truth_NxJx3: ground truth, metres.
      actions_N: each frame's canonical action (one of ``ACTIONS``).

    A cell is ``metrics.mpjpe`` over the action's frames, NaN where it has none; ``mean`` is the
    mean of the cells that are not NaN (module docstring). An action outside ``ACTIONS`` is a
    ValueError naming it.
    """
    preds, truth = tables.check_predictions(streams, truth_NxJx3)
    labels = np.asarray(actions_N).astype(str)
    if labels.shape != truth.shape[:1]:
        raise ValueError(f"actions_N: expected {truth.shape[:1]} labels (one per frame), got "
                         f"{labels.shape}")
    unknown = sorted(set(labels.tolist()) - set(ACTIONS))
    if unknown:
        raise ValueError(f"actions_N: {unknown} are not Human3.6M actions; expected some of "
                         f"{ACTIONS}")
    table: tables.Table = {}
    for stream, pred in preds.items():
        cells = metrics.per_group_mpjpe(pred, truth, labels.tolist()) if len(truth) else {}
        row = {a: cells.get(a, math.nan) for a in ACTIONS}
        present = [v for v in row.values() if not math.isnan(v)]
        table[stream] = row | {"mean": float(np.mean(present)) if present else math.nan}
    return table


def claims(streams: Mapping[str, np.ndarray], truth_NxJx3: np.ndarray, takes_N: np.ndarray,
           resamples: int = scoring.BOOTSTRAP_RESAMPLES, seed: int = scoring.BOOTSTRAP_SEED
           ) -> dict[str, Any]:
    """``claims.json`` of Table 2: each of ``CLAIMS`` whose streams are present, by
    ``scoring.claim_interval`` (baseline − stream, 95 % bootstrap over whole takes, verdict), on
    all test frames; ``takes_N``: each frame's take label."""
    _, take_N = np.unique(np.asarray(takes_N), return_inverse=True)
    num_takes = int(take_N.max()) + 1
    draws = scoring.take_draws(num_takes, resamples, seed) if num_takes >= 2 else None
    errors = {s: scoring.frame_errors_mm(a, truth_NxJx3) for s, a in streams.items()}
    out = []
    for stream, baseline in CLAIMS:
        if stream in errors and baseline in errors:
            c = scoring.claim_interval(errors[stream], errors[baseline], take_N, draws,
                                       scoring.CONFIDENCE)
            out.append({"claim": f"{STREAM_NAMES[stream]} beats {STREAM_NAMES[baseline]}",
                        "stream": stream, "baseline": baseline, **c, "takes": num_takes,
                        "resamples": resamples})
    return {"on": "the test subjects (S9, S11), 17 joints, MPJPE (mm)",
            "frames": len(take_N), "takes": num_takes, "confidence": scoring.CONFIDENCE,
            "resamples": resamples, "seed": seed, "claims": out}
