"""tcjax.evaluation.scoring's claims: the t-interval over whole test takes that gives the verdict,
the percentile bootstrap of whole takes beside it, on per-frame errors with known answers, their
coverage with six takes, and both in claims.json and evaluation.md."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from tcjax import evaluate
from tcjax.evaluation import scoring
from tcjax.geometry import metrics
from tests.helpers import FRAMES, pred_arrays, pred_workdir


def _takes(*frames_per_take):
    """``(N,)`` take labels: take k repeated ``frames_per_take[k]`` times."""
    return np.repeat([f"t{k}" for k in range(len(frames_per_take))], frames_per_take)


def _errors(take_N, per_take_mm):
    """``(N,)`` per-frame errors: the take's value for every frame of a take."""
    _, index = np.unique(take_N, return_inverse=True)
    return np.asarray(per_take_mm, np.float64)[index]


def _claim(stream_N, baseline_N, take_N, **kwargs):
    """The "PVH-TSP beats PVH" claim of ``claims_check`` on these per-frame errors."""
    got = scoring.claims_check({"pvh_tsp": stream_N, "pvh": baseline_N}, take_N, **kwargs)
    return next(c for c in got if (c["stream"], c["baseline"]) == ("pvh_tsp", "pvh"))


def test_a_constant_difference_collapses_the_interval_to_the_point():
    rng = np.random.default_rng(1)
    takes = _takes(7, 3, 12, 5)
    stream = rng.uniform(20, 90, size=len(takes))  # varies by frame and by take
    c = _claim(stream, stream + 12.5, takes)
    assert c["margin_mm"] == pytest.approx(12.5)
    assert c["interval_mm"] == pytest.approx([12.5, 12.5], abs=1e-9)
    assert c["bootstrap_interval_mm"] == pytest.approx([12.5, 12.5], abs=1e-9)
    assert (c["verdict"], c["holds"], c["takes"], c["resamples"]) == ("holds", True, 4, 2000)
    assert _claim(stream + 12.5, stream, takes)["verdict"] == "fails"


def test_takes_that_disagree_in_sign_are_not_resolved():
    takes = _takes(10, 10)
    c = _claim(np.zeros(20), _errors(takes, [10.0, -10.0]), takes)
    # Resamples draw {t0, t0}, {t0, t1} or {t1, t1}: +10, 0, −10 mm, the ends 1/4 each.
    assert c["bootstrap_interval_mm"] == pytest.approx([-10.0, 10.0])
    # Two take means ±10: SE = 10, t(1) = 12.706.
    assert c["interval_mm"] == pytest.approx([-127.062, 127.062], rel=1e-4)
    assert c["margin_mm"] == pytest.approx(0.0)
    assert c["verdict"] == "not resolved"


def test_differences_of_one_sign_in_every_take_hold():
    takes = _takes(4, 9, 6, 2, 8)
    c = _claim(np.full(len(takes), 50.0), _errors(takes, [55, 58, 70, 51, 64]), takes)
    for key in ("interval_mm", "bootstrap_interval_mm"):
        lo, hi = c[key]
        assert 1.0 <= lo < c["margin_mm"] < hi <= 20.0
    assert c["verdict"] == c["bootstrap_verdict"] == "holds"


def test_resampling_is_by_take_not_by_frame():
    """A long take better by 10 mm and a short one worse by 10 mm. By take, a quarter of the
    resamples hold the short take twice and nothing else (−10 mm), so the interval reaches −10;
    by frame, the two short-take frames are lost among 102 and it would lie near +9.6 mm."""
    takes = _takes(100, 2)
    c = _claim(np.zeros(102), _errors(takes, [10.0, -10.0]), takes)
    assert c["bootstrap_interval_mm"] == pytest.approx([-10.0, 10.0])
    assert c["verdict"] == c["bootstrap_verdict"] == "not resolved"
    assert c["margin_mm"] == pytest.approx(980 / 102)


def test_each_resample_pools_all_frames_of_the_drawn_takes():
    """The vectorised resamples against the plain recipe: concatenate the drawn takes' frames,
    compute both MPJPEs with tcjax.geometry.metrics, subtract."""
    rng = np.random.default_rng(2)
    takes = _takes(3, 8, 5)
    n = len(takes)
    truth = rng.normal(size=(n, 21, 3))
    pred_a = truth + rng.normal(size=(n, 21, 3)) * 0.02
    pred_b = truth + rng.normal(size=(n, 21, 3)) * 0.03 + [0.01, 0.0, 0.0]
    err_a, err_b = (scoring.frame_errors_mm(p, truth) for p in (pred_a, pred_b))
    draws = scoring.take_draws(3, 50, seed=7)
    assert draws.shape == (50, 3) and (draws.sum(axis=1) == 3).all()
    _, take_n = np.unique(takes, return_inverse=True)
    counts = scoring.take_sums(np.ones(n), take_n, 3)
    got = scoring.resampled_means(scoring.take_sums(err_b - err_a, take_n, 3), counts, draws)
    for r in range(len(draws)):
        rows = np.concatenate([np.flatnonzero(take_n == t) for t in range(3)
                               for _ in range(draws[r, t])])
        want = (metrics.mpjpe(pred_b[rows], truth[rows])
                - metrics.mpjpe(pred_a[rows], truth[rows]))
        assert got[r] == pytest.approx(want, rel=1e-9)


def test_the_interval_is_deterministic_for_a_seed():
    rng = np.random.default_rng(3)
    takes = _takes(5, 6, 7, 8, 9, 4)
    stream = rng.uniform(30, 60, size=len(takes))
    baseline = stream + _errors(takes, [-3, 8, 1, 5, -1, 6]) + rng.normal(size=len(takes))
    first = _claim(stream, baseline, takes, resamples=500, seed=11)
    assert _claim(stream, baseline, takes, resamples=500, seed=11) == first
    second = _claim(stream, baseline, takes, resamples=500, seed=12)
    assert second["bootstrap_interval_mm"] != first["bootstrap_interval_mm"]
    assert second["interval_mm"] == first["interval_mm"]  # the t-interval draws nothing
    assert first["resamples"] == 500


def test_one_take_gives_no_interval_and_is_not_resolved():
    takes = _takes(30)
    c = _claim(np.full(30, 40.0), np.full(30, 90.0), takes)
    assert c["margin_mm"] == pytest.approx(50.0) and c["holds"] is True
    assert c["interval_mm"] is None and c["verdict"] == "not resolved" and c["takes"] == 1
    assert c["bootstrap_interval_mm"] is None
    line = scoring.format_claims({"on": "x", "frames": 30, "takes": 1, "resamples": 2000,
                                  "seed": 0, "claims": [c]})
    assert "- PVH-TSP beats PVH: 40.0 vs 90.0 mm, difference 50.0 mm [no t-CI: 1 take" in line
    assert line.rstrip().endswith("— not resolved (bootstrap [no CI: 1 take, no spread between "
                                  "takes]: not resolved)")


def test_a_missing_stream_or_bad_parameters():
    takes = _takes(3, 3)
    got = scoring.claims_check({"pvh": np.full(6, 30.0)}, takes)
    c = next(c for c in got if c["baseline"] == "pvh")
    assert c["baseline_mm"] == pytest.approx(30.0) and c["stream_mm"] is None
    assert c["verdict"] is None and c["interval_mm"] is None and c["holds"] is None
    with pytest.raises(ValueError, match="resamples"):
        scoring.claims_check({}, takes, resamples=0)


def test_a_stream_passed_through_is_neither_better_nor_worse():
    """A stage that kept its step 0 returns its input up to float rounding: no verdict."""
    takes = _takes(5, 5, 5)
    baseline = np.random.default_rng(6).uniform(30, 60, size=15)
    c = _claim(baseline - 1e-6, baseline, takes)
    assert c["verdict"] == c["bootstrap_verdict"] == "not resolved"
    c = _claim(baseline + 1e-6, baseline, takes)
    assert c["verdict"] == "not resolved"


def test_the_t_interval_is_scipys_over_take_means_when_takes_are_equal():
    rng = np.random.default_rng(4)
    takes = _takes(*[9] * 6)
    margin_T = np.array([4.0, -2.0, 7.5, 1.0, 3.0, 6.0])
    baseline = rng.uniform(40, 80, size=len(takes))
    stream = baseline - _errors(takes, margin_T) + rng.normal(size=len(takes))
    c = _claim(stream, baseline, takes)
    _, index = np.unique(takes, return_inverse=True)
    means = np.bincount(index, baseline - stream) / 9
    want = stats.t.interval(0.95, 5, loc=means.mean(), scale=stats.sem(means))
    assert c["interval_mm"] == pytest.approx(list(want), rel=1e-5)
    assert c["margin_mm"] == pytest.approx(means.mean())


def test_the_t_interval_weights_takes_by_their_frames():
    """Unequal takes: the centre is the frame-weighted margin (the pooled MPJPEs' difference),
    the spread the cluster-robust CR1 variance, computed here by hand."""
    takes = _takes(2, 6, 12)
    c = _claim(np.zeros(20), _errors(takes, [30.0, 0.0, 10.0]), takes)
    w = np.array([2, 6, 12]) / 20
    mean = w @ [30.0, 0.0, 10.0]
    se = np.sqrt(3 / 2 * np.sum(w**2 * (np.array([30.0, 0.0, 10.0]) - mean) ** 2))
    half = stats.t.ppf(0.975, 2) * se
    assert c["margin_mm"] == pytest.approx(mean)
    assert c["interval_mm"] == pytest.approx([mean - half, mean + half], rel=1e-5)


def test_with_six_takes_the_t_interval_keeps_its_coverage_and_the_bootstrap_does_not():
    """Six takes whose margins are normal about a true 5 mm: over 400 test sets the t-interval
    covers the truth about 95 % of the time, the percentile bootstrap of whole takes well below
    it (about 85 %: it knows the spread from 6 values and no more)."""
    rng = np.random.default_rng(5)
    takes = _takes(*[20] * 6)
    covered = {"interval_mm": 0, "bootstrap_interval_mm": 0}
    trials = 400
    for trial in range(trials):
        margin_T = 5.0 + 10.0 * rng.normal(size=6)
        baseline = 50.0 + rng.normal(size=len(takes))
        stream = baseline - _errors(takes, margin_T)
        c = _claim(stream, baseline, takes, resamples=500, seed=trial)
        for key in covered:
            lo, hi = c[key]
            covered[key] += lo <= 5.0 <= hi
    t_cover, boot_cover = (covered[k] / trials for k in ("interval_mm", "bootstrap_interval_mm"))
    assert 0.92 <= t_cover <= 0.98
    assert boot_cover < 0.90 and boot_cover < t_cover - 0.05


def test_student_t_quantiles_agree_with_scipy():
    for df in (1, 2, 5, 30):
        for p in (0.6, 0.9, 0.975, 0.025):
            assert scoring.student_t_quantile(p, df) == pytest.approx(stats.t.ppf(p, df),
                                                                      rel=1e-5)
    with pytest.raises(ValueError, match="df >= 1"):
        scoring.student_t_quantile(0.975, 0)


def test_claims_json_and_evaluation_md_carry_the_interval(tmp_path):
    arrays = pred_arrays()
    # Make S4 walking2's PVH-TSP 10 mm worse than PVH (60 against 50 mm), acting3's stays 20 mm
    # better: the point estimate holds (+5 mm), the two takes disagree, so it is not resolved.
    s4 = (arrays["subject"] == 4) & (arrays["sequence"] == "walking2")
    arrays["pvh_tsp"][s4] = arrays["joints"][s4] + [0.06, 0.0, 0.0]
    result = evaluate.evaluate(pred_workdir(tmp_path, arrays), tmp_path / "out", pictures=False)
    claims = json.loads((tmp_path / "out" / "claims.json").read_text())
    assert (claims["takes"], claims["resamples"], claims["seed"]) == (2, 2000, 0)
    assert claims["frames"] == 2 * FRAMES
    by = {(c["stream"], c["baseline"]): c for c in claims["claims"]}
    tsp = by[("pvh_tsp", "pvh")]
    assert tsp["margin_mm"] == pytest.approx(5.0, abs=1e-3)
    assert tsp["holds"] is True and tsp["verdict"] == "not resolved"
    assert tsp["bootstrap_interval_mm"] == pytest.approx([-10.0, 20.0], abs=1e-3)
    # Take margins −10 and +20 mm: SE 15, t(1) = 12.706.
    assert tsp["interval_mm"] == pytest.approx([5 - 190.593, 5 + 190.593], rel=1e-4)
    avg = by[("fused", "average")]
    assert avg["interval_mm"] == pytest.approx([15.0, 15.0], abs=1e-3)
    assert (avg["verdict"], avg["takes"], avg["resamples"]) == ("holds", 2, 2000)
    text = (tmp_path / "out" / "evaluation.md").read_text()
    assert "- Fused beats Average: 20.0 vs 35.0 mm, difference 15.0 mm [95 % t-CI 15.0, 15.0] " \
        "— holds (bootstrap [95 % CI 15.0, 15.0]: holds)" in text
    assert "- PVH-TSP beats PVH: 45.0 vs 50.0 mm, difference 5.0 mm [95 % t-CI -185.6, 195.6] " \
        "— not resolved (bootstrap [95 % CI -10.0, 20.0]: not resolved)" in text
    assert "t-interval over takes" in claims["interval"]
    assert "2 takes" in result.text
