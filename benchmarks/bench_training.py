"""Benchmark: training throughput of DQN / Double DQN / CQL-DQN with the thesis presets.

Work: per env and algo, ``ccalib.agents.train`` with thesis Table B.1 hyperparameters for a
short budget (5,000 env steps, ``--quick`` 2,000), one torch thread, CPU. Reported:

- env steps/s of the whole run (rollouts + gradient steps, what a job sees);
- gradient steps/s: an SB3 callback times (process CPU time: robust to other jobs on a
  shared machine; one torch thread, so CPU time is the job's compute) each rollout and each block of gradient steps
  after it; medians per env step (``c_env``) and per gradient step (``c_grad``). The baseline
  is SB3's own ``DQN.train`` (algo ``dqn``) in the same process; the ratio column is each
  algo's time per gradient step over DQN's;
- the projected wall time of the full thesis protocol: per seed ``T * c_env + U * c_grad``
  with ``T`` the preset's total timesteps (rounded up to whole rollouts, as SB3 does) and
  ``U`` its number of gradient steps from SB3's schedule; then 25 seeds on 2 cores.

The cost of ``agents.determinism: portable`` (generic ATen kernels, MKL's COMPATIBLE branch,
deterministic algorithms, in a fresh process; ``ccalib.agents.determinism``): DQN on
CartPole-v1 trained alternately in this process (``machine``, the default) and in a portable
child, ``--repeats`` times each; medians of the training wall time and of the per-step CPU
costs, and their portable / machine ratio (the child's start-up, a few seconds per job, is
not in the training time and is reported apart).

    .venv/bin/python -m benchmarks.bench_training [--quick] [--repeats N] [--out PATH]
        [--determinism-only]
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.report import publish
from ccalib.agents import ALGOS, resolve_hparams, train
from ccalib.envs import ENV_IDS

RESULTS = Path(__file__).parent / "results" / "training.md"
ENVS = list(ENV_IDS)  # the four thesis envs, in the envs module's order
SEEDS, CORES = 25, 2


def schedule(hp: dict[str, Any], total: int) -> tuple[int, int]:
    """(env steps, gradient steps) SB3's off-policy loop makes for ``total`` timesteps.

    One env: rollouts of ``train_freq`` steps (the last one completed past ``total``); after
    each, if ``num_timesteps > learning_starts``, ``gradient_steps`` updates (-1: as many as
    steps collected).
    """
    freq, starts, grad = hp["train_freq"], hp["learning_starts"], hp["gradient_steps"]
    steps = updates = 0
    while steps < total:
        steps += freq
        if steps > starts:
            updates += grad if grad > 0 else freq
    return steps, updates


class PhaseTimer(BaseCallback):
    """Times SB3's two phases: rollouts (``on_rollout_start`` -> ``on_rollout_end``) and the
    gradient steps that follow each rollout (``on_rollout_end`` -> next start / training end)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollouts: list[tuple[float, int]] = []  # (seconds, env steps)
        self.updates: list[tuple[float, int]] = []  # (seconds, gradient steps)
        self._t = 0.0
        self._steps = self._n_updates = 0

    def _on_step(self) -> bool:
        return True

    def _close_update_phase(self) -> None:
        done = self.model._n_updates - self._n_updates
        if done > 0:
            self.updates.append((time.process_time() - self._t, done))
        self._n_updates = self.model._n_updates

    def _on_rollout_start(self) -> None:
        if self.rollouts:
            self._close_update_phase()
        self._steps = self.model.num_timesteps
        self._t = time.process_time()

    def _on_rollout_end(self) -> None:
        now = time.process_time()
        self.rollouts.append((now - self._t, self.model.num_timesteps - self._steps))
        self._t = now

    def _on_training_end(self) -> None:
        self._close_update_phase()


def per_unit_median(phases: list[tuple[float, int]]) -> float:
    """Median over phases of seconds per unit (env step or gradient step)."""
    return statistics.median(seconds / units for seconds, units in phases)


def measure(env_id: str, algo: str, steps: int) -> dict[str, Any]:
    """Train briefly with phase timing and project the full thesis run."""
    hp = resolve_hparams(env_id, algo, overrides={"total_timesteps": steps})
    timer = PhaseTimer()
    cpu_start = time.process_time()
    agent = train(env_id, algo, 0, hp, callback=timer)
    cpu_seconds = time.process_time() - cpu_start
    model = agent.model
    n_env, n_grad = model.num_timesteps, model._n_updates
    predicted = schedule(hp, steps)
    assert predicted == (n_env, n_grad), (env_id, algo, predicted, (n_env, n_grad))
    assert sum(u for _, u in timer.updates) == n_grad
    c_env, c_grad = per_unit_median(timer.rollouts), per_unit_median(timer.updates)
    full_hp = resolve_hparams(env_id, algo)
    full_env, full_grad = schedule(full_hp, full_hp["total_timesteps"])
    per_seed = full_env * c_env + full_grad * c_grad
    return {
        "env": env_id,
        "algo": algo,
        "steps": n_env,
        "updates": n_grad,
        "run_s": agent.train_seconds,
        "env_sps": n_env / agent.train_seconds,
        "env_sps_cpu": n_env / cpu_seconds,
        "grad_sps": 1.0 / c_grad,
        "c_grad": c_grad,
        "c_env_us": c_env * 1e6,
        "full_steps": full_env,
        "full_updates": full_grad,
        "per_seed_s": per_seed,
        "protocol_h": per_seed * math.ceil(SEEDS / CORES) / 3600,
    }


def render(rows: list[dict[str, Any]], steps: int) -> str:
    """Markdown report."""
    base = {r["env"]: r["c_grad"] for r in rows if r["algo"] == "dqn"}
    lines = [
        "# Training throughput (thesis presets, one torch thread, CPU)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} thread(s). Short run: {steps} env steps per env x algo, "
        "seed 0. Per-step costs are process CPU time (one thread, so this is the job's own "
        "compute; wall time on this shared 2-core machine includes waiting for other jobs), "
        "medians over SB3's phases (each rollout of `train_freq` "
        "env steps, each block of gradient steps after it). Baseline: SB3's own `DQN.train` "
        "(algo `dqn`), same process.",
        "",
        "| env | algo | run env steps/s (wall) | run env steps/s (CPU) | grad steps/s "
        "| grad step vs DQN | rollout us/step | full run: steps / updates "
        "| projected s per seed | 25 seeds on 2 cores (h) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['env_sps']:,.0f} | {r['env_sps_cpu']:,.0f} | "
            f"{r['grad_sps']:,.0f} | "
            f"{r['c_grad'] / base[r['env']]:.2f}x | {r['c_env_us']:,.0f} | "
            f"{r['full_steps']:,} / {r['full_updates']:,} | {r['per_seed_s']:,.0f} | "
            f"{r['protocol_h']:.2f} |"
        )
    for algo in ALGOS:
        hours = sum(r["protocol_h"] for r in rows if r["algo"] == algo)
        lines.append(f"\nFull protocol, {algo}, all four envs: {hours:.1f} h on {CORES} cores.")
    total = sum(r["protocol_h"] for r in rows)
    lines += [
        f"\nAll three algos x four envs x {SEEDS} seeds: {total:.1f} h on {CORES} cores.",
        "",
        "Projection: per seed = full-run env steps x median rollout time per env step + "
        "full-run gradient steps x median time per gradient step; the schedule model that "
        "counts them is checked against the short run's actual step and update counts.",
    ]
    return "\n".join(lines) + "\n"


DETERMINISM_ENV, DETERMINISM_ALGO = "CartPole-v1", "dqn"


def measure_determinism(steps: int, repeats: int) -> dict[str, dict[str, float]]:
    """Median training time and per-step CPU costs of ``machine`` and ``portable`` training,
    alternating the two ``repeats`` times; ``startup_s`` is the portable child's overhead."""
    from ccalib.agents.determinism import run_portable

    runs: dict[str, list[dict[str, Any]]] = {"machine": [], "portable": []}
    startup: list[float] = []
    for _ in range(repeats):
        runs["machine"].append(measure(DETERMINISM_ENV, DETERMINISM_ALGO, steps))
        start = time.perf_counter()
        row = run_portable("benchmarks.bench_training:measure", DETERMINISM_ENV,
                           DETERMINISM_ALGO, steps)  # fmt: skip
        startup.append(time.perf_counter() - start - row["run_s"])
        runs["portable"].append(row)
    out = {
        mode: {k: statistics.median(r[k] for r in rows) for k in ("run_s", "c_grad", "c_env_us")}
        for mode, rows in runs.items()
    }
    out["portable"]["startup_s"] = statistics.median(startup)
    return out


def render_determinism(det: dict[str, dict[str, float]], steps: int, repeats: int) -> str:
    """Markdown section: machine vs portable determinism, medians and ratios."""
    m = det["machine"]
    lines = [
        "",
        f"## Cost of `determinism: portable` ({DETERMINISM_ENV}, {DETERMINISM_ALGO}, "
        f"{steps} env steps, median of {repeats} alternating runs)",
        "",
        "| determinism | training wall s | grad step ms (CPU) | rollout us/step (CPU) "
        "| wall ratio | grad-step ratio |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for mode, r in det.items():
        lines.append(
            f"| {mode} | {r['run_s']:.2f} | {r['c_grad'] * 1e3:.3f} | {r['c_env_us']:,.0f} | "
            f"{r['run_s'] / m['run_s']:.2f}x | {r['c_grad'] / m['c_grad']:.2f}x |"
        )
    lines.append(
        f"\nPortable jobs also start a fresh Python process: {det['portable']['startup_s']:.1f} s "
        "median per job here (imports), outside the training time above."
    )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2,000-step runs instead of 5,000")
    parser.add_argument("--repeats", type=int, default=None,
                        help="runs per determinism mode (default 3, --quick 2)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"report file ({RESULTS})")
    parser.add_argument("--determinism-only", action="store_true",
                        help="only the machine vs portable comparison")  # fmt: skip
    args = parser.parse_args()
    steps = 2_000 if args.quick else 5_000
    repeats = args.repeats or (2 if args.quick else 3)
    torch.set_num_threads(1)
    rows = [] if args.determinism_only else [measure(e, a, steps) for e in ENVS for a in ALGOS]
    report = (render(rows, steps) if rows else "") + render_determinism(
        measure_determinism(steps, repeats), steps, repeats
    )
    publish(report, args.out)


if __name__ == "__main__":
    main()
