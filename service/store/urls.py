"""Database URLs as ccalib shows them: the password masked.

A results database (or MLflow store) URL may carry a password,
``postgresql://ccalib:PASS@dbhost/ccalib``. ccalib uses it to connect and for nothing else:
every URL it prints, logs, stores or hands to a Ray job goes through :func:`shown_url`
(SQLAlchemy's ``render_as_string(hide_password=True)``, and a ``password=`` query parameter
masked too). The form to give is a URL without a password, ``postgresql://ccalib@dbhost/ccalib``:
psycopg hands the connection to libpq, which then reads the password from ``PGPASSWORD`` or
from the password file (``PGPASSFILE``, default ``~/.pgpass``, mode 0600). A URL with a
password may still come from the environment (``CCALIB_DB_URL``), never shown.
"""

from __future__ import annotations

import re

from sqlalchemy.engine import URL, make_url

MASK = "***"
_USERINFO = re.compile(r"(://[^/@\s:]*:)[^@\s]*@")  # scheme://user:PASSWORD@


def _parsed(url: str) -> URL | None:
    try:
        return make_url(url)
    except Exception:  # noqa: BLE001 — not a URL SQLAlchemy reads (a path, an http URI ...)
        return None


def has_password(url: str | None) -> bool:
    """Whether ``url`` carries a password (in its user part or as a ``password`` parameter)."""
    if not url:
        return False
    u = _parsed(url)
    if u is None:
        return bool(_USERINFO.search(url))
    return u.password is not None or "password" in u.query


def shown_url(url: str) -> str:
    """``url`` as ccalib shows it: its password, if any, replaced by ``***``; a URL without
    one is returned exactly as given."""
    if not has_password(url):
        return url
    u = _parsed(url)
    if u is None:
        return _USERINFO.sub(rf"\1{MASK}@", url)
    if "password" in u.query:
        u = u.update_query_dict({"password": MASK})
    return u.render_as_string(hide_password=True)
