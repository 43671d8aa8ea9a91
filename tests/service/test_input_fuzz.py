"""Bad input never crashes and never writes: hypothesis draws ``ccalib query`` text and spec YAML
text; each command either works or exits 1 or 2 with a message, never an uncaught exception
(a traceback), and the results database, the workspace and the spec's folder are left as they
were."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import text
from test_service_query_guard import snapshot
from typer.testing import CliRunner

from service.cli.app import app
from service.store.database import Store

FUZZ = settings(
    max_examples=int(os.environ.get("CCALIB_FUZZ_EXAMPLES", 60)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
SQL_WORDS = [
    "SELECT", "FROM", "WHERE", "jobs", "experiments", "count(*)", "*", "1", "'x'", ";", "--",
    "/*", "*/", "(", ")", "DELETE", "DROP", "TABLE", "INSERT", "INTO", "VALUES", "UPDATE",
    "SET", "ATTACH", "PRAGMA", "WITH", "AS", "UNION", "ALL", "ORDER", "BY", "LIMIT", "key",
    "status", "=", "\n", "BEGIN", "COMMIT", "VACUUM", "EXPLAIN", "NULL", "'", '"', "\\",
]  # fmt: skip


def _files(root: Path) -> dict[str, str]:
    """Every file below ``root`` -> the sha256 of its bytes."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _no_traceback(result) -> None:  # type: ignore[no-untyped-def]
    """A command's outcome: success or a handled exit, never an uncaught exception."""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(f"uncaught {type(result.exception).__name__}: {result.exception}")
    assert result.exit_code in (0, 1, 2), result.output
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def seeded_db(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('fuzz-db') / 'results.db'}"
    with Store(url) as store:
        store.register_experiment("e", {}, "h")
        with store.engine.begin() as conn:
            conn.execute(text(
                "INSERT INTO jobs (key, kind, status, payload, attempts, created_at) "
                "VALUES ('k1', 'train', 'done', '{}', 1, '2026-01-01')"
            ))  # fmt: skip
    return url


@FUZZ
@given(
    st.one_of(
        st.lists(st.sampled_from(SQL_WORDS), max_size=12).map(" ".join),
        st.text(max_size=60),
    )
)
def test_query_text_never_crashes_and_never_writes(seeded_db: str, sql: str) -> None:
    before = snapshot(seeded_db)
    result = CliRunner().invoke(app, ["query", "--db", seeded_db, "--format", "json", "--", sql])
    _no_traceback(result)
    assert snapshot(seeded_db) == before


_YAML_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 10**6), st.floats(allow_nan=True), st.text(max_size=8)
)
_YAML_VALUES = st.recursive(
    _YAML_SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=10), inner, max_size=4)
    ),
    max_leaves=12,
)
_SPEC_KEYS = ["name", "env", "agents", "calibration", "evaluation", "report", "physics", "seeds"]


@FUZZ
@given(
    st.one_of(
        st.text(max_size=80),  # any text, YAML or not
        st.dictionaries(st.sampled_from(_SPEC_KEYS), _YAML_VALUES, max_size=6).map(
            lambda d: yaml.safe_dump(d, sort_keys=False)
        ),
    )
)
def test_spec_text_never_crashes_and_never_writes(tmp_path: Path, spec_text: str) -> None:
    folder = tmp_path / "spec-fuzz"
    folder.mkdir(exist_ok=True)
    for old in folder.iterdir():
        old.unlink()
    spec = folder / "spec.yaml"
    spec.write_text(spec_text, encoding="utf-8", errors="surrogatepass")
    workspace = tmp_path / "ws"  # not created: a plan must not create it
    before = _files(folder)
    result = CliRunner().invoke(app, ["plan", str(spec), "-w", str(workspace)])
    _no_traceback(result)
    assert result.exit_code in (0, 2), result.output
    assert _files(folder) == before
    assert not workspace.exists()
