"""train() on every env x algo, determinism, the q adapter, and the bytes round trip."""

from __future__ import annotations

import io
import re
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from ccalib import envs
from ccalib.agents import (
    ALGOS,
    CQLDQN,
    ENV_IDS,
    DoubleDQN,
    TrainedAgent,
    q_function,
    resolve_hparams,
    train,
    training,
)

CLASSES = {"dqn": DQN, "ddqn": DoubleDQN, "cql": CQLDQN}
N_ACTIONS = {"CartPole-v1": 2, "Acrobot-v1": 3, "MountainCar-v0": 3, "LunarLander-v3": 4}
OBS_DIM = {"CartPole-v1": 4, "Acrobot-v1": 6, "MountainCar-v0": 2, "LunarLander-v3": 8}


def tiny(env_id: str, algo: str, steps: int = 300, **over: object) -> dict:
    """The thesis preset with a tiny budget; learning starts early enough to train."""
    base = resolve_hparams(env_id, algo)
    return resolve_hparams(
        env_id,
        algo,
        overrides={
            "total_timesteps": steps,
            "learning_starts": min(base["learning_starts"], 100),
            **over,
        },
    )


_CACHE: dict[tuple[str, str], TrainedAgent] = {}


def trained(env_id: str, algo: str) -> TrainedAgent:
    """One tiny trained agent per (env, algo), shared by the tests of this module."""
    if (env_id, algo) not in _CACHE:
        _CACHE[env_id, algo] = train(env_id, algo, 0, tiny(env_id, algo))
    return _CACHE[env_id, algo]


def numpy_q(model: DQN, obs: np.ndarray) -> np.ndarray:
    """Independent float64 forward pass through the online net's Linear/ReLU weights."""
    linears = [m for m in model.q_net.q_net if isinstance(m, th.nn.Linear)]
    x = obs.astype(np.float64)
    for i, layer in enumerate(linears):
        x = x @ layer.weight.detach().double().numpy().T + layer.bias.detach().double().numpy()
        x = np.maximum(x, 0.0) if i < len(linears) - 1 else x
    return x


def sample_obs(env_id: str, n: int, seed: int) -> np.ndarray:
    space = gym.make(env_id).observation_space
    low = np.maximum(space.low, -3.0)
    high = np.minimum(space.high, 3.0)
    return np.random.default_rng(seed).uniform(low, high, size=(n, len(low))).astype(np.float32)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_each_algo_trains_on_each_env(env_id: str, algo: str) -> None:
    agent = trained(env_id, algo)
    assert type(agent.model) is CLASSES[algo]
    assert (agent.env_id, agent.algo, agent.seed) == (env_id, algo, 0)
    # SB3 finishes the last rollout of train_freq steps, so it may overshoot the budget.
    freq = agent.hparams["train_freq"]
    assert agent.model.num_timesteps == -(-300 // freq) * freq
    assert agent.model._n_updates > 0
    assert agent.train_seconds > 0
    obs = sample_obs(env_id, 7, 1)
    q = agent.q_fn()(obs)
    assert q.shape == (7, N_ACTIONS[env_id]) and q.dtype == np.float32
    np.testing.assert_allclose(q, numpy_q(agent.model, obs), rtol=1e-4, atol=1e-4)
    actions = agent.act(obs)
    assert actions.shape == (7,) and actions.dtype == np.int64
    np.testing.assert_array_equal(actions, q.argmax(axis=1))
    # SB3's logging is captured per timestep.
    for key in ("train/loss", "train/n_updates", "rollout/exploration_rate"):
        steps = [t for t, _ in agent.curve[key]]
        assert steps == sorted(steps) and steps[-1] == agent.model.num_timesteps, key
    assert agent.curve["train/n_updates"][-1][1] == agent.model._n_updates
    assert ("train/cql_penalty" in agent.curve) == (algo == "cql")


def test_exploration_curve_follows_linear_schedule() -> None:
    agent = trained("CartPole-v1", "dqn")
    hp = agent.hparams
    end = hp["exploration_fraction"] * hp["total_timesteps"]
    for t, eps in agent.curve["rollout/exploration_rate"]:
        frac = min(t / end, 1.0)
        expected = 1.0 + frac * (hp["exploration_final_eps"] - 1.0)
        assert eps == pytest.approx(expected, abs=1e-9)


def _state(model: DQN) -> dict[str, th.Tensor]:
    return model.policy.state_dict()


def _curve_without_time(agent: TrainedAgent) -> dict:
    return {k: v for k, v in agent.curve.items() if not k.startswith("time/")}


@pytest.mark.parametrize("algo", ["dqn", "cql"])
def test_same_seed_same_weights_different_seed_differs(algo: str) -> None:
    hp = tiny("MountainCar-v0", algo, steps=300)
    a, b, c = (train("MountainCar-v0", algo, s, hp) for s in (4, 4, 5))
    for key, value in _state(a.model).items():
        assert th.equal(value, _state(b.model)[key]), key
    assert _curve_without_time(a) == _curve_without_time(b)
    assert any(not th.equal(v, _state(c.model)[k]) for k, v in _state(a.model).items())


def test_train_leaves_global_rng_and_threads_untouched() -> None:
    np.random.seed(123)
    expected = np.random.rand()
    np.random.seed(123)
    threads = th.get_num_threads()
    train("CartPole-v1", "dqn", 0, tiny("CartPole-v1", "dqn", steps=120))
    assert np.random.rand() == expected
    assert th.get_num_threads() == threads


def test_env_factory_is_used_with_physics() -> None:
    calls = []

    def factory(env_id: str, physics: str) -> gym.Env:
        calls.append((env_id, physics))
        return gym.make(env_id)

    train("MountainCar-v0", "ddqn", 0, tiny("MountainCar-v0", "ddqn", 120), "reference", factory)
    assert calls == [("MountainCar-v0", "reference")]


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"physics": "exact"}, "physics='exact'"),
        ({"seed": -1}, "seed=-1"),
        ({"algo": "sac"}, "algo='sac'"),
        ({"env_id": "Hopper-v5"}, "env_id='Hopper-v5'"),
        ({"hparams": {"gamma": 0.9}}, "missing hyperparameter"),
    ],
)
def test_train_rejects_bad_input(kwargs: dict, fragment: str) -> None:
    args = {
        "env_id": "CartPole-v1",
        "algo": "dqn",
        "seed": 0,
        "hparams": tiny("CartPole-v1", "dqn"),
    }
    with pytest.raises(ValueError, match=fragment.replace("(", r"\(")):
        train(**{**args, **kwargs})


def test_train_accepts_exactly_the_envs_physics_modes() -> None:
    hparams = tiny("CartPole-v1", "dqn")
    with pytest.raises(ValueError, match=re.escape(f"allowed: {list(envs.PHYSICS_MODES)}")):
        train("CartPole-v1", "dqn", 0, hparams, physics="exact")


@pytest.mark.parametrize("algo", ALGOS)
def test_bytes_round_trip_gives_identical_q_values(algo: str) -> None:
    agent = trained("CartPole-v1", algo)
    blob = agent.to_bytes()
    back = TrainedAgent.from_bytes(blob, "CartPole-v1", algo, seed=0, hparams=agent.hparams)
    assert type(back.model) is CLASSES[algo]
    obs = sample_obs("CartPole-v1", 64, 2)
    np.testing.assert_array_equal(back.q_fn()(obs), agent.q_fn()(obs))
    assert back.model.gamma == agent.model.gamma
    assert back.model.target_update_interval == agent.hparams["target_update_interval"]
    if algo == "cql":
        assert back.model.cql_beta == agent.hparams["cql_beta"]
    assert back.seed == 0 and back.hparams == agent.hparams


def test_q_function_on_bare_model_and_bad_shapes() -> None:
    agent = trained("LunarLander-v3", "dqn")
    q_fn = q_function(agent.model)
    obs = sample_obs("LunarLander-v3", 3, 3)
    np.testing.assert_array_equal(q_fn(obs), agent.q_fn()(obs))
    np.testing.assert_array_equal(q_fn(obs.astype(np.float64)), q_fn(obs))
    for bad in (obs[0], obs[:, :5], obs[None]):
        with pytest.raises(ValueError, match=r"allowed: \(B, 8\)"):
            q_fn(bad)


def _zip_without_data() -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("readme.txt", "not a model")
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("make_blob", "fragment"),
    [
        (lambda blob: b"definitely not a zip", "not a readable stable-baselines3 zip"),
        (lambda blob: blob[: len(blob) // 2], "not a readable stable-baselines3 zip"),
        (lambda blob: _zip_without_data(), "has no model data"),
    ],
    ids=["garbage", "truncated", "zip-without-data"],
)
def test_corrupt_blobs_fail_clearly(make_blob, fragment: str) -> None:
    blob = make_blob(trained("CartPole-v1", "dqn").to_bytes())
    with pytest.raises(ValueError, match=fragment):
        TrainedAgent.from_bytes(blob, "CartPole-v1", "dqn")


def test_wrong_env_and_wrong_algo_fail_clearly() -> None:
    blob = trained("CartPole-v1", "dqn").to_bytes()
    with pytest.raises(ValueError, match="observation space .* does not match 'Acrobot-v1'"):
        TrainedAgent.from_bytes(blob, "Acrobot-v1", "dqn")
    with pytest.raises(ValueError, match="is a 'dqn' model; expected algo='cql'"):
        TrainedAgent.from_bytes(blob, "CartPole-v1", "cql")
    ddqn_blob = trained("CartPole-v1", "ddqn").to_bytes()
    with pytest.raises(ValueError, match="is a 'ddqn' model; expected algo='dqn'"):
        TrainedAgent.from_bytes(ddqn_blob, "CartPole-v1", "dqn")
    with pytest.raises(ValueError, match="allowed: bytes"):
        TrainedAgent.from_bytes("text", "CartPole-v1", "dqn")  # type: ignore[arg-type]


def test_default_env_factory_equals_plain_gymnasium_env() -> None:
    """The default (ccalib.envs.make_env when present) trains exactly as gymnasium.make:
    at nominal parameters both physics modes are the unshifted dynamics."""
    hp = tiny("CartPole-v1", "ddqn", steps=300)
    default = train("CartPole-v1", "ddqn", 2, hp)
    plain = train("CartPole-v1", "ddqn", 2, hp, env_factory=lambda env_id, _: gym.make(env_id))
    for key, value in _state(default.model).items():
        assert th.equal(value, _state(plain.model)[key]), key


def test_callback_is_passed_to_learn() -> None:
    class CountSteps(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.calls = 0

        def _on_step(self) -> bool:
            self.calls += 1
            return True

    counter = CountSteps()
    agent = train("MountainCar-v0", "cql", 0, tiny("MountainCar-v0", "cql", 64), callback=counter)
    assert counter.calls == agent.model.num_timesteps == 64


def test_time_limit_truncation_bootstraps_in_training_targets() -> None:
    """docs/semantics.md#td-target-and-truncation: a time-limit truncation is not terminal in the TD target. MountainCar's
    first episode under exploration always hits the 200-step limit at buffer index 199."""
    buffer = trained("MountainCar-v0", "dqn").model.replay_buffer
    assert buffer.dones[199, 0] == 1 and buffer.timeouts[199, 0] == 1
    samples = buffer._get_samples(np.array([198, 199]))
    np.testing.assert_array_equal(samples.dones.numpy()[:, 0], [0.0, 0.0])


def test_q_function_chunks_large_batches_row_for_row(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = trained("LunarLander-v3", "dqn")
    obs = sample_obs("LunarLander-v3", 10, 4)
    whole = q_function(agent.model)(obs)
    monkeypatch.setattr(training, "Q_CHUNK_ROWS", 3)  # 10 rows -> chunks of 3, 3, 3, 1
    chunked = q_function(agent.model)(obs)
    assert chunked.shape == whole.shape == (10, 4)
    np.testing.assert_allclose(chunked, whole, rtol=1e-6, atol=1e-6)
