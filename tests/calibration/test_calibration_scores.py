"""TD / MC targets and scores against explicit per-transition loops."""

from __future__ import annotations

import numpy as np
import pytest
from calibration_synth import mlp_q, random_transitions

from ccalib.calibration import Transitions, mc_targets, scores, td_targets


def _loop_td(t: Transitions, q_fn, gamma: float, trunc_terminal: bool) -> np.ndarray:
    out = np.empty(len(t))
    for i in range(len(t)):
        done = t.terminated[i] or (trunc_terminal and t.truncated[i])
        nxt = 0.0 if done else float(np.max(q_fn(t.next_obs[i : i + 1])[0]))
        out[i] = t.rewards[i] + gamma * nxt
    return out


@pytest.mark.parametrize("trunc_terminal", [False, True])
def test_td_targets_match_loop(trunc_terminal: bool) -> None:
    rng = np.random.default_rng(0)
    t = random_transitions(203, 3, 2, rng)
    q_fn = mlp_q(3, 2)
    got = td_targets(t, q_fn, 0.97, truncation_as_terminal=trunc_terminal)
    np.testing.assert_allclose(got, _loop_td(t, q_fn, 0.97, trunc_terminal), rtol=1e-12)


def test_truncation_bootstraps_by_default() -> None:
    rng = np.random.default_rng(1)
    t = random_transitions(100, 2, 3, rng, episode_len=10)
    q_fn = mlp_q(2, 3)
    a = td_targets(t, q_fn, 0.9)
    b = td_targets(t, q_fn, 0.9, truncation_as_terminal=True)
    assert t.truncated.any()
    assert np.all(a[~t.truncated] == b[~t.truncated])
    np.testing.assert_allclose(b[t.truncated], t.rewards[t.truncated])
    assert np.all(a[t.truncated] != b[t.truncated])


def test_mc_targets_backward_and_drop_incomplete() -> None:
    rng = np.random.default_rng(2)
    t = random_transitions(107, 2, 2, rng, episode_len=20)  # last 7 steps: incomplete
    gamma = 0.95
    got, valid = mc_targets(t, gamma)
    assert not valid[100:].any() and valid[:100].all()
    assert np.isnan(got[100:]).all()
    for ep in range(5):
        r = t.rewards[ep * 20 : (ep + 1) * 20]
        for j in range(20):
            expected = sum(gamma**m * r[j + m] for m in range(20 - j))
            np.testing.assert_allclose(got[ep * 20 + j], expected, rtol=1e-12)


def test_mc_truncated_end_uses_observed_return() -> None:
    t = Transitions(
        obs=np.zeros((3, 1)),
        actions=np.zeros(3, int),
        rewards=np.array([1.0, 2.0, 4.0]),
        next_obs=np.zeros((3, 1)),
        terminated=np.zeros(3, bool),
        truncated=np.array([False, False, True]),
    )
    got, valid = mc_targets(t, 0.5)
    assert valid.all()
    np.testing.assert_allclose(got, [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4.0])


def test_signed_unsigned_scores() -> None:
    rng = np.random.default_rng(3)
    t = random_transitions(150, 4, 3, rng)
    q_fn = mlp_q(4, 3)
    y = td_targets(t, q_fn, 0.99)
    q = q_fn(t.obs)[np.arange(len(t)), t.actions]
    s, valid = scores(t, q_fn, 0.99)
    u, _ = scores(t, q_fn, 0.99, score="unsigned")
    assert valid.all()
    np.testing.assert_allclose(s, q - y, rtol=1e-12)
    np.testing.assert_allclose(u, np.abs(q - y), rtol=1e-12)
    m, mvalid = scores(t, q_fn, 0.99, target="mc")
    g, gvalid = mc_targets(t, 0.99)
    np.testing.assert_array_equal(mvalid, gvalid)
    np.testing.assert_allclose(m[mvalid], q[mvalid] - g[mvalid], rtol=1e-12)


def test_score_errors() -> None:
    rng = np.random.default_rng(4)
    t = random_transitions(30, 2, 2, rng)
    q_fn = mlp_q(2, 2)
    with pytest.raises(ValueError, match="score"):
        scores(t, q_fn, 0.9, score="absolute")
    with pytest.raises(ValueError, match="target"):
        scores(t, q_fn, 0.9, target="lambda")
    with pytest.raises(ValueError, match="gamma"):
        td_targets(t, q_fn, 1.5)
    with pytest.raises(ValueError, match="n_actions"):
        scores(t, mlp_q(2, 1), 0.9)  # actions 0..1 but Q has one column
    with pytest.raises(ValueError, match="q_fn must return"):
        td_targets(t, lambda o: np.zeros(len(o)), 0.9)
    with pytest.raises(ValueError, match="empty"):
        Transitions(
            obs=np.zeros((0, 2)),
            actions=np.zeros(0),
            rewards=np.zeros(0),
            next_obs=np.zeros((0, 2)),
            terminated=np.zeros(0, bool),
            truncated=np.zeros(0, bool),
        )
