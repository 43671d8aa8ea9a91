"""Experiment specs (DESIGN.md §4): YAML parsed into pydantic models and validated up front.

Everything that can be checked before a job runs is checked here — unknown keys, env ids and
shift parameters, out-of-range values, empty grids, ``k`` larger than the calibration set — and
reported as :class:`SpecError` naming the field path, the value and what is allowed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

ENV_IDS = ("CartPole-v1", "MountainCar-v0", "Acrobot-v1", "LunarLander-v3")


class SpecError(ValueError):
    """An invalid experiment spec; ``errors`` is a list of (field path, message)."""

    def __init__(self, errors: list[tuple[str, str]], source: str = "spec") -> None:
        self.errors = errors
        self.source = source
        lines = [f"invalid {source}:"] + [f"  {path}: {msg}" for path, msg in errors]
        super().__init__("\n".join(lines))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Alpha = Annotated[float, Field(gt=0.0, lt=1.0)]


class AgentsSpec(_Strict):
    algos: list[Literal["dqn", "ddqn", "cql"]] = Field(default=["dqn"], min_length=1)
    seeds: int | list[int] = 3
    preset: Literal["thesis", "zoo"] = "thesis"
    overrides: dict[str, Any] = Field(default_factory=dict)
    # keep a seed only if its uncalibrated nominal mean return >= threshold (default: Table B.3)
    threshold: float | None = None
    nominal_episodes: int = Field(default=100, ge=1, le=10_000)

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: int | list[int]) -> int | list[int]:
        if isinstance(v, int):
            if v < 1:
                raise ValueError(f"must be >= 1 (got {v})")
        else:
            if not v:
                raise ValueError("the seed list is empty")
            if any(s < 0 for s in v):
                raise ValueError(f"seeds must be >= 0 (got {v})")
            if len(set(v)) != len(v):
                raise ValueError(f"seeds must be distinct (got {v})")
        return v

    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)


class CCDiscSpec(_Strict):
    name: Literal["cc-disc"]
    label: str | None = None
    alpha: Alpha = 0.01
    bins: int = Field(default=6, ge=1, le=1000)
    quantiles: tuple[float, float] = (0.1, 0.9)
    min_calib: int = Field(default=50, ge=1)
    max_calib: int = Field(default=500, ge=1)
    discretiser: Literal["grid", "tile", "tree"] = "grid"
    score: Literal["signed", "unsigned"] = "signed"
    target: Literal["td", "mc"] = "td"
    quantile: Literal["exact", "reference"] = "exact"
    truncation_as_terminal: bool = False
    adaptive: bool = False
    options: dict[str, Any] = Field(default_factory=dict)  # discretiser-specific (n_tilings, ...)

    @model_validator(mode="after")
    def _check(self) -> CCDiscSpec:
        lo, hi = self.quantiles
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(
                f"quantiles must satisfy 0 <= lo < hi <= 1 (got {list(self.quantiles)})"
            )
        if self.min_calib > self.max_calib:
            raise ValueError(
                f"min_calib ({self.min_calib}) must not exceed max_calib ({self.max_calib})"
            )
        return self


class CCNNSpec(_Strict):
    name: Literal["cc-nn"]
    label: str | None = None
    alpha: Alpha = 0.1
    k: int = Field(default=50, ge=1)
    max_distance_quantile: float = Field(default=0.9, gt=0.0, le=1.0)
    score: Literal["signed", "unsigned"] = "signed"
    target: Literal["td", "mc"] = "td"
    quantile: Literal["exact", "reference"] = "exact"
    truncation_as_terminal: bool = False
    action_as_feature: bool = False
    # an action the greedy agent (almost) never took is out of distribution: fallback offset
    sparse_actions: Literal["raise", "fallback"] = "fallback"
    options: dict[str, Any] = Field(default_factory=dict)  # index choice, ...


MethodSpec = Annotated[CCDiscSpec | CCNNSpec, Field(discriminator="name")]


class CalibrationSpec(_Strict):
    transitions: int = Field(default=10_000, ge=10, le=10_000_000)
    seed: int = Field(default=0, ge=0)
    methods: list[MethodSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> CalibrationSpec:
        labels = [method_label(m, i) for i, m in enumerate(self.methods)]
        dupes = sorted({x for x in labels if labels.count(x) > 1})
        if dupes:
            raise ValueError(
                f"two methods share the label {dupes[0]!r}: give each a distinct 'label'"
            )
        for m in self.methods:
            if isinstance(m, CCNNSpec) and m.k > self.transitions:
                raise ValueError(
                    f"cc-nn k = {m.k} is larger than the calibration set "
                    f"(transitions = {self.transitions})"
                )
        return self


class GridRange(_Strict):
    start: float
    stop: float
    num: int = Field(ge=1, le=10_000)


class ShiftSpec(_Strict):
    param: str | None = None  # default: the env's thesis shift parameter
    values: Literal["thesis"] | list[float] | GridRange = "thesis"

    @field_validator("values")
    @classmethod
    def _non_empty(cls, v: Any) -> Any:
        if isinstance(v, list) and not v:
            raise ValueError("the shift grid is empty")
        return v


class EvaluationSpec(_Strict):
    episodes: int = Field(default=250, ge=1, le=100_000)
    seed: int = Field(default=0, ge=0)
    shift: ShiftSpec = Field(default_factory=ShiftSpec)
    r_min: float | None = None  # default: thesis Table B.3


class ReportSpec(_Strict):
    reps: int = Field(default=50_000, ge=100, le=10_000_000)
    level: float = Field(default=0.95, gt=0.0, lt=1.0)
    seed: int = 0


class ExperimentSpec(_Strict):
    name: str = Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    env: str
    physics: Literal["consistent", "reference"] = "consistent"
    agents: AgentsSpec = Field(default_factory=AgentsSpec)
    calibration: CalibrationSpec
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    report: ReportSpec = Field(default_factory=ReportSpec)

    @field_validator("env")
    @classmethod
    def _env(cls, v: str) -> str:
        if v not in ENV_IDS:
            raise ValueError(f"unknown env {v!r}; allowed: {', '.join(ENV_IDS)}")
        return v

    # ---- resolved views (defaults that depend on the env) ----

    def shift_param(self) -> str:
        from ccalib.envs import SHIFTS

        return self.evaluation.shift.param or SHIFTS[self.env].param

    def shift_values(self) -> list[float]:
        from ccalib.envs import thesis_grid

        v = self.evaluation.shift.values
        if v == "thesis":
            grid = np.asarray(thesis_grid(self.env), dtype=float)
        elif isinstance(v, GridRange):
            grid = np.linspace(v.start, v.stop, v.num)
        else:
            grid = np.asarray(v, dtype=float)
        return [float(x) for x in np.round(grid, 10)]

    def threshold(self) -> float:
        from ccalib.agents import REWARD_THRESHOLDS

        t = self.agents.threshold
        return float(REWARD_THRESHOLDS[self.env] if t is None else t)

    def r_min(self) -> float:
        from ccalib.agents import R_MIN

        r = self.evaluation.r_min
        return float(R_MIN[self.env] if r is None else r)

    def spec_hash(self) -> str:
        return hashlib.sha256(canonical_json(self.model_dump(mode="json")).encode()).hexdigest()


def method_label(method: CCDiscSpec | CCNNSpec, index: int = 0) -> str:
    """The name a method is reported under: its ``label``, else its ``name``."""
    return method.label or method.name


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _loc(loc: tuple[Any, ...]) -> str:
    # pydantic puts the discriminator tag into the location: drop it for a readable path
    parts = [str(p) for p in loc if p not in ("cc-disc", "cc-nn")]
    return ".".join(parts) or "(root)"


def _message(err: dict[str, Any]) -> str:
    kind = err.get("type", "")
    value = err.get("input")
    if kind == "extra_forbidden":
        return "unknown key"
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
    if kind == "union_tag_invalid":
        return "unknown method name; allowed: 'cc-disc', 'cc-nn'"
    if kind == "missing":
        return "required field is missing"
    shown = json.dumps(value) if isinstance(value, int | float | str | bool) else None
    return f"{msg} (got {shown})" if shown and "got" not in msg else msg


def _semantic_checks(spec: ExperimentSpec) -> list[tuple[str, str]]:
    """Checks that need the library's knowledge of envs and agents."""
    from ccalib.agents import resolve_hparams
    from ccalib.envs import PARAMETERS, validate_shift

    errors: list[tuple[str, str]] = []
    for algo in spec.agents.algos:
        try:
            resolve_hparams(spec.env, algo, spec.agents.preset, spec.agents.overrides)
        except ValueError as exc:
            errors.append(("agents.overrides", str(exc)))
            break
    try:
        values = spec.shift_values()
    except ValueError as exc:
        errors.append(("evaluation.shift.values", str(exc)))
        return errors
    if not values:
        errors.append(("evaluation.shift.values", "the shift grid is empty"))
    param = spec.shift_param()
    if param not in PARAMETERS[spec.env]:
        allowed = ", ".join(PARAMETERS[spec.env])
        errors.append(
            (
                "evaluation.shift.param",
                f"unknown parameter {param!r} for {spec.env}; allowed: {allowed}",
            )
        )
    elif values:
        try:
            validate_shift(spec.env, param, values)
        except ValueError as exc:
            errors.append(("evaluation.shift.values", str(exc)))
    return errors


def parse_spec(data: Any, source: str = "spec") -> ExperimentSpec:
    """Validate a spec given as a mapping; raises :class:`SpecError`."""
    if not isinstance(data, dict):
        raise SpecError([("(root)", "the spec must be a YAML mapping")], source)
    try:
        spec = ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        errors = [(_loc(tuple(e["loc"])), _message(dict(e))) for e in exc.errors()]
        raise SpecError(errors, source) from None
    errors = _semantic_checks(spec)
    if errors:
        raise SpecError(errors, source)
    return spec


def read_yaml(path: str | Path) -> Any:
    """The parsed YAML document at ``path``; raises :class:`SpecError` if unreadable."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError([("(file)", f"cannot read {path}: {exc.strerror}")], str(path)) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError([("(yaml)", f"not valid YAML: {exc}")], str(path)) from None


def load_spec(path: str | Path) -> ExperimentSpec:
    """Read and validate a YAML spec file; raises :class:`SpecError`."""
    return parse_spec(read_yaml(path), str(path))
