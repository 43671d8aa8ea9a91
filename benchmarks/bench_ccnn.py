"""CC-NN's look-ups on trained agents: the compiled tree against cKDTree and a per-state search.

Per env, the thesis-preset DQN (``benchmarks.agents``, seed 0) calibrated on 10,000 of its own
nominal transitions (``ccalib.fit.fit_calibrator``: CC-NN alpha 0.1, cut-off quantile 0.9,
k 50 and the thesis code's k 25). Queries: the states the agent visits at the nominal value
and at both ends of the thesis shift grid, in batches of 250. Per batch, in the same run:
the DQN forward + argmax; CC-NN's offsets for every action through the compiled tree
(``ccalib.calibration.kdtree``, the default); through scipy's cKDTree, batched (the previous
default, the same answers bit for bit); and naively, one cKDTree search per state. Then whole
evaluation jobs (``evaluate_q_policies`` on the nominal value and the grid ends): uncalibrated,
CC-NN through cKDTree, CC-NN compiled with every offset searched, CC-NN compiled with the
pruned selection (the default), checked to return identical returns, lengths, action changes
and fallback fractions. Thread-CPU medians of interleaved repetitions.

    .venv/bin/python -m benchmarks.bench_ccnn [--quick]
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_calibration import ckdtree_path, full_search, interleaved_medians
from benchmarks.report import main_one_thread, publish
from ccalib.calibration import CCNN, collect_transitions
from ccalib.envs import SHIFTS, thesis_grid
from ccalib.evaluation import evaluate_q_policies
from ccalib.fit import fit_calibrator

RESULTS = Path(__file__).parent / "results" / "ccnn.md"
ENV_IDS = ("CartPole-v1", "MountainCar-v0", "Acrobot-v1", "LunarLander-v3")
BATCH = 250


def shift_values(env_id: str) -> list[float]:
    """The nominal value and both ends of the thesis grid."""
    grid = thesis_grid(env_id)
    return [SHIFTS[env_id].nominal, float(grid[0]), float(grid[-1])]


def per_state(cal: CCNN, obs: np.ndarray) -> None:
    """The naive baseline: one search per state."""
    for i in range(obs.shape[0]):
        cal.offsets_with_fallback(obs[i : i + 1])


def lookup_rows(env_id: str, agent, k: int, reps: int, quick: bool) -> list[str]:
    q_fn = agent.q_fn()
    cal = CCNN(alpha=0.1, k=k, max_distance_quantile=0.9)
    fit_calibrator(cal, agent, env_id, n_transitions=10_000, seed=0, gamma=agent.model.gamma)
    ref = ckdtree_path(cal)
    rows = []
    for value in shift_values(env_id):
        obs = collect_transitions(q_fn, env_id, BATCH, seed=1, **{SHIFTS[env_id].param: value}).obs
        same = all(
            np.array_equal(x, y)
            for x, y in zip(
                cal.offsets_with_fallback(obs), ref.offsets_with_fallback(obs), strict=True
            )
        )
        fns = {
            "dqn": lambda o=obs: np.argmax(q_fn(o), axis=1),
            "compiled": lambda o=obs: cal.offsets_with_fallback(o),
            "ckdtree": lambda o=obs: ref.offsets_with_fallback(o),
        }
        if not quick:
            fns["naive"] = lambda o=obs: per_state(ref, o)
        m = interleaved_medians(fns, reps)
        fb = float(cal.offsets_with_fallback(obs)[1].mean())
        naive = f"{m['naive'] * 1e6:.0f}" if "naive" in m else "—"
        rows.append(
            f"| {env_id} | {k} | {value:g} | {fb:.2f} | {m['dqn'] * 1e6:.0f} | "
            f"{m['compiled'] * 1e6:.0f} | {100 * m['compiled'] / m['dqn']:+.0f} % | "
            f"{m['ckdtree'] * 1e6:.0f} | {100 * m['ckdtree'] / m['dqn']:+.0f} % | {naive} | "
            f"{m['ckdtree'] / m['compiled']:.2f}× | {'yes' if same else 'NO'} |"
        )
    return rows


def job_row(env_id: str, agent, episodes: int, repeats: int = 3) -> str:
    q_fn = agent.q_fn()
    cal = CCNN(alpha=0.1, k=50, max_distance_quantile=0.9)
    fit_calibrator(cal, agent, env_id, n_transitions=10_000, seed=0, gamma=agent.model.gamma)
    policies = {
        "plain": None,
        "ckdtree": ckdtree_path(cal),
        "full": full_search(cal),
        "pruned": cal,
    }
    times: dict[str, list[float]] = {name: [] for name in policies}
    results = {}
    for _ in range(repeats):  # interleaved
        for name, c in policies.items():
            t0 = time.thread_time()
            out = evaluate_q_policies(
                q_fn, {name: c}, env_id, SHIFTS[env_id].param, shift_values(env_id), episodes, 0
            )
            times[name].append(time.thread_time() - t0)
            results[name] = out[name]
    seconds = {name: float(np.median(v)) for name, v in times.items()}
    fields = ("returns", "lengths", "action_change", "fallback")
    same = all(
        np.array_equal(getattr(results["ckdtree"], f), getattr(results[name], f))
        for name in ("full", "pruned")
        for f in fields
    )
    plain = seconds["plain"]
    return (
        f"| {env_id} | {3 * episodes} | {plain:.2f} | {seconds['ckdtree']:.2f} | "
        f"{seconds['ckdtree'] / plain:.2f}× | {seconds['full']:.2f} | "
        f"{seconds['full'] / plain:.2f}× | {seconds['pruned']:.2f} | "
        f"{seconds['pruned'] / plain:.2f}× | {seconds['full'] / seconds['pruned']:.2f}× | "
        f"{'yes' if same else 'NO'} |"
    )


JOBS_SECTION = "## Evaluation jobs"


def jobs_section(agents: dict, episodes: int) -> list[str]:
    """The Markdown lines of the evaluation-job section for ``agents`` (env id -> agent)."""
    lines = [
        JOBS_SECTION,
        "",
        f"`evaluate_q_policies` over the nominal value and both grid ends, {episodes} episodes "
        "each, one policy per job: uncalibrated, CC-NN (k 50) through cKDTree, CC-NN compiled "
        "with every offset searched (the select kernel, then the argmax), CC-NN compiled with "
        "the pruned selection (`CCNN.select_actions`, the default). Thread-CPU seconds, median "
        "of 3 interleaved runs each; ratios over the uncalibrated job; pruned speed-up = full "
        "search over pruned; same = identical returns, lengths, action changes and fallback "
        "fractions.",
        "",
        "| env | episodes | plain s | CC-NN cKDTree s | over plain | CC-NN full search s | "
        "over plain | CC-NN pruned s | over plain | pruned speed-up | same |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id, agent in agents.items():
        lines.append(job_row(env_id, agent, episodes))
    return lines


def jobs_report(episodes: int = 25) -> None:
    """Re-measure the evaluation-job section alone (the envs whose agent is cached) and put it
    into ``benchmarks/results/ccnn.md`` in place of its previous version:
    ``python -c "from benchmarks.bench_ccnn import jobs_report; jobs_report()"``."""
    import torch
    from threadpoolctl import threadpool_limits

    from benchmarks.agents import cache_path, trained_agent
    from ccalib.agents import resolve_hparams

    cached = [
        e
        for e in ENV_IDS
        if cache_path(e, resolve_hparams(e, "dqn", "thesis")["total_timesteps"]).exists()
    ]
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        lines = jobs_section({e: trained_agent(e) for e in cached}, episodes)
    lines[2] += (
        f" Re-measured alone (load average at start {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores; the other sections are from an earlier run)."
    )
    text = RESULTS.read_text() if RESULTS.exists() else ""
    head = text.partition(JOBS_SECTION)[0]
    publish(head + "\n".join(lines) + "\n", RESULTS)


def main() -> None:
    main_one_thread(__doc__, "short run: k 50 only, fewer repetitions and episodes, no naive", run)


def run(quick: bool) -> None:
    from benchmarks.agents import trained_agent

    reps, episodes = (5, 5) if quick else (15, 25)
    load = os.getloadavg()[0]
    lines = [
        "# CC-NN look-ups on trained agents",
        "",
        f"`python -m benchmarks.bench_ccnn{' --quick' if quick else ''}` — "
        f"{platform.processor() or platform.machine()}, load average at start {load:.1f} on "
        f"{os.cpu_count()} cores (shared machine: absolute times are noisy, the columns of a "
        f"row are interleaved); thread-CPU medians of {reps} repetitions; torch and BLAS on "
        "one thread.",
        "",
        "## Offsets of every action for a batch of 250 visited states",
        "",
        "Overhead = offsets time / DQN time. Fallback = the share of look-ups beyond the "
        "cut-off. Naive = one cKDTree search per state. Same = the compiled tree's offsets and "
        "fallback masks equal cKDTree's, bit for bit.",
        "",
        "| env | k | shift value | fallback | DQN µs | compiled µs | compiled overhead | "
        "cKDTree µs | cKDTree overhead | naive µs | speed-up over cKDTree | same |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    agents = {env_id: trained_agent(env_id) for env_id in ENV_IDS}
    for env_id, agent in agents.items():
        for k in (50,) if quick else (50, 25):
            lines += lookup_rows(env_id, agent, k, reps, quick)
    lines += ["", *jobs_section(agents, episodes)]
    publish("\n".join(lines) + "\n", RESULTS)


if __name__ == "__main__":
    main()
