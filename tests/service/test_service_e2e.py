"""End to end: a tiny experiment through real local Ray, a real SQLite file (and PostgreSQL
in CI) and a real MLflow store, in a temporary workspace."""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from tiny_spec import TINY_SPEC

from service.report.data import build_report
from service.report.record import write_report
from service.scheduler import Driver
from service.spec.experiment import parse_spec
from service.store.reads import ratios_frame
from service.store.tables import Agent, Evaluation, Job
from service.workspace import Workspace

pytestmark = pytest.mark.integration  # the tiny experiment on Ray, MLflow, the UI server


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def first_run(request: pytest.FixtureRequest, tiny_run: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The session's SQLite run, or a fresh run against PostgreSQL."""
    if request.param == "sqlite":
        yield tiny_run
        return
    url = request.getfixturevalue("postgres_url")
    with Workspace.resolve(request.getfixturevalue("tmp_path") / "ws", db=url) as ws:
        store, tracker = ws.store(), ws.tracker()
        summary = Driver(store, ws.artefacts(), tracker).run(parse_spec(TINY_SPEC))
        yield {"workspace": ws, "store": store, "tracker": tracker, "summary": summary}


def test_tiny_experiment_end_to_end(first_run: dict[str, Any], tmp_path: Path) -> None:
    ws, store, tracker = first_run["workspace"], first_run["store"], first_run["tracker"]
    spec = parse_spec(TINY_SPEC)
    first = first_run["summary"]
    assert first.ok, first.failed
    assert first.executed == {"train": 2, "calibrate": 4, "evaluate": 6}

    # per-seed ratios: 2 seeds x 2 methods x 2 shift values, equal to the stored means' ratio
    ratios = ratios_frame(store, first.experiment_id)
    assert len(ratios) == 8
    assert set(ratios["method"]) == {"cc-disc", "cc-nn"}
    assert set(ratios["seed"]) == {0, 1}
    np.testing.assert_allclose(ratios["ratio"], ratios["mu_calibrated"] / ratios["mu_uncalibrated"])
    with store.session() as s:
        evals = list(s.scalars(select(Evaluation)))
        jobs = {j.key: j for j in s.scalars(select(Job))}
        trained = {a.job_key: a.train_seconds for a in s.scalars(select(Agent))}
    assert len(evals) == 12 and all(j.status == "done" for j in jobs.values())
    for e in evals:  # the stored mean is the mean of the per-episode returns artefact
        stored = np.load(ws.artefacts().path(e.returns_uri))
        i = jobs[e.job_key].payload["values"].index(e.shift_value)
        assert stored["returns"].shape == (2, 5)
        assert e.mean_return == pytest.approx(stored["returns"][i].mean())
        assert 0.0 <= e.action_change <= 1.0 and 0.0 <= e.fallback <= 1.0
        if e.calibrator_key is None:
            assert e.action_change == 0.0

    # MLflow: a parent run per agent, nested calibrator and evaluation runs, tagged with keys
    from mlflow.tracking import MlflowClient

    client = MlflowClient(ws.mlflow_uri)
    exp = client.get_experiment_by_name("tiny")
    runs = client.search_runs([exp.experiment_id], max_results=100)
    by_kind: dict[str, list] = {}
    for r in runs:
        by_kind.setdefault(r.data.tags["ccalib.kind"], []).append(r)
    assert {k: len(v) for k, v in by_kind.items()} == {"train": 2, "calibrate": 4, "evaluate": 6}
    agent_runs = {r.info.run_id for r in by_kind["train"]}
    cal_runs = {r.info.run_id for r in by_kind["calibrate"]}
    assert all(r.data.tags["mlflow.parentRunId"] in agent_runs for r in by_kind["calibrate"])
    assert all(
        r.data.tags["mlflow.parentRunId"] in agent_runs | cal_runs for r in by_kind["evaluate"]
    )
    for r in runs:
        assert jobs[r.data.tags["ccalib.job_key"]].kind == r.data.tags["ccalib.kind"]
    assert_runs_span_their_jobs(runs, jobs, trained)
    # the training-runs kind, not GenAI (the UI test checks the page a browser shows)
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    agent_run = by_kind["train"][0]
    assert "nominal_return" in agent_run.data.metrics
    assert agent_run.data.params["hp.learning_rate"] == "0.0003"
    assert [a.path for a in client.list_artifacts(agent_run.info.run_id)] == ["model"]
    # the calibrated policy is a deployable pyfunc model: predict = argmax(Q - delta)
    import mlflow.pyfunc

    from ccalib.agents import TrainedAgent
    from ccalib.calibration.registry import calibrator_from_files

    cal_run = by_kind["calibrate"][0]
    local = client.download_artifacts(cal_run.info.run_id, "policy", str(tmp_path))
    assert not list(Path(local).rglob("*.pkl"))  # saved as model code, not a pickled object
    policy = mlflow.pyfunc.load_model(local)
    # an explicit signature and an input example, listed as a logged model of the run
    assert policy.metadata.signature.inputs.to_dict()[0]["tensor-spec"]["shape"] == (-1, 4)
    assert policy.input_example.shape == (4, 4)
    history = json.loads(cal_run.data.tags["mlflow.log-model.history"])
    assert [(m["artifact_path"], m["run_id"]) for m in history] == [("policy", cal_run.info.run_id)]
    cal_job = jobs[cal_run.data.tags["ccalib.job_key"]]
    agent_job = jobs[cal_job.payload["agent"]]
    art = ws.artefacts()
    agent = TrainedAgent.from_bytes(art.read(f"models/{agent_job.key}.zip"), "CartPole-v1", "dqn")
    cal = calibrator_from_files(art.read_dir(f"calibrators/{cal_job.key}"))
    obs = np.random.default_rng(0).normal(0, 0.5, (64, 4)).astype(np.float32)
    expected = np.argmax(agent.q_fn()(obs) - cal.offsets(obs), axis=1)
    np.testing.assert_array_equal(policy.predict(obs), expected)

    history = client.get_metric_history(by_kind["evaluate"][0].info.run_id, "mean_return")
    assert sorted(m.step for m in history) == [0, 1]

    # running the same spec again reuses every finished job and gives the same numbers
    second = Driver(store, ws.artefacts(), tracker).run(spec)
    assert second.ok and second.executed == {}
    again = ratios_frame(store, second.experiment_id)
    assert again.equals(ratios)
    assert len(client.search_runs([exp.experiment_id], max_results=100)) == len(runs)

    # the report: headline per method, files, a report run in MLflow
    rep = build_report(store, "tiny", ws.artefacts())
    headline = rep.headline()
    assert set(headline) == {"dqn/cc-disc", "dqn/cc-nn"}
    assert all(
        0.0 <= h["p_lo"] <= h["p_improvement"] <= h["p_hi"] <= 1.0 for h in headline.values()
    )
    # coverage on fresh nominal transitions, per cell for the grid calibrator
    assert set(rep.coverage) == {("dqn", "cc-disc")}
    cov = rep.coverage[("dqn", "cc-disc")]
    assert (
        cov["cell_visits"].sum() == 2 * 1000
        and ((cov["cell_coverage"] >= 0) & (cov["cell_coverage"] <= 1)).all()
    )
    folder = write_report(store, rep, ws.reports)
    assert not client.search_runs([exp.experiment_id], "tags.`ccalib.kind` = 'report'")
    tracker.log_report(rep.experiment_id, rep.spec, headline, folder)  # MLflow is the caller's
    for name in (
        "report.md",
        "ratios.csv",
        "summary.csv",
        "robustness-dqn.png",
        "ratio-dqn.svg",
        "coverage-dqn-cc-disc.png",
    ):
        assert (folder / name).stat().st_size > 0
    text = (folder / "report.md").read_text()
    assert "cc-disc" in text
    assert_report_html(folder)
    # the raw mean returns behind the ratios: one row per shift value, mean over kept seeds
    ev = rep.evaluations
    want = ev[(ev["method"] == "uncalibrated") & (ev["shift_value"] == 0.5)]["mean_return"].mean()
    lines = text.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("| length | dqn / "))
    column = [c.strip() for c in lines[at].split("|")].index("dqn / uncalibrated")
    row = next(line for line in lines[at:] if line.startswith("| 0.5 |"))
    assert float(row.split("|")[column]) == pytest.approx(want, abs=0.05)
    reports = client.search_runs([exp.experiment_id], "tags.`ccalib.kind` = 'report'")
    assert len(reports) == 1
    assert reports[0].data.metrics["dqn/cc-disc/iqm"] == pytest.approx(
        headline["dqn/cc-disc"]["iqm"]
    )
    logged = {a.path for a in client.list_artifacts(reports[0].info.run_id, "report")}
    assert {"report/report.md", "report/report.html", "report/ratio-dqn.png"} <= logged


def assert_runs_span_their_jobs(
    runs: list[Any], jobs: dict[str, Job], trained: dict[str, float]
) -> None:
    """Each job's run starts and ends when its job did (ms since the epoch of the naive UTC
    ``jobs`` times), and names the Ray node and worker process that ran it; a train run spans
    its training (``trained``: train job key -> the agent's measured train seconds)."""
    epoch = datetime(1970, 1, 1)
    for r in runs:
        job = jobs[r.data.tags["ccalib.job_key"]]
        assert job.started_at is not None and job.finished_at is not None
        assert r.info.start_time == (job.started_at - epoch) // timedelta(milliseconds=1)
        assert r.info.end_time == (job.finished_at - epoch) // timedelta(milliseconds=1)
        assert r.info.end_time - r.info.start_time == pytest.approx(job.duration_s * 1000, abs=1)
        assert r.data.tags["ccalib.ray_node_id"] == job.node_id and job.node_id
        assert r.data.tags["ccalib.worker_pid"] == str(job.worker_pid) and job.worker_pid
    train = [r for r in runs if r.data.tags["ccalib.kind"] == "train"]
    assert len(train) == len(trained)
    for r in train:  # the run spans the measured training time (a tiny agent trains in < 1 s)
        spent = trained[r.data.tags["ccalib.job_key"]]
        assert spent > 0 and r.info.end_time - r.info.start_time >= 1000 * spent - 1


def assert_report_html(folder: Path) -> None:
    """report.html: the report's headings and tables rendered, every PNG figure inlined."""
    import base64
    import re

    page = (folder / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and "<h2>Headline" in page
    tables = sum(line.startswith("|---") for line in (folder / "report.md").read_text().split("\n"))
    assert page.count("<table>") == tables > 0
    assert "<td>cc-disc</td>" in page and "|---|" not in page
    inlined = re.findall(r'<img src="data:image/png;base64,([^"]+)" alt="([^"]+)"', page)
    assert sorted(alt for _, alt in inlined) == sorted(p.stem for p in folder.glob("*.png"))
    for data, alt in inlined:
        assert base64.b64decode(data) == (folder / f"{alt}.png").read_bytes()


def test_report_cli_compares_experiments_and_rejects_unknown_names(
    tiny_run: dict[str, Any], tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from service.cli.app import app

    ws = tiny_run["workspace"]
    out = tmp_path / "reports"
    runner = CliRunner()
    result = runner.invoke(app, ["report", "tiny", "tiny", "-w", str(ws.root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    comparison = (out / "compare-tiny-vs-tiny" / "comparison.md").read_text()
    assert comparison.count("| tiny | CartPole-v1 | consistent | dqn | cc-disc |") == 2
    bad = runner.invoke(
        app, ["report", "tiny", "nope", "-w", str(ws.root), "--out", str(tmp_path / "x")]
    )
    assert bad.exit_code == 2 and "no experiment named 'nope'" in bad.output
    assert not (tmp_path / "x").exists()
    ratios = runner.invoke(app, ["ratios", "tiny", "-w", str(ws.root), "--format", "json"])
    assert ratios.exit_code == 0 and ratios.output.count('"seed"') == 8


def test_ccalib_ui_serves_the_store_on_loopback_and_stops_with_sigterm(
    tiny_run: dict[str, Any], tmp_path: Path
) -> None:
    import signal
    import subprocess
    import sys
    import urllib.request

    from procs import ADDRESS_IN_USE, cmdline, descendants, free_port, port_refuses, wait_until

    ws = tiny_run["workspace"]

    def experiment_names(port: int) -> set[str] | None:
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/ajax-api/2.0/mlflow/experiments/search",
            data=b'{"max_results": 10}', headers={"Content-Type": "application/json"},
        )  # fmt: skip
        try:
            with urllib.request.urlopen(req, timeout=2) as r:
                return {e["name"] for e in json.load(r)["experiments"]}
        except OSError:
            return None

    log = tmp_path / "ui.out"
    for attempt in range(1, 4):  # another port if the probed one was taken meanwhile
        port = free_port()
        with log.open("wb") as f:
            ui = subprocess.Popen(
                [sys.executable, "-m", "service.cli", "ui", "-w", str(ws.root), "--port",
                 str(port)], stdout=f, stderr=subprocess.STDOUT,
            )  # fmt: skip
        try:
            names = wait_until(
                lambda: ui.poll() is not None or experiment_names(port),  # noqa: B023
                120, lambda: f"the MLflow UI to answer:\n{log.read_text()}", interval=0.5,
            )  # fmt: skip
            server = [cmdline(p) for p in descendants(ui.pid)]
        finally:
            ui.send_signal(signal.SIGTERM)
            code = ui.wait(timeout=60)
        said = log.read_text(errors="replace")
        if names is True and attempt < 3 and any(m in said for m in ADDRESS_IN_USE):
            continue
        break
    assert isinstance(names, set) and "tiny" in names, said
    # no MLflow server jobs (their runner and job-queue consumers): ccalib uses none
    assert any("uvicorn" in c for c in server), server
    assert not [c for c in server if "huey" in c or "_job_runner" in c], server
    # SIGTERM is how `ccalib ui` is stopped: it stops the server it started, which exits
    # cleanly, and so does `ccalib ui`
    assert code == 0, said
    # the server it started is gone too: the port refuses connections again
    wait_until(lambda: port_refuses(port), 30, f"port {port} to be free again")


def test_policy_model_class_gives_mlflow_no_type_hint_warning() -> None:
    """MLflow checks a PythonModel's ``predict`` type hints when the class is defined: the
    policy's are ones it accepts, so importing it (as ``ccalib run`` does) warns nothing."""
    import subprocess
    import sys

    code = (
        "import warnings\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import service.tracking.policy\n"
        "print([str(w.message) for w in caught if issubclass(w.category, UserWarning)])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_ccalib_ui_turns_mlflow_server_jobs_off_unless_asked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from service.cli.app import JOB_EXECUTION, ui_environment

    monkeypatch.delenv(JOB_EXECUTION, raising=False)
    env = ui_environment("sqlite:////tmp/x/mlflow.db")
    assert env[JOB_EXECUTION] == "false"
    assert env["MLFLOW_BACKEND_STORE_URI"] == "sqlite:////tmp/x/mlflow.db"
    monkeypatch.setenv(JOB_EXECUTION, "true")  # a user who wants them keeps them
    assert ui_environment("sqlite:////tmp/x/mlflow.db")[JOB_EXECUTION] == "true"
