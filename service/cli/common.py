"""What every ``ccalib`` command shares: the workspace, database, MLflow and Ray options, and
the exits (2 for invalid input, 1 for a runtime failure) with a message instead of a traceback.
Commands defined in their own modules (``service/cli_*.py``) take their options from here.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from service.cli.console import err
from service.spec.experiment import SpecError, load_spec

Workspace_ = Annotated[
    Path | None,
    typer.Option(
        "--workspace",
        "-w",
        help="Workspace folder [default: ./ccalib-workspace]",
        envvar="CCALIB_WORKSPACE",
        show_default=False,
    ),
]
Db = Annotated[
    str | None,
    typer.Option(
        "--db",
        help="Results database URL [default: <workspace>/results.db]",
        envvar="CCALIB_DB_URL",
        show_default=False,
    ),
]
Mlflow = Annotated[
    str | None,
    typer.Option(
        "--mlflow",
        help="MLflow tracking URI [default: <workspace>/mlflow.db]",
        envvar="MLFLOW_TRACKING_URI",
        show_default=False,
    ),
]
RayAddress = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        help="Ray cluster address [default: a local Ray]",
        envvar="RAY_ADDRESS",
        show_default=False,
    ),
]

# a number of CPUs is at least 1 (typer: `--num-cpus 0` exits 2, naming the option and range)
NumCpus = Annotated[int | None, typer.Option(min=1, help="CPUs of the local Ray")]


def fail(message: str, code: int) -> typer.Exit:
    err.print(message, markup=False, highlight=False)
    return typer.Exit(code)


@contextmanager
def exit_if_database_away(name: str) -> Iterator[None]:
    """Exit 1 with a clear message, not a traceback, when the results database stays away
    (docs/architecture.md#when-the-database-goes-away); finished jobs are kept."""
    from service.store.retry import DatabaseUnavailable, is_transient, summary

    try:
        yield
    except Exception as exc:
        if isinstance(exc, DatabaseUnavailable):
            why = str(exc)
        elif is_transient(exc):
            why = f"the results database is unreachable: {summary(exc)}"
        else:
            raise
        raise fail(
            f"error: {why}\nexperiment {name!r} stopped; every job recorded so far is kept: "
            f"run `ccalib resume {name}` once the database is back",
            1,
        ) from None


@contextmanager
def exit_if_refused() -> Iterator[None]:
    """Exit 1 with one line, not a traceback, when a Ray cluster refuses this client's token
    or there is none (:class:`service.ray_auth.RayAuthError`), or an MLflow tracking server
    refuses the user (:class:`service.tracking.access.TrackingAccessError`)."""
    from service.ray_auth import RayAuthError
    from service.tracking.access import TrackingAccessError

    try:
        yield
    except (RayAuthError, TrackingAccessError) as exc:
        raise fail(f"error: {exc}", 1) from None


PASSWORD_ON_COMMAND_LINE = (
    "a password on the command line is readable by every user of this machine (ps, "
    "/proc) and in Ray's job list: give the URL without it and the password in the "
    "environment or a password file (PostgreSQL: PGPASSWORD or ~/.pgpass, which libpq reads; "
    "an MLflow server: MLFLOW_TRACKING_PASSWORD), or the whole URL in {env}"
)


def warn_password_on_command_line(option: str, value: str | None, env: str) -> None:
    """A warning on stderr when ``option`` (a URL) carries a password and did not come from
    the environment variable ``env`` (so: from the command line)."""
    from service.store.urls import has_password

    if has_password(value) and value != os.environ.get(env):
        err.print(f"warning: {option}: " + PASSWORD_ON_COMMAND_LINE.format(env=env),
                  markup=False, highlight=False)  # fmt: skip


def open_workspace(workspace: Path | None, db: str | None, mlflow: str | None):  # noqa: ANN202
    from service.workspace import Workspace

    warn_password_on_command_line("--db", db, "CCALIB_DB_URL")
    warn_password_on_command_line("--mlflow", mlflow, "MLFLOW_TRACKING_URI")
    return Workspace.resolve(workspace, db, mlflow)


def experiment_or_exit(store, name: str, db_url: str):  # noqa: ANN001, ANN202
    """The experiment row named ``name``, or exit 2 saying it is not in the database."""
    exp = store.experiment(name)
    if exp is None:
        from service.store.urls import shown_url

        raise fail(f"no experiment named {name!r} in {shown_url(db_url)}", 2)
    return exp


def spec_or_exit(path: Path):  # noqa: ANN202
    try:
        return load_spec(path)
    except SpecError as exc:
        raise fail(str(exc), 2) from None
