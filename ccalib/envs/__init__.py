"""Shift specifications, shifted single envs and batched (vectorised) dynamics."""

from ccalib.envs.batched import (
    BatchedAcrobot,
    BatchedCartPole,
    BatchedMountainCar,
    EpisodeSim,
    VectorGymEnv,
    VectorLunarLander,
    make_sim,
)
from ccalib.envs.custom import EnvRef, GymEnv, check_gym_env, check_gym_shift, env_name, env_ref
from ccalib.envs.single import EnginePowerWrapper, apply_shift, make_env
from ccalib.envs.specs import (
    ENV_IDS,
    PARAMETERS,
    PHYSICS_MODES,
    SHIFTS,
    TIME_LIMITS,
    ShiftSpec,
    episode_seed,
    episode_seeds,
    full_params,
    shift_spec,
    thesis_grid,
    validate_shift,
)

__all__ = [
    "ENV_IDS",
    "PARAMETERS",
    "PHYSICS_MODES",
    "SHIFTS",
    "TIME_LIMITS",
    "BatchedAcrobot",
    "BatchedCartPole",
    "BatchedMountainCar",
    "EnginePowerWrapper",
    "EnvRef",
    "EpisodeSim",
    "GymEnv",
    "ShiftSpec",
    "VectorGymEnv",
    "VectorLunarLander",
    "apply_shift",
    "check_gym_env",
    "check_gym_shift",
    "env_name",
    "env_ref",
    "episode_seed",
    "episode_seeds",
    "full_params",
    "make_env",
    "make_sim",
    "shift_spec",
    "thesis_grid",
    "validate_shift",
]
