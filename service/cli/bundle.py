"""``ccalib export`` and ``ccalib import``: experiments as a bundle that travels between
results databases and machines (docs/store.md#bundles)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from service.cli.common import (
    Db,
    Mlflow,
    Workspace_,
    exit_if_database_away,
    exit_if_refused,
    fail,
    open_workspace,
)
from service.cli.console import err, out


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def export(
    experiments: Annotated[
        list[str], typer.Argument(metavar="EXPERIMENT...", help="Experiment names")
    ],
    out_path: Annotated[
        Path,
        typer.Option("--out", help="The bundle: a new directory, or a .tar / .tar.gz file"),
    ],
    workspace: Workspace_ = None,
    db: Db = None,
) -> None:
    """Write experiments (their jobs, results, agents as inference weights, calibrators) to a
    bundle that `ccalib import` loads into any results database."""
    import ccalib
    from service.store.bundle import BundleError, write_bundle
    from service.store.transfer import export_files

    if out_path.exists():
        raise fail(f"--out {out_path}: exists; give a new path", 2)
    with exit_if_database_away(experiments[0]), open_workspace(workspace, db, None) as ws:
        try:
            got = export_files(ws.store(), ws.artefacts(), experiments, {
                "ccalib_version": ccalib.__version__,
                "semantics_version": ccalib.SEMANTICS_VERSION,
            })  # fmt: skip
        except BundleError as exc:
            raise fail(f"error: {exc}; nothing written", 2) from None
        except (FileNotFoundError, ValueError) as exc:  # an artefact the workspace lacks
            raise fail(f"error: {ws.root}: {exc}; nothing written", 1) from None
        manifest = write_bundle(out_path, got.manifest, got.files)
    jobs = len(manifest["jobs"])
    out.print(
        f"exported {', '.join(sorted(experiments))}: {jobs} jobs, {len(manifest['files'])} files "
        f"to {out_path} ({_mb(_size(out_path))})",
        markup=False, highlight=False,
    )  # fmt: skip
    if got.agents:
        out.print(
            f"agents: {got.agents} as inference weights, {_mb(got.agent_bytes)} "
            f"({_mb(got.source_agent_bytes)} in the workspace)",
            markup=False, highlight=False,
        )  # fmt: skip


def import_(
    bundle_path: Annotated[
        Path, typer.Argument(metavar="BUNDLE", help="A bundle directory or archive")
    ],
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    track: Annotated[
        bool, typer.Option(help="Log the imported jobs to MLflow (else the next run does)")
    ] = True,
) -> None:
    """Load a bundle into a results database (SQLite or PostgreSQL) and its workspace: every
    file's hash is checked first; jobs done there are left alone; any conflict refuses the
    whole bundle (exit 2) with nothing written. The imported jobs are then logged to MLflow."""
    from service.store.bundle import BundleError, read_bundle
    from service.store.transfer import import_bundle

    try:
        bundle = read_bundle(bundle_path)
    except BundleError as exc:
        raise fail(f"error: {bundle_path}: {exc}; nothing written", 2) from None
    with (
        exit_if_database_away(str(bundle_path)),
        open_workspace(workspace, db, mlflow) as ws,
        exit_if_refused(),
    ):
        if track:  # a tracking server's credentials, before anything is written
            from service.tracking.access import check_access

            check_access(ws.mlflow_uri)
        try:
            done = import_bundle(ws.store(), ws.artefacts(), bundle)
        except BundleError as exc:
            raise fail(f"error: {bundle_path}: {exc}; nothing written", 2) from None
        parts = [f"{len(done.experiments_new)} experiment(s) new"]
        if done.experiments_known:
            parts.append(f"{len(done.experiments_known)} known")
        out.print(
            f"imported {bundle_path} into {ws.db_shown}: {', '.join(parts)}; jobs: "
            f"{done.jobs_new} new, {done.jobs_filled} completed, {done.jobs_left} left as they "
            f"were; {done.files} artefact files written",
            markup=False, highlight=False,
        )  # fmt: skip
        names = sorted(done.experiments_new + done.experiments_known)
        if track and names:
            _track(ws, names)
        from service.store.dedupe import deduplicate

        linked = deduplicate(ws.root)
        out.print(f"workspace: artefacts {_mb(linked.after)} stored once by content "
                  f"({_mb(linked.before)} before)", markup=False, highlight=False)  # fmt: skip


def _track(ws, names: list[str]) -> None:  # noqa: ANN001
    """Log every done job of experiments ``names`` that MLflow does not hold yet, parents
    first (what a run's catch-up does); a spec this ccalib cannot read is left to the next
    `ccalib resume`, with a warning."""
    from service.cli.logs import routed_output
    from service.spec.experiment import ExperimentSpec
    from service.store.database import DONE
    from service.tracking.access import refusals_as_errors

    store = ws.store()
    logged = 0
    order = {"train": 0, "calibrate": 1, "evaluate": 2}  # parents first
    with routed_output(ws.logs, (out, err)), refusals_as_errors(ws.mlflow_uri):
        tracker = ws.tracker()
        for name in names:
            exp = store.experiment(name)
            try:
                spec = ExperimentSpec.model_validate(exp.spec)
            except Exception as exc:  # noqa: BLE001 — the rows are in; MLflow can wait
                err.print(f"warning: {name}: not logged to MLflow ({type(exc).__name__}); "
                          f"`ccalib resume {name}` logs it", markup=False)  # fmt: skip
                continue
            done = [j for j in store.jobs(exp.id) if j.status == DONE]
            for job in sorted(done, key=lambda j: (order[j.kind], j.key)):
                logged += tracker.log_job(exp.id, spec, job.key) is not None
    out.print(f"MLflow: {logged} runs logged to {ws.mlflow_shown} (browse: ccalib ui)",
              markup=False, highlight=False)  # fmt: skip
