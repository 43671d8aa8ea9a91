"""PostgreSQL roles for a shared results database (``ccalib db init-roles``).

Three login roles, each allowed what its job needs and no more (docs/security.md#database-roles):

* :data:`OWNER` owns the schema's tables and may create and alter them: it runs
  ``ccalib db upgrade`` (the migrations); tables it creates later reach the other two roles
  through default privileges;
* :data:`DRIVER` reads and writes rows (``SELECT, INSERT, UPDATE, DELETE``) and nothing else: no
  DDL, no ``TRUNCATE``, no new tables; it runs ``ccalib run`` / ``resume`` / ``sweep``;
* :data:`READER` only reads (``SELECT``), its sessions read-only by default and with a
  statement timeout; the other two are its members, so ``ccalib query`` on their connections
  runs as the reader (``SET LOCAL ROLE``).

The roles get no password here (a password never goes on a command line): the database's
admin sets one with psql's ``\\password ROLE``. Run by a superuser, or a role with
``CREATEROLE`` that owns the database and its tables. Idempotent: run it again after a
migration an admin ran as another role, to hand new tables to the owner.
"""

from __future__ import annotations

from typing import Any

import psycopg
from psycopg import sql as pgsql
from sqlalchemy.engine import make_url

from service.store.database import make_engine

OWNER, DRIVER, READER = "ccalib_owner", "ccalib_driver", "ccalib_reader"
READER_TIMEOUT = "60s"  # the reader's default statement_timeout


class RolesError(RuntimeError):
    """The roles could not be set up: one line naming the statement's refusal."""


def init_roles(db_url: str) -> list[str]:
    """Create (if missing) and grant the three roles on the database at ``db_url`` and its
    current schema; returns one line per role saying what it may do. One transaction: on a
    refusal nothing is changed (RolesError)."""
    backend = make_url(db_url).get_backend_name()
    if backend != "postgresql":  # checked before connecting: nothing is created
        raise RolesError(
            f"database roles need PostgreSQL, not {backend}: a SQLite file is protected by "
            "its file mode (readable and writable by its owner only)"
        )
    engine = make_engine(db_url)
    raw = engine.raw_connection()
    conn: psycopg.Connection[Any] = raw.driver_connection
    try:
        conn.rollback()
        conn.autocommit = False
        with conn.transaction():
            db, schema = conn.execute("SELECT current_database(), current_schema()").fetchone()
            _grant(conn, db, schema or "public")
    except psycopg.Error as exc:
        raise RolesError(exc.diag.message_primary or str(exc).strip()) from None
    finally:
        raw.invalidate()
        engine.dispose()
    return [
        f"{OWNER}: owns the tables of schema {schema!r}, runs migrations (ccalib db upgrade)",
        f"{DRIVER}: reads and writes rows (ccalib run, resume, sweep); no DDL",
        f"{READER}: reads only (SELECT), read-only sessions, statement_timeout "
        f"{READER_TIMEOUT}; ccalib query runs as it",
    ]


def _grant(conn: psycopg.Connection[Any], db: str, schema_name: str) -> None:
    ident = pgsql.Identifier
    owner, driver, reader = ident(OWNER), ident(DRIVER), ident(READER)
    schema, database = ident(schema_name), ident(db)
    for name in (OWNER, DRIVER, READER):
        if conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s", [name]).fetchone() is None:
            conn.execute(pgsql.SQL("CREATE ROLE {} LOGIN").format(ident(name)))
    tables = [
        r[0]
        for r in conn.execute(
            "SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace"
            " WHERE n.nspname = %s AND c.relkind IN ('r', 'p')",
            [schema_name],
        ).fetchall()
    ]
    statements = [
        pgsql.SQL("ALTER ROLE {} SET default_transaction_read_only = on").format(reader),
        pgsql.SQL("ALTER ROLE {} SET statement_timeout = {}").format(
            reader, pgsql.Literal(READER_TIMEOUT)
        ),
        pgsql.SQL("REVOKE CREATE ON SCHEMA {} FROM PUBLIC").format(schema),
        pgsql.SQL("GRANT CONNECT ON DATABASE {} TO {}, {}, {}").format(
            database, owner, driver, reader
        ),
        pgsql.SQL("GRANT USAGE, CREATE ON SCHEMA {} TO {}").format(schema, owner),
        pgsql.SQL("GRANT USAGE ON SCHEMA {} TO {}, {}").format(schema, driver, reader),
        *(
            pgsql.SQL("ALTER TABLE {}.{} OWNER TO {}").format(schema, ident(t), owner)
            for t in tables
        ),
        pgsql.SQL("GRANT SELECT, INSERT, UPDATE, DELETE ON ALL TABLES IN SCHEMA {} TO {}").format(
            schema, driver
        ),
        pgsql.SQL("GRANT USAGE, SELECT, UPDATE ON ALL SEQUENCES IN SCHEMA {} TO {}").format(
            schema, driver
        ),
        pgsql.SQL("GRANT SELECT ON ALL TABLES IN SCHEMA {} TO {}").format(schema, reader),
        pgsql.SQL(
            "ALTER DEFAULT PRIVILEGES FOR ROLE {} IN SCHEMA {}"
            " GRANT SELECT, INSERT, UPDATE, DELETE ON TABLES TO {}"
        ).format(owner, schema, driver),
        pgsql.SQL(
            "ALTER DEFAULT PRIVILEGES FOR ROLE {} IN SCHEMA {}"
            " GRANT USAGE, SELECT, UPDATE ON SEQUENCES TO {}"
        ).format(owner, schema, driver),
        pgsql.SQL(
            "ALTER DEFAULT PRIVILEGES FOR ROLE {} IN SCHEMA {} GRANT SELECT ON TABLES TO {}"
        ).format(owner, schema, reader),
        pgsql.SQL("GRANT {} TO {}, {}").format(reader, driver, owner),
    ]
    for stmt in statements:
        conn.execute(stmt)
