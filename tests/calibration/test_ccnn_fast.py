"""CC-NN's default search kernel ("select") against a brute-force reference (every distance,
a full sort) and against the binary-heap kernel it replaced ("heap"): the same offsets and
fallback flags, bit for bit, on the four envs' state geometry (dims 4, 6, 2, 8), both
geometries, state and embedding features, with and without winsorising, k 50 and 25, with
look-ups beyond the cut-off; and on points with exact ties at the k-th distance."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from calibration_synth import env_transitions as _env_transitions
from calibration_synth import mlp_q

from ccalib.calibration import CCNN
from ccalib.calibration.kdtree import StateTree
from ccalib.calibration.knn import ckdtree_sqdist, inclusive_bound

ENVS = {"CartPole-v1": 4, "Acrobot-v1": 6, "MountainCar-v0": 2, "LunarLander-v3": 8}


def _brute_offsets(nn: CCNN, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, A) offsets, (B, A) fallback flags and (B, A) "a tie at the k-th distance" from every
    distance of every look-up, summed in cKDTree's order, and a full stable sort."""
    z = (nn._states(np.asarray(obs, dtype=np.float64)) - nn.mean_) / nn.std_
    b = z.shape[0]
    out = np.full((b, nn.n_actions), nn.fallback_)
    far = np.ones((b, nn.n_actions), dtype=bool)
    tie = np.zeros((b, nn.n_actions), dtype=bool)
    for a in range(nn.n_actions):
        g = 0 if nn.action_as_feature else a
        rows = nn._rows[g]
        if rows.size < nn.k + 1:
            continue
        points = nn._features(nn.points_[rows], nn.point_actions_[rows])
        sq = ckdtree_sqdist(nn._features(z, a)[:, None, :] - points[None, :, :])  # (B, n)
        bound = inclusive_bound(nn.cutoffs_[g])
        sq = np.where(sq < bound * bound, sq, np.inf)
        order = np.argsort(sq, axis=1, kind="stable")
        ranked = np.take_along_axis(sq, order, axis=1)
        kth = ranked[:, nn.k - 1]
        far[:, a] = ~(np.sqrt(kth) <= nn.cutoffs_[g])
        tie[:, a] = ~far[:, a] & (ranked[:, nn.k] == kth)
        chosen = np.sort(nn._group_scores[g][order[:, : nn.k]], axis=1)[:, nn._rank]
        out[:, a] = np.where(far[:, a], nn.fallback_, chosen)
    return out, far, tie


def _heap(nn: CCNN) -> CCNN:
    """The same fitted calibrator searching with the binary-heap kernel."""
    ref = copy.copy(nn)
    ref._tree_kernel = "heap"
    return ref


OPTIONS = {
    "per-action": {},
    "per-action-k25": {"k": 25},
    "winsorised": {"winsorise": 0.01, "fallback": "max_score"},
    "action-as-feature": {"action_as_feature": True, "k": 25, "max_distance_quantile": 0.99},
    "action-as-feature-winsorised": {
        "action_as_feature": True,
        "winsorise": 0.01,
        "alpha": 0.2,
        "k": 50,
    },
}


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("options", list(OPTIONS.values()), ids=list(OPTIONS))
def test_select_kernel_equals_brute_force_and_heap(env_id: str, options: dict) -> None:
    t = _env_transitions(env_id, 2_500, seed=0)
    assert t.obs_dim == ENVS[env_id]
    n_actions = int(t.actions.max()) + 1
    nn = CCNN(**{"k": 50, "alpha": 0.1, **options}).fit(t, mlp_q(t.obs_dim, n_actions, 1), 0.99)
    assert nn._trees is not None and nn._tree_kernel == "select"
    fresh = _env_transitions(env_id, 600, seed=1).obs
    rng = np.random.default_rng(2)
    shifted = fresh * (1 + rng.normal(scale=0.5, size=fresh.shape)).astype(np.float32)
    obs = np.vstack([fresh, shifted, fresh[:50] * np.float32(4.0)])  # some far beyond the data
    got, mask = nn.offsets_with_fallback(obs)
    heap, heap_mask = _heap(nn).offsets_with_fallback(obs)
    np.testing.assert_array_equal(mask, heap_mask)
    np.testing.assert_array_equal(got, heap)
    want, want_mask, tie = _brute_offsets(nn, obs)
    np.testing.assert_array_equal(mask, want_mask)
    np.testing.assert_array_equal(got[~tie], want[~tie])  # ties: the heap's pick (above)
    assert mask.any() and (~mask).any()
    assert tie.mean() < 0.05


@pytest.mark.parametrize("env_id", ["CartPole-v1", "LunarLander-v3"])
def test_select_kernel_on_embedding_features(env_id: str) -> None:
    """features: embedding with the compiled tree (index ckdtree): width-16 features."""
    t = _env_transitions(env_id, 2_000, seed=3)
    n_actions = int(t.actions.max()) + 1
    rng = np.random.default_rng(4)
    layers = [(rng.normal(size=(16, t.obs_dim)), rng.normal(size=16))]
    nn = CCNN(k=25, features="embedding", index="ckdtree").use_embedding(layers)
    nn.fit(t, mlp_q(t.obs_dim, n_actions, 2), 0.99)
    assert nn._trees is not None
    obs = np.vstack([t.obs[::5] + np.float32(0.02), t.obs[:100] * np.float32(3.0)])
    got, mask = nn.offsets_with_fallback(obs)
    heap, heap_mask = _heap(nn).offsets_with_fallback(obs)
    np.testing.assert_array_equal(mask, heap_mask)
    np.testing.assert_array_equal(got, heap)
    want, want_mask, tie = _brute_offsets(nn, obs)
    np.testing.assert_array_equal(mask, want_mask)
    np.testing.assert_array_equal(got[~tie], want[~tie])
    assert mask.any() and (~mask).any()


@pytest.mark.parametrize("k", [1, 5, 25, 50])
@pytest.mark.parametrize("dim", [1, 2, 4])
def test_ties_at_the_kth_distance_are_answered_as_the_heap_answers(k: int, dim: int) -> None:
    """Points on an integer lattice, many of them duplicated: most look-ups from lattice
    points have several points at exactly their k-th distance."""
    rng = np.random.default_rng(k + 10 * dim)
    points = rng.integers(0, 6, size=(1_500, dim)).astype(np.float64)
    scores = rng.normal(size=1_500).round(1)  # tied scores as well
    queries = np.vstack([points[:200], rng.integers(-2, 8, size=(100, dim)) + 0.5])
    tree = StateTree(points, scores)
    for radius in (0.5, 1.5, 3.0, np.inf):
        for rank in {0, k // 2, k - 1}:
            got, far = tree.offsets(queries, k, rank, radius, -9.0)
            want, want_far = tree.offsets(queries, k, rank, radius, -9.0, kernel="heap")
            np.testing.assert_array_equal(far, want_far)
            np.testing.assert_array_equal(got, want)


def test_an_unknown_kernel_is_refused() -> None:
    tree = StateTree(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="kernel"):
        tree.offsets(np.zeros((1, 2)), 1, 0, 1.0, 0.0, kernel="fast")
