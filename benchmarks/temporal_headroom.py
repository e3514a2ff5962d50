"""What a look-back window could take from a stream's errors: per stream, the test MPJPE of the
causal mean of its last L estimates within each take, beside the stream itself and its LSTM's
(``<stream>_tsp``), over all test frames and over the unseen subjects'.

    python -m benchmarks.temporal_headroom [--workdir work/demo] [--lengths 1,2,3,5]
        [--streams pvh,imu,tri_cpm]

It reads ``<workdir>/predictions/test.npz`` (``tcjax.training.pipeline``). The mean of the last L
frames removes what differs from frame to frame (noise) and adds the lag of L/2 frames of
motion; it cannot remove what neighbouring frames share (a bias of the body's shape, a heading
flipped for a whole take). So when no L > 1 lowers the error, the stream's error is nearly all
of the second kind, and a temporal model with a short look-back (the paper's 5 frames) has
little to remove; an LSTM can do more than a mean (it sees the motion), but not undo an error
that its window shows the same in every frame. Measured on the demo (docs/ablations.md,
"Why the temporal LSTMs do not help on the demo").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from absl import app, flags

from tcjax.data.protocol import SEEN_SUBJECTS

FLAGS = flags.FLAGS


def _define_flags() -> None:
    """The command line's flags, defined when run as a script only (so that importing
    :func:`causal_mean` defines none beside another module's)."""
    flags.DEFINE_string("workdir", "work/demo", "a trained pipeline's working directory")
    flags.DEFINE_list("lengths", ["1", "2", "3", "5"], "look-backs L, frames")
    flags.DEFINE_list("streams", ["pvh", "imu", "tri_cpm"],
                      "streams of predictions/test.npz (absent ones are skipped)")


def causal_mean(estimates_NxJx3: np.ndarray, takes_N: np.ndarray, frames_N: np.ndarray,
                length: int) -> np.ndarray:
    """Per row, the mean of the estimates of its take's last ``length`` frames up to and
    including its own (fewer at a take's start), rows in any order."""
    if length < 1:
        raise ValueError(f"length: expected at least 1 frame, got {length}")
    out = np.empty_like(estimates_NxJx3)
    for take in np.unique(takes_N):
        rows = np.flatnonzero(takes_N == take)
        rows = rows[np.argsort(frames_N[rows], kind="stable")]
        sums = np.cumsum(np.concatenate([np.zeros_like(estimates_NxJx3[:1]),
                                         estimates_NxJx3[rows]]), axis=0)
        end = np.arange(1, len(rows) + 1)
        start = np.maximum(0, end - length)
        out[rows] = (sums[end] - sums[start]) / (end - start)[:, None, None]
    return out


def mpjpe_mm(estimates_NxJx3: np.ndarray, joints_NxJx3: np.ndarray) -> float:
    return float(1000 * np.linalg.norm(estimates_NxJx3 - joints_NxJx3, axis=-1).mean())


def main(argv: list[str]) -> None:
    del argv
    path = Path(FLAGS.workdir) / "predictions" / "test.npz"
    if not path.exists():
        raise app.UsageError(f"--workdir: {path} not found; train and evaluate first")
    p = np.load(path)
    lengths = [int(v) for v in FLAGS.lengths]
    takes = np.char.add(p["subject"].astype(str), np.char.add("/", p["sequence"].astype(str)))
    unseen = ~np.isin(p["subject"], SEEN_SUBJECTS)

    def cell(estimates_NxJx3: np.ndarray) -> str:
        return (f"{mpjpe_mm(estimates_NxJx3, p['joints']):.1f} "
                f"({mpjpe_mm(estimates_NxJx3[unseen], p['joints'][unseen]):.1f})")

    header = ["stream", *(f"mean of last {n}" for n in lengths), "TSP"]
    print(f"MPJPE (mm) on {path}: all test frames (unseen subjects)")
    print("| " + " | ".join(header) + " |")
    print("| --- |" + " ---: |" * (len(header) - 1))
    for stream in FLAGS.streams:
        if stream not in p:
            continue
        cells = [cell(causal_mean(p[stream], takes, p["frame"], n)) for n in lengths]
        tsp = f"{stream}_tsp"
        cells.append(cell(p[tsp]) if tsp in p else "—")
        print(f"| {stream} | " + " | ".join(cells) + " |")

if __name__ == "__main__":
    _define_flags()
    app.run(main)
