"""The calibrated policy (agent + calibrator) as an MLflow pyfunc model.

``mlflow.pyfunc.load_model(uri).predict(obs)`` maps a (B, obs_dim) batch of observations to
(B,) calibrated greedy actions, argmax_a Q(s, a) - delta(s, a) (thesis §4.6.2, step 5).

Loading one unpickles nothing of its artefacts: the agent zip is read as data
(:mod:`ccalib.agents.sb3zip`), the calibrator is JSON and npz (``allow_pickle=False``), the
policy info JSON. The folder's Python file (``policy_code.py``, "models from code") is code, as
in every MLflow model of that kind: load policy folders you trust (docs/security.md).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mlflow.pyfunc
import numpy as np

MODEL_CODE = Path(__file__).with_name("policy_code.py")
REQUIREMENTS = ["torch", "stable-baselines3", "gymnasium", "numpy", "scipy", "scikit-learn"]


class CalibratedPolicy(mlflow.pyfunc.PythonModel):
    """Artefacts: ``agent`` (SB3 zip), ``calibrator`` (npz + json directory), ``policy`` (json)."""

    def load_context(self, context: Any) -> None:
        from ccalib.agents import TrainedAgent
        from ccalib.agents.imported import load_imported
        from ccalib.calibration.registry import calibrator_from_files

        info = json.loads(Path(context.artifacts["policy"]).read_text())
        blob = Path(context.artifacts["agent"]).read_bytes()
        if info.get("loader") == "sb3-dqn":  # a user's env or model: any SB3 DQN zip
            agent: Any = load_imported(blob)
        else:
            agent = TrainedAgent.from_bytes(blob, info["env"], info["algo"])
        folder = Path(context.artifacts["calibrator"])
        files = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
        self.q_fn = agent.q_fn()
        self.calibrator = calibrator_from_files(files)

    # ``np.ndarray`` is a type hint MLflow accepts without inferring a schema from it (no
    # "Add type hints" warning); the schema is the explicit signature saved with the model
    def predict(
        self, context: Any, model_input: np.ndarray, params: dict[str, Any] | None = None
    ) -> np.ndarray:
        """(B, *obs_shape) observations (or one obs_dim vector) -> (B,) int64 actions."""
        obs = np.asarray(model_input, dtype=np.float32)
        if obs.ndim == 1:
            obs = obs[None, :]
        # the network takes its own observation shape, a calibrator the flattened batch
        lower_bound = self.q_fn(obs) - self.calibrator.offsets(obs.reshape(len(obs), -1))
        return np.argmax(lower_bound, axis=1).astype(np.int64)


def example_observations(env: Any, n: int = 4) -> np.ndarray:
    """(n, obs_dim) float32 initial observations of ``env`` (a built-in id or a GymEnv),
    reset seeds 0..n-1: the pyfunc model's input example."""
    from ccalib.envs import make_env

    made = make_env(env) if isinstance(env, str) else env.make()
    example = np.stack([made.reset(seed=i)[0] for i in range(n)]).astype(np.float32)
    made.close()
    return example


QUIET_LOGGER = "mlflow.pyfunc"
"""The MLflow logger of ``mlflow.pyfunc.save_model``'s INFO line "Validating input example
against model signature"."""
PROGRESS_BAR = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
"""The variable that turns off MLflow's progress bars ("Downloading artifacts", on stderr)."""


@contextmanager
def quiet_save() -> Iterator[None]:
    """For the block, MLflow's news about a save stays off the terminal: :data:`QUIET_LOGGER`
    at WARNING (its INFO line on validating the input example) and no progress bars of copying
    the artefacts into the folder (:data:`PROGRESS_BAR`); the logger's level and the variable
    are as they were afterwards, warnings and errors still show."""
    logger = logging.getLogger(QUIET_LOGGER)
    level, bar = logger.level, os.environ.get(PROGRESS_BAR)
    logger.setLevel(max(level, logging.WARNING))
    os.environ[PROGRESS_BAR] = "false"
    try:
        yield
    finally:
        logger.setLevel(level)
        if bar is None:
            os.environ.pop(PROGRESS_BAR, None)
        else:
            os.environ[PROGRESS_BAR] = bar


def save_calibrated_policy(
    target: Path, agent_zip: Path, calibrator_dir: Path, info: dict[str, Any], example: np.ndarray
) -> None:
    """Save the policy as a pyfunc model folder ``target`` (``mlflow.pyfunc.load_model``
    loads it), with its signature inferred from ``example`` and the policy's actions on it;
    MLflow says nothing of it on the terminal but warnings (:func:`quiet_save`)."""
    import tempfile

    from mlflow.models import infer_signature

    with tempfile.TemporaryDirectory() as d:
        policy = Path(d) / "policy.json"
        policy.write_text(json.dumps(info))
        artifacts = {"agent": str(agent_zip), "calibrator": str(calibrator_dir),
                     "policy": str(policy)}  # fmt: skip
        loaded = CalibratedPolicy()  # to compute the signature; the saved one stays empty
        loaded.load_context(type("Context", (), {"artifacts": artifacts})())
        signature = infer_signature(example, loaded.predict(None, example))
        with quiet_save():
            mlflow.pyfunc.save_model(
                path=str(target),
                python_model=str(MODEL_CODE),  # models from code: no pickled object
                artifacts=artifacts,
                signature=signature,
                input_example=example,
                pip_requirements=REQUIREMENTS,
            )


def log_calibrated_policy(
    client: Any,
    run_id: str,
    agent_zip: Path,
    calibrator_dir: Path,
    info: dict[str, Any],
    example: np.ndarray,
) -> None:
    """Save the policy as a pyfunc model and log it as artefact ``policy`` of run ``run_id``
    (loadable as ``runs:/<run_id>/policy``), with its signature (inferred from ``example``, a
    batch of observations, and the policy's actions on it) and ``example`` as its input
    example. The run's ``mlflow.log-model.history`` tag lists the model, as ``log_model``
    would, so the UI's artifact view shows it as an MLflow Model (schema, example, how to
    load it). Uses the given client only: no global MLflow state (``mlflow.set_tracking_uri``
    would leak into the environment)."""
    import tempfile

    from mlflow.models import Model
    from mlflow.utils.mlflow_tags import MLFLOW_LOGGED_MODELS

    with tempfile.TemporaryDirectory() as d:
        target = Path(d) / "policy"
        save_calibrated_policy(target, agent_zip, calibrator_dir, info, example)
        client.log_artifacts(run_id, str(target), "policy")
        model = Model.load(target)
        model.run_id, model.artifact_path = run_id, "policy"
        client.set_tag(run_id, MLFLOW_LOGGED_MODELS, json.dumps([model.get_tags_dict()]))
