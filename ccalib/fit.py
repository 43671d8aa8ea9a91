"""Fit a calibrator for a trained agent in one call: the calibrate step of an experiment
(thesis §4.6.2 step 2, §5.1, §5.2.6; docs/semantics.md).

:func:`fit_calibrator` is what the calibrate job (``workers.tasks.run_calibrate``), the sweeps
and ``ccalib calibrate`` run: observe the agent greedily in the nominal env, give the
calibrator what its options need (CC-DISC's bound states, CC-NN's embedding), fit it, choose
``fallback: auto`` on held-out nominal episodes (:func:`select_fallback`) and measure coverage
on fresh nominal transitions. The module sits above ``ccalib.calibration`` and
``ccalib.evaluation``: choosing a fallback evaluates policies.

Seeds: each stream of nominal episodes starts from its own offset of the job's seed
(:mod:`ccalib.seeds`, re-exported here).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ccalib.calibration.base import BaseCalibrator, Calibrator, QFunction
from ccalib.calibration.ccdisc import CCDisc
from ccalib.calibration.ccnn import CCNN
from ccalib.calibration.collect import bound_states, collect_transitions
from ccalib.calibration.coverage import CoverageReport, coverage
from ccalib.calibration.fallback import auto_candidates
from ccalib.calibration.fallback_auto import AutoFallback, choose
from ccalib.envs import SHIFTS, EnvRef
from ccalib.evaluation import evaluate_q_policies
from ccalib.seeds import (
    AUTO_FALLBACK_SEED_OFFSET,
    BOUNDS_SEED_OFFSET,
    COVERAGE_SEED_OFFSET,
    NOMINAL_SEED_OFFSET,
)

__all__ = [
    "AUTO_FALLBACK_SEED_OFFSET",
    "BOUNDS_SEED_OFFSET",
    "COVERAGE_SEED_OFFSET",
    "NOMINAL_SEED_OFFSET",
    "Agent",
    "FitResult",
    "fit_calibrator",
    "nominal_setting",
    "select_fallback",
]


class Agent(Protocol):
    """What :func:`fit_calibrator` needs of an agent (``TrainedAgent``, ``ImportedAgent``)."""

    model: Any
    """The SB3 DQN; read only under CC-NN's ``features="embedding"`` (its hidden layers), for
    an agent without an ``embedding()`` method giving them (``ImportedAgent`` has one)."""

    def q_fn(self) -> QFunction:
        """The batched Q-function: (B, obs_dim) -> (B, n_actions)."""
        ...


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_calibrator` returns.

    ``calibrator``: the fitted calibrator (the one passed in, fitted in place);
    ``n_transitions``: how many calibration transitions it was fitted on; ``fit_seconds``:
    the wall time of fitting it, ``fallback: auto``'s selection included (not the collection
    of transitions); ``coverage``: its coverage on fresh nominal transitions.
    """

    calibrator: BaseCalibrator
    n_transitions: int
    fit_seconds: float
    coverage: CoverageReport

    def summary(self) -> dict[str, Any]:
        """The calibrator's summary plus ``coverage``, ``coverage_n`` and
        ``coverage_fallback_fraction`` (the calibrate job's summary)."""
        return {
            **self.calibrator.summary(),
            "coverage": self.coverage.overall,
            "coverage_n": self.coverage.n,
            "coverage_fallback_fraction": self.coverage.fallback_fraction,
        }


def nominal_setting(env: EnvRef) -> tuple[str | None, float]:
    """(param, value) of the env's nominal setting: (None, 0.0) for an env without shifts."""
    nominal = SHIFTS[env] if isinstance(env, str) else None
    return (None, 0.0) if nominal is None else (nominal.param, nominal.nominal)


def fit_calibrator(
    calibrator: BaseCalibrator,
    agent: Agent,
    env: EnvRef,
    *,
    n_transitions: int,
    seed: int,
    gamma: float,
    physics: str = "consistent",
) -> FitResult:
    """Fit ``calibrator`` for ``agent`` on its nominal transitions and check its coverage.

    Parameters:
        calibrator: an unfitted calibrator (``CCDisc``, ``AdaptiveCCDisc``, ``CCNN``, e.g.
            from ``ccalib.calibration.make_calibrator``); fitted in place.
        agent: the trained agent; its ``q_fn()`` maps (B, obs_dim) states to (B, n_actions)
            Q-values, its ``model`` (an SB3 DQN) gives CC-NN's embedding.
        env: the env id (or ``GymEnv``) the agent acts in, observed at its nominal setting.
        n_transitions: calibration transitions collected (and as many fresh ones for the
            coverage check).
        seed: the job's seed; every stream of episodes below starts from an offset of it.
        gamma: the discount of the TD targets (the agent's).
        physics: the env's physics ("consistent" or the thesis's).

    Steps, in order (the calibrate job's, thesis §4.6.2 step 2):

    1. ``n_transitions`` greedy transitions of ``agent`` in the nominal env, episodes seeded
       from ``seed`` (``collect_transitions``).
    2. CC-DISC with ``grid_bounds="episodes"``: the states of ``bound_episodes`` separate
       greedy episodes seeded from ``seed + BOUNDS_SEED_OFFSET`` become its grid's bounds
       (``bound_states``, docs/semantics.md#cc-disc-cells-and-fallback).
    3. CC-NN with ``features="embedding"``: the Q-network's hidden layers (thesis §6.2).
    4. ``calibrator.fit(transitions, q_fn, gamma)``.
    5. ``fallback="auto"``: :func:`select_fallback` on ``fallback_episodes`` nominal episodes
       seeded from ``seed + AUTO_FALLBACK_SEED_OFFSET`` (never a shifted env, thesis §5.1).
    6. Coverage on ``n_transitions`` fresh nominal transitions seeded from
       ``seed + COVERAGE_SEED_OFFSET`` (thesis §5.2.6): how often y >= Q - delta.

    Returns a :class:`FitResult`; ``fit_seconds`` times steps 4 and 5. Deterministic for a
    given agent, calibrator parameters and seed.
    """
    q_fn = agent.q_fn()
    transitions = collect_transitions(q_fn, env, n_transitions, seed, physics=physics)
    if isinstance(calibrator, CCDisc) and calibrator.bound_episodes_needed:
        calibrator.use_bound_states(
            bound_states(
                q_fn, env, calibrator.bound_episodes_needed, seed + BOUNDS_SEED_OFFSET,
                physics=physics,
            )
        )  # fmt: skip
    if isinstance(calibrator, CCNN) and calibrator.features == "embedding":
        from ccalib.agents import hidden_layers

        embedding = getattr(agent, "embedding", None)  # an imported agent's own network
        calibrator.use_embedding(embedding() if callable(embedding) else hidden_layers(agent.model))
    start = time.perf_counter()
    calibrator.fit(transitions, q_fn, gamma)
    if getattr(calibrator, "fallback", None) == "auto":  # held-out nominal episodes only
        select_fallback(
            calibrator,  # type: ignore[arg-type]  # CC-DISC or CC-NN: both set a fallback
            q_fn, env, *nominal_setting(env), seed + AUTO_FALLBACK_SEED_OFFSET,
            physics=physics, gamma=gamma,
        )  # fmt: skip
    fit_seconds = time.perf_counter() - start
    fresh = collect_transitions(
        q_fn, env, n_transitions, seed + COVERAGE_SEED_OFFSET, physics=physics
    )
    report = coverage(calibrator, fresh, q_fn, gamma)
    return FitResult(calibrator, len(transitions), fit_seconds, report)


# ---- fallback: auto (docs/semantics.md#fallback-rules)


def _mean_return(
    q_fn: QFunction,
    cal: Calibrator | None,
    env: EnvRef,
    nominal: tuple[str | None, float],
    episodes: int,
    seed: int,
    physics: str,
    gamma: float,
) -> float:
    """Mean undiscounted return of the greedy policy of ``q_fn`` (calibrated by ``cal``) over
    ``episodes`` episodes at the one value ``nominal = (param, value)``."""
    param, value = nominal
    result = evaluate_q_policies(
        q_fn, {"policy": cal}, env, param, [value], episodes, seed, physics, gamma
    )
    return float(result["policy"].returns.mean())


def select_fallback(
    cal: AutoFallback,
    q_fn: QFunction,
    env: EnvRef,
    param: str | None,
    value: float,
    seed: int,
    physics: str = "consistent",
    gamma: float = 0.99,
) -> dict[str, Any]:
    """Choose and set the fallback of a fitted ``fallback="auto"`` calibrator (CC-DISC or
    CC-NN); returns the record stored in its summary and files.

    Every candidate of :func:`~ccalib.calibration.fallback.auto_candidates` and the
    uncalibrated policy run on the same ``cal.fallback_episodes`` greedy episodes at the
    nominal setting; :func:`~ccalib.calibration.fallback_auto.choose` keeps one by the rule.
    ``param``/``value``: the env's nominal parameter and value (``param=None`` for an env
    without shifts); ``seed``: the evaluation seed of the held-out episodes (episode i starts
    from ``episode_seed(seed, 0, i)``), which must differ from those of every other job.
    """
    if getattr(cal, "fallback", None) != "auto":
        raise ValueError(f"select_fallback needs a fallback='auto' calibrator, got {cal!r}")
    episodes, tolerance = int(cal.fallback_episodes), float(cal.fallback_tolerance)
    floor = bool(getattr(cal, "fallback_floor_zero", False))
    candidates = auto_candidates(cal.calibrated_offsets(), cal.fallback_base_, floor)
    args = (env, (param, float(value)), episodes, seed, physics, gamma)
    uncalibrated = _mean_return(q_fn, None, *args)
    returns = []
    for c in candidates:
        cal.set_fallback(float(c))
        returns.append(_mean_return(q_fn, cal, *args))
    chosen, within = choose(candidates, np.asarray(returns), uncalibrated, tolerance)
    record: dict[str, Any] = {
        "chosen": chosen,
        "within_tolerance": within,
        # the key only under "abstain", so a default record is what it always was
        **({"abstained": not within} if cal.fallback_unmet == "abstain" else {}),
        "candidates": candidates.tolist(),
        "mean_returns": returns,
        "uncalibrated_return": uncalibrated,
        "tolerance": tolerance,
        "episodes": episodes,
        "seed": int(seed),
        "param": param,
        "value": float(value),
    }
    cal.set_fallback(chosen, record)
    return record
