"""A user's sb3-contrib QR-DQN zip is data too: rebuilt from its readable JSON and weights,
its Q-values the mean of its quantiles as sb3-contrib's own loaded model computes them, its
greedy actions sb3-contrib's, its hidden layers the network's. Zips of algorithms that are no
Q-learner (PPO, A2C) are refused, naming the algorithm and what is supported."""

from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3 import A2C, PPO

from ccalib.agents import hidden_layers
from ccalib.agents.imported import load_imported, model_info
from ccalib.calibration.embedding import check_layers, embed
from tests.agents.test_model_files_are_data import evil, with_data

ENV = "CartPole-v1"
N_QUANTILES = 11


def cartpole_obs(n: int = 256) -> np.ndarray:
    """(n, 4) float32 CartPole states, the unbounded velocities drawn in [-3, 3]."""
    space = gym.make(ENV).observation_space
    low, high = np.maximum(space.low, -3.0), np.minimum(space.high, 3.0)
    return np.random.default_rng(5).uniform(low, high, size=(n, 4)).astype(np.float32)


def saved(model: Any, path: Path) -> bytes:
    """``model`` saved to a file the way a user saves one, as bytes."""
    model.save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def qr_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    kwargs = {"net_arch": [32, 16], "n_quantiles": N_QUANTILES}
    model = QRDQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=50, device="cpu",
                  policy_kwargs=kwargs)  # fmt: skip
    model.learn(300)
    return saved(model, tmp_path_factory.mktemp("qrdqn") / "qrdqn.zip")


@pytest.fixture(scope="module")
def contrib(qr_blob: bytes) -> QRDQN:
    """sb3-contrib's own load of the test's trusted file (it unpickles)."""
    return QRDQN.load(io.BytesIO(qr_blob), device="cpu")


def test_model_info_says_qrdqn(qr_blob: bytes) -> None:
    info = model_info(qr_blob, "qrdqn.zip")
    assert info.algo == "qrdqn"
    assert info.gamma == pytest.approx(0.99)
    assert info.observation_space == gym.make(ENV).observation_space
    assert info.action_space == gym.make(ENV).action_space


def test_q_values_are_the_mean_of_sb3_contribs_quantiles(qr_blob: bytes, contrib: QRDQN) -> None:
    agent = load_imported(qr_blob, "qrdqn.zip")
    assert agent.algo == "qrdqn" and type(agent.model) is QRDQN
    obs = cartpole_obs()
    with th.no_grad():
        quantiles = contrib.quantile_net(th.as_tensor(obs))
    assert quantiles.shape == (len(obs), N_QUANTILES, 2)
    q = agent.q_fn()(obs)
    assert q.shape == (len(obs), 2) and q.dtype == np.float32
    np.testing.assert_array_equal(q, quantiles.mean(dim=1).numpy())
    greedy, _ = contrib.predict(obs, deterministic=True)
    np.testing.assert_array_equal(q.argmax(axis=1), greedy)


def test_hidden_layers_give_the_quantile_networks_penultimate_activations(
    qr_blob: bytes, contrib: QRDQN
) -> None:
    layers = check_layers(hidden_layers(load_imported(qr_blob).model), obs_dim=4)
    assert [w.shape for w, _ in layers] == [(32, 4), (16, 32)]
    obs = cartpole_obs()
    with th.no_grad():
        want = contrib.quantile_net.quantile_net[:-1](th.as_tensor(obs)).numpy()
    np.testing.assert_allclose(embed(layers, obs), want, rtol=1e-5, atol=1e-6)


def test_a_payload_in_a_qrdqn_zip_never_runs(
    qr_blob: bytes, contrib: QRDQN, tmp_path: Path
) -> None:
    marker = tmp_path / "ran"

    def plant(data: dict[str, Any]) -> None:  # sb3-contrib pickles policy_kwargs (a class)
        data["policy_kwargs"][":serialized:"] = evil(marker)

    agent = load_imported(with_data(qr_blob, plant))
    with th.no_grad():
        want = contrib.quantile_net(th.as_tensor(cartpole_obs())).mean(dim=1).numpy()
    np.testing.assert_array_equal(agent.q_fn()(cartpole_obs()), want)
    assert not marker.exists()


def test_a_qrdqn_zip_without_sb3_contrib_names_the_package(
    qr_blob: bytes, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)  # import sb3_contrib fails
    for read in (model_info, load_imported):
        with pytest.raises(ValueError, match=r"qrdqn.zip is an sb3-contrib QR-DQN model: .*"
                           r"needs the sb3-contrib package \(pip install sb3-contrib\)"):  # fmt: skip
            read(qr_blob, "qrdqn.zip")


@pytest.mark.parametrize(
    ("cls", "kwargs", "algo"),
    [(PPO, {"n_steps": 32, "batch_size": 32}, "PPO"), (A2C, {"n_steps": 8}, "A2C")],
    ids=["ppo", "a2c"],
)
def test_other_algorithms_are_refused_naming_theirs_and_what_is_supported(
    tmp_path: Path, cls: type, kwargs: dict[str, Any], algo: str
) -> None:
    model = cls("MlpPolicy", gym.make(ENV), seed=0, device="cpu", **kwargs)
    model.learn(kwargs["n_steps"])
    blob = saved(model, tmp_path / "agent.zip")
    words = (
        f"agent.zip is not a stable-baselines3 DQN model .* it is a {algo} model with policy "
        "ActorCriticPolicy of stable_baselines3.common.policies; supported: stable-baselines3 "
        "DQN zips .* and sb3-contrib QR-DQN zips, with policy MlpPolicy or CnnPolicy"
    )
    for read in (model_info, load_imported):
        with pytest.raises(ValueError, match=words):
            read(blob, "agent.zip")
