"""Batched dynamics == gymnasium's single envs, step for step, bit for bit."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from ccalib.envs import PARAMETERS, TIME_LIMITS, make_env, make_sim

NUMPY_ENVS = ["CartPole-v1", "MountainCar-v0", "Acrobot-v1"]


def _random_params(env_id: str, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random values of every shiftable parameter, inside the valid ranges."""
    out = {}
    for name, spec in PARAMETERS[env_id].items():
        hi = spec.high if np.isfinite(spec.high) else 3 * spec.nominal
        out[name] = rng.uniform(spec.low + 1e-3 * (hi - spec.low), hi, n)
    return out


def _single_envs(env_id, physics, params, seeds):
    envs, first = [], []
    for j, s in enumerate(seeds):
        env = make_env(env_id, physics=physics, **{k: float(v[j]) for k, v in params.items()})
        first.append(env.reset(seed=int(s))[0])
        envs.append(env)
    return envs, np.stack(first)


def _compare(sim, envs, action_table, params_note=""):
    """Step sim and the single envs with action_table[episode, t]; assert exact equality.
    Returns per-episode (length, terminated, truncated)."""
    t = 0
    record = {}
    own_step = np.zeros(action_table.shape[0], dtype=np.int64)  # each episode's own clock
    while not sim.finished:
        ids = sim.ids
        a = action_table[ids, own_step[ids]]
        own_step[ids] += 1
        next_obs, rewards, term, trunc = sim.step(a)
        for row, j in enumerate(ids):
            obs, r, te, tr, _ = envs[j].step(int(a[row]))
            assert obs.dtype == np.float32 and next_obs.dtype == np.float32
            assert np.array_equal(obs, next_obs[row]), (params_note, j, t, obs, next_obs[row])
            assert r == rewards[row] and te == term[row] and tr == trunc[row], (j, t)
            if te or tr:
                record[int(j)] = (int(own_step[j]), bool(te), bool(tr))
        sim.retire(term | trunc)
        t += 1
    return record


@pytest.mark.parametrize("physics", ["consistent", "reference"])
@pytest.mark.parametrize("env_id", NUMPY_ENVS)
def test_batched_matches_gymnasium_random_actions_and_params(env_id, physics):
    rng = np.random.default_rng(zlib.crc32(f"{env_id}/{physics}".encode()))
    n = 12
    seeds = rng.integers(0, 2**31, n)
    params = _random_params(env_id, n, rng)
    sim = make_sim(env_id, physics)
    first = sim.reset(seeds, **params)
    envs, gym_first = _single_envs(env_id, physics, params, seeds)
    np.testing.assert_array_equal(first, gym_first)
    actions = rng.integers(0, sim.n_actions, (n, TIME_LIMITS[env_id]))
    record = _compare(sim, envs, actions, env_id)
    assert len(record) == n  # every episode ended, in agreement with gymnasium
    if env_id != "CartPole-v1":
        # random actions rarely solve MountainCar / Acrobot: time-limit truncations happen
        assert any(tr for _, _, tr in record.values())


@pytest.mark.parametrize("physics", ["consistent", "reference"])
def test_cartpole_long_episode_truncates_at_500(physics):
    """A balancing controller keeps nominal CartPole up to the 500-step limit."""
    seeds = np.array([0, 1, 2])
    sim = make_sim("CartPole-v1", physics)
    obs = sim.reset(seeds)
    envs, _ = _single_envs("CartPole-v1", physics, {}, seeds)
    steps = 0
    while not sim.finished:
        a = (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)
        obs, r, te, tr = sim.step(a)
        for row, j in enumerate(sim.ids):
            g = envs[j].step(int(a[row]))
            assert np.array_equal(g[0], obs[row]) and g[2:4] == (te[row], tr[row])
        steps += 1
        sim.retire(te | tr)
        obs = sim.obs
    assert steps == 500 and tr.all() and not te.any()


@pytest.mark.parametrize("env_id", NUMPY_ENVS)
def test_reset_reproduces_gymnasium_initial_states(env_id):
    # thousands of seeds: a last-bit difference in the first observation shows up ~1 in 10^4
    seeds = np.arange(3000) * 7919
    obs = make_sim(env_id).reset(seeds)
    env = make_env(env_id)
    for s, o in zip(seeds, obs, strict=True):
        np.testing.assert_array_equal(env.reset(seed=int(s))[0], o)


@pytest.mark.parametrize("env_id", NUMPY_ENVS)
def test_capacity_queue_runs_every_episode_in_order(env_id):
    rng = np.random.default_rng(5)
    seeds = rng.integers(0, 1000, 7)
    sim = make_sim(env_id)
    sim.begin(seeds, capacity=3)
    assert sim.ids.tolist() == [0, 1, 2]
    envs, _ = _single_envs(env_id, "consistent", {}, seeds)
    record = _compare(sim, envs, rng.integers(0, sim.n_actions, (7, TIME_LIMITS[env_id])))
    assert sorted(record) == list(range(7))


def test_lunarlander_vector_sim_matches_single_env():
    rng = np.random.default_rng(2)
    seeds = np.array([11, 12, 13])
    params = {
        "gravity": np.array([-12.0, -4.0, -19.5]),
        "main_engine_power": np.array([13, 9, 20.0]),
    }
    with make_sim("LunarLander-v3") as sim:
        sim.begin(seeds, params, capacity=2)  # the third episode reuses a finished sub-env
        envs, first = _single_envs("LunarLander-v3", "consistent", params, seeds)
        np.testing.assert_array_equal(sim.obs, first[:2])
        record = _compare(sim, envs, rng.integers(0, 4, (3, 1000)))
    assert sorted(record) == [0, 1, 2]


def test_bad_actions_and_seeds():
    sim = make_sim("CartPole-v1")
    sim.reset(np.array([0, 1]))
    with pytest.raises(ValueError, match=r"actions must lie in \[0, 1\]"):
        sim.step(np.array([0, 2]))
    with pytest.raises(ValueError, match=r"\(2,\) integer"):
        sim.step(np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="seeds"):
        sim.reset(np.array([-1]))
    with pytest.raises(ValueError, match="length"):
        sim.reset(np.array([0, 1]), length=np.array([0.5, 9.0]))
    with pytest.raises(ValueError, match="physics"):
        make_sim("CartPole-v1", physics="euler")
