"""SQLAlchemy models of calibration sweeps (thesis §5.3 ablations over an existing experiment).

A sweep is one search over calibration hyperparameters on the kept agents of one experiment;
each trial is one calibration config. Trials are keyed by (sweep, config hash), where the hash
covers everything that determines a trial's numbers (method params, agents, calibration and
evaluation settings), so every write is an idempotent upsert and a finished trial is never run
twice. The schema comes from ``migrations/versions/0002_sweeps.py``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from service.models import Base


class Sweep(Base):
    """One sweep: its spec, its status and the uncalibrated baseline it compares against."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id"), index=True)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    spec_hash: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(20), default="pending")
    # {"key": <hash of agents + evaluation settings>, "means": {agent_key: [mean per value]}}:
    # uncalibrated means for an evaluation grid the experiment itself never ran
    baseline: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # config hashes handed to the Tune run under <workspace>/tune/<name> (decides restore)
    tune_trials: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    mlflow_run_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime)
    updated_at: Mapped[datetime] = mapped_column(DateTime)


class SweepTrial(Base):
    """One calibration config of a sweep, with its headline and per-seed ratios."""

    __tablename__ = "sweep_trials"
    __table_args__ = (UniqueConstraint("sweep_id", "config_hash"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    sweep_id: Mapped[int] = mapped_column(ForeignKey("sweeps.id"), index=True)
    config_hash: Mapped[str] = mapped_column(String(64))
    config: Mapped[dict[str, Any]] = mapped_column(JSON)  # the searched values only
    params: Mapped[dict[str, Any]] = mapped_column(JSON)  # the full calibrator params
    status: Mapped[str] = mapped_column(String(20))  # done | failed
    headline: Mapped[float | None] = mapped_column(Float, nullable=True)
    # {"shift_value": [...], "iqm": [...]}
    per_shift_iqm: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # {"seed": [...], "shift_value": [...], "ratio": [[...]], "mu_calibrated": [[...]],
    #  "mu_uncalibrated": [[...]]}: (n_seeds, n_shifts), None where a ratio is ill-defined
    ratios: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    tune_trial_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    duration_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    mlflow_run_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    updated_at: Mapped[datetime] = mapped_column(DateTime)
