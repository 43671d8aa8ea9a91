"""Experiment specs (docs/spec.md): YAML parsed into pydantic models and validated up front.

Everything that can be checked before a job runs is checked here — unknown keys, env ids and
shift parameters, out-of-range values, empty grids, ``k`` larger than the calibration set — and
reported, all at once (:func:`parse_spec`), as :class:`SpecError` naming the field path, the
value and what is allowed.

The calibration method models (:data:`METHOD_SPECS`: ``CCDiscSpec``, ``CCNNSpec``) are derived
from the library's registry in :mod:`service.spec.methods`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    Field,
    PrivateAttr,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from ccalib.envs import ENV_IDS, PHYSICS_MODES
from service.keys import content_key
from service.spec.errors import location, message
from service.spec.imported import ImportedModel, ModelSource, byo_checks, is_builtin, load_models
from service.spec.methods import (
    CCNNSpec,
    MethodModel,
    MethodSpec,
    Strict,
    method_label,
    validate_method,
)
from service.spec.methods import error_detail as _error
from service.spec.protocol import expand_protocol
from service.spec.randomise import RandomiseSpec, randomise_checks


class SpecError(ValueError):
    """An invalid experiment spec; ``errors`` is a list of (field path, message)."""

    def __init__(self, errors: list[tuple[str, str]], source: str = "spec") -> None:
        self.errors = errors
        self.source = source
        lines = [f"invalid {source}:"] + [f"  {path}: {msg}" for path, msg in errors]
        super().__init__("\n".join(lines))


_M = TypeVar("_M", bound=Strict)
_Errors = list[tuple[str, str]]  # (field path, message)


class AgentsSpec(Strict):
    """The agents: one per algo and seed, trained with the preset and screened."""

    algos: list[Literal["dqn", "ddqn", "cql"]] = Field(default=["dqn"], min_length=1)
    """The algorithms trained."""
    seeds: int | list[int] = 3
    """n (seeds 0..n-1, n >= 1) or a non-empty list of distinct seeds >= 0."""
    preset: Literal["thesis", "zoo"] = "thesis"
    """Hyperparameter preset (thesis Table B.1, or rl-zoo); overrides win."""
    overrides: dict[str, Any] = Field(default_factory=dict)
    """Single hyperparameters replacing the preset's (total_timesteps, learning_rate, ...)."""
    threshold: float | None = None
    """Keep a seed only if its nominal mean return >= threshold (default: thesis Table B.3)."""
    nominal_episodes: int = Field(default=100, ge=1, le=10_000)
    """Greedy episodes of the nominal screening that threshold applies to."""
    determinism: Literal["machine", "portable"] = "machine"
    """machine: bitwise reproducible on one machine; portable: generic CPU kernels (slower)."""
    models: list[ModelSource] | None = Field(default=None, min_length=1)
    """Model-provided agents instead of training (SB3 DQN zips: path or MLflow uri)."""
    seed_filter: Literal["uncalibrated", "any_policy"] = "uncalibrated"
    """uncalibrated: keep a seed iff its agent's nominal screening return >= threshold;
    any_policy (the thesis notebook): iff any policy's mean evaluation return at the nominal
    shift value >= threshold (every seed is then calibrated and evaluated)."""
    randomise: RandomiseSpec | None = None
    """Domain randomisation of training: {param, low, high}, uniform per episode (the
    nominal screening stays nominal)."""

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


def _calibration_rules(transitions: int | None, methods: list[MethodModel]) -> list[str]:
    """The rules between the methods (distinct labels) and with ``transitions`` (CC-NN ``k``
    at most the calibration set; skipped when ``transitions`` is None, i.e. invalid)."""
    labels = [method_label(m) for m in methods]
    errors = [
        f"two methods share the label {x!r}: give each a distinct 'label'"
        for x in sorted({x for x in labels if labels.count(x) > 1})
    ]
    for m in methods:
        k = getattr(m, "k", None) if isinstance(m, CCNNSpec) else None
        if transitions is None or k is None or k <= transitions:
            continue
        msg = f"cc-nn k = {k} is larger than the calibration set (transitions = {transitions})"
        if msg not in errors:
            errors.append(msg)
    return errors


class CalibrationSpec(Strict):
    """Observe each kept agent in the nominal env, then fit every method."""

    transitions: int = Field(default=10_000, ge=10, le=10_000_000)
    """Nominal transitions observed per agent (the calibration set)."""
    seed: int = Field(default=0, ge=0)
    """First reset seed of the calibration episodes."""
    methods: list[MethodSpec] = Field(min_length=1)
    """The calibration methods (cc-disc, cc-nn); labels must be distinct."""

    @model_validator(mode="after")
    def _check(self) -> CalibrationSpec:
        errors = _calibration_rules(self.transitions, list(self.methods))
        if errors:
            details = [_error((), msg, None) for msg in errors]
            raise ValidationError.from_exception_data(type(self).__name__, details)
        return self


class GridRange(Strict):
    """``num`` values from ``start`` to ``stop``, both included (numpy ``linspace``)."""

    start: float
    stop: float
    num: int = Field(ge=1, le=10_000)


class ShiftSpec(Strict):
    """The shifted physics parameter and its grid."""

    param: str | None = None
    """The shifted parameter (default: the thesis one); another env: an attribute of it."""
    kwarg: str | None = None
    """Instead of param: a constructor keyword of the env, made anew per value; ``a.b`` sets
    key ``b`` of the mapping keyword ``a`` (highway-env: ``config.vehicles_density``)."""
    values: Literal["thesis"] | list[float] | GridRange = "thesis"
    """thesis (the thesis grid), a list of values, or {start, stop, num}."""

    @field_validator("values")
    @classmethod
    def _non_empty(cls, v: Any) -> Any:
        if isinstance(v, list) and not v:
            raise ValueError("the shift grid is empty")
        return v


class EvaluationSpec(Strict):
    """Paired episodes of the uncalibrated and every calibrated policy over the shift grid."""

    episodes: int = Field(default=250, ge=1, le=100_000)
    """Paired episodes per shift value and policy."""
    seed: int = Field(default=0, ge=0)
    """First reset seed of the evaluation episodes."""
    shift: ShiftSpec = Field(default_factory=ShiftSpec)
    r_min: float | None = None
    """The return floor of the improvement ratio (default: thesis Table B.3)."""
    return_range: tuple[float, float] | None = None
    """[r_lo, r_hi]: the env's return range, the denominator of the report's normalised return
    difference (default: ccalib.agents.RETURN_RANGE, from the env's definition)."""

    @field_validator("return_range")
    @classmethod
    def _ordered_range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not (np.isfinite(v).all() and v[0] < v[1]):
            raise ValueError("return_range must be two finite numbers [r_lo, r_hi], r_lo < r_hi")
        return v

    pairing: Literal["paired", "unpaired"] = "paired"
    """paired: every policy runs the same episodes; unpaired (the thesis code): each policy
    its own (service.planner.UNPAIRED_SEED_STRIDE)."""
    below_r_min: Literal["exclude", "keep"] = "exclude"
    """exclude: a ratio whose mean return is below r_min is flagged and left out of the
    statistics; keep (the thesis notebook): divided as it is and used."""
    chunks: Annotated[int, Field(ge=1, le=10_000)] | Literal["auto"] = 1
    """Ray tasks per evaluation job, each a contiguous part of the shift grid (at most one per
    shift value; same seeds, same result): an int, or auto (split while the cluster has more
    free CPUs than runnable jobs). Never part of a job's key (docs/scaling.md)."""


class ReportSpec(Strict):
    """The bootstrap of the headline number's confidence interval."""

    reps: int = Field(default=50_000, ge=100, le=10_000_000)
    """Bootstrap resamples."""
    level: float = Field(default=0.95, gt=0.0, lt=1.0)
    """Confidence level."""
    seed: int = 0
    """Bootstrap seed."""
    thesis_interval: bool = False
    """Also report the headline interval as the thesis computed it: the mean of the per-shift
    CI bounds (not a confidence interval of the headline)."""


class ExperimentSpec(Strict):
    """A ccalib experiment: train agents, calibrate them, evaluate them under shift."""

    name: str = Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    """The experiment's name: letters, digits, _ . - (max 200)."""
    env: str = Field(json_schema_extra={"examples": list(ENV_IDS)})  # checked semantically
    """The gymnasium env id: a built-in one, or any registered (see env_module)."""
    env_module: str | None = None
    """A module to import first, which registers the env id with gymnasium."""
    env_kwargs: dict[str, Any] = Field(default_factory=dict)
    """Constructor keywords: gymnasium.make(env, **env_kwargs) is the nominal env."""
    protocol: Literal["ccalib", "reference"] = "ccalib"
    """reference: set every thesis-code choice the spec does not set itself
    (docs/reference-protocol.md); ccalib: ccalib's defaults."""
    physics: Literal[*PHYSICS_MODES] = "consistent"  # type: ignore[valid-type]
    """consistent, or reference: the thesis code's setattr-only shift."""
    agents: AgentsSpec = Field(default_factory=AgentsSpec)
    calibration: CalibrationSpec
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    report: ReportSpec = Field(default_factory=ReportSpec)
    _models: list[ImportedModel] | None = PrivateAttr(default=None)

    @model_validator(mode="before")
    @classmethod
    def _protocol(cls, data: Any) -> Any:
        return expand_protocol(data)

    @model_validator(mode="after")
    def _nominal_in_grid(self) -> ExperimentSpec:
        if self.agents.seed_filter == "any_policy" and self.nominal_index() is None:
            msg = (
                f"any_policy needs the nominal value of {self.shift_param()} "
                f"({self.nominal_value()}) in the shift grid"
            )
            # at the field's path, not the spec's root
            detail = _error(("agents", "seed_filter"), msg, "any_policy")
            raise ValidationError.from_exception_data(type(self).__name__, [detail])
        return self

    # ---- resolved views (defaults that depend on the env) ----

    def shift_param(self) -> str:
        from ccalib.envs import SHIFTS

        s = self.evaluation.shift
        return s.kwarg or s.param or SHIFTS[self.env].param

    def env_ref(self, evaluation: bool = False) -> Any:
        """The env as ccalib.envs takes it (a built-in id or a GymEnv); with ``evaluation``,
        with the shift's kind (a keyword shift rebuilds the env)."""
        from ccalib.envs import env_ref

        kind = "kwarg" if evaluation and self.evaluation.shift.kwarg else "attribute"
        return env_ref(self.env, self.env_kwargs, self.env_module, kind)

    def imported_models(self) -> list[ImportedModel]:
        """The model files' bytes, read once (:class:`SpecError` if unreadable now)."""
        if self.agents.models is not None and self._models is None:
            models, errors = load_models(self.agents.models, self.env_ref())
            if errors:
                raise SpecError(errors, self.name)
            self._models = models
        return self._models or []

    def shift_values(self) -> list[float]:
        return shift_grid(self.env, self.evaluation.shift.values)

    def nominal_value(self) -> float | None:
        """The nominal value of the shifted parameter (None if the env does not say)."""
        from ccalib.envs import PARAMETERS

        spec = PARAMETERS.get(self.env, {}).get(self.shift_param())
        return None if spec is None else float(spec.nominal)

    def nominal_index(self) -> int | None:
        """The index of the nominal value in the shift grid, or None."""
        nominal = self.nominal_value()
        if nominal is None:
            return None
        hits = [i for i, v in enumerate(self.shift_values()) if abs(v - nominal) <= 1e-9]
        return hits[0] if hits else None

    def filter_nominal(self) -> float | None:
        """The nominal value the any_policy seed filter reads evaluations at (None for the
        uncalibrated filter, which reads the agent's nominal screening)."""
        return self.nominal_value() if self.agents.seed_filter == "any_policy" else None

    def threshold(self) -> float:
        from ccalib.agents import REWARD_THRESHOLDS

        t = self.agents.threshold
        return float(REWARD_THRESHOLDS[self.env] if t is None else t)

    def drops_agent(self, nominal_return: float) -> bool:
        """Whether the seed filter drops an agent of this nominal return before it is
        calibrated (the any-policy filter judges the evaluations instead: it drops none here)."""
        return self.agents.seed_filter == "uncalibrated" and nominal_return < self.threshold()

    def r_min(self) -> float:
        from ccalib.agents import R_MIN

        r = self.evaluation.r_min
        return float(R_MIN[self.env] if r is None else r)

    def return_range(self) -> tuple[float, float] | None:
        """The env's return range (r_lo, r_hi), or None for an env without a default that the
        spec does not give one for (the report then has no normalised difference)."""
        from ccalib.agents import RETURN_RANGE

        r = self.evaluation.return_range or RETURN_RANGE.get(self.env)
        return None if r is None else (float(r[0]), float(r[1]))

    def spec_hash(self) -> str:
        """The content key of the spec; a field added after the first release enters it only
        when given (:data:`KEYED_WHEN_GIVEN`), so an upgrade leaves existing hashes as they were."""
        return content_key(_without_new_defaults(self))


KEYED_WHEN_GIVEN: dict[str, frozenset[str]] = {
    "ExperimentSpec": frozenset({"protocol", "env_module", "env_kwargs"}),
    "AgentsSpec": frozenset({"determinism", "seed_filter", "models", "randomise"}),
    "ShiftSpec": frozenset({"kwarg"}),
    "EvaluationSpec": frozenset({"pairing", "below_r_min", "chunks", "return_range"}),
    "ReportSpec": frozenset({"thesis_interval"}),
}
"""Per spec model, the fields added after the first release: left out of the spec hash when at
their default. A new field goes here (tests/service/test_content_keys.py pins the hashes)."""


def _without_new_defaults(model: BaseModel) -> Any:
    """``model`` dumped to JSON types, without the :data:`KEYED_WHEN_GIVEN` fields that are at
    their default, recursively through sub-models and lists of them."""

    def dump(value: Any) -> Any:
        if isinstance(value, BaseModel):
            late = KEYED_WHEN_GIVEN.get(type(value).__name__, frozenset())
            out = {}
            for name, field in type(value).model_fields.items():
                v = getattr(value, name)
                if name in late and v == field.get_default(call_default_factory=True):
                    continue
                out[name] = dump(v)
            return out
        if isinstance(value, list | tuple):
            return [dump(v) for v in value]
        if isinstance(value, dict):
            return {k: dump(v) for k, v in value.items()}
        return TypeAdapter(type(value)).dump_python(value, mode="json")

    return dump(model)


def shift_grid(env: str, values: Any) -> list[float]:
    """The shift values ``ShiftSpec.values`` stands for in ``env``, rounded to 10 decimals."""
    from ccalib.envs import thesis_grid

    if values == "thesis":
        grid = np.asarray(thesis_grid(env), dtype=float)
    elif isinstance(values, GridRange):
        grid = np.linspace(values.start, values.stop, values.num)
    else:
        grid = np.asarray(values, dtype=float)
    return [float(x) for x in np.round(grid, 10)]


def _part(model: type[_M], raw: Any, keys: tuple[str, ...]) -> _M | None:
    """``model`` validated from the ``keys`` of the mapping ``raw`` alone (its other fields
    take their defaults), or None when ``raw`` is no mapping or one of those keys is invalid."""
    if not isinstance(raw, Mapping):
        return None
    try:
        return model.model_validate({k: raw[k] for k in keys if k in raw})
    except ValidationError:
        return None


def _field_value(model: type[BaseModel], name: str, raw: Mapping[str, Any]) -> Any:
    """Field ``name`` of ``model`` validated from ``raw`` by its type and constraints (for a
    field without field validators), its default when absent; None when invalid."""
    field = model.model_fields[name]
    if name not in raw:
        return field.get_default(call_default_factory=True)
    try:
        return TypeAdapter(Annotated[field.annotation, *field.metadata]).validate_python(raw[name])
    except ValidationError:
        return None


def _calibration_checks(cal: Any) -> _Errors:
    """:func:`_calibration_rules` over the methods that are valid on their own."""
    if not isinstance(cal, Mapping) or not isinstance(cal.get("methods"), list):
        return []
    methods = [validate_method(m)[0] for m in cal["methods"] if isinstance(m, Mapping)]
    valid = [m for m in methods if m is not None]
    transitions = _field_value(CalibrationSpec, "transitions", cal)
    return [("calibration", msg) for msg in _calibration_rules(transitions, valid)]


def _override_checks(env: str, agents: AgentsSpec) -> _Errors:
    """The overrides against the preset of every algo (the first failure)."""
    from ccalib.agents import resolve_hparams

    for algo in agents.algos:
        try:
            resolve_hparams(env, algo, agents.preset, agents.overrides)
        except ValueError as exc:
            return [("agents.overrides", str(exc))]
    return []


def _shift_checks(env: str, param: ShiftSpec | None, grid: ShiftSpec | None) -> _Errors:
    """The shift parameter (``param.param``) and its grid (``grid.values``) against the env;
    None for a part that is invalid by itself."""
    from ccalib.envs import PARAMETERS, SHIFTS, validate_shift

    errors: _Errors = []
    name = None if param is None else (param.param or SHIFTS[env].param)
    if name is not None and name not in PARAMETERS[env]:
        allowed = ", ".join(PARAMETERS[env])
        msg = f"unknown parameter {name!r} for {env}; allowed: {allowed}"
        errors.append(("evaluation.shift.param", msg))
        name = None
    if grid is None:
        return errors
    try:
        values = shift_grid(env, grid.values)
        if not values:
            raise ValueError("the shift grid is empty")
        if name is not None:
            validate_shift(env, name, values)
    except ValueError as exc:
        errors.append(("evaluation.shift.values", str(exc)))
    return errors


def _byo_shift(env: Any, evaluation: Any) -> tuple[ShiftSpec | None, list[float] | None]:
    """The shift's param / kwarg (None if invalid) and its explicit grid (None if invalid or
    ``thesis``), for :func:`service.spec.imported.byo_checks`."""
    raw = evaluation.get("shift", {}) if isinstance(evaluation, Mapping) else None
    shift = _part(ShiftSpec, raw, ("param", "kwarg"))
    grid = _part(ShiftSpec, raw, ("values",))
    if grid is None or grid.values == "thesis" or not isinstance(env, str):
        return shift, None
    return shift, shift_grid(env, grid.values)


def _semantic_checks(data: Mapping[str, Any]) -> _Errors:
    """Checks that need the library's knowledge of envs, agents and methods, read from the raw
    mapping: each runs when its own inputs are valid, whatever else in the spec is not, so its
    errors are reported together with pydantic's."""
    errors = _calibration_checks(data.get("calibration"))
    env = data.get("env")
    byo_shift, byo_values = _byo_shift(env, data.get("evaluation"))
    errors += byo_checks(data, byo_shift, byo_values)
    builtin = isinstance(env, str) and is_builtin(env, data, byo_shift)
    errors += randomise_checks(env, builtin, data.get("agents", {}))
    if not isinstance(env, str) or not builtin:
        return errors
    agents = _part(AgentsSpec, data.get("agents", {}), ("algos", "preset", "overrides"))
    if agents is not None:
        errors += _override_checks(env, agents)
    evaluation = data.get("evaluation", {})
    shift = evaluation.get("shift", {}) if isinstance(evaluation, Mapping) else None
    param, grid = _part(ShiftSpec, shift, ("param",)), _part(ShiftSpec, shift, ("values",))
    return errors + _shift_checks(env, param, grid)


def parse_spec(data: Any, source: str = "spec") -> ExperimentSpec:
    """Validate a spec given as a mapping; raises :class:`SpecError` listing every error at
    once: pydantic's (types, bounds, unknown keys, the library's method checks) and those of
    the semantic checks whose inputs are valid."""
    if not isinstance(data, dict):
        raise SpecError([("(root)", "the spec must be a YAML mapping")], source)
    data = expand_protocol(data)
    errors: _Errors = []
    try:
        spec = ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        errors = [(location(tuple(e["loc"])), message(dict(e))) for e in exc.errors()]
    errors += [e for e in _semantic_checks(data) if e not in errors]
    if errors:
        raise SpecError(errors, source)
    spec.imported_models()  # model files are read now, relative to the current directory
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
