"""ccalib: conformal calibration experiments on Ray, results in SQL and MLflow.

Exit codes: 0 success, 2 invalid input (nothing written), 1 a runtime failure, 130 / 143
stopped by Ctrl-C / SIGTERM (the jobs in flight go back to the queue).
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from service import stopping
from service.cli.bundle import export, import_
from service.cli.calibrate import calibrate
from service.cli.common import (
    Db,
    Mlflow,
    NumCpus,
    RayAddress,
    Workspace_,
    exit_if_database_away,
    exit_if_refused,
    experiment_or_exit,
    fail,
    open_workspace,
    spec_or_exit,
)
from service.cli.console import (
    Format,
    closing_lines,
    comparison_table,
    emit,
    err,
    out,
    print_report,
)
from service.cli.logs import routed_output
from service.cli.plan import plan
from service.spec.experiment import SpecError

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)
db_app = typer.Typer(help="Results database maintenance.", no_args_is_help=True)
app.add_typer(db_app, name="db")


def _execute(specs, ws, ray_address: str | None, num_cpus: int | None, progress: bool) -> int:  # noqa: ANN001
    """Run ``specs`` one after another in one driver and one Ray, printing each report; the
    exit code is 1 when any experiment has a failed job, 128 + N when signal N stopped it."""
    from service.ray_auth import RayAuthError, check_client_token, token_auth_enabled
    from service.scheduler import init_ray, ray_target
    from service.tracking.access import TrackingAccessError, check_access, refusals_as_errors

    try:  # a cluster address that cannot be joined is refused before anything is written
        target, _ = ray_target(ray_address)
        token_auth_enabled()  # so is a RAY_AUTH_MODE Ray does not know (ValueError)
    except ValueError as exc:
        raise fail(str(exc), 2) from None
    if target is not None:  # so is a token missing on this machine (RayAuthError)
        check_client_token(target)
    # Ctrl-C and SIGTERM (`kill`; `ray job stop` sends it, then SIGKILL after 3 s) ask the
    # driver to stop; it hands its in-flight jobs back at the next safe point (service.stopping)
    with stopping.on_signals() as handlers:
        # third-party output: the log file only (none kept when Ray or MLflow refuses ccalib)
        refused = (RayAuthError, TrackingAccessError)
        with (
            routed_output(ws.logs, (out, err), discard_on=refused) as log,
            refusals_as_errors(ws.mlflow_uri),  # a tracking server's 401 / 403: one line
        ):
            check_access(ws.mlflow_uri)  # a server's credentials, before anything is written
            store = ws.store()
            # every path is absolute from here on; a Ray job's working dir (the cwd) can be
            # cleaned up under a long-running driver, so the driver works from its workspace
            os.chdir(ws.root)
            tracker = ws.tracker()
            # a cluster that refuses the token: RayAuthError, one line (exit_if_refused)
            out.print(init_ray(ray_address, num_cpus=num_cpus), markup=False, highlight=False)
            handlers.take_back()  # ray.init replaced the SIGTERM handler with its own
            try:
                code = _run_each(specs, ws, store, tracker, log, progress)
            except KeyboardInterrupt as stop:
                by = stopping.requested() or signal.SIGINT  # an interrupt no signal asked for
                err.print(f"stopped by {by.name}: {_stop_message(stop)}", markup=False)
                return 128 + by.value
        late = stopping.requested()  # came after the last job, while the driver closed down
    if late is not None:
        err.print(f"stopped by {late.name} after the run had finished", markup=False)
        return 128 + late.value
    return code


def _stop_message(stop: KeyboardInterrupt) -> str:
    """What became of the jobs in flight when ``stop`` ended the run, and how to continue."""
    from service.scheduler import RunStopped

    resume = "the same `ccalib run` (or `ccalib resume NAME`) continues"
    if isinstance(stop, RunStopped) and not stop.handed_back:
        return (
            "the results database could not be reached, so the jobs in flight stay claimed "
            "until a `ccalib run` on this host starts or their leases lapse "
            f"({stop.lease_s:.0f} s); every finished job is kept; {resume}"
        )
    return f"the jobs in flight went back to the queue and every finished job is kept; {resume}"


def _run_each(specs, ws, store, tracker, log: Path, progress: bool) -> int:  # noqa: ANN001
    """Each spec's run and report, in order; 1 when any experiment has a failed job."""
    from service.cli.progress import ProgressDisplay
    from service.report.data import build_report
    from service.scheduler import Driver
    from service.store.reads import job_failures

    code = 0
    for spec in specs:
        stopping.check()  # a stop asked for while the last spec's report was written
        with exit_if_database_away(spec.name):
            with ProgressDisplay(out, enabled=progress) as display:
                driver = Driver(store, ws.artefacts(), tracker, on_progress=display.update)
                summary = driver.run(spec)
            rep = build_report(store, spec.name, ws.artefacts())
            folder = _write_report(ws, rep, ws.reports)
        print_report(rep)
        for kind, key, error in job_failures(store, summary.experiment_id):
            err.print(f"{kind} job {key[:12]}: {error}", markup=False)
        for line in closing_lines(summary, ws, folder / "report.md", log):
            out.print(line, markup=False, highlight=False)
        code = max(code, 0 if summary.ok else 1)
    deduplicate_workspace(ws)
    return code


def deduplicate_workspace(ws) -> None:  # noqa: ANN001
    """Store each artefact of the workspace once (:mod:`service.store.dedupe`); a file
    system that refuses is logged to the run's log file, never fatal."""
    import logging

    from service.store.dedupe import deduplicate

    try:
        done = deduplicate(ws.root)
    except OSError as exc:
        logging.getLogger("ccalib.workspace").warning("artefacts not de-duplicated: %s", exc)
        return
    logging.getLogger("ccalib.workspace").info(
        "artefacts: %d bytes stored, %d before de-duplication", done.after, done.before
    )


def _write_report(ws, rep, reports_dir: Path) -> Path:  # noqa: ANN001
    """Write and record the report, then log it to MLflow as the experiment's report run."""
    from service.report.record import write_report

    folder = write_report(ws.store(), rep, reports_dir)
    ws.tracker().log_report(rep.experiment_id, rep.spec, rep.headline(), folder)
    return folder


@app.command()
def run(
    spec_paths: Annotated[
        list[Path], typer.Argument(metavar="SPEC.yaml", help="Experiment spec(s)")
    ],
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    ray_address: RayAddress = None,
    num_cpus: NumCpus = None,
    progress: Annotated[bool, typer.Option(help="Live progress display")] = True,
) -> None:
    """Run experiments one after another (finished jobs are reused), printing each report.

    Several specs share one driver and one Ray, so the imports and Ray start once."""
    specs = [spec_or_exit(path) for path in spec_paths]  # all validated before anything is written
    names = [spec.name for spec in specs]
    twice = next((n for n in names if names.count(n) > 1), None)
    if twice is not None:  # one name is one experiment: the second would replace the first's jobs
        paths = ", ".join(str(p) for p, n in zip(spec_paths, names, strict=True) if n == twice)
        raise fail(
            f"two specs are named {twice!r} ({paths}); each experiment needs its own name", 2
        )
    with (
        exit_if_database_away(specs[0].name),
        open_workspace(workspace, db, mlflow) as ws,
        exit_if_refused(),
    ):
        code = _execute(specs, ws, ray_address, num_cpus, progress)
    raise typer.Exit(code)


SUBMIT_EXCLUDES = [".venv", ".git", "ccalib-workspace", "benchmarks/.cache", "**/__pycache__",
                   "*.db", "mlruns", "mlartifacts"]  # fmt: skip


@app.command()
def submit(
    spec_path: Annotated[Path, typer.Argument(metavar="SPEC.yaml", help="Experiment spec")],
    address: Annotated[
        str,
        typer.Option(
            help="Ray dashboard address, e.g. http://HEAD:8265", envvar="RAY_API_SERVER_ADDRESS"
        ),
    ] = "http://127.0.0.1:8265",
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    working_dir: Annotated[Path, typer.Option(help="Uploaded as the job's working dir")] = Path(
        "."
    ),
) -> None:
    """Submit an experiment as a Ray job (like `ray job submit --working-dir . -- ccalib run`)."""
    from ray.job_submission import JobSubmissionClient

    spec_or_exit(spec_path)  # a bad spec is refused here, before anything reaches the cluster
    try:
        rel = spec_path.resolve().relative_to(working_dir.resolve())
    except ValueError:
        raise fail(
            f"SPEC.yaml: {spec_path} is not inside the working dir {working_dir}", 2
        ) from None
    from service.store.urls import has_password, shown_url

    for flag, value in (("--db", db), ("--mlflow", mlflow)):
        if value is not None and has_password(value):  # the entrypoint is no place for it
            raise fail(
                f"{flag} {shown_url(value)}: a password here would be stored in the Ray job's "
                "entrypoint (shown by `ray job list` and the dashboard); give the URL without "
                "it and the password in the head node's environment or password file "
                "(PostgreSQL: ~/.pgpass or PGPASSWORD; an MLflow server: "
                "MLFLOW_TRACKING_PASSWORD)", 2
            )  # fmt: skip
    entry = ["ccalib", "run", rel.as_posix(), "--no-progress"]
    if workspace is None:
        err.print("note: no --workspace: artefacts go to the job's (temporary) working dir on the "
                  "head node; give a path on the head or on shared storage", markup=False)  # fmt: skip
    else:
        workspace = workspace.resolve()
    for flag, value in (("--workspace", workspace), ("--db", db), ("--mlflow", mlflow)):
        if value is not None:
            entry += [flag, str(value)]
    from service import ray_auth

    try:
        ray_auth.token_auth_enabled()
    except ValueError as exc:  # a RAY_AUTH_MODE Ray does not know: its own message names it
        raise fail(str(exc), 2) from None
    if (unreadable := ray_auth.token_file_warning()) is not None:
        err.print(f"warning: {unreadable}", markup=False, highlight=False)
    job_id = None
    deadline = time.monotonic() + 90
    while job_id is None:
        try:  # Ray's client sends this machine's token (RAY_AUTH_TOKEN[_PATH], ~/.ray/auth_token)
            ray_auth.check_client_token(address)
            job_id = JobSubmissionClient(address).submit_job(
                entrypoint=" ".join(shlex.quote(x) for x in entry),
                runtime_env={"working_dir": str(working_dir), "excludes": SUBMIT_EXCLUDES},
            )
        except ray_auth.RayAuthError as exc:
            raise fail(f"error: {exc}", 1) from None
        except Exception as exc:  # noqa: BLE001 — any connection or submission error
            if ray_auth.is_auth_error(exc):
                raise fail(f"error: {ray_auth.refused(address, exc)}", 1) from None
            # a head node that just started has no job agent yet: wait for it a little
            if "No available agent" in str(exc) and time.monotonic() < deadline:
                time.sleep(2)
                continue
            why = " ".join(str(exc).split())  # one line
            raise fail(f"--address {address}: cannot submit the job: {why}", 1) from None
    if (open_to_all := ray_auth.disabled_warning(f"the cluster at {address}")) is not None:
        err.print(f"warning: {open_to_all}", markup=False, highlight=False)
    out.print(f"submitted Ray job {job_id}", markup=False)
    out.print(f"follow its logs:  ray job logs --follow {job_id} --address {address}", markup=False)
    out.print(f"its status:       ray job status {job_id} --address {address}", markup=False)


@app.command()
def resume(
    experiment: str,
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    ray_address: RayAddress = None,
    num_cpus: NumCpus = None,
    retry_failed: Annotated[bool, typer.Option(help="Retry failed and blocked jobs")] = False,
    progress: Annotated[bool, typer.Option(help="Live progress display")] = True,
) -> None:
    """Continue an experiment from the database: finished jobs are never redone."""
    from service.spec.experiment import ExperimentSpec

    with exit_if_database_away(experiment), open_workspace(workspace, db, mlflow) as ws:
        store = ws.store()
        exp = experiment_or_exit(store, experiment, ws.db_url)
        if retry_failed:
            store.unblock(exp.id)
        spec = ExperimentSpec.model_validate(exp.spec)
        spec.imported_models()  # model files are read before the driver leaves the cwd
        with exit_if_refused():
            code = _execute([spec], ws, ray_address, num_cpus, progress)
    raise typer.Exit(code)


@app.command()
def status(
    experiment: Annotated[str | None, typer.Argument()] = None,
    workspace: Workspace_ = None,
    db: Db = None,
) -> None:
    """Jobs done / running / pending / failed per kind, for one or every experiment."""
    from service.cli.progress import status_table

    with open_workspace(workspace, db, None) as ws:
        store = ws.store()
        if experiment is not None:
            exps = [experiment_or_exit(store, experiment, ws.db_url)]
        else:
            exps = store.experiments()
        if not exps:
            out.print(f"no experiments in {ws.db_shown}", markup=False)
        for e in exps:
            out.print(status_table(e.name, e.status, store.status_counts(e.id)))


@app.command()
def report(
    experiments: Annotated[list[str], typer.Argument(help="One or more experiment names")],
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="Report folder")] = None,
) -> None:
    """Print an experiment's report and write it (Markdown, CSV, figures) and log it to MLflow."""
    from service.report.data import build_report
    from service.report.files import write_comparison

    with open_workspace(workspace, db, mlflow) as ws:
        store = ws.store()
        for name in experiments:  # every name is checked before anything is written
            experiment_or_exit(store, name, ws.db_url)
        reports = []
        for name in experiments:
            rep = build_report(store, name, ws.artefacts())
            folder = _write_report(ws, rep, out_dir or ws.reports)
            print_report(rep)
            out.print(f"report: {folder / 'report.md'}", markup=False)
            reports.append(rep)
        if len(reports) > 1:
            table, path = write_comparison(reports, out_dir or ws.reports)
            out.print(comparison_table(table))
            out.print(f"comparison: {path}", markup=False)


@app.command()
def ratios(
    experiment: str,
    fmt: Annotated[Format, typer.Option("--format", help="Output format")] = Format.table,
    workspace: Workspace_ = None,
    db: Db = None,
) -> None:
    """The per-seed improvement ratios of an experiment."""
    from service.store.reads import ratios_frame

    with open_workspace(workspace, db, None) as ws:
        store = ws.store()
        exp = experiment_or_exit(store, experiment, ws.db_url)
        emit(ratios_frame(store, exp.id), fmt, f"{experiment}: per-seed improvement ratios")


@app.command()
def query(
    sql: Annotated[str, typer.Argument(help="A read-only SQL statement")],
    fmt: Annotated[Format, typer.Option("--format", help="Output format")] = Format.table,
    workspace: Workspace_ = None,
    db: Db = None,
    timeout: Annotated[
        float, typer.Option(min=0.001, help="Seconds before the database cancels the query")
    ] = 60.0,
    max_rows: Annotated[int, typer.Option(min=1, help="Rows shown at most")] = 100_000,
) -> None:
    """Run a read-only SQL query against the results database (writes are refused)."""
    from service.store.user_sql import Limits, QueryTimeout, ReadOnlyError, run_query

    ws = open_workspace(workspace, db, None)
    try:
        df = run_query(ws.db_url, sql, Limits(timeout_s=timeout, max_rows=max_rows))
    except ReadOnlyError as exc:
        raise fail(str(exc), 2) from None
    except QueryTimeout as exc:
        raise fail(f"error: {exc}", 1) from None
    if df.attrs.get("truncated"):
        err.print(f"warning: the query returned more than {max_rows} rows: only the first "
                  f"{max_rows} are shown (--max-rows)", markup=False, highlight=False)  # fmt: skip
    emit(df, fmt, None)


@app.command()
def sweep(
    sweep_path: Annotated[Path, typer.Argument(metavar="SWEEP.yaml", help="Sweep spec")],
    workspace: Workspace_ = None,
    db: Db = None,
    mlflow: Mlflow = None,
    ray_address: RayAddress = None,
) -> None:
    """Ray Tune over calibration hyperparameters on an experiment's trained agents."""
    import logging

    from service.ray_auth import RayAuthError
    from service.store.database import sqlite_database
    from service.sweeps.report import build_sweep_report, write_sweep_report
    from service.sweeps.run import run_sweep
    from service.sweeps.spec import load_sweep
    from service.sweeps.table import sweep_table
    from service.tracking.access import TrackingAccessError, check_access, refusals_as_errors

    try:  # exit 0 when every trial is done, 2 for an invalid sweep (nothing written), else 1
        spec = load_sweep(sweep_path)
        ws = open_workspace(workspace, db, mlflow)
        db_file = sqlite_database(ws.db_url)
        if db_file and not Path(db_file).exists():  # nothing to sweep over: write nothing
            why = f"no results database at {db_file}: run the experiment first"
            raise SpecError([("experiment", why)], str(sweep_path))
        refused = (SpecError, RayAuthError, TrackingAccessError)
        with (
            ws,
            routed_output(ws.logs, (out, err), discard_on=refused) as log,
            refusals_as_errors(ws.mlflow_uri),
        ):
            check_access(ws.mlflow_uri)
            result = run_sweep(spec, ws, ray_address)
            folder = write_sweep_report(build_sweep_report(ws.store(), spec.name), ws.reports)
    except SpecError as exc:
        raise fail(str(exc), 2) from None
    except (RayAuthError, TrackingAccessError) as exc:  # Ray or MLflow refused: one line
        raise fail(f"error: {exc}", 1) from None
    except Exception as exc:  # noqa: BLE001 — any runtime failure is exit 1
        logging.getLogger("ccalib.sweep").exception("sweep failed")
        raise fail(f"sweep failed: {type(exc).__name__}: {exc}", 1) from None
    out.print(sweep_table(result, spec))
    how = f" ({'restored' if result.restored else 'fresh'} Tune run)"
    out.print(f"{len(result.trials)} trials: ran {result.executed}"
              f"{how if result.executed or result.restored else ''}, {result.skipped} already "
              f"done; {result.seconds:.0f} s", markup=False)  # fmt: skip
    out.print(f"results database: {ws.db_shown} (tables sweeps, sweep_trials)", markup=False)
    out.print(f"report: {folder / 'report.md'}\nlog:    {log}", markup=False)
    raise typer.Exit(0 if result.ok else 1)


@app.command()
def ui(
    workspace: Workspace_ = None,
    mlflow: Mlflow = None,
    port: Annotated[int, typer.Option(min=1, max=65535, help="Port on 127.0.0.1")] = 5000,
) -> None:
    """Start the MLflow UI on 127.0.0.1 for the workspace's tracking store (Ctrl-C stops it)."""
    ws = open_workspace(workspace, None, mlflow)
    if ws.mlflow_uri.startswith("http"):
        out.print(f"the tracking server {ws.mlflow_shown} serves its own UI", markup=False)
        raise typer.Exit(0)
    # the store's URI (it may hold a password) travels in the environment, not on the server's
    # command line (MLflow reads MLFLOW_BACKEND_STORE_URI for --backend-store-uri)
    cmd = [
        sys.executable,
        "-m",
        "mlflow",
        "ui",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    if ws.embedded_mlflow:
        cmd += ["--default-artifact-root", ws.mlflow_artifacts.as_uri()]
    out.print(f"MLflow UI on http://127.0.0.1:{port} (store {ws.mlflow_shown})", markup=False)
    from service.tracking.tracker import ui_links  # each experiment on its training-runs view

    for name, url in ui_links(ws.mlflow_uri, f"http://127.0.0.1:{port}"):
        out.print(f"  {name}: {url}", markup=False)
    server = subprocess.Popen(cmd, env=ui_environment(ws.mlflow_uri))
    # stopping `ccalib ui` (Ctrl-C or SIGTERM) stops the server it started
    signal.signal(signal.SIGTERM, lambda *_: server.terminate())
    try:
        code = server.wait()
    except KeyboardInterrupt:
        server.terminate()
        code = server.wait()
    raise typer.Exit(code)


JOB_EXECUTION = "MLFLOW_SERVER_ENABLE_JOB_EXECUTION"


def ui_environment(store_uri: str) -> dict[str, str]:
    """The environment of the MLflow server ``ccalib ui`` starts: the store's URI (it may hold
    a password) in MLFLOW_BACKEND_STORE_URI, not on the command line; and, unless the caller
    sets it, MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false. MLflow's server jobs (GenAI scorers,
    prompt optimisation) are nothing ccalib uses, and enabled they are a runner and eight
    polling job-queue consumers next to the UI (docs/deploy.md: about one CPU core, idle)."""
    return {JOB_EXECUTION: "false", **os.environ, "MLFLOW_BACKEND_STORE_URI": store_uri}


@db_app.command("init-roles")
def db_init_roles(workspace: Workspace_ = None, db: Db = None) -> None:
    """Create the PostgreSQL roles ccalib_owner (migrations), ccalib_driver (rows) and
    ccalib_reader (SELECT only, used by `ccalib query`); run as the database's admin."""
    from service.store.roles import RolesError, init_roles

    ws = open_workspace(workspace, db, None)
    try:
        lines = init_roles(ws.db_url)
    except RolesError as exc:
        code = 2 if "need PostgreSQL" in str(exc) else 1
        raise fail(f"--db {ws.db_shown}: {exc}", code) from None
    for line in lines:
        out.print(line, markup=False, highlight=False)
    out.print("set each role's password as the admin (psql: \\password ROLE); then give "
              "--db postgresql://ROLE@HOST/DB with the password in ~/.pgpass", markup=False,
              highlight=False)  # fmt: skip


@db_app.command("upgrade")
def db_upgrade(workspace: Workspace_ = None, db: Db = None) -> None:
    """Create or migrate the results database schema to the latest revision."""
    from service.store.database import current_revision, make_engine, upgrade

    ws = open_workspace(workspace, db, None)
    ws.root.mkdir(parents=True, exist_ok=True)
    engine = make_engine(ws.db_url)
    try:
        before = current_revision(engine)
        upgrade(engine)
        after = current_revision(engine)
    finally:
        engine.dispose()
    out.print(f"{ws.db_shown}: {before or 'empty'} -> {after}", markup=False)


@app.command()
def schema(
    sweep: Annotated[bool, typer.Option("--sweep", help="The sweep spec's schema")] = False,
    out_file: Annotated[Path | None, typer.Option("--out", help="Write it to this file")] = None,
) -> None:
    """Print the experiment spec's JSON Schema for editors (--sweep: the sweep spec's)."""
    from service.cli.schema import emit_schema

    emit_schema(sweep, out_file)  # an unwritable FILE: SpecError, exit 2 in main()


app.command("plan")(plan)


app.command("calibrate")(calibrate)


app.command("export")(export)
app.command("import")(import_)


def main() -> None:
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    try:
        app()
    except SpecError as exc:  # pragma: no cover — specs are checked in the commands
        err.print(str(exc), markup=False)
        sys.exit(2)


if __name__ == "__main__":
    main()
