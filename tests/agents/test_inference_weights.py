"""An agent's inference weights (ccalib.agents.inference): the online network only, packed in
torchnet's deterministic container, loaded by every loader with the original zip's Q-values
bit for bit; nothing but tensors is read from them."""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3 import DQN

from ccalib.agents import TrainedAgent, torchnet
from ccalib.agents.imported import load_imported, model_info
from ccalib.agents.inference import pack

ENV = "CartPole-v1"


def _obs(n: int = 300) -> np.ndarray:
    return np.random.default_rng(3).uniform(-2, 2, size=(n, 4)).astype(np.float32)


@pytest.fixture(scope="module")
def dqn_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    model = DQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=50, device="cpu",
                policy_kwargs={"net_arch": [32, 16]}, target_update_interval=1000)  # fmt: skip
    model.learn(300)
    path = tmp_path_factory.mktemp("dqn") / "dqn.zip"
    model.save(path)
    return path.read_bytes()


def test_packed_dqn_keeps_the_q_values_and_drops_the_rest(dqn_blob: bytes) -> None:
    packed = pack(dqn_blob)
    assert len(packed) < len(dqn_blob) / 2
    assert pack(packed) == packed and pack(dqn_blob) == packed  # idempotent, deterministic
    with zipfile.ZipFile(io.BytesIO(packed)) as z:
        assert z.namelist() == [torchnet.MANIFEST, torchnet.WEIGHTS]
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        manifest = json.loads(z.read(torchnet.MANIFEST))
        online = th.load(io.BytesIO(z.read(torchnet.WEIGHTS)), weights_only=True)
    assert manifest["format"] == "ccalib-sb3-qnet/1"
    assert ":serialized:" not in json.dumps(manifest)
    assert online and all(k.startswith("q_net.") for k in online)
    original = TrainedAgent.from_bytes(dqn_blob, ENV, "dqn")
    again = TrainedAgent.from_bytes(packed, ENV, "dqn")
    obs = _obs()
    np.testing.assert_array_equal(again.q_fn()(obs), original.q_fn()(obs))
    np.testing.assert_array_equal(load_imported(packed).q_fn()(obs), original.q_fn()(obs))
    info = model_info(packed)
    assert (info.algo, info.gamma) == ("dqn", 0.99)
    assert not torchnet.is_qnet(packed)  # it names no factory: it is not a torch entry's zip


def test_packed_qrdqn_keeps_the_mean_of_its_quantiles(tmp_path: Path) -> None:
    model = QRDQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=50, device="cpu",
                  policy_kwargs={"net_arch": [16], "n_quantiles": 5})  # fmt: skip
    model.learn(200)
    model.save(tmp_path / "qr.zip")
    blob = (tmp_path / "qr.zip").read_bytes()
    packed = pack(blob)
    obs = _obs()
    np.testing.assert_array_equal(
        load_imported(packed).q_fn()(obs), load_imported(blob).q_fn()(obs)
    )
    assert model_info(packed).algo == "qrdqn"


def _repacked(packed: bytes, weights: bytes) -> bytes:
    with zipfile.ZipFile(io.BytesIO(packed)) as z:
        manifest = json.loads(z.read(torchnet.MANIFEST))
    return torchnet.write_packed(manifest, weights)


class _Evil:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (print, ("a pickle ran",))


def test_weights_that_are_not_only_the_online_tensors_are_refused(dqn_blob: bytes) -> None:
    packed = pack(dqn_blob)
    smuggled = io.BytesIO()
    th.save({"q_net.q_net.0.weight": _Evil()}, smuggled)
    with pytest.raises(ValueError, match="weights_only=True"):
        load_imported(_repacked(packed, smuggled.getvalue()))
    with pytest.raises(ValueError, match="weights_only=True"):
        load_imported(_repacked(packed, pickle.dumps(_Evil())))
    extra = io.BytesIO()
    th.save({"q_net.q_net.0.weight": th.zeros(2), "optimizer.state": th.zeros(1)}, extra)
    with pytest.raises(ValueError, match="online network's tensors only"):
        load_imported(_repacked(packed, extra.getvalue()))
