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
any shape and a ``Discrete`` action space. SB3 trains on channel-last (H, W, C) uint8 images
transposed to (C, H, W) (``VecTransposeImage``); such a model is the env's
(:func:`check_model_spaces`), takes the env's images and transposes them itself, in its
Q-values and in its embedding for CC-NN (:attr:`ImportedAgent.transposed`). A QR-DQN's
Q-value is the mean of its quantiles (Q(s, a) = (1/N) sum_i theta_i(s, a), Dabney et al.
2018); reading a QR-DQN zip needs the sb3-contrib package, imported only then. Other
algorithms (PPO, A2C, SAC, ...) are refused, naming the zip's algorithm and policy.

A model file is data here, never code: SB3's zip holds cloudpickled objects, and SB3's own
``load`` would run whatever they carry. ccalib never unpickles them. It rebuilds the spaces,
discount and network from the readable JSON beside each pickle and loads the weights with
``torch.load(..., weights_only=True)`` (:mod:`ccalib.agents.sb3zip`); a zip whose needed field
exists only as a pickle is refused with a ValueError naming the zip entry and the field.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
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


def sb3_space(observation_space: gym.Space) -> gym.Space:
    """The observation space SB3 trains on for an env observing ``observation_space``:
    ``VecTransposeImage``'s (C, H, W) of a channel-last (H, W, C) image, else the space itself.

    SB3 decides as ``BaseAlgorithm._wrap_env`` does: it transposes a space that
    ``is_image_space`` (a uint8 Box of three axes, bounds 0 and 255) and not
    ``is_image_space_channels_first`` (whose smallest axis is not the first; SB3's warning
    about a smallest middle axis is silenced, the space still counts as channel-last)."""
    from stable_baselines3.common.preprocessing import (
        is_image_space,
        is_image_space_channels_first,
    )
    from stable_baselines3.common.vec_env import VecTransposeImage

    if not isinstance(observation_space, gym.spaces.Box) or not is_image_space(observation_space):
        return observation_space
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        if is_image_space_channels_first(observation_space):
            return observation_space
        return VecTransposeImage.transpose_space(observation_space)


def channel_last_source(model_space: gym.Space) -> gym.spaces.Box | None:
    """The channel-last (H, W, C) env space that SB3 transposes to a model's (C, H, W)
    ``model_space`` (:func:`sb3_space`), or None when SB3 transposes none to it.

    This is what a model's bytes alone say of its env: SB3 trains a channel-first image
    policy on a channel-last env transposed, so such a model takes the env's (H, W, C)
    images. A channel-first env whose images SB3 took as they were (its smallest axis first,
    such as highway-env's (stack, W, H) grayscale) has the same model space: only the env's
    own space tells the two apart (:meth:`ImportedAgent.for_env`)."""
    shape = tuple(getattr(model_space, "shape", None) or ())
    if not isinstance(model_space, gym.spaces.Box) or len(shape) != 3:
        return None
    source = gym.spaces.Box(
        low=np.transpose(model_space.low, (1, 2, 0)),
        high=np.transpose(model_space.high, (1, 2, 0)),
        dtype=model_space.dtype.type,
    )
    transposed = sb3_space(source)
    return source if transposed is not source and transposed == model_space else None


def is_transposed(model_space: gym.Space, observation_space: gym.Space | None = None) -> bool:
    """Whether the model takes the env's images transposed: its space is SB3's
    ``VecTransposeImage`` (C, H, W) of the env's (H, W, C) ``observation_space``
    (:func:`sb3_space`); without the env's space, whether SB3 transposes some channel-last
    space to it (:func:`channel_last_source`)."""
    if observation_space is None:
        return channel_last_source(model_space) is not None
    return model_space != observation_space and sb3_space(observation_space) == model_space


def check_model_spaces(
    info: ModelInfo, observation_space: gym.Space, action_space: gym.Space, env: str
) -> None:
    """ValueError, naming both spaces, unless the model's spaces are the env's.

    SB3 trains an image policy on channel-first images, wrapping a channel-last env in
    ``VecTransposeImage``: a zip's observation space (C, H, W) where the env's is (H, W, C)
    is the env's when it is that transposition (same bounds and dtype, and an image SB3
    transposes: :func:`sb3_space`); the agent then transposes the env's observations
    (:func:`is_transposed`). Any other difference is refused.
    """
    for what, stored, expected in (
        ("observation", info.observation_space, observation_space),
        ("action", info.action_space, action_space),
    ):
        if stored == expected or (what == "observation" and is_transposed(stored, expected)):
            continue
        hint = (
            " (nor SB3's VecTransposeImage of it: the (C, H, W) of a channel-last uint8 image "
            "in 0 .. 255)"
            if len(getattr(stored, "shape", None) or ()) == 3
            else ""
        )
        raise ValueError(
            f"the model's {what} space {stored} does not match {env}'s {what} space "
            f"{expected}{hint}"
        )


@dataclass
class ImportedAgent:
    """A loaded agent with its discount: an SB3 DQN or sb3-contrib QR-DQN (``model`` the SB3
    algorithm), or a plain torch Q-network (``model`` its ``nn.Module``,
    :mod:`ccalib.agents.torchnet`); :meth:`q_fn` as for ccalib's own agents.

    ``transposed``: the env gives channel-last (H, W, C) images that SB3 transposed to the
    model's (C, H, W) (``VecTransposeImage``): :meth:`q_fn` and :meth:`embedding` take the
    env's observations, (B, H, W, C) or flattened (B, H * W * C), and transpose them."""

    model: OffPolicyAlgorithm | th.nn.Module
    algo: str
    gamma: float
    hparams: Mapping[str, Any]
    transposed: bool = False

    def q_fn(self) -> QFn:
        """(B, *env_obs_shape) or flattened (B, prod(env_obs_shape)) float32 -> (B, n_actions)
        float32 Q-values of the online network (a QR-DQN's: the mean of its quantiles); a
        transposed agent also takes the network's own (B, C, H, W), as SB3's ``predict``."""
        if isinstance(self.model, th.nn.Module):
            return torchnet.q_function(self.model, self.observation_shape)
        return q_function(self.model, transposed=self.transposed)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        """The network's observation shape."""
        if isinstance(self.model, th.nn.Module):
            return tuple(self.hparams["observation_shape"])
        return tuple(self.model.observation_space.shape or ())

    @property
    def env_observation_shape(self) -> tuple[int, ...]:
        """The env's observation shape: the network's, or its (H, W, C) when transposed."""
        shape = self.observation_shape
        return (*shape[1:], shape[0]) if self.transposed else shape

    def for_env(self, observation_space: gym.Space) -> ImportedAgent:
        """This agent for an env observing ``observation_space``: transposed exactly when its
        network's space is SB3's transposition of it (:func:`is_transposed`)."""
        if isinstance(self.model, th.nn.Module):
            return self
        space = self.model.observation_space
        return replace(self, transposed=is_transposed(space, observation_space))

    def embedding(self) -> list[tuple[Any, ...]]:
        """The hidden layers of the Q-network for CC-NN's ``features="embedding"`` (thesis
        §6.2): an MLP's Linear layers (weight (out, in), bias (out,)), or NatureCNN's image
        input, Conv2d and Linear layers (:func:`ccalib.agents.training.hidden_layers`); they
        take the env's flattened observations (B, prod(env_obs_shape)), as :meth:`q_fn`."""
        if isinstance(self.model, th.nn.Module):
            return torchnet.mlp_layers(self.model, self.observation_shape)
        return hidden_layers(self.model, transposed=self.transposed)


def load_imported(
    blob: bytes, name: str = "model", observation_space: gym.Space | None = None
) -> ImportedAgent:
    """Load an SB3 DQN or sb3-contrib QR-DQN zip (:mod:`ccalib.agents.sb3zip`) or a packed
    torch Q-network (:mod:`ccalib.agents.torchnet`) on the CPU without unpickling anything and
    without touching the caller's global RNG state.

    ``observation_space``: the env's; the agent transposes its images when the model's space
    is SB3's transposition of it (:func:`is_transposed`), and a space that is neither the
    model's nor that is refused (:func:`check_model_spaces`'s message). Without it the
    model's bytes decide: a channel-first image model that SB3 made of a channel-last env
    (:func:`channel_last_source`) takes channel-last images."""
    if torchnet.is_qnet(bytes(blob)):
        with _isolated_global_state():
            module, info = torchnet.build(bytes(blob), name)
        shape = list(info.observation_space.shape)
        return ImportedAgent(model=module, algo=TORCH, gamma=info.gamma,
                             hparams={"gamma": info.gamma, "observation_shape": shape})  # fmt: skip
    data = _read_model_data(bytes(blob), name)
    if observation_space is not None:
        claimed = ModelInfo(data.algo, data.gamma, data.observation_space, data.action_space, "")
        check_model_spaces(claimed, observation_space, data.action_space, name)
    with _isolated_global_state():
        model = build_model(bytes(blob), name, data)
    return ImportedAgent(
        model=model, algo=data.algo, gamma=data.gamma, hparams={"gamma": data.gamma},
        transposed=is_transposed(data.observation_space, observation_space),
    )  # fmt: skip
