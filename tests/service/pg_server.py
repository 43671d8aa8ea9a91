"""A throw-away PostgreSQL server of a test's own, on loopback, that the test may stop and start.

Never the server CI starts (``CCALIB_TEST_POSTGRES_URL``): its own data directory under /tmp,
its own port (a free-port probe; another on the first start if that one was taken meanwhile),
always stopped and removed at the end. As root, the server
runs as the ``postgres`` user (``initdb`` refuses root), like ``.ci/run`` does. With
``passwords=True`` a TCP connection needs its role's password (``scram-sha-256``); the test's
own set-up connects over the server's Unix socket (trusted) either way.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from procs import free_port


def pg_bin() -> Path | None:
    """The newest installed PostgreSQL's bin folder (Debian layout), or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=_version)
    return Path(found[-1]).parent if found else None


def _version(path: str) -> tuple[int, ...]:
    part = Path(path).parts[-3]
    return tuple(int(x) for x in part.split(".") if x.isdigit())


class PgServer:
    """``initdb`` + ``pg_ctl start`` on a fresh data dir; :meth:`stop` / :meth:`start` mid-test,
    :meth:`destroy` at the end (stops it if running, removes the data dir)."""

    def __init__(self, bindir: Path, passwords: bool = False) -> None:
        self.bin = bindir
        self.port = free_port()
        self._started = False
        self.data = Path(tempfile.mkdtemp(prefix="ccalib-outage-pg-"))
        self._as_postgres = os.geteuid() == 0
        if self._as_postgres:
            pw = pwd.getpwnam("postgres")
            os.chown(self.data, pw.pw_uid, pw.pw_gid)
        auth = "--auth-local=trust --auth-host=scram-sha-256" if passwords else "-A trust"
        self._run(f"{self.bin}/initdb -D {self.data} {auth} -U postgres")

    @property
    def url(self) -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, cmd: str) -> None:
        argv = (
            ["su", "postgres", "-s", "/bin/sh", "-c", cmd]
            if self._as_postgres
            else ["sh", "-c", cmd]
        )
        subprocess.run(argv, check=True, capture_output=True, timeout=120)

    def start(self, attempts: int = 3) -> None:
        """Start the server; the first start tries another free port when the probed one was
        taken meanwhile (later starts keep the port: the test's URLs name it)."""
        for attempt in range(1, attempts + 1):
            opts = shlex.quote(f"-p {self.port} -k {self.data} -c listen_addresses=127.0.0.1")
            log = self.data / "server.log"
            try:
                self._run(f"{self.bin}/pg_ctl -D {self.data} -l {log} -w -o {opts} start")
                self._started = True
                return
            except subprocess.CalledProcessError:
                said = log.read_text(errors="replace") if log.exists() else ""
                if self._started or attempt == attempts or "already in use" not in said:
                    raise
                self.port = free_port()

    def stop(self) -> None:
        """``pg_ctl stop -m fast``: every session is terminated (admin shutdown), new
        connections are refused until :meth:`start`."""
        self._run(f"{self.bin}/pg_ctl -D {self.data} -m fast -w stop")

    def _admin(self) -> Any:
        """An autocommit connection as ``postgres`` over the Unix socket (trusted)."""
        import psycopg

        return psycopg.connect(
            host=str(self.data), port=self.port, user="postgres", dbname="postgres",
            autocommit=True,
        )  # fmt: skip

    def create_database(self, name: str, owner: str = "postgres") -> str:
        with self._admin() as conn:
            conn.execute(f'CREATE DATABASE "{name}" OWNER "{owner}"')
        return f"postgresql://{owner}@127.0.0.1:{self.port}/{name}"

    def create_role(self, name: str, password: str) -> None:
        """A login role with ``password`` (a literal: the test's own)."""
        from psycopg import sql

        with self._admin() as conn:
            conn.execute(
                sql.SQL("CREATE ROLE {} LOGIN PASSWORD {}").format(
                    sql.Identifier(name), sql.Literal(password)
                )
            )

    def destroy(self) -> None:
        with contextlib.suppress(subprocess.CalledProcessError):  # not running
            self.stop()
        shutil.rmtree(self.data, ignore_errors=True)
