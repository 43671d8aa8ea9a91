"""An env nobody here wrote, with a matrix observation: a highway-env DQN (``highway-fast-v0``,
5 vehicles x 5 features) trained with SB3, calibrated with ``ccalib calibrate`` and in an
experiment shifted by ``config.vehicles_density``; its Q-values are SB3's own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.slow, pytest.mark.integration]

ENV = "highway-fast-v0"


@pytest.fixture(scope="module")
def highway_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import gymnasium as gym
    import highway_env  # noqa: F401 — registers highway-fast-v0
    from stable_baselines3 import DQN

    path = tmp_path_factory.mktemp("highway") / "dqn.zip"
    DQN("MlpPolicy", gym.make(ENV), learning_starts=50, seed=0, device="cpu",
        policy_kwargs={"net_arch": [32, 32]}, gamma=0.8).learn(150).save(path)  # fmt: skip
    return path


def test_q_values_are_sb3s_on_the_matrix_observation(highway_zip: Path) -> None:
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN

    from ccalib.agents.imported import load_imported

    env = gym.make(ENV)
    obs = np.stack([env.reset(seed=i)[0] for i in range(8)]).astype(np.float32)  # (8, 5, 5)
    sb3 = DQN.load(highway_zip, device="cpu")  # the test trusts its own file
    with torch.no_grad():
        expected = sb3.q_net(torch.as_tensor(obs)).numpy()
    q_fn = load_imported(highway_zip.read_bytes()).q_fn()
    np.testing.assert_array_equal(q_fn(obs), expected)
    np.testing.assert_array_equal(q_fn(obs.reshape(8, 25)), expected)  # as calibrators see it
    np.testing.assert_array_equal(q_fn(obs).argmax(1), sb3.predict(obs, deterministic=True)[0])


def test_calibrate_and_an_experiment_over_traffic_density(
    ray_local: None, highway_zip: Path, tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from service.cli.app import app
    from service.scheduler import Driver
    from service.spec.experiment import parse_spec
    from service.store.reads import ratios_frame
    from service.workspace import Workspace

    out = tmp_path / "calibrated"
    args = ["calibrate", str(highway_zip), "--env", ENV, "--env-module", "highway_env",
            "--method", "cc-nn", "--transitions", "100", "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert 0.0 <= json.loads((out / "summary.json").read_text())["coverage"] <= 1.0
    # CC-DISC's grid over 25 dimensions cannot be built: refused, naming the shape
    grid = CliRunner().invoke(
        app, [*args[:-6], "--method", "cc-disc", "--out", str(tmp_path / "g")]
    )
    said = " ".join(grid.output.split())
    assert grid.exit_code == 2 and "shape (5, 5) (25 dimensions)" in said, said
    assert not (tmp_path / "g").exists()

    spec = {
        "name": "highway-tiny",
        "env": ENV,
        "env_module": "highway_env",
        "agents": {"models": [{"path": str(highway_zip)}], "threshold": 0, "nominal_episodes": 2},
        "calibration": {
            "transitions": 100,
            "methods": [{"name": "cc-nn", "k": 10, "options": {"features": "embedding"}}],
        },  # fmt: skip
        "evaluation": {
            "episodes": 2,
            "r_min": 0,
            "shift": {"kwarg": "config.vehicles_density", "values": [1.0, 2.0]},
        },  # fmt: skip
        "report": {"reps": 200},
    }
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**spec, "calibration": {"transitions": 100, "methods": [
        {"name": "cc-disc"}]}}))  # fmt: skip
    refused = CliRunner().invoke(app, ["run", str(bad), "-w", str(tmp_path / "ws-bad")])
    assert refused.exit_code == 2 and "calibration.methods.0" in refused.output
    with Workspace.resolve(tmp_path / "ws") as ws:
        summary = Driver(ws.store(), ws.artefacts(), ws.tracker()).run(parse_spec(spec))
        assert summary.ok, summary.failed
        ratios = ratios_frame(ws.store(), summary.experiment_id)
        assert sorted(ratios["shift_value"].unique()) == [1.0, 2.0]
        assert set(ratios["shift_param"]) == {"config.vehicles_density"}
        assert (ratios["mu_uncalibrated"] >= 0).all() and (ratios["mu_uncalibrated"] <= 30).all()
