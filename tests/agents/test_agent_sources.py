"""Agents from rl-zoo3 run folders, Hugging Face Hub repositories (served from a local cache)
and plain torch Q-networks: read as data, checked, and giving the framework's own Q-values.

The rl-zoo3 run is trained here with rl-zoo3's real CLI (tiny budget); the Hub cache is laid
out as huggingface_hub lays it out, from that run's files, since this machine is offline; the
torch network is :mod:`cleanrl_q`'s CleanRL-style module, trained by a CleanRL-style loop."""

from __future__ import annotations

import shutil
from pathlib import Path

import cleanrl_q
import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import DQN
from zoo_files import hub_cache, train_zoo

from ccalib.agents.imported import load_imported, model_info
from ccalib.agents.sources import read_hub, read_yaml, read_zoo
from ccalib.agents.torchnet import build, mlp_layers, pack, read_info

ENV = "CartPole-v1"


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train_zoo(tmp_path_factory.mktemp("zoo") / "logs")


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return cleanrl_q.train(tmp_path_factory.mktemp("cleanrl") / "q.pt", steps=2_000)


def _obs(n: int = 64) -> np.ndarray:
    env = gym.make(ENV)
    rng = np.random.default_rng(1)
    return rng.uniform(-1, 1, size=(n, 4)).astype(np.float32) * env.observation_space.high.clip(
        max=2.0
    )


def test_an_rl_zoo3_run_is_its_zip_and_env(zoo_run: Path) -> None:
    run = read_zoo(zoo_run)
    assert (run.env, run.algo, run.env_kwargs) == (ENV, "dqn", {})
    assert run.blob == (zoo_run / f"{ENV}.zip").read_bytes()
    sb3 = DQN.load(zoo_run / f"{ENV}.zip", device="cpu")  # the test trusts its own file
    obs = _obs()
    with torch.no_grad():
        expected = sb3.q_net(torch.as_tensor(obs)).numpy()
    np.testing.assert_array_equal(load_imported(run.blob).q_fn()(obs), expected)
    assert model_info(run.blob).gamma == pytest.approx(0.99)


def test_rl_zoo3_yaml_is_read_without_building_objects() -> None:
    text = "!!python/object/apply:collections.OrderedDict\n- - - gamma\n    - 0.9\n"
    assert read_yaml(text, "config.yml") == {"gamma": 0.9}
    with pytest.raises(ValueError, match="config.yml is not readable YAML"):
        read_yaml("!!python/object/apply:os.system ['true']\n", "config.yml")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("config.yml", "  - - normalize\n    - true\n"), "trained with normalize"),
        (("config.yml", "  - - frame_stack\n    - 4\n"), "trained with frame_stack"),
        (("args.yml", None), "rl-zoo3 'ppo' run; supported: dqn, qrdqn"),
        (("vecnormalize.pkl", ""), r"normalize \(vecnormalize.pkl\)"),
    ],
)
def test_a_run_that_changed_what_the_network_saw_is_refused(
    zoo_run: Path, tmp_path: Path, edit: tuple[str, str | None], message: str
) -> None:
    copy = tmp_path / zoo_run.name
    shutil.copytree(zoo_run, copy)
    name, extra = edit
    target = copy / ENV / name
    if name == "args.yml":
        target.write_text(
            target.read_text().replace("- - - algo\n    - dqn", "- - - algo\n    - ppo")
        )
    elif name.endswith(".yml"):
        target.write_text(target.read_text() + (extra or ""))
    else:
        target.write_text(extra or "")
    with pytest.raises(ValueError, match=message):
        read_zoo(copy)


def test_a_folder_that_is_no_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="holds 0 ENV/config.yml files"):
        read_zoo(tmp_path)
    with pytest.raises(ValueError, match="is not a folder"):
        read_zoo(tmp_path / "missing")


def test_a_hub_model_is_read_from_the_local_cache(
    zoo_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import huggingface_hub.constants as hub

    files = {f"dqn-{ENV}.zip": zoo_run / f"{ENV}.zip", "config.yml": zoo_run / ENV / "config.yml",
             "args.yml": zoo_run / ENV / "args.yml"}  # fmt: skip
    cache = hub_cache(tmp_path / "hub", f"sb3/dqn-{ENV}", files)
    monkeypatch.setattr(hub, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hub, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    run = read_hub(f"sb3/dqn-{ENV}")
    assert (run.env, run.algo, run.source) == (ENV, "dqn", f"hub:sb3/dqn-{ENV}")
    assert run.blob == read_zoo(zoo_run).blob
    with pytest.raises(ValueError, match=r"cannot get dqn-Acrobot-v1.zip in the local cache"):
        read_hub("sb3/dqn-Acrobot-v1")
    with pytest.raises(ValueError, match="not a repository id"):
        read_hub("dqn-CartPole-v1")


def test_a_torch_q_network_gives_its_own_forward(weights: Path) -> None:
    env = gym.make(ENV)
    blob = pack("cleanrl_q:make_q", weights.read_bytes(), 0.99, env.observation_space,
                env.action_space)  # fmt: skip
    assert blob == pack("cleanrl_q:make_q", weights.read_bytes(), 0.99, env.observation_space,
                        env.action_space)  # fmt: skip  # deterministic: one agent, one key
    info = read_info(blob)
    assert (info.factory, info.gamma, info.action_space) == (
        "cleanrl_q:make_q",
        0.99,
        env.action_space,
    )
    assert info.observation_space == env.observation_space
    net = cleanrl_q.make_q(env.observation_space, env.action_space)
    net.load_state_dict(torch.load(weights, weights_only=True))
    obs = _obs()
    with torch.no_grad():
        expected = net(torch.as_tensor(obs)).numpy()
    agent = load_imported(blob)
    np.testing.assert_array_equal(agent.q_fn()(obs), expected)
    assert agent.gamma == 0.99 and model_info(blob).algo == "torch"
    module, _ = build(blob)
    hidden = np.maximum(obs @ mlp_layers(module, (4,))[0][0].T + mlp_layers(module, (4,))[0][1], 0)
    with torch.no_grad():
        np.testing.assert_allclose(hidden, net.network[:2](torch.as_tensor(obs)).numpy(), atol=1e-6)


@pytest.mark.parametrize(
    ("factory", "gamma", "message"),
    [
        ("no_such_module:make_q", 0.99, "factory 'no_such_module:make_q' does not import"),
        ("cleanrl_q:make_wide", 0.99, "does not fit the network of factory 'cleanrl_q:make_wide'"),
        ("cleanrl_q:missing", 0.99, "cleanrl_q has no callable 'missing'"),
        ("cleanrl_q", 0.99, "not an import path"),
        ("cleanrl_q:make_q", 1.5, r"gamma=1.5; allowed: a number in \(0, 1\]"),
    ],
)
def test_a_torch_q_network_that_cannot_be_built_is_refused(
    weights: Path, factory: str, gamma: float, message: str
) -> None:
    env = gym.make(ENV)
    with pytest.raises(ValueError, match=message):
        pack(factory, weights.read_bytes(), gamma, env.observation_space, env.action_space)


def test_weights_that_are_not_a_state_dict_are_refused(tmp_path: Path) -> None:
    env = gym.make(ENV)
    path = tmp_path / "q.pt"
    torch.save(cleanrl_q.make_q(env.observation_space, env.action_space), path)  # a pickle
    with pytest.raises(ValueError, match="not a torch weights file readable with weights_only"):
        pack("cleanrl_q:make_q", path.read_bytes(), 0.99, env.observation_space, env.action_space)
