"""The per-action search of CC-NN's action-as-feature geometry against the joint cKDTree search
it replaces: the same neighbours at the same distances, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ccalib.calibration.knn import ActionGroupedCKDTree, ScipyCKDTree, ckdtree_sqdist


@pytest.mark.parametrize("dim", range(1, 13))
def test_sqdist_sums_as_ckdtree_does(dim: int) -> None:
    rng = np.random.default_rng(dim)
    points, queries = rng.normal(size=(2_000, dim)), rng.normal(size=(300, dim))
    dist, idx = cKDTree(points).query(queries, k=8)
    dist, idx = dist.reshape(300, 8), idx.reshape(300, 8)
    recomputed = np.sqrt(ckdtree_sqdist(queries[:, None, :] - points[idx]))
    np.testing.assert_array_equal(recomputed, dist)


def _joint(states: np.ndarray, actions: np.ndarray, coords: np.ndarray) -> np.ndarray:
    return np.column_stack([states, coords[actions]])


@pytest.mark.parametrize("state_dim", [1, 2, 3, 4, 6, 7, 8])
@pytest.mark.parametrize("n_actions", [2, 4])
@pytest.mark.parametrize("radius_quantile", [None, 0.5])
def test_grouped_search_equals_the_joint_search(
    state_dim: int, n_actions: int, radius_quantile: float | None
) -> None:
    rng = np.random.default_rng(100 * state_dim + n_actions)
    n, k = 1_500, 12
    weights = np.linspace(1, 3, n_actions)  # unequal action counts, as a trained agent's
    actions = rng.choice(n_actions, size=n, p=weights / weights.sum())
    values = np.arange(n_actions, dtype=np.float64)
    coords = (values - actions.mean()) / actions.std()
    states = rng.normal(size=(n, state_dim))
    joint = ScipyCKDTree(_joint(states, actions, coords))
    grouped = ActionGroupedCKDTree(states, actions, coords)
    queries = np.vstack([rng.normal(size=(150, state_dim)), 3 * rng.normal(size=(50, state_dim))])
    full_d, _ = joint.query(_joint(queries, np.zeros(200, dtype=int), coords), k)
    kth = full_d[:, -1]
    radius = np.inf if radius_quantile is None else float(np.quantile(kth, radius_quantile))
    dist, idx = grouped.query_within(queries, k, radius)
    assert dist.shape == idx.shape == (200, n_actions, k)
    for a in range(n_actions):
        want_d, want_i = joint.query_within(_joint(queries, np.full(200, a), coords), k, radius)
        order = np.argsort(dist[:, a], axis=1, kind="stable")
        np.testing.assert_array_equal(np.take_along_axis(dist[:, a], order, axis=1), want_d)
        got_i = np.take_along_axis(idx[:, a], order, axis=1)
        found = np.isfinite(want_d)
        np.testing.assert_array_equal(got_i[found], want_i[found])
        assert (got_i[~found] == n).all()  # beyond the radius: row n, as cKDTree reports it
    if radius_quantile is not None:  # the radius really cuts some queries short
        assert np.isinf(dist).any() and np.isfinite(dist).any()


def test_sparse_action_values_pad_like_ckdtree() -> None:
    """An action value with fewer points than k, or none, still gives k columns per query."""
    rng = np.random.default_rng(7)
    actions = np.array([0] * 40 + [1] * 3)  # action 2 has no points, action 1 fewer than k
    coords = np.array([-1.0, 0.0, 1.0])
    states = rng.normal(size=(43, 2))
    grouped = ActionGroupedCKDTree(states, actions, coords)
    queries = rng.normal(size=(5, 2))
    dist, idx = grouped.query_within(queries, 10, np.inf)
    joint = ScipyCKDTree(_joint(states, actions, coords))
    for a in range(3):
        want_d, _ = joint.query_within(_joint(queries, np.full(5, a), coords), 10, np.inf)
        np.testing.assert_array_equal(np.sort(dist[:, a], axis=1), want_d)
