"""Secrets stay secret: a results database password is used to connect and nowhere else.

A PostgreSQL server of the test's own that wants passwords over TCP (scram-sha-256), a
login role with a password, and the real ``ccalib`` CLI: the password given in the
environment (``CCALIB_DB_URL``, ``PGPASSWORD``) or a ``.pgpass`` file reaches the database and
appears in no output, no file of the workspace (logs, reports, the MLflow store, artefacts),
no file of Ray's temp dir and no text column of the results database; a password on the
command line is warned about, and refused by ``ccalib submit``; the content keys and the
spec hash are the same with and without it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from pg_server import PgServer, pg_bin
from tiny_spec import SMALL_SPEC, TINY_SPEC

from service.store.urls import has_password, shown_url

PASSWORD = "Sx7-not-in-any-file-q9Z"  # noqa: S105 — the test's own role's password
ROLE = "ccalib_secret"


@pytest.fixture(scope="module")
def pg() -> Iterator[PgServer]:
    bindir = pg_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL binaries under /usr/lib/postgresql")
    server = PgServer(bindir, passwords=True)
    try:
        server.start()
        server.create_role(ROLE, PASSWORD)
        yield server
    finally:
        server.destroy()


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """The caller's environment without database, workspace or password settings of its own
    (RAY_TMPDIR stays: the test's own Ray temp dir), HOME a folder of the test's."""
    drop = ("CCALIB_DB_URL", "CCALIB_WORKSPACE", "MLFLOW_TRACKING_URI", "PGPASSWORD",
            "PGPASSFILE", "PGSERVICE", "PGUSER")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in drop}
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    return {**env, "HOME": str(home), **extra}


def _ccalib(tmp_path: Path, args: list[str], env: dict[str, str], timeout: float = 400) -> str:
    """``ccalib ARGS``; its stdout + stderr, the exit code asserted 0."""
    done = subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip
    said = done.stdout + done.stderr
    assert done.returncode == 0, said
    return said


def _files_holding(folder: Path, secret: bytes) -> list[str]:
    return [str(p) for p in folder.rglob("*") if p.is_file() and secret in p.read_bytes()]


def _text_columns_holding(url: str, secret: str) -> list[str]:
    """Every ``table.column`` of the database's own tables whose text holds ``secret``."""
    import psycopg
    from psycopg import sql

    found = []
    with psycopg.connect(url, password=PASSWORD) as conn:
        columns = conn.execute(
            "SELECT table_name, column_name FROM information_schema.columns"
            " WHERE table_schema = 'public'"
            " AND data_type IN ('text', 'character varying', 'character', 'json', 'jsonb')"
        ).fetchall()
        assert len(columns) > 20, columns  # the results schema is there
        for table, column in columns:
            n = conn.execute(
                sql.SQL("SELECT count(*) FROM {} WHERE strpos({}::text, %s) > 0").format(
                    sql.Identifier(table), sql.Identifier(column)
                ),
                [secret],
            ).fetchone()
            if n and n[0]:
                found.append(f"{table}.{column}")
    return found


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_a_password_reaches_the_database_and_nothing_else(
    pg: PgServer, tmp_path: Path, ray_tmpdir: Path
) -> None:
    from service.planner.plan import plan
    from service.spec.experiment import parse_spec

    bare = pg.create_database("secret_results", owner=ROLE)  # no password in it
    with_password = bare.replace(f"{ROLE}@", f"{ROLE}:{PASSWORD}@")
    spec_path = tmp_path / "tiny.yaml"
    spec_path.write_text(yaml.safe_dump(SMALL_SPEC))
    ws = tmp_path / "ws"
    run = ["run", str(spec_path), "-w", str(ws), "--no-progress", "--num-cpus", "2"]

    # 1. the whole URL in the environment
    first = _ccalib(tmp_path, run, _env(tmp_path, CCALIB_DB_URL=with_password))
    assert f"results database: {shown_url(with_password)}" in first, first
    assert f"{ROLE}:***@127.0.0.1" in first and "ran 4 jobs" in first, first
    # 2. a URL without a password, the password in PGPASSWORD (libpq reads it): the same
    # database, every job reused (the keys do not depend on the URL)
    second = _ccalib(tmp_path, [*run, "--db", bare], _env(tmp_path, PGPASSWORD=PASSWORD))
    assert "all reused" in second and f"results database: {bare}" in second, second
    assert "warning" not in second, second
    # 3. ... or in the password file libpq reads (~/.pgpass, mode 0600)
    env = _env(tmp_path)
    pgpass = Path(env["HOME"]) / ".pgpass"
    pgpass.write_text(f"127.0.0.1:{pg.port}:*:{ROLE}:{PASSWORD}\n")
    pgpass.chmod(0o600)
    status = _ccalib(tmp_path, ["status", "tiny", "-w", str(ws), "--db", bare], env)
    pgpass.unlink()  # the test's own file: the scan below looks at what ccalib wrote
    # 4. a password on the command line still works, with a warning
    warned = _ccalib(tmp_path, ["status", "tiny", "-w", str(ws), "--db", with_password],
                     _env(tmp_path))  # fmt: skip
    assert "warning: --db: a password on the command line" in " ".join(warned.split())

    for said in (first, second, status, warned):
        assert PASSWORD not in said, said
    assert ws.is_dir() and (ws / "logs").is_dir() and (ws / "reports").is_dir()
    assert _files_holding(ws, PASSWORD.encode()) == []
    assert _files_holding(ray_tmpdir, PASSWORD.encode()) == []
    assert _text_columns_holding(bare, PASSWORD) == []

    # the keys and the spec hash in the database are the spec's own, no URL in them
    import psycopg

    spec = parse_spec(SMALL_SPEC)
    with psycopg.connect(bare, password=PASSWORD) as conn:
        (spec_hash,) = conn.execute("SELECT spec_hash FROM experiments").fetchone() or (None,)
        keys = {k for (k,) in conn.execute("SELECT key FROM jobs").fetchall()}
    assert spec_hash == spec.spec_hash()
    assert keys == {j.key for j in plan(spec)}


def test_submit_refuses_a_password_in_its_entrypoint(tmp_path: Path) -> None:
    spec_path = tmp_path / "tiny.yaml"
    spec_path.write_text(yaml.safe_dump(TINY_SPEC))
    url = f"postgresql://{ROLE}:{PASSWORD}@dbhost/ccalib"
    for args, env in (
        (["--db", url], _env(tmp_path)),
        ([], _env(tmp_path, CCALIB_DB_URL=url)),
        (["--mlflow", f"http://me:{PASSWORD}@mlflow:5000"], _env(tmp_path)),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "service.cli", "submit", "tiny.yaml", "-w", str(tmp_path),
             "--address", "http://127.0.0.1:9", *args],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        said = " ".join((done.stdout + done.stderr).split())
        assert done.returncode == 2, said
        assert "would be stored in the Ray job's entrypoint" in said and ":***@" in said, said
        assert PASSWORD not in said


def test_urls_are_shown_with_the_password_masked() -> None:
    from service.cli.console import closing_lines
    from service.workspace import Workspace

    cases = {
        f"postgresql://u:{PASSWORD}@h:5432/db": "postgresql://u:***@h:5432/db",
        f"postgresql+psycopg://u:{PASSWORD}@h/db?sslmode=require": (
            "postgresql+psycopg://u:***@h/db?sslmode=require"
        ),
        f"postgresql://u@h/db?password={PASSWORD}": "postgresql://u@h/db?password=%2A%2A%2A",
        f"http://u:{PASSWORD}@mlflow:5000": "http://u:***@mlflow:5000",
        "postgresql://u@h/db": "postgresql://u@h/db",
        "sqlite:////tmp/x/results.db": "sqlite:////tmp/x/results.db",
        "./mlruns": "./mlruns",
    }
    for url, shown in cases.items():
        assert shown_url(url) == shown, url
        assert has_password(url) == (PASSWORD in url), url
    ws = Workspace.resolve("/tmp/w", f"postgresql://u:{PASSWORD}@h/db",
                           f"postgresql://m:{PASSWORD}@h/mlflow")  # fmt: skip
    summary = type("S", (), {"executed": {"train": 1}, "seconds": 1.0})()
    text = "\n".join([repr(ws), *closing_lines(summary, ws, Path("r.md"), Path("l.log"))])
    assert PASSWORD not in text and "postgresql://u:***@h/db" in text, text
    assert ws.db_url.endswith(f"u:{PASSWORD}@h/db")  # still the URL it connects with


def test_content_keys_do_not_depend_on_the_database_url(monkeypatch: pytest.MonkeyPatch) -> None:
    """Nothing of a workspace (database URL, password) enters a job's payload or key."""
    from service.planner.plan import plan
    from service.spec.experiment import parse_spec

    spec = parse_spec(TINY_SPEC)
    jobs = plan(spec)
    text = repr([(j.key, j.payload) for j in jobs])
    assert "postgresql" not in text and "sqlite" not in text
    for url in (f"postgresql://u:{PASSWORD}@h/db", "postgresql://u@h/db"):
        monkeypatch.setenv("CCALIB_DB_URL", url)
        again = parse_spec(TINY_SPEC)
        assert again.spec_hash() == spec.spec_hash()
        assert [j.key for j in plan(again)] == [j.key for j in jobs]
