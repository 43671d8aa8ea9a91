"""ccalib.envs.custom / sim_gym and ccalib.agents.imported on a gymnasium env that is none of
the four (tests/byo_env.py)."""

from __future__ import annotations

import io

import byo_env
import gymnasium as gym
import numpy as np
import pytest

from ccalib.agents.imported import check_model_spaces, load_imported, model_info
from ccalib.envs import GymEnv, check_gym_env, check_gym_shift, env_ref, make_sim
from ccalib.evaluation import evaluate, paired_seeds

ATTR = GymEnv(byo_env.ENV_ID, module="byo_env")
KWARG = GymEnv(byo_env.ENV_ID, module="byo_env", shift="kwarg")


def _always_right(obs: np.ndarray) -> np.ndarray:
    return np.ones(obs.shape[0], dtype=np.int64)


def test_builtin_envs_keep_their_exact_path() -> None:
    assert env_ref("CartPole-v1") == "CartPole-v1"
    assert isinstance(env_ref("CartPole-v1", {"render_mode": None}), GymEnv)
    assert isinstance(env_ref("LunarLander-v3", shift="kwarg"), GymEnv)


def test_env_checks_name_what_is_wrong() -> None:
    obs, act = check_gym_env(ATTR)
    assert obs.shape == (2,) and act.n == 2
    with pytest.raises(ValueError, match="unknown env 'Nope-v0'.*env_module"):
        check_gym_env(GymEnv("Nope-v0"))
    with pytest.raises(ValueError, match="cannot import env_module 'no_such_module'"):
        check_gym_env(GymEnv("Nope-v0", module="no_such_module"))
    with pytest.raises(ValueError, match="action space Box"):
        check_gym_env(GymEnv("MountainCarContinuous-v0"))
    with pytest.raises(ValueError, match="no attribute 'mass'"):
        check_gym_shift(ATTR, "mass", [1.0])
    with pytest.raises(ValueError, match="refused force=-1"):
        check_gym_shift(KWARG, "force", [0.05, -1.0])


@pytest.mark.parametrize(("env", "param"), [(ATTR, "drift"), (KWARG, "force")])
def test_shifts_change_the_dynamics_and_seeds_pin_the_episodes(env: GymEnv, param: str) -> None:
    values = [0.0, 0.03] if param == "drift" else [0.02, 0.08]
    returns = evaluate(_always_right, env, param, values, episodes=4, seed=3)
    assert returns.shape == (2, 4)
    # pushing right leaves the line sooner with more drift / more force
    assert returns[1].mean() < returns[0].mean()
    assert np.array_equal(returns, evaluate(_always_right, env, param, values, 4, seed=3))
    # the same episodes one by one through gymnasium itself
    for v, value in enumerate(values):
        made = env.make(**({param: value} if env.shift == "kwarg" else {}))
        if env.shift == "attribute":
            setattr(made.unwrapped, param, value)
        seeds = paired_seeds(3, len(values), 4).reshape(len(values), 4)
        for e in range(4):
            made.reset(seed=int(seeds[v, e]))
            total, done = 0.0, False
            while not done:
                _, r, term, trunc, _ = made.step(1)
                total, done = total + float(r), term or trunc
            assert total == returns[v, e]


def test_a_vector_sim_reports_its_spaces() -> None:
    with make_sim(ATTR) as sim:
        assert (sim.obs_dim, sim.n_actions) == (2, 2)
        sim.begin(np.arange(3), {"drift": 0.01}, capacity=2)
        assert sim.obs.shape == (2, 2)


def test_model_files_are_read_and_refused_by_their_spaces() -> None:
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", gym.make(byo_env.ENV_ID), learning_starts=10, device="cpu",
                seed=0, policy_kwargs={"net_arch": [8]})  # fmt: skip
    buf = io.BytesIO()
    model.save(buf)
    info = model_info(buf.getvalue())
    assert info.algo == "dqn" and info.gamma == pytest.approx(0.99) and len(info.sha256) == 64
    check_model_spaces(info, *check_gym_env(ATTR), byo_env.ENV_ID)
    with pytest.raises(ValueError, match=r"observation space Box\(-2.0, 2.0, \(2,\).*CartPole"):
        check_model_spaces(info, *check_gym_env(GymEnv("CartPole-v1")), "CartPole-v1")
    q = load_imported(buf.getvalue()).q_fn()(np.zeros((5, 2), dtype=np.float32))
    assert q.shape == (5, 2)
    with pytest.raises(ValueError, match="not a readable stable-baselines3 zip"):
        model_info(b"junk", "junk.zip")
