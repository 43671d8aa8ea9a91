"""SB3 DQN zips whose observation space is a Box of any shape load as data: a (5, 5) matrix
(highway-env's kinematics observation) with the MlpPolicy, a 36 x 36 x 1 uint8 image with the
CnnPolicy (SB3 stores it as (1, 36, 36), VecTransposeImage's transposition, which is the env's
space to ccalib) or the MlpPolicy. The Q-values equal SB3's own forward on (B, *shape) and on
flattened (B, prod(shape)) observations; the hidden layers reproduce the penultimate
activations on the flattened observations, an MLP's and NatureCNN's
(tests/agents/test_image_agents.py: images of three channels)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN

from ccalib.agents import hidden_layers
from ccalib.agents.imported import check_model_spaces, load_imported, model_info
from ccalib.calibration.embedding import check_layers, embed
from tests.agents.test_model_files_are_data import with_data


class Tiny(gym.Env):
    """Random observations of ``space``, 3 actions, reward 1 per step, 20 steps an episode."""

    action_space = gym.spaces.Discrete(3)

    def __init__(self, space: gym.spaces.Box) -> None:
        self.observation_space = space
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        super().reset(seed=seed)
        self.steps = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple:
        self.steps += 1
        return self._obs(), 1.0, False, self.steps >= 20, {}

    def _obs(self) -> np.ndarray:
        if self.observation_space.dtype == np.uint8:
            return self.np_random.integers(0, 256, self.observation_space.shape, dtype=np.uint8)
        return self.np_random.normal(size=self.observation_space.shape).astype(np.float32)


MATRIX = gym.spaces.Box(-np.inf, np.inf, (5, 5), np.float32)  # highway-env's kinematics
IMAGE = gym.spaces.Box(0, 255, (36, 36, 1), np.uint8)  # channel-last, as an env gives it


def saved_dqn(path: Path, space: gym.spaces.Box, policy: str, **kwargs: Any) -> bytes:
    """A DQN on :class:`Tiny`, learnt a little and saved to a file, as bytes."""
    model = DQN(policy, Tiny(space), seed=0, learning_starts=50, buffer_size=300, device="cpu",
                **kwargs)  # fmt: skip
    model.learn(300)
    model.save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def matrix_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("matrix") / "matrix.zip"
    return saved_dqn(path, MATRIX, "MlpPolicy", policy_kwargs={"net_arch": [32, 16]})


@pytest.fixture(scope="module")
def cnn_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return saved_dqn(tmp_path_factory.mktemp("cnn") / "cnn.zip", IMAGE, "CnnPolicy")


def batch(space: gym.spaces.Box, n: int = 64) -> np.ndarray:
    """(n, *space.shape) float32 observations of ``space``."""
    rng = np.random.default_rng(11)
    if space.dtype == np.uint8:
        return rng.integers(0, 256, (n, *space.shape)).astype(np.float32)
    return rng.normal(size=(n, *space.shape)).astype(np.float32)


def sb3(blob: bytes) -> DQN:
    """SB3's own load of the test's trusted file (it unpickles)."""
    return DQN.load(io.BytesIO(blob), device="cpu")


def sb3_q(model: DQN, obs: np.ndarray) -> np.ndarray:
    with th.no_grad():
        return model.q_net(th.as_tensor(obs)).numpy()


def test_a_matrix_observation_gives_sb3s_q_values_shaped_or_flat(matrix_blob: bytes) -> None:
    info = model_info(matrix_blob, "matrix.zip")
    assert info.observation_space == MATRIX and info.observation_space.shape == (5, 5)
    q_fn = load_imported(matrix_blob).q_fn()
    obs = batch(MATRIX)
    want = sb3_q(sb3(matrix_blob), obs)
    np.testing.assert_array_equal(q_fn(obs), want)
    np.testing.assert_array_equal(q_fn(obs.reshape(len(obs), 25)), want)
    for bad in (obs.reshape(len(obs), 5, 5, 1), obs.reshape(len(obs), 25)[:, :24], obs[0]):
        with pytest.raises(ValueError, match=r"allowed: \(B, 5, 5\) or \(B, 25\)"):
            q_fn(bad)


def test_a_matrix_mlps_hidden_layers_take_the_flattened_observation(matrix_blob: bytes) -> None:
    layers = check_layers(hidden_layers(load_imported(matrix_blob).model), obs_dim=25)
    obs = batch(MATRIX)
    with th.no_grad():
        want = sb3(matrix_blob).q_net.q_net[:-1](th.as_tensor(obs.reshape(len(obs), 25)))
    np.testing.assert_allclose(embed(layers, obs.reshape(len(obs), 25)), want, rtol=1e-5, atol=1e-6)


def test_a_cnn_policy_gives_sb3s_q_values(cnn_blob: bytes) -> None:
    info = model_info(cnn_blob, "cnn.zip")
    assert info.algo == "dqn"
    assert info.observation_space == gym.spaces.Box(0, 255, (1, 36, 36), np.uint8)
    agent = load_imported(cnn_blob, "cnn.zip")
    own = sb3(cnn_blob)
    assert type(agent.model.q_net.features_extractor) is type(own.q_net.features_extractor)
    obs = batch(info.observation_space)
    want = sb3_q(own, obs)
    np.testing.assert_array_equal(agent.q_fn()(obs), want)
    np.testing.assert_array_equal(agent.q_fn()(obs.reshape(len(obs), -1)), want)
    greedy, _ = own.predict(obs.astype(np.uint8), deterministic=True)
    np.testing.assert_array_equal(agent.q_fn()(obs).argmax(axis=1), greedy)


def test_a_cnn_policys_hidden_layers_give_naturecnns_features(cnn_blob: bytes) -> None:
    own = sb3(cnn_blob)
    layers = check_layers(hidden_layers(load_imported(cnn_blob).model), obs_dim=36 * 36)
    assert [np.shape(layer[0]) for layer in layers[1:]] == [
        (32, 1, 8, 8), (64, 32, 4, 4), (64, 64, 3, 3), (512, 64)
    ]  # fmt: skip
    obs = batch(own.observation_space, 16)
    with th.no_grad():
        want = own.q_net.extract_features(th.as_tensor(obs), own.q_net.features_extractor)
    got = embed(layers, obs.reshape(len(obs), -1))
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-4, atol=1e-5)


def test_a_channel_first_model_is_the_channel_last_envs_transposed(cnn_blob: bytes) -> None:
    info = model_info(cnn_blob)
    check_model_spaces(info, IMAGE, info.action_space, "Image-v0")  # SB3's VecTransposeImage
    two = gym.spaces.Box(0, 255, (36, 36, 2), np.uint8)
    with pytest.raises(ValueError, match=r"\(1, 36, 36\).*\(36, 36, 2\).*VecTransposeImage"):
        check_model_spaces(info, two, info.action_space, "Image-v0")


def test_an_mlp_on_images_has_the_division_by_255_in_its_first_layer(tmp_path: Path) -> None:
    blob = saved_dqn(tmp_path / "mlp.zip", IMAGE, "MlpPolicy", policy_kwargs={"net_arch": [16]})
    agent, own = load_imported(blob), sb3(blob)
    obs = batch(agent.model.observation_space, 32)  # (32, 1, 36, 36) in 0 .. 255
    np.testing.assert_array_equal(agent.q_fn()(obs), sb3_q(own, obs))
    flat = obs.reshape(len(obs), -1)
    with th.no_grad():
        want = own.q_net.q_net[:-1](th.as_tensor(flat / 255.0, dtype=th.float32)).numpy()
    np.testing.assert_allclose(embed(hidden_layers(agent.model), flat), want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (
            lambda d: d["observation_space"].update(high="[[[255 255 ... 255 254]]]"),
            r"observation_space.high is .*; allowed: the full text of the array, or numpy's "
            "summary .* of a constant one",
        ),
        (
            lambda d: d["observation_space"].update(_shape=[3, 4096, 4096]),
            r"observation_space._shape is \[3, 4096, 4096\], 50331648 values; allowed: at most",
        ),
        (
            lambda d: d["policy_kwargs"].update(features_extractor_kwargs={"features_dim": 10**9}),
            r"has NatureCNN's linear layer \(512, 64\), .* says \(1000000000, 64\)",
        ),
        (
            lambda d: d["policy_kwargs"].update(net_arch=[10**6]),
            r"hidden layers \[\], its 'data' entry says net_arch \[1000000\]",
        ),
    ],
    ids=["summary-not-constant", "too-large", "features-dim", "net-arch"],
)
def test_an_image_zip_that_does_not_add_up_is_refused(
    cnn_blob: bytes, edit: Any, words: str
) -> None:
    with pytest.raises(ValueError, match=words):
        load_imported(with_data(cnn_blob, edit), "cnn.zip")
