"""``ccalib plan``: an experiment's job DAG, its CPU time and its wall time on N CPUs, with
nothing run and nothing written (the results database, if there is one, is opened read-only).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from service.cli.common import Db, Workspace_, fail, open_workspace, spec_or_exit
from service.cli.console import out
from service.planner.costs import JobEstimate, Rates, after, by_kind, estimate, unique, wall_time


def _duration(seconds: float) -> str:
    """``seconds`` as s, min or h, 2-3 significant digits."""
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


@dataclass(frozen=True)
class StoreFacts:
    """What the store knows about a plan's jobs: rates, the keys done, and the nominal return
    of each trained agent (train job key -> return)."""

    rates: Rates
    done: set[str]
    nominal: dict[str, float]
    note: str


def _store_facts(db_url: str, keys: list[str], train_keys: list[str]) -> StoreFacts:
    """The store's facts about ``keys`` (nominal returns: of ``train_keys``), read-only; no
    database yet: none (and nothing is created)."""
    from service.store.reads import plan_facts

    facts = plan_facts(db_url, keys, train_keys)
    if facts is None:
        return StoreFacts(Rates({}), set(), {}, "no results database yet")
    rows, done, nominal = facts
    return StoreFacts(
        Rates.from_finished(rows), done, nominal, f"{len(rows)} finished jobs in the store"
    )


def plan_estimates(spec_paths: list[Path], db_url: str) -> tuple[list[JobEstimate], str]:
    """Every job the specs need (shared jobs once), each with its expected CPU seconds. The
    dependants of an agent already trained that a spec's seed filter drops are not needed by
    that spec; agents not trained yet count in full (an upper bound)."""
    from service.planner.plan import plan

    specs = [spec_or_exit(p) for p in spec_paths]  # exit 2 on an invalid spec
    planned = [(s, plan(s)) for s in specs]
    every = unique((j, s.evaluation.chunks) for s, jobs in planned for j in jobs)
    train = [j.key for j, _ in every if j.kind == "train"]
    facts = _store_facts(db_url, [j.key for j, _ in every], train)
    needed: set[str] = set()
    for spec, jobs in planned:
        dropped = {
            j.key for j in jobs
            if j.kind == "train" and j.key in facts.nominal
            and spec.drops_agent(facts.nominal[j.key])
        }  # fmt: skip
        needed |= {j.key for j in jobs if not dropped.intersection(j.parents)}
    jobs = [(j, c) for j, c in every if j.key in needed]
    note = facts.note
    if len(jobs) < len(every):
        note += f"; the seed filter drops {len(every) - len(jobs)} jobs (not counted)"
    untrained = sum(j.kind == "train" and j.key not in facts.nominal for j, _ in jobs)
    if untrained and any(s.agents.seed_filter == "uncalibrated" for s in specs):
        note += f"; agents not trained yet count in full ({untrained})"
    return estimate(jobs, facts.rates, facts.done), note


def plan_table(estimates: list[JobEstimate]) -> Table:
    deps = after(estimates)
    table = Table(title="jobs by kind")
    for col in ("kind", "after", "jobs", "done", "CPU/job", "CPU left", "rates from"):
        left = col in ("kind", "after", "rates from")
        wraps = col == "rates from"  # the one column that may wrap, by word
        table.add_column(
            col,
            justify="left" if left else "right",
            no_wrap=not wraps,
            min_width=10 if wraps else 4,
        )
    for row in by_kind(estimates):
        table.add_row(
            row["kind"],
            ", ".join(deps.get(row["kind"], [])) or "-",
            str(row["jobs"]),
            str(row["done"]),
            _duration(row["cpu_s_per_job"]),
            _duration(row["remaining_cpu_s"]),
            row["source"],
        )
    return table


def plan(
    spec_paths: Annotated[
        list[Path], typer.Argument(metavar="SPEC.yaml", help="Experiment spec(s)")
    ],
    cpus: Annotated[
        int | None, typer.Option("--cpus", min=1, help="CPUs [default: this machine's]")
    ] = None,
    workspace: Workspace_ = None,
    db: Db = None,
) -> None:
    """The job DAG of experiments by kind, its CPU time and its wall time on N CPUs (nothing
    is run; finished jobs in the store count as done and give the CPU time per job)."""
    n = cpus or os.cpu_count() or 1
    ws = open_workspace(workspace, db, None)  # paths only: opens nothing
    try:
        estimates, facts = plan_estimates(spec_paths, ws.db_url)
    except FileNotFoundError as exc:
        raise fail(f"error: {exc}", 2) from None
    out.print(plan_table(estimates))
    _print_wall(estimates, n, facts)


def _print_wall(estimates: list[JobEstimate], n: int, facts: str) -> None:
    w = wall_time(estimates, n)
    out.print(
        f"CPU time to do: {_duration(w.total_cpu_s)} ({facts})\n"
        f"wall time on {n} CPU(s): {_duration(w.seconds)} = max(CPU / {n} = "
        f"{_duration(w.total_cpu_s / n)}, critical path = {_duration(w.critical_path_s)}, "
        f"driver = {_duration(w.driver_s)})",
        markup=False,
        highlight=False,
    )
