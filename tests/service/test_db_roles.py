"""``ccalib db init-roles`` on a real PostgreSQL server of the test's own (passwords over TCP):
the owner role migrates the schema, the driver role writes rows but no DDL, and the read-only
role cannot write even with ccalib's query guard bypassed (a raw SQLAlchemy connection as that
role). ``ccalib query`` runs as the read-only role, under a time and a row limit."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pg_server import PgServer, pg_bin
from sqlalchemy import create_engine, text
from sqlalchemy.exc import ProgrammingError

from service.store.database import Store
from service.store.roles import DRIVER, OWNER, READER

pytestmark = pytest.mark.integration  # a PostgreSQL server of the test's own

ROOT = Path(__file__).resolve().parents[2]
PASSWORDS = {role: secrets.token_urlsafe(12) for role in (OWNER, DRIVER, READER)}


@pytest.fixture(scope="module")
def server() -> Iterator[PgServer]:
    bindir = pg_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL binaries under /usr/lib/postgresql")
    pg = PgServer(bindir, passwords=True)
    try:
        pg.start()
        pg.create_database("ccalib_roles")
        yield pg
    finally:
        pg.destroy()


def _url(server: PgServer, role: str) -> str:
    return f"postgresql://{role}@127.0.0.1:{server.port}/ccalib_roles"


def _ccalib(args: list[str], tmp_path: Path, password: str | None = None):  # noqa: ANN202
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PG", "CCALIB_"))}
    env["HOME"] = str(tmp_path)  # no ~/.pgpass of this machine's user
    if password is not None:
        env["PGPASSWORD"] = password
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=ROOT, env=env)  # fmt: skip


def test_roles_own_write_and_read_what_they_should(server: PgServer, tmp_path: Path) -> None:
    # the admin: postgres over the server's Unix socket (trusted), on the still empty database
    admin = f"postgresql://postgres@/ccalib_roles?host={server.data}&port={server.port}"
    proc = _ccalib(["db", "init-roles", "--db", admin], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert all(role in proc.stdout for role in (OWNER, DRIVER, READER))
    with create_engine(admin).begin() as conn:  # the admin sets the passwords (psql: \password)
        for role, password in PASSWORDS.items():
            conn.execute(text(f"ALTER ROLE {role} PASSWORD '{password}'"))

    # the owner migrates: the tables are its own, and reach the others by default privileges
    proc = _ccalib(["db", "upgrade", "--db", _url(server, OWNER)], tmp_path, PASSWORDS[OWNER])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with create_engine(admin).connect() as conn:
        owners = set(conn.execute(text("SELECT tableowner FROM pg_tables WHERE schemaname = "
                                       "'public'")).scalars())  # fmt: skip
    assert owners == {OWNER}

    def as_role(role: str):  # noqa: ANN202 — a raw connection: no ccalib guard in the way
        url = f"postgresql+psycopg://{role}:{PASSWORDS[role]}@127.0.0.1:{server.port}/ccalib_roles"
        return create_engine(url)

    # the driver: rows through the store (a real write, sequence included), no DDL
    driver_url = (
        f"postgresql+psycopg://{DRIVER}:{PASSWORDS[DRIVER]}@127.0.0.1:{server.port}/ccalib_roles"
    )
    with Store(driver_url) as store:
        assert store.register_experiment("roles", {"name": "roles"}, "h") > 0
    for ddl in ("CREATE TABLE intruder (x int)", "DROP TABLE jobs", "TRUNCATE experiments",
                "ALTER TABLE jobs ADD COLUMN x int"):  # fmt: skip
        with (
            pytest.raises(ProgrammingError, match="permission denied|must be owner"),
            as_role(DRIVER).begin() as conn,
        ):
            conn.execute(text(ddl))

    # the reader, guard bypassed: read-write session asked for, every write still refused
    with as_role(READER).connect() as conn:
        assert conn.execute(text("SHOW statement_timeout")).scalar() == "1min"
        assert conn.execute(text("SELECT count(*) FROM experiments")).scalar() == 1
    writes = ("INSERT INTO experiments (name, spec, spec_hash, status, created_at, updated_at) "
              "SELECT name || '2', spec, spec_hash, status, created_at, updated_at FROM experiments",
              "UPDATE experiments SET name = 'x'", "DELETE FROM experiments",
              "CREATE TABLE intruder (x int)", "DROP TABLE jobs")  # fmt: skip
    with as_role(READER).connect() as conn:
        conn.execute(text("SET SESSION CHARACTERISTICS AS TRANSACTION READ WRITE"))
        conn.commit()  # from here on its transactions are read-write: only grants stand
        for write in writes:
            assert conn.execute(text("SHOW transaction_read_only")).scalar() == "off"
            with pytest.raises(ProgrammingError, match="permission denied|must be owner"):
                conn.execute(text(write))
            conn.rollback()

    # ccalib query on the driver's connection runs as the reader, within its limits
    query = ["query", "--db", _url(server, DRIVER), "--format", "csv"]
    proc = _ccalib([*query, "SELECT current_user AS u"], tmp_path, PASSWORDS[DRIVER])
    assert proc.returncode == 0 and proc.stdout.split() == ["u", READER], proc.stderr
    proc = _ccalib([*query, "--max-rows", "3", "SELECT generate_series(1, 10) AS n"], tmp_path,
                   PASSWORDS[DRIVER])  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.split() == ["n", "1", "2", "3"], proc.stderr
    assert "more than 3 rows" in proc.stderr and "--max-rows" in proc.stderr
    proc = _ccalib([*query, "--timeout", "0.5", "SELECT pg_sleep(5)"], tmp_path,
                   PASSWORDS[DRIVER])  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and "time limit of 0.5 s" in lines[0]


def test_init_roles_refuses_sqlite_and_writes_nothing(tmp_path: Path) -> None:
    db = tmp_path / "results.db"
    proc = _ccalib(["db", "init-roles", "--db", f"sqlite:///{db}"], tmp_path)
    assert proc.returncode == 2 and "need PostgreSQL, not sqlite" in proc.stderr
    assert not db.exists()
