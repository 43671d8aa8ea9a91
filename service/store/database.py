"""The results database and durable job queue (docs/architecture.md#job-states-and-leases, docs/store.md).

Only the driver writes. SQLite (the embedded default) runs in WAL mode with foreign keys on and a
busy timeout, so read-only queries can run while an experiment writes; PostgreSQL works with the
same code. The schema comes from the Alembic migrations, applied automatically on first use.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, func, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from service.planner.jobs import PlannedJob
from service.store.migrate import migration_lock
from service.store.retry import sqlite_busy_ms
from service.store.tables import Base, Experiment, ExperimentJob, Job, JobDependency
from service.store.urls import shown_url

MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"
DONE, PENDING, RUNNING, FAILED, BLOCKED = "done", "pending", "running", "failed", "blocked"


def utcnow() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)


def driver_id() -> str:
    """Who holds a lease: host and process id, so a dead driver on this host is recognisable."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _owner_is_dead(owner: str | None) -> bool:
    if not owner or ":" not in owner:
        return True
    host, _, pid = owner.rpartition(":")
    if host != socket.gethostname():
        return False  # another host's driver: only its lease expiry can tell
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError):
        return True
    except PermissionError:
        return False
    return False


def _same(column: Any, value: Any) -> Any:
    """``column = value``, where a NULL value matches NULL."""
    return column.is_(None) if value is None else column == value


def sqlite_url(path: str | Path) -> str:
    return f"sqlite:///{Path(path).resolve()}"


def sqlite_database(url: str) -> str | None:
    """The database a SQLite URL names (a file path; ``:memory:`` or "" for an in-memory
    one), or None when ``url`` is not SQLite (e.g. PostgreSQL). Nothing is opened."""
    u = make_url(url)
    return (u.database or "") if u.get_backend_name() == "sqlite" else None


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _pragmas(dbapi_conn: Any, _record: Any) -> None:
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={sqlite_busy_ms()}")  # 30 s unless overridden
        if not _is_readonly_conn(dbapi_conn):
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()


def _is_readonly_conn(dbapi_conn: Any) -> bool:
    try:
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA query_only")
        row = cur.fetchone()
        cur.close()
        return bool(row and row[0])
    except Exception:  # noqa: BLE001 — a pragma probe must never break a connection
        return False


def make_engine(url: str, readonly: bool = False) -> Engine:
    """An engine for ``url``; SQLite gets its pragmas, ``readonly`` refuses every write."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        if readonly:
            path = Path(u.database or "").resolve()
            if not path.exists():
                raise FileNotFoundError(f"no results database at {path}")
            engine = create_engine(
                f"sqlite:///file:{path}?mode=ro&uri=true", connect_args={"timeout": 30}
            )
        else:
            engine = create_engine(url, connect_args={"timeout": 30})
        _configure_sqlite(engine)
        return engine
    if readonly:
        return create_engine(
            url,
            pool_pre_ping=True,
            connect_args={"options": "-c default_transaction_read_only=on"},
        )
    return create_engine(url, pool_pre_ping=True)


def _alembic(engine: Engine, action: str, revision: str) -> None:
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    # one migrating process at a time; Alembic re-reads the revision inside the lock
    with migration_lock(engine) as conn:
        cfg.attributes["connection"] = conn
        getattr(command, action)(cfg, revision)


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Apply the Alembic migrations up to ``revision`` (idempotent)."""
    _alembic(engine, "upgrade", revision)


def downgrade(engine: Engine, revision: str) -> None:
    """Revert the schema to ``revision`` (data in kept columns stays)."""
    _alembic(engine, "downgrade", revision)


def current_revision(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upsert(
    session: Session,
    model: type[Base],
    rows: Sequence[dict[str, Any]],
    keys: list[str],
    update_existing: bool = True,
) -> None:
    """Insert ``rows``; on a conflict over ``keys`` (the natural key) update the row in place,
    or, with ``update_existing=False``, keep the existing row untouched."""
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    ins = (postgresql if dialect == "postgresql" else sqlite).insert(model)
    cols = [c for c in rows[0] if c not in keys]
    stmt = ins.values(list(rows))
    if cols and update_existing:
        stmt = stmt.on_conflict_do_update(
            index_elements=keys, set_={c: getattr(stmt.excluded, c) for c in cols}
        )
    else:
        stmt = stmt.on_conflict_do_nothing(index_elements=keys)
    session.execute(stmt)


class Store:
    """Results database + job queue. Create with a SQLAlchemy URL; migrates on creation.

    A store owns one engine (a connection pool): :meth:`close` disposes of it, and a store
    is a context manager (``with Store(url) as store: ...``). A workspace keeps one store for
    its lifetime (:meth:`service.workspace.Workspace.store`).
    """

    def __init__(self, url: str, migrate: bool = True) -> None:
        self.url = shown_url(url)  # for messages: the password, if any, masked
        self.engine = make_engine(url)
        if migrate:
            upgrade(self.engine)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def session(self) -> Iterator[Session]:
        """One transaction: committed on success, rolled back on any error."""
        with self._sessions.begin() as s:
            yield s

    def close(self) -> None:
        """Close the engine's pooled connections (idempotent). SQLAlchemy would reconnect if
        the store were used again; its owner should not."""
        self.engine.dispose()

    # ---- experiments ----

    def register_experiment(self, name: str, spec: dict[str, Any], spec_hash: str) -> int:
        now = utcnow()
        with self.session() as s:
            exp = s.scalar(select(Experiment).where(Experiment.name == name))
            if exp is None:
                exp = Experiment(
                    name=name,
                    spec=spec,
                    spec_hash=spec_hash,
                    status=PENDING,
                    created_at=now,
                    updated_at=now,
                )
                s.add(exp)
                s.flush()
            else:
                exp.spec, exp.spec_hash, exp.updated_at = spec, spec_hash, now
            return exp.id

    def experiment(self, name: str) -> Experiment | None:
        with self.session() as s:
            return s.scalar(select(Experiment).where(Experiment.name == name))

    def experiments(self) -> list[Experiment]:
        with self.session() as s:
            return list(s.scalars(select(Experiment).order_by(Experiment.id)))

    def set_experiment_status(self, experiment_id: int, status: str) -> None:
        with self.session() as s:
            s.execute(
                update(Experiment)
                .where(Experiment.id == experiment_id)
                .values(status=status, updated_at=utcnow())
            )

    # ---- the queue ----

    def add_jobs(self, experiment_id: int, jobs: Sequence[PlannedJob]) -> None:
        """Enqueue the experiment's jobs (existing jobs, done or not, are kept as they are)
        and make them exactly the experiment's set of jobs."""
        now = utcnow()
        with self.session() as s:
            upsert(
                s,
                Job,
                [
                    {
                        "key": j.key,
                        "kind": j.kind,
                        "payload": j.payload,
                        "status": PENDING,
                        "attempts": 0,
                        "created_at": now,
                    }
                    for j in jobs
                ],
                ["key"],
                update_existing=False,  # a known job keeps its state: done stays done
            )
            upsert(
                s,
                JobDependency,
                [{"job_key": j.key, "parent_key": p} for j in jobs for p in j.parents],
                ["job_key", "parent_key"],
            )
            wanted = {j.key for j in jobs}
            existing = {
                link.job_key: link
                for link in s.scalars(
                    select(ExperimentJob).where(ExperimentJob.experiment_id == experiment_id)
                )
            }
            for key, link in existing.items():
                if key not in wanted:
                    s.delete(link)
            for j in jobs:
                if j.key in existing:
                    existing[j.key].label = j.label
                else:
                    s.add(ExperimentJob(experiment_id=experiment_id, job_key=j.key, label=j.label))

    def jobs(self, experiment_id: int | None = None) -> list[Job]:
        with self.session() as s:
            q = select(Job)
            if experiment_id is not None:
                q = q.join(ExperimentJob, ExperimentJob.job_key == Job.key).where(
                    ExperimentJob.experiment_id == experiment_id
                )
            return list(s.scalars(q.order_by(Job.created_at, Job.key)))

    def job(self, key: str) -> Job | None:
        """The ``jobs`` row of ``key`` (None if there is no such job)."""
        with self.session() as s:
            return s.get(Job, key)

    def statuses(self, keys: Sequence[str]) -> dict[str, str]:
        """``{job key: its status}`` of the jobs among ``keys``."""
        with self.session() as s:
            return dict(s.execute(select(Job.key, Job.status).where(Job.key.in_(keys))).all())

    def links(self, experiment_id: int) -> dict[str, ExperimentJob]:
        with self.session() as s:
            rows = s.scalars(
                select(ExperimentJob).where(ExperimentJob.experiment_id == experiment_id)
            )
            return {r.job_key: r for r in rows}

    def parents(self, keys: Sequence[str]) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {k: [] for k in keys}
        with self.session() as s:
            for dep in s.scalars(select(JobDependency).where(JobDependency.job_key.in_(keys))):
                out[dep.job_key].append(dep.parent_key)
        return out

    def release_stale(self, keep_owner: str | None = None) -> int:
        """Return to ``pending`` every running job whose driver is gone (lease expired, or a
        dead process on this host), except ``keep_owner``'s (a live driver asking: its own
        leases may have lapsed while the database was away). Returns how many were released."""
        now = utcnow()
        with self.session() as s:
            held = s.execute(
                select(Job.key, Job.lease_owner, Job.lease_expires_at).where(Job.status == RUNNING)
            ).all()
        released = 0
        for key, owner, expires in held:
            if owner is not None and owner == keep_owner:
                continue
            if not (expires is None or expires < now or _owner_is_dead(owner)):
                continue
            with self.session() as s:  # only if nobody claimed or renewed it since it was read
                res = s.execute(
                    update(Job)
                    .where(
                        Job.key == key,
                        Job.status == RUNNING,
                        _same(Job.lease_owner, owner),
                        _same(Job.lease_expires_at, expires),
                    )
                    .values(status=PENDING, lease_owner=None, lease_expires_at=None)
                )
                released += res.rowcount
        return released

    def hand_back(self, owner: str) -> int:
        """Return every job running under ``owner``'s lease to ``pending`` at once (a driver
        that is stopped hands back all it holds, including a job claimed but not yet
        submitted or one finished but not yet recorded, so no other driver waits for the
        lease to lapse). Returns how many went back."""
        with self.session() as s:
            res = s.execute(
                update(Job)
                .where(Job.lease_owner == owner, Job.status == RUNNING)
                .values(status=PENDING, lease_owner=None, lease_expires_at=None)
            )
            return int(res.rowcount)

    def claim(self, key: str, owner: str, lease_s: float) -> bool:
        """Atomically move a pending job to running under ``owner``'s lease."""
        now = utcnow()
        with self.session() as s:
            res = s.execute(
                update(Job)
                .where(Job.key == key, Job.status == PENDING)
                .values(
                    status=RUNNING,
                    lease_owner=owner,
                    lease_expires_at=now + timedelta(seconds=lease_s),
                    started_at=now,
                    attempts=Job.attempts + 1,
                )
            )
            return res.rowcount == 1

    def heartbeat(self, keys: Sequence[str], owner: str, lease_s: float) -> None:
        if not keys:
            return
        with self.session() as s:
            s.execute(
                update(Job)
                .where(Job.key.in_(keys), Job.lease_owner == owner, Job.status == RUNNING)
                .values(lease_expires_at=utcnow() + timedelta(seconds=lease_s))
            )

    def mark_failed(self, key: str, error: str, retry: bool) -> None:
        with self.session() as s:
            job = s.get(Job, key)
            if job is None or job.status != RUNNING:
                return
            job.error = error[-20_000:]
            job.lease_owner = job.lease_expires_at = None
            job.status = PENDING if retry else FAILED
            if not retry:
                job.finished_at = utcnow()

    def block_dependants(self, key: str) -> list[str]:
        """Mark every (transitive) dependant of a failed job ``blocked``."""
        blocked: list[str] = []
        with self.session() as s:
            frontier = [key]
            while frontier:
                children = list(
                    s.scalars(
                        select(JobDependency.job_key).where(JobDependency.parent_key.in_(frontier))
                    )
                )
                frontier = []
                for child in children:
                    job = s.get(Job, child)
                    if job is not None and job.status in (PENDING, BLOCKED):
                        if job.status != BLOCKED:
                            job.status = BLOCKED
                            job.error = f"blocked: parent job {key[:12]} failed"
                            blocked.append(child)
                        frontier.append(child)
        return blocked

    def unblock(self, experiment_id: int) -> None:
        """Give failed and blocked jobs of an experiment another chance (explicit retry)."""
        with self.session() as s:
            keys = select(ExperimentJob.job_key).where(ExperimentJob.experiment_id == experiment_id)
            s.execute(
                update(Job)
                .where(Job.key.in_(keys), Job.status.in_([FAILED, BLOCKED]))
                .values(status=PENDING, attempts=0, error=None)
            )

    def status_counts(self, experiment_id: int) -> dict[tuple[str, str], int]:
        """(kind, status) -> count for the experiment's jobs; skipped links count as 'skipped'."""
        with self.session() as s:
            rows = s.execute(
                select(Job.kind, Job.status, ExperimentJob.skipped, func.count())
                .join(ExperimentJob, ExperimentJob.job_key == Job.key)
                .where(ExperimentJob.experiment_id == experiment_id)
                .group_by(Job.kind, Job.status, ExperimentJob.skipped)
            )
            out: dict[tuple[str, str], int] = {}
            for kind, status, skipped, n in rows:
                st = "skipped" if skipped and status != DONE else status
                out[(kind, st)] = out.get((kind, st), 0) + n
            return out

    def set_skipped(self, experiment_id: int, keys: Sequence[str], skipped: bool = True) -> None:
        if not keys:
            return
        with self.session() as s:
            s.execute(
                update(ExperimentJob)
                .where(
                    ExperimentJob.experiment_id == experiment_id, ExperimentJob.job_key.in_(keys)
                )
                .values(skipped=skipped)
            )
