"""Presets equal thesis Table B.1 / B.3 (docs/thesis.md) and rl-zoo3; overrides and validation."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from ccalib import envs
from ccalib.agents import ALGOS, ENV_IDS, PRESETS, R_MIN, REWARD_THRESHOLDS, resolve_hparams
from ccalib.agents.presets import validate_hparams

TABLE_B1_PAGE = Path(__file__).resolve().parents[2] / "docs" / "thesis.md"
ENV_COLUMNS = ("Acrobot-v1", "CartPole-v1", "LunarLander-v3", "MountainCar-v0")
# Thesis Table B.1 as transcribed in docs/thesis.md, column order Acrobot, CartPole, LunarLander,
# MountainCar. Independent of the package's table: typed in again from the reference.
TABLE_B1 = {
    "total_timesteps": (100_000, 50_000, 100_000, 120_000),
    "learning_rate": (6.3e-4, 3.0e-4, 6.3e-4, 4.0e-3),
    "batch_size": (128, 64, 128, 128),
    "buffer_size": (50_000, 100_000, 50_000, 10_000),
    "learning_starts": (0, 1_000, 0, 1_000),
    "gamma": (0.99, 0.99, 0.99, 0.98),
    "target_update_interval": (250, 10, 250, 600),
    "train_freq": (4, 256, 4, 16),
    "gradient_steps": (-1, 128, 1, 8),
    "exploration_fraction": (0.12, 0.16, 0.12, 0.20),
    "exploration_final_eps": (0.10, 0.04, 0.10, 0.07),
}
CQL_BETA = (1.0, 1.0, 0.1, 2.0)
TABLE_B1_ROWS = {
    "training steps": "total_timesteps",
    "learning_rate": "learning_rate",
    "batch_size": "batch_size",
    "buffer_size": "buffer_size",
    "learning_starts": "learning_starts",
    "gamma": "gamma",
    "target_update_interval": "target_update_interval",
    "train_freq": "train_freq",
    "gradient_steps": "gradient_steps",
    "exploration_fraction": "exploration_fraction",
    "exploration_final_eps": "exploration_final_eps",
    "CQL beta (thesis table)": "cql_beta",
}


@pytest.mark.parametrize("key", sorted(TABLE_B1))
@pytest.mark.parametrize("col", range(4))
def test_thesis_dqn_preset_equals_table_b1(key: str, col: int) -> None:
    hp = resolve_hparams(ENV_COLUMNS[col], "dqn")
    assert hp[key] == TABLE_B1[key][col]
    assert type(hp[key]) is type(TABLE_B1[key][col])
    assert hp["net_arch"] == [256, 256]
    assert "cql_beta" not in hp


@pytest.mark.parametrize("col", range(4))
@pytest.mark.parametrize("algo", ["ddqn", "cql"])
def test_thesis_variants_use_lr_3e4_and_table_beta(col: int, algo: str) -> None:
    env_id = ENV_COLUMNS[col]
    hp, dqn = resolve_hparams(env_id, algo), resolve_hparams(env_id, "dqn")
    assert hp["learning_rate"] == 3e-4
    rest = {k: v for k, v in hp.items() if k not in ("learning_rate", "cql_beta")}
    assert rest == {k: v for k, v in dqn.items() if k != "learning_rate"}
    if algo == "cql":
        assert hp["cql_beta"] == CQL_BETA[col]
    else:
        assert "cql_beta" not in hp


def _first_number(cell: str) -> float:
    """'100,000 (120,000 for ...)' -> 100000.0; '3.0e-4 (rl-zoo3 ...)' -> 3e-4."""
    match = re.match(r"\s*(-?[\d,]*\.?\d+(?:e-?\d+)?)", cell)
    assert match, cell
    return float(match.group(1).replace(",", ""))


def test_presets_equal_every_cell_of_the_table_b1_transcription() -> None:
    text = TABLE_B1_PAGE.read_text()
    section = text.split("## Agents", 1)[1].split("\n\n", 2)[1]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    assert header[1:] == ["Acrobot", "CartPole", "LunarLander", "MountainCar"]
    seen = set()
    for line in rows[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        key = TABLE_B1_ROWS[cells[0]]
        seen.add(key)
        for col, cell in enumerate(cells[1:]):
            algo = "cql" if key == "cql_beta" else "dqn"
            value = resolve_hparams(ENV_COLUMNS[col], algo)[key]
            assert math.isclose(value, _first_number(cell)), (key, ENV_COLUMNS[col], cell)
    assert seen == set(TABLE_B1_ROWS.values())


def test_zoo_preset_differs_from_thesis_only_where_rl_zoo3_does() -> None:
    diffs = {}
    for env_id in ENV_IDS:
        for algo in ALGOS:
            zoo, thesis = resolve_hparams(env_id, algo, "zoo"), resolve_hparams(env_id, algo)
            diffs[env_id, algo] = {k: zoo[k] for k in zoo if zoo[k] != thesis[k]}
    assert diffs["CartPole-v1", "dqn"] == {"learning_rate": 2.3e-3}
    assert diffs["LunarLander-v3", "dqn"] == {"gradient_steps": -1}
    assert diffs["Acrobot-v1", "dqn"] == {} and diffs["MountainCar-v0", "dqn"] == {}
    # The zoo has no DDQN/CQL entries: its DQN learning rate applies to them too.
    assert diffs["Acrobot-v1", "ddqn"] == {"learning_rate": 6.3e-4}
    assert resolve_hparams("MountainCar-v0", "cql", "zoo")["cql_beta"] == 2.0


def test_reward_thresholds_and_r_min_equal_table_b3() -> None:
    assert REWARD_THRESHOLDS == {
        "Acrobot-v1": -100.0,
        "MountainCar-v0": -110.0,
        "CartPole-v1": 490.0,
        "LunarLander-v3": 200.0,
    }
    assert R_MIN == {
        "Acrobot-v1": -200.0,
        "MountainCar-v0": -200.0,
        "CartPole-v1": 0.0,
        "LunarLander-v3": 0.0,
    }


def test_overrides_win_and_result_is_plain_json_and_a_copy() -> None:
    hp = resolve_hparams(
        "CartPole-v1", "cql", overrides={"learning_rate": 1e-3, "cql_beta": 0.5, "net_arch": (64,)}
    )
    assert hp["learning_rate"] == 1e-3 and hp["cql_beta"] == 0.5 and hp["net_arch"] == [64]
    assert json.loads(json.dumps(hp)) == hp
    hp["net_arch"].append(7)
    assert PRESETS["thesis"]["CartPole-v1"]["cql"]["net_arch"] == [256, 256]
    # integral floats (YAML's 1e4) are accepted as integers
    assert (
        resolve_hparams("CartPole-v1", "dqn", overrides={"total_timesteps": 1e4})["total_timesteps"]
        == 10_000
    )


def test_env_ids_are_the_single_ccalib_envs_definition() -> None:
    assert ENV_IDS is envs.ENV_IDS
    for preset in PRESETS.values():
        assert tuple(preset) == envs.ENV_IDS  # presets follow the envs' order
    assert set(R_MIN) == set(REWARD_THRESHOLDS) == set(envs.ENV_IDS)
    # the rejection lists exactly the ids the rest of ccalib accepts
    with pytest.raises(ValueError, match=re.escape(f"allowed: {list(envs.ENV_IDS)}")):
        resolve_hparams("Pong-v5", "dqn")


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"env_id": "Pong-v5", "algo": "dqn"}, "env_id='Pong-v5'"),
        ({"env_id": "CartPole-v1", "algo": "ppo"}, "algo='ppo'"),
        ({"env_id": "CartPole-v1", "algo": "dqn", "preset": "best"}, "preset='best'"),
        ({"env_id": "CartPole-v1", "algo": "dqn", "overrides": {"lr": 1}}, "'lr'=1"),
        ({"env_id": "CartPole-v1", "algo": "dqn", "overrides": {"cql_beta": 1.0}}, "'cql_beta'"),
        ({"env_id": "CartPole-v1", "algo": "dqn", "overrides": [1]}, "overrides=[1]"),
    ],
)
def test_unknown_names_rejected(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ValueError, match=re.escape(fragment)):
        resolve_hparams(**kwargs)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("batch_size", 0),
        ("batch_size", 1.5),
        ("batch_size", True),
        ("batch_size", "64"),
        ("total_timesteps", -5),
        ("learning_rate", 0.0),
        ("learning_rate", float("nan")),
        ("learning_rate", float("inf")),
        ("gamma", 1.5),
        ("gamma", -0.1),
        ("gradient_steps", 0),
        ("gradient_steps", -2),
        ("exploration_fraction", 2),
        ("exploration_final_eps", -0.5),
        ("learning_starts", -1),
        ("tau", 0.0),
        ("net_arch", []),
        ("net_arch", [256, "a"]),
        ("net_arch", 256),
        ("cql_beta", -1.0),
    ],
)
def test_bad_values_rejected_naming_key_and_value(key: str, value: object) -> None:
    with pytest.raises(ValueError) as err:
        resolve_hparams("CartPole-v1", "cql", overrides={key: value})
    assert repr(key) in str(err.value) and repr(value) in str(err.value)
    assert "allowed" in str(err.value)


def test_batch_larger_than_buffer_rejected() -> None:
    with pytest.raises(ValueError, match="batch_size <= buffer_size"):
        resolve_hparams("CartPole-v1", "dqn", overrides={"batch_size": 512, "buffer_size": 100})


def test_validate_hparams_requires_every_key() -> None:
    hp = resolve_hparams("Acrobot-v1", "ddqn")
    del hp["gamma"]
    with pytest.raises(ValueError, match="missing hyperparameter.*gamma"):
        validate_hparams(hp, "ddqn")


def test_return_ranges_follow_the_env_definitions() -> None:
    from ccalib.agents import RETURN_RANGE
    from ccalib.envs.specs import TIME_LIMITS

    assert set(RETURN_RANGE) == set(envs.ENV_IDS)
    # +1 per step up to the time limit; -1 per step until the limit (MountainCar, Acrobot)
    assert RETURN_RANGE["CartPole-v1"] == (0.0, float(TIME_LIMITS["CartPole-v1"]))
    for env in ("MountainCar-v0", "Acrobot-v1"):
        assert RETURN_RANGE[env] == (-float(TIME_LIMITS[env]), 0.0)
    assert RETURN_RANGE["LunarLander-v3"] == (-100.0, 200.0)  # crash penalty .. "solved"
