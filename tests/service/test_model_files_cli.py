"""A model file is data, through the real CLI: a user's SB3 zip whose pickles carry a payload
(writing a marker file) is calibrated, planned and run without the payload ever running; a
zip whose needed field exists only as a pickle exits 2, naming the zip entry and the field,
and writes nothing. (The library side: tests/agents/test_model_files_are_data.py.)"""

from __future__ import annotations

import base64
import io
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
import yaml

ENV = "CartPole-v1"


class Payload:
    """Unpickling this creates ``marker``: the stand-in for any code a pickle may run."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def model_zip(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A plain SB3 DQN on CartPole, learnt a little, as a user would save it."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=100, device="cpu",
                policy_kwargs={"net_arch": [16]})  # fmt: skip
    model.learn(400)
    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


def evil_zip(blob: bytes, path: Path, marker: Path, field: str, only_pickle: bool) -> Path:
    """``blob`` with a payload as ``field``'s ``:serialized:`` value of its ``data`` entry:
    beside SB3's readable fields, or (``only_pickle``) with nothing readable beside it."""
    payload = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    src = zipfile.ZipFile(io.BytesIO(blob))
    with zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            raw = src.read(item)
            if item.filename == "data":
                data = json.loads(raw)
                old = data[field] if isinstance(data[field], dict) else {}
                kept = {} if only_pickle else old
                data[field] = {":type:": old.get(":type:", "<class 'dict'>"), **kept,
                               ":serialized:": payload}  # fmt: skip
                raw = json.dumps(data).encode()
            dst.writestr(item, raw)
    return path


def ccalib(tmp_path: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The real ``ccalib`` (``python -m service.cli``), in ``tmp_path``, with no workspace,
    database or MLflow settings of the caller's."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("CCALIB_WORKSPACE", "CCALIB_DB_URL", "MLFLOW_TRACKING_URI")}  # fmt: skip
    env["HOME"] = str(tmp_path)
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def spec_file(tmp_path: Path, model: Path) -> Path:
    spec = {
        "name": "evil-model",
        "env": ENV,
        "agents": {"models": [{"path": str(model)}], "threshold": 0, "nominal_episodes": 3},
        "calibration": {
            "transitions": 300,
            "methods": [{"name": "cc-disc", "alpha": 0.1, "bins": 3, "min_calib": 10}],
        },
        "evaluation": {"episodes": 3, "r_min": 0.0, "shift": {"values": [1.0]}},
        "report": {"reps": 200},
    }
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.parametrize("field", ["lr_schedule", "observation_space", "policy_kwargs"])
def test_calibrate_never_runs_a_payload(model_zip: bytes, tmp_path: Path, field: str) -> None:
    import mlflow.pyfunc
    import numpy as np

    marker = tmp_path / "ran"
    evil = evil_zip(model_zip, tmp_path / "evil.zip", marker, field, only_pickle=False)
    out = tmp_path / "d"
    done = ccalib(tmp_path, "calibrate", str(evil), "--env", ENV, "--transitions", "200",
                  "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "calibrator").is_dir() and not marker.exists()
    assert "INFO mlflow" not in done.stderr, done.stderr  # MLflow's chatter stays off the terminal
    # the calibrated policy (an MLflow model holding the zip) loads it as data, too
    policy = mlflow.pyfunc.load_model(str(out / "policy"))
    assert policy.predict(np.zeros((2, 4), np.float32)).shape == (2,)
    assert not marker.exists()


@pytest.mark.parametrize("field", ["observation_space", "policy_kwargs", "action_space"])
def test_calibrate_refuses_a_field_only_as_a_pickle(
    model_zip: bytes, tmp_path: Path, field: str
) -> None:
    marker = tmp_path / "ran"
    evil = evil_zip(model_zip, tmp_path / "evil.zip", marker, field, only_pickle=True)
    out = tmp_path / "d"
    done = ccalib(tmp_path, "calibrate", str(evil), "--env", ENV, "--out", str(out))
    assert done.returncode == 2, done.stdout + done.stderr
    said = " ".join((done.stdout + done.stderr).split())  # rich may wrap the line
    assert f"zip entry 'data' holds '{field}' only as a pickle" in said, said
    assert "evil.zip" in said and "Traceback" not in said
    assert not out.exists() and not marker.exists()


def test_plan_never_runs_a_payload(model_zip: bytes, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    evil = evil_zip(model_zip, tmp_path / "evil.zip", marker, "lr_schedule", only_pickle=False)
    done = ccalib(tmp_path, "plan", str(spec_file(tmp_path, evil)), "-w", str(tmp_path / "ws"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "train" in done.stdout and not marker.exists()


@pytest.mark.parametrize("command", ["plan", "run"])
def test_plan_and_run_refuse_a_field_only_as_a_pickle(
    model_zip: bytes, tmp_path: Path, command: str
) -> None:
    marker = tmp_path / "ran"
    evil = evil_zip(model_zip, tmp_path / "evil.zip", marker, "observation_space", True)
    ws = tmp_path / "ws"
    args = [command, str(spec_file(tmp_path, evil)), "-w", str(ws)]
    done = ccalib(tmp_path, *args, *(["--no-progress"] if command == "run" else []))
    assert done.returncode == 2, done.stdout + done.stderr
    said = " ".join((done.stdout + done.stderr).split())
    assert "agents.models.0.path" in said, said
    assert "zip entry 'data' holds 'observation_space' only as a pickle" in said, said
    assert not ws.exists() and not marker.exists()


@pytest.mark.integration
@pytest.mark.timeout(600)
def test_run_never_runs_a_payload(model_zip: bytes, tmp_path: Path) -> None:
    """The whole experiment (screening, calibration, evaluation on Ray, MLflow policies)."""
    marker = tmp_path / "ran"
    evil = evil_zip(model_zip, tmp_path / "evil.zip", marker, "lr_schedule", only_pickle=False)
    done = ccalib(tmp_path, "run", str(spec_file(tmp_path, evil)), "-w", str(tmp_path / "ws"),
                  "--no-progress", "--num-cpus", "2", timeout=540)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "results database: " in done.stdout and not marker.exists()
