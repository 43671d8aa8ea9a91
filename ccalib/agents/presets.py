"""Hyperparameter presets for DQN, Double DQN and CQL-DQN (thesis Appendix B).

``PRESETS[preset][env_id][algo]`` is a plain JSON-able dict of SB3 ``DQN`` keyword arguments
(plus ``total_timesteps``, ``net_arch`` and, for CQL, ``cql_beta``):

- ``"thesis"``: thesis Table B.1 (reproduced in ``docs/thesis.md``); Double DQN and CQL-DQN use
  ``learning_rate = 3e-4`` (thesis §B.1 text) and CQL's ``cql_beta`` is the per-env table value.
- ``"zoo"``: rl-baselines3-zoo's ``hyperparams/dqn.yml`` (DLR-RM/rl-baselines3-zoo, the version
  with ``CartPole-v1: learning_rate 2.3e-3``), which Table B.1 says it was sourced from. Where
  the two differ: CartPole ``learning_rate`` 2.3e-3 (thesis 3e-4) and LunarLander
  ``gradient_steps`` -1 (thesis 1; the zoo file names ``LunarLander-v2``, whose dynamics v3 keeps).
  The zoo has no Double DQN / CQL entries, so all three algos use the zoo's DQN values there and
  CQL takes ``cql_beta`` from the thesis table.

SB3 defaults that change the learned weights (``tau``, ``max_grad_norm``,
``exploration_initial_eps``) are spelled out so a job's content key pins them.

The env ids are :data:`ccalib.envs.ENV_IDS` (re-exported here); every table below has one
entry per env id.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

from ccalib.envs.specs import ENV_IDS, check_env_id

__all__ = [
    "ALGOS",
    "ENV_IDS",
    "PRESETS",
    "PRESET_NAMES",
    "REWARD_THRESHOLDS",
    "RETURN_RANGE",
    "R_MIN",
    "resolve_hparams",
    "validate_hparams",
]

ALGOS: tuple[str, ...] = ("dqn", "ddqn", "cql")
PRESET_NAMES: tuple[str, ...] = ("thesis", "zoo")

# Thesis Table B.3: reward threshold for keeping a seed, and r_min of the improvement ratio.
REWARD_THRESHOLDS: dict[str, float] = {
    "Acrobot-v1": -100.0,
    "MountainCar-v0": -110.0,
    "CartPole-v1": 490.0,
    "LunarLander-v3": 200.0,
}
R_MIN: dict[str, float] = {
    "Acrobot-v1": -200.0,
    "MountainCar-v0": -200.0,
    "CartPole-v1": 0.0,
    "LunarLander-v3": 0.0,
}

# The env's return range (r_lo, r_hi) from its definition, not from data: the denominator of the
# normalised return difference (ccalib.stats.normalised; docs/semantics.md#return-range).
# CartPole: +1 per step, 500-step limit: returns in [1, 500]; 0 (the thesis's r_min) as floor.
# MountainCar: -1 per step, the goal step too, 200-step limit: -200 exactly when the goal is
# never reached; every return is <= -1 (the best reachable is about -86), 0 as the top.
# Acrobot: -1 per step, 0 on the goal step, 500-step limit: -500 exactly, 0 its supremum.
# LunarLander: the shaping telescopes; distance upward and speed are bounded only by what the
# physics reaches in 1000 steps, so the definition states no finite range; the convention is
# the crash penalty -100 to the "solved" score 200 of the env's documentation.
RETURN_RANGE: dict[str, tuple[float, float]] = {
    "Acrobot-v1": (-500.0, 0.0),
    "MountainCar-v0": (-200.0, 0.0),
    "CartPole-v1": (0.0, 500.0),
    "LunarLander-v3": (-100.0, 200.0),
}

# Thesis Table B.1, one row per env (DQN values; net_arch [256, 256] for every env).
_TABLE_B1: dict[str, dict[str, Any]] = {
    "Acrobot-v1": {
        "total_timesteps": 100_000,
        "learning_rate": 6.3e-4,
        "batch_size": 128,
        "buffer_size": 50_000,
        "learning_starts": 0,
        "gamma": 0.99,
        "target_update_interval": 250,
        "train_freq": 4,
        "gradient_steps": -1,
        "exploration_fraction": 0.12,
        "exploration_final_eps": 0.10,
    },
    "CartPole-v1": {
        "total_timesteps": 50_000,
        "learning_rate": 3.0e-4,
        "batch_size": 64,
        "buffer_size": 100_000,
        "learning_starts": 1_000,
        "gamma": 0.99,
        "target_update_interval": 10,
        "train_freq": 256,
        "gradient_steps": 128,
        "exploration_fraction": 0.16,
        "exploration_final_eps": 0.04,
    },
    "LunarLander-v3": {
        "total_timesteps": 100_000,
        "learning_rate": 6.3e-4,
        "batch_size": 128,
        "buffer_size": 50_000,
        "learning_starts": 0,
        "gamma": 0.99,
        "target_update_interval": 250,
        "train_freq": 4,
        "gradient_steps": 1,
        "exploration_fraction": 0.12,
        "exploration_final_eps": 0.10,
    },
    "MountainCar-v0": {
        "total_timesteps": 120_000,
        "learning_rate": 4.0e-3,
        "batch_size": 128,
        "buffer_size": 10_000,
        "learning_starts": 1_000,
        "gamma": 0.98,
        "target_update_interval": 600,
        "train_freq": 16,
        "gradient_steps": 8,
        "exploration_fraction": 0.20,
        "exploration_final_eps": 0.07,
    },
}
# Thesis Table B.1, last row: CQL-beta per env.
_CQL_BETA: dict[str, float] = {
    "Acrobot-v1": 1.0,
    "CartPole-v1": 1.0,
    "LunarLander-v3": 0.1,
    "MountainCar-v0": 2.0,
}
# Thesis §B.1: "A learning rate of 3e-4 was used for all DDQN and CQL-DQN runs".
_THESIS_VARIANT_LR = 3e-4
# rl-baselines3-zoo hyperparams/dqn.yml cells that differ from Table B.1.
_ZOO_DIFF: dict[str, dict[str, Any]] = {
    "CartPole-v1": {"learning_rate": 2.3e-3},
    "LunarLander-v3": {"gradient_steps": -1},
}
_SB3_FIXED: dict[str, Any] = {
    "net_arch": [256, 256],
    "tau": 1.0,
    "max_grad_norm": 10.0,
    "exploration_initial_eps": 1.0,
}


def _check_tables_cover_env_ids() -> None:
    """Every per-env table has exactly one entry per :data:`ccalib.envs.ENV_IDS` id."""
    tables: dict[str, Mapping[str, object]] = {
        "REWARD_THRESHOLDS": REWARD_THRESHOLDS,
        "R_MIN": R_MIN,
        "RETURN_RANGE": RETURN_RANGE,
        "_TABLE_B1": _TABLE_B1,
        "_CQL_BETA": _CQL_BETA,
    }
    for name, table in tables.items():
        if set(table) != set(ENV_IDS):
            raise RuntimeError(
                f"presets table {name} covers {sorted(table)}, not ccalib.envs.ENV_IDS "
                f"{list(ENV_IDS)}"
            )


def _build_presets() -> dict[str, dict[str, dict[str, dict[str, Any]]]]:
    """Expand the tables into ``{preset: {env_id: {algo: hparams}}}``."""
    _check_tables_cover_env_ids()
    presets: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for preset in PRESET_NAMES:
        presets[preset] = {}
        for env_id in ENV_IDS:
            base = {**_TABLE_B1[env_id], **_SB3_FIXED}
            if preset == "zoo":
                base.update(_ZOO_DIFF.get(env_id, {}))
            per_algo: dict[str, dict[str, Any]] = {}
            for algo in ALGOS:
                hp = copy.deepcopy(base)
                if preset == "thesis" and algo != "dqn":
                    hp["learning_rate"] = _THESIS_VARIANT_LR
                if algo == "cql":
                    hp["cql_beta"] = _CQL_BETA[env_id]
                per_algo[algo] = hp
            presets[preset][env_id] = per_algo
    return presets


PRESETS: dict[str, dict[str, dict[str, dict[str, Any]]]] = _build_presets()

# key -> (kind, lower bound, lower inclusive, upper bound, upper inclusive, description)
_INT, _FLOAT = "int", "float"
_RULES: dict[str, tuple[str, float, bool, float, bool, str]] = {
    "total_timesteps": (_INT, 1, True, math.inf, False, "an integer >= 1"),
    "learning_rate": (_FLOAT, 0.0, False, math.inf, False, "a finite float > 0"),
    "batch_size": (_INT, 1, True, math.inf, False, "an integer >= 1"),
    "buffer_size": (_INT, 1, True, math.inf, False, "an integer >= 1"),
    "learning_starts": (_INT, 0, True, math.inf, False, "an integer >= 0"),
    "gamma": (_FLOAT, 0.0, True, 1.0, True, "a float in [0, 1]"),
    "target_update_interval": (_INT, 1, True, math.inf, False, "an integer >= 1"),
    "train_freq": (_INT, 1, True, math.inf, False, "an integer >= 1"),
    "gradient_steps": (_INT, -1, True, math.inf, False, "an integer >= 1, or -1"),
    "exploration_fraction": (_FLOAT, 0.0, True, 1.0, True, "a float in [0, 1]"),
    "exploration_final_eps": (_FLOAT, 0.0, True, 1.0, True, "a float in [0, 1]"),
    "exploration_initial_eps": (_FLOAT, 0.0, True, 1.0, True, "a float in [0, 1]"),
    "tau": (_FLOAT, 0.0, False, 1.0, True, "a float in (0, 1]"),
    "max_grad_norm": (_FLOAT, 0.0, False, math.inf, False, "a finite float > 0"),
    "cql_beta": (_FLOAT, 0.0, True, math.inf, False, "a finite float >= 0"),
}


def _check_number(key: str, value: Any) -> int | float:
    """Validate one scalar hyperparameter against ``_RULES``; returns it as int or float."""
    kind, lo, lo_incl, hi, hi_incl, allowed = _RULES[key]
    bad = ValueError(f"hyperparameter {key!r}={value!r} is invalid; allowed: {allowed}")
    # bool is an int subclass; True as a batch size is a typo, not a number.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise bad
    if not math.isfinite(value):
        raise bad
    if kind == _INT:
        # YAML/JSON may carry 1e5 as a float; accept it only when integral.
        if isinstance(value, float) and not value.is_integer():
            raise bad
        number: int | float = int(value)
    else:
        number = float(value)
    too_low = number < lo if lo_incl else number <= lo
    too_high = number > hi if hi_incl else number >= hi
    if too_low or too_high or (key == "gradient_steps" and number == 0):
        raise bad
    return number


def _check_net_arch(value: Any) -> list[int]:
    """``net_arch`` must be a non-empty list of positive layer widths."""
    ok = (
        isinstance(value, list | tuple)
        and len(value) > 0
        and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in value)
    )
    if not ok:
        raise ValueError(
            f"hyperparameter 'net_arch'={value!r} is invalid; allowed: a non-empty list of "
            "positive integers, e.g. [256, 256]"
        )
    return [int(w) for w in value]


def validate_hparams(hparams: Mapping[str, Any], algo: str) -> dict[str, Any]:
    """Check a complete hyperparameter dict for ``algo``; returns a normalised plain copy.

    Raises ``ValueError`` naming the key, the value and what is allowed, for unknown or
    missing keys, wrong types, out-of-range values and ``batch_size > buffer_size``.
    """
    _check_algo(algo)
    allowed_keys = set(_RULES) | {"net_arch"}
    if algo != "cql":
        allowed_keys.discard("cql_beta")
    unknown = sorted(set(hparams) - allowed_keys)
    if unknown:
        raise ValueError(
            f"unknown hyperparameter {unknown[0]!r}={hparams[unknown[0]]!r} for algo {algo!r}; "
            f"allowed keys: {sorted(allowed_keys)}"
        )
    missing = sorted(allowed_keys - set(hparams))
    if missing:
        raise ValueError(f"missing hyperparameter(s) {missing} for algo {algo!r}")
    out: dict[str, Any] = {}
    for key in sorted(hparams):
        value = hparams[key]
        out[key] = _check_net_arch(value) if key == "net_arch" else _check_number(key, value)
    if out["batch_size"] > out["buffer_size"]:
        raise ValueError(
            f"hyperparameter 'batch_size'={out['batch_size']} is invalid; allowed: "
            f"batch_size <= buffer_size ({out['buffer_size']})"
        )
    return out


def _check_algo(algo: str) -> None:
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r} is unknown; allowed: {list(ALGOS)}")


def _check_env(env_id: str) -> None:
    """Raise ValueError unless ``env_id`` is one of :data:`ccalib.envs.ENV_IDS`."""
    check_env_id(env_id)


def resolve_hparams(
    env_id: str,
    algo: str,
    preset: str = "thesis",
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Hyperparameters for (``env_id``, ``algo``) from ``preset``, with ``overrides`` winning.

    Returns a fresh, validated, JSON-able dict (thesis Table B.1 for ``preset="thesis"``).
    Unknown env / algo / preset, unknown override keys and bad values raise ``ValueError``.
    """
    _check_env(env_id)
    _check_algo(algo)
    if preset not in PRESETS:
        raise ValueError(f"preset={preset!r} is unknown; allowed: {list(PRESETS)}")
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ValueError(f"overrides={overrides!r} is invalid; allowed: a mapping or None")
    hp = copy.deepcopy(PRESETS[preset][env_id][algo])
    for key, value in (overrides or {}).items():
        if key not in hp:
            raise ValueError(
                f"unknown hyperparameter {key!r}={value!r} for algo {algo!r}; "
                f"allowed keys: {sorted(hp)}"
            )
        hp[key] = copy.deepcopy(value)
    return validate_hparams(hp, algo)
