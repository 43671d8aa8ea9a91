"""The bundle format: experiments as files that travel (docs/store.md#bundles).

A bundle is a directory, or the same files in one ``.tar`` / ``.tar.gz`` archive (the name
decides; inside it the files are in one folder named after the archive, and a tar of a bundle
directory reads too), of open formats only:

    manifest.json              format and versions, experiments and spec hashes, job keys,
                               the agents' environment fingerprints, every file's sha256
    experiments.json           the experiments: spec, spec hash, status, their jobs' links
    jobs.json                  the job rows: kind, payload, parents, status, times
    agents.json                the agents rows
    calibrators.json           the calibrators rows
    evaluations.csv            the evaluations rows
    ratios.csv                 the per-seed ratios of each experiment
    models/<key>.zip           an agent's inference weights (ccalib.agents.inference)
    models/<key>.curve.json    its training curve
    calibrators/<key>/...      a calibrator's files (json + npz, ccalib.calibration.io)
    coverage/<key>.npz         its coverage arrays
    returns/<key>.npz          an evaluation's per-episode returns

:func:`write_bundle` writes the files and the manifest deterministically (sorted, fixed
archive times and owners): the same content gives the same bytes. :func:`read_bundle` checks
everything before a caller may write anything: the manifest's format and version, that every
file it lists is there with its size and sha256 and nothing else is, that each path is a plain
relative one, and that each file is of the kind its path says, read as data: JSON, CSV text,
npz arrays with ``allow_pickle=False``, agents' torch weights with ``weights_only=True``. A
pickle in any form is refused. A refusal is a :class:`BundleError` naming the item.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import os
import re
import shutil
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "ccalib-bundle"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
TABLES = ("experiments.json", "jobs.json", "agents.json", "calibrators.json",
          "evaluations.csv", "ratios.csv")  # fmt: skip
ARCHIVES = (".tar", ".tar.gz", ".tgz")
_PATH = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")
_KEY = r"[0-9a-f]{64}"
# every path of an artefact in a bundle, and what it holds
_KINDS = (
    (re.compile(rf"models/{_KEY}\.zip"), "agent"),
    (re.compile(rf"models/{_KEY}\.curve\.json"), "json"),
    (re.compile(rf"calibrators/{_KEY}/[A-Za-z0-9_.-]+\.json"), "json"),
    (re.compile(rf"calibrators/{_KEY}/[A-Za-z0-9_.-]+\.npz"), "npz"),
    (re.compile(rf"(coverage|returns)/{_KEY}\.npz"), "npz"),
)
PICKLE_SUFFIXES = (".pkl", ".pickle", ".pt", ".pth", ".joblib", ".npy")


class BundleError(ValueError):
    """A bundle refused: ``item`` is the file, job or experiment at fault."""

    def __init__(self, item: str, why: str) -> None:
        super().__init__(f"{item}: {why}")
        self.item, self.why = item, why


@dataclass(frozen=True)
class Bundle:
    """A bundle read and checked: its manifest and every file's bytes by path."""

    manifest: dict[str, Any]
    files: dict[str, bytes]

    def json(self, path: str) -> Any:
        return json.loads(self.files[path])

    def text(self, path: str) -> str:
        return self.files[path].decode()


def sha256(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


def canonical(obj: Any) -> bytes:
    """``obj`` as the bundle's JSON: sorted keys, two-space indents, NaN refused."""
    return (json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()


def is_archive(path: Path) -> bool:
    return path.name.endswith(ARCHIVES)


# ---- writing ----


def write_bundle(out: Path, manifest: dict[str, Any], files: dict[str, bytes]) -> dict[str, Any]:
    """Write ``files`` and the manifest (``manifest`` with ``format``, ``format_version`` and
    each file's sha256 and size) to ``out``: a directory, or a tar archive when the name ends
    in .tar, .tar.gz or .tgz. Nothing is left at ``out`` if writing fails; an existing
    ``out`` is refused (FileExistsError). Returns the manifest written."""
    if out.exists():
        raise FileExistsError(f"{out} exists; give a new path")
    manifest = {
        **manifest,
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "files": {p: {"sha256": sha256(b), "size": len(b)} for p, b in sorted(files.items())},
    }
    everything = {MANIFEST: canonical(manifest), **files}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-bundle-", dir=out.parent))
    try:
        if is_archive(out):
            target = tmp / "bundle"
            top = archive_folder(out)
            files_in = {f"{top}/{rel}": blob for rel, blob in everything.items()}
            target.write_bytes(_tar(files_in, gz=not out.name.endswith(".tar")))
        else:
            target = tmp / "bundle"
            for rel, blob in everything.items():
                path = target / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(blob)
        os.rename(target, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return manifest


def archive_folder(path: Path) -> str:
    """The one folder an archive's files are in (``tiny.tar.gz``: ``tiny``), so that
    ``tar xf`` gives the bundle's directory back instead of spilling its files."""
    name = path.name
    for suffix in ARCHIVES:
        name = name.removesuffix(suffix)
    return name if _PATH.fullmatch(name) and name not in (".", "..") else "bundle"


def _tar(files: dict[str, bytes], gz: bool) -> bytes:
    """A tar of ``files`` (sorted, time 0, owner 0, mode 0644): the same files, the same bytes."""
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for rel in sorted(files):
            info = tarfile.TarInfo(rel)
            info.size, info.mtime, info.mode = len(files[rel]), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(files[rel]))
    if not gz:
        return raw.getvalue()
    packed = io.BytesIO()
    with gzip.GzipFile(fileobj=packed, mode="wb", mtime=0, filename="") as z:
        z.write(raw.getvalue())
    return packed.getvalue()


# ---- reading ----


def _safe(rel: str) -> str:
    if not _PATH.fullmatch(rel) or any(part in (".", "..") for part in rel.split("/")):
        raise BundleError(rel, "not a plain relative path; a bundle holds no other")
    return rel


def _from_dir(root: Path) -> dict[str, bytes]:
    files: dict[str, bytes] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_symlink():
            raise BundleError(rel, "a symbolic link; a bundle holds plain files only")
        if path.is_file():
            files[_safe(rel)] = path.read_bytes()
        elif not path.is_dir():
            raise BundleError(rel, "not a plain file")
    return files


def _from_tar(path: Path) -> dict[str, bytes]:
    files: dict[str, bytes] = {}
    try:
        with tarfile.open(path, mode="r:*") as tar:
            for member in tar:
                rel = member.name.removeprefix("./")
                if member.isdir():
                    continue
                if not member.isfile():
                    raise BundleError(rel, "not a plain file (a link or device in the archive)")
                if rel in files:
                    raise BundleError(rel, "in the archive twice")
                handle = tar.extractfile(member)
                assert handle is not None
                files[_safe(rel)] = handle.read()
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise BundleError(path.name, f"not a readable tar archive: {exc}") from None
    tops = {rel.split("/", 1)[0] for rel in files}
    if MANIFEST not in files and len(tops) == 1 and all("/" in rel for rel in files):
        top = tops.pop()  # the bundle's folder (archive_folder), or a tar of the directory
        files = {rel.split("/", 1)[1]: blob for rel, blob in files.items()}
        if MANIFEST not in files:
            raise BundleError(f"{top}/{MANIFEST}", "missing: not a ccalib bundle")
    return files


def read_bundle(path: Path) -> Bundle:
    """The bundle at ``path`` (a directory or a tar archive), every check of the module
    docstring passed; BundleError naming the first item at fault otherwise."""
    if not path.exists():
        raise BundleError(str(path), "no such bundle")
    files = _from_dir(path) if path.is_dir() else _from_tar(path)
    if MANIFEST not in files:
        raise BundleError(MANIFEST, "missing: not a ccalib bundle")
    try:
        manifest = json.loads(files.pop(MANIFEST))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(MANIFEST, f"not JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise BundleError(MANIFEST, f"not a ccalib bundle manifest (format {FORMAT!r})")
    version = manifest.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise BundleError(MANIFEST, f"format_version {version!r}; allowed: an integer >= 1")
    if version > FORMAT_VERSION:
        raise BundleError(
            MANIFEST,
            f"bundle format {version} is newer than this ccalib reads ({FORMAT_VERSION}): "
            f"written by ccalib {manifest.get('ccalib_version')}; upgrade ccalib to import it",
        )
    listed = manifest.get("files")
    if not isinstance(listed, dict):
        raise BundleError(MANIFEST, "no 'files' object")
    for rel in sorted(listed):
        entry = listed[rel]
        if rel not in files:
            raise BundleError(_safe(rel), "listed in the manifest but missing")
        blob = files[rel]
        if not isinstance(entry, dict) or entry.get("size") != len(blob):
            raise BundleError(rel, f"{len(blob)} bytes; the manifest says {entry}")
        if entry.get("sha256") != sha256(blob):
            raise BundleError(rel, "its sha256 is not the manifest's: the file was changed")
    for rel in sorted(set(files) - set(listed)):
        raise BundleError(rel, "not listed in the manifest")
    for rel in sorted(files):
        check_file(rel, files[rel])
    for table in TABLES:
        if table not in files:
            raise BundleError(table, "missing: every bundle has it")
    return Bundle(manifest, files)


def _is_pickle(blob: bytes) -> bool:
    """A pickle of protocol 2 or later starts with PROTO (0x80) and its protocol number."""
    return len(blob) >= 2 and blob[0] == 0x80 and 2 <= blob[1] <= 5


def check_file(rel: str, blob: bytes) -> None:
    """BundleError unless ``blob`` is the kind of data its path ``rel`` holds, read as data."""
    if rel.endswith(PICKLE_SUFFIXES) or _is_pickle(blob):
        raise BundleError(rel, "a pickle (or a file named as one): a bundle holds no pickle")
    if rel in TABLES:
        kind = rel.rsplit(".", 1)[1]
    else:
        kind = next((k for pattern, k in _KINDS if pattern.fullmatch(rel)), "")
    if not kind:
        raise BundleError(rel, "not a file a bundle holds (see docs/store.md#bundles)")
    try:
        if kind == "json":
            json.loads(blob)
        elif kind == "csv":
            blob.decode()
        elif kind == "npz":
            _check_npz(blob)
        else:
            _check_agent(blob, rel)
    except BundleError:
        raise
    except Exception as exc:  # noqa: BLE001 — any failure to read it as data is a refusal
        raise BundleError(
            rel, f"not readable as {kind} data: {type(exc).__name__}: {exc}"
        ) from None


def _check_npz(blob: bytes) -> None:
    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        for name in z.namelist():
            if not name.endswith(".npy"):
                raise ValueError(f"entry {name!r} is not an array")
    with np.load(io.BytesIO(blob), allow_pickle=False) as arrays:
        for name in arrays.files:
            arrays[name]  # an object array (a pickle) raises here


def _check_agent(blob: bytes, rel: str) -> None:
    """Inference weights (or a packed torch Q-network): their tensors read with
    ``weights_only=True``; no factory is imported, no network built."""
    import torch as th

    from ccalib.agents import torchnet

    fmt = torchnet.packed_format(blob)
    if fmt == torchnet.INFERENCE_FORMAT:
        torchnet.inference_weights(blob, rel)
        torchnet.inference_data(blob, rel)
        return
    if fmt != torchnet.FORMAT:
        raise BundleError(rel, f"format {fmt!r}; allowed: {torchnet.INFERENCE_FORMAT!r} or "
                          f"{torchnet.FORMAT!r} (inference weights)")  # fmt: skip
    _, weights = torchnet.read_packed(blob, rel, torchnet.FORMAT)
    state = th.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or not all(isinstance(v, th.Tensor) for v in state.values()):
        raise BundleError(rel, "its weights are not a state_dict of tensors")
