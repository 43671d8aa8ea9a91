"""MLflow through a real tracking server (``--mlflow http://127.0.0.1:PORT``) instead of the
workspace's embedded store: ``ccalib run`` logs every job's run, its params, metrics and
artefacts and the report run to the server; ``ccalib ui`` sends the user to the server's UI."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from procs import mlflow_http
from sqlalchemy import text
from tiny_spec import SMALL_SPEC

from service.workspace import Workspace

pytestmark = pytest.mark.integration  # an MLflow tracking server and ccalib run against it

CCALIB = Path(sys.executable).with_name("ccalib")
MLFLOW = Path(sys.executable).with_name("mlflow")


@pytest.fixture
def mlflow_server(tmp_path: Path) -> Iterator[str]:
    """The URI of a fresh ``mlflow server`` (its own SQLite store and artefact root), up once
    ``/health`` answers; its whole process group is stopped at the end."""
    root = tmp_path / "mlflow-server"
    root.mkdir()

    def cmd(port: int) -> list[str]:
        return [str(MLFLOW), "server", "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}",
                "--default-artifact-root", (root / "art").as_uri(), "--host", "127.0.0.1",
                "--port", str(port), "--workers", "1"]  # fmt: skip

    with mlflow_http(cmd, root / "server.log") as uri:
        yield uri


def test_a_run_is_tracked_on_an_mlflow_tracking_server(mlflow_server: str, tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient

    spec = {**SMALL_SPEC, "name": "tiny-mlflow-server"}
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    ws_root = tmp_path / "ws"
    proc = subprocess.run(
        [str(CCALIB), "run", str(spec_path), "-w", str(ws_root), "--mlflow", mlflow_server,
         "--num-cpus", "2", "--no-progress"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not (ws_root / "mlflow.db").exists()  # nothing went to the embedded store

    client = MlflowClient(tracking_uri=mlflow_server)
    exp = client.get_experiment_by_name("tiny-mlflow-server")
    assert exp is not None and exp.tags["mlflow.experimentKind"] == "custom_model_development"
    runs = client.search_runs([exp.experiment_id], max_results=100)
    by_kind: dict[str, list] = {}
    for r in runs:
        by_kind.setdefault(r.data.tags["ccalib.kind"], []).append(r)
    assert {k: len(v) for k, v in by_kind.items()} == {
        "train": 1, "calibrate": 1, "evaluate": 2, "report": 1
    }  # fmt: skip
    assert all(r.info.status == "FINISHED" for r in runs)

    # the results database names the server's runs, and the numbers are the same
    ws = Workspace.resolve(ws_root, mlflow=mlflow_server)
    with ws, ws.store().engine.connect() as conn:
        tracked = dict(conn.execute(text("SELECT job_key, run_id FROM tracking_runs")).all())
        nominal, model_uri = conn.execute(
            text("SELECT nominal_return, model_uri FROM agents")
        ).one()  # fmt: skip
        means = sorted(conn.execute(text("SELECT mean_return FROM evaluations")).scalars())
    assert set(tracked.values()) == {r.info.run_id for r in runs}
    train = by_kind["train"][0]
    assert tracked[train.data.tags["ccalib.job_key"]] == train.info.run_id
    assert train.data.params["env"] == "CartPole-v1" and train.data.params["seed"] == "0"
    assert train.data.params["hp.total_timesteps"] == "1500"
    assert train.data.metrics["nominal_return"] == pytest.approx(nominal)
    cal = by_kind["calibrate"][0]
    assert cal.data.params["method"] == "cc-disc" and cal.data.params["bins"] == "4"
    assert cal.data.tags["mlflow.parentRunId"] == train.info.run_id
    logged = sorted(
        m.value
        for r in by_kind["evaluate"]
        for m in client.get_metric_history(r.info.run_id, "mean_return")
    )
    assert logged == pytest.approx(means)

    # the artefacts: the model file (byte for byte), the calibrator, the policy, the report
    model = [a.path for a in client.list_artifacts(train.info.run_id, "model")]
    assert model == [f"model/{Path(model_uri).name}"]
    got = client.download_artifacts(train.info.run_id, model[0], str(tmp_path / "dl"))
    assert Path(got).read_bytes() == (ws_root / "artifacts" / model_uri).read_bytes()
    assert client.list_artifacts(cal.info.run_id, "calibrator")
    assert "policy/MLmodel" in {a.path for a in client.list_artifacts(cal.info.run_id, "policy")}
    for r in by_kind["evaluate"]:
        assert [a.path for a in client.list_artifacts(r.info.run_id, "evaluation")] == [
            "evaluation/returns.csv"
        ]
    report = by_kind["report"][0]
    assert tracked["report"] == report.info.run_id
    files = {a.path for a in client.list_artifacts(report.info.run_id, "report")}
    assert {"report/report.md", "report/ratios.csv", "report/agents.csv"} <= files
    assert "dqn/cc-disc/iqm" in report.data.metrics

    # `ccalib ui` starts no UI of its own for a tracking server
    ui = subprocess.run(
        [str(CCALIB), "ui", "-w", str(ws_root), "--mlflow", mlflow_server],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert ui.returncode == 0, ui.stderr
    assert f"the tracking server {mlflow_server} serves its own UI" in ui.stdout
