"""Generate the reference parts of ``docs/spec.md`` and ``docs/store.md`` from the code.

    python -m tools.docs_gen            rewrite the generated parts of both pages
    python -m tools.docs_gen --check    exit 1 (and name the page) if one is out of date

The experiment and sweep spec references are read from the pydantic models
(:class:`service.spec.ExperimentSpec` and everything nested in it, the sweep spec), the store
schema from the SQLAlchemy metadata (:data:`service.store.tables.Base` with the sweep tables
registered) and the Alembic migrations. Only the text between a page's
``<!-- BEGIN GENERATED: name ... -->`` and ``<!-- END GENERATED: name -->`` markers is
replaced; everything around the markers is hand-written and kept as it is.
"""

from __future__ import annotations

import argparse
import inspect
import json
import re
import sys
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel

from service.store.tables import Base
from service.sweeps.spec import SweepSpec

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
BEGIN = "<!-- BEGIN GENERATED: {name} (python -m tools.docs_gen; do not edit by hand) -->"
END = "<!-- END GENERATED: {name} -->"


# ---- Markdown helpers


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip().lower())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _code(value: Any) -> str:
    """A value as the YAML a user would write, in backticks."""
    if isinstance(value, str):
        return f"`{value}`"
    if isinstance(value, tuple):
        value = list(value)
    return f"`{json.dumps(value)}`"


def _doc_summary(cls: type) -> str:
    """The first paragraph of ``cls``'s own docstring on one line, reST made Markdown."""
    doc = cls.__dict__.get("__doc__") or ""
    text = " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())
    text = re.sub(r":\w+:`~?([^`]*)`", r"`\1`", text)
    return text.replace("``", "`")


# ---- pydantic models -> field tables

_UNIONS = (Union, types.UnionType)


def _strip(ann: Any) -> tuple[Any, list[Any]]:
    """``Annotated[X, meta...]`` -> (X, [meta...]); anything else -> (ann, [])."""
    if get_origin(ann) is Annotated:
        base, *meta = get_args(ann)
        return base, list(meta)
    return ann, []


def _discriminator(meta: list[Any]) -> str | None:
    for m in meta:
        if getattr(m, "discriminator", None):
            return str(m.discriminator)
    return None


def _is_model(ann: Any) -> bool:
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def _type_str(ann: Any, anchors: dict[type, str], top: bool = True) -> str:
    """A readable type: ``int``, ``list[str]``, ``float | None``, a linked model name."""
    ann, _ = _strip(ann)
    origin, args = get_origin(ann), get_args(ann)
    if ann is type(None):
        return "None"
    if ann is Any:
        return "any"
    if origin is Literal:
        if top and all(isinstance(a, str) for a in args):
            return "str"
        return " | ".join(json.dumps(a) for a in args)
    if origin in _UNIONS:
        return " | ".join(_type_str(a, anchors, top=False) for a in args)
    if origin in (list, tuple, dict):
        inner = ", ".join("..." if a is Ellipsis else _type_str(a, anchors, True) for a in args)
        return f"{origin.__name__}[{inner}]"
    if _is_model(ann):
        return f"[{ann.__name__}](#{anchors[ann]})" if ann in anchors else ann.__name__
    return getattr(ann, "__name__", str(ann))


def _literals(ann: Any) -> list[Any]:
    """Every Literal value anywhere in ``ann`` (in order, without repeats)."""
    ann, _ = _strip(ann)
    if get_origin(ann) is Literal:
        return list(get_args(ann))
    out: list[Any] = []
    for a in get_args(ann):
        out += [v for v in _literals(a) if v not in out]
    return out


def _nested(ann: Any, path: str) -> Iterator[tuple[str, type[BaseModel], str | None]]:
    """(path, model, variant) of every model inside ``ann``; ``[]`` marks a list item,
    ``.<key>`` a mapping value; ``variant`` is a discriminated union member's tag."""
    ann, meta = _strip(ann)
    origin, args = get_origin(ann), get_args(ann)
    if _is_model(ann):
        yield path, ann, None
    elif origin in _UNIONS:
        key = _discriminator(meta)
        for a in args:
            for p, model, variant in _nested(a, path):
                if key and model is a and variant is None:
                    tag = _literals(model.model_fields[key].annotation)
                    variant = f"{key}: {tag[0]}" if tag else None
                yield p, model, variant
    elif origin in (list, tuple):
        for a in args:
            if a is not Ellipsis:
                yield from _nested(a, f"{path}[]")
    elif origin is dict:
        yield from _nested(args[1], f"{path}.<key>")


def _num(v: float) -> str:
    """A bound as written in code: 10000000, not 1e+07."""
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def _constraints(field: Any) -> str:
    base, _ = _strip(field.annotation)
    sized = "length" if base is str else "items"
    out = []
    for m in field.metadata:
        name = type(m).__name__
        if name in ("Gt", "Ge", "Lt", "Le"):
            op = {"Gt": ">", "Ge": ">=", "Lt": "<", "Le": "<="}[name]
            out.append(f"{op} {_num(getattr(m, name.lower()))}")
        elif name == "MinLen":
            out.append(f"{sized} >= {m.min_length}")
        elif name == "MaxLen":
            out.append(f"{sized} <= {m.max_length}")
        elif getattr(m, "pattern", None):
            out.append(f"matches `{m.pattern}`")
    return ", ".join(out)


def _default(field: Any) -> str:
    if field.default_factory is not None:
        value = field.default_factory()
        return "its fields' defaults" if isinstance(value, BaseModel) else _code(value)
    if field.is_required():
        return "**required**"
    return _code(field.default)


def model_sections(root: type[BaseModel], title: str, prefix: str = "", level: int = 3) -> str:
    """One heading and field table per model reachable from ``root``, in order of first use;
    ``prefix`` starts every heading (so two references on one page get distinct anchors)."""
    sections: list[tuple[str, str, type[BaseModel]]] = []  # (heading, path, model)
    seen: set[tuple[str, type]] = set()

    def visit(model: type[BaseModel], path: str, variant: str | None) -> None:
        if (path, model) in seen:
            return
        seen.add((path, model))
        where = f"`{path}`" if path else title
        heading = f"{where} ({variant})" if variant else where
        sections.append((f"{prefix}{heading}: {model.__name__}", path, model))
        for name, field in model.model_fields.items():
            for p, nested, var in _nested(field.annotation, f"{path}.{name}".lstrip(".")):
                visit(nested, p, var)

    visit(root, "", None)
    anchors = {model: slug(heading) for heading, _, model in sections}
    from service.spec.experiment import (
        ENV_IDS,  # `env` is a str checked by a validator, not a Literal
    )

    extra = {("ExperimentSpec", "env"): ", ".join(f"`{e}`" for e in ENV_IDS)}
    out = []
    for heading, path, model in sections:
        rows = []
        for name, f in model.model_fields.items():
            allowed = extra.get(
                (model.__name__, name), ", ".join(map(_code, _literals(f.annotation)))
            )
            field_path = f"`{path}.{name}`".replace("`.", "`")
            type_text = _type_str(f.annotation, anchors)
            rows.append([field_path, type_text, _default(f), _constraints(f), allowed])
        summary = _doc_summary(model)
        body = [f"{'#' * level} {heading}", ""] + ([summary, ""] if summary else [])
        header = ["field", "type", "default", "constraints", "allowed values"]
        out.append("\n".join(body + [_table(header, rows)]))
    return "\n\n".join(out)


# ---- the spec page


def _grid_text(grid: Any) -> str:
    import numpy as np

    steps = np.diff(grid)
    step = f", step {steps[0]:g}" if len(steps) and np.allclose(steps, steps[0]) else ""
    return f"{len(grid)} values, {grid[0]:g} … {grid[-1]:g}{step}"


def env_tables() -> str:
    """Per env: the defaults the spec resolves, and every shiftable parameter."""
    from ccalib.agents import R_MIN, RETURN_RANGE, REWARD_THRESHOLDS
    from ccalib.envs import PARAMETERS, SHIFTS, thesis_grid
    from ccalib.envs.specs import TIME_LIMITS
    from service.spec.experiment import ENV_IDS

    defaults = [
        [f"`{env}`", f"`{SHIFTS[env].param}`", f"{SHIFTS[env].nominal:g}",
         _grid_text(thesis_grid(env)), f"{REWARD_THRESHOLDS[env]:g}", f"{R_MIN[env]:g}",
         "[{:g}, {:g}]".format(*RETURN_RANGE[env]), TIME_LIMITS[env]]
        for env in ENV_IDS
    ]  # fmt: skip
    params = [
        [f"`{env}`", f"`{p.param}`", f"{p.nominal:g}", p.range_text(), p.description]
        for env in ENV_IDS
        for p in PARAMETERS[env].values()
    ]
    head = ["env", "`shift.param` default", "nominal", "`values: thesis`"]
    return "\n\n".join(
        [
            "### Env-dependent defaults",
            "`agents.threshold` and `evaluation.r_min` default to thesis Table B.3; "
            "`evaluation.shift.param` to the parameter the thesis shifts; "
            "`evaluation.return_range` to the env's return range from its definition "
            "([semantics.md](semantics.md#return-range)).",
            _table(head + ["threshold", "r_min", "return range", "time limit"], defaults),
            "### Shiftable parameters",
            "`evaluation.shift.param` may name any of these; every value of the grid must lie "
            "in the valid range.",
            _table(["env", "param", "nominal", "valid range", "meaning"], params),
        ]
    )


def option_tables() -> str:
    """The keys a method's ``options`` accepts (the registry's options of each method)."""
    from ccalib.calibration import registry

    rows = []
    for name in registry.METHOD_NAMES:
        method = registry.METHODS[name]
        params = registry.method_params(name)
        base = method.cls.init_params()
        for p in registry.option_names(name):
            subs = [s for s, sub in method.switches.items() if p in sub.init_params()]
            note = f"only with `{subs[0]}: true`" if subs and p not in base else ""
            ann = params[p].annotation
            allowed = ", ".join(map(_code, _literals(ann)))
            rows.append([f"`{name}`", f"`{p}`", _type_str(ann, {}), _code(params[p].default),
                         allowed, note])  # fmt: skip
    return "\n\n".join(
        [
            "### Method `options`",
            "Keys of a method's `options` mapping: the calibrator's constructor parameters "
            "that are not top-level fields of the method spec. An option enters a job's "
            "content key only when it is given.",
            _table(["method", "option", "type", "default", "allowed values", "note"], rows),
        ]
    )


def spec_reference() -> str:
    from service.spec.experiment import ExperimentSpec

    parts = [model_sections(ExperimentSpec, "Experiment spec, top level"), option_tables()]
    return "\n\n".join(parts + [env_tables()])


def sweep_reference() -> str:
    from ccalib.calibration import registry

    searchable: dict[str, tuple[str, list[str]]] = {}
    for method in registry.METHOD_NAMES:
        for param, kind in registry.searchable_params(method).items():
            searchable.setdefault(param, (kind, []))[1].append(method)
    rows = [
        [f"`{name}`", kind, ", ".join(f"`{m}`" for m in methods)]
        for name, (kind, methods) in searchable.items()
    ]
    return "\n\n".join(
        [
            model_sections(SweepSpec, "top level", prefix="Sweep "),
            "### Searchable parameters",
            "Keys allowed under `search`: the scalar top-level fields of each method "
            "(options are not searched). `int` values drawn from `uniform` / `loguniform` are "
            "rounded to the nearest integer; `str` and `bool` parameters take `grid` or "
            "`choice` only.",
            _table(["parameter", "kind", "methods"], rows),
        ]
    )


# ---- the store page


def _default_text(col: Any) -> str:
    if col.default is None:
        return ""
    arg = col.default.arg
    return "(computed)" if callable(arg) else _code(arg)


def table_section(table: Any, classes: dict[str, type]) -> str:
    from sqlalchemy import UniqueConstraint

    def names(cols: Any) -> list[str]:
        return [c.name for c in cols]

    uniques = [c for c in table.constraints if isinstance(c, UniqueConstraint)]
    single = {names(c.columns)[0] for c in uniques if len(c.columns) == 1}
    rows = []
    for col in table.columns:
        keys = ["PK"] if col.primary_key else []
        keys += [f"FK → `{fk.target_fullname}`" for fk in sorted(col.foreign_keys, key=str)]
        keys += ["unique"] if col.unique or col.name in single else []
        keys += ["indexed"] if col.index else []
        null = "yes" if col.nullable else "no"
        rows.append([f"`{col.name}`", str(col.type), null, ", ".join(keys), _default_text(col)])
    out = [f"### `{table.name}`", ""]
    summary = _doc_summary(classes[table.name]) if table.name in classes else ""
    if summary:
        out += [summary, ""]
    out.append(_table(["column", "type", "nullable", "keys", "default"], rows))

    def cols(c: Any) -> str:
        return ", ".join(f"`{n}`" for n in names(c.columns))

    facts = [f"- primary key: ({cols(table.primary_key)})"]
    facts += [f"- unique: ({cols(c)})" for c in sorted(uniques, key=cols) if len(c.columns) > 1]
    for ix in sorted(table.indexes, key=lambda i: str(i.name)):
        facts.append(f"- index `{ix.name}` on ({cols(ix)}){' (unique)' if ix.unique else ''}")
    return "\n".join(out + [""] + facts)


def migrations_table() -> str:
    from alembic.script import ScriptDirectory

    script = ScriptDirectory(str(ROOT / "migrations"))
    revs = list(reversed(list(script.walk_revisions())))
    rows = [[f"`{r.revision}`", f"`{r.down_revision}`" if r.down_revision else "—",
             " ".join(str(r.doc).split())] for r in revs]  # fmt: skip
    return _table(["revision", "after", "what it does"], rows)


def store_schema() -> str:

    metadata = Base.metadata
    classes = {m.class_.__tablename__: m.class_ for m in Base.registry.mappers}
    tables = list(metadata.tables.values())
    rows = []
    for t in tables:
        cls = classes.get(t.name)
        model = (cls.__name__, _doc_summary(cls)) if cls else ("", "")
        rows.append([f"[`{t.name}`](#{slug(f'`{t.name}`')})", *model])
    index = _table(["table", "model", "what a row is"], rows)
    return "\n\n".join(
        ["### Tables", index]
        + [table_section(t, classes) for t in tables]
        + ["### Alembic revisions", migrations_table()]
    )


def reference_choices() -> str:
    """The table of every choice ``protocol: reference`` makes (service.spec.protocol)."""
    from service.spec.protocol import REFERENCE_CHOICES

    envs = ("CartPole-v1", "MountainCar-v0", "Acrobot-v1", "LunarLander-v3")
    rows = []
    for i, c in enumerate(REFERENCE_CHOICES):
        if callable(c.value):
            values = {e: c.value(e) for e in envs}
            ref = "; ".join(
                f"{e.split('-')[0]} {_code(v)}" for e, v in values.items() if v is not None
            )
        else:
            ref = _code(c.value)
        where = c.path.replace("method:", "") if c.is_method else c.path
        rows.append([i + 1, c.name, f"`{where}`", ref, _code(c.default), c.what, f"`{c.cite}`"])
    header = [
        "#",
        "choice",
        "spec setting",
        "reference value",
        "ccalib default",
        "what",
        "thesis code",
    ]
    return _table(header, rows)


# ---- pages

PAGES: dict[str, dict[str, Callable[[], str]]] = {
    "spec.md": {"experiment-spec": spec_reference, "sweep-spec": sweep_reference},
    "store.md": {"store-schema": store_schema},
    "reference-protocol.md": {"reference-choices": reference_choices},
}


def render(text: str, blocks: dict[str, Callable[[], str]], page: str = "page") -> str:
    """``text`` with the content between each block's markers regenerated."""
    for name, make in blocks.items():
        begin, end = BEGIN.format(name=name), END.format(name=name)
        if text.count(begin) != 1 or text.count(end) != 1:
            raise ValueError(f"{page}: needs exactly one {begin!r} and one {end!r}")
        head, rest = text.split(begin)
        _, tail = rest.split(end)
        text = f"{head}{begin}\n\n{make().strip()}\n\n{end}{tail}"
    return text


def expected_pages(docs: Path | None = None) -> dict[Path, tuple[str, str]]:
    """Each generated page under ``docs`` (default :data:`DOCS`) -> (its text on disk, its
    text as the generator writes it)."""
    out = {}
    for page, blocks in PAGES.items():
        path = (DOCS if docs is None else docs) / page
        current = path.read_text()
        out[path] = (current, render(current, blocks, page))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.docs_gen", description=__doc__)
    parser.add_argument("--check", action="store_true", help="exit 1 if a page is out of date")
    args = parser.parse_args(argv)
    stale = []
    for path, (current, wanted) in expected_pages().items():
        if current == wanted:
            continue
        stale.append(path)
        if not args.check:
            path.write_text(wanted)
    rel = ", ".join(
        p.relative_to(ROOT).as_posix() if p.is_relative_to(ROOT) else str(p) for p in stale
    )
    if not rel:
        print("docs up to date")
    elif args.check:
        print(f"out of date: {rel} (run python -m tools.docs_gen)")
    else:
        print(f"rewrote {rel}")
    return 1 if rel and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
