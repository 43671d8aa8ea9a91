"""Calibration methods by name: the one place that maps a method name to its classes.

"cc-disc" is :class:`~ccalib.calibration.ccdisc.CCDisc` (thesis §4.6), or
:class:`~ccalib.calibration.adaptive.AdaptiveCCDisc` (§5.3.5) when its parameters say
``adaptive: true``; "cc-nn" is :class:`~ccalib.calibration.ccnn.CCNN` (§4.7). A method's
parameters, their defaults and their types are read from the constructor signatures
(:func:`method_params`): nothing here or in the service repeats a default.

Spec fields and options. The service's spec gives a method's parameters either as top-level
fields or inside ``options``, and a job's content key hashes every top-level field (defaults
included) but an option only when it is given. :data:`SPEC_FIELDS` freezes the top-level
fields as they were when the registry was introduced; every parameter added since, and every
one added in future, is an option, so adding a parameter never changes an existing key.
"""

from __future__ import annotations

import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from ccalib.calibration.adaptive import AdaptiveCCDisc
from ccalib.calibration.base import BaseCalibrator, Param
from ccalib.calibration.ccdisc import CCDisc
from ccalib.calibration.ccnn import CCNN
from ccalib.calibration.checks import ParamError, check_bool
from ccalib.calibration.io import dir_to_files, files_to_dir, saved_class

ParamKind = Literal["float", "int", "str", "bool"]


@dataclass(frozen=True)
class Method:
    """A calibration method: its class, the boolean switches that select a subclass, and the
    parameters that are top-level fields of the service's spec (see the module docstring)."""

    name: str
    cls: type[BaseCalibrator]
    spec_fields: tuple[str, ...]
    switches: Mapping[str, type[BaseCalibrator]] = field(default_factory=dict)


METHODS: dict[str, Method] = {
    "cc-disc": Method(
        "cc-disc",
        CCDisc,
        (
            "alpha",
            "bins",
            "quantiles",
            "min_calib",
            "max_calib",
            "discretiser",
            "score",
            "target",
            "quantile",
            "truncation_as_terminal",
            "adaptive",
        ),
        {"adaptive": AdaptiveCCDisc},
    ),
    "cc-nn": Method(
        "cc-nn",
        CCNN,
        (
            "alpha",
            "k",
            "max_distance_quantile",
            "score",
            "target",
            "quantile",
            "truncation_as_terminal",
            "action_as_feature",
            "sparse_actions",
        ),
    ),
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
CLASSES: dict[str, type[BaseCalibrator]] = {
    c.__name__: c for m in METHODS.values() for c in (m.cls, *m.switches.values())
}
"""Every calibrator class by class name (the ``class`` field of its saved files)."""


def method(name: str) -> Method:
    """The method called ``name``; ParamError("name") listing the known ones otherwise."""
    if not isinstance(name, str) or name not in METHODS:
        allowed = ", ".join(repr(n) for n in METHOD_NAMES)
        raise ParamError("name", f"unknown calibration method {name!r}; allowed: {allowed}")
    return METHODS[name]


def method_params(name: str) -> dict[str, Param]:
    """Ordered ``{parameter: Param(default, annotation)}`` of method ``name``: the base
    class's constructor parameters, then every switch (default False) followed by the
    parameters its subclass adds (cc-disc: ..., adaptive, eta)."""
    m = method(name)
    out = m.cls.init_params()
    for switch, sub in m.switches.items():
        out[switch] = Param(False, bool)
        out.update({p: v for p, v in sub.init_params().items() if p not in out})
    return out


def spec_fields(name: str) -> tuple[str, ...]:
    """The parameters of ``name`` that are top-level spec fields, in signature order."""
    fields = method(name).spec_fields
    return tuple(p for p in method_params(name) if p in fields)


def option_names(name: str) -> tuple[str, ...]:
    """The parameters of ``name`` given under the spec's ``options``, in signature order."""
    fields = method(name).spec_fields
    return tuple(p for p in method_params(name) if p not in fields)


def param_kind(annotation: Any) -> ParamKind | None:
    """ "float", "int", "str" or "bool" for a scalar annotation (a ``Literal`` of strings is
    "str"); None for anything else (tuples, unions)."""
    if annotation in (float, int, str, bool):
        return typing.cast(ParamKind, annotation.__name__)
    if typing.get_origin(annotation) is Literal:
        args = typing.get_args(annotation)
        if args and all(isinstance(a, str) for a in args):
            return "str"
    return None


def searchable_params(name: str) -> dict[str, ParamKind]:
    """``{parameter: kind}`` a sweep may search for method ``name``: its scalar spec fields
    (options are not searched: a trial's parameters stay top-level fields)."""
    params = method_params(name)
    kinds = {p: param_kind(params[p].annotation) for p in spec_fields(name)}
    return {p: k for p, k in kinds.items() if k is not None}


def _resolve(name: str, params: Mapping[str, Any]) -> tuple[type[BaseCalibrator], dict[str, Any]]:
    m = method(name)
    known = method_params(name)
    unknown = [p for p in params if p not in known]
    if unknown:
        allowed = ", ".join(known)
        raise ParamError(
            unknown[0], f"unknown parameter {unknown[0]!r} of {name}; allowed: {allowed}"
        )
    cls = m.cls
    kwargs = dict(params)
    for switch, sub in m.switches.items():
        if check_bool(switch, kwargs.pop(switch, False)):
            cls = sub
    own = cls.init_params()
    for p in kwargs:
        if p not in own:  # a parameter of a switch left off
            switch = next(s for s, sub in m.switches.items() if p in sub.init_params())
            raise ParamError(p, f"{p} applies only with {switch}: true (got {p}={kwargs[p]!r})")
    if isinstance(kwargs.get("quantiles"), list):
        kwargs["quantiles"] = tuple(kwargs["quantiles"])
    return cls, kwargs


def make_calibrator(name: str, params: Mapping[str, Any]) -> BaseCalibrator:
    """An unfitted calibrator of method ``name`` with ``params`` (JSON-like: lists for
    tuples); missing parameters take the constructor defaults. ParamError on an unknown
    method or parameter, or a value the constructor rejects."""
    cls, kwargs = _resolve(name, params)
    return cls(**kwargs)


def calibrator_errors(name: str, params: Mapping[str, Any]) -> list[ParamError]:
    """Every :class:`ParamError` of ``make_calibrator(name, params)``, not only the first:
    after each error the parameters at fault are reset to their defaults and construction is
    retried (so two independent bad values give two errors). Empty when the params are valid."""
    method(name)
    current = dict(params)
    errors: list[ParamError] = []
    seen: set[tuple[str, ...]] = set()
    while True:
        try:
            make_calibrator(name, current)
            return errors
        except ParamError as err:
            if err.params in seen:
                return errors
            seen.add(err.params)
            errors.append(err)
            if not any(p in current for p in err.params):
                return errors  # the defaults themselves conflict: nothing left to reset
            for p in err.params:
                current.pop(p, None)


def method_of(calibrator: BaseCalibrator) -> tuple[str, dict[str, Any]]:
    """``(name, params)`` with ``make_calibrator(name, params)`` an unfitted copy."""
    for m in METHODS.values():
        if type(calibrator) is m.cls:
            return m.name, calibrator.get_params()
        for switch, sub in m.switches.items():
            if type(calibrator) is sub:
                return m.name, {**calibrator.get_params(), switch: True}
    raise ValueError(f"{type(calibrator).__name__} is not a registered calibrator class")


def calibrator_to_files(calibrator: BaseCalibrator) -> dict[str, bytes]:
    """A fitted calibrator's saved files (npz + json, no pickle) as ``{file name: bytes}``."""
    return dir_to_files(calibrator.save)


def calibrator_from_files(files: Mapping[str, bytes]) -> BaseCalibrator:
    """The calibrator saved as ``{file name: bytes}`` (:func:`calibrator_to_files`); its class
    is the one its ``calibrator.json`` names. ValueError on an unknown class or bad files."""
    cls_name = saved_class(files)
    if cls_name not in CLASSES:
        raise ValueError(
            f"calibrator files hold an unknown class {cls_name!r}; known: {', '.join(CLASSES)}"
        )
    return files_to_dir(files, CLASSES[cls_name].load)
