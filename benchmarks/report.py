"""What every benchmark shares: its command line and where its Markdown goes (printed, and
written to ``benchmarks/results/``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def publish(text: str, path: Path) -> None:
    """Print ``text`` and write it to ``path`` (its folder created if missing)."""
    print(text)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def main_one_thread(doc: str | None, quick_help: str, run: Callable[[bool], None]) -> None:
    """A benchmark's command line: ``--quick`` (described by ``quick_help``), then ``run(quick)``
    with torch and numpy's BLAS on one thread each (one job per core, as the workers run)."""
    import torch
    from threadpoolctl import threadpool_limits

    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=quick_help)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        run(args.quick)
