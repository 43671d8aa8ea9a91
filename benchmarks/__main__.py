"""Run every benchmark: ``python -m benchmarks [--full] [NAME ...]`` (quick mode by default).

Each benchmark compares against its naive baseline in the same run, prints Markdown and writes
it to ``benchmarks/results/<name>.md``. The first run of ``bench_evaluation`` trains the
thesis-preset LunarLander and CartPole DQNs it evaluates (a few CPU-minutes) and caches them
under ``benchmarks/.cache/``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

BENCHMARKS = [
    "bench_stats",
    "bench_calibration",
    "bench_knn",
    "bench_ccnn",
    "bench_evaluation",
    "bench_training",
    "bench_scheduler",
]


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--full", action="store_true", help="full runs instead of quick ones")
    parser.add_argument("names", nargs="*", help=f"benchmarks to run: {', '.join(BENCHMARKS)}")
    args = parser.parse_args()
    unknown = sorted(set(args.names) - set(BENCHMARKS))
    if unknown:
        parser.error(f"unknown benchmark {unknown[0]!r}; allowed: {', '.join(BENCHMARKS)}")
    failed = []
    for name in args.names or BENCHMARKS:
        cmd = [sys.executable, "-m", f"benchmarks.{name}"] + ([] if args.full else ["--quick"])
        print(f"\n==> {' '.join(cmd[1:])}", flush=True)
        start = time.monotonic()
        if subprocess.call(cmd) != 0:
            failed.append(name)
        print(f"<== {name}: {time.monotonic() - start:.0f} s", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
