"""An env nobody here wrote: highway-env's ``highway-fast-v0``, DQN agents trained as
highway-env's documentation trains them, calibrated by ccalib from their model files, and
evaluated as the traffic gets denser (``config.vehicles_density``, a key of the env's
``config`` constructor keyword).

From the repository root (``pip install highway-env``, in the ``dev`` extra)::

    .venv/bin/python experiments/examples/highway_density.py --out highway --seeds 3
    .venv/bin/ccalib run highway/highway-density.yaml

The first command trains the agents with plain stable-baselines3 (ccalib plays no part: these
are "your own" models) and writes ``highway/seed<N>.zip`` and the spec beside them; the second
calibrates each model and evaluates it over the density grid. The observation is highway-env's
default ``Kinematics`` matrix (5 vehicles x 5 features), so the spec calibrates with CC-NN on
the flattened 25-dimensional state and on the Q-network's penultimate features; CC-DISC's grid
over 25 dimensions would have 10^25 cells and is refused.

Returns: each step's reward is normalised to [0, 1] by the env (``normalize_reward: True``) and
an episode lasts at most ``duration`` = 30 steps, so returns lie in [0, 30] and ``r_min: 0`` is
the env's floor (a crash at the first step).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import torch
import yaml
from stable_baselines3 import DQN

ENV_ID = "highway-fast-v0"
DENSITIES = [1.0, 2.0, 3.0]  # 1.0 is highway-env's default (the nominal env)


def train(path: Path, steps: int, seed: int) -> None:
    """A DQN with highway-env's documented hyperparameters, saved at ``path``."""
    import highway_env  # noqa: F401 — registers highway-fast-v0

    torch.set_num_threads(1)
    model = DQN("MlpPolicy", gym.make(ENV_ID), policy_kwargs={"net_arch": [256, 256]},
                learning_rate=5e-4, buffer_size=15_000, learning_starts=200, batch_size=32,
                gamma=0.8, train_freq=1, gradient_steps=1, target_update_interval=50,
                seed=seed, device="cpu", verbose=0)  # fmt: skip
    model.learn(total_timesteps=steps)
    model.save(path)


def spec(models: list[Path], episodes: int) -> dict:
    return {
        "name": "highway-density",
        "env": ENV_ID,
        "env_module": "highway_env",
        "agents": {
            "models": [{"path": str(m), "seed": i} for i, m in enumerate(models)],
            "threshold": 0,
            "nominal_episodes": 20,
        },
        "calibration": {
            "transitions": 3_000,
            "methods": [
                {"name": "cc-nn", "k": 50},
                {
                    "name": "cc-nn",
                    "k": 50,
                    "label": "cc-nn-embedding",
                    "options": {"features": "embedding"},
                },
            ],
        },
        "evaluation": {
            "episodes": episodes,
            "r_min": 0,
            "shift": {"kwarg": "config.vehicles_density", "values": DENSITIES},
        },
        "report": {"reps": 10_000},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("highway"))
    parser.add_argument("--steps", type=int, default=20_000, help="training steps per agent")
    parser.add_argument("--seeds", type=int, default=3, help="agents 0 .. seeds-1")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per shift value")
    parser.add_argument("--spec-only", action="store_true", help="write the spec, train nothing")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    models = [args.out / f"seed{s}.zip" for s in range(args.seeds)]
    for seed, model in enumerate(models):
        if not args.spec_only and not model.exists():
            train(model, args.steps, seed)
            print(f"trained {model}", flush=True)
    spec_path = args.out / "highway-density.yaml"
    spec_path.write_text(yaml.safe_dump(spec([m.resolve() for m in models], args.episodes),
                                        sort_keys=False))  # fmt: skip
    print(f"wrote {spec_path}; next: ccalib run {spec_path}")


if __name__ == "__main__":
    main()
