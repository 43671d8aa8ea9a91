"""Batched episode simulators: B episodes stepped at once, each with its own parameters.

CartPole, MountainCar and Acrobot are re-implemented in numpy so that one call steps every
running episode; they reproduce gymnasium's single envs exactly (same float64 operations in
the same order, same float32 observations, same reward / termination / TimeLimit rules, and
the same initial states for the same reset seeds). LunarLander (Box2D) has no numpy dynamics
and steps a pool of unwrapped gymnasium envs, only those with a live episode.

Every simulator implements :class:`~ccalib.envs.sim_base.EpisodeSim` (a queue of episodes, at
most ``capacity`` running at once) and is a context manager. The pieces live in
``sim_base`` (interface), ``sim_numpy`` (shared numpy book-keeping), ``sim_cartpole``,
``sim_mountaincar``, ``sim_acrobot`` and ``sim_lunarlander``; this module picks one by env id.
"""

from __future__ import annotations

from ccalib.envs.custom import GymEnv
from ccalib.envs.sim_acrobot import BatchedAcrobot
from ccalib.envs.sim_base import EpisodeSim, ParamValues
from ccalib.envs.sim_cartpole import BatchedCartPole
from ccalib.envs.sim_gym import VectorGymEnv
from ccalib.envs.sim_lunarlander import VectorLunarLander
from ccalib.envs.sim_mountaincar import BatchedMountainCar
from ccalib.envs.specs import check_env_id

__all__ = [
    "BatchedAcrobot",
    "BatchedCartPole",
    "BatchedMountainCar",
    "EpisodeSim",
    "ParamValues",
    "VectorGymEnv",
    "VectorLunarLander",
    "make_sim",
]

_SIMS: dict[str, type[EpisodeSim]] = {
    "CartPole-v1": BatchedCartPole,
    "MountainCar-v0": BatchedMountainCar,
    "Acrobot-v1": BatchedAcrobot,
    "LunarLander-v3": VectorLunarLander,
}


def make_sim(env_id: str | GymEnv, physics: str = "consistent") -> EpisodeSim:
    """The batched simulator of ``env_id`` (numpy dynamics, or a vector env for LunarLander);
    a :class:`~ccalib.envs.custom.GymEnv` runs through gymnasium's vector env.

    Use it as a context manager (``with make_sim(env_id) as sim: ...``) or call
    :meth:`~ccalib.envs.sim_base.EpisodeSim.close` when done.
    """
    if isinstance(env_id, GymEnv):
        return VectorGymEnv(env_id, physics)
    check_env_id(env_id)
    return _SIMS[env_id](physics)
