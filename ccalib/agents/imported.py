"""Agents ccalib did not train: a user's own stable-baselines3 DQN or sb3-contrib QR-DQN zip,
checked against the env.

Conformal calibration is post hoc (thesis §6.3): any trained Q-network can be calibrated
without retraining. :func:`model_info` reads what a zip claims (algorithm, discount, spaces)
without building the network; :func:`check_model_spaces` refuses a model whose spaces are not
the environment's; :func:`load_imported` loads it with the same batched Q adapter as ccalib's
own agents (:func:`ccalib.agents.training.q_function`).

A plain torch Q-network (a factory and its weights, packed by :mod:`ccalib.agents.torchnet`)
is an agent too, of algo ``"torch"``.

Supported: SB3 ``DQN`` zips (ccalib's Double DQN and CQL-DQN included) and sb3-contrib
``QRDQN`` zips, each with its ``MlpPolicy`` or ``CnnPolicy``, on a ``Box`` observation space of
any shape and a ``Discrete`` action space. A QR-DQN's Q-value is the mean of its quantiles
(Q(s, a) = (1/N) sum_i theta_i(s, a), Dabney et al. 2018); reading a QR-DQN zip needs the
sb3-contrib package, imported only then. Other algorithms (PPO, A2C, SAC, ...) are refused,
naming the zip's algorithm and policy.

A model file is data here, never code: SB3's zip holds cloudpickled objects, and SB3's own
``load`` would run whatever they carry. ccalib never unpickles them. It rebuilds the spaces,
discount and network from the readable JSON beside each pickle and loads the weights with
``torch.load(..., weights_only=True)`` (:mod:`ccalib.agents.sb3zip`); a zip whose needed field
exists only as a pickle is refused with a ValueError naming the zip entry and the field.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from ccalib.agents import torchnet
from ccalib.agents.sb3zip import build_model
from ccalib.agents.training import (
    QFn,
    _isolated_global_state,
    _read_model_data,
    hidden_layers,
    q_function,
)

TORCH = "torch"
"""The ``algo`` of a plain torch Q-network (:mod:`ccalib.agents.torchnet`)."""


@dataclass(frozen=True)
class ModelInfo:
    """What an SB3 zip says about itself: ``algo`` (``dqn``, ccalib's ``ddqn`` / ``cql``, or
    ``qrdqn``), the discount ``gamma``, its spaces, and ``sha256`` of its bytes (the agent's
    identity)."""

    algo: str
    gamma: float
    observation_space: gym.Space
    action_space: gym.Space
    sha256: str


def sha256(blob: bytes) -> str:
    """Hex SHA-256 of ``blob``."""
    return hashlib.sha256(blob).hexdigest()


def model_info(blob: bytes, name: str = "model") -> ModelInfo:
    """The :class:`ModelInfo` of an SB3 DQN or sb3-contrib QR-DQN zip, read without
    unpickling anything; ValueError naming ``name`` and why otherwise (not a zip, no model
    data, another algorithm or policy, a needed field stored only as a pickle, a QR-DQN zip
    without sb3-contrib installed)."""
    if torchnet.is_qnet(bytes(blob)):
        qnet = torchnet.read_info(bytes(blob), name)
        return ModelInfo(TORCH, qnet.gamma, qnet.observation_space, qnet.action_space,
                         sha256(bytes(blob)))  # fmt: skip
    data = _read_model_data(bytes(blob), name)
    return ModelInfo(
        algo=data.algo,
        gamma=data.gamma,
        observation_space=data.observation_space,
        action_space=data.action_space,
        sha256=sha256(bytes(blob)),
    )


def check_model_spaces(
    info: ModelInfo, observation_space: gym.Space, action_space: gym.Space, env: str
) -> None:
    """ValueError, naming both spaces, unless the model's spaces are the env's.

    SB3 trains an image policy on channel-first images, wrapping a channel-last env in
    ``VecTransposeImage``: its zip's observation space is (C, H, W) where the env's is
    (H, W, C). Such a model is refused too (ccalib gives a model the env's observations as the
    env makes them), the message saying so.
    """
    for what, stored, expected in (
        ("observation", info.observation_space, observation_space),
        ("action", info.action_space, action_space),
    ):
        if stored != expected:
            raise ValueError(
                f"the model's {what} space {stored} does not match {env}'s {what} space "
                f"{expected}{_transposed_hint(stored, expected)}"
            )


def _transposed_hint(stored: gym.Space, expected: gym.Space) -> str:
    """A sentence when ``stored`` is the (H, W, C) image space ``expected`` as (C, H, W)."""
    shape, env_shape = tuple(stored.shape or ()), tuple(expected.shape or ())
    if len(shape) != 3 or shape != (env_shape[-1:] + env_shape[:-1]) or shape == env_shape:
        return ""
    return (
        " (the model saw the env's channel-last images transposed to channel-first, as SB3's "
        "VecTransposeImage does; ccalib gives it the env's observations untransposed)"
    )


@dataclass
class ImportedAgent:
    """A loaded agent with its discount: an SB3 DQN or sb3-contrib QR-DQN (``model`` the SB3
    algorithm), or a plain torch Q-network (``model`` its ``nn.Module``,
    :mod:`ccalib.agents.torchnet`); :meth:`q_fn` as for ccalib's own agents."""

    model: OffPolicyAlgorithm | th.nn.Module
    algo: str
    gamma: float
    hparams: Mapping[str, Any]

    def q_fn(self) -> QFn:
        """(B, *obs_shape) or flattened (B, prod(obs_shape)) float32 -> (B, n_actions) float32
        Q-values of the online network (a QR-DQN's: the mean of its quantiles)."""
        if isinstance(self.model, th.nn.Module):
            return torchnet.q_function(self.model, self.observation_shape)
        return q_function(self.model)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        """The network's observation shape."""
        if isinstance(self.model, th.nn.Module):
            return tuple(self.hparams["observation_shape"])
        return tuple(self.model.observation_space.shape or ())

    def embedding(self) -> list[tuple[Any, Any]]:
        """The hidden Linear layers (weight (out, in), bias (out,)) of the Q-network, for
        CC-NN's ``features="embedding"``; ValueError unless it is an MLP."""
        if isinstance(self.model, th.nn.Module):
            return torchnet.mlp_layers(self.model, self.observation_shape)
        return hidden_layers(self.model)


def load_imported(blob: bytes, name: str = "model") -> ImportedAgent:
    """Load an SB3 DQN or sb3-contrib QR-DQN zip (:mod:`ccalib.agents.sb3zip`) or a packed
    torch Q-network (:mod:`ccalib.agents.torchnet`) on the CPU without unpickling anything and
    without touching the caller's global RNG state."""
    if torchnet.is_qnet(bytes(blob)):
        with _isolated_global_state():
            module, info = torchnet.build(bytes(blob), name)
        shape = list(info.observation_space.shape)
        return ImportedAgent(model=module, algo=TORCH, gamma=info.gamma,
                             hparams={"gamma": info.gamma, "observation_shape": shape})  # fmt: skip
    data = _read_model_data(bytes(blob), name)
    with _isolated_global_state():
        model = build_model(bytes(blob), name, data)
    return ImportedAgent(
        model=model, algo=data.algo, gamma=data.gamma, hparams={"gamma": data.gamma}
    )
