"""Scoring a workdir's test predictions: Table 3 on 21 and 16 joints, extra metrics, the claims.

The predictions are what ``tcjax.training.pipeline`` writes, ``<workdir>/predictions/test.npz``
(else ``test_seen.npz`` and ``test_unseen.npz`` together): per frame ``subject``, ``sequence``,
``frame``, the ground truth ``joints`` and one array per trained stream (``tables.STREAMS``),
world metres. A stream whose stage was not trained is absent from the file; it is left out of
every table, with a logged line naming the stage to train.

Scored frames: those of the table's test sequences where the truth and every present stream are
finite (a lost IMU frame has no FK estimate); all streams are scored on the same frames, so rows
compare. The frames left out are counted in the log and in the extra metrics. Seen subjects are
the protocol's (``tcjax.data.protocol.SEEN_SUBJECTS``); the others are unseen. Only this scorer (via
``tcjax.geometry.metrics`` and ``tcjax.evaluation.tables``) reads the ground truth.

The claims (``CLAIMS``, ``claims.json``) are judged on the unseen subjects' scored frames, 21
joints. Each has its difference ``margin_mm`` = baseline MPJPE − stream MPJPE (mm) over the
pooled frames, and a 95 % interval of it over whole test takes, a take being one (subject,
sequence): frames of a take are correlated (one performer, one motion), so a take, not a frame,
is the unit of evidence. The verdict's interval (``interval_mm``) is a t-interval over takes:
the frame-weighted margin ± Student's t quantile with T − 1 degrees of freedom times its
cluster-robust standard error (CR1: each take's mean margin, weighted by its share of the
frames; with equal takes, the textbook t-interval of the take means). With the 6 test takes of
the paper's protocol a percentile bootstrap of whole takes covers far less than its nominal
95 % (it cannot see the tails of a distribution it knows from 6 values), where the t-interval
keeps its coverage for take margins that are roughly normal; ``tests/test_claims.py`` simulates
both. The percentile bootstrap (``BOOTSTRAP_RESAMPLES`` resamples of T takes drawn with
replacement, seed ``BOOTSTRAP_SEED``, both streams' MPJPE recomputed on the pooled frames) stays
as a second column, ``bootstrap_interval_mm``. The verdict is ``holds`` when the interval lies
above 0, ``fails`` below, ``not resolved`` when it contains 0 or lies within ``NEGLIGIBLE_MM``
of it — and with a single take, where there is no take-to-take spread and no interval.
``holds`` (bool) stays in ``claims.json`` as the point estimate alone (the stream's MPJPE is
lower); read ``verdict``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from jax.scipy.special import betainc

from tcjax.data.protocol import SEEN_SUBJECTS
from tcjax.evaluation import tables
from tcjax.evaluation.tables import STREAM_NAMES, STREAMS
from tcjax.geometry import metrics
from tcjax.geometry.skeleton import EVAL_16, TOTALCAPTURE_21

logger = logging.getLogger(__name__)

TEST_SPLITS: tuple[str, ...] = ("test_seen", "test_unseen")
"""Read together when ``predictions/test.npz`` (their union) is absent."""

STAGE_OF_STREAM: Mapping[str, str] = {
    "pvh": "pvh",
    "pvh_tsp": "lstm",
    "imu": "none (the FK solve needs no training)",
    "imu_tsp": "lstm",
    "average": "lstm",
    "fused": "fusion",
    "mean_pose": "none (an older workdir: rerunning tcjax.main on it adds the stream)",
    "tri_cpm": "tricpm",
    "tri_cpm_tsp": "tricpm",
    "fused_tricpm": "tricpm (with lstm)",
}
"""The training stage (``--stages``) that makes each stream."""

CLAIMS: tuple[tuple[str, str], ...] = (
    ("pvh_tsp", "pvh"),
    ("imu_tsp", "imu"),
    ("fused", "pvh_tsp"),
    ("fused", "imu_tsp"),
    ("fused", "average"),
)
"""The paper's Table 3 statements as (stream, baseline), each meaning "stream has the lower MPJPE
on unseen subjects": each stream's temporal LSTM (TSP) lowers its error, and the fused estimate
beats both TSP streams and their average."""

BOOTSTRAP_RESAMPLES = 2000
"""Default number of bootstrap resamples behind each claim's interval."""
BOOTSTRAP_SEED = 0
"""Default seed of those resamples: a given input and seed give the same intervals."""
CONFIDENCE = 0.95
"""Coverage of the claims' intervals."""
INTERVAL_METHOD = (
    "t-interval over takes: the frame-weighted margin ± t(T−1) × its cluster-robust (CR1) "
    "standard error, takes (subject, sequence) as clusters")
"""What ``interval_mm`` is, as ``claims.json`` names it."""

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


# --- predictions ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Predictions:
    """The test frames of a workdir, in file order (``N`` frames).

    Attributes:
      subject_N, sequence_N, frame_N: which frame each row is (int, lower-case str, int).
      truth_NxJx3: ground truth, world metres.
      streams: ``{stream: (N, J, 3) world metres}`` in ``STREAMS`` order, present ones only.
      split_N, row_N: the tfds split and the row in it that each frame came from.
      missing: the streams of ``STREAMS`` absent from the files.
      cameras: the camera numbers (1-based) the vision stream saw, as the predictions files
        record them; None when they do not (written before they did) or differ between files.
    """

    subject_N: np.ndarray
    sequence_N: np.ndarray
    frame_N: np.ndarray
    truth_NxJx3: np.ndarray
    streams: dict[str, np.ndarray]
    split_N: np.ndarray
    row_N: np.ndarray
    missing: tuple[str, ...]
    cameras: tuple[int, ...] | None = None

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


def prediction_files(workdir: Path, split: str | None = None) -> dict[str, Path]:
    """``{split: path}`` of the test predictions in ``workdir``: ``test``, else the seen/unseen
    halves; or, given ``split`` (an evaluation split of the config, ``pvh_cams2468/test``), that
    split's file. FileNotFoundError naming the paths looked for when there are none."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        raise FileNotFoundError(f"workdir {workdir}: no such directory")
    directory = workdir / "predictions"
    if split is not None:
        path = directory / f"{split}.npz"
        if not path.is_file():
            have = sorted(str(p.relative_to(directory).with_suffix(""))
                          for p in directory.rglob("*.npz")) if directory.is_dir() else []
            raise FileNotFoundError(f"workdir {workdir}: no predictions of split {split!r} "
                                    f"({path}); it has {have or 'none'}. The config's "
                                    "data.eval_splits must include it")
        return {split: path}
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


def read_predictions_file(path: Path) -> tuple[dict[str, np.ndarray], int]:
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
    for stream in STREAMS:
        if stream in arrays and arrays[stream].shape != truth.shape:
            raise ValueError(
                f"{path}: {stream}: expected shape {truth.shape} (as joints), "
                f"got {arrays[stream].shape}"
            )
    if "cameras" in arrays and arrays["cameras"].ndim != 1:
        raise ValueError(f"{path}: cameras: expected shape (C,), got {arrays['cameras'].shape}")
    if n == 0:
        raise ValueError(f"{path}: holds no frames")
    return arrays, n


def load_predictions(workdir: str | Path, split: str | None = None) -> Predictions:
    """The test predictions of ``workdir`` (see the module docstring; ``split``: of that split
    alone, as ``prediction_files``), streams that some file lacks left out with a logged line
    naming the stage that makes them."""
    files = prediction_files(Path(workdir), split)
    parts = {split: read_predictions_file(path) for split, path in files.items()}
    present = [s for s in STREAMS if all(s in arrays for arrays, _ in parts.values())]
    for stream in STREAMS:
        if stream not in present:
            where = [str(files[split]) for split, (arrays, _) in parts.items()
                     if stream not in arrays]
            logger.log(
                logging.INFO if stream in tables.OPTIONAL_STREAMS else logging.WARNING,
                "stream %s (%s) is not in %s: not trained (stage: %s); left out of the tables",
                stream, STREAM_NAMES[stream], ", ".join(where), STAGE_OF_STREAM[stream])
    if not present:
        raise ValueError(f"{', '.join(map(str, files.values()))}: no stream of {STREAMS}")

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
        missing=tuple(s for s in STREAMS if s not in present and s not in tables.OPTIONAL_STREAMS),
        cameras=_cameras([arrays.get("cameras") for arrays, _ in parts.values()]),
    )


def _cameras(per_file: Sequence[np.ndarray | None]) -> tuple[int, ...] | None:
    """The camera numbers all the files record alike, else None."""
    found = {None if c is None else tuple(int(k) for k in c) for c in per_file}
    return found.pop() if len(found) == 1 else None


def scored_frames(preds: Predictions) -> tuple[np.ndarray, dict[str, int]]:
    """Bool ``(N,)``: frames of the table's test sequences where truth and every stream are
    finite; and how many frames each reason removed (``{"truth" | stream | "sequence": n}``)."""
    def finite(a: np.ndarray) -> np.ndarray:
        return np.all(np.isfinite(a), axis=(1, 2))

    in_table = np.isin(preds.sequence_N, list(tables.TEST_SEQUENCES))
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


# --- the claims, with intervals over whole takes --------------------------------------------------


def take_labels(subject_N: np.ndarray, sequence_N: np.ndarray) -> np.ndarray:
    """``(N,)`` str: each frame's take, ``"S<subject>/<sequence>"`` (a take is one sequence of one
    subject, the unit the claims' bootstrap draws)."""
    return np.char.add(np.char.add("S", np.asarray(subject_N).astype(str)),
                       np.char.add("/", np.asarray(sequence_N).astype(str)))


def frame_errors_mm(pred_NxJx3: np.ndarray, truth_NxJx3: np.ndarray) -> np.ndarray:
    """``(N,)`` mm: each frame's mean joint error (metres in); their mean is ``metrics.mpjpe``."""
    return metrics.joint_errors_mm(pred_NxJx3, truth_NxJx3).mean(axis=-1)


def take_sums(values_N: np.ndarray, take_N: np.ndarray, num_takes: int) -> np.ndarray:
    """``(T,)``: the sum of ``values_N`` over the frames of each take (``take_N``: 0..T−1)."""
    return np.bincount(take_N, weights=values_N, minlength=num_takes).astype(np.float64)


def take_draws(num_takes: int, resamples: int, seed: int) -> np.ndarray:
    """``(R, T)`` int: how many times each of ``T`` takes is drawn in each of ``R`` bootstrap
    resamples (``T`` draws with replacement, equally likely; each row sums to ``T``).
    ``numpy.random.default_rng(seed)``: the same arguments give the same draws."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(num_takes, np.full(num_takes, 1.0 / num_takes), size=resamples)


def resampled_means(sums_T: np.ndarray, counts_T: np.ndarray, draws_RxT: np.ndarray
                    ) -> np.ndarray:
    """``(R,)``: the mean per frame over the pooled frames of each resample, every frame of a
    drawn take counted as often as the take is drawn: ``(draws · sums) / (draws · counts)``."""
    return (draws_RxT @ sums_T) / (draws_RxT @ counts_T)


def percentile_interval(values_R: np.ndarray, confidence: float) -> tuple[float, float]:
    """The central ``confidence`` percentile interval of ``values_R`` (linear interpolation)."""
    lo, hi = np.quantile(values_R, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def student_t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile (``0 < p < 1``) of Student's t with ``df`` ≥ 1 degrees of freedom, by
    bisection on its CDF, the regularised incomplete beta: for x ≥ 0,
    ``P(T ≤ x) = 1 − ½ I(df / (df + x²); df/2, ½)`` (``jax.scipy.special.betainc``, float32:
    accurate to about 1e-5 relative, far below the intervals' rounding)."""
    if not 0 < p < 1 or df < 1:
        raise ValueError(f"p must be in (0, 1) and df >= 1, got {p}, {df}")
    if p < 0.5:
        return -student_t_quantile(1 - p, df)
    tail = 1.0 - p  # P(T > x) = ½ I(df / (df + x²); df/2, ½), decreasing in x

    def upper(x: float) -> float:
        return 0.5 * float(betainc(df / 2, 0.5, df / (df + x * x)))

    lo, hi = 0.0, 1.0
    while upper(hi) > tail:
        hi *= 2.0
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if upper(mid) > tail else (lo, mid)
        if hi - lo < 1e-9 * max(1.0, hi):
            break
    return (lo + hi) / 2


def take_t_interval(margin_N: np.ndarray, take_N: np.ndarray, confidence: float
                    ) -> tuple[float, float] | None:
    """The t-interval over takes of the frame-weighted mean of ``margin_N`` (``(N,)``; ``take_N``
    its frames' takes, 0..T−1): mean ± t(T−1) · SE, SE² = T/(T−1) · Σ_t w_t² (d_t − mean)² with
    d_t the take's mean and w_t its share of the frames (the cluster-robust CR1 variance of a
    weighted mean). None with fewer than two takes."""
    num_takes = int(take_N.max()) + 1
    if num_takes < 2:
        return None
    counts = take_sums(np.ones(len(take_N)), take_N, num_takes)
    d_T = take_sums(margin_N, take_N, num_takes) / counts
    w_T = counts / counts.sum()
    mean = float(w_T @ d_T)
    se = math.sqrt(num_takes / (num_takes - 1) * float(np.sum(w_T**2 * (d_T - mean) ** 2)))
    half = student_t_quantile((1 + confidence) / 2, num_takes - 1) * se
    return mean - half, mean + half


NEGLIGIBLE_MM = 0.05
"""Differences this small (half the tables' 0.1 mm resolution) decide no claim: a stage that
passes its input through (its step 0 kept) differs from it by float rounding alone, which a
zero-width interval would otherwise call a win or a loss."""


def verdict(interval_mm: tuple[float, float] | None) -> str:
    """``"holds"`` when the interval of baseline − stream lies above ``NEGLIGIBLE_MM``,
    ``"fails"`` below −``NEGLIGIBLE_MM``, ``"not resolved"`` when it reaches into
    [−``NEGLIGIBLE_MM``, ``NEGLIGIBLE_MM``] or there is none (fewer than two takes)."""
    if interval_mm is None:
        return "not resolved"
    lo, hi = interval_mm
    return ("holds" if lo > NEGLIGIBLE_MM else "fails" if hi < -NEGLIGIBLE_MM
            else "not resolved")


def claim_interval(stream_N: np.ndarray, baseline_N: np.ndarray, take_N: np.ndarray,
                   draws_RxT: np.ndarray | None, confidence: float) -> dict[str, Any]:
    """One claim from per-frame errors (mm, ``(N,)`` each, the same frames): both MPJPEs,
    ``margin_mm`` (baseline − stream), the point-estimate ``holds``, the t-interval over takes
    of the margin (``interval_mm``, ``[lo, hi]``, ``take_t_interval``) and its ``verdict``, and
    the percentile bootstrap of whole takes (``bootstrap_interval_mm``). Both intervals are None
    with fewer than two takes, where nothing shows the spread between takes.

    ``take_N``: each frame's take, 0..T−1; ``draws_RxT``: ``take_draws`` (both streams are
    resampled with the same draws, so the interval is of their paired difference)."""
    num_takes = int(take_N.max()) + 1
    a, b = float(stream_N.mean()), float(baseline_N.mean())
    margin_N = baseline_N - stream_N
    interval = take_t_interval(margin_N, take_N, confidence)
    bootstrap = None
    if num_takes >= 2 and draws_RxT is not None:
        counts = take_sums(np.ones(len(take_N)), take_N, num_takes)
        sums = take_sums(margin_N, take_N, num_takes)
        bootstrap = percentile_interval(resampled_means(sums, counts, draws_RxT), confidence)
    return {"stream_mm": a, "baseline_mm": b, "margin_mm": b - a, "holds": bool(a < b),
            "interval_mm": None if interval is None else list(interval),
            "verdict": verdict(interval),
            "bootstrap_interval_mm": None if bootstrap is None else list(bootstrap),
            "bootstrap_verdict": verdict(bootstrap)}


def claims_check(
    errors_N: Mapping[str, np.ndarray],
    takes_N: np.ndarray,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> list[dict[str, Any]]:
    """The paper's claims (``CLAIMS``) as data, from per-frame errors on unseen subjects.

    ``errors_N``: ``{stream: (N,) mm}`` (``frame_errors_mm``) of the present streams, on the same
    ``N`` frames; ``takes_N``: ``(N,)`` the take of each frame (any labels, ``take_labels``).
    Each claim: ``claim``, ``stream``, ``baseline``, both MPJPEs (mm), ``margin_mm`` (baseline −
    stream), ``holds`` (the point estimate alone: the stream's MPJPE is lower), ``interval_mm``
    and ``verdict`` (``claim_interval``), ``takes`` and ``resamples``. A claim with a stream absent
    or no frames has None for what cannot be told (``verdict`` too). Deterministic for ``seed``.
    """
    if resamples < 1 or not 0 < confidence < 1:
        raise ValueError(f"resamples must be >= 1 and confidence in (0, 1), got {resamples}, "
                         f"{confidence}")
    _, take_N = np.unique(np.asarray(takes_N), return_inverse=True)
    num_takes = int(take_N.max()) + 1 if len(take_N) else 0
    draws = take_draws(num_takes, resamples, seed) if num_takes >= 2 else None
    out = []
    for stream, baseline in CLAIMS:
        c: dict[str, Any] = {"claim": f"{STREAM_NAMES[stream]} beats {STREAM_NAMES[baseline]}",
                             "stream": stream, "baseline": baseline}
        if num_takes and stream in errors_N and baseline in errors_N:
            c |= claim_interval(errors_N[stream], errors_N[baseline], take_N, draws, confidence)
        else:
            c |= {k: float(errors_N[s].mean()) if num_takes and s in errors_N else None
                  for k, s in (("stream_mm", stream), ("baseline_mm", baseline))}
            c |= {"margin_mm": None, "holds": None, "interval_mm": None, "verdict": None,
                  "bootstrap_interval_mm": None, "bootstrap_verdict": None}
        out.append(c | {"takes": num_takes, "resamples": resamples})
    return out


def claims_summary(p: Predictions, groups_N: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                   seed: int = BOOTSTRAP_SEED) -> dict[str, Any]:
    """``claims.json``: the claims (``claims_check``) on the unseen frames of the scored ``p``
    (``groups_N``: ``subject_groups``), 21 joints, with what the interval is."""
    m = groups_N == "unseen"
    errors = {s: frame_errors_mm(a[m], p.truth_NxJx3[m]) for s, a in p.streams.items()}
    takes = take_labels(p.subject_N[m], p.sequence_N[m])
    return {
        "on": "unseen subjects, 21 joints, MPJPE (mm), frames of extra_metrics.json",
        "frames": int(m.sum()),
        "takes": len(set(takes.tolist())),
        "interval": f"{CONFIDENCE:.0%} {INTERVAL_METHOD}, of margin_mm (baseline − stream)",
        "bootstrap_interval": (f"{CONFIDENCE:.0%} percentile bootstrap of margin_mm: whole "
                               "takes drawn with replacement, both streams' MPJPE over the "
                               "pooled frames"),
        "verdicts": "holds: interval above 0; fails: below 0; not resolved: it contains 0, or "
                    "fewer than 2 takes (no interval). holds (bool): the point estimate alone",
        "confidence": CONFIDENCE,
        "resamples": resamples,
        "seed": seed,
        "claims": claims_check(errors, takes, resamples, seed),
    }


@dataclasses.dataclass(frozen=True)
class Scores:
    """Everything the tables say: Table 3 on 21 and 16 joints, the extra metrics, the claims."""

    table21: tables.Table
    table16: tables.Table
    extra: dict[str, Any]
    claims: dict[str, Any]
    frames: Predictions
    """The scored frames."""


def score(preds: Predictions, resamples: int = BOOTSTRAP_RESAMPLES,
          seed: int = BOOTSTRAP_SEED) -> Scores:
    """Scores ``preds`` on the frames of ``scored_frames``; ValueError when none is left.
    ``resamples``, ``seed``: the claims' bootstrap (``claims_check``)."""
    keep, dropped = scored_frames(preds)
    if not keep.any():
        raise ValueError(f"no test frame can be scored: of {len(keep)} frames, {dropped} are "
                         "not finite or not a test sequence of the table")
    p = preds.subset(keep)
    idx16 = TOTALCAPTURE_21.indices(EVAL_16) if p.truth_NxJx3.shape[1] == 21 else None
    table21 = tables.paper_table(p.streams, p.truth_NxJx3, p.subject_N, p.sequence_N.tolist(),
                                 SEEN_SUBJECTS)
    table16 = (
        tables.paper_table(p.streams, p.truth_NxJx3, p.subject_N, p.sequence_N.tolist(),
                           SEEN_SUBJECTS, joint_indices=idx16)
        if idx16 is not None else {}
    )
    groups = subject_groups(p.subject_N)
    extra = {
        "frames": {"scored": int(keep.sum()), "total": len(keep), "left_out": dropped,
                   "seen": int((groups == "seen").sum()),
                   "unseen": int((groups == "unseen").sum())},
        "seen_subjects": list(SEEN_SUBJECTS),
        "cameras": None if preds.cameras is None else list(preds.cameras),
        "missing_streams": list(preds.missing),
        "joints21": extra_metrics(p.streams, p.truth_NxJx3, groups),
    }
    if idx16 is not None:
        extra["joints16"] = extra_metrics(
            {s: metrics.select_joints(a, idx16) for s, a in p.streams.items()},
            metrics.select_joints(p.truth_NxJx3, idx16), groups)
    return Scores(table21, table16, extra, claims_summary(p, groups, resamples, seed), p)


# --- as text -------------------------------------------------------------------------------------


def _mm(v: float | None) -> str:
    return "–" if v is None or math.isnan(v) else f"{v:.1f}"


def format_extra(extra_joints: Mapping[str, Mapping[str, Mapping[str, float | None]]]) -> str:
    """Markdown of one ``extra_metrics`` result: a row per stream, a column per metric × group."""
    head = [f"{EXTRA_NAMES[m]} {g}" for m in EXTRA_METRICS for g in GROUPS]
    lines = ["| mm | " + " | ".join(head) + " |", "| --- |" + " ---: |" * len(head)]
    for stream, row in extra_joints.items():
        cells = [_mm(row[m][g]) for m in EXTRA_METRICS for g in GROUPS]
        lines.append(f"| {STREAM_NAMES[stream]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _ci(interval: Sequence[float] | None, takes: int, confidence: float, name: str) -> str:
    if interval is None:
        return f"[no {name}: {takes} take, no spread between takes]"
    return f"[{confidence * 100:g} % {name} {_mm(interval[0])}, {_mm(interval[1])}]"


def _claim_line(c: Mapping[str, Any], confidence: float) -> str:
    """``- <claim>: a vs b mm, difference d mm [95 % t-CI lo, hi] — <verdict> (bootstrap
    [lo, hi]: <verdict>)``."""
    head = f"- {c['claim']}: {_mm(c['stream_mm'])} vs {_mm(c['baseline_mm'])} mm"
    if c["verdict"] is None:
        return f"{head} — n/a"
    line = (f"{head}, difference {_mm(c['margin_mm'])} mm "
            f"{_ci(c['interval_mm'], c['takes'], confidence, 't-CI')} — {c['verdict']}")
    if "bootstrap_interval_mm" in c:
        line += (f" (bootstrap {_ci(c['bootstrap_interval_mm'], c['takes'], confidence, 'CI')}:"
                 f" {c['bootstrap_verdict']})")
    return line


def format_claims(claims: Mapping[str, Any]) -> str:
    """One line per claim: both errors, their difference (baseline − stream) with its
    t-interval over takes and the verdict (``n/a`` when it cannot be told), then the percentile
    bootstrap's interval and verdict."""
    confidence = claims.get("confidence", CONFIDENCE)
    lines = [f"The paper's claims on {claims['on']} ({claims['frames']} frames, "
             f"{claims['takes']} takes; verdicts by the t-interval over takes, t(T−1) × the "
             f"cluster-robust standard error; beside it {claims['resamples']} bootstrap "
             f"resamples of whole takes, seed {claims['seed']}):"]
    lines += [_claim_line(c, confidence) for c in claims["claims"]]
    return "\n".join(lines) + "\n"
