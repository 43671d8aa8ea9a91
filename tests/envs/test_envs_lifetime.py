"""Simulator lifetimes: every EpisodeSim is a context manager whose close() releases it."""

from __future__ import annotations

import numpy as np
import pytest

import ccalib.envs
import ccalib.envs.batched
from ccalib.envs import ENV_IDS, EpisodeSim, make_sim


def test_split_modules_keep_both_import_paths():
    names = [
        "BatchedAcrobot",
        "BatchedCartPole",
        "BatchedMountainCar",
        "EpisodeSim",
        "VectorLunarLander",
        "make_sim",
    ]
    for name in names:
        assert getattr(ccalib.envs, name) is getattr(ccalib.envs.batched, name)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_sim_is_a_context_manager(env_id):
    with make_sim(env_id) as sim:
        assert isinstance(sim, EpisodeSim) and sim.env_id == env_id
        obs = sim.reset(np.array([3, 4]))
        assert obs.shape == (2, sim.obs_dim)
        sim.step(np.zeros(2, dtype=np.int64))
    sim.close()  # idempotent


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0", "Acrobot-v1"])
def test_numpy_sim_close_is_a_no_op(env_id):
    sim = make_sim(env_id)
    sim.reset(np.array([1, 2, 3]))
    before = sim.obs.copy()
    sim.close()
    np.testing.assert_array_equal(sim.obs, before)  # still usable: nothing was released
    sim.step(np.zeros(3, dtype=np.int64))


def test_lunarlander_with_block_closes_its_vector_env(vector_envs):
    with make_sim("LunarLander-v3") as sim:
        sim.begin(np.array([5, 6]), capacity=2)
        assert len(vector_envs) == 1 and not vector_envs[0].closed
    assert vector_envs[0].closed


def test_lunarlander_closes_on_error_and_can_begin_again(vector_envs):
    with pytest.raises(RuntimeError, match="boom"), make_sim("LunarLander-v3") as sim:
        sim.begin(np.array([5]), capacity=1)
        raise RuntimeError("boom")
    assert [v.closed for v in vector_envs] == [True]
    sim.begin(np.array([7]), capacity=1)  # a new pool after close
    assert [v.closed for v in vector_envs] == [True, False]
    sim.close()
    assert [v.closed for v in vector_envs] == [True, True]


def test_lunarlander_new_width_closes_the_old_pool(vector_envs):
    with make_sim("LunarLander-v3") as sim:
        sim.begin(np.array([1, 2]), capacity=2)
        sim.begin(np.array([1, 2]), capacity=2)  # same width: the pool is reused
        assert len(vector_envs) == 1
        sim.begin(np.array([1, 2, 3]), capacity=3)
        assert [v.closed for v in vector_envs] == [True, False]
    assert all(v.closed for v in vector_envs)
