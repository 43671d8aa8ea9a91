"""Experiment specs: valid specs parse; invalid ones name the field, exit 2 and write nothing."""

from __future__ import annotations

import copy
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from tiny_spec import SMALL_SPEC, TINY_SPEC

from service.spec.experiment import ExperimentSpec, SpecError, load_spec, parse_spec
from service.spec.methods import METHOD_SPECS, CCDiscSpec, CCNNSpec, validate_method

ROOT = Path(__file__).resolve().parents[2]


def _with(path: str, value: Any) -> dict[str, Any]:
    spec = copy.deepcopy(TINY_SPEC)
    *parents, last = path.split(".")
    node: Any = spec
    for p in parents:
        node = node[int(p)] if p.isdigit() else node[p]
    if value is _DELETE:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return spec


_DELETE = object()


def test_quickstart_and_thesis_defaults_parse() -> None:
    spec = load_spec(ROOT / "experiments" / "quickstart.yaml")
    assert spec.env == "CartPole-v1"
    assert spec.shift_param() == "length"
    assert spec.shift_values() == [0.5, 1.0, 1.5, 2.0, 2.5]
    full = parse_spec({**TINY_SPEC, "evaluation": {"shift": {"values": "thesis"}}})
    assert len(full.shift_values()) == 15
    assert full.threshold() == 0 and full.r_min() == 0
    # defaults from Table B.3 when the spec gives none
    mc = parse_spec({"name": "m", "env": "MountainCar-v0",
                     "calibration": {"methods": [{"name": "cc-disc"}]}})  # fmt: skip
    assert mc.threshold() == -110 and mc.r_min() == -200
    assert mc.shift_param() == "gravity" and len(mc.shift_values()) == 17


def test_spec_hash_is_canonical() -> None:
    a = parse_spec(TINY_SPEC)
    b = parse_spec(yaml.safe_load(yaml.safe_dump(TINY_SPEC, sort_keys=True)))
    assert a.spec_hash() == b.spec_hash()
    assert a.spec_hash() != parse_spec(_with("evaluation.episodes", 6)).spec_hash()


@pytest.mark.parametrize(
    ("spec", "field", "words"),
    [
        (_with("colour", "red"), "colour", "unknown key"),
        (_with("agents.learning_rate", 0.1), "agents.learning_rate", "unknown key"),
        (_with("env", "Pong-v5"), "env", "unknown env"),
        (_with("calibration.methods.0.alpha", 1.5), "calibration.methods.0.alpha", "less than 1"),
        (
            _with("calibration.methods.1.alpha", 0.0),
            "calibration.methods.1.alpha",
            "greater than 0",
        ),
        (_with("calibration.methods.0.name", "cc-foo"), "calibration.methods.0", "method name"),
        (_with("calibration.methods.0.bins", 2000), "calibration.methods.0.bins", "1000"),
        (
            _with("calibration.methods.0.quantiles", [0.9, 0.1]),
            "calibration.methods.0.quantiles",
            "0 <= lo < hi <= 1",
        ),
        (
            _with("calibration.methods.0.min_calib", 900),
            "calibration.methods.0",
            "min_calib (900) must not exceed max_calib (100)",
        ),
        (
            _with("calibration.methods.1.max_distance_quantile", 1.5),
            "calibration.methods.1.max_distance_quantile",
            "less than or equal to 1",
        ),
        (
            _with("calibration.methods.1.sparse_actions", "skip"),
            "calibration.methods.1.sparse_actions",
            "'fallback'",
        ),
        (_with("calibration.methods.1.k", 5000), "calibration", "larger than the calibration set"),
        (
            _with("calibration.methods.0.options", {"fallback_unmet": "abstain"}),
            "calibration.methods.0",
            "fallback_unmet='abstain' applies only with fallback='auto', got fallback='max'",
        ),
        (
            _with("calibration.methods.1.options", {"fallback": "auto", "fallback_unmet": "no"}),
            "calibration.methods.1.options.fallback_unmet",
            "one of ('best', 'abstain'), got 'no'",
        ),
        (_with("evaluation.shift.values", []), "evaluation.shift.values", "empty"),
        (_with("evaluation.shift.values", [0.5, -0.3]), "evaluation.shift.values", "-0.3"),
        (_with("evaluation.shift.param", "colour"), "evaluation.shift.param", "unknown parameter"),
        (_with("agents.overrides", {"lerning_rate": 1e-3}), "agents.overrides", "lerning_rate"),
        (_with("agents.algos", ["ppo"]), "agents.algos.0", "dqn"),
        (_with("agents.seeds", 0), "agents.seeds", ">= 1"),
        (_with("physics", "magic"), "physics", "consistent"),
        (_with("name", _DELETE), "name", "missing"),
    ],
)
def test_invalid_specs_name_the_field(spec: dict[str, Any], field: str, words: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(spec)
    paths = [p for p, _ in info.value.errors]
    assert field in paths, info.value
    message = dict(info.value.errors)[field]
    assert words in message, message


def _cli(*args: str, cwd: Path, timeout: int = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        cwd=cwd, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def _two_errors() -> dict[str, Any]:
    """A spec with a structural error (a method's alpha) and a semantic one (the shift param)."""
    spec = _with("calibration.methods.0.alpha", 1.5)
    spec["evaluation"]["shift"]["param"] = "lenght"
    return spec


@pytest.mark.parametrize(
    ("spec", "fields"),
    [
        (_with("colour", "red"), ["colour"]),
        (_with("env", "Pong-v5"), ["env"]),
        (_with("calibration.methods.0.alpha", 1.5), ["calibration.methods.0.alpha"]),
        (_two_errors(), ["calibration.methods.0.alpha", "evaluation.shift.param"]),
    ],
)
def test_cli_rejects_bad_spec_with_exit_2_and_writes_nothing(
    tmp_path: Path, spec: dict[str, Any], fields: list[str]
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec))
    workspace = tmp_path / "ws"
    proc = _cli("run", str(path), "--workspace", str(workspace), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    for field in fields:
        assert f"  {field}: " in proc.stderr, proc.stderr
    assert not workspace.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_cli_run_checks_every_spec_before_running_any(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(yaml.safe_dump(TINY_SPEC))
    bad.write_text(yaml.safe_dump(_with("calibration.methods.0.alpha", 1.5)))
    proc = _cli("run", str(good), str(bad), "--workspace", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "  calibration.methods.0.alpha: " in proc.stderr
    assert not (tmp_path / "ws").exists()  # the good spec first did not run either
    proc = _cli("run", str(good), str(good), "--workspace", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2 and "two specs are named 'tiny'" in proc.stderr
    assert not (tmp_path / "ws").exists()


def test_cli_run_runs_several_specs_in_one_driver(tmp_path: Path) -> None:
    first, second = tmp_path / "first.yaml", tmp_path / "second.yaml"
    # one seed, one method: the command is under test
    first.write_text(yaml.safe_dump({**SMALL_SPEC, "name": "first"}))
    second.write_text(yaml.safe_dump({**SMALL_SPEC, "name": "second"}))
    ws = tmp_path / "ws"
    proc = _cli(
        "run", str(first), str(second), "-w", str(ws), "--no-progress", cwd=tmp_path, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("Ray: started a private local Ray") == 1
    ran = re.findall(r"^ran (\d+) jobs", proc.stdout, re.M)
    assert len(ran) == 2 and int(ran[0]) > 0
    assert "(all reused)" in proc.stdout  # the second spec's jobs are the first's
    assert (ws / "reports" / "first" / "report.md").is_file()
    assert (ws / "reports" / "second" / "report.md").is_file()


def test_cli_rejects_unreadable_and_non_mapping_specs(tmp_path: Path) -> None:
    proc = _cli("run", str(tmp_path / "missing.yaml"), "-w", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2 and "cannot read" in proc.stderr
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    proc = _cli("run", str(bad), "-w", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2 and "mapping" in proc.stderr
    assert not (tmp_path / "ws").exists()


def test_physics_mode_changes_calibration_and_evaluation_but_not_the_agents() -> None:
    from service.planner.plan import plan

    consistent = {j.key: j for j in plan(parse_spec(TINY_SPEC))}
    reference = {j.key: j for j in plan(parse_spec({**TINY_SPEC, "physics": "reference"}))}
    train = {k for k, j in consistent.items() if j.kind == "train"}
    assert train == {k for k, j in reference.items() if j.kind == "train"}
    assert not (set(consistent) - train) & set(reference)  # everything else is new


# ---- the method models are derived from the library's registry ----


def test_method_spec_defaults_are_the_library_defaults() -> None:
    from ccalib.calibration.registry import (
        METHOD_NAMES,
        make_calibrator,
        method_params,
        option_names,
        spec_fields,
    )

    assert set(METHOD_SPECS) == set(METHOD_NAMES)
    for name, model in METHOD_SPECS.items():
        assert set(model.model_fields) == {"name", "label", "options", *spec_fields(name)}
        params = method_params(name)
        library = make_calibrator(name, {}).get_params()
        spec = model.model_validate({"name": name}).calibrator_params()
        for field in spec_fields(name):
            info = model.model_fields[field]
            assert info.default == params[field].default, (name, field)
            assert info.annotation == params[field].annotation, (name, field)
            if field in library:  # "adaptive" selects the class, it is no constructor argument
                assert spec[field] == library[field], (name, field)
        assert set(spec) == set(spec_fields(name))  # options enter a key only when given
        assert set(library) - set(spec) <= set(option_names(name))
    assert CCNNSpec.model_fields["sparse_actions"].default == "fallback"
    assert CCDiscSpec.model_config["extra"] == "forbid" and CCDiscSpec.model_config["frozen"]


def test_every_accepted_method_name_is_registered() -> None:
    import typing

    from ccalib.calibration.registry import METHOD_NAMES, make_calibrator
    from service.planner.plan import plan

    methods = ExperimentSpec.model_fields["calibration"].annotation.model_fields["methods"]
    (member,) = typing.get_args(methods.annotation)  # list[Annotated[A | B, discriminator]]
    models = typing.get_args(typing.get_args(member)[0])
    tags = {typing.get_args(m.model_fields["name"].annotation)[0] for m in models}
    assert tags == set(METHOD_SPECS) == set(METHOD_NAMES)
    for name in METHOD_NAMES:  # the planner plans it, the workers build it
        spec = parse_spec({**TINY_SPEC, "calibration": {"methods": [{"name": name}]}})
        jobs = [j for j in plan(spec) if j.kind == "calibrate"]
        assert jobs and all(j.payload["method"] == name for j in jobs)
        make_calibrator(name, jobs[0].payload["params"])
    sweeps = pytest.importorskip("service.sweeps.spec")
    assert set(sweeps.METHOD_SPECS) == set(METHOD_NAMES)
    sweep_method = sweeps.SweepSpec.model_fields["method"].annotation
    assert set(typing.get_args(sweep_method)) == set(METHOD_NAMES)


@pytest.mark.parametrize(
    ("options", "field", "words"),
    [
        ({"n_tilings": 0}, "options.n_tilings", ["n_tilings", "greater than or equal to 1", "0"]),
        ({"tile_aggregate": "min"}, "options.tile_aggregate", ["'max', 'mean'", "'min'"]),
        ({"n_tiles": 4}, "options.n_tiles", ["unknown option 'n_tiles'", "allowed: n_tilings"]),
        ({"alpha": 0.2}, "options.alpha", ["alpha is a field", "0.2"]),
        ({"eta": 0.1}, "options.eta", ["only with adaptive: true", "0.1"]),
    ],
)
def test_bad_options_name_field_value_and_allowed(
    options: dict[str, Any], field: str, words: list[str]
) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(_with("calibration.methods.0.options", options))
    errors = dict(info.value.errors)
    message = errors[f"calibration.methods.0.{field}"]
    for w in words:
        assert w in message, message


def test_every_method_error_is_reported() -> None:
    spec = _with("calibration.methods.0.alpha", 2.0)
    spec["calibration"]["methods"][0]["options"] = {"n_tilings": -1, "colour": "red"}
    spec["calibration"]["methods"][1]["k"] = 0
    spec["calibration"]["methods"][1]["options"] = {"index": "annoy"}
    with pytest.raises(SpecError) as info:
        parse_spec(spec)
    assert sorted(p for p, _ in info.value.errors) == [
        "calibration.methods.0.alpha",
        "calibration.methods.0.options.colour",
        "calibration.methods.0.options.n_tilings",
        "calibration.methods.1.k",
        "calibration.methods.1.options.index",
    ]


# ---- every error of a spec at once ----


def test_structural_and_semantic_errors_are_reported_together() -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(_two_errors())
    errors = dict(info.value.errors)
    assert list(errors) == ["calibration.methods.0.alpha", "evaluation.shift.param"]
    assert "1.5" in errors["calibration.methods.0.alpha"]
    assert "'lenght'" in errors["evaluation.shift.param"]
    assert "allowed: length, gravity" in errors["evaluation.shift.param"]
    text = str(info.value)
    assert "calibration.methods.0.alpha" in text and "evaluation.shift.param" in text


def test_each_semantic_check_runs_when_its_own_inputs_are_valid() -> None:
    spec = _two_errors()
    spec["colour"] = "red"
    spec["agents"]["seeds"] = 0  # agents invalid, but not the inputs of the overrides check
    spec["agents"]["overrides"] = {"lerning_rate": 1e-3}
    spec["calibration"]["methods"].append({"name": "cc-nn", "k": 5000})  # label + k
    with pytest.raises(SpecError) as info:
        parse_spec(spec)
    paths = [p for p, _ in info.value.errors]
    assert set(paths) == {
        "colour",
        "agents.seeds",
        "agents.overrides",
        "calibration",
        "calibration.methods.0.alpha",
        "evaluation.shift.param",
    }
    messages = [m for p, m in info.value.errors if p == "calibration"]
    assert len(messages) == 2 and "share the label 'cc-nn'" in messages[0]
    assert "k = 5000 is larger than the calibration set" in messages[1]
    assert len(paths) == len(set(info.value.errors))  # no error twice


@pytest.mark.parametrize(
    ("path", "value", "skipped"),
    [
        ("env", "Pong-v5", ["evaluation.shift.param", "agents.overrides"]),  # need the env
        ("transitions", 5, ["calibration"]),  # the k rule needs valid transitions
    ],
)
def test_a_check_with_an_invalid_input_is_skipped(
    path: str, value: Any, skipped: list[str]
) -> None:
    spec = _two_errors()
    spec["agents"]["overrides"] = {"lerning_rate": 1e-3}
    spec["calibration"]["methods"][1]["k"] = 5000
    (spec["calibration"] if path == "transitions" else spec)[path] = value
    with pytest.raises(SpecError) as info:
        parse_spec(spec)
    paths = [p for p, _ in info.value.errors]
    assert "calibration.methods.0.alpha" in paths
    assert any(p.endswith(path) for p in paths) and not set(skipped) & set(paths), paths


def test_sweep_structural_and_trial_errors_are_reported_together() -> None:
    from service.sweeps.spec import parse_sweep

    sweep = {
        "name": "bad name",
        "experiment": "tiny",
        "method": "cc-disc",
        "base": {"bins": 6},
        "search": {"alpha": {"grid": [0.1, 1.5]}},
    }
    with pytest.raises(SpecError) as info:
        parse_sweep(sweep)
    paths = [p for p, _ in info.value.errors]
    assert paths == ["name", "search.alpha"], info.value
    assert 'in trial {"alpha": 1.5}' in dict(info.value.errors)["search.alpha"]
    bad_search = {**sweep, "search": {"alpha": {"grid": []}}}  # no trials to check
    with pytest.raises(SpecError) as info:
        parse_sweep(bad_search)
    assert [p for p, _ in info.value.errors] == ["name", "search.alpha.grid"]


def test_adaptive_options_and_tile_coding() -> None:
    ok = parse_spec(_with("calibration.methods.0.options", {"n_tilings": 3}))
    assert ok.calibration.methods[0].calibrator_params()["n_tilings"] == 3
    adaptive = {"name": "cc-disc", "adaptive": True, "options": {"eta": 0.05}}
    assert validate_method(adaptive)[1] == []
    model, errors = validate_method({**adaptive, "discretiser": "tile"})
    assert model is None and [p for p, _ in errors] == ["discretiser"]
    assert "'grid' or 'tree'" in errors[0][1]


def test_validate_method_paths_are_relative() -> None:
    model, errors = validate_method({"name": "cc-nn", "k": 10, "options": {"index": "brute"}})
    assert errors == [] and model is not None and model.calibrator_params()["index"] == "brute"
    assert validate_method({"name": "cc-foo"}) == (
        None,
        [("name", "unknown method name 'cc-foo'; allowed: 'cc-disc', 'cc-nn'")],
    )
    _, errors = validate_method({"name": "cc-disc", "min_calib": 600, "bins": "x"})
    assert [p for p, _ in errors] == ["bins"]  # a type error first: the library runs after
    _, errors = validate_method({"name": "cc-disc", "min_calib": 600, "alpha": 0})
    assert [p for p, _ in errors] == ["alpha", ""]
    assert "must not exceed max_calib (500)" in errors[1][1]


def test_canonical_json_is_still_importable_from_the_spec() -> None:
    from service.keys import canonical_json
    from service.keys import canonical_json as keys_json

    assert canonical_json is keys_json


def test_return_range_defaults_to_the_env_and_is_checked() -> None:
    from service.spec.experiment import ExperimentSpec

    base = {"name": "x", "env": "MountainCar-v0", "calibration": {"methods": [{"name": "cc-disc"}]}}
    spec = ExperimentSpec.model_validate(base)
    assert spec.return_range() == (-200.0, 0.0)
    given = ExperimentSpec.model_validate({**base, "evaluation": {"return_range": [-200, -80]}})
    assert given.return_range() == (-200.0, -80.0) and given.spec_hash() != spec.spec_hash()
    for bad in ([0, 0], [1, 0], [0, float("inf")]):
        with pytest.raises(ValueError, match="return_range"):
            ExperimentSpec.model_validate({**base, "evaluation": {"return_range": bad}})
