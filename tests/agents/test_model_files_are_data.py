"""A model file is data: ccalib rebuilds an SB3 zip from its readable JSON and its weights and
never unpickles it. Every legitimate model gives SB3's own ``load``'s Q-values bit for bit; a
zip whose pickles carry a payload (writing a marker file) loads without running it, or is
refused, naming the zip entry and field, where a needed field exists only as a pickle."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN

from ccalib.agents import (
    ALGO_CLASSES,
    ALGOS,
    ENV_IDS,
    TrainedAgent,
    q_function,
    resolve_hparams,
    train,
)
from ccalib.agents.imported import load_imported, model_info

ENV = "CartPole-v1"


class Payload:
    """Unpickling this creates ``marker``: the stand-in for any code a pickle may run."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (self.marker, "w"))


def evil(marker: Path) -> str:
    """The base64 pickle SB3 would put in a ``:serialized:`` field, carrying the payload."""
    return base64.b64encode(pickle.dumps(Payload(marker))).decode()


def with_data(blob: bytes, edit: Callable[[dict[str, Any]], None]) -> bytes:
    """``blob`` with its ``data`` entry's JSON changed by ``edit`` (other entries as they were)."""
    src = zipfile.ZipFile(io.BytesIO(blob))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            raw = src.read(item)
            if item.filename == "data":
                data = json.loads(raw)
                edit(data)
                raw = json.dumps(data, indent=4).encode()
            dst.writestr(item, raw)
    return out.getvalue()


def obs_batch(n: int = 256) -> np.ndarray:
    space = gym.make(ENV).observation_space
    low, high = np.maximum(space.low, -3.0), np.minimum(space.high, 3.0)
    return np.random.default_rng(7).uniform(low, high, size=(n, 4)).astype(np.float32)


def sb3_q(blob: bytes, cls: type[DQN] = DQN) -> np.ndarray:
    """Q-values of SB3's own loader (which unpickles): only for the trusted test models."""
    return q_function(cls.load(io.BytesIO(blob), device="cpu"))(obs_batch())


def plain_sb3(tmp_path: Path, **kwargs: Any) -> bytes:
    """A plain SB3 DQN, learnt a little and saved to a file (the way a user makes one)."""
    model = DQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=50, device="cpu", **kwargs)
    model.learn(300)
    path = tmp_path / "model.zip"
    model.save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def sb3_blob(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return plain_sb3(tmp_path_factory.mktemp("sb3"), policy_kwargs={"net_arch": [16]})


# ---- every legitimate model: identical Q-values ----


@pytest.mark.parametrize("algo", ALGOS)
def test_ccalib_agents_load_with_sb3s_q_values(algo: str) -> None:
    hp = resolve_hparams(ENV, algo, overrides={"total_timesteps": 300, "learning_starts": 100})
    blob = train(ENV, algo, 0, hp).to_bytes()
    want = sb3_q(blob, ALGO_CLASSES[algo])
    back = TrainedAgent.from_bytes(blob, ENV, algo)
    assert type(back.model) is ALGO_CLASSES[algo]
    np.testing.assert_array_equal(back.q_fn()(obs_batch()), want)
    imported = load_imported(blob)
    assert imported.algo == algo and type(imported.model) is ALGO_CLASSES[algo]
    np.testing.assert_array_equal(imported.q_fn()(obs_batch()), want)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_envs_spaces_are_rebuilt_exactly_enough(env_id: str) -> None:
    """The spaces rebuilt from SB3's text of their bounds are each env's (gymnasium's
    ``Box ==``), and the Q-values are SB3's."""
    hp = resolve_hparams(env_id, "dqn", overrides={"total_timesteps": 200, "learning_starts": 100})
    blob = train(env_id, "dqn", 0, hp).to_bytes()
    back = TrainedAgent.from_bytes(blob, env_id, "dqn")  # checks the spaces against env_id's
    space = gym.make(env_id).observation_space
    assert back.model.observation_space == space
    np.testing.assert_array_equal(back.model.observation_space.low, space.low)
    np.testing.assert_array_equal(back.model.observation_space.high, space.high)
    obs = np.random.default_rng(3).uniform(-1, 1, size=(64, space.shape[0])).astype(np.float32)
    old = q_function(DQN.load(io.BytesIO(blob), device="cpu"))
    np.testing.assert_array_equal(back.q_fn()(obs), old(obs))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"policy_kwargs": {"net_arch": [16]}},
        {},  # SB3's default net_arch, policy_kwargs {}
        # a class in policy_kwargs: SB3 pickles the dict, and writes its items beside it
        {"policy_kwargs": {"net_arch": [32, 8], "activation_fn": th.nn.Tanh}},
        {
            "policy_kwargs": {
                "net_arch": [8],
                "optimizer_class": th.optim.RMSprop,
                "optimizer_kwargs": {"alpha": 0.9},
            }
        },  # fmt: skip
        {"learning_rate": lambda progress: 1e-3 * progress},  # a schedule: only a pickle
    ],
    ids=["net_arch", "defaults", "tanh", "rmsprop", "lr-schedule"],
)
def test_plain_sb3_models_load_with_sb3s_q_values(tmp_path: Path, kwargs: dict) -> None:
    blob = plain_sb3(tmp_path, **kwargs)
    agent = load_imported(blob, "model.zip")
    np.testing.assert_array_equal(agent.q_fn()(obs_batch()), sb3_q(blob))
    if "activation_fn" in str(kwargs):
        assert isinstance(agent.model.q_net.q_net[1], th.nn.Tanh)
    info = model_info(blob)
    assert info.observation_space == gym.make(ENV).observation_space
    assert info.action_space == gym.make(ENV).action_space


# ---- a payload in a pickle never runs ----


@pytest.mark.parametrize("field", ["lr_schedule", "observation_space", "policy_kwargs",
                                   "policy_class", "action_space", "exploration_schedule"])  # fmt: skip
def test_a_payload_beside_readable_fields_never_runs(
    sb3_blob: bytes, tmp_path: Path, field: str
) -> None:
    marker = tmp_path / "ran"

    def plant(data: dict[str, Any]) -> None:
        item = data[field]
        if not isinstance(item, dict) or ":serialized:" not in item:  # policy_kwargs: JSON
            data[field] = {":type:": "<class 'dict'>", **item}
        data[field][":serialized:"] = evil(marker)

    blob = with_data(sb3_blob, plant)
    want = sb3_q(sb3_blob)
    np.testing.assert_array_equal(load_imported(blob).q_fn()(obs_batch()), want)
    assert model_info(blob).gamma == pytest.approx(0.99)
    assert not marker.exists()
    # the payload is real: SB3's own loader runs it (whatever it then makes of the object)
    with contextlib.suppress(Exception):
        DQN.load(io.BytesIO(blob), device="cpu")
    assert marker.exists()


@pytest.mark.parametrize(
    ("field", "words"),
    [
        ("observation_space", "'observation_space' only as a pickle"),
        ("action_space", "'action_space' only as a pickle"),
        ("policy_kwargs", "'policy_kwargs' only as a pickle"),
        ("policy_class", "'policy_class' only as a pickle"),
    ],
)
def test_a_needed_field_only_as_a_pickle_is_refused(
    sb3_blob: bytes, tmp_path: Path, field: str, words: str
) -> None:
    marker = tmp_path / "ran"

    def only_pickle(data: dict[str, Any]) -> None:
        kind = data[field].get(":type:", "<class 'dict'>")  # what SB3 wrote, or dict
        data[field] = {":type:": kind, ":serialized:": evil(marker)}

    blob = with_data(sb3_blob, only_pickle)
    for load in (model_info, load_imported):
        with pytest.raises(ValueError, match=f"evil.zip: zip entry 'data' holds {words}"):
            load(blob, "evil.zip")
    with pytest.raises(ValueError, match="only as a pickle"):
        TrainedAgent.from_bytes(blob, ENV, "dqn")
    assert not marker.exists()


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.update(gamma="0.9"), "field gamma is '0.9'; allowed: a number in"),
        (lambda d: d.update(ccalib_algo="ppo"), "field ccalib_algo is 'ppo'; allowed: dqn"),
        (
            lambda d: d["policy_kwargs"].update(activation_fn="<class 'os.system'>"),
            r"policy_kwargs.activation_fn is .*os.system.*; allowed: a class of torch.nn",
        ),
        (
            lambda d: d["policy_kwargs"].update(features_extractor_class="<class 'x.Evil'>"),
            "policy_kwargs.features_extractor_class",
        ),
        (lambda d: d["policy_kwargs"].update(custom=1), "policy_kwargs.custom is not one"),
        (lambda d: d["policy_kwargs"].update(net_arch="[16]"), "net_arch is '\\[16\\]'"),
        (
            lambda d: d["policy_kwargs"].update(net_arch=[10**6, 10**6]),
            r"hidden layers \[16\], its 'data' entry says net_arch \[1000000, 1000000\]",
        ),
        (lambda d: d["observation_space"].update(low="[-4.8 ... -inf]"), "summarised"),
        (lambda d: d["observation_space"].update(low="[1 2]"), "has 2 values; its shape"),
        (lambda d: d["action_space"].update(n="two"), "action_space.n is 'two'"),
        (
            lambda d: d["policy_class"].update(__init__="<function ActorCriticPolicy.__init__>"),
            "not a stable-baselines3 DQN model with an MLP policy",
        ),
    ],
    ids=[
        "gamma",
        "algo",
        "activation",
        "extractor",
        "unknown-kwarg",
        "net-arch",
        "net-arch-size",
        "summary",
        "low-size",
        "discrete-n",
        "policy",
    ],  # fmt: skip
)
def test_unreadable_fields_are_refused_by_name(sb3_blob: bytes, edit: Callable, words: str) -> None:
    blob = with_data(sb3_blob, edit)
    with pytest.raises(ValueError, match=words):
        load_imported(blob, "m.zip")


def test_weights_are_read_without_pickles(sb3_blob: bytes, tmp_path: Path) -> None:
    """``policy.pth`` is read with ``weights_only=True``: a pickled object in it is refused."""
    marker = tmp_path / "ran"
    src = zipfile.ZipFile(io.BytesIO(sb3_blob))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            raw = src.read(item)
            if item.filename == "policy.pth":
                buf = io.BytesIO()
                th.save({"q_net.q_net.0.weight": Payload(marker)}, buf)
                raw = buf.getvalue()
            dst.writestr(item, raw)
    with pytest.raises(ValueError, match="entry 'policy.pth'"):
        load_imported(out.getvalue(), "m.zip")
    assert not marker.exists()
