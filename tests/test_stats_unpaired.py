"""The headline between two independent groups of agents (ccalib.stats.unpaired) against
scipy's trimmed mean, a brute-force bootstrap loop and its coverage on identical groups."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import trim_mean

from ccalib.stats import unpaired_headline


def _groups(rng: np.random.Generator, n_a: int = 9, n_b: int = 12, shifts: int = 4):
    a = 100 + 10 * rng.standard_normal((n_a, shifts)) + np.arange(shifts)
    b = 90 + 10 * rng.standard_normal((n_b, shifts))
    return a, b


def test_point_estimate_is_the_mean_of_per_shift_trimmed_mean_ratios() -> None:
    a, b = _groups(np.random.default_rng(1))
    r_min = -5.0
    want = [
        (trim_mean(a[:, j], 0.25) - r_min) / (trim_mean(b[:, j], 0.25) - r_min) for j in range(4)
    ]
    got = unpaired_headline(a, b, r_min, reps=100)
    np.testing.assert_allclose(got.per_shift, want, rtol=1e-12)
    assert got.headline == pytest.approx(np.mean(want), rel=1e-12)


def test_interval_equals_a_brute_force_bootstrap_loop() -> None:
    a, b = _groups(np.random.default_rng(2))
    reps, r_min = 400, 0.0
    got = unpaired_headline(a, b, r_min, reps=reps, level=0.9, seed=7)
    rng = np.random.default_rng(7)  # the documented order: a's resamples, then b's
    idx_a = rng.integers(0, len(a), size=(reps, len(a)))
    idx_b = rng.integers(0, len(b), size=(reps, len(b)))
    stats = []
    for r in range(reps):
        ra, rb = a[idx_a[r]], b[idx_b[r]]
        stats.append(
            np.mean([trim_mean(ra[:, j], 0.25) / trim_mean(rb[:, j], 0.25) for j in range(4)])
        )
    lo, hi = np.quantile(stats, [0.05, 0.95])
    assert (got.ci_lo, got.ci_hi) == pytest.approx((lo, hi), rel=1e-12)
    again = unpaired_headline(a, b, r_min, reps=reps, level=0.9, seed=7)
    assert (again.headline, again.ci_lo, again.ci_hi) == (got.headline, got.ci_lo, got.ci_hi)


def test_interval_covers_one_for_identically_distributed_groups() -> None:
    rng = np.random.default_rng(3)
    trials, covered = 200, 0
    for _ in range(trials):
        a = 100 + 10 * rng.standard_normal((20, 3))
        b = 100 + 10 * rng.standard_normal((20, 3))
        res = unpaired_headline(a, b, 0.0, reps=1000, seed=rng)
        covered += res.ci_lo <= 1.0 <= res.ci_hi
    # nominal 95 %; a percentile bootstrap of 20 seeds undercovers a little
    assert covered / trials >= 0.9


def test_rejects_mismatched_shifts_and_undefined_ratios() -> None:
    a, b = _groups(np.random.default_rng(4))
    with pytest.raises(ValueError, match="same shift values"):
        unpaired_headline(a, b[:, :3], 0.0)
    with pytest.raises(ValueError, match="not above r_min"):
        unpaired_headline(a, b, 500.0)
    with pytest.raises(ValueError, match="n_seeds"):
        unpaired_headline(a[0], b, 0.0)


def test_probability_of_improvement_against_a_double_loop_and_rliable() -> None:
    from ccalib.stats import probability_of_improvement

    rng = np.random.default_rng(5)
    a = np.round(100 + 10 * rng.standard_normal((7, 3)))  # rounded: ties occur
    b = np.round(95 + 10 * rng.standard_normal((11, 3)))
    want = np.mean(
        [np.mean([(x > y) + 0.5 * (x == y) for x in a[:, j] for y in b[:, j]]) for j in range(3)]
    )
    got = unpaired_headline(a, b, 0.0, reps=2000, seed=1)
    assert got.p_improvement == pytest.approx(want, rel=1e-12)
    assert got.p_lo <= got.p_improvement <= got.p_hi
    # equal group sizes: the same point estimate as the project's (rliable-style) unpaired P
    same = probability_of_improvement(a, b[:7], paired=False, reps=100)
    assert unpaired_headline(a, b[:7], 0.0, reps=100).p_improvement == pytest.approx(same.overall)


def test_probability_of_improvement_equals_rliable_for_unequal_groups() -> None:
    from rliable import metrics

    rng = np.random.default_rng(6)
    a = np.round(100 + 10 * rng.standard_normal((8, 4)))
    b = np.round(98 + 10 * rng.standard_normal((13, 4)))
    want = metrics.probability_of_improvement(a, b)  # (runs, tasks) each; tasks = shifts
    assert unpaired_headline(a, b, 0.0, reps=100).p_improvement == pytest.approx(want, rel=1e-12)


def _masked_trim_mean(x: np.ndarray, r_min: float) -> float:
    kept = x[x > r_min]
    return trim_mean(kept, 0.25) if kept.size else np.nan


def test_omitting_means_below_r_min_equals_a_brute_force_loop() -> None:
    """below_r_min="omit": entries at or below r_min are missing, shifts where a group has
    none left leave the grid, undefined resamples are dropped (the paired reports' rule)."""
    rng = np.random.default_rng(8)
    a = 40 + 30 * rng.standard_normal((5, 4))
    b = 35 + 30 * rng.standard_normal((6, 4))
    a[:, 3] = -np.abs(a[:, 3])  # every seed of a at or below r_min at the last shift
    b[0, :] = -1.0  # one of b's seeds below r_min everywhere
    r_min, reps = 0.0, 300
    with pytest.warns(RuntimeWarning, match="dropped"):
        got = unpaired_headline(a, b, r_min, reps=reps, level=0.9, seed=3, below_r_min="omit")
    want = [_masked_trim_mean(a[:, j], r_min) / _masked_trim_mean(b[:, j], r_min) for j in range(3)]
    np.testing.assert_allclose(got.per_shift[:3], want, rtol=1e-12)
    assert np.isnan(got.per_shift[3]) and got.headline == pytest.approx(np.mean(want), rel=1e-12)
    draw = np.random.default_rng(3)  # a's resamples, then b's, over the 3 shifts in the grid
    idx_a = draw.integers(0, len(a), size=(reps, len(a)))
    idx_b = draw.integers(0, len(b), size=(reps, len(b)))
    stats = []
    for r in range(reps):
        ra, rb = a[idx_a[r]], b[idx_b[r]]
        per = [_masked_trim_mean(ra[:, j], r_min) / _masked_trim_mean(rb[:, j], r_min)
               for j in range(3)]  # fmt: skip
        stats.append(np.mean(per))
    stats = np.asarray(stats)
    assert np.isnan(stats).any()  # the case the warning is about occurred
    lo, hi = np.quantile(stats[~np.isnan(stats)], [0.05, 0.95])
    assert (got.ci_lo, got.ci_hi) == pytest.approx((lo, hi), rel=1e-12)
    # P(improvement) compares the returns themselves: every entry, as without omitting
    assert got.p_improvement == unpaired_headline(a, b, -100.0, reps=reps, seed=3).p_improvement


def test_omitting_changes_nothing_when_every_mean_is_above_r_min() -> None:
    a, b = _groups(np.random.default_rng(9))
    plain = unpaired_headline(a, b, 0.0, reps=500, seed=4)
    omit = unpaired_headline(a, b, 0.0, reps=500, seed=4, below_r_min="omit")
    assert (omit.headline, omit.ci_lo, omit.ci_hi, omit.p_lo, omit.p_hi) == (
        plain.headline, plain.ci_lo, plain.ci_hi, plain.p_lo, plain.p_hi
    )  # fmt: skip


def test_omitting_rejects_a_grid_with_no_usable_shift_and_a_bad_policy() -> None:
    a, b = _groups(np.random.default_rng(10))
    with pytest.raises(ValueError, match="no shift value has a mean return above r_min"):
        unpaired_headline(a, b, 500.0, below_r_min="omit")
    with pytest.raises(ValueError, match="below_r_min must be 'raise' or 'omit'"):
        unpaired_headline(a, b, 0.0, below_r_min="drop")
