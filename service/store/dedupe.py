"""A workspace's artefacts stored once by content (docs/store.md#one-copy-of-each-artefact).

The same bytes sit at several paths of a workspace: an agent's zip under ``artifacts/models/``,
as the MLflow train run's model, and in the calibrated pyfunc policy of each of its
calibrators; a calibrator's files under ``artifacts/calibrators/``, as the calibrator run's
artefacts and in its policy; and once more per experiment that shares the job.
:func:`deduplicate` makes every path of the same content (size and sha256) a hard link to one
file, so it is stored once whatever refers to it, and every path still reads as before.

This is safe because nothing in a workspace writes an artefact in place: ccalib writes a
temporary file and renames it over the path (:mod:`service.store.artefacts`), which replaces
that one path and leaves the other links alone, and MLflow's local store does the same for a
file it logs and writes each run's files into that run's own new folder. Only
``artifacts/`` and the embedded MLflow store's ``mlartifacts/`` are considered (reports are
rewritten in place). A file system without hard links leaves every file as it is.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

FOLDERS = ("artifacts", "mlartifacts")


@dataclass(frozen=True)
class Dedupe:
    """Bytes stored (each file counted once) before and after, and the paths linked."""

    before: int
    after: int
    linked: int


def stored_bytes(root: Path, folders: tuple[str, ...] = FOLDERS) -> int:
    """The bytes the files under ``root``'s ``folders`` take, a hard-linked file once."""
    seen: set[tuple[int, int]] = set()
    total = 0
    for path in _files(root, folders):
        st = path.stat()
        if (st.st_dev, st.st_ino) not in seen:
            seen.add((st.st_dev, st.st_ino))
            total += st.st_size
    return total


def _files(root: Path, folders: tuple[str, ...]) -> list[Path]:
    out: list[Path] = []
    for folder in folders:
        base = root / folder
        if base.is_dir():
            out += [
                p
                for p in sorted(base.rglob("*"))
                if p.is_file() and not p.is_symlink() and not p.name.startswith(".")
            ]  # a hidden file is a writer's temporary one (ArtefactStore.write's .tmp-*)
    return out


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def deduplicate(root: Path, folders: tuple[str, ...] = FOLDERS) -> Dedupe:
    """Hard-link every file under ``root``'s ``folders`` to the first file (in path order) of
    the same size and sha256; each link replaces its path atomically (a new link, renamed
    over it). Idempotent; files already linked are not read again."""
    before = stored_bytes(root, folders)
    by_size: dict[int, dict[tuple[int, int], Path]] = {}
    for path in _files(root, folders):
        st = path.stat()
        if st.st_size:
            by_size.setdefault(st.st_size, {}).setdefault((st.st_dev, st.st_ino), path)
    linked = 0
    for inodes in by_size.values():
        if len(inodes) < 2:
            continue
        first: dict[str, Path] = {}
        for path in inodes.values():  # one path per inode: the others follow it
            keep = first.setdefault(_digest(path), path)
            if keep is path:
                continue
            linked += _link_all(keep, path, root, folders)
    return Dedupe(before, stored_bytes(root, folders), linked)


def _link_all(keep: Path, other: Path, root: Path, folders: tuple[str, ...]) -> int:
    """Point every path of ``other``'s inode at ``keep``'s; returns how many were linked."""
    inode = other.stat().st_ino
    paths = [p for p in _files(root, folders) if p.stat().st_ino == inode] if (
        other.stat().st_nlink > 1
    ) else [other]  # fmt: skip
    n = 0
    for path in paths:
        tmp = path.with_name(f".tmp-link-{os.getpid()}-{path.name}")
        try:
            os.link(keep, tmp)
            os.replace(tmp, path)
            n += 1
        except OSError:  # no hard links here (another device, a file system without them)
            tmp.unlink(missing_ok=True)
    return n
