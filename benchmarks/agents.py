"""Trained benchmark agents: thesis-preset DQN per env, trained once and cached.

``trained_agent(env_id)`` trains ``ccalib.agents.train(env_id, "dqn", seed=0, thesis preset)``
on the first call (LunarLander 100k steps: a few CPU-minutes) and stores the SB3 zip under
``benchmarks/.cache/`` (gitignored); later calls load it.

    .venv/bin/python -m benchmarks.agents LunarLander-v3 CartPole-v1   # warm the cache
"""

from __future__ import annotations

import sys
from pathlib import Path

from ccalib.agents import TrainedAgent, resolve_hparams, train

CACHE = Path(__file__).parent / ".cache"


def cache_path(env_id: str, steps: int) -> Path:
    """Where the thesis-preset DQN for ``env_id`` trained for ``steps`` steps is cached."""
    return CACHE / f"dqn_thesis_{env_id}_{steps}.zip"


def trained_agent(env_id: str) -> TrainedAgent:
    """The thesis-preset DQN (seed 0) for ``env_id``, from the cache or trained now."""
    hp = resolve_hparams(env_id, "dqn", "thesis")
    path = cache_path(env_id, hp["total_timesteps"])
    if path.exists():
        return TrainedAgent.from_bytes(path.read_bytes(), env_id, "dqn", seed=0, hparams=hp)
    print(f"training {env_id} DQN ({hp['total_timesteps']:,} steps) for the cache ...", flush=True)
    agent = train(env_id, "dqn", 0, hp)
    CACHE.mkdir(exist_ok=True)
    path.write_bytes(agent.to_bytes())
    return agent


if __name__ == "__main__":
    for name in sys.argv[1:]:
        trained_agent(name)
