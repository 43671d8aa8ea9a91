"""Experiment specs: valid specs parse; invalid ones name the field, exit 2 and write nothing."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from tiny_spec import TINY_SPEC

from service.spec import SpecError, load_spec, parse_spec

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
        (_with("calibration.methods.1.k", 5000), "calibration", "larger than the calibration set"),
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


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        cwd=cwd, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        (_with("colour", "red"), "colour"),
        (_with("env", "Pong-v5"), "env"),
        (_with("calibration.methods.0.alpha", 1.5), "calibration.methods.0.alpha"),
    ],
)
def test_cli_rejects_bad_spec_with_exit_2_and_writes_nothing(
    tmp_path: Path, spec: dict[str, Any], field: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec))
    workspace = tmp_path / "ws"
    proc = _cli("run", str(path), "--workspace", str(workspace), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert field in proc.stderr
    assert not workspace.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_cli_rejects_unreadable_and_non_mapping_specs(tmp_path: Path) -> None:
    proc = _cli("run", str(tmp_path / "missing.yaml"), "-w", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2 and "cannot read" in proc.stderr
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    proc = _cli("run", str(bad), "-w", str(tmp_path / "ws"), cwd=tmp_path)
    assert proc.returncode == 2 and "mapping" in proc.stderr
    assert not (tmp_path / "ws").exists()


def test_physics_mode_changes_calibration_and_evaluation_but_not_the_agents() -> None:
    from service.planner import plan

    consistent = {j.key: j for j in plan(parse_spec(TINY_SPEC))}
    reference = {j.key: j for j in plan(parse_spec({**TINY_SPEC, "physics": "reference"}))}
    train = {k for k, j in consistent.items() if j.kind == "train"}
    assert train == {k for k, j in reference.items() if j.kind == "train"}
    assert not (set(consistent) - train) & set(reference)  # everything else is new
