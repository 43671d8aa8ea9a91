"""The read layer: what the scheduler, the tracker, sweeps, reports and the CLI read from the
results database, as DataFrames, plain dicts and (detached) table rows. Nothing here writes.

Most functions take a :class:`~service.store.Store` and an experiment id (or job keys) and
return data; a few take a session, so several reads share one transaction
(:func:`plan_facts` opens its own read-only engine). Statistics, Markdown, figures and MLflow
logging happen elsewhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import select
from sqlalchemy.orm import Session

from ccalib.stats import any_policy_filter
from service.store.artefacts import ArtefactStore
from service.store.database import DONE, Store, make_engine, sqlite_database
from service.store.tables import Agent, Calibrator, Evaluation, ExperimentJob, Job, Ratio

FinishedJob = tuple[str, str, dict[str, Any], float]  # key, kind, payload, seconds


def experiment_links(session: Session, experiment_id: int) -> dict[str, ExperimentJob]:
    """``{job key: its experiment_jobs row}`` of an experiment, read in ``session`` (so the
    caller's other reads see the same transaction)."""
    rows = session.scalars(
        select(ExperimentJob).where(ExperimentJob.experiment_id == experiment_id)
    )
    return {link.job_key: link for link in rows}


def ratios_frame(store: Store, experiment_id: int) -> pd.DataFrame:
    with store.session() as s:
        rows = s.scalars(
            select(Ratio)
            .where(Ratio.experiment_id == experiment_id)
            .order_by(Ratio.algo, Ratio.method, Ratio.seed, Ratio.shift_value)
        )
        cols = [
            "env",
            "algo",
            "method",
            "seed",
            "shift_param",
            "shift_value",
            "mu_calibrated",
            "mu_uncalibrated",
            "r_min",
            "ratio",
            "below_r_min",
        ]
        return pd.DataFrame([{c: getattr(r, c) for c in cols} for r in rows], columns=cols)


def agents_frame(
    store: Store, experiment_id: int, threshold: float, nominal: float | None = None
) -> pd.DataFrame:
    """One row per trained agent of the experiment; ``kept`` by the seed filter: the agent's
    nominal screening return >= ``threshold``, or with ``nominal`` (``seed_filter:
    any_policy``) any policy's mean evaluation return at shift value ``nominal``."""
    with store.session() as s:
        keys = select(ExperimentJob.job_key).where(ExperimentJob.experiment_id == experiment_id)
        rows = s.scalars(
            select(Agent).where(Agent.job_key.in_(keys)).order_by(Agent.algo, Agent.seed)
        )
        data = [
            {
                "algo": a.algo,
                "seed": a.seed,
                "nominal_return": a.nominal_return,
                "kept": a.nominal_return >= threshold,
                "train_seconds": a.train_seconds,
                "agent_key": a.job_key,
                "environment": a.environment,  # a dict, None for agents recorded before 0005
            }
            for a in rows
        ]
        if nominal is not None:
            kept, _ = any_policy_filter(_nominal_means(s, experiment_id, nominal), threshold)
            for row in data:
                row["kept"] = row["agent_key"] in set(kept)
    columns = ["algo", "seed", "nominal_return", "kept", "train_seconds", "agent_key"]
    return pd.DataFrame(data, columns=[*columns, "environment"])


def _nominal_means(session: Session, experiment_id: int, nominal: float) -> dict[str, list[float]]:
    """``{agent key: the mean returns of its policies at shift value nominal}``."""
    links = experiment_links(session, experiment_id)
    q = select(Evaluation).where(
        Evaluation.job_key.in_([k for k, v in links.items() if not v.skipped]),
        Evaluation.shift_value.between(nominal - 1e-9, nominal + 1e-9),
    )
    out: dict[str, list[float]] = {}
    for e in session.scalars(q):
        out.setdefault(e.agent_key, []).append(e.mean_return)
    return out


def kept_agent_keys(
    store: Store, experiment_id: int, threshold: float, nominal: float | None
) -> set[str]:
    """The keys of the agents :func:`agents_frame` keeps."""
    frame = agents_frame(store, experiment_id, threshold, nominal)
    return set(frame.loc[frame["kept"].astype(bool), "agent_key"])


def evaluations_frame(store: Store, experiment_id: int) -> pd.DataFrame:
    with store.session() as s:
        links = experiment_links(s, experiment_id)
        q = select(Evaluation, Agent).join(Agent, Agent.job_key == Evaluation.agent_key)
        q = q.where(Evaluation.job_key.in_([k for k, v in links.items() if not v.skipped]))
        data = []
        for e, a in s.execute(q):
            label = links[e.calibrator_key].label if e.calibrator_key else "uncalibrated"
            data.append(
                {
                    "algo": a.algo,
                    "seed": a.seed,
                    "method": label,
                    "shift_value": e.shift_value,
                    "mean_return": e.mean_return,
                    "std_return": e.std_return,
                    "action_change": e.action_change,
                    "fallback": e.fallback,
                }
            )
    return pd.DataFrame(
        data,
        columns=[
            "algo",
            "seed",
            "method",
            "shift_value",
            "mean_return",
            "std_return",
            "action_change",
            "fallback",
        ],
    )


def coverage_arrays(
    store: Store, experiment_id: int, artefacts: Any
) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """Per-cell coverage of every kept agent's calibrators, pooled per (algo, method)."""
    out: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    with store.session() as s:
        links = experiment_links(s, experiment_id)
        keys = [k for k, v in links.items() if not v.skipped]
        q = select(Calibrator, Agent).join(Agent, Agent.job_key == Calibrator.agent_key)
        for cal, agent in s.execute(q.where(Calibrator.job_key.in_(keys))):
            path = artefacts.path(f"coverage/{cal.job_key}.npz")
            if not path.exists():
                continue
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            if arrays.get("cell_visits") is not None and arrays["cell_visits"].size:
                arrays["alpha"] = np.asarray(cal.params.get("alpha", np.nan))
                out.setdefault((agent.algo, links[cal.job_key].label or cal.method), []).append(
                    arrays
                )
    return {
        key: {k: np.concatenate([np.atleast_1d(a[k]) for a in items]) for k in items[0]}
        for key, items in out.items()
    }


def job_failures(store: Store, experiment_id: int) -> list[tuple[str, str, str]]:
    with store.session() as s:
        keys = select(ExperimentJob.job_key).where(ExperimentJob.experiment_id == experiment_id)
        rows = s.scalars(
            select(Job).where(Job.key.in_(keys), Job.status.in_(["failed", "blocked"]))
        )
        return [(j.kind, j.key, j.error or "") for j in rows]


def kept_agents(
    store: Store, experiment_id: int, threshold: float, algo: str, nominal: float | None = None
) -> pd.DataFrame:
    """The experiment's ``algo`` agents that pass the seed filter, by seed (same columns as
    :func:`agents_frame`)."""
    frame = agents_frame(store, experiment_id, threshold, nominal)
    return frame[(frame["algo"] == algo) & frame["kept"]].sort_values("seed")


def agent_hyperparameters(store: Store, agent_keys: list[str]) -> dict[str, dict[str, Any]]:
    """``{agent key: its training hyperparameters}`` for the agents among ``agent_keys``."""
    with store.session() as s:
        rows = s.scalars(select(Agent).where(Agent.job_key.in_(list(agent_keys))))
        return {a.job_key: a.hyperparameters for a in rows}


def agent_row(store: Store, agent_key: str) -> Agent | None:
    """The ``agents`` row of train job ``agent_key`` (None if it is not trained)."""
    with store.session() as s:
        return s.get(Agent, agent_key)


def agent_rows(store: Store, agent_keys: list[str]) -> dict[str, Agent]:
    """``{train job key: its agents row}`` for the agents among ``agent_keys``."""
    with store.session() as s:
        return {a.job_key: a for a in s.scalars(select(Agent).where(Agent.job_key.in_(agent_keys)))}


def calibrator_row(store: Store, calibrator_key: str) -> Calibrator | None:
    """The ``calibrators`` row of calibrate job ``calibrator_key`` (None if it is not fitted)."""
    with store.session() as s:
        return s.get(Calibrator, calibrator_key)


def evaluation_rows(store: Store, job_key: str) -> list[Evaluation]:
    """The ``evaluations`` rows of evaluate job ``job_key``, by shift value."""
    with store.session() as s:
        return list(
            s.scalars(
                select(Evaluation)
                .where(Evaluation.job_key == job_key)
                .order_by(Evaluation.shift_value)
            )
        )


def uncalibrated_evaluations(
    store: Store, agent_keys: list[str]
) -> list[tuple[Evaluation, dict[str, Any]]]:
    """Every uncalibrated ``evaluations`` row of the agents among ``agent_keys``, each with
    its evaluate job's payload (a sweep's stored baseline)."""
    with store.session() as s:
        rows = s.execute(
            select(Evaluation, Job.payload)
            .join(Job, Job.key == Evaluation.job_key)
            .where(Evaluation.agent_key.in_(agent_keys), Evaluation.calibrator_key.is_(None))
        )
        return [(e, payload) for e, payload in rows]


def done_job(store: Store, experiment_id: int, key: str) -> tuple[Job, str | None] | None:
    """Job ``key`` and its label in the experiment, read together; None unless the job is
    done and one of the experiment's."""
    with store.session() as s:
        job = s.get(Job, key)
        link = s.get(ExperimentJob, (experiment_id, key))
        if job is None or job.status != DONE or link is None:
            return None
        return job, link.label


def model_input(store: Store, art: ArtefactStore, agent_key: str) -> dict[str, Any]:
    """A trained agent as the workers take it: model bytes and identity."""
    with store.session() as s:
        agent = s.get(Agent, agent_key)
        if agent is None:
            raise KeyError(f"agent {agent_key} is not in {store.url}")
        return {
            "bytes": art.read(agent.model_uri),
            "env": agent.env,
            "algo": agent.algo,
            "seed": agent.seed,
            "hparams": agent.hyperparameters,
        }


def calibrator_input(store: Store, art: ArtefactStore, calibrator_key: str) -> dict[str, Any]:
    """A fitted calibrator as the workers take it: method, params and its files' bytes."""
    with store.session() as s:
        cal = s.get(Calibrator, calibrator_key)
        if cal is None:
            raise KeyError(f"calibrator {calibrator_key} is not in {store.url}")
        return {
            "method": cal.method,
            "params": cal.params,
            "files": art.read_dir(cal.artefact_uri),
        }


def finished_jobs(session: Session) -> list[FinishedJob]:
    """(key, kind, payload, seconds) of every done job that ran as one Ray task: the cost
    model's measurements (service/planner/costs.py). An evaluation job split along its grid records no
    worker pid, and its wall time is not its CPU time: it is left out."""
    rows = session.execute(
        select(Job.key, Job.kind, Job.payload, Job.duration_s).where(
            Job.status == "done", Job.duration_s.is_not(None), Job.worker_pid.is_not(None)
        )
    ).all()
    return [(k, kind, p, float(d)) for k, kind, p, d in rows]


def _batches(keys: list[str], size: int = 500) -> list[list[str]]:
    """``keys`` in lists of ``size`` (SQL's bound-parameter limits)."""
    return [keys[i : i + size] for i in range(0, len(keys), size)]


def nominal_returns(session: Session, keys: list[str]) -> dict[str, float]:
    """Train job key -> the trained agent's nominal return, for those of ``keys`` trained."""
    out: dict[str, float] = {}
    for part in _batches(keys):
        rows = session.execute(
            select(Agent.job_key, Agent.nominal_return).where(Agent.job_key.in_(part))
        )
        out.update({k: float(r) for k, r in rows})
    return out


def done_keys(session: Session, keys: list[str]) -> set[str]:
    """Which of ``keys`` are done jobs (asked 500 at a time: SQL's bound-parameter limits)."""
    done: set[str] = set()
    for part in _batches(keys):
        done |= set(session.scalars(select(Job.key).where(Job.key.in_(part), Job.status == "done")))
    return done


def plan_facts(
    db_url: str, keys: list[str], train_keys: list[str]
) -> tuple[list[FinishedJob], set[str], dict[str, float]] | None:
    """What ``ccalib plan`` reads, in one read-only transaction: :func:`finished_jobs`, which
    of ``keys`` are done (:func:`done_keys`) and the nominal returns of ``train_keys``
    (:func:`nominal_returns`). None when the URL names a SQLite file that does not exist
    (nothing is created)."""
    db = sqlite_database(db_url)
    if db is not None and not Path(db).exists():
        return None
    engine = make_engine(db_url, readonly=True)
    try:
        with Session(engine) as s:
            return finished_jobs(s), done_keys(s, keys), nominal_returns(s, train_keys)
    finally:
        engine.dispose()
