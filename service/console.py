"""ccalib's own terminal output: its stdout and stderr consoles, and a run's closing lines.

Only what is printed through :data:`out` and :data:`err` reaches the terminal during a run;
third-party output goes to the workspace's log file (:mod:`service.logs`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.console import Console

out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)


def closing_lines(summary: Any, ws: Any, report_md: Path, log: Path) -> list[str]:
    """What a run did and where everything is: jobs run, results database, MLflow store,
    report and log file (``summary`` a scheduler ``RunSummary``, ``ws`` a ``Workspace``)."""
    executed = ", ".join(f"{k}: {v}" for k, v in sorted(summary.executed.items()))
    return [
        "",
        f"ran {sum(summary.executed.values())} jobs in {summary.seconds:.0f} s "
        f"({executed or 'all reused'})",
        f"results database: {ws.db_url}",
        f"MLflow store:     {ws.mlflow_uri}   (browse: ccalib ui)",
        f"report:           {report_md}",
        f"log:              {log}",
    ]
