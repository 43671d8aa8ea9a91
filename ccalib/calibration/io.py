"""Calibrator files: a directory with ``calibrator.json`` (metadata) and ``arrays.npz``.

No pickle anywhere: arrays are read with ``allow_pickle=False`` and the JSON records the
SHA-256 of the npz file, so a truncated, swapped or edited file is rejected with a clear error.
The same files travel between processes as ``{file name: bytes}`` (:func:`dir_to_files`,
:func:`files_to_dir`); :func:`saved_class` reads which class wrote them.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

FORMAT_VERSION = 1
META_NAME = "calibrator.json"
ARRAYS_NAME = "arrays.npz"

T = TypeVar("T")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_calibrator(
    path: str | os.PathLike[str], cls_name: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]
) -> Path:
    """Write ``arrays`` and JSON-able ``meta`` for class ``cls_name`` into directory ``path``."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / ARRAYS_NAME
    with npz.open("wb") as fh:
        np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    doc = {
        "format_version": FORMAT_VERSION,
        "class": cls_name,
        "arrays_sha256": _sha256(npz),
        "array_names": sorted(arrays),
        "meta": meta,
    }
    (out / META_NAME).write_text(json.dumps(doc, indent=2, sort_keys=True))
    return out


def load_calibrator(
    path: str | os.PathLike[str], cls_name: str
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read back ``(meta, arrays)``; ValueError/FileNotFoundError naming what is wrong."""
    src = Path(path)
    meta_path, npz = src / META_NAME, src / ARRAYS_NAME
    for p in (meta_path, npz):
        if not p.is_file():
            raise FileNotFoundError(
                f"calibrator file missing: {p} (expected a directory from save)"
            )
    try:
        doc = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{meta_path} is not valid JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{meta_path}: unsupported format_version {doc.get('format_version')!r}")
    if doc.get("class") != cls_name:
        raise ValueError(f"{src} holds a {doc.get('class')!r}, cannot load it as {cls_name}")
    if doc.get("arrays_sha256") != _sha256(npz):
        raise ValueError(f"{npz} does not match the checksum in {meta_path} (corrupt or edited)")
    with np.load(npz, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    if sorted(arrays) != doc.get("array_names"):
        raise ValueError(f"{npz} holds arrays {sorted(arrays)}, expected {doc.get('array_names')}")
    return doc["meta"], arrays


def dir_to_files(save: Callable[[Path], object]) -> dict[str, bytes]:
    """Run ``save(directory)`` into a temporary directory -> ``{file name: bytes}``."""
    with tempfile.TemporaryDirectory() as d:
        target = Path(d) / "calibrator"
        save(target)
        return {p.name: p.read_bytes() for p in sorted(target.iterdir()) if p.is_file()}


def files_to_dir(files: Mapping[str, bytes], load: Callable[[Path], T]) -> T:
    """Write ``{file name: bytes}`` into a temporary directory and return ``load(directory)``.

    Only the base name of every file is used, so a name cannot escape the directory."""
    with tempfile.TemporaryDirectory() as d:
        target = Path(d) / "calibrator"
        target.mkdir()
        for name, blob in files.items():
            (target / Path(name).name).write_bytes(blob)
        return load(target)


def saved_class(files: Mapping[str, bytes]) -> str:
    """The class name recorded in the ``calibrator.json`` of ``{file name: bytes}``."""
    if META_NAME not in files:
        raise ValueError(f"calibrator files lack {META_NAME} (got {sorted(files)})")
    try:
        doc = json.loads(files[META_NAME])
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{META_NAME} is not valid JSON: {err}") from err
    cls_name = doc.get("class") if isinstance(doc, dict) else None
    if not isinstance(cls_name, str):
        raise ValueError(f"{META_NAME} names no calibrator class")
    return cls_name
