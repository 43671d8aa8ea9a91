"""collect_transitions: greedy calibration rollouts on the batched dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from ccalib.calibration.collect import collect_transitions
from ccalib.envs import episode_seed, make_env


def balance(obs):
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def pump(obs):
    """MountainCar: push along the velocity (reaches the goal from most starts)."""
    return np.where(obs[:, 1] >= 0, 2, 0).astype(np.int64)


def slow_rollout(policy, env_id, n, seed, **params):
    """Reference: single gymnasium env, one episode after another from episode_seed(seed, j)."""
    rows, j = [], 0
    while len(rows) < n:
        env = make_env(env_id, **params)
        obs, _ = env.reset(seed=episode_seed(seed, j))
        done = False
        while not done and len(rows) < n:
            a = int(policy(obs[None])[0])
            nxt, r, te, tr, _ = env.step(a)
            rows.append((obs, a, r, nxt, te, tr, j))
            obs, done = nxt, te or tr
        j += 1
    return [np.array(c) for c in zip(*rows, strict=True)]


@pytest.mark.parametrize(
    ("env_id", "policy", "params"),
    [
        ("CartPole-v1", balance, {"length": 0.2}),
        ("MountainCar-v0", pump, {}),
        ("Acrobot-v1", lambda o: (o[:, 4] > 0).astype(np.int64) * 2, {"LINK_LENGTH_1": 1.3}),
    ],
)
@pytest.mark.parametrize("n_envs", [1, 5])
def test_matches_slow_single_env_rollout(env_id, policy, params, n_envs):
    n = 700
    t = collect_transitions(policy, env_id, n, seed=4, n_envs=n_envs, **params)
    obs, act, rew, nxt, te, tr, ep = slow_rollout(policy, env_id, n, 4, **params)
    assert len(t) == n
    np.testing.assert_array_equal(t.obs, obs)
    np.testing.assert_array_equal(t.actions, act)
    np.testing.assert_array_equal(t.rewards, rew)
    np.testing.assert_array_equal(t.next_obs, nxt)
    np.testing.assert_array_equal(t.terminated, te)
    np.testing.assert_array_equal(t.truncated, tr)
    np.testing.assert_array_equal(t.episode_ids, ep)


def test_contiguity_truncation_and_trailing_episode():
    # always pushing right never reaches the MountainCar goal: every episode is cut at 200
    t = collect_transitions(lambda o: np.full(len(o), 2), "MountainCar-v0", 650, seed=0)
    assert len(t) == 650
    assert np.all(np.diff(t.episode_ids) >= 0)  # contiguous, in start order
    ends = np.flatnonzero(t.truncated)
    np.testing.assert_array_equal(ends, [199, 399, 599])
    assert not t.terminated.any()
    # the trailing 50 transitions are a partial episode with neither flag at its end
    assert (t.episode_ids[600:] == 3).all() and not (t.truncated[-1] or t.terminated[-1])
    # within an episode, next_obs of a step is the obs of the following step
    same = t.episode_ids[1:] == t.episode_ids[:-1]
    np.testing.assert_array_equal(t.next_obs[:-1][same], t.obs[1:][same])


def test_q_fn_is_acted_on_greedily_and_deterministic():
    w = np.random.default_rng(0).normal(size=(4, 2))

    def q_fn(obs):
        return obs.astype(np.float64) @ w

    a = collect_transitions(q_fn, "CartPole-v1", 300, seed=1)
    b = collect_transitions(lambda o: q_fn(o).argmax(axis=1), "CartPole-v1", 300, seed=1)
    c = collect_transitions(q_fn, "CartPole-v1", 300, seed=2)
    for name, x in a.to_arrays().items():
        np.testing.assert_array_equal(x, b.to_arrays()[name])
    assert not np.array_equal(a.obs, c.obs)
    np.testing.assert_array_equal(a.actions, q_fn(a.obs).argmax(axis=1))


def test_lunarlander_collect():
    t = collect_transitions(
        lambda o: np.zeros(len(o), np.int64), "LunarLander-v3", 120, 0, gravity=-12.0
    )
    assert len(t) == 120 and t.obs.shape == (120, 8)
    np.testing.assert_array_equal(t.episode_ids, np.sort(t.episode_ids))


def test_bad_input():
    with pytest.raises(ValueError, match="n=0"):
        collect_transitions(balance, "CartPole-v1", 0, 0)
    with pytest.raises(ValueError, match="n_envs"):
        collect_transitions(balance, "CartPole-v1", 10, 0, n_envs=0)
    with pytest.raises(ValueError, match="policy_or_q_fn must return"):
        collect_transitions(lambda o: o[:, 0], "CartPole-v1", 10, 0)
    with pytest.raises(ValueError, match="length"):
        collect_transitions(balance, "CartPole-v1", 10, 0, length=-2.0)
