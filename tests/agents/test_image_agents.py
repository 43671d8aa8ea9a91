"""Image agents end to end: an SB3 DQN with the CnnPolicy (NatureCNN) trained on a channel-last
uint8 image env (H, W, C), as SB3 trains it (``VecTransposeImage``: the model's space is
(C, H, W)), is the env's agent, takes the env's observations (shaped or flattened) and
transposes them as SB3 does, and its embedding (thesis §6.2) is NatureCNN's penultimate
activations computed in numpy; CC-NN on that embedding fits on the gymnasium env, saves and
loads. A channel-first image env, which SB3 does not transpose, keeps its layout."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import VecTransposeImage

import ccalib.calibration.ccnn as ccnn_module
from ccalib.agents import hidden_layers
from ccalib.agents.imported import check_model_spaces, is_transposed, load_imported, model_info
from ccalib.agents.training import _isolated_global_state
from ccalib.calibration import CCNN, embedding
from ccalib.calibration.embedding import Conv, Image, check_layers, embed
from ccalib.calibration.registry import calibrator_from_files, calibrator_to_files
from ccalib.envs import GymEnv
from ccalib.fit import fit_calibrator
from tests.agents.test_obs_shapes import Tiny
from workers.tasks import _agent

RGB = gym.spaces.Box(0, 255, (36, 36, 3), np.uint8)  # channel-last: SB3 transposes it
PLANES = gym.spaces.Box(0, 255, (2, 36, 36), np.uint8)  # channel-first: SB3 takes it as it is
RGB_ID, PLANES_ID = "ccalib-test/TinyRGB-v0", "ccalib-test/TinyPlanes-v0"


def _rgb() -> Tiny:
    return Tiny(RGB)


def _planes() -> Tiny:
    return Tiny(PLANES)


for _id, _entry in ((RGB_ID, _rgb), (PLANES_ID, _planes)):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry)


def trained(path: Path, space: gym.spaces.Box, **policy_kwargs: Any) -> tuple[DQN, bytes]:
    """A CnnPolicy DQN learnt a little on :class:`Tiny` images of ``space`` (SB3 wraps the env
    itself), and its zip's bytes."""
    with _isolated_global_state(threads=1):  # two threads on a busy machine: 20 x slower
        model = DQN("CnnPolicy", Tiny(space), seed=0, learning_starts=50, buffer_size=200,
                    device="cpu", policy_kwargs=policy_kwargs)  # fmt: skip
        model.learn(250)
    model.save(path)
    return model, path.read_bytes()


@pytest.fixture(scope="module")
def rgb(tmp_path_factory: pytest.TempPathFactory) -> tuple[DQN, bytes]:
    return trained(tmp_path_factory.mktemp("rgb") / "rgb.zip", RGB, net_arch=[16])


@pytest.fixture(scope="module")
def planes(tmp_path_factory: pytest.TempPathFactory) -> tuple[DQN, bytes]:
    kwargs = {"features_extractor_kwargs": {"features_dim": 32}}
    return trained(tmp_path_factory.mktemp("planes") / "planes.zip", PLANES, **kwargs)


def env_obs(env_id: str, n: int = 48) -> np.ndarray:
    """(n, *shape) uint8 observations of the registered env, as its episodes give them."""
    env = gym.make(env_id)
    obs = [env.reset(seed=i)[0] for i in range(n // 2)]
    obs += [env.step(0)[0] for _ in range(n - len(obs))]
    env.close()
    return np.stack(obs)


def network(model: DQN, chw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SB3's own Q-values and penultimate activations (the features extractor, then the
    head's hidden Linear + ReLU layers) of (B, C, H, W) uint8 images."""
    with th.no_grad():
        x = th.as_tensor(chw)
        q = model.q_net(x).numpy()
        feats = model.q_net.extract_features(x, model.q_net.features_extractor)
        return q, model.q_net.q_net[:-1](feats).numpy()


def test_sb3s_transposed_model_is_the_channel_last_envs(rgb: tuple[DQN, bytes]) -> None:
    model, blob = rgb
    info = model_info(blob, "rgb.zip")
    assert (
        model.observation_space == info.observation_space == VecTransposeImage.transpose_space(RGB)
    )  # (3, 36, 36)
    check_model_spaces(info, RGB, gym.spaces.Discrete(3), RGB_ID)
    assert is_transposed(info.observation_space, RGB)
    assert is_transposed(info.observation_space)  # the bytes alone: SB3 made it of (36, 36, 3)
    agent = load_imported(blob, "rgb.zip", RGB)
    assert agent.transposed and agent.env_observation_shape == (36, 36, 3)
    record = {"bytes": blob, "env": RGB_ID, "algo": "dqn", "seed": 0, "hparams": {}}
    assert _agent(record, GymEnv(RGB_ID)).transposed  # a job's agent: its bytes and env


@pytest.mark.parametrize(
    "space",
    [
        gym.spaces.Box(0, 255, (36, 36, 4), np.uint8),  # another number of channels
        gym.spaces.Box(0.0, 1.0, (36, 36, 3), np.float32),  # no image SB3 transposes
        gym.spaces.Box(0, 255, (36, 3, 36), np.uint8),  # transposed otherwise
    ],
    ids=["channels", "float", "axes"],
)
def test_an_image_space_that_is_not_the_envs_transposed_is_refused(
    rgb: tuple[DQN, bytes], space: gym.spaces.Box
) -> None:
    _, blob = rgb
    info = model_info(blob, "rgb.zip")
    words = [str(info.observation_space), f"{RGB_ID}'s observation space {space}", "VecTr"]
    with pytest.raises(ValueError, match=".*".join(map(re.escape, words))):
        check_model_spaces(info, space, info.action_space, RGB_ID)
    with pytest.raises(ValueError, match="does not match"):
        load_imported(blob, "rgb.zip", space)


def test_q_values_of_the_envs_observations_are_sb3s(rgb: tuple[DQN, bytes]) -> None:
    model, blob = rgb
    obs = env_obs(RGB_ID)  # (48, 36, 36, 3) uint8, as the env gives them
    chw = VecTransposeImage.transpose_image(obs)
    want, _ = network(model, np.ascontiguousarray(chw))
    q_fn = load_imported(blob, "rgb.zip").q_fn()  # the bytes alone: transposed
    flat = obs.reshape(len(obs), -1).astype(np.float32)  # the simulators' flattened batch
    np.testing.assert_array_equal(q_fn(obs.astype(np.float32)), want)
    np.testing.assert_array_equal(q_fn(flat), want)
    np.testing.assert_array_equal(q_fn(chw.astype(np.float32)), want)  # SB3's own layout
    greedy, _ = model.predict(obs, deterministic=True)  # SB3's predict transposes them itself
    np.testing.assert_array_equal(q_fn(flat).argmax(axis=1), greedy)
    untransposed = q_fn(np.ascontiguousarray(chw).reshape(len(obs), -1).astype(np.float32))
    assert np.abs(untransposed - want).max() > 1e-4  # the layout matters for this test
    with pytest.raises(ValueError, match=r"allowed: \(B, 36, 36, 3\) or \(B, 3888\)"):
        q_fn(flat[:, :-1])


def test_the_embedding_is_naturecnns_penultimate_activations(
    rgb: tuple[DQN, bytes], monkeypatch: pytest.MonkeyPatch
) -> None:
    model, blob = rgb
    layers = check_layers(load_imported(blob).embedding(), obs_dim=36 * 36 * 3)
    assert isinstance(layers[0], Image) and layers[0].shape == (36, 36, 3)
    assert [type(layer) for layer in layers[1:4]] == [Conv, Conv, Conv]
    assert [np.shape(w) for w, _ in layers[4:]] == [(512, 64), (16, 512)]
    obs = env_obs(RGB_ID)
    q, want = network(model, np.ascontiguousarray(VecTransposeImage.transpose_image(obs)))
    got = embed(layers, obs.reshape(len(obs), -1))
    assert got.dtype == np.float64 and got.shape == (48, 16)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    monkeypatch.setattr(embedding, "CHUNK_VALUES", 5 * 8 * 8 * 3 * 64)  # 5 rows at a time
    chunked = embed(layers, obs.reshape(len(obs), -1))  # BLAS rounds by the rows it multiplies
    np.testing.assert_allclose(chunked, got, rtol=1e-6, atol=1e-6)
    head = model.q_net.q_net[-1]  # the output layer on the embedding gives Q back
    np.testing.assert_allclose(
        got @ head.weight.detach().numpy().T + head.bias.detach().numpy(), q, rtol=1e-5, atol=1e-6
    )


def test_ccnn_on_the_image_embedding_fits_saves_and_loads(rgb: tuple[DQN, bytes]) -> None:
    _, blob = rgb
    agent = load_imported(blob, "rgb.zip", RGB)
    cal = CCNN(k=10, features="embedding")
    result = fit_calibrator(cal, agent, GymEnv(RGB_ID), n_transitions=300, seed=3,
                            gamma=agent.gamma)  # fmt: skip
    assert result.n_transitions == 300 and 0.0 <= result.coverage.overall <= 1.0
    assert cal.summary()["feature_dim"] == 16
    files = calibrator_to_files(cal)
    with np.load(io.BytesIO(files["arrays.npz"])) as saved:
        assert {k for k in saved.files if k.startswith("embed")} == {
            "embed_image_shape", "embed_image_axes", "embed_w0", "embed_b0", "embed_w1",
            "embed_b1", *(f"embed_conv_{x}{j}" for x in ("w", "b", "stride") for j in range(3)),
        }  # fmt: skip
    back = calibrator_from_files(files)
    assert isinstance(back, CCNN)
    obs = env_obs(RGB_ID, 40).reshape(40, -1).astype(np.float32)
    got, mask = back.offsets_with_fallback(obs)
    want, want_mask = cal.offsets_with_fallback(obs)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(mask, want_mask)
    for a, b in zip(back.embedding_, cal.embedding_, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def _old_layers_to_arrays(layers: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """The npz arrays of an MLP embedding as calibrators wrote them before convolutional
    layers existed."""
    out = {}
    for i, (w, b) in enumerate(layers):
        out[f"embed_w{i}"], out[f"embed_b{i}"] = w, b
    return out


def test_an_mlp_calibrator_in_the_earlier_format_still_loads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = DQN("MlpPolicy", Tiny(gym.spaces.Box(-1, 1, (4,), np.float32)), seed=1,
                policy_kwargs={"net_arch": [8, 6]}, device="cpu")  # fmt: skip
    layers = hidden_layers(model)
    rng = np.random.default_rng(0)
    x, a, e = rng.normal(size=(200, 4)), rng.integers(0, 3, 200), rng.normal(size=200)
    cal = CCNN(k=5, features="embedding", index="brute").use_embedding(layers)
    cal.fit_scores(x, a, e, 3)
    with monkeypatch.context() as patched:
        patched.setattr(ccnn_module, "layers_to_arrays", _old_layers_to_arrays)
        cal.save(tmp_path / "old")
    with np.load(tmp_path / "old" / "arrays.npz") as saved:
        assert sorted(k for k in saved.files if k.startswith("embed")) == [
            "embed_b0", "embed_b1", "embed_w0", "embed_w1"
        ]  # fmt: skip
    back = CCNN.load(tmp_path / "old")
    q = rng.normal(size=(30, 4))
    np.testing.assert_array_equal(back.offsets(q), cal.offsets(q))
    assert [w.shape for w, _ in back.embedding_] == [(8, 4), (6, 8)]


def test_a_channel_first_env_keeps_its_layout(planes: tuple[DQN, bytes]) -> None:
    model, blob = planes
    info = model_info(blob, "planes.zip")
    assert info.observation_space == PLANES  # SB3 did not transpose it
    check_model_spaces(info, PLANES, info.action_space, PLANES_ID)
    assert not is_transposed(info.observation_space, PLANES)
    record = {"bytes": blob, "env": PLANES_ID, "algo": "dqn", "seed": 0, "hparams": {}}
    for agent in (load_imported(blob, "planes.zip", PLANES), _agent(record, GymEnv(PLANES_ID))):
        assert not agent.transposed
        obs = env_obs(PLANES_ID)  # (48, 2, 36, 36)
        want_q, want = network(model, obs)
        flat = obs.reshape(len(obs), -1).astype(np.float32)
        np.testing.assert_array_equal(agent.q_fn()(flat), want_q)
        np.testing.assert_allclose(embed(agent.embedding(), flat), want, rtol=1e-5, atol=1e-6)


def test_convolutional_layers_are_checked_before_use() -> None:
    image, conv = ((36, 36, 3), (2, 0, 1)), (np.zeros((4, 3, 8, 8)), np.zeros(4), (4, 4))
    linear = (np.zeros((5, 4 * 8 * 8)), np.zeros(5))
    layers = check_layers([image, conv, linear], obs_dim=36 * 36 * 3)
    assert isinstance(layers[1], Conv) and layers[1].weight.dtype == np.float32
    for bad, words in (
        ([image, conv, linear], "the embedding's image .* has 3888 values; .* have 100"),
        ([conv, linear], "hidden layer 0: a convolution needs the image before it"),
        ([image, conv, linear, conv], "hidden layer 3: a convolution needs the image before"),
        ([image, (np.zeros((5, 99)), np.zeros(5))], r"hidden layer 1: weight \(5, 99\)"),
        ([image, (np.zeros((4, 2, 8, 8)), np.zeros(4), (4, 4))], r"convolution weight \(4, 2"),
        ([image], "no hidden layer"),
    ):
        with pytest.raises(ValueError, match=words):
            check_layers(bad, obs_dim=100 if "3888" in words else None)
