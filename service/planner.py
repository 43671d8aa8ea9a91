"""Expand an experiment spec into a DAG of content-keyed jobs (:mod:`service.jobs`)."""

from __future__ import annotations

from service.jobs import PlannedJob, job_key
from service.spec import ExperimentSpec, method_label

__all__ = ["PlannedJob", "job_key", "plan"]

_job = PlannedJob.make


def _determinism(mode: str) -> dict[str, str]:
    """The train payload's ``determinism`` entry: present only when not ``machine``."""
    return {} if mode == "machine" else {"determinism": mode}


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
                    # only when portable, so machine-determinism keys stay as they were
                    **_determinism(spec.agents.determinism),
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
                        "params": method.calibrator_params(),  # options only when given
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
