"""MAPIE-style validity on a tabular MDP with exact state-action grouping (thesis Theorem 1).

One-step episodes (terminated), so the TD target is the reward and the score Q(s, a) - r is
exchangeable within each (s, a) cell. With n calibration scores per cell the expected
coverage on fresh data is k / (n + 1) in [1 - alpha, 1 - alpha + 1 / (n + 1)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccalib.calibration import CCDisc, Transitions, coverage

N_STATES, N_ACTIONS = 4, 2
Q_TABLE = np.array([[1.0, -0.5], [0.3, 2.0], [-1.0, 0.0], [0.5, 0.5]])
SCALE = np.array([[0.5, 1.0], [2.0, 0.3], [1.0, 1.5], [0.8, 0.2]])


def q_fn(obs: np.ndarray) -> np.ndarray:
    return Q_TABLE[np.asarray(obs)[:, 0].round().astype(int)]


def tabular(per_cell: int, rng: np.random.Generator) -> Transitions:
    """``per_cell`` transitions in every (s, a), shuffled; heteroscedastic skewed noise."""
    s = np.repeat(np.arange(N_STATES), N_ACTIONS * per_cell)
    a = np.tile(np.repeat(np.arange(N_ACTIONS), per_cell), N_STATES)
    perm = rng.permutation(s.size)
    s, a = s[perm], a[perm]
    noise = rng.gamma(2.0, 1.0, s.size) * SCALE[s, a]  # continuous scores
    n = s.size
    return Transitions(
        obs=s[:, None].astype(np.float32),
        actions=a,
        rewards=Q_TABLE[s, a] - noise,
        next_obs=s[:, None].astype(np.float32),
        terminated=np.ones(n, bool),
        truncated=np.zeros(n, bool),
    )


def _run(n: int, alpha: float, quantile: str, reps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.empty(reps)
    for r in range(reps):
        cal = CCDisc(
            alpha=alpha,
            bins=N_STATES,
            quantiles=(0.0, 1.0),
            min_calib=n,
            max_calib=n,
            quantile=quantile,
        ).fit(tabular(n, rng), q_fn, 0.99)
        assert cal.summary()["n_calibrated"] == N_STATES * N_ACTIONS  # exact grouping
        out[r] = coverage(cal, tabular(100, rng), q_fn, 0.99).overall
    return out


@pytest.mark.parametrize(("n", "alpha"), [(19, 0.1), (40, 0.1), (30, 0.2), (99, 0.01)])
def test_coverage_is_valid_and_tight(n: int, alpha: float) -> None:
    reps = 150
    cov = _run(n, alpha, "exact", reps, seed=n)
    ref = _run(n, alpha, "reference", reps, seed=n)  # same data stream
    se = cov.std(ddof=1) / math.sqrt(reps)
    k = math.ceil((n + 1) * (1 - alpha) - 1e-9)
    assert cov.mean() >= 1 - alpha - 3 * se
    assert cov.mean() <= 1 - alpha + 1 / (n + 1) + 3 * se
    assert abs(cov.mean() - k / (n + 1)) <= 4 * se
    assert np.all(ref >= cov) and ref.mean() >= cov.mean()
