"""CC-NN against a brute-force per-query computation (full distance sort), every index."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_synth import clipped_kth, mlp_q, random_transitions

from ccalib.calibration import CCNN, Calibrator, scores


def _brute(t, eps, query, k, alpha, dq, n_actions, action_as_feature=False):
    """Slow reference: full sorts per point and per query (docs/semantics.md#cc-nn)."""
    x = t.obs.astype(np.float64)
    mean, std = x.mean(axis=0), x.std(axis=0)
    z = (x - mean) / std
    zq = (np.asarray(query, np.float64) - mean) / std
    if action_as_feature:
        am, asd = t.actions.mean(), t.actions.std()
        feats = np.column_stack([z, (t.actions - am) / asd])
        groups = [np.arange(len(t))] * n_actions

        def qfeat(v, a):
            return np.append(v, (a - am) / asd)
    else:
        feats = z
        groups = [np.flatnonzero(t.actions == a) for a in range(n_actions)]

        def qfeat(v, a):
            return v

    cutoffs, point_offsets = [], []
    for rows in groups[: 1 if action_as_feature else n_actions]:
        kth = []
        for i in rows:
            d = np.sqrt(((feats[rows] - feats[i]) ** 2).sum(axis=1))
            d[rows == i] = np.inf  # other points only
            order = np.argsort(d)[:k]
            kth.append(d[order[-1]])
            point_offsets.append(clipped_kth(eps[rows][order], alpha))
        cutoffs.append(np.quantile(kth, dq))
    if action_as_feature:
        cutoffs = cutoffs * n_actions
    fallback = max(point_offsets)
    out = np.empty((len(query), n_actions))
    mask = np.zeros((len(query), n_actions), bool)
    for b, v in enumerate(zq):
        for a in range(n_actions):
            rows = groups[a]
            d = np.sqrt(((feats[rows] - qfeat(v, a)) ** 2).sum(axis=1))
            order = np.argsort(d)[:k]
            mask[b, a] = d[order[-1]] > cutoffs[a]
            out[b, a] = fallback if mask[b, a] else clipped_kth(eps[rows][order], alpha)
    return out, mask, fallback


def _setup(seed: int, n: int = 600, d: int = 3, n_actions: int = 2):
    rng = np.random.default_rng(seed)
    t = random_transitions(n, d, n_actions, rng)
    q_fn = mlp_q(d, n_actions, seed)
    eps, _ = scores(t, q_fn, 0.99)
    query = np.concatenate([t.obs[:40] + 0.05, 3 * rng.standard_normal((40, d))]).astype(np.float32)
    return t, q_fn, eps, query


@pytest.mark.parametrize("index", ["brute", "kdtree", "ckdtree", "faiss"])
@pytest.mark.parametrize(("alpha", "k"), [(0.1, 10), (0.01, 20)])
def test_matches_brute_force(index: str, alpha: float, k: int) -> None:
    t, q_fn, eps, query = _setup(0)
    nn = CCNN(alpha=alpha, k=k, max_distance_quantile=0.9, index=index).fit(t, q_fn, 0.99)
    want, want_mask, fallback = _brute(t, eps, query, k, alpha, 0.9, 2)
    got, got_mask = nn.offsets_with_fallback(query)
    np.testing.assert_array_equal(got_mask, want_mask)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert want_mask.any() and (~want_mask).any()
    assert nn.summary()["fallback"] == pytest.approx(fallback)
    assert nn.summary()["small_sets"] == (alpha == 0.01)  # ceil(21 * 0.99) = 21 > 20


def test_action_as_feature_matches_brute_force() -> None:
    t, q_fn, eps, query = _setup(1, n_actions=3)
    nn = CCNN(alpha=0.1, k=15, action_as_feature=True).fit(t, q_fn, 0.99)
    want, want_mask, _ = _brute(t, eps, query, 15, 0.1, 0.9, 3, action_as_feature=True)
    got, got_mask = nn.offsets_with_fallback(query)
    np.testing.assert_array_equal(got_mask, want_mask)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_hnsw_is_close_to_exact() -> None:
    t, q_fn, _, query = _setup(2, n=1500)
    exact = CCNN(alpha=0.1, k=20, index="brute").fit(t, q_fn, 0.99)
    approx = CCNN(alpha=0.1, k=20, index="hnsw").fit(t, q_fn, 0.99)
    assert (approx.offsets(query) == exact.offsets(query)).mean() > 0.95
    np.testing.assert_array_equal(approx.offsets(query), approx.offsets(query))  # deterministic


def test_cutoff_zero_quantile_sends_most_queries_to_fallback() -> None:
    t, q_fn, _, query = _setup(3)
    nn = CCNN(alpha=0.1, k=10, max_distance_quantile=0.0).fit(t, q_fn, 0.99)
    off, mask = nn.offsets_with_fallback(query)
    assert mask.mean() > 0.5
    np.testing.assert_array_equal(off[mask], nn.summary()["fallback"])
    assert isinstance(nn, Calibrator)


def test_sparse_actions() -> None:
    rng = np.random.default_rng(4)
    t = random_transitions(300, 2, 3, rng)
    arrays = t.to_arrays()
    arrays["actions"] = np.where(arrays["actions"] == 2, 0, arrays["actions"])
    arrays["actions"][:5] = 2  # action 2: five points only
    t = type(t)(**arrays)
    q_fn = mlp_q(2, 3)
    with pytest.raises(ValueError, match="action 2 has 5"):
        CCNN(k=10, sparse_actions="raise").fit(t, q_fn, 0.99)
    nn = CCNN(k=10).fit(t, q_fn, 0.99)  # "fallback" is the default
    assert nn.sparse_actions == "fallback"
    off, mask = nn.offsets_with_fallback(rng.standard_normal((7, 2)))
    assert mask[:, 2].all() and np.all(off[:, 2] == nn.summary()["fallback"])
    # when no action has k + 1 points there is no offset to fall back to: a clear error
    with pytest.raises(ValueError, match="no action has that many"):
        CCNN(k=400, sparse_actions="fallback").fit(t, q_fn, 0.99)


def test_misuse_errors() -> None:
    t, q_fn, _, query = _setup(5, n=100)
    with pytest.raises(RuntimeError, match="not fitted"):
        CCNN().offsets(query)
    with pytest.raises(ValueError, match="k=50 needs at least"):
        CCNN(k=50, sparse_actions="raise").fit(t, q_fn, 0.99)  # ~50 points per action
    with pytest.raises(ValueError, match="alpha"):
        CCNN(alpha=0.0)
    with pytest.raises(ValueError, match="k must"):
        CCNN(k=0)
    with pytest.raises(ValueError, match="max_distance_quantile"):
        CCNN(max_distance_quantile=1.5)
    with pytest.raises(ValueError, match="max_distance_quantile"):
        CCNN(max_distance_quantile=-0.1)
    with pytest.raises(ValueError, match="index"):
        CCNN(index="annoy")
    with pytest.raises(ValueError, match="sparse_actions"):
        CCNN(sparse_actions="ignore")
    with pytest.raises(ValueError, match="truncation_as_terminal"):
        CCNN(truncation_as_terminal="yes")  # type: ignore[arg-type]
    nn = CCNN(k=5).fit(t, q_fn, 0.99)
    with pytest.raises(ValueError, match="obs must have shape"):
        nn.offsets(np.zeros((2, 5)))


def test_ckdtree_search_within_the_cutoff_agrees_with_a_full_search() -> None:
    from ccalib.calibration.knn import ScipyCKDTree

    rng = np.random.default_rng(9)
    points = rng.standard_normal((500, 3))
    queries = np.concatenate([rng.standard_normal((40, 3)), 4 + rng.standard_normal((40, 3))])
    index = ScipyCKDTree(points)
    full_d, full_i = index.query(queries, 10)
    radius = float(np.quantile(full_d[:, -1], 0.5))
    d, i = index.query_within(queries, 10, radius)
    inside = full_d[:, -1] <= radius
    np.testing.assert_array_equal(d[inside], full_d[inside])
    np.testing.assert_array_equal(i[inside], full_i[inside])
    assert np.isinf(d[~inside]).any(axis=1).all()  # beyond the radius: not all k found
    # a k-th neighbour exactly at the radius counts as inside (the cut-off test is "> radius")
    j = int(np.argmax(inside))
    d_edge, _ = index.query_within(queries[j : j + 1], 10, float(full_d[j, -1]))
    assert np.isfinite(d_edge).all()
