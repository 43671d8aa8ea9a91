"""The smallest honest experiment: two CartPole seeds, two calibrators, two shift values."""

from typing import Any

TINY_SPEC: dict[str, Any] = {
    "name": "tiny",
    "env": "CartPole-v1",
    "agents": {
        "seeds": 2,
        "overrides": {"total_timesteps": 1500, "learning_starts": 200},
        "threshold": 0,
        "nominal_episodes": 5,
    },
    "calibration": {
        "transitions": 1000,
        "methods": [
            {"name": "cc-disc", "alpha": 0.1, "bins": 4, "min_calib": 10, "max_calib": 100},
            {"name": "cc-nn", "alpha": 0.1, "k": 20},
        ],
    },
    "evaluation": {"episodes": 5, "shift": {"values": [0.5, 1.5]}},
    "report": {"reps": 1000},
}
