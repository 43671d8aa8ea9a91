"""Benchmark: the vectorised seed bootstrap of ccalib.stats vs rliable and a naive loop.

Work: the headline CI of a (25 seeds x 24 shift values) ratio matrix (IQM over seeds per
shift, mean over shifts), percentile method. ccalib runs the full 50,000 resamples; the
baselines run fewer (they loop in Python per resample) and are compared per resample.

    .venv/bin/python -m benchmarks.bench_stats [--quick]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.stats as ss
import torch

from benchmarks.report import publish
from ccalib.stats import bootstrap_ci

N_SEEDS, N_SHIFTS = 25, 24
RESULTS = Path(__file__).parent / "results" / "stats.md"


def _headline_np(x: np.ndarray) -> float:
    """One resample's statistic: mean over shifts of scipy's IQM over seeds."""
    return float(np.mean(ss.trim_mean(x, 0.25, axis=0)))


def naive_bootstrap_ci(x: np.ndarray, reps: int, seed: int) -> tuple[float, float]:
    """The baseline: one resample per Python iteration (as a first implementation would)."""
    rng = np.random.default_rng(seed)
    n = x.shape[0]
    boot = [_headline_np(x[rng.integers(0, n, n)]) for _ in range(reps)]
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return float(lo), float(hi)


def rliable_ci(x: np.ndarray, reps: int) -> tuple[float, float]:
    """rliable's stratified bootstrap (arch; resamples runs per task, global numpy RNG)."""
    from rliable import library as rly

    _, ci = rly.get_interval_estimates({"x": x}, lambda s: np.array([_headline_np(s)]), reps=reps)
    return float(ci["x"][0, 0]), float(ci["x"][1, 0])


def _median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (under a minute)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # nothing here uses torch; keep the shared machine quiet anyway

    reps = 50_000
    repeats, naive_reps, rliable_reps = (3, 2_000, 2_000) if args.quick else (7, 10_000, 10_000)
    base_repeats = 1 if args.quick else 3
    x = np.random.default_rng(0).lognormal(0.1, 0.3, size=(N_SEEDS, N_SHIFTS))

    t_ours, ci_ours = _median_time(lambda: bootstrap_ci(x, reps=reps, seed=0), repeats)
    t_bca, ci_bca = _median_time(lambda: bootstrap_ci(x, reps=reps, method="bca"), repeats)
    t_naive, ci_naive = _median_time(lambda: naive_bootstrap_ci(x, naive_reps, 0), base_repeats)
    t_rl, ci_rl = _median_time(lambda: rliable_ci(x, rliable_reps), base_repeats)

    per = {
        "ccalib percentile": (t_ours, reps, ci_ours),
        "ccalib BCa": (t_bca, reps, ci_bca),
        "naive Python loop": (t_naive, naive_reps, ci_naive),
        "rliable get_interval_estimates": (t_rl, rliable_reps, ci_rl),
    }
    us_ours = t_ours / reps * 1e6
    lines = [
        "# bench_stats: headline bootstrap CI, 25 seeds x 24 shift values",
        "",
        f"Mode: {'quick' if args.quick else 'full'}; {platform.processor() or platform.machine()}, "
        f"numpy {np.__version__}; median of {repeats} (ccalib) / {base_repeats} (baselines) runs.",
        "Baselines loop in Python per resample, so they run fewer resamples; ratios compare the "
        "time per resample (the work scales linearly in resamples). rliable resamples seeds "
        "independently per shift (stratified), ccalib jointly across shifts.",
        "",
        "| implementation | resamples | median time (s) | µs / resample | slowdown vs ccalib "
        "| 95 % CI |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for name, (t, r, ci) in per.items():
        us = t / r * 1e6
        lo, hi = ci  # type: ignore[misc]
        lines.append(
            f"| {name} | {r:,} | {t:.3f} | {us:.2f} | {us / us_ours:.1f}x | {lo:.4f} - {hi:.4f} |"
        )
    target = "met" if t_ours < 1.0 else "MISSED"
    lines += [
        "",
        f"Target (docs/architecture.md, performance): 50,000-rep bootstrap of 25 x 24 in under 1 s: **{target}** "
        f"({t_ours:.3f} s). Projected full-size naive loop: {t_naive / naive_reps * reps:.1f} s; "
        f"rliable: {t_rl / rliable_reps * reps:.1f} s.",
    ]
    text = "\n".join(lines) + "\n"
    publish(text, RESULTS)


if __name__ == "__main__":
    main()
