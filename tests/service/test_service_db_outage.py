"""The results database goes away under a running `ccalib run`: a PostgreSQL server
of the test's own is stopped (`pg_ctl stop -m fast`) and started again, or stays away past the
retry limit; a SQLite file is held locked (`BEGIN EXCLUSIVE`) past a shortened busy timeout.
Real processes, a real server, real files; the numbers are compared with an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pg_server import PgServer, pg_bin
from procs import tasks_under, wait_until
from sqlalchemy import create_engine, text
from sqlalchemy.pool import NullPool
from tiny_spec import TINY_SPEC

from service.store.database import Store
from service.store.reads import ratios_frame

# ccalib run against a PostgreSQL server of its own, stopped mid-run
pytestmark = pytest.mark.integration

CCALIB = Path(sys.executable).parent / "ccalib"
N_JOBS = 12  # TINY_SPEC: 2 x (train, uncalibrated evaluate, 2 x (calibrate, evaluate))
RATIO_COLS = ["algo", "method", "seed", "shift_value", "mu_calibrated", "mu_uncalibrated", "ratio"]


@pytest.fixture(scope="module")
def pg() -> Iterator[PgServer]:
    """A PostgreSQL server of this module's own (skipped only without PostgreSQL binaries)."""
    bindir = pg_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL binaries under /usr/lib/postgresql")
    server = PgServer(bindir)
    try:
        server.start()
        yield server
    finally:
        server.destroy()


@pytest.fixture
def spec_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_SPEC))
    return path


def _start(args: list[str], tmp: Path, name: str, **env: str) -> tuple[subprocess.Popen, Path]:
    """`ccalib ARGS --no-progress` as a process of its own; stdout and stderr to one file."""
    out = tmp / f"{name}.out"
    full_env = {**os.environ, "CCALIB_WORKSPACE": "", **env}
    full_env.pop("CCALIB_DB_URL", None)
    with out.open("wb") as f:
        proc = subprocess.Popen(
            [str(CCALIB), *args, "--no-progress", "--num-cpus", "2"],
            stdout=f, stderr=subprocess.STDOUT, cwd=tmp, env=full_env,
        )  # fmt: skip
    return proc, out


def _finish(proc: subprocess.Popen, out: Path, timeout: float = 240) -> tuple[int, str]:
    try:
        code = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"ccalib did not finish in {timeout} s:\n{out.read_text()}") from None
    return code, out.read_text()


def _scalar(url: str, sql: str) -> Any:
    """One value read on a fresh connection (the server may have restarted in between)."""
    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            return conn.execute(text(sql)).scalar()
    finally:
        engine.dispose()


def _wait_for(url: str, proc: subprocess.Popen, out: Path, done: int, running: int = 0) -> None:
    """Until at least ``done`` jobs are done and ``running`` are running (polls the queue)."""

    def reached() -> bool:
        assert proc.poll() is None, f"ccalib ended early:\n{out.read_text()}"
        with contextlib.suppress(Exception):  # no tables yet, or the file is being created
            n_done = _scalar(url, "SELECT count(*) FROM jobs WHERE status = 'done'")
            n_running = _scalar(url, "SELECT count(*) FROM jobs WHERE status = 'running'")
            return n_done >= done and n_running >= running
        return False

    wait_until(reached, 180, lambda: f"{done} done jobs:\n{out.read_text()}", interval=0.2)


def _wait_out_the_outage(proc: subprocess.Popen, out: Path, said: str) -> None:
    """Until the driver has said ``said`` (it met the outage) and none of its Ray workers
    runs a job any more (those in flight when the database went away have finished: their
    results wait in the driver, which claims nothing new meanwhile)."""

    def met_and_idle() -> bool:
        assert proc.poll() is None, f"ccalib ended early:\n{out.read_text()}"
        return said in out.read_text() and not tasks_under(proc.pid, "ray::run_")

    wait_until(met_and_idle, 180, lambda: f"{said!r} with no job running:\n{out.read_text()}")


def _check_complete(url: str, baseline: Any, attempts_one: bool = True) -> None:
    """Experiment done; every job done once; each result recorded once; the same numbers."""
    with Store(url, migrate=False) as store:
        exp = store.experiment("tiny")
        assert exp is not None and exp.status == "done"
        jobs = store.jobs(exp.id)
        assert len(jobs) == N_JOBS and {j.status for j in jobs} == {"done"}
        if attempts_one:
            assert [j.attempts for j in jobs] == [1] * N_JOBS
        assert all(j.lease_owner is None for j in jobs)
        ratios = ratios_frame(store, exp.id)
    n = {t: _scalar(url, f"SELECT count(*) FROM {t}") for t in
         ("agents", "calibrators", "evaluations", "ratios")}  # fmt: skip
    n["tracking_runs"] = _scalar(url, "SELECT count(*) FROM tracking_runs WHERE job_key IN "
                                      "(SELECT key FROM jobs)")  # fmt: skip
    # 2 agents, 4 calibrators, 6 evaluations x 2 shift values, 2 seeds x 2 methods x 2 values,
    # one MLflow run per job (the report's run aside): nothing recorded twice
    assert n == {"agents": 2, "calibrators": 4, "evaluations": 12, "ratios": 8, "tracking_runs": 12}
    dup = _scalar(url, "SELECT count(*) FROM (SELECT job_key, shift_value FROM evaluations "
                       "GROUP BY job_key, shift_value HAVING count(*) > 1) AS d")  # fmt: skip
    assert dup == 0
    got = ratios[RATIO_COLS].sort_values(RATIO_COLS[:4]).reset_index(drop=True)
    want = baseline[RATIO_COLS].sort_values(RATIO_COLS[:4]).reset_index(drop=True)
    assert got[RATIO_COLS[:3]].equals(want[RATIO_COLS[:3]])
    for col in RATIO_COLS[3:]:  # same seeds, same machine: the same numbers
        np.testing.assert_array_equal(got[col].to_numpy(float), want[col].to_numpy(float))


def _check_consistent(url: str) -> None:
    """Nothing half-written: a done job has its result rows, a job not done has none."""
    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            jobs = conn.execute(text("SELECT key, kind, status FROM jobs")).all()
            rows = {
                "train": {k for (k,) in conn.execute(text("SELECT job_key FROM agents"))},
                "calibrate": {k for (k,) in conn.execute(text("SELECT job_key FROM calibrators"))},
                "evaluate": {
                    k: n for k, n in conn.execute(
                        text("SELECT job_key, count(*) FROM evaluations GROUP BY job_key")
                    )
                },
            }  # fmt: skip
    finally:
        engine.dispose()
    for key, kind, status in jobs:
        assert (key in rows[kind]) == (status == "done"), (kind, status)
        if kind == "evaluate" and status == "done":
            assert rows[kind][key] == 2


def _new_db(pg: PgServer) -> str:
    return pg.create_database(f"outage_{uuid.uuid4().hex[:8]}")


def test_postgres_restart_mid_run_loses_nothing_and_records_nothing_twice(
    pg: PgServer, spec_file: Path, tmp_path: Path, tiny_run: dict[str, Any]
) -> None:
    url = _new_db(pg)
    ws = tmp_path / "ws"
    proc, out = _start(
        ["run", str(spec_file), "--db", url, "--workspace", str(ws)], tmp_path, "run"
    )
    _wait_for(url, proc, out, done=1, running=1)
    pg.stop()  # every session terminated; new connections refused
    # the driver meets the outage, and the jobs that were running finish on Ray meanwhile:
    # their results wait in the driver
    _wait_out_the_outage(proc, out, "results database unavailable")
    pg.start()
    code, output = _finish(proc, out)
    assert code == 0, output
    assert "results database unavailable" in output and "results database back" in output
    assert "Traceback" not in output
    _check_complete(url, tiny_run["ratios"])


def test_postgres_away_past_the_limit_exits_1_and_resume_completes(
    pg: PgServer, spec_file: Path, tmp_path: Path, tiny_run: dict[str, Any]
) -> None:
    url = _new_db(pg)
    ws = tmp_path / "ws"
    args = ["--db", url, "--workspace", str(ws)]
    proc, out = _start(["run", str(spec_file), *args], tmp_path, "run", CCALIB_DB_RETRY_S="3")
    _wait_for(url, proc, out, done=1, running=1)
    pg.stop()
    try:
        code, output = _finish(proc, out, timeout=90)
    finally:
        pg.start()
    assert code == 1, output
    assert "results database has been unavailable" in output and "limit 3 s" in output
    assert "ccalib resume tiny" in output
    assert "Traceback" not in output
    _check_consistent(url)
    assert _scalar(url, "SELECT status FROM experiments WHERE name = 'tiny'") == "running"
    done_before = _scalar(url, "SELECT count(*) FROM jobs WHERE status = 'done'")
    assert 1 <= done_before < N_JOBS
    proc, out = _start(["resume", "tiny", *args], tmp_path, "resume")
    code, output = _finish(proc, out)
    assert code == 0, output
    # the jobs in flight when the driver gave up are redone once, finished ones never
    _check_complete(url, tiny_run["ratios"], attempts_one=False)
    assert _scalar(url, "SELECT max(attempts) FROM jobs") <= 2


@contextlib.contextmanager
def _locked_mid_run(
    spec_file: Path, tmp_path: Path
) -> Iterator[tuple[subprocess.Popen, Path, str]]:
    """A `ccalib run` on SQLite (busy timeout 0.5 s) with a job done and one running, and a
    connection holding the file under ``BEGIN EXCLUSIVE`` (every other writer: `database is
    locked`) until the block's end. Yields (process, its output file, db URL)."""
    db = tmp_path / "ws" / "results.db"
    url = f"sqlite:///{db}"
    proc, out = _start(
        ["run", str(spec_file), "--workspace", str(db.parent)], tmp_path, "run",
        CCALIB_SQLITE_BUSY_MS="500",
    )  # fmt: skip
    _wait_for(url, proc, out, done=1, running=1)
    holder = sqlite3.connect(db, timeout=30, isolation_level=None)
    try:
        holder.execute("BEGIN EXCLUSIVE")
        yield proc, out, url
        holder.execute("COMMIT")
    finally:
        holder.close()


def test_sqlite_locked_past_the_busy_timeout_is_retried(
    spec_file: Path, tmp_path: Path, tiny_run: dict[str, Any]
) -> None:
    with _locked_mid_run(spec_file, tmp_path) as (proc, out, url):
        _wait_out_the_outage(proc, out, "database is locked")
    code, output = _finish(proc, out)
    assert code == 0, output
    assert "database is locked" in output and "results database back" in output
    _check_complete(url, tiny_run["ratios"])


def test_sigterm_while_sqlite_is_locked_says_the_jobs_stay_claimed_and_resume_completes(
    spec_file: Path, tmp_path: Path, tiny_run: dict[str, Any]
) -> None:
    """Stopped while the database is unreachable, the driver cannot hand its jobs back: it
    still exits 143, says they stay claimed (not that they went back), and the next driver on
    this host releases them at once (their owner is a dead process)."""
    with _locked_mid_run(spec_file, tmp_path) as (proc, out, url):
        proc.send_signal(signal.SIGTERM)
        code, output = _finish(proc, out, timeout=60)
    assert code == 143, output
    assert "stopped by SIGTERM: the results database could not be reached" in output, output
    assert "stay claimed" in output and "went back to the queue" not in output
    assert "Traceback" not in output
    assert _scalar(url, "SELECT count(*) FROM jobs WHERE status = 'running'") >= 1
    _check_consistent(url)
    proc, out = _start(["resume", "tiny", "--workspace", str(tmp_path / "ws")], tmp_path, "resume")
    code, output = _finish(proc, out)
    assert code == 0, output
    _check_complete(url, tiny_run["ratios"], attempts_one=False)


def test_errors_are_classified_and_the_limit_spans_the_outage(tmp_path: Path) -> None:
    """Real errors: a refused connection and a locked SQLite file are transient, a constraint
    violation is not; the limit counts from the outage's first failure (no real waiting)."""
    from sqlalchemy.exc import IntegrityError

    from service.store.retry import DatabaseUnavailable, Retrier, is_transient

    refused = create_engine(f"postgresql://postgres@127.0.0.1:{_closed_port()}/x")
    with pytest.raises(Exception) as info:
        refused.connect()
    assert is_transient(info.value)
    db = tmp_path / "x.db"
    engine = create_engine(f"sqlite:///{db}", connect_args={"timeout": 0.1})
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE t (a INTEGER PRIMARY KEY)"))
        conn.execute(text("INSERT INTO t VALUES (1)"))
    with pytest.raises(IntegrityError) as dup, engine.begin() as conn:
        conn.execute(text("INSERT INTO t VALUES (1)"))
    assert not is_transient(dup.value)
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    with pytest.raises(Exception) as locked, engine.begin() as conn:
        conn.execute(text("INSERT INTO t VALUES (2)"))
    holder.execute("ROLLBACK")
    holder.close()
    assert "database is locked" in str(locked.value) and is_transient(locked.value)

    now = [0.0]
    waits: list[float] = []

    def sleep(s: float) -> None:
        waits.append(s)
        now[0] += s

    r = Retrier(limit_s=10, base_s=1, max_s=4, seed=0, sleep=sleep, clock=lambda: now[0])
    calls = iter([info.value, info.value, None])

    def flaky() -> str:
        exc = next(calls)
        if exc is not None:
            raise exc
        return "ok"

    assert r.call(flaky) == "ok" and r.retried and r.outages == 1 and r.down_since is None
    assert 0.5 <= waits[0] <= 1 and 1 <= waits[1] <= 2  # backoff with jitter
    with pytest.raises(DatabaseUnavailable, match="limit 10 s"):
        r.call(refused.connect)
    assert sum(waits[2:]) == pytest.approx(10)  # never waits past the limit
    refused.dispose()
    engine.dispose()


def _closed_port() -> int:
    from procs import free_port

    return free_port()  # nothing listens there once the probe's socket is closed


def test_an_outage_is_summarised_by_the_drivers_message(tmp_path: Path) -> None:
    """A locked SQLite file met by an ORM autoflush: SQLAlchemy's text begins with its note on
    the autoflush; the summary the driver logs gives the driver's own message instead."""
    from sqlalchemy import Column, Integer
    from sqlalchemy.orm import Session, declarative_base

    from service.store.retry import is_transient, summary

    base = declarative_base()

    class Row(base):  # type: ignore[misc, valid-type]
        __tablename__ = "t"
        a = Column(Integer, primary_key=True)

    db = tmp_path / "x.db"
    engine = create_engine(f"sqlite:///{db}", connect_args={"timeout": 0.1})
    base.metadata.create_all(engine)
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with Session(engine) as session, pytest.raises(Exception) as locked:
            session.add(Row(a=1))
            session.query(Row).all()  # autoflush: the INSERT meets the lock
    finally:
        holder.execute("ROLLBACK")
        holder.close()
        engine.dispose()
    assert str(locked.value).splitlines()[0].startswith("(raised as a result of Query-invoked")
    assert is_transient(locked.value)
    assert (
        summary(locked.value) == "OperationalError: (sqlite3.OperationalError) database is locked"
    )
    assert summary(ValueError("first\nsecond")) == "ValueError: first"
