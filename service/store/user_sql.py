"""Read-only access to the results database: ``ccalib query`` and a pandas helper.

No text given to :func:`run_query` can write, on either backend (docs/store.md#querying). The
guard is layered, and the database itself enforces every layer that matters:

* one statement only: PostgreSQL gets the statement through the extended protocol (a
  server-side prepared statement, which the server refuses to build from several statements),
  SQLite through ``sqlite3``'s ``execute`` (which refuses a second statement);
* the statement must be a query (``SELECT``, ``WITH``, ``VALUES``, ``TABLE``, ``EXPLAIN``), so
  it can't be transaction control (``COMMIT``, ``SET TRANSACTION``), ``PRAGMA``, ``ATTACH``,
  ``VACUUM``, ``COPY``, ``DO`` or DDL;
* PostgreSQL: ccalib opens the transaction ``READ ONLY`` and takes its snapshot before the
  user's statement runs (after which the server refuses to make it read-write), switches to a
  role that holds only ``SELECT`` (``ccalib db init-roles``'s ``ccalib_reader`` when the user
  is its member, else one it creates where the connecting user may), and refuses the
  built-in functions that act outside the transaction (``set_config``, ``pg_terminate_backend``,
  large objects, advisory locks, dynamic SQL such as ``query_to_xml``);
* SQLite: the file is opened ``mode=ro``, ``PRAGMA query_only=ON`` is set, and an authorizer
  lets the statement only read (no ``ATTACH``, temporary tables, writes or transaction control).

A time limit (PostgreSQL's ``statement_timeout``, SQLite's progress handler) and a row limit
(:class:`Limits`; ``ccalib query`` sets both) bound what one query costs the database.
"""

from __future__ import annotations

import contextlib
import re
import sqlite3
import time
from dataclasses import dataclass
from typing import Any

import pandas as pd
import psycopg
from psycopg import sql as pgsql
from psycopg.pq import TransactionStatus

from service.store.database import make_engine

READER_ROLE = "ccalib_query_reader"
"""The NOLOGIN role, holding only ``SELECT``, that PostgreSQL queries run as where possible."""

_QUERY_KEYWORDS = {
    "postgresql": frozenset({"select", "with", "values", "table", "explain"}),
    "sqlite": frozenset({"select", "with", "values", "explain"}),
}

# PostgreSQL built-ins with effects outside a read-only transaction, or that run SQL text
# (which would escape the keyword check): refused wherever their name appears.
_PG_DENIED_NAMES = frozenset(
    {
        "set_config", "pg_terminate_backend", "pg_cancel_backend", "pg_reload_conf",
        "pg_rotate_logfile", "pg_promote", "pg_switch_wal", "pg_create_restore_point",
        "pg_backup_start", "pg_backup_stop", "pg_start_backup", "pg_stop_backup",
        "pg_log_backend_memory_contexts", "pg_notify", "pg_wal_replay_pause",
        "pg_wal_replay_resume", "pg_import_system_collations", "ts_stat", "cursor_to_xml",
        "cursor_to_xmlschema", "lo_import", "lo_export", "lo_create", "lo_creat", "lo_unlink",
        "lo_from_bytea", "lo_put", "lo_open", "lo_close", "lowrite", "lo_truncate",
        "lo_truncate64", "lo_lseek", "lo_lseek64",
    }
)  # fmt: skip
_PG_DENIED_PREFIXES = (
    "pg_advisory", "pg_try_advisory", "pg_stat_reset", "pg_replication_origin", "pg_file_",
    "pg_logical_", "pg_create_", "pg_drop_replication", "pg_copy_", "dblink", "query_to_xml",
)  # fmt: skip
_PG_WORD = re.compile(r"[a-z_][a-z0-9_$]*")
_PG_UNICODE_ESCAPE = re.compile(r"\bu&['\"]", re.IGNORECASE)

# SQLite authorizer: the only actions a query needs.
_SQLITE_ALLOWED = frozenset({sqlite3.SQLITE_SELECT, sqlite3.SQLITE_READ, sqlite3.SQLITE_RECURSIVE})
_SQLITE_DENIED_FUNCTIONS = frozenset({"load_extension", "fts3_tokenizer"})


class ReadOnlyError(ValueError):
    """The statement was refused (a write, or invalid SQL)."""


class QueryTimeout(RuntimeError):
    """The statement ran past its time limit and was cancelled by the database."""


@dataclass(frozen=True)
class Limits:
    """A query's time limit (seconds; None: none) and row limit (None: every row). A result
    past ``max_rows`` is cut there and its frame says so (``df.attrs["truncated"]``)."""

    timeout_s: float | None = None
    max_rows: int | None = None


def run_query(db_url: str, sql: str, limits: Limits | None = None) -> pd.DataFrame:
    """Run one read-only SQL statement; returns its rows as a DataFrame (empty for none)."""
    limits = limits or Limits()
    try:
        engine = make_engine(db_url, readonly=True)
    except FileNotFoundError as exc:
        raise ReadOnlyError(str(exc)) from None
    backend = engine.url.get_backend_name()
    _check_is_query(sql, backend)
    try:
        if backend == "sqlite":
            return _run_sqlite(engine, sql, limits)
        if backend == "postgresql":
            return _run_postgres(engine, db_url, sql, limits)
        raise ReadOnlyError(f"query refused: read-only queries support SQLite and PostgreSQL, "
                            f"not {backend}")  # fmt: skip
    finally:
        engine.dispose()


def read_table(db_url: str, sql: str, limits: Limits | None = None) -> pd.DataFrame:
    """The Python helper: ``read_table(url, "SELECT * FROM ratios")`` -> DataFrame."""
    return run_query(db_url, sql, limits)


def _refused(reason: object) -> ReadOnlyError:
    return ReadOnlyError(f"query refused: {reason}")


# --- the statement kind ----------------------------------------------------------------------


def _skip_comment(sql: str, i: int, nested: bool) -> int:
    """The index after the comment starting at ``sql[i]`` (``i`` itself if there is none)."""
    if sql.startswith("--", i):
        end = sql.find("\n", i)
        return len(sql) if end < 0 else end + 1
    if not sql.startswith("/*", i):
        return i
    depth, j = 1, i + 2
    while j < len(sql) and depth:
        if sql.startswith("*/", j):
            depth, j = depth - 1, j + 2
        elif nested and sql.startswith("/*", j):
            depth, j = depth + 1, j + 2
        else:
            j += 1
    if depth:
        raise _refused("unterminated comment")
    return j


def first_keyword(sql: str, backend: str) -> str:
    """The statement's first keyword, lower-case, past comments, blanks and opening brackets
    (PostgreSQL's block comments nest, SQLite's don't); ``""`` for none."""
    i, nested = 0, backend == "postgresql"
    while i < len(sql):
        if sql[i].isspace() or sql[i] == "(":
            i += 1
            continue
        j = _skip_comment(sql, i, nested)
        if j == i:
            break
        i = j
    match = re.match(r"[A-Za-z]+", sql[i:])
    return match.group(0).lower() if match else ""


def _check_is_query(sql: str, backend: str) -> None:
    """Refuse anything but a query; on PostgreSQL also the side-effecting built-ins."""
    keyword = first_keyword(sql, backend)
    allowed = _QUERY_KEYWORDS.get(backend, frozenset())
    if keyword not in allowed:
        what = f"{keyword.upper()} statements" if keyword else "an empty statement"
        raise _refused(f"{what} are not allowed: only {', '.join(sorted(k.upper() for k in allowed))}"
                       " queries")  # fmt: skip
    if backend != "postgresql":
        return
    if _PG_UNICODE_ESCAPE.search(sql):
        raise _refused("U& escaped identifiers and strings are not allowed")
    for word in _PG_WORD.findall(sql.lower()):
        if word in _PG_DENIED_NAMES or word.startswith(_PG_DENIED_PREFIXES):
            raise _refused(f"{word}() acts outside a read-only transaction")


def _frame(cursor: Any, max_rows: int | None = None) -> pd.DataFrame:
    if cursor.description is None:
        return pd.DataFrame()
    columns = [d[0] for d in cursor.description]
    rows = cursor.fetchall() if max_rows is None else cursor.fetchmany(max_rows + 1)
    truncated = max_rows is not None and len(rows) > max_rows
    df = pd.DataFrame(rows[:max_rows] if truncated else rows, columns=columns)
    df.attrs["truncated"] = truncated
    return df


def _timed_out(limits: Limits) -> QueryTimeout:
    return QueryTimeout(
        f"query stopped: it ran longer than its time limit of {limits.timeout_s:g} s (--timeout)"
    )


# --- SQLite ----------------------------------------------------------------------------------


def _sqlite_authorizer(action: int, arg1: str | None, *_: Any) -> int:
    """Allow reading only: no ATTACH, PRAGMA, temporary tables, writes or transaction control."""
    if action in _SQLITE_ALLOWED:
        return sqlite3.SQLITE_OK
    if action == sqlite3.SQLITE_FUNCTION and (arg1 or "").lower() not in _SQLITE_DENIED_FUNCTIONS:
        return sqlite3.SQLITE_OK
    return sqlite3.SQLITE_DENY


def _run_sqlite(engine: Any, sql: str, limits: Limits | None = None) -> pd.DataFrame:
    """The statement on a ``mode=ro`` connection with ``query_only`` and the authorizer; a
    progress handler interrupts it past the time limit."""
    limits = limits or Limits()
    raw = engine.raw_connection()
    conn: sqlite3.Connection = raw.driver_connection
    deadline = None if limits.timeout_s is None else time.monotonic() + limits.timeout_s
    try:
        conn.execute("PRAGMA query_only=ON")
        conn.set_authorizer(_sqlite_authorizer)
        if deadline is not None:
            conn.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
        try:
            cursor = conn.execute(sql)  # refuses a second statement
            df = _frame(cursor, limits.max_rows)
        except (sqlite3.Error, sqlite3.Warning) as exc:
            if deadline is not None and time.monotonic() > deadline and "interrupt" in str(exc):
                raise _timed_out(limits) from None
            raise _refused(exc) from None
        if conn.in_transaction:
            raise _refused("the statement opened a transaction")
        return df
    finally:
        conn.set_authorizer(None)
        conn.set_progress_handler(None, 0)
        raw.invalidate()  # never back to the pool


# --- PostgreSQL ------------------------------------------------------------------------------


def ensure_reader_role(db_url: str) -> bool:
    """Create (if the connecting user may) :data:`READER_ROLE`, grant it ``SELECT`` on the
    current schema's tables and make the user a member; ``False`` when it can't be used.

    Optional defence in depth: a user who can't create roles still gets the read-only guard.
    Runs on its own short autocommit connection, never the query's.
    """
    engine = make_engine(db_url)
    raw = engine.raw_connection()
    conn: psycopg.Connection[Any] = raw.driver_connection
    role = pgsql.Identifier(READER_ROLE)
    try:
        conn.rollback()
        conn.autocommit = True
        conn.execute("SET lock_timeout = '2s'")
        me = conn.execute(
            "SELECT rolsuper, rolcreaterole, current_schema() FROM pg_roles"
            " WHERE rolname = current_user"
        ).fetchone()
        exists = conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s", [READER_ROLE])
        if exists.fetchone() is None:
            if me is None or not (me[0] or me[1]):
                return False
            _try(conn, pgsql.SQL("CREATE ROLE {} NOLOGIN").format(role))
        schema = pgsql.Identifier(me[2] if me and me[2] else "public")
        for stmt in (
            pgsql.SQL("GRANT USAGE ON SCHEMA {} TO {}").format(schema, role),
            pgsql.SQL("GRANT SELECT ON ALL TABLES IN SCHEMA {} TO {}").format(schema, role),
            pgsql.SQL("GRANT {} TO CURRENT_USER").format(role),
        ):
            _try(conn, stmt)
        return True
    except psycopg.Error:
        return False
    finally:
        raw.invalidate()
        engine.dispose()


def _try(conn: psycopg.Connection[Any], stmt: pgsql.Composable) -> None:
    """Run ``stmt``, ignoring refusals (a concurrent creation, grants the user can't give)."""
    with contextlib.suppress(psycopg.Error):
        conn.execute(stmt)


def _run_postgres(engine: Any, db_url: str, sql: str, limits: Limits | None = None) -> pd.DataFrame:
    """The statement in a read-only transaction ccalib opened, as a reader role if it can:
    ``ccalib db init-roles``'s :data:`~service.store.roles.READER` when the user is its
    member, else :data:`READER_ROLE` where the user may create it."""
    limits = limits or Limits()
    role = _init_roles_reader(engine) or (READER_ROLE if ensure_reader_role(db_url) else None)
    raw = engine.raw_connection()
    conn: psycopg.Connection[Any] = raw.driver_connection
    try:
        try:
            conn.rollback()
            conn.autocommit = False
            conn.read_only = True  # psycopg opens the transaction with BEGIN READ ONLY
            conn.execute("SET TRANSACTION READ ONLY")
            if role is not None:
                _set_reader_role(conn, role)
            if limits.timeout_s is not None:
                ms = max(1, round(limits.timeout_s * 1000))
                conn.execute(
                    pgsql.SQL("SET LOCAL statement_timeout = {}").format(pgsql.Literal(ms))
                )
            conn.execute("SET LOCAL ccalib.query_guard = 'on'")  # gone if the transaction ends
            conn.execute("SELECT 1")  # the snapshot: now the server refuses READ WRITE
            conn.prepare_threshold = 0
            cursor = conn.cursor()
            cursor.execute(sql, prepare=True)  # extended protocol: one statement only
            df = _frame(cursor, limits.max_rows)
        except psycopg.errors.QueryCanceled:
            raise _timed_out(limits) from None
        except psycopg.Error as exc:
            raise _refused(_pg_reason(exc)) from None
        if not _still_guarded(conn):
            raise _refused("the statement ended ccalib's read-only transaction")
        conn.rollback()
        return df
    finally:
        raw.invalidate()  # its session settings never reach another query


def _still_guarded(conn: psycopg.Connection[Any]) -> bool:
    """Whether the statement left ccalib's transaction open (no ``COMMIT AND CHAIN``)."""
    if conn.info.transaction_status != TransactionStatus.INTRANS:
        return False
    try:
        row = conn.execute("SELECT current_setting('ccalib.query_guard', true)").fetchone()
    except psycopg.Error:
        return False
    return row is not None and row[0] == "on"


def _init_roles_reader(engine: Any) -> str | None:
    """The read-only role of ``ccalib db init-roles`` if it exists and the connecting user is
    a member of it (its driver and owner roles are), else None."""
    from service.store.roles import READER

    raw = engine.raw_connection()
    conn: psycopg.Connection[Any] = raw.driver_connection
    try:
        conn.rollback()
        row = conn.execute(
            "SELECT pg_has_role(current_user, oid, 'MEMBER') FROM pg_roles WHERE rolname = %s",
            [READER],
        ).fetchone()
        conn.rollback()
        return READER if row is not None and row[0] else None
    except psycopg.Error:
        return None
    finally:
        raw.invalidate()


def _set_reader_role(conn: psycopg.Connection[Any], role: str = READER_ROLE) -> None:
    """``SET LOCAL ROLE`` to ``role``, unless the user isn't allowed (then no change)."""
    with contextlib.suppress(psycopg.Error), conn.transaction():  # a savepoint
        conn.execute(pgsql.SQL("SET LOCAL ROLE {}").format(pgsql.Identifier(role)))


def _pg_reason(exc: psycopg.Error) -> str:
    diag = exc.diag
    return diag.message_primary or str(exc).strip()
