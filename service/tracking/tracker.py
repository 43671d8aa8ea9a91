"""MLflow tracking (docs/architecture.md#mlflow-layout), done by the driver only.

One MLflow experiment per ccalib experiment; a parent run per agent (params, training curve,
nominal return, the SB3 model zip), nested runs per calibrator (params, fit summary, calibrator
files) and per evaluation (mean return, action change and fallback rate per shift value, the
per-episode returns table), and a report run. Every run is tagged with its ccalib job key; the
``tracking_runs`` table maps back. Logging is idempotent: a job already tracked in an
experiment is skipped, so a resumed driver logs exactly what is missing.

A job's run spans the job itself (``jobs.started_at`` to ``jobs.finished_at``, not the time
the driver spent logging it) and is tagged with the Ray node and worker pid that ran it. The
experiments are tagged as machine-learning ones (:data:`EXPERIMENT_KIND`); see
:func:`experiment_url` for the link that opens the MLflow 3 UI on the runs table.
"""

from __future__ import annotations

import csv
import io
import json
import tempfile
import time
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from service.spec.experiment import ExperimentSpec
from service.store.artefacts import ArtefactStore
from service.store.database import Store, sqlite_database
from service.store.reads import agent_row, calibrator_row, done_job, evaluation_rows
from service.store.tables import Calibrator
from service.store.tracking_runs import record_run, run_of

MAX_PARAM = 6000  # MLflow's limit on a param value
# the MLflow experiment tag naming an experiment's kind; "custom_model_development" is the
# UI's "Machine learning" kind (the other is "genai_development", the traces pages)
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")
# MLflow 3.18's UI picks an experiment page's view from its sidebar toggle, a ``workflowType``
# URL parameter or else the browser's local storage (default: GenAI), not from the tag
UI_VIEW = "workflowType=machine_learning"
EPOCH = datetime(1970, 1, 1)


def epoch_ms(at: datetime | None) -> int | None:
    """A naive UTC datetime (the ``jobs`` table's) as MLflow's milliseconds since the epoch."""
    return None if at is None else (at - EPOCH) // timedelta(milliseconds=1)


def experiment_url(ui: str, experiment_id: str) -> str:
    """The MLflow UI page of an experiment, on its training-runs view: ``ui`` is the server's
    base URL, e.g. ``http://127.0.0.1:5000``."""
    return f"{ui.rstrip('/')}/#/experiments/{experiment_id}?{UI_VIEW}"


def _flat(prefix: str, obj: Any) -> dict[str, str]:
    if isinstance(obj, dict):
        out: dict[str, str] = {}
        for k, v in obj.items():
            out.update(_flat(f"{prefix}{k}." if not isinstance(v, dict) else f"{prefix}{k}.", v))
        return {k.rstrip("."): v for k, v in out.items()}
    value = json.dumps(obj) if not isinstance(obj, str) else obj
    return {prefix.rstrip("."): value[:MAX_PARAM]}


class Tracker:
    """Logs finished jobs to an MLflow tracking store (a URI: sqlite:///..., http://...)."""

    def __init__(
        self,
        store: Store,
        artefacts: ArtefactStore,
        tracking_uri: str,
        artifact_root: Path | None = None,
    ) -> None:
        from mlflow.tracking import MlflowClient

        self.store = store
        self.art = artefacts
        self.uri = tracking_uri
        self.artifact_root = artifact_root
        self.client = MlflowClient(tracking_uri=tracking_uri)
        self._experiments: dict[str, str] = {}

    # ---- helpers ----

    def experiment_id(self, name: str) -> str:
        if name in self._experiments:
            return self._experiments[name]
        exp = self.client.get_experiment_by_name(name)
        if exp is None:
            location = None
            if self.artifact_root is not None:
                location = (self.artifact_root / name).resolve().as_uri()
            exp_id = self.client.create_experiment(
                name, artifact_location=location, tags=dict([EXPERIMENT_KIND])
            )
        else:
            exp_id = exp.experiment_id
            if exp.tags.get(EXPERIMENT_KIND[0]) is None:  # created before ccalib tagged it
                self.client.set_experiment_tag(exp_id, *EXPERIMENT_KIND)
        self._experiments[name] = exp_id
        return exp_id

    def _job_run(self, key: str) -> tuple[int | None, int | None, dict[str, str]]:
        """The job's start and end (ms since the epoch) and its Ray node and worker pid tags."""
        job = self.store.job(key)
        if job is None:
            return None, None, {}
        tags = {"ccalib.ray_node_id": job.node_id, "ccalib.worker_pid": job.worker_pid}
        done = {k: str(v) for k, v in tags.items() if v is not None}
        return epoch_ms(job.started_at), epoch_ms(job.finished_at), done

    def _new_run(
        self,
        exp_id: int,
        spec: ExperimentSpec,
        key: str,
        name: str,
        kind: str,
        parent: str | None,
        params: dict[str, str],
    ) -> str:
        from mlflow.entities import Param

        start, _, where = self._job_run(key)
        tags = {"ccalib.job_key": key, "ccalib.kind": kind, "ccalib.experiment": spec.name}
        tags.update(where)
        if parent:
            tags["mlflow.parentRunId"] = parent
        mlflow_exp = self.experiment_id(spec.name)
        # a driver killed between creating this run and recording it in tracking_runs left a
        # partial run behind: replace it, so every job has exactly one run
        for stale in self.client.search_runs(
            [mlflow_exp], filter_string=f"tags.`ccalib.job_key` = '{key}'"
        ):
            self.client.delete_run(stale.info.run_id)
        run = self.client.create_run(mlflow_exp, start_time=start, run_name=name, tags=tags)
        items = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(items), 100):
            self.client.log_batch(run.info.run_id, params=items[i : i + 100])
        return run.info.run_id

    def _metrics(
        self, run_id: str, series: dict[str, list[tuple[int, float]]], at: int | None = None
    ) -> None:
        """Log metric series (step, value); timestamped ``at`` (the job's end), else now."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000) if at is None else at
        items = [
            Metric(name, float(v), now, int(step))
            for name, pts in series.items()
            for step, v in pts
            if np.isfinite(v)
        ]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i : i + 1000])

    def _finish(self, exp_id: int, key: str, run_id: str) -> None:
        self.client.set_terminated(run_id, end_time=self._job_run(key)[1])
        record_run(self.store, exp_id, key, run_id)

    # ---- per job kind ----

    def log_job(self, exp_id: int, spec: ExperimentSpec, key: str) -> str | None:
        """Log a done job of experiment ``exp_id`` unless it is tracked already."""
        if run_of(self.store, exp_id, key):
            return None
        found = done_job(self.store, exp_id, key)
        if found is None:
            return None
        job, label = found
        kind, payload = job.kind, job.payload
        if kind == "train":
            return self._log_train(exp_id, spec, key)
        parent = (
            run_of(self.store, exp_id, payload["calibrator"] or payload["agent"])
            if kind == ("evaluate")
            else run_of(self.store, exp_id, payload["agent"])
        )
        if parent is None:  # the parent's run comes first; it is logged on catch-up
            return None
        if kind == "calibrate":
            return self._log_calibrate(exp_id, spec, key, label, parent)
        return self._log_evaluate(exp_id, spec, key, payload, label, parent)

    def _log_train(self, exp_id: int, spec: ExperimentSpec, key: str) -> str:
        from ccalib.agents.environment import environment_label

        agent = agent_row(self.store, key)
        assert agent is not None
        params = {
            "env": agent.env,
            "physics": agent.physics,
            "algo": agent.algo,
            "seed": str(agent.seed),
            **_flat("hp.", agent.hyperparameters),
            # the training process's versions and CPU kernels (NULL for older agents)
            **{k: v for k, v in _flat("environment.", agent.environment or {}).items() if v},
        }
        run = self._new_run(
            exp_id, spec, key, f"{agent.algo}-seed{agent.seed}", "train", None, params
        )
        self.client.set_tag(run, "ccalib.environment", environment_label(agent.environment))
        curve_path = self.art.path(agent.model_uri).with_suffix(".curve.json")
        series: dict[str, list[tuple[int, float]]] = {}
        if curve_path.exists():
            series = {
                k: [tuple(p) for p in v] for k, v in json.loads(curve_path.read_text()).items()
            }  # type: ignore[misc]
        series["nominal_return"] = [(0, agent.nominal_return)]
        series["train_seconds"] = [(0, agent.train_seconds)]
        self._metrics(run, series, self._job_run(key)[1])
        if spec.agents.seed_filter == "uncalibrated":  # any_policy decides after evaluation
            self.client.set_tag(run, "ccalib.kept", str(agent.nominal_return >= spec.threshold()))
        self.client.log_artifact(run, str(self.art.path(agent.model_uri)), "model")
        self._finish(exp_id, key, run)
        return run

    def _log_calibrate(
        self, exp_id: int, spec: ExperimentSpec, key: str, label: str | None, parent: str
    ) -> str:
        cal = calibrator_row(self.store, key)
        assert cal is not None
        params = {
            "method": cal.method,
            "label": label or cal.method,
            "n_transitions": str(cal.n_transitions),
            **_flat("", cal.params),
        }
        run = self._new_run(exp_id, spec, key, label or cal.method, "calibrate", parent, params)
        numeric = {
            f"calib/{k}": [(0, float(v))]
            for k, v in cal.summary.items()
            if isinstance(v, int | float) and not isinstance(v, bool) and v is not None
        }
        self._metrics(
            run, {**numeric, "fit_seconds": [(0, cal.fit_seconds)]}, self._job_run(key)[1]
        )
        self.client.log_artifacts(run, str(self.art.path(cal.artefact_uri)), "calibrator")
        self._log_policy(run, cal, spec)
        self._finish(exp_id, key, run)
        return run

    def _log_policy(self, run: str, cal: Calibrator, spec: ExperimentSpec) -> None:
        """The calibrated policy as a deployable pyfunc model (service.tracking.policy)."""
        from ccalib.agents.algorithms import ALGO_CLASSES
        from service.tracking.policy import example_observations, log_calibrated_policy

        agent = agent_row(self.store, cal.agent_key)
        assert agent is not None
        env = spec.env_ref()
        example = example_observations(env)
        info = {"env": agent.env, "algo": agent.algo, "method": cal.method, "params": cal.params}
        if not isinstance(env, str) or agent.algo not in ALGO_CLASSES:
            info["loader"] = "sb3-dqn"  # an imported agent, not checked against a built-in env
        log_calibrated_policy(
            self.client, run, self.art.path(agent.model_uri), self.art.path(cal.artefact_uri),
            info, example,
        )  # fmt: skip

    def _log_evaluate(
        self,
        exp_id: int,
        spec: ExperimentSpec,
        key: str,
        payload: dict[str, Any],
        label: str | None,
        parent: str,
    ) -> str:
        rows = evaluation_rows(self.store, key)
        name = f"eval-{label}" if payload["calibrator"] else "eval-uncalibrated"
        params = {
            "shift_param": payload["param"],
            "episodes": str(payload["episodes"]),
            "eval_seed": str(payload["seed"]),
            "shift_values": json.dumps(payload["values"])[:MAX_PARAM],
        }
        run = self._new_run(exp_id, spec, key, name, "evaluate", parent, params)
        self._metrics(
            run,
            {
                "mean_return": [(i, r.mean_return) for i, r in enumerate(rows)],
                "std_return": [(i, r.std_return) for i, r in enumerate(rows)],
                "shift_value": [(i, r.shift_value) for i, r in enumerate(rows)],
                "action_change": [(i, r.action_change) for i, r in enumerate(rows)],
                "fallback": [(i, r.fallback) for i, r in enumerate(rows)],
                "mean_return_over_grid": [(0, float(np.mean([r.mean_return for r in rows])))],
            },
            self._job_run(key)[1],
        )
        if rows:
            returns = np.load(self.art.path(rows[0].returns_uri), allow_pickle=False)["returns"]
            buf = io.StringIO()
            w = csv.writer(buf)
            w.writerow([payload["param"]] + [f"episode_{i}" for i in range(returns.shape[1])])
            for r, ep in zip(rows, returns, strict=True):
                w.writerow([r.shift_value] + [f"{x:g}" for x in ep])
            with tempfile.TemporaryDirectory() as d:
                path = Path(d) / "returns.csv"
                path.write_text(buf.getvalue())
                self.client.log_artifact(run, str(path), "evaluation")
        self._finish(exp_id, key, run)
        return run

    def log_report(
        self, exp_id: int, spec: ExperimentSpec, summary: dict[str, Any], folder: Path
    ) -> str:
        """A report run per report: the headline metrics and the report folder as artefacts."""
        from mlflow.entities import Metric

        run = self.client.create_run(
            self.experiment_id(spec.name),
            run_name="report",
            tags={"ccalib.kind": "report", "ccalib.experiment": spec.name},
        ).info.run_id
        now = int(time.time() * 1000)
        metrics = [
            Metric(f"{m}/{k}", float(v), now, 0)
            for m, vals in summary.items()
            for k, v in vals.items()
            if isinstance(v, int | float) and v is not None and np.isfinite(v)
        ]
        if metrics:
            self.client.log_batch(run, metrics=metrics)
        self.client.log_artifacts(run, str(folder), "report")
        self.client.set_terminated(run)
        record_run(self.store, exp_id, "report", run)
        return run


def ui_links(tracking_uri: str, ui: str) -> list[tuple[str, str]]:
    """(name, :func:`experiment_url`) of every experiment in a tracking store but MLflow's
    empty ``Default``: what ``ccalib ui`` prints for the browser (none for a SQLite store
    that does not exist yet: nothing is created here)."""
    from mlflow.tracking import MlflowClient

    if tracking_uri.startswith("sqlite"):
        db = sqlite_database(tracking_uri)
        if not db or not Path(db).exists():
            return []
    exps = MlflowClient(tracking_uri=tracking_uri).search_experiments(order_by=["name ASC"])
    return [(e.name, experiment_url(ui, e.experiment_id)) for e in exps if e.name != "Default"]
