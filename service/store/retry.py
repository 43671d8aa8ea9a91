"""Riding out a results database that goes away (docs/architecture.md#when-the-database-goes-away).

A PostgreSQL server that restarts, a network blip, or a SQLite file locked by another process
past its busy timeout makes a store operation raise. :func:`is_transient` tells such errors
from real ones (a bad query, a constraint violation, a wrong password), and a :class:`Retrier`
re-runs an operation with exponential backoff and jitter until it succeeds or the database has
been away longer than a limit, when it raises :class:`DatabaseUnavailable`.

Every operation the driver retries is one transaction (or a read), so a retry re-runs it from
the start: a failed transaction was rolled back, and the recorders refuse a job that is no
longer running under this driver, so nothing is recorded twice.
"""

from __future__ import annotations

import logging
import os
import random
import time
from collections.abc import Callable
from typing import Any, TypeVar

from service import stopping

log = logging.getLogger("ccalib.retry")

T = TypeVar("T")

RETRY_ENV = "CCALIB_DB_RETRY_S"
DEFAULT_LIMIT_S = 300.0

# SQLSTATEs of a server going away or not yet accepting connections, and of transactions the
# server aborted that succeed when re-run: class 08 (connection exception) is matched by prefix
TRANSIENT_SQLSTATES = frozenset(
    {
        "57P01",  # admin_shutdown: `pg_ctl stop -m fast`, pg_terminate_backend
        "57P02",  # crash_shutdown
        "57P03",  # cannot_connect_now: the server is starting up or shutting down
        "53300",  # too_many_connections
        "40001",  # serialization_failure
        "40P01",  # deadlock_detected
    }
)
# what libpq and SQLite say (no SQLSTATE) when a connection cannot be made or is lost
TRANSIENT_MESSAGES = (
    "connection refused",
    "could not connect",
    "connection reset",
    "connection timed out",
    "timeout expired",
    "server closed the connection",
    "terminating connection",
    "the database system is",  # ... starting up / shutting down / in recovery mode
    "no connection to the server",
    "connection is lost",
    "connection is closed",
    "consuming input failed",
    "database is locked",
    "database table is locked",
    "database is busy",
)


def summary(exc: BaseException) -> str:
    """``Type: first line of the message``. For an error SQLAlchemy wraps, the message is the
    driver's (``(sqlite3.OperationalError) database is locked``): SQLAlchemy's own text puts
    notes such as "raised as a result of Query-invoked autoflush" first and the statement and
    its parameters on further lines."""
    orig = getattr(exc, "orig", None)
    if isinstance(orig, BaseException):
        kind = type(orig)
        said = f"({kind.__module__}.{kind.__qualname__}) {_first_line(orig)}"
    else:
        said = _first_line(exc)
    return f"{type(exc).__name__}: {said}"


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else ""


def _chain(exc: BaseException) -> list[BaseException]:
    """``exc``, the DBAPI error SQLAlchemy wraps (``.orig``) and the ``__cause__`` chain."""
    out: list[BaseException] = []
    todo: list[BaseException | None] = [exc]
    while todo:
        e = todo.pop()
        if e is None or any(e is seen for seen in out):
            continue
        out.append(e)
        todo += [getattr(e, "orig", None), e.__cause__]
    return out


def is_transient(exc: BaseException) -> bool:
    """True for an error that says the database is (for now) unreachable or busy, not that
    the operation is wrong: SQLAlchemy's ``connection_invalidated`` (a disconnect), a server
    SQLSTATE of a shutdown, startup or aborted transaction, or a driver-level
    ``OperationalError`` whose message is a lost or refused connection or a locked SQLite
    file. Everything else (integrity and programming errors, a failed authentication) is not.
    """
    from sqlalchemy import exc as sa_exc

    if isinstance(exc, DatabaseUnavailable):
        return False  # the limit has passed: an outer retry must not start over
    for e in _chain(exc):
        if isinstance(e, sa_exc.DBAPIError) and e.connection_invalidated:
            return True
        if isinstance(e, sa_exc.DisconnectionError):
            return True
        state = getattr(e, "sqlstate", None)
        if isinstance(state, str) and (state.startswith("08") or state in TRANSIENT_SQLSTATES):
            return True
        if type(e).__name__ in ("OperationalError", "InterfaceError"):
            text = str(e).lower()
            if any(m in text for m in TRANSIENT_MESSAGES):
                return True
    return False


def limit_from_env(default: float = DEFAULT_LIMIT_S) -> float:
    """The retry limit in seconds: ``$CCALIB_DB_RETRY_S`` if set (a number), else ``default``."""
    raw = os.environ.get(RETRY_ENV, "").strip()
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{RETRY_ENV}={raw!r} is not a number of seconds") from None
    return max(0.0, value)


class DatabaseUnavailable(RuntimeError):
    """The results database stayed unreachable (or locked) for longer than the retry limit."""

    def __init__(self, what: str, seconds: float, limit_s: float, cause: BaseException) -> None:
        self.what, self.seconds, self.limit_s, self.cause = what, seconds, limit_s, cause
        super().__init__(
            f"the results database has been unavailable for {seconds:.0f} s (limit {limit_s:g} s,"
            f" ${RETRY_ENV}) during {what}: {summary(cause)}"
        )


class Retrier:
    """Runs database operations, retrying transient errors with capped exponential backoff and
    full jitter until the database has been away ``limit_s`` seconds in a row.

    The outage clock starts at the first transient failure and stops at the next success,
    whichever operation it was, so a long outage spanning several operations ends after
    ``limit_s`` in total, not per operation. Jitter comes from its own ``random.Random``
    (``seed``; None: seeded from the OS), never from the experiment's seeds, so retrying
    changes no result. ``sleep`` (default: a sleep a Ctrl-C or SIGTERM ends, see
    :mod:`service.stopping`) and ``clock`` are there for tests that want no real waiting.
    """

    def __init__(
        self,
        limit_s: float | None = None,
        base_s: float = 0.25,
        max_s: float = 5.0,
        seed: int | None = None,
        sleep: Callable[[float], None] = stopping.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limit_s = limit_from_env() if limit_s is None else limit_s
        self.base_s, self.max_s = base_s, max_s
        self._rng = random.Random(seed)
        self._sleep, self._clock = sleep, clock
        self.down_since: float | None = None  # clock time of the outage's first failure
        self.retried = False  # whether the last call needed more than one attempt
        self.outages = 0  # how many outages were ridden out

    def delay(self, attempt: int) -> float:
        """The wait before retry ``attempt`` (1, 2, ...): uniform in [cap/2, cap], with cap
        ``base_s * 2**(attempt-1)`` bounded by ``max_s``."""
        cap = min(self.max_s, self.base_s * 2 ** min(attempt - 1, 30))
        return cap * (0.5 + 0.5 * self._rng.random())

    def call(self, fn: Callable[..., T], *args: Any, what: str | None = None, **kw: Any) -> T:
        """``fn(*args, **kw)``, re-run after each transient error; raises
        :class:`DatabaseUnavailable` once the outage is older than the limit, and any other
        error at once."""
        name = what or getattr(fn, "__name__", "a database operation")
        self.retried = False
        attempt = 0
        while True:
            try:
                value = fn(*args, **kw)
            except Exception as exc:
                if not is_transient(exc):
                    raise
                now = self._clock()
                if self.down_since is None:
                    self.down_since = now
                    log.warning(
                        "results database unavailable (%s): %s; retrying", name, summary(exc)
                    )
                away = now - self.down_since
                if away >= self.limit_s:
                    raise DatabaseUnavailable(name, away, self.limit_s, exc) from exc
                attempt += 1
                self.retried = True
                self._sleep(min(self.delay(attempt), max(0.0, self.limit_s - away)))
                continue
            if self.down_since is not None:
                log.warning(
                    "results database back after %.1f s (%s)", self._clock() - self.down_since, name
                )
                self.down_since = None
                self.outages += 1
            return value


BUSY_ENV = "CCALIB_SQLITE_BUSY_MS"
DEFAULT_BUSY_MS = 30_000


def sqlite_busy_ms() -> int:
    """SQLite's busy timeout (ms) for the store's connections: ``$CCALIB_SQLITE_BUSY_MS`` if
    set, else 30 s. Past it a write to a locked file raises ``database is locked``, which the
    driver retries like any other outage."""
    raw = os.environ.get(BUSY_ENV, "").strip()
    try:
        return max(0, int(raw)) if raw else DEFAULT_BUSY_MS
    except ValueError:
        raise ValueError(f"{BUSY_ENV}={raw!r} is not a number of milliseconds") from None
