"""Experiment specs (docs/spec.md): YAML parsed into pydantic models and validated up front.

Everything that can be checked before a job runs is checked here — unknown keys, env ids and
shift parameters, out-of-range values, empty grids, ``k`` larger than the calibration set — and
reported as :class:`SpecError` naming the field path, the value and what is allowed.

The calibration method models (:data:`METHOD_SPECS`: ``CCDiscSpec``, ``CCNNSpec``) are derived
from the library's registry (:mod:`ccalib.calibration.registry`): their fields, defaults and
types are the constructors', the top-level fields are the registry's ``spec_fields`` (every
other parameter goes under ``options``), and a method is valid when the library can build it,
so no default or range is written twice.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Self, Union

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from ccalib.calibration.registry import (
    METHOD_NAMES,
    METHODS,
    calibrator_errors,
    method_params,
    option_names,
    spec_fields,
)
from ccalib.envs import ENV_IDS, PHYSICS_MODES
from service.keys import canonical_json as canonical_json  # re-exported for the sweeps
from service.keys import content_key


class SpecError(ValueError):
    """An invalid experiment spec; ``errors`` is a list of (field path, message)."""

    def __init__(self, errors: list[tuple[str, str]], source: str = "spec") -> None:
        self.errors = errors
        self.source = source
        lines = [f"invalid {source}:"] + [f"  {path}: {msg}" for path, msg in errors]
        super().__init__("\n".join(lines))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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


class _MethodSpec(_Strict):
    """Base of the derived method models (:func:`_method_model`): after pydantic's type
    checks, the options are checked against the registry and the library builds the method,
    each rejected value becoming an error at its field (``options.<param>`` for an option,
    the method itself for a rule between several parameters)."""

    name: str  # a Literal of the method's name in every derived model (the discriminator)
    label: str | None = None

    def calibrator_params(self) -> dict[str, Any]:
        """The constructor parameters: every field but name and label, options merged in."""
        params = self.model_dump(mode="json", exclude={"name", "label"})
        options = params.pop("options", {}) or {}
        return {**params, **options}

    @model_validator(mode="after")
    def _library_checks(self) -> Self:
        dumped = self.model_dump(mode="json", exclude={"name", "label"})
        errors = _method_errors(self.name, dumped)
        if errors:
            raise ValidationError.from_exception_data(type(self).__name__, errors)
        return self


def _error(loc: tuple[str, ...], message: str, value: Any) -> InitErrorDetails:
    # the message goes in as a context value: braces in it must not be read as a template
    err = PydanticCustomError("param_error", "{message}", {"message": message})
    return InitErrorDetails(type=err, loc=loc, input=value)


def _method_errors(name: str, dumped: dict[str, Any]) -> list[InitErrorDetails]:
    """The registry's verdict on one method's fields (``dumped``, options included)."""
    fields = set(spec_fields(name))
    allowed = option_names(name)
    options = dumped.pop("options", None) or {}
    errors = []
    for key, value in options.items():
        if key in fields:
            msg = f"{key} is a field of {name}: set it next to name, not under options"
            errors.append(_error(("options", key), msg, value))
        elif key not in allowed:
            msg = f"unknown option {key!r} for {name}; allowed: {', '.join(allowed)}"
            errors.append(_error(("options", key), msg, value))
    params = {**dumped, **{k: v for k, v in options.items() if k in allowed}}
    for err in calibrator_errors(name, params):
        if len(err.params) > 1:
            loc: tuple[str, ...] = ()
        elif err.param in fields:
            loc = (err.param,)
        else:
            loc = ("options", err.param)
        errors.append(_error(loc, str(err), params.get(err.param) if loc else params))
    return errors


def _method_model(name: str) -> type[_MethodSpec]:
    """The pydantic model of method ``name``: ``name`` (a Literal), ``label``, the registry's
    spec fields with the constructor's defaults and annotations, and ``options``."""
    params = method_params(name)
    fields: dict[str, Any] = {"name": (Literal[name], ...)}
    for p in spec_fields(name):
        default = params[p].default
        fields[p] = (params[p].annotation, ... if default is inspect.Parameter.empty else default)
    fields["options"] = (dict[str, Any], Field(default_factory=dict))
    cls = METHODS[name].cls
    return create_model(  # type: ignore[no-any-return, call-overload]
        f"{cls.__name__}Spec",
        __base__=_MethodSpec,
        __module__=__name__,
        __doc__=f"A {name} method ({cls.__module__}.{cls.__name__}); "
        f"options: {', '.join(option_names(name))}.",
        **fields,
    )


METHOD_SPECS: dict[str, type[_MethodSpec]] = {n: _method_model(n) for n in METHOD_NAMES}
"""The spec model of every calibration method, by name (what the sweeps validate against)."""
CCDiscSpec = METHOD_SPECS["cc-disc"]
CCNNSpec = METHOD_SPECS["cc-nn"]
MethodSpec = Annotated[Union[tuple(METHOD_SPECS.values())], Field(discriminator="name")]  # noqa: UP007


def validate_method(
    config: Mapping[str, Any],
) -> tuple[_MethodSpec | None, list[tuple[str, str]]]:
    """Validate one method config (a mapping with ``name``, as under ``calibration.methods``).

    Returns ``(model, [])`` or ``(None, errors)``; every error is ``(path, message)`` with the
    path relative to the config ("alpha", "options.n_tilings"; "" for the method as a whole,
    e.g. ``min_calib`` > ``max_calib``) and a message naming the value and what is allowed.
    """
    name = config.get("name")
    if name not in METHOD_SPECS:
        allowed = ", ".join(repr(n) for n in METHOD_NAMES)
        return None, [("name", f"unknown method name {name!r}; allowed: {allowed}")]
    try:
        return METHOD_SPECS[name].model_validate(dict(config)), []
    except ValidationError as exc:
        return None, [(".".join(map(str, e["loc"])), _message(dict(e))) for e in exc.errors()]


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
            if isinstance(m, CCNNSpec) and m.k > self.transitions:  # type: ignore[attr-defined]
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
    physics: Literal[*PHYSICS_MODES] = "consistent"  # type: ignore[valid-type]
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
        return content_key(self.model_dump(mode="json"))


def method_label(method: _MethodSpec, index: int = 0) -> str:
    """The name a method is reported under: its ``label``, else its ``name``."""
    return method.label or method.name


def _loc(loc: tuple[Any, ...]) -> str:
    # pydantic puts the discriminator tag into the location: drop it for a readable path
    parts = [str(p) for p in loc if p not in METHOD_NAMES]
    return ".".join(parts) or "(root)"


def _message(err: dict[str, Any]) -> str:
    kind = err.get("type", "")
    value = err.get("input")
    if kind == "extra_forbidden":
        return "unknown key"
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
    if kind == "union_tag_invalid":
        return "unknown method name; allowed: " + ", ".join(repr(n) for n in METHOD_NAMES)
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
