"""Where an experiment's files live (docs/architecture.md#workspace), and the handles a
driver process opens on them.

<workspace>/results.db      the results database (SQLite), unless --db names another
<workspace>/mlflow.db       the MLflow tracking store, unless --mlflow names another
<workspace>/mlartifacts/    MLflow artefacts of the embedded store
<workspace>/artifacts/      models, calibrators, per-episode returns (content-keyed)
<workspace>/reports/<exp>/  Markdown reports, CSV tables and figures
<workspace>/logs/           third-party output of each run (service.cli.logs), newest 20

A workspace holds one :class:`~service.store.Store` and one MLflow ``Tracker``, opened on first
use and kept until :meth:`Workspace.close` (or the end of a ``with`` block). Code handed a
workspace uses ``workspace.store()`` and leaves closing it to the workspace's owner.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.store.artefacts import ArtefactStore
from service.store.database import Store, sqlite_url
from service.store.migrate import serialised
from service.store.urls import shown_url

if TYPE_CHECKING:
    from service.tracking.tracker import Tracker

DEFAULT_WORKSPACE = "ccalib-workspace"


@dataclass
class _Handles:
    """What a workspace has open: its store and tracker, created under a lock."""

    store: Store | None = None
    tracker: Tracker | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass(frozen=True)
class Workspace:
    """A workspace's locations (frozen: compared and hashed by them) and its open handles."""

    root: Path
    db_url: str
    mlflow_uri: str
    _handles: _Handles = field(default_factory=_Handles, init=False, repr=False, compare=False)

    @classmethod
    def resolve(
        cls, root: str | Path | None = None, db: str | None = None, mlflow: str | None = None
    ) -> Workspace:
        """The workspace at ``root`` (or $CCALIB_WORKSPACE, or ./ccalib-workspace), with its
        database and MLflow store unless ``db`` / ``mlflow`` (or their env vars) name others."""
        base = Path(root or os.environ.get("CCALIB_WORKSPACE") or DEFAULT_WORKSPACE).resolve()
        db_url = db or os.environ.get("CCALIB_DB_URL") or sqlite_url(base / "results.db")
        mlflow_uri = (
            mlflow or os.environ.get("MLFLOW_TRACKING_URI") or sqlite_url(base / "mlflow.db")
        )
        return cls(base, db_url, mlflow_uri)

    def __repr__(self) -> str:
        """Its locations, a password in a URL masked (:func:`service.store.urls.shown_url`)."""
        return (
            f"Workspace(root={str(self.root)!r}, db_url={self.db_shown!r}, "
            f"mlflow_uri={self.mlflow_shown!r})"
        )

    @property
    def db_shown(self) -> str:
        """The results database URL as printed and logged: its password, if any, masked."""
        return shown_url(self.db_url)

    @property
    def mlflow_shown(self) -> str:
        """The MLflow tracking URI as printed and logged: its password, if any, masked."""
        return shown_url(self.mlflow_uri)

    def __reduce__(self) -> tuple[Any, tuple[Path, str, str]]:
        """Pickled by its locations only: a copy opens its own handles."""
        return (type(self), (self.root, self.db_url, self.mlflow_uri))

    def __enter__(self) -> Workspace:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def embedded_mlflow(self) -> bool:
        return self.mlflow_uri == sqlite_url(self.root / "mlflow.db")

    @property
    def mlflow_artifacts(self) -> Path:
        return self.root / "mlartifacts"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    @property
    def logs(self) -> Path:
        """The folder of the runs' log files (``ccalib-<time>-<pid>.log``, see
        :mod:`service.cli.logs`)."""
        return self.root / "logs"

    def artefacts(self) -> ArtefactStore:
        return ArtefactStore(self.root / "artifacts")

    def store(self) -> Store:
        """The workspace's results database: created and migrated on first use, then the same
        :class:`Store` on every call until :meth:`close`."""
        h = self._handles
        with h.lock:
            if h.store is None:
                self.root.mkdir(parents=True, exist_ok=True)
                h.store = Store(self.db_url)
            return h.store

    def tracker(self, store: Store | None = None) -> Tracker:
        """The workspace's MLflow tracker over :meth:`store`, one per workspace.

        ``store`` is accepted for older callers: the workspace's own store (or None) gives the
        workspace's tracker; another store gives a new tracker over it, not kept here.
        """
        own = self.store()
        if store is not None and store is not own:
            return self._new_tracker(store)
        h = self._handles
        with h.lock:
            if h.tracker is None:
                h.tracker = self._new_tracker(own)
            return h.tracker

    def _new_tracker(self, store: Store) -> Any:
        from service.tracking.tracker import Tracker  # MLflow is imported only when tracking

        self.root.mkdir(parents=True, exist_ok=True)
        root = self.mlflow_artifacts if self.embedded_mlflow else None
        with serialised(self.mlflow_uri):  # MLflow creates its tables on first use, racily
            return Tracker(store, self.artefacts(), self.mlflow_uri, artifact_root=root)

    def close(self) -> None:
        """Dispose of the store's engine and drop the tracker (idempotent). A later
        :meth:`store` call opens (and migrates) a new store."""
        h = self._handles
        with h.lock:
            store, h.store, h.tracker = h.store, None, None
        if store is not None:
            store.close()
