"""CC-NN's compiled kd-tree against cKDTree and brute force: the same offsets and fallbacks, bit
for bit, on synthetic points, on the four envs' state geometry, in both geometries, with and
without winsorising."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from calibration_synth import env_transitions as _env_transitions
from calibration_synth import mlp_q
from scipy.spatial import cKDTree

from ccalib.calibration import CCNN
from ccalib.calibration.kdtree import StateTree
from ccalib.calibration.knn import ScipyCKDTree, ckdtree_sqdist, inclusive_bound


@pytest.mark.parametrize("dim", range(1, 13))
def test_sqdist_sums_as_ckdtree_does(dim: int) -> None:
    rng = np.random.default_rng(dim)
    points, queries = rng.normal(size=(2_000, dim)), rng.normal(size=(300, dim))
    dist, idx = cKDTree(points).query(queries, k=8)
    dist, idx = dist.reshape(300, 8), idx.reshape(300, 8)
    recomputed = np.sqrt(ckdtree_sqdist(queries[:, None, :] - points[idx]))
    np.testing.assert_array_equal(recomputed, dist)


def _brute(points, scores, queries, k, rank, radius, fallback):
    """Every distance, summed in cKDTree's order; a point is within reach below cKDTree's bound;
    a look-up is calibrated when its k-th distance does not exceed the radius."""
    sq = ckdtree_sqdist(queries[:, None, :] - points[None, :, :])  # (B, n)
    bound = inclusive_bound(radius)
    sq = np.where(sq < bound * bound, sq, np.inf)
    order = np.argsort(sq, axis=1, kind="stable")[:, :k]
    kth = np.sqrt(np.take_along_axis(sq, order, axis=1)[:, -1])
    far = ~(kth <= radius)
    chosen = np.sort(scores[order], axis=1)[:, rank]
    return np.where(far, fallback, chosen), far


@pytest.mark.parametrize("dim", [1, 2, 3, 4, 5, 8, 9])
@pytest.mark.parametrize(("k", "rank"), [(1, 0), (7, 6), (50, 45)])
@pytest.mark.parametrize("leaf_size", [1, 4, 32])
def test_offsets_equal_brute_force_and_ckdtree(dim: int, k: int, rank: int, leaf_size: int) -> None:
    rng = np.random.default_rng(10 * dim + k)
    points = rng.normal(size=(1_200, dim)) * np.linspace(1.0, 3.0, dim)
    scores = rng.standard_t(3, size=1_200)
    queries = np.vstack(
        [points[:60] + 0.05 * rng.normal(size=(60, dim)), 3 * rng.normal(size=(60, dim))]
    )
    kth, _ = cKDTree(points).query(queries, k=k)
    radius = float(np.quantile(np.reshape(kth, (120, -1))[:, -1], 0.6))
    tree = StateTree(points, scores, leaf_size=leaf_size)
    got, far = tree.offsets(queries, k, rank, radius, fallback=99.0)
    want, want_far = _brute(points, scores, queries, k, rank, radius, 99.0)
    np.testing.assert_array_equal(far, want_far)
    np.testing.assert_array_equal(got, want)
    assert far.any() and (~far).any()
    # and cKDTree's bounded search, the path it replaces
    dist, idx = ScipyCKDTree(points).query_within(queries, k, radius)
    ck_far = dist.max(axis=1) > radius
    np.testing.assert_array_equal(far, ck_far)
    np.testing.assert_array_equal(
        got[~far], np.partition(scores[idx[~ck_far]], rank, axis=1)[:, rank]
    )


def test_a_kth_neighbour_exactly_at_the_radius_is_calibrated() -> None:
    rng = np.random.default_rng(3)
    points, scores = rng.normal(size=(400, 3)), rng.normal(size=400)
    queries = rng.normal(size=(30, 3))
    tree = StateTree(points, scores)
    for q in queries:
        dist, _ = ScipyCKDTree(points).query(q[None], 10)
        edge = float(dist.max())  # the 10th distance, as cKDTree computes it
        _, far = tree.offsets(q[None], 10, 5, edge, 0.0)
        assert not far[0]
        _, far = tree.offsets(q[None], 10, 5, float(np.nextafter(edge, 0.0)), 0.0)
        assert far[0]


def test_small_and_degenerate_sets() -> None:
    tree = StateTree(np.zeros((5, 2)), np.arange(5.0))  # all points equal: one flat leaf
    got, far = tree.offsets(np.array([[0.0, 0.0], [1.0, 0.0]]), 5, 4, 0.5, -1.0)
    np.testing.assert_array_equal(got, [4.0, -1.0])
    np.testing.assert_array_equal(far, [False, True])
    got, far = tree.offsets(np.zeros((2, 2)), 6, 0, 10.0, -1.0)  # fewer points than k
    assert far.all() and (got == -1.0).all()
    got, far = tree.offsets(np.zeros((0, 2)), 3, 0, 1.0, 0.0)
    assert got.shape == far.shape == (0,)
    with pytest.raises(ValueError, match="scores"):
        StateTree(np.zeros((4, 2)), np.zeros(3))


def _reference(nn: CCNN) -> CCNN:
    """The same fitted calibrator answering through cKDTree (the path the tree replaces)."""
    ref = copy.copy(nn)
    ref._trees = None
    return ref


@pytest.mark.parametrize(
    "env_id", ["CartPole-v1", "MountainCar-v0", "Acrobot-v1", "LunarLander-v3"]
)
@pytest.mark.parametrize(
    "options",
    [
        {},
        {"winsorise": 0.01, "fallback": "max_score"},
        {"action_as_feature": True, "k": 25, "max_distance_quantile": 0.99},
        {"action_as_feature": True, "winsorise": 0.01, "alpha": 0.2, "k": 10},
    ],
    ids=["per-action", "winsorised", "action-as-feature", "action-as-feature-winsorised"],
)
def test_ccnn_offsets_equal_the_ckdtree_path_on_env_states(env_id: str, options: dict) -> None:
    t = _env_transitions(env_id, 3_000, seed=0)
    n_actions = int(t.actions.max()) + 1
    q_fn = mlp_q(t.obs_dim, n_actions, seed=1)
    nn = CCNN(**{"k": 50, "alpha": 0.1, **options}).fit(t, q_fn, 0.99)
    assert nn._trees is not None
    fresh = _env_transitions(env_id, 1_500, seed=1).obs  # nominal-like look-ups
    rng = np.random.default_rng(2)
    shifted = fresh * (1 + rng.normal(scale=0.5, size=fresh.shape)).astype(np.float32)
    for obs in (fresh, shifted):
        got, mask = nn.offsets_with_fallback(obs)
        want, want_mask = _reference(nn).offsets_with_fallback(obs)
        np.testing.assert_array_equal(mask, want_mask)
        np.testing.assert_array_equal(got, want)
    assert mask.any()


def test_embedding_features_keep_their_index() -> None:
    """features: embedding searches with faiss (float32 distances): no compiled tree there."""
    t = _env_transitions("CartPole-v1", 800, seed=0)
    q_fn = mlp_q(4, 2, seed=1, hidden=8)
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(16, 4)), rng.normal(size=16))]
    nn = CCNN(k=10, features="embedding").use_embedding(layers).fit(t, q_fn, 0.99)
    assert nn._trees is None
    assert nn.offsets(t.obs[:20]).shape == (20, 2)


def test_the_tree_survives_save_and_load(tmp_path) -> None:
    t = _env_transitions("Acrobot-v1", 1_500, seed=3)
    nn = CCNN(k=20).fit(t, mlp_q(6, 3, seed=2), 0.99)
    nn.save(tmp_path / "nn")
    back = CCNN.load(tmp_path / "nn")
    obs = t.obs[::7] + np.float32(0.01)
    np.testing.assert_array_equal(back.offsets(obs), nn.offsets(obs))
    np.testing.assert_array_equal(back.offsets(obs), _reference(back).offsets(obs))


def test_a_deep_unbalanced_tree() -> None:
    """Sliding-midpoint splits of exponentially spaced points peel one point per level: the
    walk's stack must hold the whole depth."""
    points = (2.0 ** np.arange(300))[:, None]
    scores = np.arange(300.0)
    tree = StateTree(points, scores, leaf_size=1)
    assert tree.stack_size > 250
    queries = np.array([[0.0], [3.0], [2.0**150], [2.0**299]])
    for radius in (1.0, 2.0**152, np.inf):
        got, far = tree.offsets(queries, 3, 1, radius, -1.0)
        want, want_far = _brute(points, scores, queries, 3, 1, radius, -1.0)
        np.testing.assert_array_equal(far, want_far)
        np.testing.assert_array_equal(got, want)
