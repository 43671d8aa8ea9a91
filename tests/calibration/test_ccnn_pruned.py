"""CC-NN's pruned action selection (``CCNN.select_actions``): the actions and fallback mask of
the full search, argmax_a [Q(s, a) - delta(s, a)] over every offset, action for action and
flag for flag, and the actions of a brute-force search (every distance, a full sort) where no
neighbour ties at the k-th distance; on the four envs' state geometry, both geometries, state
and embedding features, with and without winsorising, with look-ups beyond the cut-off, with
Q-values whose gaps decide most states, and with exact and one-ulp near ties."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from calibration_synth import mlp_q
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_ccnn_fast import _brute_offsets, _env_transitions

from ccalib.calibration import CCNN, CCDisc
from ccalib.calibration import ccnn as ccnn_module
from ccalib.calibration.base import calibrated_actions
from ccalib.calibration.embedding import Layers
from ccalib.calibration.kdtree import StateTree
from ccalib.evaluation import greedy

ENVS = {"CartPole-v1": 4, "Acrobot-v1": 6, "MountainCar-v0": 2, "LunarLander-v3": 8}
OPTIONS = {
    "per-action": {},
    "per-action-k25": {"k": 25},
    "winsorised": {"winsorise": 0.01, "fallback": "max_score"},
    "reference-quantile": {"quantile": "reference", "fallback": "global"},
    "action-as-feature": {"action_as_feature": True, "k": 25, "max_distance_quantile": 0.99},
    "action-as-feature-winsorised": {"action_as_feature": True, "winsorise": 0.01, "alpha": 0.2},
}


@pytest.fixture(autouse=True, scope="module")
def _prune_small_batches() -> Iterator[None]:
    """The pruning at every batch size (by default a batch under PRUNE_MIN_BATCH states is
    searched in full), so the small batches here exercise it."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ccnn_module, "PRUNE_MIN_BATCH", 1)
        yield


def _full(nn: CCNN, q: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Today's selection: every offset searched, then the argmax."""
    off, mask = nn.offsets_with_fallback(obs)
    return (q - off).argmax(axis=1), mask


def _pruned(nn: CCNN, q: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """select_actions with the pruning always on (no pause after a batch that saved little)."""
    nn._prune_pause = 0
    out = nn.select_actions(q, obs)
    nn._prune_pause = 0
    return out


def _q_sets(nn: CCNN, obs: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Q-values to select with: a network's, scaled up (most states decided by the gaps),
    exact ties of Q - delta (q = delta + c), and ties moved by one ulp either way."""
    rng = np.random.default_rng(seed)
    base = mlp_q(obs.shape[1], nn.n_actions, seed)(obs)
    off = nn.offsets(obs)
    tie = off + 3.0
    nudged = tie.copy()
    pick = rng.integers(0, nn.n_actions, obs.shape[0])
    rows = np.arange(obs.shape[0])
    up = rng.random(obs.shape[0]) < 0.5
    nudged[rows, pick] = np.where(
        up, np.nextafter(tie[rows, pick], np.inf), np.nextafter(tie[rows, pick], -np.inf)
    )
    mixed = np.where(rng.random(base.shape) < 0.5, tie, base)  # some actions tied, some not
    return {"network": base, "gaps": 1e3 * base, "ties": tie, "nudged": nudged, "mixed": mixed}


def _queries(env_id: str) -> np.ndarray:
    fresh = _env_transitions(env_id, 300, seed=1).obs
    rng = np.random.default_rng(2)
    shifted = fresh * (1 + rng.normal(scale=0.5, size=fresh.shape)).astype(np.float32)
    return np.vstack([fresh, shifted, fresh[:40] * np.float32(4.0)])  # some far beyond the data


def _check(nn: CCNN, obs: np.ndarray, seed: int) -> float:
    """select_actions equals the full search and brute force on every Q set; returns the share
    of states the bounds decided on the scaled Q-values."""
    brute, brute_mask, tie = _brute_offsets(nn, obs)
    clean = ~tie.any(axis=1)
    share = 0.0
    for name, q in _q_sets(nn, obs, seed).items():
        want, want_mask = _full(nn, q, obs)
        got, mask = _pruned(nn, q, obs)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want, err_msg=name)
        np.testing.assert_array_equal(mask, want_mask, err_msg=name)
        np.testing.assert_array_equal(mask, brute_mask, err_msg=name)
        # brute force's offsets give the same actions (the full search ties aside)
        np.testing.assert_array_equal(got[clean], (q - brute).argmax(axis=1)[clean], err_msg=name)
        if name == "gaps":
            share = _decided_share(nn, q, obs)
    return share


def _decided_share(nn: CCNN, q: np.ndarray, obs: np.ndarray) -> float:
    """The share of states select_actions decides without a search."""
    _pruned(nn, q, obs)
    return 1.0 - nn._searched / obs.shape[0]


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("options", list(OPTIONS.values()), ids=list(OPTIONS))
def test_pruned_selection_equals_the_full_search_and_brute_force(
    env_id: str, options: dict
) -> None:
    t = _env_transitions(env_id, 2_000, seed=0)
    assert t.obs_dim == ENVS[env_id]
    n_actions = int(t.actions.max()) + 1
    nn = CCNN(**{"k": 50, "alpha": 0.1, **options}).fit(t, mlp_q(t.obs_dim, n_actions, 1), 0.99)
    assert nn._trees is not None
    obs = _queries(env_id)
    mask = nn.offsets_with_fallback(obs)[1]
    assert mask.any() and (~mask).any()
    share = _check(nn, obs, seed=3)
    assert share > 0.3  # the gaps decide states without a search: the pruning is exercised


@pytest.mark.parametrize("env_id", ["CartPole-v1", "LunarLander-v3"])
def test_pruned_selection_on_embedding_features(env_id: str) -> None:
    t = _env_transitions(env_id, 1_500, seed=3)
    n_actions = int(t.actions.max()) + 1
    rng = np.random.default_rng(4)
    layers: Layers = [(rng.normal(size=(16, t.obs_dim)), rng.normal(size=16))]
    nn = CCNN(k=25, features="embedding", index="ckdtree").use_embedding(layers)
    nn.fit(t, mlp_q(t.obs_dim, n_actions, 2), 0.99)
    assert nn._trees is not None
    obs = np.vstack([t.obs[::5] + np.float32(0.02), t.obs[:100] * np.float32(3.0)])
    _check(nn, obs, seed=5)


def test_a_sparse_action_always_falls_back() -> None:
    """An action with too few points for an index has the fallback offset everywhere."""
    t = _env_transitions("CartPole-v1", 1_500, seed=6)
    actions = t.actions.copy()
    actions[np.flatnonzero(actions == 1)[20:]] = 0  # action 1 keeps 20 points < k + 1
    scores = np.random.default_rng(7).normal(size=len(t))
    nn = CCNN(k=25).fit_scores(t.obs, actions, scores, 2)
    assert nn._trees is not None and nn._trees[1] is None
    _check(nn, _queries("CartPole-v1"), seed=8)


def test_nan_and_infinite_q_values_are_chosen_as_numpy_chooses() -> None:
    t = _env_transitions("Acrobot-v1", 1_500, seed=9)
    nn = CCNN(k=25).fit(t, mlp_q(t.obs_dim, 3, 1), 0.99)
    obs = _queries("Acrobot-v1")[:60]
    q = mlp_q(t.obs_dim, 3, 2)(obs)
    q[0:10, 1] = np.nan
    q[10:20, :] = np.nan
    q[20:30, 2] = np.inf
    q[30:40, 0:2] = np.inf
    q[40:50, :] = -np.inf
    for qq in (q, 100.0 * q):
        np.testing.assert_array_equal(_pruned(nn, qq, obs)[0], _full(nn, qq, obs)[0])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    dim=st.integers(1, 5),
    n_actions=st.integers(1, 4),
    k=st.integers(1, 12),
    alpha=st.sampled_from([0.05, 0.1, 0.3]),
    geometry=st.booleans(),
    winsorise=st.sampled_from([0.0, 0.05]),
    scale=st.sampled_from([0.0, 0.1, 1.0, 30.0]),
    lattice=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_pruned_selection_equals_the_full_search_on_random_data(
    dim: int,
    n_actions: int,
    k: int,
    alpha: float,
    geometry: bool,
    winsorise: float,
    scale: float,
    lattice: bool,
    seed: int,
) -> None:
    """Random points (on a lattice: duplicates and ties at the k-th distance), scores and
    Q-values of every scale (0: Q-values tied everywhere)."""
    rng = np.random.default_rng(seed)
    n = 40 * n_actions + 60
    x = rng.integers(0, 4, size=(n, dim)).astype(float) if lattice else rng.normal(size=(n, dim))
    a = rng.integers(0, n_actions, n)
    e = rng.normal(size=n).round(1)
    nn = CCNN(k=k, alpha=alpha, action_as_feature=geometry, winsorise=winsorise)
    try:
        nn.fit_scores(x, a, e, n_actions)
    except ValueError:
        return  # an index too small for k: nothing to select with
    obs = np.vstack(
        [x[:30] + rng.normal(scale=0.1, size=(30, dim)), 3 * rng.normal(size=(20, dim))]
    )
    q = scale * rng.normal(size=(obs.shape[0], n_actions))
    off = nn.offsets(obs)
    for qq in (q, off + 1.0, np.where(rng.random(q.shape) < 0.5, off, q)):
        got, mask = _pruned(nn, qq, obs)
        want, want_mask = _full(nn, qq, obs)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(mask, want_mask)


def test_within_flags_equal_the_searches_fallback_flags() -> None:
    """StateTree.within gives the far flags of StateTree.offsets, also on a lattice with
    duplicates, at radii 0, on the lattice spacing and infinite."""
    rng = np.random.default_rng(11)
    for dim in (1, 2, 3, 8):
        points = rng.integers(0, 5, size=(800, dim)).astype(np.float64)
        queries = np.vstack([points[:100], rng.integers(-2, 7, size=(100, dim)) + 0.5])
        smooth = rng.normal(size=(800, dim))
        for pts in (points, smooth):
            tree = StateTree(pts, rng.normal(size=800))
            for k in (1, 7, 50):
                for radius in (0.0, 0.5, 1.0, 1.5, 2.0, np.inf):
                    want = tree.offsets(queries, k, k - 1, radius, 0.0)[1]
                    np.testing.assert_array_equal(tree.within(queries, k, radius), want)


def test_a_batch_that_saved_little_pauses_the_pruning_with_the_same_answers() -> None:
    t = _env_transitions("LunarLander-v3", 1_500, seed=12)
    nn = CCNN(k=25).fit(t, mlp_q(t.obs_dim, 4, 1), 0.99)
    obs = t.obs[:200] + np.float32(0.01)  # near the data
    q = nn.offsets(obs) + 1.0  # tied everywhere: every calibrated look-up is searched
    want = _full(nn, q, obs)
    nn._prune_pause = 0
    for _ in range(10):
        got = nn.select_actions(q, obs)
        for x, y in zip(got, want, strict=True):
            np.testing.assert_array_equal(x, y)
    assert nn._prune_pause > 0


def test_the_evaluation_and_other_calibrators_select_through_the_same_path() -> None:
    t = _env_transitions("CartPole-v1", 1_500, seed=13)
    q_fn = mlp_q(t.obs_dim, 2, 1)
    nn = CCNN(k=25).fit(t, q_fn, 0.99)
    disc = CCDisc(alpha=0.1, bins=4, min_calib=5).fit(t, q_fn, 0.99)
    obs = _queries("CartPole-v1")
    q = q_fn(obs)
    for cal in (nn, disc):
        off, mask = cal.offsets_with_fallback(obs)
        got, got_mask = calibrated_actions(cal, q, obs)
        np.testing.assert_array_equal(got, (q - off).argmax(axis=1))
        np.testing.assert_array_equal(got_mask, mask)
        np.testing.assert_array_equal(greedy(q_fn, cal)(obs), (q - off).argmax(axis=1))


def test_a_small_batch_is_searched_in_full_with_the_same_answers() -> None:
    t = _env_transitions("CartPole-v1", 1_500, seed=14)
    nn = CCNN(k=25).fit(t, mlp_q(t.obs_dim, 2, 1), 0.99)
    obs = _queries("CartPole-v1")[:10]
    q = 1e3 * mlp_q(t.obs_dim, 2, 2)(obs)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ccnn_module, "PRUNE_MIN_BATCH", 64)
        got = nn.select_actions(q, obs)
        assert nn._searched == obs.shape[0]
    for x, y in zip(got, _full(nn, q, obs), strict=True):
        np.testing.assert_array_equal(x, y)
