"""Saving a calibrated policy (``ccalib calibrate``, and each calibrator's MLflow run) leaves
the terminal to ccalib: MLflow's INFO line "Validating input example against model signature"
and its "Downloading artifacts" progress bars do not show, the MLflow logger and the
progress-bar variable are as they were afterwards, and the saved policy loads and acts."""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.tracking.policy import (
    PROGRESS_BAR,
    QUIET_LOGGER,
    example_observations,
    save_calibrated_policy,
)

ENV = "CartPole-v1"
VALIDATING = "Validating input example against model signature"


class Records(logging.Handler):
    """Every record that reaches the logger it is added to."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def parts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A tiny SB3 DQN on CartPole (500 steps) and a CC-DISC calibrator of it on 200
    transitions, as ``ccalib calibrate`` makes them: the inputs of a policy save."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    from ccalib.agents.imported import model_info
    from service.spec.methods import validate_method
    from workers.jobs import CalibratePayload
    from workers.tasks import run_calibrate

    folder = tmp_path_factory.mktemp("policy-parts")
    model = DQN("MlpPolicy", gym.make(ENV), seed=0, learning_starts=100, verbose=0,
                device="cpu", policy_kwargs={"net_arch": [16]})  # fmt: skip
    model.learn(500)
    buf = io.BytesIO()
    model.save(buf)
    blob = buf.getvalue()
    (folder / "model.zip").write_bytes(blob)
    info = model_info(blob, "model.zip")
    method, _ = validate_method({"name": "cc-disc"})
    assert method is not None
    job = CalibratePayload(
        env=ENV, physics="consistent", agent=info.sha256, method=method.name,
        params=method.calibrator_params(), transitions=200, seed=0, gamma=info.gamma,
    )  # fmt: skip
    agent = {"bytes": blob, "env": ENV, "algo": info.algo, "seed": None,
             "hparams": {"gamma": info.gamma}}  # fmt: skip
    (folder / "calibrator").mkdir()
    for name, data in run_calibrate(job, agent)["files"].items():
        (folder / "calibrator" / name).write_bytes(data)
    policy = {"env": ENV, "algo": info.algo, "method": method.name, "params": job.params,
              "loader": "sb3-dqn"}  # fmt: skip
    return {"folder": folder, "info": policy}


def test_saving_a_policy_says_nothing_and_it_loads_and_acts(
    parts: dict[str, Any],
    tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import mlflow.pyfunc

    logger = logging.getLogger(QUIET_LOGGER)
    records, level = Records(), logger.level
    logger.addHandler(records)
    logger.setLevel(logging.DEBUG)  # a user's own level: the save restores it
    monkeypatch.setenv(PROGRESS_BAR, "true")
    try:
        logger.info("probe")  # the handler sees what MLflow's logger lets through
        example = example_observations(ENV)
        capfd.readouterr()
        folder = parts["folder"]
        save_calibrated_policy(
            tmp_path / "policy", folder / "model.zip", folder / "calibrator", parts["info"],
            example,
        )  # fmt: skip
        out, err = capfd.readouterr()
        after = logger.level
    finally:
        logger.removeHandler(records)
        logger.setLevel(level)
    messages = [r.getMessage() for r in records.records]
    assert messages == ["probe"], messages
    assert VALIDATING not in out + err and "Downloading artifacts" not in err, out + err
    assert after == logging.DEBUG and os.environ[PROGRESS_BAR] == "true"
    policy = mlflow.pyfunc.load_model(str(tmp_path / "policy"))
    actions = policy.predict(example)
    assert actions.shape == (len(example),) and actions.dtype == np.int64
    # the agent and calibrator given: argmax_a Q(s, a) - delta(s, a)
    from ccalib.agents.imported import load_imported
    from ccalib.calibration.registry import calibrator_from_files

    q = load_imported((folder / "model.zip").read_bytes()).q_fn()(example)
    files = {p.name: p.read_bytes() for p in (folder / "calibrator").iterdir()}
    offsets = calibrator_from_files(files).offsets(example)
    np.testing.assert_array_equal(actions, np.argmax(q - offsets, axis=1))


def test_the_logger_and_variable_are_restored_when_the_save_fails(
    parts: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A save that raises (the target exists) leaves the logger's level and the progress-bar
    variable (unset here) as they were."""
    monkeypatch.delenv(PROGRESS_BAR, raising=False)
    logger = logging.getLogger(QUIET_LOGGER)
    level = logger.level
    (tmp_path / "policy").mkdir()
    (tmp_path / "policy" / "MLmodel").write_text("taken")
    folder = parts["folder"]
    with pytest.raises(Exception, match="exists"):
        save_calibrated_policy(
            tmp_path / "policy", folder / "model.zip", folder / "calibrator", parts["info"],
            example_observations(ENV),
        )  # fmt: skip
    assert logger.level == level and PROGRESS_BAR not in os.environ
