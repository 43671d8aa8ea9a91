"""The LunarLander engine's episodes == plain ``gymnasium.make`` episodes, return for return."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ccalib.envs import make_env, make_sim
from ccalib.envs.sim_lunarlander import lander_step
from ccalib.evaluation import evaluate, greedy, paired_seeds


def linear_q(obs: np.ndarray) -> np.ndarray:
    """A fixed linear 'Q-function': (B, 8) float32 -> (B, 4) float64."""
    w = np.random.default_rng(7).normal(size=(8, 4))
    return np.asarray(obs, dtype=np.float64) @ w


POLICY = greedy(linear_q)


def plain_return(seed: int, max_steps: int, **kwargs: float | bool) -> tuple[float, int, bool]:
    """One episode of ``gymnasium.make("LunarLander-v3", **kwargs)``: return, length, truncated."""
    env = gym.make("LunarLander-v3", max_episode_steps=max_steps, **kwargs)
    obs, _ = env.reset(seed=seed)
    total, steps, done, truncated = 0.0, 0, False, False
    while not done:
        action = int(POLICY(obs[None])[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        steps += 1
        done = terminated or truncated
    env.close()
    return total, steps, bool(truncated)


def engine_returns(
    seeds: np.ndarray, params: dict[str, np.ndarray], capacity: int, max_steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,) returns, lengths and truncation flags of the engine's episodes, as evaluate sums."""
    returns = np.zeros(seeds.shape[0])
    lengths = np.zeros(seeds.shape[0], dtype=np.int64)
    truncs = np.zeros(seeds.shape[0], dtype=bool)
    with make_sim("LunarLander-v3") as sim:
        sim.max_steps = max_steps
        sim.begin(seeds, params, capacity=capacity)
        while not sim.finished:
            ids = sim.ids
            _, rewards, terminated, truncated = sim.step(POLICY(sim.obs))
            returns[ids] += rewards
            lengths[ids] += 1
            truncs[ids] = truncated
            sim.retire(terminated | truncated)
    return returns, lengths, truncs


@pytest.mark.parametrize("max_steps", [1000, 45])
def test_episode_returns_equal_plain_gymnasium(max_steps):
    """Shifted gravities, wind, queue refills (capacity < N), and time-limit truncation."""
    gravities = np.array([-10.0, -4.5, -11.5, -2.0, -7.25, -10.0, -1.0])
    wind = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 6.0, 0.0])
    seeds = np.arange(100, 100 + gravities.shape[0])
    returns, lengths, truncs = engine_returns(
        seeds, {"gravity": gravities, "wind_power": wind}, capacity=3, max_steps=max_steps
    )
    for j, seed in enumerate(seeds.tolist()):
        kwargs: dict[str, float | bool] = {"gravity": float(gravities[j])}
        if wind[j] > 0:
            kwargs.update(enable_wind=True, wind_power=float(wind[j]), turbulence_power=0.0)
        expected = plain_return(seed, max_steps, **kwargs)
        assert (returns[j], lengths[j], truncs[j]) == expected, (j, seed)
    if max_steps == 45:
        assert truncs.all() and (lengths == 45).all()


def test_evaluate_returns_equal_plain_gymnasium():
    """The public evaluation path: paired seeds, a gravity grid, episode by episode."""
    grid, episodes = [-11.0, -3.5], 2
    returns = evaluate(POLICY, "LunarLander-v3", "gravity", grid, episodes, seed=4)
    seeds = paired_seeds(4, len(grid), episodes)
    for v, g in enumerate(grid):
        for i in range(episodes):
            expected, _, _ = plain_return(int(seeds[v * episodes + i]), 1000, gravity=g)
            assert returns[v, i] == expected


def test_idle_sub_envs_are_not_stepped():
    """Once the queue is empty only live episodes are stepped: rows shrink to the live ones."""
    with make_sim("LunarLander-v3") as sim:
        sim.begin(np.array([1, 2, 3]), capacity=3)
        rows = []
        while not sim.finished:
            rows.append(sim.ids.shape[0])
            _, _, terminated, truncated = sim.step(POLICY(sim.obs))
            sim.retire(terminated | truncated)
    assert rows[0] == 3 and rows[-1] == 1 and rows == sorted(rows, reverse=True)


STEP_CASES = {  # shift parameters of make_env; every action is drawn, so every branch runs
    "nominal": {},
    "gravity": {"gravity": -11.5},
    "weak gravity": {"gravity": -1.0},
    "engines": {"main_engine_power": 20.0, "side_engine_power": 1.7},
    "wind": {"wind_power": 12.0, "turbulence_power": 1.5},
}


@pytest.mark.parametrize("case", sorted(STEP_CASES))
def test_lander_step_equals_gymnasium_step_bit_for_bit(case):
    """``lander_step`` on an unwrapped env == ``make_env(...).step`` (its wrappers and engine
    powers included): every observation's bytes, reward and termination flag, step by step,
    over uniformly random actions until each episode ends."""
    params = STEP_CASES[case]
    reference = make_env("LunarLander-v3", **params)
    lean = make_env("LunarLander-v3", **params)
    main = lean.get_wrapper_attr("main_engine_power")
    side = lean.get_wrapper_attr("side_engine_power")
    obs = np.zeros(8, dtype=np.float32)
    rng = np.random.default_rng(3)
    steps = 0
    for seed in range(20, 40):
        expected, _ = reference.reset(seed=seed)
        got, _ = lean.reset(seed=seed)
        assert got.tobytes() == expected.tobytes()
        done = False
        while not done:
            action = int(rng.integers(4))
            expected, reward, terminated, truncated, _ = reference.step(action)
            got_reward, got_terminated = lander_step(lean.unwrapped, action, main, side, obs)
            assert obs.tobytes() == expected.tobytes(), (seed, steps)
            assert (got_reward, got_terminated) == (reward, terminated), (seed, steps)
            done = terminated or truncated
            steps += 1
    assert steps > 800  # whole episodes, not a few steps
    reference.close()
    lean.close()
