"""The smallest honest experiment: two CartPole seeds, two calibrators, two shift values;
and a smaller one for tests of a command or a deployment rather than of the numbers."""

import copy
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

# one seed, CC-DISC only: 4 jobs (train, uncalibrated evaluate, calibrate, evaluate)
SMALL_SPEC: dict[str, Any] = copy.deepcopy(TINY_SPEC)
SMALL_SPEC["agents"]["seeds"] = 1
SMALL_SPEC["calibration"]["methods"] = SMALL_SPEC["calibration"]["methods"][:1]
