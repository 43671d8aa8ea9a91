"""Bundles end to end: the session's tiny experiment (real Ray, a real SQLite file, MLflow)
exported with `ccalib export`, imported with `ccalib import` into SQLite and PostgreSQL,
exported again byte for byte, and run again without running a job; corrupt or conflicting
bundles exit 2 naming the item, with nothing written."""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from sqlalchemy import delete, select, update
from tiny_spec import TINY_SPEC
from typer.testing import CliRunner

from service.cli.app import app
from service.store.bundle import read_bundle
from service.store.tables import Agent, Evaluation, Experiment, Job, Ratio
from service.workspace import Workspace

pytestmark = pytest.mark.integration


def _cli(*args: str | Path) -> Any:
    return CliRunner().invoke(app, [str(a) for a in args])


def _files(bundle: Path) -> dict[str, bytes]:
    return {p.relative_to(bundle).as_posix(): p.read_bytes()
            for p in sorted(bundle.rglob("*")) if p.is_file()}  # fmt: skip


@pytest.fixture(scope="module")
def exported(tiny_run: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny experiment as a bundle directory."""
    out = tmp_path_factory.mktemp("bundle") / "tiny.bundle"
    result = _cli("export", "tiny", "--out", out, "-w", tiny_run["workspace"].root)
    assert result.exit_code == 0, result.output
    assert "agents: 2 as inference weights" in result.output
    return out


def test_the_bundle_describes_itself(exported: Path, tiny_run: dict[str, Any]) -> None:
    manifest = json.loads((exported / "manifest.json").read_text())
    assert manifest["format"] == "ccalib-bundle" and manifest["format_version"] == 1
    store = tiny_run["store"]
    jobs = {j.key: j.kind for j in store.jobs(tiny_run["summary"].experiment_id)}
    assert manifest["jobs"] == jobs
    assert manifest["experiments"] == [
        {"name": "tiny", "spec_hash": store.experiment("tiny").spec_hash}
    ]
    agents = [k for k, kind in jobs.items() if kind == "train"]
    assert sorted(manifest["environments"]) == sorted(agents)
    assert all(env["torch"] for env in manifest["environments"].values())
    files = _files(exported)
    listed = manifest["files"]
    assert sorted(listed) == sorted(set(files) - {"manifest.json"})
    for rel, entry in listed.items():
        assert entry["sha256"] == hashlib.sha256(files[rel]).hexdigest()
    art = tiny_run["workspace"].artefacts()
    for key in agents:  # inference weights: a quarter of the SB3 zip or less
        assert len(files[f"models/{key}.zip"]) * 3 < len(art.read(f"models/{key}.zip"))
    read_bundle(exported)  # the checks an import makes pass


def _round_trip(
    exported: Path, tiny_run: dict[str, Any], db_url: str, tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    ws = tmp_path / "ws"
    result = _cli("import", exported, "-w", ws, "--db", db_url)
    assert result.exit_code == 0, result.output
    assert "12 new, 0 completed, 0 left as they were" in result.output
    assert "MLflow: 12 runs logged" in result.output
    from mlflow.tracking import MlflowClient

    client = MlflowClient(Workspace.resolve(ws, db=db_url).mlflow_uri)
    exp = client.get_experiment_by_name("tiny")  # the UI shows the imported experiment
    assert exp is not None
    runs = client.search_runs([exp.experiment_id])
    assert sorted(r.data.tags["ccalib.kind"] for r in runs) == sorted(
        ["train"] * 2 + ["calibrate"] * 4 + ["evaluate"] * 6
    )
    parents = {r.info.run_id for r in runs if r.data.tags["ccalib.kind"] == "train"}
    # each artefact stored once: the agent zip, its MLflow model and its policies' copies
    agent = next(iter((ws / "artifacts" / "models").glob("*.zip")))
    copies = [p for p in (ws / "mlartifacts").rglob(agent.name)]
    assert len(copies) == 3  # the train run's model, the two calibrated policies
    assert {p.stat().st_ino for p in copies} == {agent.stat().st_ino}
    assert "stored once by content" in result.output
    assert all(r.data.tags["mlflow.parentRunId"] in parents
               for r in runs if r.data.tags["ccalib.kind"] == "calibrate")  # fmt: skip
    again = tmp_path / "again.bundle"
    result = _cli("export", "tiny", "--out", again, "-w", ws, "--db", db_url)
    assert result.exit_code == 0, result.output
    assert _files(again) == _files(exported)  # byte for byte
    ratios = [
        _cli("ratios", "tiny", "--format", "csv", "-w", w, *db).output
        for w, db in ((tiny_run["workspace"].root, ()), (ws, ("--db", db_url)))
    ]
    assert ratios[0] == ratios[1] and len(ratios[0].splitlines()) == 9
    # importing it again adds nothing and leaves every job alone
    result = _cli("import", exported, "-w", ws, "--db", db_url)
    assert result.exit_code == 0, result.output
    assert "0 new, 0 completed, 12 left as they were; 0 artefact files" in result.output
    assert "MLflow: 0 runs logged" in result.output
    # and the spec runs no job: every one is done, its artefacts are there
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump(TINY_SPEC))
    monkeypatch.chdir(tmp_path)  # ccalib run works from its workspace
    result = _cli("run", spec, "-w", ws, "--db", db_url, "--no-progress")
    assert result.exit_code == 0, result.output
    assert "ran 0 jobs" in result.output and "all reused" in result.output
    assert "IQM improvement ratio over seeds" in result.output
    from service.report.data import build_report

    with Workspace.resolve(ws, db=db_url) as mine:
        theirs = build_report(tiny_run["store"], "tiny", tiny_run["workspace"].artefacts())
        ours = build_report(mine.store(), "tiny", mine.artefacts())
        pd.testing.assert_frame_equal(ours.summary, theirs.summary)
        pd.testing.assert_frame_equal(ours.ratios, theirs.ratios)
    kinds = [r.data.tags.get("ccalib.kind") for r in client.search_runs([exp.experiment_id])]
    assert kinds.count("train") == 2  # the run logged no job twice


# 12-19 s on a quiet 2-core machine, 36-75 s on a loaded one (MLflow logs 12 runs)
@pytest.mark.slow
@pytest.mark.postgres
def test_round_trip_sqlite_to_postgresql_and_back(
    exported: Path, tiny_run: dict[str, Any], postgres_url: str, tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    _round_trip(exported, tiny_run, postgres_url, tmp_path, monkeypatch)


@pytest.mark.slow
def test_round_trip_sqlite_to_sqlite(
    exported: Path, tiny_run: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _round_trip(exported, tiny_run, f"sqlite:///{tmp_path / 'other.db'}", tmp_path, monkeypatch)


def test_an_archive_holds_the_same_files(exported: Path, tmp_path: Path, tiny_run: dict) -> None:
    import tarfile

    tgz = tmp_path / "tiny.tar.gz"
    result = _cli("export", "tiny", "--out", tgz, "-w", tiny_run["workspace"].root)
    assert result.exit_code == 0, result.output
    with tarfile.open(tgz) as tar:
        inside = {m.name: tar.extractfile(m).read() for m in tar if m.isfile()}  # type: ignore[union-attr]
    assert inside == {f"tiny/{rel}": blob for rel, blob in _files(exported).items()}
    result = _cli("import", tgz, "-w", tmp_path / "ws", "--no-track")
    assert result.exit_code == 0, result.output
    assert "12 new" in result.output
    mine = tmp_path / "mine.tar"  # a tar a user made of the bundle's directory
    with tarfile.open(mine, "w") as tar:
        tar.add(exported, arcname=exported.name)
    result = _cli("import", mine, "-w", tmp_path / "ws", "--no-track")
    assert result.exit_code == 0, result.output
    assert "12 left as they were" in result.output


def _nothing_written(ws: Path) -> None:
    """No rows and no artefact files in workspace ``ws`` (its database may exist, empty)."""
    if (ws / "results.db").exists():
        with Workspace.resolve(ws) as w, w.store().session() as s:
            for table in (Experiment, Job, Agent, Evaluation, Ratio):
                assert list(s.scalars(select(table))) == [], table
    art = ws / "artifacts"
    assert not art.exists() or not [p for p in art.rglob("*") if p.is_file()]


def _rehash(bundle: Path, rel: str) -> None:
    """Make the manifest agree with ``rel``'s (changed) bytes, as a forger would."""
    manifest = json.loads((bundle / "manifest.json").read_text())
    blob = (bundle / rel).read_bytes()
    manifest["files"][rel] = {"sha256": hashlib.sha256(blob).hexdigest(), "size": len(blob)}
    (bundle / "manifest.json").write_text(json.dumps(manifest))


def _first(bundle: Path, pattern: str) -> str:
    return sorted(p.relative_to(bundle).as_posix() for p in bundle.glob(pattern))[0]


class _Evil:
    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return (print, ("a pickle ran",))


def _corrupt(bundle: Path, case: str) -> str:
    """Damage the copy ``bundle`` as ``case`` says; returns the item a refusal must name."""
    if case == "changed byte":
        rel = _first(bundle, "returns/*.npz")
        blob = bytearray((bundle / rel).read_bytes())
        blob[len(blob) // 2] ^= 1
        (bundle / rel).write_bytes(bytes(blob))
        return rel
    if case == "missing file":
        rel = _first(bundle, "calibrators/*/*.npz")
        (bundle / rel).unlink()
        return rel
    if case == "unlisted file":
        (bundle / "notes.txt").write_text("hello")
        return "notes.txt"
    if case == "future format":
        manifest = json.loads((bundle / "manifest.json").read_text())
        manifest["format_version"] = 99
        (bundle / "manifest.json").write_text(json.dumps(manifest))
        return "bundle format 99 is newer"
    if case == "pickle file":
        rel = _first(bundle, "models/*.zip").replace(".zip", ".pkl")
        (bundle / rel).write_bytes(pickle.dumps(_Evil()))
        _rehash(bundle, rel)
        return rel
    if case == "pickle as returns":
        rel = _first(bundle, "returns/*.npz")
        buf = io.BytesIO()
        np.savez(buf, returns=np.array([_Evil()], dtype=object))
        (bundle / rel).write_bytes(buf.getvalue())
        _rehash(bundle, rel)
        return rel
    if case == "pickle as weights":
        from ccalib.agents import torchnet

        rel = _first(bundle, "models/*.zip")
        packed = (bundle / rel).read_bytes()
        manifest, _ = torchnet.read_packed(packed, rel, torchnet.INFERENCE_FORMAT)
        (bundle / rel).write_bytes(torchnet.write_packed(manifest, pickle.dumps(_Evil())))
        _rehash(bundle, rel)
        return rel
    raise AssertionError(case)


CASES = ["changed byte", "missing file", "unlisted file", "future format", "pickle file",
         "pickle as returns", "pickle as weights"]  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_a_corrupt_bundle_is_refused_naming_the_item(
    exported: Path, tmp_path: Path, case: str, capfd: pytest.CaptureFixture[str]
) -> None:
    bundle = tmp_path / "copy.bundle"
    shutil.copytree(exported, bundle)
    item = _corrupt(bundle, case)
    ws = tmp_path / "ws"
    result = _cli("import", bundle, "-w", ws)
    assert result.exit_code == 2, result.output
    assert item in result.output and "nothing written" in result.output, result.output
    assert "a pickle ran" not in result.output + capfd.readouterr().out
    _nothing_written(ws)


def test_a_conflict_is_refused_with_nothing_written(exported: Path, tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    assert _cli("import", exported, "-w", ws, "--no-track").exit_code == 0
    with Workspace.resolve(ws) as w, w.store().session() as s:
        key = s.scalars(select(Evaluation.job_key).order_by(Evaluation.job_key)).first()
        s.execute(update(Evaluation).where(Evaluation.job_key == key).values(mean_return=-1.0))
    other = tmp_path / "other.bundle"  # a bundle of one more experiment: it must not land
    shutil.copytree(exported, other)
    exps = json.loads((other / "experiments.json").read_text())
    exps.append({**exps[0], "name": "tiny-copy"})
    (other / "experiments.json").write_text(json.dumps(exps))
    _rehash(other, "experiments.json")
    files_before = sorted(p for p in (ws / "artifacts").rglob("*"))
    result = _cli("import", other, "-w", ws)
    assert result.exit_code == 2, result.output
    assert f"job {key}" in result.output and "other results" in result.output
    with Workspace.resolve(ws) as w, w.store().session() as s:
        assert [e.name for e in s.scalars(select(Experiment))] == ["tiny"]
    assert sorted(p for p in (ws / "artifacts").rglob("*")) == files_before
    # an experiment of the same name and another spec: refused, naming it
    spec_changed = tmp_path / "spec.bundle"
    shutil.copytree(exported, spec_changed)
    exps = json.loads((spec_changed / "experiments.json").read_text())
    exps[0]["spec_hash"] = "0" * 64
    (spec_changed / "experiments.json").write_text(json.dumps(exps))
    _rehash(spec_changed, "experiments.json")
    fresh = tmp_path / "ws2"
    assert _cli("import", exported, "-w", fresh, "--no-track").exit_code == 0
    result = _cli("import", spec_changed, "-w", fresh)
    assert result.exit_code == 2 and "experiment tiny" in result.output, result.output


def test_a_forged_key_is_refused(exported: Path, tmp_path: Path) -> None:
    bundle = tmp_path / "forged.bundle"
    shutil.copytree(exported, bundle)
    jobs = json.loads((bundle / "jobs.json").read_text())
    victim = next(j for j in jobs if j["kind"] == "evaluate")
    victim["payload"]["episodes"] = 1000  # the key no longer is its payload's content key
    (bundle / "jobs.json").write_text(json.dumps(jobs))
    _rehash(bundle, "jobs.json")
    result = _cli("import", bundle, "-w", tmp_path / "ws")
    assert result.exit_code == 2, result.output
    assert victim["key"] in result.output and "content key" in result.output
    _nothing_written(tmp_path / "ws")


def test_export_of_an_unknown_experiment_exits_2(tiny_run: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "b"
    result = _cli("export", "tiny", "nope", "--out", out, "-w", tiny_run["workspace"].root)
    assert result.exit_code == 2 and "nope" in result.output, result.output
    assert not out.exists()


def test_a_known_job_that_is_not_done_takes_the_bundles_result(
    exported: Path, tmp_path: Path
) -> None:
    ws = tmp_path / "ws"
    assert _cli("import", exported, "-w", ws, "--no-track").exit_code == 0
    with Workspace.resolve(ws) as w, w.store().session() as s:
        key = s.scalars(select(Evaluation.job_key).order_by(Evaluation.job_key)).first()
        rows = len(list(s.scalars(select(Evaluation).where(Evaluation.job_key == key))))
        s.execute(delete(Evaluation).where(Evaluation.job_key == key))
        s.execute(update(Job).where(Job.key == key).values(status="pending"))
    (ws / "artifacts" / "returns" / f"{key}.npz").unlink()  # as a driver killed mid-job left it
    result = _cli("import", exported, "-w", ws, "--no-track")
    assert result.exit_code == 0, result.output
    assert "0 new, 1 completed, 11 left as they were; 1 artefact files" in result.output
    with Workspace.resolve(ws) as w, w.store().session() as s:
        job = s.get(Job, key)
        assert job is not None and job.status == "done"
        assert len(list(s.scalars(select(Evaluation).where(Evaluation.job_key == key)))) == rows
    assert (ws / "artifacts" / "returns" / f"{key}.npz").exists()
    # a job another driver is running is not taken from it
    with Workspace.resolve(ws) as w, w.store().session() as s:
        s.execute(update(Job).where(Job.key == key).values(status="running", lease_owner="h:1"))
    result = _cli("import", exported, "-w", ws, "--no-track")
    assert result.exit_code == 2 and f"job {key}" in result.output and "running" in result.output


def test_experiments_that_share_jobs_travel_together(exported: Path, tmp_path: Path) -> None:
    from service.planner.plan import plan
    from service.spec.experiment import parse_spec
    from service.store.records import refresh_ratios

    ws = tmp_path / "ws"
    assert _cli("import", exported, "-w", ws, "--no-track").exit_code == 0
    spec = parse_spec({**TINY_SPEC, "name": "tiny-relabelled"})  # the same jobs, another name
    with Workspace.resolve(ws) as w:
        store = w.store()
        exp_id = store.register_experiment(
            spec.name, spec.model_dump(mode="json"), spec.spec_hash()
        )
        store.add_jobs(exp_id, plan(spec))
        refresh_ratios(store, exp_id, spec.r_min())
    both = tmp_path / "both.bundle"
    result = _cli("export", "tiny", "tiny-relabelled", "--out", both, "-w", ws)
    assert result.exit_code == 0, result.output
    manifest = json.loads((both / "manifest.json").read_text())
    assert len(manifest["jobs"]) == 12  # shared jobs once
    assert [e["name"] for e in manifest["experiments"]] == ["tiny", "tiny-relabelled"]
    other = tmp_path / "other"
    result = _cli("import", both, "-w", other, "--no-track")
    assert result.exit_code == 0, result.output
    assert "2 experiment(s) new; jobs: 12 new" in result.output
    for name in ("tiny", "tiny-relabelled"):
        ratios = [_cli("ratios", name, "--format", "csv", "-w", w).output for w in (ws, other)]
        assert ratios[0] == ratios[1] and len(ratios[0].splitlines()) == 9
