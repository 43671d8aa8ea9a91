"""coverage(): per-cell occupancy and coverage vs a direct computation; Beta reference."""

from __future__ import annotations

import math

import numpy as np
from calibration_synth import exact_k, mlp_q, random_transitions

from ccalib.calibration import CCNN, CCDisc, beta_reference, coverage, td_targets


def test_coverage_report_matches_direct_computation() -> None:
    rng = np.random.default_rng(0)
    q_fn = mlp_q(2, 2)
    cal = CCDisc(alpha=0.1, bins=3, min_calib=20).fit(random_transitions(800, 2, 2, rng), q_fn, 0.9)
    fresh = random_transitions(500, 2, 2, rng)
    rep = coverage(cal, fresh, q_fn, 0.9)
    rows = np.arange(len(fresh))
    y = td_targets(fresh, q_fn, 0.9)
    lower = q_fn(fresh.obs)[rows, fresh.actions] - cal.offsets(fresh.obs)[rows, fresh.actions]
    covered = y >= lower
    assert rep.overall == covered.mean() and rep.n == 500
    keys = cal.cell_keys(fresh.obs, fresh.actions)[:, 0]
    for key, visits, cov, n_cal in zip(
        rep.cell_keys, rep.cell_visits, rep.cell_coverage, rep.cell_n_calib, strict=True
    ):
        sel = keys == key
        assert visits == sel.sum() and cov == covered[sel].mean()
        stored = cal.cell_keys_ == key
        assert n_cal == (cal.cell_n_[stored][0] if stored.any() else 0)
    assert rep.cell_visits.sum() == 500
    assert set(rep.to_dict()) >= {"coverage", "n", "fallback_fraction"}


def test_coverage_of_ccnn_has_no_cells() -> None:
    rng = np.random.default_rng(1)
    q_fn = mlp_q(3, 2)
    nn = CCNN(alpha=0.1, k=10).fit(random_transitions(400, 3, 2, rng), q_fn, 0.9)
    rep = coverage(nn, random_transitions(200, 3, 2, rng), q_fn, 0.9)
    assert 0.0 <= rep.overall <= 1.0 and rep.cell_keys.size == 0


def test_beta_reference() -> None:
    for n, alpha in [(50, 0.1), (200, 0.01), (10, 0.01)]:
        k = min(exact_k(n, alpha), n)
        b = beta_reference(n, alpha)
        assert math.isclose(b.mean(), k / (n + 1))
        assert b.args == (k, n + 1 - k)
