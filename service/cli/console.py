"""ccalib's own terminal output: its stdout and stderr consoles, a run's closing lines, the
report and comparison tables, and DataFrames as a table, CSV or JSON.

Only what is printed through :data:`out` and :data:`err` reaches the terminal during a run;
third-party output goes to the workspace's log file (:mod:`service.cli.logs`).
"""

from __future__ import annotations

import sys
from enum import StrEnum
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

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
        f"results database: {ws.db_shown}",
        f"MLflow store:     {ws.mlflow_shown}   (browse: ccalib ui)",
        f"report:           {report_md}",
        f"log:              {log}",
    ]


def print_report(rep) -> None:  # noqa: ANN001
    if not rep.has_ratios:
        out.print(f"{rep.name}: no improvement ratios yet (no calibrated evaluation is done)",
                  markup=False)  # fmt: skip
        _print_kept(rep)
        return
    table = Table(title=f"{rep.name}: IQM improvement ratio over seeds ({rep.spec.env})")
    for col in ("algo", "method", rep.spec.shift_param(), "IQM ratio", "95 % CI", "seeds"):
        table.add_column(col, justify="right")
    for r in rep.summary.itertuples():
        where = "mean over grid" if r.scope == "overall" else f"{r.shift_value:g}"
        style = "bold" if r.scope == "overall" else None
        table.add_row(
            r.algo,
            r.method,
            where,
            f"{r.iqm:.3f}",
            f"{r.ci_lo:.3f} – {r.ci_hi:.3f}",
            str(r.n_seeds),
            style=style,
        )
    out.print(table)
    _print_kept(rep)


def _print_kept(rep) -> None:  # noqa: ANN001
    kept = rep.kept_agents()
    out.print(f"seeds kept: {len(kept)} of {len(rep.agents)} ({', '.join(map(str, kept['seed']))})")


def comparison_table(df) -> Table:  # noqa: ANN001
    table = Table(title="headline IQM improvement ratio, side by side")
    for col in ("experiment", "env", "physics", "algo", "method", "IQM ratio", "95 % CI", "seeds"):
        table.add_column(col, justify="right")
    for r in df.itertuples():
        table.add_row(r.experiment, r.env, r.physics, r.algo, r.method, f"{r.iqm:.3f}",
                      f"{r.ci_lo:.3f} – {r.ci_hi:.3f}", str(r.n_seeds))  # fmt: skip
    return table


class Format(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"


def emit(df, fmt: Format, title: str | None) -> None:  # noqa: ANN001
    """A DataFrame on stdout as a table, CSV or JSON records."""
    if fmt is Format.csv:
        sys.stdout.write(df.to_csv(index=False))
    elif fmt is Format.json:
        sys.stdout.write(df.to_json(orient="records") + "\n")
    else:
        table = Table(title=title)
        for col in df.columns:
            table.add_column(str(col))
        for row in df.itertuples(index=False):
            table.add_row(*[f"{v:.4g}" if isinstance(v, float) else str(v) for v in row])
        out.print(table)
