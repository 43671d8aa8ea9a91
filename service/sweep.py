"""Calibration sweeps: Ray Tune over CC-DISC / CC-NN hyperparameters (thesis §5.3 ablations).

A sweep takes the kept agents of an experiment that has already run (train jobs done, seed
filter applied) and searches calibration configs: each Tune trial is one config, which
calibrates every kept agent (``workers.tasks.run_calibrate``), evaluates the calibrated policy
over the shift grid (``run_evaluate``, paired episodes) and reports the headline number of
thesis §5.1 / DESIGN.md §5: the mean over shift values of the per-shift IQM over seeds of the
improvement ratio ``(mu_cal - r_min) / (mu_uncal - r_min)``.

Design (DESIGN.md §2 applies unchanged):

* **Validated before anything runs.** The search space is expanded by the driver itself,
  random draws included (a seeded ``numpy.random.Generator``), and every config is validated
  as a ``CCDiscSpec`` / ``CCNNSpec``; Tune then runs an explicit ``grid_search`` over those
  configs. So a bad grid value fails with a :class:`~service.spec.SpecError` (exit 2) before a
  row, a Tune folder or an MLflow run exists, and a re-run draws the very same configs.
* **Content-keyed trials.** A trial's hash covers its full calibrator params, the agents, and
  the calibration and evaluation settings; ``sweep_trials`` is unique on (sweep, hash).
* **Only the driver writes.** Trials are pure compute and return numbers through
  ``tune.report``; a Tune ``Callback`` (running in the driver) records each trial as it ends,
  and a pass over the ``ResultGrid`` after ``fit`` records anything the callback did not see.
* **Resume.** Trials already ``done`` in ``sweep_trials`` are dropped from the search space
  (the store is the source of truth). If configs remain and ``<workspace>/tune/<name>`` holds
  a restorable Tune run whose trials all belong to this sweep and include every remaining
  one (a restored run's search space cannot change), ``Tuner.restore(..., resume_errored=True)``
  continues it: trials Tune finished are not run again (their results come back from Tune's
  storage), unfinished and errored ones run again. Otherwise the folder is replaced by a fresh
  Tune run over the remaining configs.
* **Baselines.** The uncalibrated means come from the store (any evaluation of the agent with
  the same grid, episodes and seed, e.g. the experiment's own); if the sweep overrides the
  evaluation they are computed once per agent as Ray tasks before the trials, and cached in
  the ``sweeps`` row.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import logging
import math
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator
from ray import tune
from sqlalchemy import select, update
from sqlalchemy.engine import make_url

import service.sweep_models  # noqa: F401 — registers the sweep tables on service.models.Base
from service.models import Agent, Evaluation, Job
from service.planner import calibrator_params
from service.spec import (
    CCDiscSpec,
    CCNNSpec,
    ExperimentSpec,
    GridRange,
    SpecError,
    _message,
    _Strict,
    canonical_json,
    parse_spec,
    read_yaml,
)
from service.store import DONE, FAILED, Store, upsert, utcnow
from service.sweep_models import Sweep, SweepTrial
from service.workspace import Workspace

log = logging.getLogger("ccalib.sweep")

METHOD_SPECS: dict[str, type[CCDiscSpec] | type[CCNNSpec]] = {
    "cc-disc": CCDiscSpec,
    "cc-nn": CCNNSpec,
}
# Searchable parameters: name -> (value kind, methods that have it). "int" values drawn from
# uniform / loguniform are rounded to the nearest integer (like Tune's qrandint).
SEARCH_PARAMS: dict[str, tuple[str, tuple[str, ...]]] = {
    "alpha": ("float", ("cc-disc", "cc-nn")),
    "score": ("str", ("cc-disc", "cc-nn")),
    "target": ("str", ("cc-disc", "cc-nn")),
    "quantile": ("str", ("cc-disc", "cc-nn")),
    "truncation_as_terminal": ("bool", ("cc-disc", "cc-nn")),
    "bins": ("int", ("cc-disc",)),
    "discretiser": ("str", ("cc-disc",)),
    "min_calib": ("int", ("cc-disc",)),
    "max_calib": ("int", ("cc-disc",)),
    "k": ("int", ("cc-nn",)),
    "max_distance_quantile": ("float", ("cc-nn",)),
}
MAX_TRIALS = 10_000
MAX_ERRORS = 10  # a grid with one bad value would otherwise repeat it per combination
MAX_PARAM = 6000  # MLflow's limit on a param value


# --------------------------------------------------------------------------------------------
# the sweep spec


class Domain(_Strict):
    """Where one parameter's values come from: exactly one of the four keys."""

    grid: list[Any] | None = Field(default=None, min_length=1)
    choice: list[Any] | None = Field(default=None, min_length=1)
    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None

    @model_validator(mode="after")
    def _one(self) -> Domain:
        given = [k for k in ("grid", "choice", "uniform", "loguniform") if getattr(self, k)]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of grid, choice, uniform, loguniform "
                f"(got {', '.join(given) or 'none'})"
            )
        for key in ("uniform", "loguniform"):
            bounds = getattr(self, key)
            if bounds is not None:
                lo, hi = bounds
                if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                    raise ValueError(f"{key} needs finite [lo, hi] with lo < hi (got {[lo, hi]})")
                if key == "loguniform" and lo <= 0:
                    raise ValueError(f"loguniform needs lo > 0 (got {[lo, hi]})")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("grid", "choice", "uniform", "loguniform") if getattr(self, k))


class ShiftOverride(_Strict):
    values: Literal["thesis"] | list[float] | GridRange


class EvaluationOverride(_Strict):
    """Evaluation settings that replace the experiment's (default: the experiment's)."""

    episodes: int | None = Field(default=None, ge=1, le=100_000)
    seed: int | None = Field(default=None, ge=0)
    shift: ShiftOverride | None = None


class SweepSpec(_Strict):
    """A sweep over calibration hyperparameters on the kept agents of one experiment."""

    name: str = Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    experiment: str = Field(min_length=1)
    method: Literal["cc-disc", "cc-nn"]
    algo: str | None = None  # default: the experiment's only algo
    base: dict[str, Any] = Field(default_factory=dict)
    search: dict[str, Domain] = Field(min_length=1)
    num_samples: int = Field(default=1, ge=1, le=MAX_TRIALS)
    seed: int = Field(default=0, ge=0)  # for choice / uniform / loguniform draws
    evaluation: EvaluationOverride = Field(default_factory=EvaluationOverride)
    metric: Literal["headline"] = "headline"
    mode: Literal["max", "min"] = "max"
    max_concurrent_trials: int | None = Field(default=None, ge=1)

    def spec_hash(self) -> str:
        return hashlib.sha256(canonical_json(self.model_dump(mode="json")).encode()).hexdigest()


@dataclass(frozen=True)
class TrialConfig:
    """One calibration config: the searched values and the full calibrator params."""

    config: dict[str, Any]  # the searched parameters only
    method: CCDiscSpec | CCNNSpec  # validated, base merged in

    @property
    def params(self) -> dict[str, Any]:
        return calibrator_params(self.method)

    def label(self) -> str:
        return config_label(self.config)


def config_label(config: Mapping[str, Any]) -> str:
    """A trial's short name, e.g. ``alpha=0.05,bins=4`` (MLflow run names, tables)."""
    return ",".join(f"{k}={v}" for k, v in config.items())


def _structure_errors(sweep: SweepSpec) -> list[tuple[str, str]]:
    """Checks of the search space that need no store: known params, domain kinds."""
    errors: list[tuple[str, str]] = []
    for key in ("name", "label"):
        if key in sweep.base:
            errors.append((f"base.{key}", "not allowed here: the method is set by 'method'"))
    allowed = [p for p, (_, methods) in SEARCH_PARAMS.items() if sweep.method in methods]
    for param, dom in sweep.search.items():
        if param not in allowed:
            errors.append(
                (
                    f"search.{param}",
                    f"unknown parameter for {sweep.method}; allowed: {', '.join(allowed)}",
                )
            )
            continue
        kind = SEARCH_PARAMS[param][0]
        if dom.kind in ("uniform", "loguniform") and kind in ("str", "bool"):
            errors.append(
                (f"search.{param}", f"{dom.kind} needs a numeric parameter; use grid or choice")
            )
    randomised = any(d.kind != "grid" for d in sweep.search.values())
    if sweep.num_samples > 1 and not randomised:
        errors.append(
            (
                "num_samples",
                "only applies with choice / uniform / loguniform; a grid runs each point once "
                f"(got {sweep.num_samples})",
            )
        )
    return errors


def _draw(dom: Domain, kind: str, rng: np.random.Generator) -> Any:
    """One value of a random domain."""
    if dom.choice is not None:
        return dom.choice[int(rng.integers(len(dom.choice)))]
    if dom.uniform is not None:
        x = float(rng.uniform(*dom.uniform))
    else:
        assert dom.loguniform is not None
        lo, hi = dom.loguniform
        x = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return int(round(x)) if kind == "int" else x


def expand_search(sweep: SweepSpec) -> list[dict[str, Any]]:
    """The searched values of every trial, in a fixed order: the grid's cartesian product
    (in the order the parameters are written), and for each grid point ``num_samples`` draws
    of the random parameters from ``numpy.random.default_rng(sweep.seed)``. Duplicate configs
    (a ``choice`` drawn twice) are kept once."""
    grid = {p: d.grid for p, d in sweep.search.items() if d.grid is not None}
    rand = {p: d for p, d in sweep.search.items() if d.grid is None}
    rng = np.random.default_rng(sweep.seed)
    n = 1 if not rand else sweep.num_samples
    total = math.prod(len(v) for v in grid.values()) * n
    if total > MAX_TRIALS:
        raise SpecError([("search", f"{total} trials; at most {MAX_TRIALS} allowed")], "sweep")
    configs: list[dict[str, Any]] = []
    seen: set[str] = set()
    for point in itertools.product(*grid.values()):
        for _ in range(n):
            drawn = {p: _draw(d, SEARCH_PARAMS[p][0], rng) for p, d in rand.items()}
            values = {**dict(zip(grid, point, strict=True)), **drawn}
            config = {p: values[p] for p in sweep.search}  # the spec's parameter order
            key = json.dumps(config, sort_keys=True, default=str)
            if key not in seen:
                seen.add(key)
                configs.append(config)
    return configs


def _validate_config(
    sweep: SweepSpec, config: dict[str, Any]
) -> tuple[TrialConfig | None, list[tuple[str, str]]]:
    """Validate ``base`` + ``config`` as a method spec; errors point at search or base."""
    cls = METHOD_SPECS[sweep.method]
    shown = json.dumps(config, default=str)
    try:
        method = cls.model_validate({**sweep.base, **config, "name": sweep.method})
    except ValidationError as exc:
        errors = []
        for e in exc.errors():
            loc = tuple(e["loc"])
            top = str(loc[0]) if loc else ""
            where = "search" if top in config or not top else "base"
            path = ".".join([where, *map(str, loc)]) if top else where
            errors.append((path, f"{_message(dict(e))} in trial {shown}"))
        return None, errors
    searched = method.model_dump(mode="json")
    return TrialConfig({p: searched[p] for p in config}, method), []


def trial_configs(sweep: SweepSpec) -> list[TrialConfig]:
    """Expand and validate every trial config; raises :class:`SpecError` listing the bad ones."""
    errors = _structure_errors(sweep)
    if errors:
        raise SpecError(errors, "sweep")
    out: list[TrialConfig] = []
    for config in expand_search(sweep):
        trial, errs = _validate_config(sweep, config)
        errors += [e for e in errs if e not in errors]
        if trial is not None:
            out.append(trial)
    if errors:
        raise SpecError(errors[:MAX_ERRORS], "sweep")
    return out


def parse_sweep(data: Any, source: str = "sweep") -> SweepSpec:
    """Validate a sweep spec given as a mapping (every trial config included); raises
    :class:`SpecError` with field paths. Checks against the experiment come in
    :func:`resolve_sweep`."""
    if not isinstance(data, dict):
        raise SpecError([("(root)", "the sweep spec must be a YAML mapping")], source)
    try:
        sweep = SweepSpec.model_validate(data)
    except ValidationError as exc:
        errors = [
            (".".join(str(p) for p in e["loc"]) or "(root)", _message(dict(e)))
            for e in exc.errors()
        ]
        raise SpecError(errors, source) from None
    try:
        trial_configs(sweep)
    except SpecError as exc:
        raise SpecError(exc.errors, source) from None
    return sweep


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a YAML sweep spec; raises :class:`SpecError`."""
    return parse_sweep(read_yaml(path), str(path))


# --------------------------------------------------------------------------------------------
# resolving a sweep against the store


@dataclass(frozen=True)
class AgentRef:
    key: str
    seed: int
    gamma: float


@dataclass(frozen=True)
class SweepPlan:
    """Everything a sweep run needs, resolved against the store (no Ray, nothing written)."""

    sweep: SweepSpec
    experiment_id: int
    experiment: ExperimentSpec  # the experiment's spec with the sweep's evaluation overrides
    algo: str
    agents: tuple[AgentRef, ...]  # kept agents, by seed
    trials: tuple[TrialConfig, ...]
    hashes: tuple[str, ...]  # config hash of each trial

    @property
    def values(self) -> list[float]:
        return self.experiment.shift_values()

    def evaluation_ident(self) -> dict[str, Any]:
        e = self.experiment
        return {
            "env": e.env,
            "physics": e.physics,
            "param": e.shift_param(),
            "values": self.values,
            "episodes": e.evaluation.episodes,
            "seed": e.evaluation.seed,
        }

    def trial_ident(self, trial: TrialConfig) -> dict[str, Any]:
        from ccalib import SEMANTICS_VERSION

        c = self.experiment.calibration
        return {
            "semantics": SEMANTICS_VERSION,
            "method": trial.method.name,
            "params": trial.params,
            "agents": [a.key for a in self.agents],
            "transitions": c.transitions,
            "calibration_seed": c.seed,
            "evaluation": self.evaluation_ident(),
            "r_min": self.experiment.r_min(),
        }

    def baseline_key(self) -> str:
        ident = {"agents": [a.key for a in self.agents], **self.evaluation_ident()}
        return hashlib.sha256(canonical_json(ident).encode()).hexdigest()


def _hash(obj: Any) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def _with_overrides(exp_spec: dict[str, Any], override: EvaluationOverride) -> dict[str, Any]:
    spec = copy.deepcopy(exp_spec)
    ev = spec.setdefault("evaluation", {})
    if override.episodes is not None:
        ev["episodes"] = override.episodes
    if override.seed is not None:
        ev["seed"] = override.seed
    if override.shift is not None:
        shift = ev.setdefault("shift", {})
        v = override.shift.values
        shift["values"] = v.model_dump() if isinstance(v, GridRange) else v
    return spec


def resolve_sweep(sweep: SweepSpec, store: Store) -> SweepPlan:
    """Check the sweep against its experiment and collect the kept agents; raises
    :class:`SpecError` (unknown experiment, train jobs not done, no kept seed, a bad
    evaluation override, ``k`` larger than the calibration set)."""
    from service.report import agents_frame

    trials = trial_configs(sweep)
    exp = store.experiment(sweep.experiment)
    if exp is None:
        known = ", ".join(e.name for e in store.experiments()) or "none"
        raise SpecError(
            [("experiment", f"no experiment named {sweep.experiment!r}; known: {known}")], "sweep"
        )
    try:
        spec = parse_spec(_with_overrides(exp.spec, sweep.evaluation), "sweep")
    except SpecError as exc:
        raise SpecError(exc.errors, "sweep") from None
    errors: list[tuple[str, str]] = []
    algos = spec.agents.algos
    algo = sweep.algo or (algos[0] if len(algos) == 1 else None)
    if algo is None or algo not in algos:
        errors.append(
            ("algo", f"choose one of the experiment's algos: {', '.join(algos)} (got {algo!r})")
        )
    for t in trials:
        if isinstance(t.method, CCNNSpec) and t.method.k > spec.calibration.transitions:
            where = "search.k" if "k" in t.config else "base.k"
            errors.append(
                (
                    where,
                    f"cc-nn k = {t.method.k} is larger than the calibration set "
                    f"(transitions = {spec.calibration.transitions})",
                )
            )
            break
    if errors or algo is None:
        raise SpecError(errors, "sweep")
    jobs = [j for j in store.jobs(exp.id) if j.kind == "train" and j.payload["algo"] == algo]
    unfinished = [j for j in jobs if j.status != DONE]
    if not jobs or unfinished:
        raise SpecError(
            [
                (
                    "experiment",
                    f"experiment {sweep.experiment!r} has {len(unfinished)} of {len(jobs)} "
                    f"{algo} train jobs not done; finish it first (ccalib resume)",
                )
            ],
            "sweep",
        )
    frame = agents_frame(store, exp.id, spec.threshold())
    frame = frame[(frame["algo"] == algo) & frame["kept"]].sort_values("seed")
    if frame.empty:
        raise SpecError(
            [("experiment", f"experiment {sweep.experiment!r} kept no {algo} seed")], "sweep"
        )
    with store.session() as s:
        hparams = {
            a.job_key: a.hyperparameters
            for a in s.scalars(select(Agent).where(Agent.job_key.in_(list(frame["agent_key"]))))
        }
    agents = tuple(
        AgentRef(str(r.agent_key), int(r.seed), float(hparams[r.agent_key]["gamma"]))
        for r in frame.itertuples()
    )
    plan = SweepPlan(sweep, exp.id, spec, algo, agents, tuple(trials), ())
    return dataclasses.replace(plan, hashes=tuple(_hash(plan.trial_ident(t)) for t in trials))


# --------------------------------------------------------------------------------------------
# the numbers of one trial


def trial_statistics(
    mu_calibrated: np.ndarray, mu_uncalibrated: np.ndarray, r_min: float
) -> dict[str, Any]:
    """Per-seed improvement ratios, their per-shift IQM and the headline (thesis §5.1).

    Args:
        mu_calibrated: (n_seeds, n_shifts) mean return of each calibrated agent.
        mu_uncalibrated: (n_seeds, n_shifts) mean return of each uncalibrated agent.
        r_min: the env's minimum return (thesis Table B.3).

    Returns:
        ``ratio`` (n_seeds, n_shifts), NaN where ``mu_uncalibrated == r_min``;
        ``per_shift_iqm`` (n_shifts,) IQM over seeds of the finite ratios; ``headline`` =
        ``ccalib.stats.headline`` (mean over shift values of the per-shift IQM).
    """
    import warnings

    from ccalib.stats import headline, improvement_ratio, iqm

    with warnings.catch_warnings():
        # below-r_min means are kept, as in service.results.refresh_ratios
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        ratio = improvement_ratio(mu_calibrated, mu_uncalibrated, r_min, on_zero="nan")
    return {
        "ratio": ratio,
        "per_shift_iqm": np.asarray(iqm(ratio, axis=0, nan_policy="omit"), dtype=float),
        "headline": headline(ratio, nan_policy="omit"),
    }


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, list | tuple):
        return [_nan_to_none(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


def _trial(config: dict[str, Any], context: dict[str, Any], models: list[Any]) -> None:
    """The Tune trainable: one calibration config on every kept agent (pure compute).

    ``models`` are Ray object refs (one per agent, put once by the driver); ``context`` holds
    the calibration and evaluation settings and the uncalibrated means (n_agents, n_shifts).
    """
    import ray
    import torch

    from workers.tasks import run_calibrate, run_evaluate

    torch.set_num_threads(1)  # one CPU per trial
    started, t0 = time.time(), time.perf_counter()
    trial = config["trial"]
    mu_c = np.empty((len(models), len(context["values"])))
    for i, (agent, ref) in enumerate(zip(context["agents"], models, strict=True)):
        model = ray.get(ref)
        common = {"env": context["env"], "physics": context["physics"], "agent": agent["key"]}
        cal = run_calibrate(
            {
                **common,
                "method": trial["method"],
                "params": trial["params"],
                "transitions": context["transitions"],
                "seed": context["calibration_seed"],
                "gamma": agent["gamma"],
            },
            model,
        )
        res = run_evaluate(
            {
                **common,
                "param": context["param"],
                "values": context["values"],
                "episodes": context["episodes"],
                "seed": context["eval_seed"],
                "calibrator": trial["hash"],
                "gamma": agent["gamma"],
            },
            model,
            {"method": trial["method"], "params": trial["params"], "files": cal["files"]},
        )
        mu_c[i] = np.asarray(res["returns"], dtype=float).mean(axis=1)
    mu_u = np.asarray(context["mu_uncalibrated"], dtype=float)
    stats = trial_statistics(mu_c, mu_u, context["r_min"])
    tune.report(
        {
            "headline": float(stats["headline"]),
            "per_shift_iqm": [float(x) for x in stats["per_shift_iqm"]],
            "ratio": stats["ratio"].tolist(),
            "mu_calibrated": mu_c.tolist(),
            "started_at": started,
            "seconds": time.perf_counter() - t0,
        }
    )


# --------------------------------------------------------------------------------------------
# recording (driver only)


@dataclass
class TrialRecord:
    config_hash: str
    config: dict[str, Any]
    status: str
    headline: float | None
    per_shift_iqm: list[float | None] | None
    error: str | None


@dataclass
class SweepResult:
    sweep_id: int
    name: str
    mode: str
    trials: list[TrialRecord]  # the spec's configs that have a row, in spec order
    executed: int = 0  # trials run in this call
    skipped: int = 0  # trials already done in the store
    restored: bool = False  # whether a Tune run was restored
    seconds: float = 0.0
    shift_values: list[float] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.trials) and all(t.status == DONE for t in self.trials)

    def ranked(self) -> list[TrialRecord]:
        """Done trials best first (by the sweep's mode), then failed ones."""
        done = [t for t in self.trials if t.status == DONE and t.headline is not None]
        done.sort(key=lambda t: t.headline or 0.0, reverse=self.mode == "max")
        return done + [t for t in self.trials if t not in done]

    def best(self) -> TrialRecord | None:
        ranked = self.ranked()
        return ranked[0] if ranked and ranked[0].status == DONE else None


def _error_text(exc: BaseException | str | None) -> str:
    if exc is None:
        return "the trial ended without reporting a result"
    if isinstance(exc, str):
        lines = [ln for ln in exc.strip().splitlines() if ln.strip()]
        return lines[-1] if lines else exc
    cause = getattr(exc, "cause", None)
    cause = cause if isinstance(cause, BaseException) else exc
    return f"{type(cause).__name__}: {cause}"[-20_000:]


def _flat_params(trial: dict[str, Any]) -> dict[str, str]:
    out = {"method": trial["method"], "config_hash": trial["hash"]}
    for k, v in trial["params"].items():
        out[k] = (v if isinstance(v, str) else json.dumps(v))[:MAX_PARAM]
    return out


class _Sink:
    """Writes trial results to SQL and MLflow; lives in the driver process."""

    def __init__(self, ws: Workspace, sweep_id: int, sweep: str, exp: str, parent: str) -> None:
        self.store = ws.store()
        self.tracker = ws.tracker(self.store)
        self.sweep_id, self.sweep, self.exp, self.parent = sweep_id, sweep, exp, parent

    def close(self) -> None:
        self.store.close()

    def row(self, config_hash: str) -> SweepTrial | None:
        with self.store.session() as s:
            return s.scalar(
                select(SweepTrial).where(
                    SweepTrial.sweep_id == self.sweep_id, SweepTrial.config_hash == config_hash
                )
            )

    def record(
        self,
        trial: dict[str, Any],
        metrics: Mapping[str, Any] | None,
        error: str | None,
        tune_trial_id: str | None,
    ) -> None:
        """Record one finished trial (idempotent): the row first, then its MLflow run."""
        done = error is None and metrics is not None and "headline" in metrics
        row: dict[str, Any] = {
            "sweep_id": self.sweep_id,
            "config_hash": trial["hash"],
            "config": trial["config"],
            "params": trial["params"],
            "status": DONE if done else FAILED,
            "tune_trial_id": tune_trial_id,
            "updated_at": utcnow(),
            "headline": None,
            "per_shift_iqm": None,
            "ratios": None,
            "error": None,
            "started_at": None,
            "duration_s": None,
        }
        if done:
            assert metrics is not None
            ratio = np.asarray(metrics["ratio"], dtype=float)
            row |= {
                "headline": _nan_to_none(float(metrics["headline"])),
                "per_shift_iqm": {
                    "shift_value": trial["values"],
                    "iqm": _nan_to_none(list(metrics["per_shift_iqm"])),
                },
                "ratios": {
                    "seed": trial["seeds"],
                    "shift_value": trial["values"],
                    "ratio": _nan_to_none(ratio.tolist()),
                    "mu_calibrated": metrics["mu_calibrated"],
                    "mu_uncalibrated": trial["mu_uncalibrated"],
                },
                "started_at": datetime.fromtimestamp(metrics["started_at"], UTC).replace(
                    tzinfo=None
                ),
                "duration_s": float(metrics["seconds"]),
            }
        else:
            row["error"] = error or _error_text(None)
        with self.store.session() as s:
            upsert(s, SweepTrial, [row], ["sweep_id", "config_hash"])
        run_id = self._log(trial, row)
        with self.store.session() as s:
            s.execute(
                update(SweepTrial)
                .where(
                    SweepTrial.sweep_id == self.sweep_id, SweepTrial.config_hash == trial["hash"]
                )
                .values(mlflow_run_id=run_id)
            )

    def _log(self, trial: dict[str, Any], row: dict[str, Any]) -> str:
        """A nested MLflow run per trial under the sweep's run; reused if it exists."""
        from mlflow.entities import Metric, Param

        client = self.tracker.client
        exp_id = self.tracker.experiment_id(self.exp)
        found = client.search_runs(
            [exp_id],
            f"tags.`mlflow.parentRunId` = '{self.parent}' and "
            f"tags.`ccalib.config_hash` = '{trial['hash']}' and "
            f"tags.`ccalib.status` = '{row['status']}'",
            max_results=1,
        )
        if found:
            return found[0].info.run_id
        tags = {
            "mlflow.parentRunId": self.parent,
            "ccalib.kind": "sweep-trial",
            "ccalib.sweep": self.sweep,
            "ccalib.experiment": self.exp,
            "ccalib.config_hash": trial["hash"],
            "ccalib.status": row["status"],
        }
        if row["error"]:
            tags["ccalib.error"] = row["error"][:5000]
        name = config_label(trial["config"])[:250]
        run = client.create_run(exp_id, run_name=name, tags=tags).info.run_id
        params = [Param(k, v) for k, v in _flat_params(trial).items()]
        now = int(time.time() * 1000)
        metrics: list[Metric] = []
        if row["status"] == DONE:
            if row["headline"] is not None:
                metrics.append(Metric("headline", row["headline"], now, 0))
            for i, (v, q) in enumerate(
                zip(trial["values"], row["per_shift_iqm"]["iqm"], strict=True)
            ):
                metrics.append(Metric("shift_value", float(v), now, i))
                if q is not None:
                    metrics.append(Metric("iqm_ratio", float(q), now, i))
            metrics.append(Metric("n_seeds", float(len(trial["seeds"])), now, 0))
            metrics.append(Metric("trial_seconds", row["duration_s"], now, 0))
        client.log_batch(run, metrics=metrics, params=params)
        client.set_terminated(run, status="FINISHED" if row["status"] == DONE else "FAILED")
        return run


# Sinks of the sweeps running in this process. The Tune callback is pickled into Tune's
# experiment state (and unpickled on restore), so it holds only the sweep's id and finds its
# sink here; a callback without a live sink records nothing (the ResultGrid pass does).
_SINKS: dict[int, _Sink] = {}


class TrialRecorder(tune.Callback):
    """Records each trial in the driver as soon as Tune reports it finished or errored."""

    def __init__(self, sweep_id: int) -> None:
        self.sweep_id = sweep_id

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        sink = _SINKS.get(self.sweep_id)
        if sink is not None:
            sink.record(trial.config["trial"], trial.last_result, None, trial.trial_id)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        sink = _SINKS.get(self.sweep_id)
        if sink is not None:
            sink.record(trial.config["trial"], None, _trial_error(trial), trial.trial_id)


def _trial_error(trial: Any) -> str:
    """The error a trial just raised: Tune pickles it next to the trial before callbacks run."""
    from ray import cloudpickle

    path = getattr(trial, "pickled_error_file", None)
    if path and Path(path).exists():
        try:
            return _error_text(cloudpickle.loads(Path(path).read_bytes()))
        except Exception:  # noqa: BLE001 — an unreadable error file must not stop the sweep
            pass
    path = getattr(trial, "error_file", None)
    if path and Path(path).exists():
        return _error_text(Path(path).read_text())
    return "the trial failed (no error text)"


def _trial_dirname(trial: Any) -> str:
    return f"trial-{trial.config['trial']['hash'][:16]}"


# --------------------------------------------------------------------------------------------
# the driver


def _register(store: Store, plan: SweepPlan) -> Sweep:
    """Insert or update the ``sweeps`` row (status running); returns it."""
    now = utcnow()
    sweep = plan.sweep
    with store.session() as s:
        row = s.scalar(select(Sweep).where(Sweep.name == sweep.name))
        if row is None:
            row = Sweep(
                name=sweep.name,
                experiment_id=plan.experiment_id,
                spec=sweep.model_dump(mode="json"),
                spec_hash=sweep.spec_hash(),
                status="running",
                created_at=now,
                updated_at=now,
            )
            s.add(row)
        else:
            row.experiment_id = plan.experiment_id
            row.spec, row.spec_hash = sweep.model_dump(mode="json"), sweep.spec_hash()
            row.status, row.updated_at = "running", now
        s.flush()
        return row


def _update(store: Store, sweep_id: int, **values: Any) -> None:
    with store.session() as s:
        s.execute(update(Sweep).where(Sweep.id == sweep_id).values(**values, updated_at=utcnow()))


def _models(store: Store, ws: Workspace, agents: Sequence[AgentRef]) -> list[dict[str, Any]]:
    """The trained agents as the workers' model inputs (bytes + identity)."""
    art = ws.artefacts()
    with store.session() as s:
        rows = {
            a.job_key: a
            for a in s.scalars(select(Agent).where(Agent.job_key.in_([a.key for a in agents])))
        }
    return [
        {
            "bytes": art.read(rows[a.key].model_uri),
            "env": rows[a.key].env,
            "algo": rows[a.key].algo,
            "seed": rows[a.key].seed,
            "hparams": rows[a.key].hyperparameters,
        }
        for a in agents
    ]


def _stored_baseline(store: Store, plan: SweepPlan) -> dict[str, list[float]]:
    """Uncalibrated means already in the store for the plan's evaluation settings."""
    ident = plan.evaluation_ident()
    keys = [a.key for a in plan.agents]
    out: dict[str, dict[float, float]] = {k: {} for k in keys}
    with store.session() as s:
        rows = s.execute(
            select(Evaluation, Job.payload)
            .join(Job, Job.key == Evaluation.job_key)
            .where(Evaluation.agent_key.in_(keys), Evaluation.calibrator_key.is_(None))
        )
        for e, payload in rows:
            same = all(payload.get(k) == ident[k] for k in ("physics", "param", "episodes", "seed"))
            if same and e.shift_value in ident["values"]:
                out[e.agent_key][e.shift_value] = e.mean_return
    return {
        k: [v[x] for x in ident["values"]]
        for k, v in out.items()
        if all(x in v for x in ident["values"])
    }


def _baseline(store: Store, plan: SweepPlan, sweep_row: Sweep, refs: dict[str, Any]) -> np.ndarray:
    """(n_agents, n_shifts) uncalibrated means: from the store, the sweep's cache, or computed
    once per agent as Ray tasks (only when the sweep's evaluation differs from every stored
    one)."""
    import ray

    from workers.remote import remote_functions

    key = plan.baseline_key()
    known = _stored_baseline(store, plan)
    cached = sweep_row.baseline or {}
    if cached.get("key") == key:
        known = {**cached["means"], **known}
    missing = [a for a in plan.agents if a.key not in known]
    if missing:
        evaluate = remote_functions()["evaluate"]
        ident = plan.evaluation_ident()
        futures = [
            evaluate.remote({**ident, "agent": a.key, "calibrator": None}, refs[a.key], None)
            for a in missing
        ]
        for a, res in zip(missing, ray.get(futures), strict=True):
            known[a.key] = np.asarray(res["returns"], dtype=float).mean(axis=1).tolist()
        means = {a.key: known[a.key] for a in plan.agents}
        _update(store, sweep_row.id, baseline={"key": key, "means": means})
    return np.asarray([known[a.key] for a in plan.agents], dtype=float)


def _parent_run(ws: Workspace, store: Store, plan: SweepPlan, row: Sweep, fresh: bool) -> str:
    """The sweep's MLflow run in the experiment's MLflow experiment (one per spec version)."""
    from mlflow.entities import Param

    tracker = ws.tracker(store)
    client = tracker.client
    exp_id = tracker.experiment_id(plan.sweep.experiment)
    spec_hash = plan.sweep.spec_hash()
    if not fresh:
        found = client.search_runs(
            [exp_id],
            f"tags.`ccalib.kind` = 'sweep' and tags.`ccalib.sweep` = '{plan.sweep.name}' and "
            f"tags.`ccalib.spec_hash` = '{spec_hash}'",
            max_results=1,
        )
        if found:
            run_id = found[0].info.run_id
            client.update_run(run_id, status="RUNNING")
            return run_id
    tags = {
        "ccalib.kind": "sweep",
        "ccalib.sweep": plan.sweep.name,
        "ccalib.experiment": plan.sweep.experiment,
        "ccalib.spec_hash": spec_hash,
    }
    run_id = client.create_run(exp_id, run_name=f"sweep-{plan.sweep.name}", tags=tags).info.run_id
    spec = plan.sweep.model_dump(mode="json")
    params = {
        "method": plan.sweep.method,
        "algo": plan.algo,
        "metric": plan.sweep.metric,
        "mode": plan.sweep.mode,
        "n_trials": str(len(plan.trials)),
        "seeds": json.dumps([a.seed for a in plan.agents]),
        "base": json.dumps(spec["base"]),
        "search": json.dumps(spec["search"]),
        "evaluation": json.dumps(plan.evaluation_ident()),
    }
    client.log_batch(run_id, params=[Param(k, v[:MAX_PARAM]) for k, v in params.items()])
    _update(store, row.id, mlflow_run_id=run_id)
    return run_id


def _trial_payload(plan: SweepPlan, i: int, mu_u: np.ndarray) -> dict[str, Any]:
    """What a trial carries in its Tune config: identity, params and what its row needs."""
    t = plan.trials[i]
    return {
        "hash": plan.hashes[i],
        "method": t.method.name,
        "config": t.config,
        "params": t.params,
        "seeds": [a.seed for a in plan.agents],
        "values": plan.values,
        "mu_uncalibrated": mu_u.tolist(),
    }


def _run_tune(
    plan: SweepPlan,
    ws: Workspace,
    store: Store,
    row: Sweep,
    pending: list[int],
    mu_u: np.ndarray,
    refs: dict[str, Any],
    resume: bool,
) -> tuple[Any, bool]:
    """Run (or restore) the Tune experiment over the pending trials; returns its ResultGrid
    and whether it was restored."""
    e = plan.experiment
    context = {
        "env": e.env,
        "physics": e.physics,
        "param": e.shift_param(),
        "values": plan.values,
        "episodes": e.evaluation.episodes,
        "eval_seed": e.evaluation.seed,
        "transitions": e.calibration.transitions,
        "calibration_seed": e.calibration.seed,
        "r_min": e.r_min(),
        "agents": [{"key": a.key, "seed": a.seed, "gamma": a.gamma} for a in plan.agents],
        "mu_uncalibrated": mu_u.tolist(),
    }
    trainable = tune.with_resources(
        tune.with_parameters(_trial, context=context, models=[refs[a.key] for a in plan.agents]),
        {"cpu": 1},
    )
    storage = ws.root / "tune"
    path = storage / plan.sweep.name
    wanted = [plan.hashes[i] for i in pending]
    # restorable only if that Tune run covers exactly trials of this plan, the pending ones
    # included (its search space cannot change on restore)
    tuned = set(row.tune_trials or [])
    same_run = bool(tuned) and set(wanted) <= tuned <= set(plan.hashes)
    if resume and same_run and tune.Tuner.can_restore(str(path)):
        log.info("restoring the Tune run at %s", path)
        tuner = tune.Tuner.restore(str(path), trainable=trainable, resume_errored=True)
        return tuner.fit(), True
    if path.exists():
        shutil.rmtree(path)  # a Tune run of another spec (or unrestorable): start over
    _update(store, row.id, tune_trials=wanted)
    param_space = {"trial": tune.grid_search([_trial_payload(plan, i, mu_u) for i in pending])}
    tuner = tune.Tuner(
        trainable,
        param_space=param_space,
        tune_config=tune.TuneConfig(
            metric=plan.sweep.metric,
            mode=plan.sweep.mode,
            num_samples=1,  # the grid already lists every trial
            max_concurrent_trials=plan.sweep.max_concurrent_trials,
            trial_dirname_creator=_trial_dirname,
            reuse_actors=True,
        ),
        run_config=tune.RunConfig(
            name=plan.sweep.name,
            storage_path=str(storage),
            callbacks=[TrialRecorder(row.id)],
            failure_config=tune.FailureConfig(max_failures=0),  # failures are deterministic
            verbose=0,
        ),
    )
    return tuner.fit(), False


def _record_grid(sink: _Sink, grid: Any) -> None:
    """Record every result of the ResultGrid the callback has not recorded (e.g. trials Tune
    finished before a driver crash, restored from Tune's storage)."""
    for result in grid:
        trial = result.config["trial"]
        metrics = result.metrics or {}
        error = _error_text(result.error) if result.error is not None else None
        if error is None and "headline" not in metrics:
            error = _error_text(None)
        status = FAILED if error else DONE
        row = sink.row(trial["hash"])
        if row is not None and row.status == status and row.mlflow_run_id:
            continue
        sink.record(trial, None if error else metrics, error, metrics.get("trial_id"))


def _trial_rows(store: Store, sweep_id: int) -> dict[str, SweepTrial]:
    with store.session() as s:
        rows = s.scalars(select(SweepTrial).where(SweepTrial.sweep_id == sweep_id))
        return {r.config_hash: r for r in rows}


def _finish(
    store: Store, ws: Workspace, plan: SweepPlan, sweep_id: int, parent: str, since: datetime
) -> SweepResult:
    """Collect the trial rows of the plan, set the sweep's status, close its MLflow run."""
    rows = _trial_rows(store, sweep_id)
    trials, executed = [], 0
    for h in plan.hashes:
        r = rows.get(h)
        if r is None:
            continue
        iqm = (r.per_shift_iqm or {}).get("iqm")
        trials.append(TrialRecord(h, r.config, r.status, r.headline, iqm, r.error))
        fresh = r.status == FAILED or (r.started_at is not None and r.started_at >= since)
        executed += int(r.updated_at >= since and fresh)
    result = SweepResult(
        sweep_id, plan.sweep.name, plan.sweep.mode, trials, executed, shift_values=plan.values
    )
    complete = len(trials) == len(plan.hashes)
    status = "done" if result.ok and complete else ("failed" if complete else "incomplete")
    _update(store, sweep_id, status=status)
    from mlflow.entities import Metric

    client = ws.tracker(store).client
    now = int(time.time() * 1000)
    n_done = sum(t.status == DONE for t in trials)
    metrics = [
        Metric("trials_done", float(n_done), now, 0),
        Metric("trials_failed", float(len(trials) - n_done), now, 0),
    ]
    best = result.best()
    if best is not None and best.headline is not None:
        metrics.append(Metric(f"best_{plan.sweep.metric}", best.headline, now, 0))
    client.log_batch(parent, metrics=metrics)
    client.set_terminated(parent, status="FINISHED" if status == "done" else "FAILED")
    return result


def run_sweep(
    sweep_spec: SweepSpec | Mapping[str, Any],
    workspace: Workspace,
    ray_address: str | None = None,
    resume: bool = True,
) -> SweepResult:
    """Run a sweep on the kept agents of its experiment (see the module docstring).

    Everything is validated before anything is written (:class:`SpecError` otherwise).
    With ``resume`` (default), trials done in the store are not run again and a matching Tune
    run under ``<workspace>/tune/<name>`` is restored; ``resume=False`` runs every trial anew
    (rows are overwritten, MLflow gets a new sweep run).
    """
    import ray

    from service.scheduler import init_ray

    t0 = time.monotonic()
    since = utcnow()
    sweep = sweep_spec if isinstance(sweep_spec, SweepSpec) else parse_sweep(dict(sweep_spec))
    store = workspace.store()
    try:
        plan = resolve_sweep(sweep, store)  # raises before anything is written
        row = _register(store, plan)
        parent = _parent_run(workspace, store, plan, row, fresh=not resume)
        done = {h for h, r in _trial_rows(store, row.id).items() if r.status == DONE}
        pending = [i for i, h in enumerate(plan.hashes) if not (resume and h in done)]
        restored = False
        if pending:  # Ray only when there is work
            init_ray(ray_address)
            models = _models(store, workspace, plan.agents)
            refs = {a.key: ray.put(m) for a, m in zip(plan.agents, models, strict=True)}
            mu_u = _baseline(store, plan, row, refs)
            sink = _Sink(workspace, row.id, sweep.name, sweep.experiment, parent)
            _SINKS[row.id] = sink
            try:
                grid, restored = _run_tune(plan, workspace, store, row, pending, mu_u, refs, resume)
                _record_grid(sink, grid)
            finally:
                _SINKS.pop(row.id, None)
                sink.close()
        result = _finish(store, workspace, plan, row.id, parent, since)
        result.skipped = len(plan.hashes) - len(pending)
        result.restored = restored
        result.seconds = time.monotonic() - t0
        return result
    finally:
        store.close()


# --------------------------------------------------------------------------------------------
# command line


def sweep_table(result: SweepResult, sweep: SweepSpec) -> Any:
    """A rich table of the trials, best first."""
    from rich.table import Table

    table = Table(title=f"sweep {result.name}: {sweep.method} on {sweep.experiment} "
                        f"({sweep.metric}, {sweep.mode})")  # fmt: skip
    params = list(sweep.search)
    show_shifts = 0 < len(result.shift_values) <= 6
    for col in ["#", *params, sweep.metric]:
        table.add_column(col, justify="right")
    if show_shifts:
        for v in result.shift_values:
            table.add_column(f"IQM @ {v:g}", justify="right")
    table.add_column("status")
    table.add_column("error", overflow="fold", max_width=60)
    for rank, t in enumerate(result.ranked(), start=1):
        shifts = []
        if show_shifts:
            shifts = [
                "—" if t.per_shift_iqm is None or x is None else f"{x:.3f}"
                for x in (t.per_shift_iqm or [None] * len(result.shift_values))
            ]
        table.add_row(
            str(rank),
            *[str(t.config.get(p)) for p in params],
            "—" if t.headline is None else f"{t.headline:.3f}",
            *shifts,
            t.status,
            (t.error or "")[:300],
            style="bold" if rank == 1 and t.status == DONE else None,
        )
    return table


def main_sweep(
    path: str,
    workspace: str | Path | None = None,
    db: str | None = None,
    mlflow: str | None = None,
    ray_address: str | None = None,
) -> int:
    """``ccalib sweep SWEEP.yaml``: 0 when every trial is done, 2 for an invalid sweep (nothing
    written), 1 when a trial failed or the run broke."""
    from rich.console import Console

    out, err = Console(), Console(stderr=True)
    try:
        sweep = load_sweep(path)
        ws = Workspace.resolve(workspace, db, mlflow)
        db_file = make_url(ws.db_url).database if ws.db_url.startswith("sqlite") else None
        if db_file and not Path(db_file).exists():  # nothing to sweep over: write nothing
            raise SpecError(
                [("experiment", f"no results database at {db_file}: run the experiment first")],
                path,
            )
        result = run_sweep(sweep, ws, ray_address)
        from service.sweep_report import build_sweep_report, write_sweep_report

        folder = write_sweep_report(build_sweep_report(ws.store(), sweep.name), ws.reports)
    except SpecError as exc:
        err.print(str(exc), markup=False, highlight=False)
        return 2
    except Exception as exc:  # noqa: BLE001 — the CLI reports any runtime failure as exit 1
        log.exception("sweep failed")
        err.print(f"sweep failed: {type(exc).__name__}: {exc}", markup=False, highlight=False)
        return 1
    out.print(sweep_table(result, sweep))
    how = "restored Tune run" if result.restored else "fresh Tune run"
    out.print(
        f"{len(result.trials)} trials: ran {result.executed}"
        + (f" ({how})" if result.executed or result.restored else "")
        + f", {result.skipped} already done; {result.seconds:.0f} s",
        markup=False,
    )
    out.print(f"results database: {ws.db_url} (tables sweeps, sweep_trials)", markup=False)
    out.print(f"report: {folder / 'report.md'}", markup=False, soft_wrap=True)
    return 0 if result.ok else 1
