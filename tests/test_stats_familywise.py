"""ccalib.stats.familywise and ccalib.stats.normalised against brute-force references written
here, hand-computed Holm step-downs, statsmodels, and simulated coverage with known truth."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.stats as ss

from ccalib.stats import (
    bonferroni_intervals,
    bonferroni_level,
    bootstrap_ci,
    bootstrap_distribution,
    bootstrap_p_values,
    family_replicates,
    holm,
    normalised_difference,
    normalised_headline,
    probability_of_improvement,
    simultaneous_ci,
    simultaneous_intervals,
    simultaneous_percentile_intervals,
    summarise,
)


def _headline_brute(x: np.ndarray) -> float:
    """Mean over shift columns of the per-column IQM over the finite seeds of each column."""
    cols = [c[np.isfinite(c)] for c in np.atleast_2d(x.T)]
    return float(np.mean([ss.trim_mean(c, 0.25) for c in cols if c.size]))


def _family(seed: int = 7, n: int = 12, m: int = 4, s: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    seed_effect = rng.normal(0, 0.3, size=(n, 1, 1))
    method = np.linspace(0.9, 1.3, m)[None, :, None]
    return method * np.exp(seed_effect + rng.normal(0, 0.2, size=(n, m, s)))


# ---------------------------------------------------------------- max-statistic bootstrap


def test_simultaneous_intervals_match_a_loop_over_replicates() -> None:
    x, reps, level = _family(), 400, 0.9
    n, m, _ = x.shape
    # brute force: the same seed resamples (one chunk at this size), every statistic by loops
    idx = np.random.default_rng(3).integers(0, n, size=(reps, n))
    theta = np.array([_headline_brute(x[:, k]) for k in range(m)])
    boot = np.array([[_headline_brute(x[row, k]) for k in range(m)] for row in idx])
    for scale in ("standardised", "absolute"):
        lo, hi = simultaneous_ci(x, reps=reps, level=level, seed=3, scale=scale)  # type: ignore[arg-type]
        sd = boot.std(axis=0, ddof=1) if scale == "standardised" else np.ones(m)
        worst = [max(abs(boot[r, k] - theta[k]) / sd[k] for k in range(m)) for r in range(reps)]
        c = np.quantile(worst, level)
        np.testing.assert_allclose(lo, theta - c * sd, rtol=1e-12)
        np.testing.assert_allclose(hi, theta + c * sd, rtol=1e-12)
    got_theta, got_boot = family_replicates(x, reps=reps, seed=3)
    np.testing.assert_allclose(got_theta, theta, rtol=1e-12)
    np.testing.assert_allclose(got_boot, boot, rtol=1e-12)


def test_simultaneous_percentile_intervals_match_a_scan_over_every_cut() -> None:
    x = _family(m=5)
    _, boot = family_replicates(x, reps=600, seed=8)
    for level in (0.8, 0.95):
        lo, hi, tail = simultaneous_percentile_intervals(boot, level)
        # brute force: every j from 0 up, by loops over replicates and methods
        cols = [sorted(boot[:, k]) for k in range(5)]
        best = 0
        for j in range(300):
            inside = sum(all(cols[k][j] <= boot[r, k] <= cols[k][599 - j] for k in range(5))
                         for r in range(600))  # fmt: skip
            if inside / 600 >= level:
                best = j
        assert tail == best / 600
        np.testing.assert_array_equal(lo, [cols[k][best] for k in range(5)])
        np.testing.assert_array_equal(hi, [cols[k][599 - best] for k in range(5)])
        # between the per-method percentile intervals and the Bonferroni ones
        b_lo, b_hi = bonferroni_intervals(boot, level)
        p_lo, p_hi = bonferroni_intervals(boot, level, m=1)
        assert np.all(b_lo <= lo + 1e-12) and np.all(lo <= p_lo + 1e-12)
        assert np.all(p_hi <= hi + 1e-12) and np.all(hi <= b_hi + 1e-12)
    with pytest.warns(RuntimeWarning, match="dropped"):
        simultaneous_percentile_intervals(np.vstack([boot, np.full(5, np.nan)]))


def test_family_headlines_with_missing_ratios_are_the_reports_headlines() -> None:
    x = _family(n=10, m=3, s=4)
    x[[0, 3], 1, 2] = np.nan  # two seeds below r_min at one shift value of method 1
    x[:, 2, 3] = np.nan  # method 2 has no ratio at the last shift value
    theta, boot = family_replicates(x, reps=500, seed=0, nan_policy="omit")
    rows = [
        {"env": "E", "algo": "dqn", "method": f"m{k}", "seed": i, "shift_value": float(j),
         "ratio": x[i, k, j]}
        for i in range(10) for k in range(3) for j in range(4) if np.isfinite(x[i, k, j])
    ]  # fmt: skip
    summary = summarise(pd.DataFrame(rows), reps=500)
    overall = summary[summary["scope"] == "overall"].set_index("method")["iqm"]
    np.testing.assert_allclose(theta, overall[["m0", "m1", "m2"]].to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(theta, [_headline_brute(x[:, k]) for k in range(3)], rtol=1e-12)
    assert boot.shape == (500, 3) and np.isfinite(boot[:, 2]).all()


def test_simultaneous_intervals_contain_the_per_method_ones_critical_value() -> None:
    """The max over m of standardised deviations needs a larger multiplier than one method's:
    every simultaneous interval is wider than the same-scale interval of level 0.95 alone."""
    x = _family(m=5)
    theta, boot = family_replicates(x, reps=4_000, seed=1)
    lo, hi, c = simultaneous_intervals(theta, boot, 0.95)
    sd = boot.std(axis=0, ddof=1)
    single = [np.quantile(np.abs(boot[:, k] - theta[k]) / sd[k], 0.95) for k in range(5)]
    assert c > max(single)
    assert np.all(hi - lo > 2 * np.array(single) * sd)
    # one method: the simultaneous interval is that method's own
    _, _, c1 = simultaneous_intervals(theta[:1], boot[:, :1], 0.95)
    assert c1 == pytest.approx(single[0])


def test_simultaneous_intervals_edge_cases() -> None:
    boot = np.array([[1.0, 2.0], [1.0, 3.0], [1.0, 4.0]])
    lo, hi, _ = simultaneous_intervals([1.0, 3.0], boot, 0.9)
    assert (lo[0], hi[0]) == (1.0, 1.0)  # no spread: the point interval
    with pytest.warns(RuntimeWarning, match="dropped"):
        simultaneous_intervals([1.0, 3.0], np.vstack([boot, [np.nan, 1.0]]), 0.9)
    with pytest.raises(ValueError, match="theta"):
        simultaneous_intervals([1.0], boot)
    with pytest.raises(ValueError, match="scale"):
        simultaneous_intervals([1.0, 3.0], boot, scale="max")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="level"):
        simultaneous_intervals([1.0, 3.0], boot, 1.0)


def test_family_replicates_are_deterministic_given_the_generator() -> None:
    x = _family()
    a = family_replicates(x, reps=300, seed=np.random.default_rng(5))[1]
    b = family_replicates(x, reps=300, seed=5)[1]
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------- Bonferroni and Holm


def test_bonferroni_intervals_are_bootstrap_ci_at_the_bonferroni_level() -> None:
    x = _family(m=3)
    m = 3
    boot = np.column_stack([bootstrap_distribution(x[:, k], None, 3_000, 2) for k in range(m)])
    lo, hi = bonferroni_intervals(boot, 0.95)
    assert bonferroni_level(0.95, m) == pytest.approx(1 - 0.05 / 3)
    for k in range(m):
        want = bootstrap_ci(x[:, k], None, reps=3_000, level=1 - 0.05 / 3, seed=2)
        assert (lo[k], hi[k]) == pytest.approx(want, rel=1e-12)
    # a family of m given explicitly (here: a subset of the columns shown)
    lo2, _ = bonferroni_intervals(boot[:, :1], 0.95, m=3)
    assert lo2[0] == pytest.approx(lo[0])


def test_holm_against_a_hand_computed_step_down() -> None:
    p = np.array([0.015, 0.04, 0.03, 0.005])
    # sorted: 0.005 * 4 = 0.02 <= 0.05 reject; 0.015 * 3 = 0.045 reject; 0.03 * 2 = 0.06 stop
    adjusted, reject = holm(p, 0.95)
    np.testing.assert_allclose(adjusted, [0.045, 0.06, 0.06, 0.02])
    assert reject.tolist() == [True, False, False, True]
    # Holm rejects what Bonferroni (p <= alpha / m) rejects, and here one more
    assert (p <= 0.05 / 4).sum() == 1
    # ties and the cap at 1
    adjusted, reject = holm([0.5, 0.5, 0.001], 0.95)
    np.testing.assert_allclose(adjusted, [1.0, 1.0, 0.003])
    assert reject.tolist() == [False, False, True]
    with pytest.raises(ValueError, match="p_values"):
        holm([0.1, 1.2])


def test_holm_matches_statsmodels() -> None:
    multitest = pytest.importorskip("statsmodels.stats.multitest")
    rng = np.random.default_rng(0)
    for _ in range(50):
        m = int(rng.integers(1, 12))
        p = rng.uniform(0, 0.2, size=m) ** rng.uniform(0.5, 2)
        reject, adjusted, _, _ = multitest.multipletests(p, alpha=0.05, method="holm")
        got_adj, got_reject = holm(p, 0.95)
        np.testing.assert_allclose(got_adj, adjusted, rtol=1e-12)
        np.testing.assert_array_equal(got_reject, reject)


def test_bootstrap_p_values_by_hand() -> None:
    boot = np.array([[0.5, 1.2], [0.9, 1.5], [1.1, 0.8], [1.3, 1.1], [0.7, 1.0]])
    # column 0: 3 of 5 <= 1, 2 of 5 >= 1 -> 2 * 0.4; column 1: 2 <= 1, 4 >= 1 -> 2 * 0.4
    np.testing.assert_allclose(bootstrap_p_values(boot), [0.8, 0.8])
    np.testing.assert_allclose(bootstrap_p_values(boot + 10), [0.0, 0.0])
    np.testing.assert_allclose(bootstrap_p_values(np.ones((4, 1))), [1.0])


def test_holm_decisions_agree_with_the_bonferroni_interval() -> None:
    """The smallest p-value is judged at alpha / m, as the Bonferroni interval: rejecting it
    is the interval of that method excluding 1."""
    x = _family(m=4, n=15)
    boot = np.column_stack([bootstrap_distribution(x[:, k], None, 5_000, 0) for k in range(4)])
    p = bootstrap_p_values(boot)
    lo, hi = bonferroni_intervals(boot, 0.95)
    k = int(np.argmin(p))
    assert holm(p, 0.95)[1][k] == bool(lo[k] > 1 or hi[k] < 1)
    assert holm(p, 0.95)[1].sum() >= np.sum((lo > 1) | (hi < 1))


# ---------------------------------------------------------------- coverage with known truth


def test_family_wise_intervals_cover_all_truths_where_per_method_ones_do_not() -> None:
    """m = 6 methods, 100 seeds, normal per-seed values (population IQM = the mean, known):
    over 250 simulations the simultaneous and the Bonferroni intervals cover all 6 truths in
    >= 95 % of them up to Monte Carlo error (3 standard errors), the per-method 95 %
    intervals in far fewer (about 0.95 ** 6 = 0.74 for independent methods). (At 14-30 seeds
    the standardised band covers about 0.88-0.92: its per-method bootstrap standard errors are
    noisy there; docs/semantics.md#family-wise-intervals.)"""
    rng = np.random.default_rng(2024)
    m, n, sims, reps = 6, 100, 250, 1_500
    truth = np.linspace(0.8, 1.3, m)
    cover = {"simultaneous": 0, "absolute": 0, "percentile": 0, "bonferroni": 0, "per_method": 0}
    for _ in range(sims):
        shared = rng.normal(0, 0.1, size=(n, 1))  # weakly dependent methods
        x = truth + shared + rng.normal(0, 0.3, size=(n, m))
        theta, boot = family_replicates(x, reps=reps, seed=rng)
        for name, (lo, hi) in {
            "simultaneous": simultaneous_intervals(theta, boot, 0.95)[:2],
            "absolute": simultaneous_intervals(theta, boot, 0.95, scale="absolute")[:2],
            "percentile": simultaneous_percentile_intervals(boot, 0.95)[:2],
            "bonferroni": bonferroni_intervals(boot, 0.95),
            "per_method": bonferroni_intervals(boot, 0.95, m=1),
        }.items():
            cover[name] += int(np.all((lo <= truth) & (truth <= hi)))
    rate = {k: v / sims for k, v in cover.items()}
    tolerance = 3 * np.sqrt(0.95 * 0.05 / sims)
    for name in ("simultaneous", "absolute", "percentile", "bonferroni"):
        assert rate[name] >= 0.95 - tolerance, rate
    assert rate["per_method"] < 0.85, rate


# ---------------------------------------------------------------- normalised headline


def test_normalised_headline_against_brute_force() -> None:
    rng = np.random.default_rng(11)
    n, s, reps = 9, 4, 500
    mu_u = rng.uniform(-200, -120, size=(n, s))
    mu_u[:3, 0] = -200.0  # the uncalibrated agent never reaches the goal: the ratio's zero
    mu_c = np.minimum(0, mu_u + rng.normal(10, 15, size=(n, s)))
    res = normalised_headline(mu_c, mu_u, (-200.0, 0.0), reps=reps, seed=4)
    d = (mu_c - mu_u) / 200.0
    np.testing.assert_allclose(normalised_difference(mu_c, mu_u, (-200, 0)), d)
    assert res.value == pytest.approx(np.mean([ss.trim_mean(d[:, j], 0.25) for j in range(s)]))
    idx = np.random.default_rng(4).integers(0, n, size=(reps, n))
    boot = [_headline_brute(d[row]) for row in idx]
    lo, hi = np.quantile(boot, [0.025, 0.975])
    assert (res.ci_lo, res.ci_hi) == pytest.approx((lo, hi), rel=1e-12)
    wins = ((mu_c > mu_u) + 0.5 * (mu_c == mu_u)).mean(axis=0).mean()
    assert res.p_improvement == pytest.approx(wins)
    poi = probability_of_improvement(mu_c, mu_u, reps=reps, seed=4)
    assert (res.p_lo, res.p_hi) == (poi.overall_lo, poi.overall_hi)


def test_normalised_difference_checks_its_range() -> None:
    for bad in [(0.0, 0.0), (1.0, 0.0), (0.0, np.inf)]:
        with pytest.raises(ValueError, match="return_range"):
            normalised_difference([1.0], [0.0], bad)
    with pytest.raises(ValueError, match="shape"):
        normalised_difference([1.0, 2.0], [0.0], (0, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # one seed: the degenerate interval, documented
        one = normalised_headline([[10.0]], [[0.0]], (0, 500), reps=100)
    assert one.value == one.ci_lo == one.ci_hi == pytest.approx(0.02)
