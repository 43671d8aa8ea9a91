"""Where an experiment's files live (DESIGN.md §3, "Embedded defaults").

<workspace>/results.db      the results database (SQLite), unless --db names another
<workspace>/mlflow.db       the MLflow tracking store, unless --mlflow names another
<workspace>/mlartifacts/    MLflow artefacts of the embedded store
<workspace>/artifacts/      models, calibrators, per-episode returns (content-keyed)
<workspace>/reports/<exp>/  Markdown reports, CSV tables and figures
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from service.artefacts import ArtefactStore
from service.store import Store, sqlite_url

DEFAULT_WORKSPACE = "ccalib-workspace"


@dataclass(frozen=True)
class Workspace:
    root: Path
    db_url: str
    mlflow_uri: str

    @classmethod
    def resolve(
        cls, root: str | Path | None = None, db: str | None = None, mlflow: str | None = None
    ) -> Workspace:
        base = Path(root or os.environ.get("CCALIB_WORKSPACE") or DEFAULT_WORKSPACE).resolve()
        db_url = db or os.environ.get("CCALIB_DB_URL") or sqlite_url(base / "results.db")
        mlflow_uri = (
            mlflow or os.environ.get("MLFLOW_TRACKING_URI") or sqlite_url(base / "mlflow.db")
        )
        return cls(base, db_url, mlflow_uri)

    @property
    def embedded_mlflow(self) -> bool:
        return self.mlflow_uri == sqlite_url(self.root / "mlflow.db")

    @property
    def mlflow_artifacts(self) -> Path:
        return self.root / "mlartifacts"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    def artefacts(self) -> ArtefactStore:
        return ArtefactStore(self.root / "artifacts")

    def store(self) -> Store:
        self.root.mkdir(parents=True, exist_ok=True)
        return Store(self.db_url)

    def tracker(self, store: Store):  # noqa: ANN201 — imports MLflow lazily
        from service.tracking import Tracker

        self.root.mkdir(parents=True, exist_ok=True)
        root = self.mlflow_artifacts if self.embedded_mlflow else None
        return Tracker(store, self.artefacts(), self.mlflow_uri, artifact_root=root)
