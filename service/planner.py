"""Expand an experiment spec into a DAG of content-keyed jobs (DESIGN.md §2).

    train(env, physics, algo, hparams, seed)
      └─ calibrate(agent, method params, n_transitions, calib_seed)
    evaluate(agent, calibrator or none, shift grid, episodes, eval_seed)

A job's key is the SHA-256 of the canonical JSON of everything that determines its output,
including its parents' keys and :data:`ccalib.SEMANTICS_VERSION`: the same work is never done
twice, across runs and across experiments.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from ccalib import SEMANTICS_VERSION
from service.spec import ExperimentSpec, canonical_json, method_label


@dataclass(frozen=True)
class PlannedJob:
    key: str
    kind: str  # train | calibrate | evaluate
    payload: dict[str, Any]
    parents: tuple[str, ...] = ()
    # experiment-level facts that are not part of the job's identity
    label: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def job_key(kind: str, payload: dict[str, Any]) -> str:
    ident = {"kind": kind, "semantics": SEMANTICS_VERSION, "payload": payload}
    return hashlib.sha256(canonical_json(ident).encode()).hexdigest()


def _job(
    kind: str, payload: dict[str, Any], parents: tuple[str, ...] = (), **kw: Any
) -> PlannedJob:
    return PlannedJob(job_key(kind, payload), kind, payload, parents, **kw)


def calibrator_params(method: Any) -> dict[str, Any]:
    """The constructor parameters of a method spec (everything but its name and label)."""
    params = method.model_dump(mode="json", exclude={"name", "label"})
    options = params.pop("options", {}) or {}
    return {**params, **options}


def plan(spec: ExperimentSpec) -> list[PlannedJob]:
    """All jobs of an experiment, parents before children."""
    from ccalib.agents import resolve_hparams

    jobs: list[PlannedJob] = []
    values = spec.shift_values()
    param = spec.shift_param()
    for algo in spec.agents.algos:
        hparams = resolve_hparams(spec.env, algo, spec.agents.preset, spec.agents.overrides)
        for seed in spec.agents.seed_list():
            train = _job(
                "train",
                {
                    "env": spec.env,
                    # training runs in the nominal env, where both physics modes coincide: a
                    # `physics: reference` experiment reuses the same agents
                    "physics": "consistent",
                    "algo": algo,
                    "seed": seed,
                    "hparams": hparams,
                    "nominal_episodes": spec.agents.nominal_episodes,
                },
            )
            jobs.append(train)
            evaluation = {
                "env": spec.env,
                "physics": spec.physics,
                "agent": train.key,
                "param": param,
                "values": values,
                "episodes": spec.evaluation.episodes,
                "seed": spec.evaluation.seed,
            }
            jobs.append(_job("evaluate", {**evaluation, "calibrator": None}, (train.key,)))
            for i, method in enumerate(spec.calibration.methods):
                calibrate = _job(
                    "calibrate",
                    {
                        "env": spec.env,
                        "physics": spec.physics,
                        "agent": train.key,
                        "method": method.name,
                        "params": calibrator_params(method),
                        "transitions": spec.calibration.transitions,
                        "seed": spec.calibration.seed,
                        "gamma": float(hparams["gamma"]),
                    },
                    (train.key,),
                    label=method_label(method, i),
                )
                jobs.append(calibrate)
                jobs.append(
                    _job(
                        "evaluate",
                        {**evaluation, "calibrator": calibrate.key, "gamma": hparams["gamma"]},
                        (train.key, calibrate.key),
                        label=calibrate.label,
                    )
                )
    return jobs
