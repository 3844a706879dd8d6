"""rlcore.stats against rliable (Agarwal et al. 2021), the field's reference implementation,
on the same scores. Skipped where rliable is not installed (it is in the `dev` extra)."""

import numpy as np
import pytest

from rlcore import stats

rly = pytest.importorskip("rliable.library")
metrics = pytest.importorskip("rliable.metrics")


@pytest.mark.parametrize(("runs", "tasks"), [(4, 1), (20, 1), (12, 3), (100, 2)])
def test_iqm_equals_rliable_when_four_divides_the_sample(runs, tasks):
    """Bug caught: a trimming rule other than the middle 50% (e.g. 10%/90%, or the median)."""
    scores = np.random.default_rng(runs).standard_t(3, size=(runs, tasks))
    assert stats.iqm(scores) == pytest.approx(metrics.aggregate_iqm(scores), rel=1e-12)


def test_iqm_fractional_rule_differs_from_rliable_only_by_boundary_weights():
    """rlcore's IQM gives the boundary samples fractional weight when 4 does not divide n
    (rliable's scipy trim_mean drops whole samples): both stay within the 25-75% range."""
    x = np.arange(10.0) ** 2
    ours, ref = stats.iqm(x), metrics.aggregate_iqm(x[:, None])
    lo, hi = np.quantile(x, [0.25, 0.75])
    assert lo <= ours <= hi and lo <= ref <= hi
    assert ours != ref  # 10 samples: the rules differ, and the docs say so


@pytest.mark.parametrize("statistic", ["iqm", "mean"])
def test_percentile_bootstrap_interval_matches_rliable(statistic):
    """Bug caught: a basic (reflected) instead of percentile interval, resampling within
    runs, the wrong tail probabilities (e.g. 5%/95% for a 95% interval)."""
    scores = np.random.default_rng(7).gamma(2.0, 50.0, size=(24, 1))
    ours_fn = stats.iqm if statistic == "iqm" else np.mean
    ref_fn = metrics.aggregate_iqm if statistic == "iqm" else metrics.aggregate_mean
    np.random.seed(0)  # noqa: NPY002  (rliable, via arch, draws from numpy's global generator)
    reps = 1000 if statistic == "iqm" else 4000  # rliable's IQM costs about 3 ms a resample
    _, ci = rly.get_interval_estimates({"x": scores}, lambda s: np.array([ref_fn(s)]), reps=reps)
    ref_low, ref_high = ci["x"][:, 0]
    low, high = stats.bootstrap_ci(scores[:, 0], ours_fn, n_resamples=20_000, seed=0)
    width = ref_high - ref_low
    assert low == pytest.approx(ref_low, abs=0.05 * width)
    assert high == pytest.approx(ref_high, abs=0.05 * width)
    # summarize reports the same intervals under the names the reports print
    row = stats.summarize(scores[:, 0], n_resamples=20_000)
    key = "iqm_ci" if statistic == "iqm" else "ci"
    assert row[f"{key}_low"] == pytest.approx(ref_low, abs=0.06 * width)
    assert row[f"{key}_high"] == pytest.approx(ref_high, abs=0.06 * width)
