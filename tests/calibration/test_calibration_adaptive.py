"""AdaptiveCCDisc (thesis §5.3.5) against a slow per-(group, cell) dict implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from calibration_synth import mlp_q, random_transitions

from ccalib.calibration import AdaptiveCalibrator, AdaptiveCCDisc, CCDisc


def _fitted(seed: int = 0, **kwargs) -> AdaptiveCCDisc:
    rng = np.random.default_rng(seed)
    kw = {"alpha": 0.1, "bins": 3, "min_calib": 30, **kwargs}
    return AdaptiveCCDisc(**kw).fit(random_transitions(800, 2, 2, rng), mlp_q(2, 2), 0.99)


def test_start_equals_static_offsets() -> None:
    cal = _fitted()
    static = CCDisc(alpha=0.1, bins=3, min_calib=30).fit(
        random_transitions(800, 2, 2, np.random.default_rng(0)), mlp_q(2, 2), 0.99
    )
    obs = np.random.default_rng(1).standard_normal((50, 2)) * 2
    state = cal.start(3)
    for g in range(3):
        off, mask = cal.online_offsets(state, obs, np.full(50, g))
        want, want_mask = static.offsets_with_fallback(obs)
        np.testing.assert_array_equal(off, want)
        np.testing.assert_array_equal(mask, want_mask)
    assert isinstance(cal, AdaptiveCalibrator)


def test_updates_match_slow_loop() -> None:
    cal = _fitted(eta=0.05)
    rng = np.random.default_rng(2)
    n_groups, batch, steps = 3, 40, 30
    state = cal.start(n_groups)
    fitted = {int(k): float(v) for k, v in zip(cal.cell_keys_, cal.cell_offset_, strict=True)}
    slow: dict = {}
    visits: dict = {}
    for _ in range(steps):
        obs = rng.standard_normal((batch, 2)) * 1.5  # some unseen cells too
        actions = rng.integers(0, 2, batch)
        groups = rng.integers(0, n_groups, batch)
        q = rng.standard_normal(batch)
        y = q + rng.standard_normal(batch)
        keys = cal.cell_keys(obs, actions)[:, 0]
        snapshot = dict(slow)
        for i in range(batch):
            cell = (int(groups[i]), int(keys[i]))
            d_old = snapshot.get(cell, fitted.get(cell[1], cal.fallback_))
            miss = float(y[i] < q[i] - d_old)
            v = visits.get(cell, 0)
            slow[cell] = slow.get(cell, d_old) + 0.05 / math.sqrt(v + 1) * (miss - 0.1)
            visits[cell] = v + 1
        cal.update(state, obs, actions, q, y, groups)
    probe = rng.standard_normal((200, 2)) * 1.5
    for g in range(n_groups):
        off, _ = cal.online_offsets(state, probe, np.full(200, g))
        for b in range(200):
            for a in range(2):
                key = int(cal.cell_keys(probe[b : b + 1], np.array([a]))[0, 0])
                want = slow.get((g, key), fitted.get(key, cal.fallback_))
                assert off[b, a] == pytest.approx(want, abs=1e-12)


def test_groups_are_independent_and_start_resets() -> None:
    cal = _fitted()
    obs = np.zeros((4, 2))
    state = cal.start(2)
    before = cal.online_offsets(state, obs, np.zeros(4, int))[0]
    for _ in range(20):  # always miss -> delta grows in group 0 only
        cal.update(state, obs, np.zeros(4, int), np.ones(4), np.full(4, -100.0), np.zeros(4, int))
    after0 = cal.online_offsets(state, obs, np.zeros(4, int))[0]
    after1 = cal.online_offsets(state, obs, np.ones(4, int))[0]
    assert np.all(after0[:, 0] > before[:, 0]) and np.array_equal(after1, before)
    np.testing.assert_array_equal(
        cal.online_offsets(cal.start(2), obs, np.zeros(4, int))[0], before
    )


def test_adaptive_errors() -> None:
    with pytest.raises(ValueError, match="tile"):
        AdaptiveCCDisc(discretiser="tile")
    with pytest.raises(ValueError, match="eta"):
        AdaptiveCCDisc(eta=0.0)
    cal = _fitted()
    with pytest.raises(ValueError, match="groups"):
        cal.online_offsets(cal.start(2), np.zeros((3, 2)), np.array([0, 1, 2]))
    with pytest.raises(RuntimeError, match="not fitted"):
        AdaptiveCCDisc().start(1)
