"""CC-DISC's fast lookup == a straightforward per-state, per-action one, on random data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccalib.calibration import CCDisc, Transitions


def random_transitions(n: int, obs_dim: int, n_actions: int, rng: np.random.Generator):
    """Random transitions; dimension 1 is constant (a degenerate grid dimension)."""
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    obs[:, 1] = 0.25
    return Transitions(
        obs=obs,
        actions=rng.integers(0, n_actions, n),
        rewards=rng.normal(size=n),
        next_obs=np.roll(obs, -1, axis=0),
        terminated=rng.random(n) < 0.05,
        truncated=np.zeros(n, dtype=bool),
    )


def linear_q(obs_dim: int, n_actions: int):
    w = np.random.default_rng(3).normal(size=(obs_dim, n_actions))
    return lambda obs: np.asarray(obs, dtype=np.float64) @ w


def reference_codes(cal: CCDisc, x: np.ndarray) -> list[list[int]]:
    """State codes per state and tiling, one Python float operation at a time."""
    disc = cal._disc
    if cal.discretiser == "tree":
        out = []
        for row in x.tolist():
            node = 0
            while disc.feature[node] >= 0:
                go_left = row[disc.feature[node]] <= disc.threshold[node]
                node = disc.left[node] if go_left else disc.right[node]
            out.append([int(disc.leaf[node])])
        return out
    base = disc.bins + (cal.discretiser == "tile")
    out = []
    for row in x.tolist():
        codes = []
        for j in range(disc.n_tilings):
            top = disc.bins - 1 + (j > 0)
            code = 0
            for d, (v, lo, hi) in enumerate(
                zip(row, disc.lo.tolist(), disc.hi.tolist(), strict=True)
            ):
                z = (
                    (float(disc.bins) if v > lo else 0.0)
                    if hi <= lo
                    else (v - lo) / (hi - lo) * disc.bins
                )
                b = min(max(math.floor(z + j / disc.n_tilings), 0), top)
                code += b * base**d
            codes.append(code + j * disc.n_codes)
        out.append(codes)
    return out


def reference_offsets(cal: CCDisc, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per state and action: the calibrated cells' offsets in a dict, fallback elsewhere."""
    table = {
        int(k): float(v)
        for k, v, c in zip(cal.cell_keys_, cal.cell_offset_, cal.cell_calibrated_, strict=True)
        if c
    }
    offsets = np.empty((x.shape[0], cal.n_actions))
    miss = np.empty((x.shape[0], cal.n_actions), dtype=bool)
    for i, codes in enumerate(reference_codes(cal, x)):
        for a in range(cal.n_actions):
            keys = [c * cal.n_actions + a for c in codes]
            values = np.array([table.get(k, cal.fallback_) for k in keys])
            agg = values.max() if cal.tile_aggregate == "max" else values.mean()
            offsets[i, a] = agg if len(keys) > 1 else values[0]
            miss[i, a] = any(k not in table for k in keys)
    return offsets, miss


CASES = [
    # (obs_dim, discretiser options): 4**4 codes x 3 actions: a dense table, the others sparse
    (4, {"discretiser": "grid"}),
    (8, {"discretiser": "grid", "min_calib": 2, "bins": 5}),
    (3, {"discretiser": "tile", "tile_aggregate": "max"}),
    (8, {"discretiser": "tile", "tile_aggregate": "mean", "n_tilings": 3, "min_calib": 2}),
    (4, {"discretiser": "tree", "tree_criterion": "median"}),
    (6, {"discretiser": "tree", "tree_criterion": "variance", "max_depth": 4}),
]


@pytest.mark.parametrize(("obs_dim", "options"), CASES)
def test_fast_lookup_equals_straightforward_lookup(obs_dim, options):
    rng = np.random.default_rng(obs_dim)
    n_actions = 3
    t = random_transitions(3000, obs_dim, n_actions, rng)
    cal = CCDisc(
        **{
            "alpha": 0.1,
            "bins": 4,
            "min_calib": 12,
            "max_calib": 40,
            "min_samples_leaf": 20,
            **options,
        }
    )
    cal.fit(t, linear_q(obs_dim, n_actions), 0.99)
    assert cal.cell_calibrated_.any()
    query = np.concatenate([t.obs[:200], 3 * rng.normal(size=(200, obs_dim))]).astype(np.float32)
    query[::7, 1] = [-1.0, 0.25, 2.0] * (query[::7].shape[0] // 3) + [0.25] * (
        query[::7].shape[0] % 3
    )
    want, want_miss = reference_offsets(cal, query)
    for q in (query, query.astype(np.float64)):
        got, got_miss = cal.offsets_with_fallback(q)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_miss, want_miss)
        assert cal.state_codes(q).tolist() == reference_codes(cal, q.astype(np.float64))
    assert want_miss.any() and (want != cal.fallback_).any()  # both kinds of look-up occur


@pytest.mark.parametrize(("obs_dim", "bins", "min_calib"), [(4, 4, 12), (8, 5, 2)])
def test_compiled_grid_lookup_equals_the_code_tables(obs_dim, bins, min_calib):
    """The grid's compiled pass against state codes + the lookup tables, NaN, infinities and a
    degenerate dimension included (dense table at 4 dims, sparse at 8)."""
    rng = np.random.default_rng(10 + obs_dim)
    t = random_transitions(3000, obs_dim, 3, rng)
    t.obs[:, 2] = 0.5  # degenerate: lo == hi
    cal = CCDisc(alpha=0.1, bins=bins, min_calib=min_calib, max_calib=40)
    cal.fit(t, linear_q(obs_dim, 3), 0.99)
    query = np.concatenate([t.obs[:300], 3 * rng.normal(size=(300, obs_dim))])
    query[::11, 0] = np.nan
    query[::13, 2] = np.nan  # NaN in the degenerate dimension: bin 0, as the grid codes it
    query[::17, 1] = np.inf
    query[::19, 3] = -np.inf
    query[::23, 2] = 0.75
    for q in (query, query.astype(np.float32)):
        got = cal.offsets_with_fallback(q)
        with np.errstate(invalid="ignore"):  # the codes of NaN states: cast to int64's minimum
            rows_q = cal._lookup_rows(cal.state_codes(q).T)[0]
        np.testing.assert_array_equal(got[0], np.take(cal._lookup_values, rows_q, 0))
        np.testing.assert_array_equal(got[1], np.take(cal._lookup_miss, rows_q, 0))
    assert (~got[1]).any() and got[1].any()
