"""Benchmark: batched paired evaluation on the thesis workloads vs two baselines in the same run.

Work per env: greedy episodes of a [256, 256] DQN over the thesis shift grid, E episodes per
value (thesis: 250). LunarLander and CartPole use the thesis-preset DQN trained once and
cached under benchmarks/.cache/ (``benchmarks.agents``; the first run trains them, a few
CPU-minutes); MountainCar and Acrobot use untrained agents of the same architecture.

* batched = ``evaluate_q_policies(q_fn, {"uncalibrated": None}, ...)`` on all V x E episodes;
* SB3 loop = one ``make_env`` env per value, ``model.predict`` per step, as the thesis code
  did (the workload's episodes, value-interleaved, up to a step budget);
* raw sim = ``gymnasium.make`` (+ the shift) stepped with uniformly random actions over the
  workload's episodes (same seeds and values) for the same number of steps as the batched
  run (up to a budget): the simulator's own step rate, wrappers included.

Throughput = useful env steps per CPU second (``time.process_time``, one torch / BLAS thread:
on a shared machine wall time mostly measures the neighbours); each measurement is repeated,
interleaved, and the median is reported. CartPole also times the evaluation job with CC-DISC beside the plain one.

    .venv/bin/python -m benchmarks.bench_evaluation [--quick]
"""

from __future__ import annotations

import itertools
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3 import DQN

from benchmarks.agents import trained_agent
from benchmarks.bench_calibration import random_policy_transitions
from benchmarks.report import main_one_thread, publish
from ccalib.agents import q_function
from ccalib.calibration import CCDisc
from ccalib.envs import ENV_IDS, SHIFTS, make_env, thesis_grid
from ccalib.evaluation import evaluate_q_policies, paired_seeds

RESULTS = Path(__file__).parent / "results" / "evaluation.md"
TRAINED = ("LunarLander-v3", "CartPole-v1")


def untrained_agent(env_id: str) -> DQN:
    return DQN(
        "MlpPolicy", make_env(env_id), policy_kwargs={"net_arch": [256, 256]}, seed=0, device="cpu"
    )


def workload_episodes(env_id: str, grid: np.ndarray, episodes: int) -> list[tuple[int, float]]:
    """(seed, shift value) of every workload episode, value-interleaved: episode i of every
    value before episode i + 1, so any prefix covers the whole grid."""
    seeds = paired_seeds(0, grid.shape[0], episodes).reshape(grid.shape[0], episodes)
    return [(int(seeds[v, i]), float(grid[v])) for i in range(episodes) for v in range(len(grid))]


def batched_run(q_fn, env_id: str, grid: np.ndarray, episodes: int, cal=None) -> int:
    """One evaluation job; returns its useful env steps."""
    res = evaluate_q_policies(
        q_fn, {"policy": cal}, env_id, SHIFTS[env_id].param, grid, episodes, seed=0
    )
    return int(res["policy"].lengths.sum())


def episode_loop(
    env_id: str, work: list[tuple[int, float]], budget: int, act: Callable[[np.ndarray], int]
) -> int:
    """Step whole episodes of ``work`` (in order, again from the start when all are done) on
    single envs until ``budget`` steps; ``act(obs)`` picks each action. Returns the steps."""
    param, steps = SHIFTS[env_id].param, 0
    envs: dict[float, object] = {}
    for seed, value in itertools.cycle(work):
        env = envs.setdefault(value, make_env(env_id, **{param: value}))
        obs, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
        done = False
        while not done:
            obs, _, te, tr, _ = env.step(act(obs))  # type: ignore[attr-defined]
            steps += 1
            done = te or tr
        if steps >= budget:
            break
    return steps


def sb3_run(model: DQN, env_id: str, work, budget: int) -> int:
    return episode_loop(
        env_id, work, budget, lambda obs: int(model.predict(obs, deterministic=True)[0])
    )


def raw_run(env_id: str, work, budget: int, n_actions: int) -> int:
    actions = itertools.cycle(np.random.default_rng(0).integers(0, n_actions, 1 << 16).tolist())
    return episode_loop(env_id, work, budget, lambda obs: next(actions))


def rates(fns: dict[str, Callable[[], int]], repeats: int) -> dict[str, tuple[float, int]]:
    """Median steps/s (and steps per call) of each fn, calls interleaved round-robin."""
    out: dict[str, list[tuple[float, int]]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.process_time()
            steps = fn()
            out[name].append((steps / (time.process_time() - t0), steps))
    return {k: (statistics.median(r for r, _ in v), v[0][1]) for k, v in out.items()}


def ccdisc_job(q_fn, grid: np.ndarray, episodes: int, repeats: int) -> tuple[float, float]:
    """CartPole: median seconds of the plain evaluation job and of the job under CC-DISC
    (thesis defaults, fitted on 10,000 random-policy transitions), interleaved."""
    t = random_policy_transitions("CartPole-v1", 10_000, seed=0)
    cal = CCDisc().fit(t, q_fn, 0.99)
    times: dict[str, list[float]] = {"plain": [], "ccdisc": []}
    for _ in range(repeats):
        for name, c in (("plain", None), ("ccdisc", cal)):
            t0 = time.process_time()
            batched_run(q_fn, "CartPole-v1", grid, episodes, c)
            times[name].append(time.process_time() - t0)
    return statistics.median(times["plain"]), statistics.median(times["ccdisc"])


def main() -> None:
    main_one_thread(__doc__, "fewer episodes (a few minutes)", run)


def run(quick: bool) -> None:
    """Measure every env and write the Markdown report."""
    episodes = 20 if quick else 250
    repeats = 3
    raw_budget, sb3_budget = (50_000, 10_000) if quick else (400_000, 40_000)
    load = os.getloadavg()[0]
    rows, job = [], None
    for env_id in ENV_IDS:
        grid = thesis_grid(env_id)
        if env_id in TRAINED:
            model, agent = trained_agent(env_id).model, "trained"
        else:
            model, agent = untrained_agent(env_id), "untrained"
        q_fn = q_function(model)
        work = workload_episodes(env_id, grid, episodes)
        n_actions = int(model.action_space.n)  # type: ignore[attr-defined]
        done: dict[str, int] = {}  # the batched run goes first in each round: its steps

        def batched(q=q_fn, e=env_id, g=grid, done=done) -> int:
            done["steps"] = batched_run(q, e, g, episodes)
            return done["steps"]

        m = rates(
            {
                "batched": batched,
                "raw": lambda e=env_id, w=work, a=n_actions, done=done: raw_run(
                    e, w, min(done["steps"], raw_budget), a
                ),
                "sb3": lambda mo=model, e=env_id, w=work: sb3_run(mo, e, w, sb3_budget),
            },
            repeats,
        )
        rows.append((env_id, agent, len(grid), episodes, m))
        print(
            f"{env_id}: batched {m['batched'][0]:,.0f}, raw {m['raw'][0]:,.0f}, "
            f"SB3 loop {m['sb3'][0]:,.0f} steps/s",
            flush=True,
        )
        if env_id == "CartPole-v1":
            job = ccdisc_job(q_fn, grid, episodes, repeats)
    text = report(rows, job, quick, repeats, load, episodes)
    publish(text, RESULTS)


def report(rows, job, quick: bool, repeats: int, load: float, episodes: int) -> str:
    lines = [
        "# Evaluation throughput on the thesis workloads",
        "",
        f"`python -m benchmarks.bench_evaluation{' --quick' if quick else ''}` — "
        f"{platform.processor() or platform.machine()}, torch threads = 1; load average at "
        f"start {load:.1f} on {os.cpu_count()} cores (shared machine); median of {repeats} "
        "interleaved repeats, CPU-time rates (one thread). Batched = `evaluate_q_policies` on all V x E episodes "
        "(LunarLander: 64 unwrapped Box2D envs, only live episodes stepped); SB3 loop = one "
        "env, `model.predict` per step; raw sim = `gymnasium.make` + shift, random actions, "
        "the same episodes and (up to a budget) the same number of steps. Steps/s = useful "
        "env steps per second.",
        "",
        "| env | agent | V | E | batched steps | batched steps/s | raw sim steps | "
        "raw sim steps/s | SB3 loop steps | SB3 loop steps/s | batched / raw | batched / SB3 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id, agent, v, e, m in rows:
        (br, bs), (rr, rs), (lr, ls) = m["batched"], m["raw"], m["sb3"]
        lines.append(
            f"| {env_id} | {agent} | {v} | {e} | {bs:,} | {br:,.0f} | {rs:,} | {rr:,.0f} | "
            f"{ls:,} | {lr:,.0f} | {br / rr:.2f}x | {br / lr:.1f}x |"
        )
    if job is not None:
        plain, disc = job
        lines += [
            "",
            f"CartPole evaluation job (V = 15, E = {episodes}), trained "
            f"agent: plain {plain:.2f} CPU s, with CC-DISC (thesis defaults) {disc:.2f} CPU s "
            f"= {disc / plain:.2f}x.",
        ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
