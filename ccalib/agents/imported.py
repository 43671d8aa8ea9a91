"""Agents ccalib did not train: a user's own stable-baselines3 DQN zip, checked against the env.

Conformal calibration is post hoc (thesis §6.3): any trained Q-network can be calibrated
without retraining. :func:`model_info` reads what a zip claims (algorithm, discount, spaces)
without building the network; :func:`check_model_spaces` refuses a model whose spaces are not
the environment's; :func:`load_imported` loads it with the same batched Q adapter as ccalib's
own agents (:func:`ccalib.agents.training.q_function`).

Supported: SB3 ``DQN`` zips (any ``DQNPolicy``, ccalib's Double DQN and CQL-DQN included).
SB3-contrib's QR-DQN is not supported: its quantile head would fit the Q interface (Q(s, a) =
the mean of the quantiles), but sb3-contrib is not a dependency of ccalib.
The zip holds cloudpickled objects: load files from trusted sources only (as with any SB3 model).
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from stable_baselines3 import DQN
from stable_baselines3.dqn.policies import DQNPolicy

from ccalib.agents.algorithms import ALGO_CLASSES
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
    """The :class:`ModelInfo` of an SB3 DQN zip; ValueError naming ``name`` and why otherwise
    (not a zip, no model data, not a DQN)."""
    data = _read_model_data(bytes(blob), name)
    policy = data.get("policy_class")
    if not (isinstance(policy, type) and issubclass(policy, DQNPolicy)):
        what = getattr(policy, "__name__", repr(policy))
        raise ValueError(
            f"{name} is not a stable-baselines3 DQN model (policy {what}); "
            "supported: DQN zips (DQNPolicy)"
        )
    return ModelInfo(
        algo=str(data.get("ccalib_algo", "dqn")),
        gamma=float(data.get("gamma", 0.99)),
        observation_space=data["observation_space"],
        action_space=data["action_space"],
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
    """Load an SB3 DQN zip on the CPU without touching the caller's global RNG state."""
    info = model_info(blob, name)
    cls = ALGO_CLASSES.get(info.algo, DQN)
    with _isolated_global_state():
        model = cls.load(io.BytesIO(bytes(blob)), device="cpu")
    return ImportedAgent(
        model=model, algo=info.algo, gamma=info.gamma, hparams={"gamma": info.gamma}
    )
