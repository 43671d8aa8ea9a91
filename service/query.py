"""Read-only access to the results database: ``ccalib query`` and a pandas helper.

The connection itself is read-only (SQLite ``mode=ro``; PostgreSQL
``default_transaction_read_only``), so a write statement is refused by the database and the
data is untouched — not merely filtered by a keyword check.
"""

from __future__ import annotations

import pandas as pd
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError, OperationalError, ProgrammingError

from service.store import make_engine


class ReadOnlyError(ValueError):
    """The statement was refused (a write, or invalid SQL)."""


def run_query(db_url: str, sql: str) -> pd.DataFrame:
    """Run one read-only SQL statement; returns its rows as a DataFrame (empty for none)."""
    try:
        engine = make_engine(db_url, readonly=True)
    except FileNotFoundError as exc:
        raise ReadOnlyError(str(exc)) from None
    try:
        with engine.connect() as conn:
            result = conn.execute(text(sql))
            if not result.returns_rows:
                conn.rollback()
                return pd.DataFrame()
            df = pd.DataFrame(result.fetchall(), columns=list(result.keys()))
            conn.rollback()
            return df
    except (OperationalError, ProgrammingError, DBAPIError) as exc:
        reason = str(exc.orig) if getattr(exc, "orig", None) is not None else str(exc)
        raise ReadOnlyError(f"query refused: {reason}") from None
    finally:
        engine.dispose()


def read_table(db_url: str, sql: str) -> pd.DataFrame:
    """The Python helper: ``read_table(url, "SELECT * FROM ratios")`` -> DataFrame."""
    return run_query(db_url, sql)
