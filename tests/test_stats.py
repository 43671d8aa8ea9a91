"""Tests for ccalib.stats against theory, brute force, scipy and rliable."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.stats as ss

from ccalib import stats
from ccalib.stats import (
    DegenerateIntervalWarning,
    bootstrap_ci,
    bootstrap_distribution,
    flag_below_r_min,
    headline,
    improvement_ratio,
    iqm,
    probability_of_improvement,
    ratio_table,
    seed_filter,
    summarise,
)
from ccalib.stats import bootstrap as stats_bootstrap


def _trim(a: np.ndarray, axis: int = -1) -> np.ndarray:
    return ss.trim_mean(a, 0.25, axis=axis)


def _headline_scipy(*cols: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean over shift columns of the per-column IQM, for scipy's paired bootstrap."""
    return np.mean([_trim(c, axis) for c in cols], axis=0)


def _chunk(x: np.ndarray) -> int:
    """The resample batch ccalib uses for data of this shape (to share scipy's stream)."""
    return max(1, stats_bootstrap._CHUNK_ELEMENTS // x.size)


def test_package_re_exports_its_api():
    # docs/architecture.md#stable-public-interfaces: ``from ccalib.stats import improvement_ratio, iqm, bootstrap_ci`` etc.
    for name in stats.__all__:
        assert getattr(stats, name) is not None, name
    assert stats.bootstrap_ci.__module__ == "ccalib.stats.intervals"
    assert stats._CHUNK_ELEMENTS == stats_bootstrap._CHUNK_ELEMENTS


@pytest.fixture
def ratios() -> np.ndarray:
    """(25 seeds, 6 shifts) skewed positive ratios with a seed effect shared across shifts."""
    rng = np.random.default_rng(123)
    seed_effect = rng.normal(0, 0.3, size=(25, 1))
    return np.exp(seed_effect + rng.normal(0.1, 0.2, size=(25, 6)))


# ---------------------------------------------------------------- improvement ratio


def test_improvement_ratio_elementwise_matches_formula() -> None:
    mu_c = np.array([[450.0, 200.0], [30.0, 500.0]])
    mu_u = np.array([[300.0, 250.0], [10.0, 500.0]])
    got = improvement_ratio(mu_c, mu_u, r_min=0.0)
    np.testing.assert_allclose(got, mu_c / mu_u)
    # Negative-reward env: -50 beats -100, so the ratio must exceed 1 (thesis §5.1).
    assert improvement_ratio(-50.0, -100.0, r_min=-200.0) == pytest.approx(1.5)


def test_improvement_ratio_zero_denominator_raises_or_nans() -> None:
    with pytest.raises(ValueError, match="mu_uncalibrated == r_min"):
        improvement_ratio([1.0, 2.0], [0.0, 1.0], r_min=0.0)
    with pytest.warns(RuntimeWarning, match="divides by zero"):
        got = improvement_ratio([1.0, 2.0], [0.0, 1.0], r_min=0.0, on_zero="nan")
    assert np.isnan(got[0]) and got[1] == 2.0


def test_improvement_ratio_warns_below_r_min_and_validates() -> None:
    with pytest.warns(UserWarning, match="below r_min"):
        improvement_ratio([-300.0], [-100.0], r_min=-200.0)
    with pytest.raises(ValueError, match="r_min"):
        improvement_ratio([1.0], [1.0], r_min=float("nan"))
    with pytest.raises(ValueError, match="mu_calibrated"):
        improvement_ratio([np.nan], [1.0], r_min=0.0)
    with pytest.raises(ValueError, match="on_zero"):
        improvement_ratio([1.0], [1.0], r_min=0.0, on_zero="inf")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="broadcast"):
        improvement_ratio([1.0, 2.0], [1.0, 2.0, 3.0], r_min=0.0)


# ---------------------------------------------------------------- IQM


@pytest.mark.parametrize(
    ("shape", "axis"),
    [((1,), 0), ((2,), 0), ((3,), 0), ((5,), 0), ((7, 3), 0), ((9, 4), 1), ((25, 24), 0),
     ((13, 2, 5), 1), ((4, 6, 11), -1), ((10, 3), None), ((101,), 0)],
)  # fmt: skip
def test_iqm_equals_scipy_trim_mean(shape: tuple[int, ...], axis: int | None) -> None:
    rng = np.random.default_rng(sum(shape))
    x = rng.standard_cauchy(size=shape)  # heavy tails: trimming matters
    np.testing.assert_allclose(iqm(x, axis=axis), ss.trim_mean(x, 0.25, axis=axis), rtol=1e-12)


def test_iqm_with_ties_and_integer_input() -> None:
    x = np.array([[1, 1, 1, 5], [2, 2, 9, 9], [0, 3, 3, 3], [7, 7, 7, 7], [4, 4, 4, 4]])
    np.testing.assert_allclose(iqm(x, axis=0), ss.trim_mean(x, 0.25, axis=0))
    np.testing.assert_allclose(iqm(x, axis=1), ss.trim_mean(x, 0.25, axis=1))


def test_iqm_nan_policy() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(11, 3))
    x[[0, 4, 5], 1] = np.nan
    x[2, 2] = np.nan
    with pytest.raises(ValueError, match="NaN at positions"):
        iqm(x)
    got = iqm(x, nan_policy="omit")
    want = [ss.trim_mean(col[~np.isnan(col)], 0.25) for col in x.T]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    with pytest.raises(ValueError, match="inf"):
        iqm([1.0, np.inf], nan_policy="omit")
    with pytest.raises(ValueError, match="axis"):
        iqm(np.ones((3, 2)), axis=2)
    with pytest.raises(ValueError, match="no entries"):
        iqm(np.empty((0, 3)))


def test_headline_is_mean_of_per_shift_trim_means(ratios: np.ndarray) -> None:
    assert headline(ratios) == pytest.approx(np.mean(ss.trim_mean(ratios, 0.25, axis=0)))
    assert headline(ratios[:, 0]) == pytest.approx(ss.trim_mean(ratios[:, 0], 0.25))


# ---------------------------------------------------------------- bootstrap: exact references


def test_bootstrap_distribution_equals_brute_force_loop(ratios: np.ndarray) -> None:
    """Same Generator stream, one resample at a time with scipy's trim_mean."""
    reps = 300
    boot = bootstrap_distribution(ratios, reps=reps, seed=7)
    rng = np.random.default_rng(7)
    idx = rng.integers(0, ratios.shape[0], size=(reps, ratios.shape[0]))
    naive = [np.mean(ss.trim_mean(ratios[i], 0.25, axis=0)) for i in idx]
    np.testing.assert_allclose(boot, naive, rtol=1e-12)
    per = bootstrap_distribution(ratios, "per_shift", reps=reps, seed=7)
    np.testing.assert_allclose(per, [ss.trim_mean(ratios[i], 0.25, axis=0) for i in idx])


@pytest.mark.parametrize("method", ["percentile", "bca"])
def test_bootstrap_ci_equals_scipy_on_the_same_stream(ratios: np.ndarray, method: str) -> None:
    """scipy's paired bootstrap with our batch size draws the very same resamples, so the
    headline, per-shift and 1-D intervals must agree to rounding (BCa included)."""
    reps, sp_method = 4000, {"percentile": "percentile", "bca": "BCa"}[method]
    cols = tuple(ratios.T)
    rng = np.random.default_rng(3)
    kw = {"n_resamples": reps, "batch": _chunk(ratios), "method": sp_method, "rng": rng}
    ref = ss.bootstrap(cols, _headline_scipy, paired=True, **kw)
    lo, hi = bootstrap_ci(ratios, reps=reps, seed=3, method=method)  # type: ignore[arg-type]
    np.testing.assert_allclose([lo, hi], ref.confidence_interval, rtol=1e-10)

    kw["rng"] = np.random.default_rng(3)
    ref = ss.bootstrap((ratios,), _trim, axis=0, **kw)
    lo, hi = bootstrap_ci(ratios, "per_shift", reps=reps, seed=3, method=method)  # type: ignore[arg-type]
    np.testing.assert_allclose(lo, ref.confidence_interval.low, rtol=1e-10)
    np.testing.assert_allclose(hi, ref.confidence_interval.high, rtol=1e-10)


# ---------------------------------------------------------------- bootstrap: Monte-Carlo agreement


def _mc_tol(boot: np.ndarray, reps: int) -> float:
    """6 standard errors of a 2.5 % sample quantile of ``reps`` draws from ``boot``'s law."""
    q = np.quantile(boot, [0.015, 0.025, 0.035])
    density = 0.02 / (q[2] - q[0])
    return 6 * np.sqrt(0.025 * 0.975 / reps) / density


@pytest.mark.parametrize("method", ["percentile", "bca"])
def test_bootstrap_ci_agrees_with_scipy_independent_seeds(ratios: np.ndarray, method: str) -> None:
    reps, sp_method = 20_000, {"percentile": "percentile", "bca": "BCa"}[method]
    ref = ss.bootstrap(tuple(ratios.T), _headline_scipy, paired=True, n_resamples=reps,
                       method=sp_method, rng=np.random.default_rng(999))  # fmt: skip
    lo, hi = bootstrap_ci(ratios, reps=reps, seed=11, method=method)  # type: ignore[arg-type]
    tol = _mc_tol(bootstrap_distribution(ratios, reps=reps, seed=12), reps)
    assert abs(lo - ref.confidence_interval.low) < tol
    assert abs(hi - ref.confidence_interval.high) < tol


def test_bootstrap_ci_agrees_with_rliable(ratios: np.ndarray) -> None:
    """rliable (stratified bootstrap via arch; its random_state is ignored) as an oracle.
    It resamples runs independently per task, so compare the per-shift intervals (whose
    marginal law is the same) and the 1-D interval."""
    from rliable import library as rly
    from rliable import metrics

    reps = 4000
    _, ci = rly.get_interval_estimates(
        {"x": ratios}, lambda s: ss.trim_mean(s, 0.25, axis=0), reps=reps
    )
    lo, hi = bootstrap_ci(ratios, "per_shift", reps=20_000, seed=5)
    boot = bootstrap_distribution(ratios, "per_shift", reps=20_000, seed=6)
    for j in range(ratios.shape[1]):
        tol = _mc_tol(boot[:, j], reps)
        assert abs(ci["x"][0, j] - lo[j]) < tol
        assert abs(ci["x"][1, j] - hi[j]) < tol

    one = ratios[:, :1]
    _, ci = rly.get_interval_estimates(
        {"x": one}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps
    )
    lo1, hi1 = bootstrap_ci(one[:, 0], reps=20_000, seed=5)
    tol = _mc_tol(bootstrap_distribution(one[:, 0], reps=20_000, seed=6), reps)
    assert abs(ci["x"][0, 0] - lo1) < tol and abs(ci["x"][1, 0] - hi1) < tol


def test_bootstrap_reproducible_and_seed_sensitive(ratios: np.ndarray) -> None:
    a = bootstrap_ci(ratios, reps=5000, seed=0)
    b = bootstrap_ci(ratios, reps=5000, seed=0)
    c = bootstrap_ci(ratios, reps=5000, seed=1)
    assert a == b
    assert a != c
    width = a[1] - a[0]
    assert abs(a[0] - c[0]) < 0.1 * width and abs(a[1] - c[1]) < 0.1 * width
    g = bootstrap_ci(ratios, reps=5000, seed=np.random.default_rng(0))
    assert g == a


def test_bootstrap_ci_contains_point_estimate_and_orders(ratios: np.ndarray) -> None:
    for method in ("percentile", "bca"):
        lo, hi = bootstrap_ci(ratios, reps=3000, method=method)  # type: ignore[arg-type]
        assert lo < headline(ratios) < hi
        plo, phi = bootstrap_ci(ratios, "per_shift", reps=3000, method=method)  # type: ignore[arg-type]
        assert plo.shape == phi.shape == (ratios.shape[1],)
        assert np.all(plo < iqm(ratios)) and np.all(iqm(ratios) < phi)
    lo90, hi90 = bootstrap_ci(ratios, reps=3000, level=0.9)
    lo99, hi99 = bootstrap_ci(ratios, reps=3000, level=0.99)
    assert lo99 < lo90 and hi90 < hi99


@pytest.mark.parametrize("method", ["percentile", "bca"])
def test_coverage_of_ci_procedure_on_known_iqm(method: str) -> None:
    """300 synthetic data sets with known population IQM (symmetric law: IQM = centre);
    the 95 % interval should cover about 95 % (percentile bootstrap undercovers slightly
    at n = 25, so the band is wider below)."""
    rng = np.random.default_rng(2024)
    n_sets, n, centre = 300, 25, 1.3
    covered = 0
    for i in range(n_sets):
        x = centre + 0.4 * rng.standard_t(df=5, size=n)
        lo, hi = bootstrap_ci(x, reps=2000, seed=i, method=method)  # type: ignore[arg-type]
        covered += lo <= centre <= hi
    # Binomial sd at p = 0.95 is 1.26 %: accept 89-99 %.
    assert 0.89 <= covered / n_sets <= 0.99


def test_coverage_of_headline_with_correlated_shifts() -> None:
    rng = np.random.default_rng(77)
    n_sets, n, mu = 200, 25, np.array([1.0, 1.2, 1.5, 2.0])
    covered = 0
    for i in range(n_sets):
        x = mu + rng.normal(0, 0.3, size=(n, 1)) + rng.normal(0, 0.2, size=(n, len(mu)))
        lo, hi = bootstrap_ci(x, reps=2000, seed=i)
        covered += lo <= mu.mean() <= hi
    assert 0.89 <= covered / n_sets <= 0.99


# ---------------------------------------------------------------- bootstrap: edge cases


def test_one_seed_gives_degenerate_interval_with_warning() -> None:
    with pytest.warns(DegenerateIntervalWarning, match="one seed"):
        lo, hi = bootstrap_ci([1.7], reps=100)
    assert lo == hi == 1.7
    with pytest.warns(DegenerateIntervalWarning):
        lo2, hi2 = bootstrap_ci([[1.0, 2.0, 4.0]], "per_shift", reps=100)
    np.testing.assert_array_equal(lo2, [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(hi2, lo2)


@pytest.mark.parametrize("method", ["percentile", "bca"])
def test_all_equal_ratios_collapse_interval(method: str) -> None:
    x = np.full((12, 3), 1.25)
    lo, hi = bootstrap_ci(x, reps=500, method=method)  # type: ignore[arg-type]
    assert lo == pytest.approx(1.25) and hi == pytest.approx(1.25)
    lo, hi = bootstrap_ci(x, "per_shift", reps=500, method=method)  # type: ignore[arg-type]
    np.testing.assert_allclose([lo, hi], 1.25)


def test_nan_raises_by_default_and_is_omitted_on_request(ratios: np.ndarray) -> None:
    x = ratios.copy()
    x[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"ratios contains NaN at positions \(3, 2\)"):
        bootstrap_ci(x, reps=100)
    lo, hi = bootstrap_ci(x, reps=3000, nan_policy="omit")
    assert lo < headline(x, nan_policy="omit") < hi
    # Omitting one cell of 150 barely moves the interval.
    lo0, hi0 = bootstrap_ci(ratios, reps=3000)
    assert abs(lo - lo0) < 0.1 * (hi0 - lo0) and abs(hi - hi0) < 0.1 * (hi0 - lo0)
    # A resample may draw only missing seeds for a column: dropped with a warning.
    y = np.array([[1.0, np.nan], [2.0, 3.0], [1.5, np.nan]])
    with pytest.warns(RuntimeWarning, match="dropped"):
        lo, hi = bootstrap_ci(y, "per_shift", reps=2000, nan_policy="omit")
    assert lo[1] == hi[1] == 3.0
    with pytest.raises(ValueError, match="no finite value"):
        bootstrap_ci(np.array([[1.0, np.nan], [2.0, np.nan]]), nan_policy="omit")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"level": 1.0}, "level"), ({"level": 0}, "level"), ({"method": "bc"}, "method"),
     ({"reps": 1}, "reps"), ({"reps": 10.5}, "reps"), ({"seed": -1}, "seed"),
     ({"seed": "a"}, "seed"), ({"statistic": "median"}, "statistic"),
     ({"nan_policy": "drop"}, "nan_policy")],
)  # fmt: skip
def test_bootstrap_ci_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        bootstrap_ci(np.ones((5, 2)), **kwargs)


def test_bootstrap_ci_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        bootstrap_ci(np.ones((3, 2, 2)))
    with pytest.raises(ValueError, match="empty"):
        bootstrap_ci(np.ones((0, 2)))
    with pytest.raises(ValueError, match="inf"):
        bootstrap_ci([1.0, np.inf, 2.0])


def test_callable_statistic_is_supported(ratios: np.ndarray) -> None:
    """A vectorised statistic (reps, n, ...) -> (reps, ...): the mean over seeds of column 0."""
    lo, hi = bootstrap_ci(ratios, lambda s: s[:, :, 0].mean(axis=1), reps=4000)
    ref = ss.bootstrap((ratios[:, 0],), np.mean, n_resamples=4000, rng=np.random.default_rng(0),
                       batch=_chunk(ratios), method="percentile")  # fmt: skip
    # Same seed but a different resample shape for scipy: agreement within MC error only.
    tol = _mc_tol(bootstrap_distribution(ratios[:, 0], lambda s: s.mean(1), 20_000, 1), 4000)
    assert abs(lo - ref.confidence_interval.low) < tol
    assert abs(hi - ref.confidence_interval.high) < tol


# ---------------------------------------------------------------- probability of improvement


def test_probability_of_improvement_paired_brute_force() -> None:
    rng = np.random.default_rng(4)
    y = rng.normal(100, 20, size=(15, 5))
    x = y + rng.normal(2, 10, size=y.shape)
    x[0, 0] = y[0, 0]  # a tie counts one half
    res = probability_of_improvement(x, y, reps=3000)
    brute = np.zeros(5)
    for j in range(5):
        for a, b in zip(x[:, j], y[:, j], strict=True):
            brute[j] += (1.0 if a > b else 0.5 if a == b else 0.0) / len(x)
    np.testing.assert_allclose(res.per_shift, brute, rtol=1e-12)
    assert res.overall == pytest.approx(brute.mean())
    assert np.all(res.per_shift_lo <= res.per_shift) and np.all(res.per_shift <= res.per_shift_hi)
    assert res.overall_lo <= res.overall <= res.overall_hi
    # With mu_u > r_min the paired PoI is the share of ratios above 1 (no ties elsewhere).
    ratio = improvement_ratio(x[:, 1], y[:, 1], r_min=0.0)
    assert res.per_shift[1] == pytest.approx(np.mean(ratio > 1))


def test_probability_of_improvement_unpaired_matches_rliable() -> None:
    from rliable import metrics

    rng = np.random.default_rng(5)
    y = rng.integers(0, 6, size=(12, 4)).astype(float)  # small integers: many ties
    x = y + rng.integers(-2, 4, size=y.shape)
    res = probability_of_improvement(x, y, paired=False, reps=2000)
    assert res.overall == pytest.approx(metrics.probability_of_improvement(x, y))
    for j in range(4):
        want = metrics.probability_of_improvement(x[:, [j]], y[:, [j]])
        assert res.per_shift[j] == pytest.approx(want)
    assert res.overall_lo <= res.overall <= res.overall_hi


def test_probability_of_improvement_validates() -> None:
    with pytest.raises(ValueError, match="shape"):
        probability_of_improvement(np.ones((3, 2)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="mu_uncalibrated contains NaN"):
        probability_of_improvement(np.ones(3), [1.0, np.nan, 2.0])


# ---------------------------------------------------------------- seeds, flags, tables


def test_seed_filter() -> None:
    kept, dropped = seed_filter({3: 495.0, 0: 500.0, 1: 489.9, 2: 490.0}, threshold=490)
    assert kept == [0, 2, 3] and dropped == [1]
    with pytest.raises(ValueError, match="threshold"):
        seed_filter({0: 1.0}, float("inf"))
    with pytest.raises(ValueError, match="nominal_returns"):
        seed_filter({0: float("nan")}, 0.0)


def _means_table(rng: np.random.Generator, n_seeds: int = 8) -> pd.DataFrame:
    rows = []
    for seed in range(n_seeds):
        for shift in (0.5, 1.0, 1.5):
            mu_u = float(rng.uniform(-250, -60))
            for method, mu in (("uncalibrated", mu_u), ("cc-disc", mu_u + rng.normal(10, 20))):
                rows.append(("Acrobot-v1", "dqn", method, seed, shift, mu))
    return pd.DataFrame(
        rows, columns=["env", "algo", "method", "seed", "shift_value", "mean_return"]
    )


def test_ratio_table_and_flags() -> None:
    means = _means_table(np.random.default_rng(8))
    table = ratio_table(means, r_min=-200.0)
    assert list(table.columns) == [
        "env", "algo", "method", "seed", "shift_value",
        "mu_calibrated", "mu_uncalibrated", "ratio", "below_r_min",
    ]  # fmt: skip
    assert len(table) == 8 * 3 and set(table["method"]) == {"cc-disc"}
    row = table.iloc[5]
    sel = means[(means.seed == row.seed) & (means.shift_value == row.shift_value)]
    mu = sel.set_index("method")["mean_return"]
    assert row.ratio == pytest.approx((mu["cc-disc"] + 200) / (mu["uncalibrated"] + 200))
    want = (table.mu_calibrated < -200) | (table.mu_uncalibrated < -200)
    np.testing.assert_array_equal(table.below_r_min, want)
    assert want.any() and not want.all()
    flags = flag_below_r_min(means, -200.0, columns=["mean_return"])
    np.testing.assert_array_equal(flags, means.mean_return < -200)
    with pytest.raises(ValueError, match="columns"):
        flag_below_r_min(means, 0.0, columns=["nope"])
    with pytest.raises(ValueError, match="duplicate"):
        ratio_table(pd.concat([means, means.iloc[:1]]), r_min=-200.0)
    with pytest.raises(ValueError, match="uncalibrated"):
        ratio_table(means[means.method != "uncalibrated"], r_min=-200.0)


def _long(ratios: np.ndarray, method: str = "cc-disc") -> pd.DataFrame:
    n, s = ratios.shape
    shifts = np.round(np.linspace(0.1, 2.9, s), 3)
    return pd.DataFrame(
        {
            "env": "CartPole-v1",
            "algo": "dqn",
            "method": method,
            "seed": np.repeat(np.arange(n), s),
            "shift_value": np.tile(shifts, n),
            "ratio": ratios.reshape(-1),
        }
    )


def test_summarise_matches_direct_calls(ratios: np.ndarray) -> None:
    df = pd.concat([_long(ratios), _long(ratios[:10] * 0.9, "cc-nn")], ignore_index=True)
    out = summarise(df, reps=2000, seed=4)
    assert list(out.columns) == [
        "env", "algo", "method", "scope", "shift_value", "iqm", "ci_lo", "ci_hi", "n_seeds"
    ]  # fmt: skip
    disc = out[out.method == "cc-disc"]
    shift_rows, overall = disc[disc.scope == "shift"], disc[disc.scope == "overall"].iloc[0]
    np.testing.assert_allclose(shift_rows.iqm, iqm(ratios))
    lo, hi = bootstrap_ci(ratios, "per_shift", reps=2000, seed=4)
    np.testing.assert_allclose(shift_rows.ci_lo, lo)
    np.testing.assert_allclose(shift_rows.ci_hi, hi)
    assert overall.iqm == pytest.approx(headline(ratios))
    assert (overall.ci_lo, overall.ci_hi) == bootstrap_ci(ratios, reps=2000, seed=4)
    assert np.isnan(overall.shift_value) and overall.n_seeds == 25
    assert set(shift_rows.n_seeds) == {25}
    nn = out[(out.method == "cc-nn") & (out.scope == "overall")].iloc[0]
    assert nn.n_seeds == 10 and nn.iqm == pytest.approx(headline(ratios[:10] * 0.9))


def test_summarise_skips_flagged_and_missing_rows(ratios: np.ndarray) -> None:
    df = _long(ratios)
    df["below_r_min"] = False
    df.loc[0, "below_r_min"] = True  # seed 0, first shift
    df = df.drop(index=[7])  # seed 1, second shift missing
    out = summarise(df, reps=1000)
    first = out[out.scope == "shift"].iloc[0]
    assert first.n_seeds == 24
    assert first.iqm == pytest.approx(ss.trim_mean(ratios[1:, 0], 0.25))
    assert out[out.scope == "shift"].iloc[1].n_seeds == 24
    with pytest.raises(ValueError, match="missing or NaN"):
        summarise(df, reps=1000, nan_policy="raise")
    with pytest.raises(ValueError, match="duplicate"):
        summarise(pd.concat([df, df.iloc[:1]]), reps=100)
    with pytest.raises(ValueError, match="missing columns"):
        summarise(df.drop(columns="ratio"))


def test_summarise_one_seed_group_is_silent_and_degenerate() -> None:
    df = _long(np.array([[1.2, 0.8]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DegenerateIntervalWarning)
        out = summarise(df, reps=100)
    np.testing.assert_allclose(out.ci_lo, out.iqm)
    np.testing.assert_allclose(out.ci_hi, out.iqm)
    assert set(out.n_seeds) == {1}
