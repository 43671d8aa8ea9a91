"""Processes of the tests' own Ray clusters, found by parentage (never by name alone)."""

from __future__ import annotations

import os


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (children first), read from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, frontier = [], [pid]
    while frontier:
        frontier = [c for p in frontier for c in children.get(p, [])]
        out += frontier
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def tasks_under(pid: int, prefix: str) -> list[int]:
    """Descendants of ``pid`` whose title starts with ``prefix`` (Ray names a worker process
    after the task it runs, e.g. ``ray::run_train``)."""
    return [p for p in descendants(pid) if cmdline(p).startswith(prefix)]
