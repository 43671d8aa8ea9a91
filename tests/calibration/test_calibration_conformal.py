"""conformal_quantile against brute force, numpy's reference rule and split-conformal theory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from calibration_synth import exact_k
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from ccalib.calibration import conformal_quantile
from ccalib.calibration.conformal import (
    conformal_rank,
    grouped_conformal,
    keep_most_recent,
)

ALPHAS = [0.01, 0.05, 0.1, 0.2, 0.25, 0.5, 0.9, 0.99]


def test_exact_is_sorted_kth_or_inf() -> None:
    rng = np.random.default_rng(0)
    for n in [*range(1, 130), 199, 500, 999]:
        s = rng.standard_normal(n)
        for alpha in ALPHAS:
            k = exact_k(n, alpha)
            expected = math.inf if k > n else np.sort(s)[k - 1]
            assert conformal_quantile(s, alpha) == expected, (n, alpha)


def test_integer_boundary_is_not_rounded_up() -> None:
    # (99 + 1)(1 - 0.01) = 99 exactly: the 99th of 99 scores, not +inf
    s = np.arange(99.0)
    assert conformal_quantile(s, 0.01) == 98.0
    assert conformal_quantile(np.arange(98.0), 0.01) == math.inf


def test_reference_is_numpy_higher_at_k_over_n() -> None:
    rng = np.random.default_rng(1)
    for n in [*range(1, 120), 500]:
        s = rng.standard_normal(n)
        for alpha in ALPHAS:
            level = min(1.0, exact_k(n, alpha) / n)
            expected = np.quantile(s, level, method="higher")
            assert conformal_quantile(s, alpha, quantile="reference") == expected
            # never less conservative than the exact rule (when that is finite)
            exact = conformal_quantile(s, alpha)
            assert math.isinf(exact) or expected >= exact


def test_rank_vectorised_matches_scalar() -> None:
    ns = np.arange(1, 400)
    for mode in ("exact", "reference"):
        for alpha in (0.01, 0.1, 0.3):
            rank, small = conformal_rank(ns, alpha, mode)
            for n, r, sm in zip(ns, rank, small, strict=True):
                s = np.arange(float(n))
                v = conformal_quantile(s, alpha, mode)
                assert sm == (exact_k(int(n), alpha) > n)
                assert r == (n - 1 if math.isinf(v) else v)


def test_marginal_coverage_equals_k_over_n_plus_1() -> None:
    """Split conformal: P(S_{n+1} <= q) = k / (n + 1) exactly for continuous i.i.d. scores."""
    rng = np.random.default_rng(2)
    reps = 40_000
    for n, alpha in [(9, 0.1), (20, 0.1), (50, 0.05), (99, 0.01), (30, 0.3)]:
        s = rng.standard_normal((reps, n + 1))
        k = exact_k(n, alpha)
        q = np.sort(s[:, :n], axis=1)[:, k - 1]
        cov = (s[:, n] <= q).mean()
        se = math.sqrt(cov * (1 - cov) / reps)
        assert abs(cov - k / (n + 1)) < 4 * se + 1e-12
        assert cov >= 1 - alpha - 4 * se
        assert cov <= 1 - alpha + 1 / (n + 1) + 4 * se


def test_conditional_coverage_is_beta() -> None:
    """Given the calibration set, coverage of uniform scores is the quantile itself ~ Beta."""
    rng = np.random.default_rng(3)
    n, alpha = 40, 0.1
    k = exact_k(n, alpha)
    q = np.array([conformal_quantile(rng.random(n), alpha) for _ in range(3000)])
    assert stats.kstest(q, stats.beta(k, n + 1 - k).cdf).pvalue > 1e-3


def test_grouped_and_most_recent_match_loops() -> None:
    rng = np.random.default_rng(4)
    group = rng.integers(0, 30, 2000)
    s = rng.standard_normal(2000)
    keep = keep_most_recent(group, 17)
    labels, value, n, small = grouped_conformal(group[keep], s[keep], 0.1)
    for lab, v, m, sm in zip(labels, value, n, small, strict=True):
        recent = s[group == lab][-17:]
        assert m == recent.size
        k = exact_k(m, 0.1)
        assert sm == (k > m)
        assert v == np.sort(recent)[min(k, m) - 1]


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), "0.1"])
def test_bad_alpha(alpha) -> None:
    with pytest.raises(ValueError, match="alpha"):
        conformal_quantile(np.ones(5), alpha)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        conformal_quantile(np.array([]), 0.1)
    with pytest.raises(ValueError, match="finite"):
        conformal_quantile(np.array([1.0, np.nan]), 0.1)
    with pytest.raises(ValueError, match="quantile"):
        conformal_quantile(np.ones(3), 0.1, quantile="linear")


@settings(max_examples=200, deadline=None)
@given(
    s=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300),
    alpha=st.floats(0.001, 0.999),
)
def test_property_rank_definition(s: list[float], alpha: float) -> None:
    """q is the smallest score with at least k scores <= q (the k-th order statistic)."""
    arr = np.asarray(s)
    q = conformal_quantile(arr, alpha)
    k = math.ceil((arr.size + 1) * (1 - alpha) - 1e-9 * (arr.size + 1))
    if k > arr.size:
        assert math.isinf(q)
    else:
        assert q in arr and (arr <= q).sum() >= k and (arr < q).sum() < k
    assert conformal_quantile(arr, alpha, quantile="reference") >= min(q, arr.max())
