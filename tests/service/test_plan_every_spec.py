"""``ccalib plan`` prices every experiment ``ccalib run`` accepts: each shipped spec (a sweep
spec is refused by both, exit 2), the shapes the tests build (TINY_SPEC, SMALL_SPEC), a
model-provided agent (``agents.models``: its "train" job screens the model, priced per
screening episode, not per training step) and a gymnasium env of the tests' own
(tests/byo_env.py) with ``env_kwargs`` and an attribute or a keyword shift."""

from __future__ import annotations

import functools
import io
import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from tiny_spec import SMALL_SPEC, TINY_SPEC
from typer.testing import CliRunner

from service.cli.app import app
from service.cli.plan import plan_estimates
from service.planner.costs import (
    BENCHMARK_RATES,
    SCREEN,
    Group,
    JobEstimate,
    Rates,
    estimate,
    wall_time,
)
from service.planner.plan import plan
from service.spec.experiment import ExperimentSpec, SpecError, load_spec, parse_spec
from service.store.database import sqlite_url
from service.sweeps.spec import load_sweep

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"
SHIPPED = sorted(EXPERIMENTS.rglob("*.yaml"))
BYO_ENV = "ByoDrift-v0"  # registered by tests/byo_env.py


def _train_model(path: Path, env_id: str) -> Path:
    """A tiny SB3 DQN on ``env_id`` (500 steps), saved at ``path``, as a user would save it."""
    import byo_env  # noqa: F401 — registers ByoDrift-v0
    import gymnasium as gym
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", gym.make(env_id), seed=0, learning_starts=100, verbose=0,
                device="cpu", policy_kwargs={"net_arch": [16]})  # fmt: skip
    model.learn(500)
    buf = io.BytesIO()
    model.save(buf)
    path.write_bytes(buf.getvalue())
    return path


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Env id -> a model file trained on it: CartPole-v1 and ByoDrift-v0."""
    folder = tmp_path_factory.mktemp("models")
    return {env: _train_model(folder / f"{env}.zip", env) for env in ("CartPole-v1", BYO_ENV)}


def own_agent_spec(model: Path) -> dict[str, Any]:
    """docs/own-agent.md's my-dqn.yaml: one SB3 zip on CartPole, no training."""
    return {
        "name": "my-dqn",
        "env": "CartPole-v1",
        "agents": {"models": [{"path": str(model)}], "threshold": 0, "nominal_episodes": 10},
        "calibration": {"transitions": 2000, "methods": [{"name": "cc-disc"}]},
        "evaluation": {"episodes": 20, "r_min": 0,
                       "shift": {"param": "length", "values": [0.5, 1.0, 2.0]}},
        "report": {"reps": 1000},
    }  # fmt: skip


def byo_spec(model: Path, name: str, shift: dict[str, Any]) -> dict[str, Any]:
    """tests/service/test_byo_experiment.py's shape: a model on ByoDrift-v0, its module
    imported first, its constructor keyword given."""
    return {
        "name": name,
        "env": BYO_ENV,
        "env_module": "byo_env",
        "env_kwargs": {"force": 0.06},
        "agents": {"models": [{"path": str(model)}], "threshold": 0, "nominal_episodes": 3},
        "calibration": {
            "transitions": 300,
            "methods": [
                {"name": "cc-disc", "alpha": 0.1, "bins": 3, "min_calib": 10},
                {"name": "cc-nn", "alpha": 0.1, "k": 5},
            ],
        },
        "evaluation": {"episodes": 3, "r_min": 0.0, "shift": shift},
        "report": {"reps": 200},
    }


BYO_SHIFTS = {
    "byo-attribute": {"param": "drift", "values": [0.0, 0.01, 0.02]},
    "byo-kwarg": {"kwarg": "force", "values": [0.03, 0.08]},
}


@functools.cache
def shipped_experiments() -> frozenset[str]:
    """The names of the shipped experiment specs (the sweeps' experiments)."""
    return frozenset(load_spec(p).name for p in SHIPPED if "sweeps" not in p.parts)


def _no_store(tmp_path: Path) -> str:
    """A results database that does not exist: the plan prices everything from benchmarks."""
    return sqlite_url(tmp_path / "ws" / "results.db")


def _write(tmp_path: Path, spec: dict[str, Any]) -> Path:
    path = tmp_path / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def expected_jobs(spec: ExperimentSpec) -> dict[str, int]:
    """Jobs per kind from the spec alone: one train job per agent (a model, or a seed of an
    algo), one calibration per agent and method, and an evaluation of each agent uncalibrated
    and of each calibration."""
    a = spec.agents
    agents = len(a.models) if a.models is not None else len(a.algos) * len(a.seed_list())
    methods = len(spec.calibration.methods)
    return {"train": agents, "calibrate": agents * methods, "evaluate": agents * (1 + methods)}


def check_plan(spec: ExperimentSpec, estimates: list[JobEstimate]) -> None:
    """The plan of ``spec`` (nothing in the store): the jobs the spec asks for, each over the
    spec's grid and sizes, each with a positive finite CPU time; a model-provided agent is
    screened (per nominal episode), not trained; the wall time on 2 CPUs is at least half the
    CPU time and finite."""
    assert dict(Counter(e.job.kind for e in estimates)) == expected_jobs(spec)
    values = spec.shift_values()
    for e in estimates:
        assert e.cpu_s > 0 and math.isfinite(e.cpu_s), (e.job.kind, e.group, e.cpu_s)
        assert not e.done
        p = e.job.payload
        if e.job.kind == "evaluate":
            assert p["values"] == values and p["episodes"] == spec.evaluation.episodes
        elif e.job.kind == "calibrate":
            assert p["transitions"] == spec.calibration.transitions
        elif spec.agents.models is not None:
            assert e.group == Group(SCREEN, spec.env, "none") and p["model"]["sha256"]
            rate, _ = Rates({}).rate(e.group)
            assert e.cpu_s == pytest.approx(spec.agents.nominal_episodes * rate)
        else:
            assert e.group.kind == "train" and p.get("model") is None
            rate, _ = Rates({}).rate(e.group)
            assert e.cpu_s == pytest.approx(p["hparams"]["total_timesteps"] * rate)
    total = sum(e.cpu_s for e in estimates)
    wall = wall_time(estimates, 2)
    assert math.isfinite(wall.seconds) and wall.seconds >= total / 2 > 0


def test_the_shipped_specs_are_found() -> None:
    assert len(SHIPPED) >= 100 and any("sweeps" in p.parts for p in SHIPPED)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(EXPERIMENTS)))
def test_every_shipped_spec_plans(path: Path, tmp_path: Path) -> None:
    """A spec ``ccalib run`` accepts (it reads specs as ``ccalib plan`` does, load_spec) is
    planned and priced; any other must be a sweep spec, which ``ccalib plan`` refuses with
    exit 2 and the experiment it sweeps is shipped too."""
    try:
        spec = load_spec(path)
    except SpecError:
        sweep = load_sweep(path)  # neither an experiment nor a sweep: a broken shipped spec
        result = CliRunner().invoke(app, ["plan", str(path), "-w", str(tmp_path / "ws")])
        assert result.exit_code == 2, result.output
        assert "unknown key" in result.output and not (tmp_path / "ws").exists()
        assert sweep.experiment in shipped_experiments()
        return
    estimates, note = plan_estimates([path], _no_store(tmp_path))
    assert "no results database yet" in note
    check_plan(spec, estimates)


@pytest.mark.parametrize("shape", [TINY_SPEC, SMALL_SPEC], ids=["TINY_SPEC", "SMALL_SPEC"])
def test_the_test_specs_plan(shape: dict[str, Any], tmp_path: Path) -> None:
    estimates, _ = plan_estimates([_write(tmp_path, shape)], _no_store(tmp_path))
    check_plan(parse_spec(shape), estimates)


def test_a_model_provided_agent_is_priced_by_its_screening(
    models: dict[str, Path], tmp_path: Path
) -> None:
    """docs/own-agent.md's spec: its train job costs its 10 screening episodes at CartPole's
    uncalibrated evaluation rate, and nothing for training."""
    spec_dict = own_agent_spec(models["CartPole-v1"])
    estimates, _ = plan_estimates([_write(tmp_path, spec_dict)], _no_store(tmp_path))
    check_plan(parse_spec(spec_dict), estimates)
    (train,) = [e for e in estimates if e.job.kind == "train"]
    per_episode = BENCHMARK_RATES[("evaluate", "CartPole-v1")]["none"]
    assert (train.cpu_s, train.source) == (pytest.approx(10 * per_episode), "benchmarks")


@pytest.mark.parametrize("name", BYO_SHIFTS)
def test_a_gymnasium_env_of_its_own_plans(
    models: dict[str, Path], tmp_path: Path, name: str
) -> None:
    spec_dict = byo_spec(models[BYO_ENV], name, BYO_SHIFTS[name])
    estimates, _ = plan_estimates([_write(tmp_path, spec_dict)], _no_store(tmp_path))
    spec = parse_spec(spec_dict)
    check_plan(spec, estimates)
    kinds = {
        e.job.payload.get("shift_kind", "attribute") for e in estimates if e.job.kind == "evaluate"
    }
    assert kinds == {"kwarg" if "kwarg" in BYO_SHIFTS[name] else "attribute"}
    assert all(e.job.payload["env_module"] == "byo_env" for e in estimates)
    assert all(e.job.payload["env_kwargs"] == {"force": 0.06} for e in estimates)


def test_the_plan_command_prints_model_provided_and_own_env_experiments(
    models: dict[str, Path], tmp_path: Path
) -> None:
    """The real command on the three model-provided specs at once: exit 0, and their jobs
    once each: the two byo specs differ only in their shift, so they share their agent's
    train job and its 2 calibrations, and each has its own 3 evaluations."""
    specs = [own_agent_spec(models["CartPole-v1"])]
    specs += [byo_spec(models[BYO_ENV], name, shift) for name, shift in BYO_SHIFTS.items()]
    paths = [str(_write(tmp_path, s)) for s in specs]
    result = CliRunner().invoke(app, ["plan", *paths, "--cpus", "2", "-w", str(tmp_path / "ws")])
    assert result.exit_code == 0, result.output
    rows = {line.split("│")[1].strip(): line.split("│")[3].strip()
            for line in result.output.splitlines()
            if line.count("│") > 3 and line.split("│")[1].strip()}  # fmt: skip
    assert rows == {"train": "2", "calibrate": "3", "evaluate": "8"}, result.output
    assert "wall time on 2 CPU(s)" in result.output
    assert not (tmp_path / "ws").exists()


def test_a_screening_in_the_store_prices_screenings_not_trainings(
    models: dict[str, Path],
) -> None:
    """A finished screening (10 episodes in 0.5 s) gives screenings their rate, 0.05 s per
    episode, and leaves the training rate of its env and algo to trainings (15 s for 1500
    steps); with only uncalibrated evaluations measured, a screening costs one of their
    episodes."""
    screen = plan(parse_spec(own_agent_spec(models["CartPole-v1"])))[0]
    tiny = plan(parse_spec(TINY_SPEC))
    train = tiny[0]
    uncal = next(j for j in tiny if j.kind == "evaluate" and j.payload["calibrator"] is None)
    rates = Rates.from_finished(
        [(screen.key, "train", screen.payload, 0.5), (train.key, "train", train.payload, 15.0)]
    )
    assert rates.rate(Group(SCREEN, "CartPole-v1", "none")) == (pytest.approx(0.05), "store")
    assert rates.rate(Group("train", "CartPole-v1", "dqn")) == (pytest.approx(0.01), "store")
    (e,) = estimate([(screen, 1)], rates, set())
    assert e.cpu_s == pytest.approx(0.5)
    # 2 shift values x 5 episodes in 0.04 s
    by_evaluations = Rates.from_finished([(uncal.key, "evaluate", uncal.payload, 0.04)])
    rate, source = by_evaluations.rate(Group(SCREEN, "CartPole-v1", "none"))
    assert (rate, source) == (pytest.approx(0.004), "store (uncalibrated evaluations)")
