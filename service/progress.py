"""Live progress of an experiment in the terminal (rich), and the ``ccalib status`` table."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

KINDS = ("train", "calibrate", "evaluate")
STATES = ("done", "running", "pending", "skipped", "failed", "blocked")


def status_table(
    name: str, status: str, counts: dict[tuple[str, str], int], eta: str | None = None
) -> Table:
    title = f"{name} [{status}]" + (f"  ETA {eta}" if eta else "")
    table = Table(title=title, title_justify="left")
    table.add_column("kind")
    for st in STATES:
        table.add_column(st, justify="right")
    for kind in KINDS:
        table.add_row(kind, *[str(counts.get((kind, st), 0)) for st in STATES])
    return table


class ProgressDisplay:
    """Jobs done / running / failed per kind with an ETA, refreshed as results stream in."""

    def __init__(self, console: Console, enabled: bool = True) -> None:
        self.console = console
        self.enabled = enabled
        self.live: Live | None = None
        self.last_line: tuple[int, int] | None = None
        self.start = time.monotonic()
        self.first_done: int | None = None

    def __enter__(self) -> ProgressDisplay:
        if self.enabled and self.console.is_terminal:
            self.live = Live(console=self.console, refresh_per_second=2, transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.live.__exit__(*exc)

    def update(self, summary: Any, running: dict[str, int]) -> None:
        counts = dict(summary.counts)
        for kind, n in running.items():  # the store says running; the driver knows which
            counts[(kind, "running")] = n
        done = sum(n for (_, st), n in counts.items() if st == "done")
        left = sum(n for (_, st), n in counts.items() if st in ("pending", "running"))
        eta = None
        if self.first_done is None:
            self.first_done = done
        executed = done - self.first_done
        if executed > 0 and left:
            per_job = (time.monotonic() - self.start) / executed
            eta = f"{per_job * left:.0f} s"
        if self.live is not None:
            self.live.update(status_table("progress", f"{done} done, {left} to go", counts, eta))
        elif self.enabled and (done, left) != self.last_line:
            # not a terminal (a log file, `ray job logs`): one line whenever a job finishes
            self.last_line = (done, left)
            kinds = ", ".join(
                f"{k} {counts.get((k, 'done'), 0)}/{sum(n for (kk, _), n in counts.items() if kk == k)}"
                for k in KINDS
            )
            failed = sum(n for (_, st), n in counts.items() if st in ("failed", "blocked"))
            line = f"progress: {done} done, {left} to go ({kinds})"
            line += f", {failed} failed/blocked" if failed else ""
            line += f", ETA {eta}" if eta else ""
            self.console.print(line, markup=False, highlight=False)
