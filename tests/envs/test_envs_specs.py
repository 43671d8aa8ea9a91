"""Shift specs, thesis grids and make_env (thesis §5.1; docs/thesis.md, docs/architecture.md#stable-public-interfaces, docs/semantics.md#cartpole-length-shift-physics)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.envs.box2d import lunar_lander as ll

from ccalib.envs import PARAMETERS, SHIFTS, make_env, thesis_grid, validate_shift

GRIDS = {
    "CartPole-v1": (15, 0.1, 2.9, "length", 0.5),
    "Acrobot-v1": (16, 0.5, 2.0, "LINK_LENGTH_1", 1.0),
    "MountainCar-v0": (17, 0.001, 0.005, "gravity", 0.0025),
    "LunarLander-v3": (24, -12.0, -0.5, "gravity", -10.0),
}


@pytest.mark.parametrize("env_id", list(GRIDS))
def test_thesis_grid_matches_facts(env_id):
    n, first, last, param, nominal = GRIDS[env_id]
    grid = thesis_grid(env_id)
    assert grid.shape == (n,)
    assert grid[0] == pytest.approx(first, abs=1e-12) and grid[-1] == pytest.approx(last, abs=1e-12)
    assert np.all(np.diff(grid) > 0)
    # no float noise left: every value has at most 10 decimals
    assert np.array_equal(grid, np.round(grid, 10))
    assert SHIFTS[env_id].param == param and SHIFTS[env_id].nominal == nominal
    assert SHIFTS[env_id] is PARAMETERS[env_id][param]
    validate_shift(env_id, param, grid)  # the whole thesis grid is valid


def test_cartpole_grid_values():
    np.testing.assert_array_equal(
        thesis_grid("CartPole-v1"), np.round(np.arange(1, 31, 2) / 10, 10)
    )
    assert 0.3 in thesis_grid("CartPole-v1")  # exact, not 0.30000000000000004


def _shifted_value(spec):
    """A valid value different from the nominal one."""
    hi = spec.high if np.isfinite(spec.high) else spec.nominal * 4 + 1
    value = spec.nominal + 0.37 * (hi - spec.nominal)
    return value if value != spec.nominal else spec.nominal * 0.5


CASES = [(e, p) for e, specs in PARAMETERS.items() for p in specs]


@pytest.mark.parametrize("physics", ["consistent", "reference"])
@pytest.mark.parametrize(("env_id", "param"), CASES)
def test_make_env_applies_each_shift(env_id, param, physics):
    spec = PARAMETERS[env_id][param]
    value = _shifted_value(spec)
    assert spec.contains(np.array([value]))[0]
    env = make_env(env_id, physics=physics, **{param: value})
    env.reset(seed=0)
    if param in ("main_engine_power", "side_engine_power"):
        assert env.get_wrapper_attr(param) == value
    else:
        assert getattr(env.unwrapped, param) == value
    if env_id == "LunarLander-v3" and param in ("wind_power", "turbulence_power"):
        assert env.unwrapped.enable_wind
    env.close()


@pytest.mark.parametrize("param", ["length", "masspole", "masscart"])
def test_cartpole_derived_quantities(param):
    kw = {"length": 1.7, "masspole": 0.4, "masscart": 3.0}
    value = kw[param]
    ref = make_env("CartPole-v1", physics="reference", **{param: value}).unwrapped
    con = make_env("CartPole-v1", physics="consistent", **{param: value}).unwrapped
    # reference = the thesis code's setattr: derived fields stay nominal
    assert ref.polemass_length == 0.1 * 0.5 and ref.total_mass == 0.1 + 1.0
    assert con.polemass_length == con.masspole * con.length
    assert con.total_mass == con.masspole + con.masscart
    assert (con.polemass_length, con.total_mass) != (ref.polemass_length, ref.total_mass)


@pytest.mark.parametrize("physics", ["consistent", "reference"])
@pytest.mark.parametrize("g", [-12.0, -19.5, -20.0, -0.01])
def test_lunarlander_gravity_accepted(g, physics):
    env = make_env("LunarLander-v3", physics=physics, gravity=g)
    env.reset(seed=1)
    # reset rebuilt the Box2D world with the shifted gravity
    assert env.unwrapped.world.gravity[1] == pytest.approx(g)
    for _ in range(5):
        env.step(0)
    env.close()


@pytest.mark.parametrize("g", [0.5, -25.0, 0.0, float("nan"), float("-inf")])
def test_lunarlander_gravity_rejected(g):
    with pytest.raises(ValueError, match=r"gravity.*\[-20, 0\)"):
        make_env("LunarLander-v3", gravity=g)


def test_lunarlander_engine_power_changes_dynamics_and_restores_globals():
    def fall(**kw):
        env = make_env("LunarLander-v3", **kw)
        obs, _ = env.reset(seed=3)
        for _ in range(20):
            obs, *_ = env.step(2)  # main engine
        return obs

    weak, nominal = fall(main_engine_power=0.0), fall()
    assert weak[3] < nominal[3]  # without thrust the lander falls faster
    assert (ll.MAIN_ENGINE_POWER, ll.SIDE_ENGINE_POWER) == (13.0, 0.6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"env_id": "Pong-v5"}, "env_id='Pong-v5'.*allowed"),
        ({"env_id": "CartPole-v1", "pole": 1.0}, "param='pole'.*allowed"),
        ({"env_id": "CartPole-v1", "length": -0.5}, r"length=-0.5.*\[0.05, 5\]"),
        ({"env_id": "CartPole-v1", "masspole": 2.0}, r"masspole=2.0.*\[0.01, 1\]"),
        ({"env_id": "Acrobot-v1", "LINK_MASS_1": 0.0}, "LINK_MASS_1"),
        ({"env_id": "MountainCar-v0", "gravity": -0.001}, "gravity"),
        ({"env_id": "CartPole-v1", "physics": "exact"}, "physics='exact'.*consistent"),
    ],
)
def test_make_env_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env(**kwargs)


def test_validate_shift_arrays():
    validate_shift("CartPole-v1", "length", [0.1, 2.9])
    with pytest.raises(ValueError, match="length=-1.0"):
        validate_shift("CartPole-v1", "length", np.array([0.5, -1.0]))
    with pytest.raises(ValueError, match="empty"):
        validate_shift("CartPole-v1", "length", [])
    with pytest.raises(ValueError, match="not numeric"):
        validate_shift("CartPole-v1", "length", ["long"])
