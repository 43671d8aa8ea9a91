"""Agents ccalib did not train: a user's own stable-baselines3 DQN zip, checked against the env.

Conformal calibration is post hoc (thesis §6.3): any trained Q-network can be calibrated
without retraining. :func:`model_info` reads what a zip claims (algorithm, discount, spaces)
without building the network; :func:`check_model_spaces` refuses a model whose spaces are not
the environment's; :func:`load_imported` loads it with the same batched Q adapter as ccalib's
own agents (:func:`ccalib.agents.training.q_function`).

Supported: SB3 ``DQN`` zips with SB3's ``MlpPolicy`` (ccalib's Double DQN and CQL-DQN
included). SB3-contrib's QR-DQN is not supported: its quantile head would fit the Q interface
(Q(s, a) = the mean of the quantiles), but sb3-contrib is not a dependency of ccalib.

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
from stable_baselines3 import DQN

from ccalib.agents.sb3zip import build_model
from ccalib.agents.training import QFn, _isolated_global_state, _read_model_data, q_function


@dataclass(frozen=True)
class ModelInfo:
    """What an SB3 zip says about itself: ``algo`` (``dqn``, or ccalib's ``ddqn`` / ``cql``),
    the discount ``gamma``, its spaces, and ``sha256`` of its bytes (the agent's identity)."""

    algo: str
    gamma: float
    observation_space: gym.Space
    action_space: gym.Space
    sha256: str


def sha256(blob: bytes) -> str:
    """Hex SHA-256 of ``blob``."""
    return hashlib.sha256(blob).hexdigest()


def model_info(blob: bytes, name: str = "model") -> ModelInfo:
    """The :class:`ModelInfo` of an SB3 DQN zip, read without unpickling anything; ValueError
    naming ``name`` and why otherwise (not a zip, no model data, not a DQN with an MLP policy,
    a needed field stored only as a pickle)."""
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
    """ValueError, naming both spaces, unless the model's spaces are the env's."""
    for what, stored, expected in (
        ("observation", info.observation_space, observation_space),
        ("action", info.action_space, action_space),
    ):
        if stored != expected:
            raise ValueError(
                f"the model's {what} space {stored} does not match {env}'s {what} space {expected}"
            )


@dataclass
class ImportedAgent:
    """A loaded SB3 DQN with its discount; :meth:`q_fn` as for ccalib's own agents."""

    model: DQN
    algo: str
    gamma: float
    hparams: Mapping[str, Any]

    def q_fn(self) -> QFn:
        """(B, obs_dim) float32 -> (B, n_actions) float32 Q-values of the online network."""
        return q_function(self.model)


def load_imported(blob: bytes, name: str = "model") -> ImportedAgent:
    """Load an SB3 DQN zip on the CPU without unpickling anything (:mod:`ccalib.agents.sb3zip`)
    and without touching the caller's global RNG state."""
    data = _read_model_data(bytes(blob), name)
    with _isolated_global_state():
        model = build_model(bytes(blob), name, data)
    return ImportedAgent(
        model=model, algo=data.algo, gamma=data.gamma, hparams={"gamma": data.gamma}
    )
