"""DQN, Double DQN and CQL-DQN on stable-baselines3 with the thesis presets (thesis App. B)."""

from ccalib.agents.algorithms import ALGO_CLASSES, CQLDQN, ComposableDQN, DoubleDQN
from ccalib.agents.presets import (
    ALGOS,
    ENV_IDS,
    PRESETS,
    R_MIN,
    RETURN_RANGE,
    REWARD_THRESHOLDS,
    resolve_hparams,
    validate_hparams,
)
from ccalib.agents.training import (
    MemoryWriter,
    TrainedAgent,
    build_model,
    hidden_layers,
    q_function,
    train,
)

__all__ = [
    "ALGOS",
    "ALGO_CLASSES",
    "CQLDQN",
    "ENV_IDS",
    "PRESETS",
    "RETURN_RANGE",
    "REWARD_THRESHOLDS",
    "R_MIN",
    "ComposableDQN",
    "DoubleDQN",
    "MemoryWriter",
    "TrainedAgent",
    "build_model",
    "hidden_layers",
    "q_function",
    "resolve_hparams",
    "train",
    "validate_hparams",
]
