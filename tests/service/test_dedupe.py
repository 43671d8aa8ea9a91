"""A workspace's artefacts stored once by content: equal files become hard links to one file,
every path reads as before, and rewriting one path (as ccalib and MLflow write: a new file
renamed over it) leaves the others as they were."""

from __future__ import annotations

from pathlib import Path

from service.store.artefacts import ArtefactStore
from service.store.dedupe import deduplicate, stored_bytes


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def test_equal_files_are_stored_once(tmp_path: Path) -> None:
    agent, other = b"a" * 1000, b"b" * 1000  # the same size, other bytes: never linked
    paths = [
        tmp_path / "artifacts/models/k.zip",
        tmp_path / "mlartifacts/tiny/run1/artifacts/model/k.zip",
        tmp_path / "mlartifacts/tiny/run2/artifacts/policy/artifacts/k.zip",
        tmp_path / "mlartifacts/tiny/run3/artifacts/policy/artifacts/k.zip",
    ]
    for p in paths:
        _write(p, agent)
    _write(tmp_path / "artifacts/models/j.zip", other)
    _write(tmp_path / "reports/tiny/report.md", agent)  # reports are rewritten in place: left
    assert stored_bytes(tmp_path) == 5000
    done = deduplicate(tmp_path)
    assert (done.before, done.after, done.linked) == (5000, 2000, 3)
    assert len({p.stat().st_ino for p in paths}) == 1 and paths[0].stat().st_nlink == 4
    assert all(p.read_bytes() == agent for p in paths)
    assert (tmp_path / "artifacts/models/j.zip").stat().st_nlink == 1
    assert (tmp_path / "reports/tiny/report.md").stat().st_nlink == 1
    again = deduplicate(tmp_path)  # idempotent
    assert (again.before, again.after, again.linked) == (2000, 2000, 0)


def test_rewriting_one_path_leaves_the_others(tmp_path: Path) -> None:
    art = ArtefactStore(tmp_path / "artifacts")
    art.write("models/k.zip", b"old bytes")
    _write(tmp_path / "mlartifacts/e/r/artifacts/model/k.zip", b"old bytes")
    deduplicate(tmp_path)
    art.write("models/k.zip", b"new bytes")  # a temporary file renamed over the path
    assert art.read("models/k.zip") == b"new bytes"
    assert (tmp_path / "mlartifacts/e/r/artifacts/model/k.zip").read_bytes() == b"old bytes"


def test_files_linked_before_follow_the_first(tmp_path: Path) -> None:
    a, b = tmp_path / "artifacts/a", tmp_path / "mlartifacts/b"
    _write(a, b"same")
    _write(b, b"same")
    c = tmp_path / "mlartifacts/c"
    c.hardlink_to(b)  # b and c already one file, a another copy
    done = deduplicate(tmp_path)
    assert done.after == 4 and len({p.stat().st_ino for p in (a, b, c)}) == 1
