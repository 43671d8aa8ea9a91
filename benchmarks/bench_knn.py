"""Benchmark: the cKDTree CC-NN builds (``knn.ckdtree``: sliding-midpoint splits, leaves of 32)
against scipy's default tree (median splits, leaves of 16) in the same run, on the queries an
evaluation makes.

Workloads: each env with 10,000 random-policy calibration transitions (as bench_calibration),
and the trained benchmark agents (``benchmarks.agents``: CartPole, LunarLander) on 10,000 of
their own nominal transitions, queried with the states they visit at the ends of the thesis
shift grid and at the nominal value (where the evaluation spends its time). Two CC-NN settings:
ccalib's (one tree per action, k 50, cut-off quantile 0.9) and the thesis code's (the action as
a feature, one joint [state, action] tree queried once per action, k 25, cut-off 0.99). Batches of 64 states (the
evaluation pool), every action; thread-CPU medians of interleaved repetitions; the answers
(distances and row numbers, in order) of the two trees are compared in full.

    .venv/bin/python -m benchmarks.bench_knn [--quick]
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.bench_calibration import (
    ENVS,
    interleaved_medians,
    make_q,
    probe_states,
    random_policy_transitions,
)
from benchmarks.report import main_one_thread, publish
from ccalib.calibration import CCNN, Transitions
from ccalib.calibration.knn import inclusive_bound
from ccalib.envs import SHIFTS, thesis_grid

RESULTS = Path(__file__).parent / "results" / "knn.md"
BATCH = 64


def workloads(quick: bool) -> list[tuple[str, Transitions, object, list[np.ndarray]]]:
    """(label, calibration transitions, Q-function, query batches) of every workload."""
    from benchmarks.agents import trained_agent
    from ccalib.calibration import collect_transitions

    out = []
    for env_id, (d, a) in ENVS.items():
        t = random_policy_transitions(env_id, 10_000, seed=0)
        probes = probe_states(t, seed=4, n=3 * BATCH)
        out.append((f"{env_id}, random policy", t, make_q(d, a, seed=0), np.split(probes, 3)))
    for env_id in ("CartPole-v1", "LunarLander-v3"):
        q_fn = trained_agent(env_id).q_fn()
        t = collect_transitions(q_fn, env_id, 10_000, seed=0)
        grid, shift = thesis_grid(env_id), SHIFTS[env_id]
        values = [float(grid[0]), shift.nominal, float(grid[-1])]
        n = BATCH if quick else 4 * BATCH
        batches = []
        for v in values:
            obs = collect_transitions(q_fn, env_id, n, seed=1, **{shift.param: v}).obs
            batches += np.split(obs, n // BATCH)
        out.append((f"{env_id}, trained DQN", t, q_fn, batches))
    return out


def per_action_pair(nn: CCNN) -> tuple[list, list, list[float]]:
    """(ccalib's trees, default-built trees over the same points, inclusive bounds)."""
    ours = [index.tree for index in nn._indexes if index is not None]
    default = [cKDTree(tree.data) for tree in ours]
    bounds = [inclusive_bound(c) for c in nn.cutoffs_[~np.isnan(nn.cutoffs_)]]
    return ours, default, bounds


def table(items, reps: int) -> list[str]:
    rows = [
        "| workload | CC-NN setting | default tree µs / batch | `ckdtree` µs / batch | "
        "speed-up | identical answers |",
        "|---|---|---|---|---|---|",
    ]
    for label, t, q_fn, batches in items:
        nn = CCNN(alpha=0.1, k=50, max_distance_quantile=0.9).fit(t, q_fn, 0.99)
        ours, default, bounds = per_action_pair(nn)
        zs = [(b - nn.mean_) / nn.std_ for b in batches]

        def search(trees, zs=zs, bounds=bounds, k=nn.k):
            return [
                tree.query(z, k=k, workers=1, distance_upper_bound=bound)
                for z in zs
                for tree, bound in zip(trees, bounds, strict=True)
            ]

        m = interleaved_medians(
            {"default": lambda d=default: search(d), "ours": lambda o=ours: search(o)}, reps
        )
        same = all(
            np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
            for a, b in zip(search(default), search(ours), strict=True)
        )
        rows.append(row(label, "one tree per action, k 50, cut-off 0.9", m, len(zs), same))

        feat = CCNN(alpha=0.1, k=25, max_distance_quantile=0.99, action_as_feature=True)
        feat.fit(t, q_fn, 0.99)
        ours, default, bounds = per_action_pair(feat)  # the joint [state, action] tree
        coords = feat.action_coords()
        zs = [(b - feat.mean_) / feat.std_ for b in batches]

        def joint_search(trees, zs=zs, bound=bounds[0], coords=coords):
            return [
                trees[0].query(
                    np.column_stack([z, np.full(len(z), c)]),
                    k=25,
                    workers=1,
                    distance_upper_bound=bound,
                )
                for z in zs
                for c in coords
            ]

        m = interleaved_medians(
            {"default": lambda d=default: joint_search(d), "ours": lambda o=ours: joint_search(o)},
            reps,
        )
        same = all(
            np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
            for a, b in zip(joint_search(default), joint_search(ours), strict=True)
        )
        rows.append(row(label, "action as a feature, k 25, cut-off 0.99", m, len(zs), same))
    return rows


def row(label: str, setting: str, m: dict[str, float], n_batches: int, same: bool) -> str:
    per = {k: v / n_batches * 1e6 for k, v in m.items()}
    return (
        f"| {label} | {setting} | {per['default']:.0f} | {per['ours']:.0f} | "
        f"{m['default'] / m['ours']:.2f}× | {'yes' if same else 'NO'} |"
    )


def main() -> None:
    main_one_thread(__doc__, "short run (a few minutes)", run)


def run(quick: bool) -> None:
    reps = 5 if quick else 15
    load = os.getloadavg()[0]
    lines = [
        "# cKDTree builds for CC-NN",
        "",
        f"`python -m benchmarks.bench_knn{' --quick' if quick else ''}` — "
        f"{platform.processor() or platform.machine()}, load average at start {load:.1f} on "
        f"{os.cpu_count()} cores (shared machine); thread-CPU medians of {reps} interleaved "
        f"repetitions over all query batches, per batch of {BATCH} states. Default tree = "
        "`cKDTree(points)`; `ckdtree` = ccalib's build (sliding-midpoint splits, leaves of 32). "
        "Identical answers: every distance and row number, in order, over every batch.",
        "",
    ]
    lines += table(workloads(quick), reps)
    text = "\n".join(lines) + "\n"
    publish(text, RESULTS)


if __name__ == "__main__":
    main()
