"""CC-DISC (grid, tile coding, tree) against slow, obviously-correct per-cell computations."""

from __future__ import annotations

import math
from collections import defaultdict, deque

import numpy as np
import pytest
from calibration_synth import clipped_kth, mlp_q, random_transitions

from ccalib.calibration import Calibrator, CCDisc, scores


def _clustered(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """States concentrated in a few blobs, so cells have very different counts."""
    centres = rng.uniform(-2, 2, (4, d))
    x = centres[rng.integers(0, 4, n)] + 0.4 * rng.standard_normal((n, d))
    return x.astype(np.float32)


def _slow_fit(
    obs, actions, eps, n_actions, alpha, min_calib, max_calib, cell_of
) -> tuple[dict, float]:
    """dict of deques per (tiling, cell, action) -> offsets of calibrated cells, fallback."""
    sets: dict = defaultdict(lambda: deque(maxlen=max_calib))
    for x, a, e in zip(obs, actions, eps, strict=True):
        for j, c in enumerate(cell_of(x)):
            sets[(j, c, int(a))].append(float(e))
    offsets = {key: clipped_kth(v, alpha) for key, v in sets.items() if len(v) >= min_calib}
    fallback = max(offsets.values()) if offsets else clipped_kth(eps, alpha)
    return offsets, fallback


def _slow_offsets(query, n_actions, offsets, fallback, cell_of, aggregate=max):
    out = np.empty((len(query), n_actions))
    mask = np.zeros((len(query), n_actions), bool)
    for b, x in enumerate(query):
        for a in range(n_actions):
            vals = [offsets.get((j, c, a)) for j, c in enumerate(cell_of(x))]
            mask[b, a] = any(v is None for v in vals)
            out[b, a] = aggregate([fallback if v is None else v for v in vals])
    return out, mask


def _grid_cell_fn(obs, bins, quantiles, n_tilings=1):
    lo = np.quantile(obs.astype(np.float64), quantiles[0], axis=0)
    hi = np.quantile(obs.astype(np.float64), quantiles[1], axis=0)

    def cell_of(x):
        cells = []
        for j in range(n_tilings):
            top = bins - 1 + (j > 0)
            idx = []
            for d in range(len(x)):
                z = (float(x[d]) - lo[d]) / (hi[d] - lo[d]) * bins + j / n_tilings
                idx.append(min(max(math.floor(z), 0), top))
            cells.append(tuple(idx))
        return cells

    return cell_of


def _data(seed: int, n: int = 1500, d: int = 2, n_actions: int = 2):
    rng = np.random.default_rng(seed)
    t = random_transitions(n, d, n_actions, rng)
    t = type(t)(**{**t.to_arrays(), "obs": _clustered(n, d, rng)})
    q_fn = mlp_q(d, n_actions, seed)
    query = np.concatenate([_clustered(300, d, rng), 5 * rng.standard_normal((100, d))])
    return t, q_fn, query.astype(np.float32)


@pytest.mark.parametrize(
    ("seed", "alpha", "bins", "min_calib", "max_calib", "some_fallback"),
    [
        (0, 0.1, 3, 30, 40, True),
        (1, 0.01, 4, 60, 90, True),  # alpha = 0.01 with n < 99: clipped "small" sets
        (2, 0.2, 6, 5, 5, True),
        (3, 0.1, 1, 50, 500, False),  # a single bin
    ],
)
def test_grid_matches_slow(seed, alpha, bins, min_calib, max_calib, some_fallback) -> None:
    t, q_fn, query = _data(seed)
    cal = CCDisc(alpha=alpha, bins=bins, min_calib=min_calib, max_calib=max_calib)
    cal.fit(t, q_fn, 0.99)
    eps, _ = scores(t, q_fn, 0.99)
    cell_of = _grid_cell_fn(t.obs, bins, (0.1, 0.9))
    offsets, fallback = _slow_fit(t.obs, t.actions, eps, 2, alpha, min_calib, max_calib, cell_of)
    want, want_mask = _slow_offsets(query, 2, offsets, fallback, cell_of)
    got, got_mask = cal.offsets_with_fallback(query)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_mask, want_mask)
    assert got_mask.any() == some_fallback and (~got_mask).any()
    s = cal.summary()
    assert s["n_calibrated"] == len(offsets) and s["fallback"] == fallback
    assert s["n_cells_visited"] == s["n_calibrated"] + s["n_fallback_cells"]
    if alpha == 0.01:
        assert s["n_small_sets"] == len(offsets)  # every calibrated cell has n < 99


def test_no_calibrated_cell_falls_back_to_all_scores() -> None:
    t, q_fn, query = _data(4, n=200)
    cal = CCDisc(alpha=0.05, bins=6, min_calib=400, max_calib=500).fit(t, q_fn, 0.9)
    eps, _ = scores(t, q_fn, 0.9)
    assert cal.summary()["n_calibrated"] == 0
    np.testing.assert_array_equal(cal.offsets(query), clipped_kth(eps, 0.05))
    tiny = CCDisc(alpha=0.01, bins=6, min_calib=400, max_calib=500).fit(
        t.subset(slice(0, 50)), q_fn, 0.9
    )
    assert tiny.summary()["fallback_small"] and tiny.summary()["n_small_sets"] == 1
    assert tiny.offsets(query).max() == scores(t.subset(slice(0, 50)), q_fn, 0.9)[0].max()


@pytest.mark.parametrize("aggregate", ["max", "mean"])
def test_tile_coding_matches_slow(aggregate: str) -> None:
    t, q_fn, query = _data(5, n=2000)
    cal = CCDisc(
        alpha=0.1,
        bins=3,
        min_calib=25,
        max_calib=60,
        discretiser="tile",
        n_tilings=3,
        tile_aggregate=aggregate,
    ).fit(t, q_fn, 0.99)
    eps, _ = scores(t, q_fn, 0.99)
    cell_of = _grid_cell_fn(t.obs, 3, (0.1, 0.9), n_tilings=3)
    offsets, fallback = _slow_fit(t.obs, t.actions, eps, 2, 0.1, 25, 60, cell_of)
    agg = max if aggregate == "max" else (lambda v: float(np.mean(v)))
    want, want_mask = _slow_offsets(query, 2, offsets, fallback, cell_of, agg)
    got, got_mask = cal.offsets_with_fallback(query)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    np.testing.assert_array_equal(got_mask, want_mask)


def test_tile_coding_with_one_tiling_is_the_grid() -> None:
    t, q_fn, query = _data(6)
    grid = CCDisc(alpha=0.1, bins=4, min_calib=20).fit(t, q_fn, 0.99)
    tile = CCDisc(alpha=0.1, bins=4, min_calib=20, discretiser="tile", n_tilings=1)
    np.testing.assert_array_equal(tile.fit(t, q_fn, 0.99).offsets(query), grid.offsets(query))


def _slow_tree(x, s, max_depth, min_leaf, criterion):
    """Recursive builder over index lists, same rule as TreePartition's docstring."""
    gstd = x.std(axis=0)
    gstd[gstd == 0] = 1.0
    leaves: list = []

    def split_of(idx):
        xs = x[idx]
        m = len(idx)
        if m < 2 * min_leaf:
            return None
        if criterion == "median":
            spread = xs.std(axis=0) / gstd
            for d in sorted(range(x.shape[1]), key=lambda d: (-spread[d], d)):
                thr = float(np.median(xs[:, d]))
                nl = sum(1 for v in xs[:, d] if v <= thr)
                if min(nl, m - nl) >= min_leaf:
                    return d, thr
            return None
        ss = s[idx]
        best, best_sse = None, float(np.sum((ss - ss.mean()) ** 2))
        for d in range(x.shape[1]):
            for thr in np.quantile(xs[:, d], np.linspace(0.1, 0.9, 9)):
                left = [i for i in range(m) if xs[i, d] <= thr]
                right = [i for i in range(m) if xs[i, d] > thr]
                if min(len(left), len(right)) < min_leaf:
                    continue
                sse = float(
                    np.sum((ss[left] - ss[left].mean()) ** 2)
                    + np.sum((ss[right] - ss[right].mean()) ** 2)
                )
                if sse < best_sse:
                    best, best_sse = (d, float(thr)), sse
        return best

    def build(idx, depth):
        sp = None if depth >= max_depth else split_of(idx)
        if sp is None:
            leaves.append(len(idx))
            return ("leaf", len(leaves) - 1)
        d, thr = sp
        left = build([i for i in idx if x[i, d] <= thr], depth + 1)
        right = build([i for i in idx if x[i, d] > thr], depth + 1)
        return ("node", d, thr, left, right)

    root = build(list(range(len(x))), 0)

    def leaf_of(v):
        node = root
        while node[0] == "node":
            node = node[3] if v[node[1]] <= node[2] else node[4]
        return node[1]

    return leaf_of, leaves


@pytest.mark.parametrize("criterion", ["median", "variance"])
def test_tree_matches_slow(criterion: str) -> None:
    t, q_fn, query = _data(7, n=1200, d=3)
    cal = CCDisc(
        alpha=0.1,
        min_calib=20,
        max_calib=100,
        discretiser="tree",
        max_depth=4,
        min_samples_leaf=40,
        tree_criterion=criterion,
    ).fit(t, q_fn, 0.99)
    eps, _ = scores(t, q_fn, 0.99)
    leaf_of, leaf_sizes = _slow_tree(t.obs.astype(np.float64), eps, 4, 40, criterion)
    assert min(leaf_sizes) >= 40 and len(leaf_sizes) > 2
    cell_of = lambda v: [leaf_of(np.asarray(v, np.float64))]  # noqa: E731
    offsets, fallback = _slow_fit(t.obs, t.actions, eps, 2, 0.1, 20, 100, cell_of)
    want, want_mask = _slow_offsets(query, 2, offsets, fallback, cell_of)
    got, got_mask = cal.offsets_with_fallback(query)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_mask, want_mask)


def test_reference_quantile_is_more_conservative() -> None:
    t, q_fn, query = _data(8)
    exact = CCDisc(alpha=0.1, bins=3, min_calib=30).fit(t, q_fn, 0.99)
    ref = CCDisc(alpha=0.1, bins=3, min_calib=30, quantile="reference").fit(t, q_fn, 0.99)
    assert np.all(ref.offsets(query) >= exact.offsets(query))
    assert np.any(ref.offsets(query) > exact.offsets(query))


def test_lunarlander_sized_grid_stores_visited_cells_only() -> None:
    rng = np.random.default_rng(9)
    t = random_transitions(10_000, 8, 4, rng)
    cal = CCDisc(alpha=0.01, bins=6).fit(t, mlp_q(8, 4), 0.99)
    s = cal.summary()
    assert s["n_cells_visited"] <= 10_000
    assert s["memory_bytes"] < 100 * s["n_cells_visited"] + 10_000  # vs 6**8 * 4 dense cells
    off, mask = cal.offsets_with_fallback(rng.standard_normal((500, 8)))
    assert off.shape == (500, 4) and mask.mean() > 0.9
    assert isinstance(cal, Calibrator)


def test_degenerate_dimension_is_handled() -> None:
    t, q_fn, query = _data(10)
    arrays = t.to_arrays()
    arrays["obs"] = arrays["obs"].copy()
    arrays["obs"][:, 1] = 0.5  # constant dimension: hi == lo
    t2 = type(t)(**arrays)
    cal = CCDisc(alpha=0.1, bins=3, min_calib=10).fit(t2, q_fn, 0.99)
    q = np.column_stack([query[:, 0], np.where(query[:, 1] > 0, 0.7, 0.5)])
    codes = cal.state_codes(q)
    bins1 = (codes[:, 0] // 3) % 3
    np.testing.assert_array_equal(bins1, np.where(q[:, 1] > 0.5, 2, 0))


def test_misuse_errors() -> None:
    t, q_fn, query = _data(11, n=300)
    with pytest.raises(RuntimeError, match="not fitted"):
        CCDisc().offsets(query)
    with pytest.raises(ValueError, match="alpha"):
        CCDisc(alpha=1.0)
    with pytest.raises(ValueError, match="bins"):
        CCDisc(bins=0)
    with pytest.raises(ValueError, match="min_calib"):
        CCDisc(min_calib=600, max_calib=500)
    for kwargs, name in [
        ({"discretiser": "hex"}, "discretiser"),
        ({"score": "abs"}, "score"),
        ({"target": "lambda"}, "target"),
        ({"quantile": "linear"}, "quantile"),
        ({"discretiser": "tile", "tile_aggregate": "min"}, "aggregate"),
        ({"discretiser": "tree", "tree_criterion": "gini"}, "criterion"),
        ({"quantiles": (0.9, 0.1)}, "quantiles"),
        ({"bins": 1001}, "bins"),
        ({"discretiser": "grid", "tree_criterion": "gini"}, "tree_criterion"),  # checked anyway
        ({"discretiser": "tree", "n_tilings": 0}, "n_tilings"),
    ]:
        with pytest.raises(ValueError, match=name):
            CCDisc(**kwargs)
    cal = CCDisc(alpha=0.1, min_calib=5).fit(t, q_fn, 0.99)
    with pytest.raises(ValueError, match=r"obs must have shape \(B, 2\)"):
        cal.offsets(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="int64"):
        CCDisc(bins=100).fit(
            random_transitions(50, 10, 2, np.random.default_rng(0)), mlp_q(10, 2), 0.9
        )
