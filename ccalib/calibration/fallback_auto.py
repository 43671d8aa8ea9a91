"""``fallback: auto``: the largest fallback that keeps the nominal return, chosen on held-out
nominal episodes only (issue #15; docs/semantics.md#fallback-rules).

The rule is tuned without ever looking at a shifted environment (thesis §5.1: no tuning
against shifted environments): every candidate fallback of
:func:`~ccalib.calibration.fallback.auto_candidates` is evaluated on the same
``fallback_episodes`` greedy episodes at the nominal parameter value, from reset seeds of
their own, and the largest whose mean return is at least the uncalibrated mean return minus
``fallback_tolerance`` times its magnitude is kept. Only the fallback is searched (alpha, the
discretiser and the cut-offs stay as given). When no candidate is within tolerance,
``fallback_unmet`` decides: "best" (the default) keeps the candidate with the best held-out
return; "abstain" makes the calibrator abstain (zero offsets: the uncalibrated policy, the one
policy known to keep the nominal return).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ccalib.calibration.base import Calibrator, QFunction
from ccalib.calibration.fallback import auto_candidates
from ccalib.envs import EnvRef
from ccalib.evaluation import evaluate_q_policies


class AutoFallback(Calibrator, Protocol):
    """A fitted calibrator whose fallback can be set (CC-DISC, CC-NN)."""

    fallback: str | float
    fallback_tolerance: float
    fallback_episodes: int
    fallback_unmet: str
    fallback_base_: float
    """The "max" rule's value, set by fit (the candidates' base)."""

    def calibrated_offsets(self) -> np.ndarray: ...

    def set_fallback(self, value: float, auto: dict[str, Any] | None = None) -> None: ...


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


def choose(
    candidates: np.ndarray, returns: np.ndarray, uncalibrated: float, tolerance: float
) -> tuple[float, bool]:
    """(chosen fallback, whether it is within tolerance): the largest of the sorted
    ``candidates`` (C,) whose mean return in ``returns`` (C,) is >= ``uncalibrated -
    tolerance * |uncalibrated|``; if none is, the one with the highest mean return (the
    largest of those tied)."""
    ok = returns >= uncalibrated - tolerance * abs(uncalibrated)
    if ok.any():
        return float(candidates[ok].max()), True
    best = returns == returns.max()
    return float(candidates[best].max()), False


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
