"""Benchmark: batched paired evaluation vs a per-step SB3 ``model.predict`` loop.

Work: greedy episodes of one SB3 DQN agent ([256, 256] MLP, thesis Table B.1) over the
thesis shift grid. The batched engine (``evaluate_q_policies`` with the uncalibrated policy)
runs V x E episodes as one batch; the baseline steps one gymnasium env at a time and calls
``model.predict`` per step, as the thesis code did. Both run in the same process, torch one
thread; throughput = env steps per second, median over repeats.

CartPole uses a briefly trained agent (cached under benchmarks/.cache/); MountainCar,
Acrobot and LunarLander use untrained agents of the same architecture (throughput only).

    .venv/bin/python -m benchmarks.bench_evaluation [--quick]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import DQN

from ccalib.envs import ENV_IDS, SHIFTS, make_env, thesis_grid
from ccalib.evaluation import evaluate_q_policies, paired_seeds

RESULTS = Path(__file__).parent / "results" / "evaluation.md"
CACHE = Path(__file__).parent / ".cache"
ENVS = list(ENV_IDS)  # the four thesis envs, in the envs module's order


def cartpole_agent(steps: int) -> DQN:
    """SB3 DQN on nominal CartPole with the thesis hyperparameters, cached by step count."""
    path = CACHE / f"dqn_cartpole_{steps}.zip"
    if path.exists():
        return DQN.load(path, device="cpu")
    model = DQN(
        "MlpPolicy",
        make_env("CartPole-v1"),
        learning_rate=2.3e-3,
        batch_size=64,
        buffer_size=100_000,
        learning_starts=1000,
        gamma=0.99,
        target_update_interval=10,
        train_freq=256,
        gradient_steps=128,
        exploration_fraction=0.16,
        exploration_final_eps=0.04,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        device="cpu",
    )
    model.learn(steps)
    CACHE.mkdir(exist_ok=True)
    model.save(path)
    return model


def untrained_agent(env_id: str) -> DQN:
    return DQN(
        "MlpPolicy", make_env(env_id), policy_kwargs={"net_arch": [256, 256]}, seed=0, device="cpu"
    )


def q_function(model: DQN):
    """(B, obs_dim) float32 -> (B, A) Q-values from the agent's online network."""
    net = model.q_net

    def q_fn(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.as_tensor(obs)).numpy()

    return q_fn


def batched_rate(model: DQN, env_id: str, grid: np.ndarray, episodes: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    res = evaluate_q_policies(
        q_function(model),
        {"uncalibrated": None},
        env_id,
        SHIFTS[env_id].param,
        grid,
        episodes,
        seed=0,
    )
    dt = time.perf_counter() - t0
    steps = int(res["uncalibrated"].lengths.sum())
    return steps / dt, steps


def loop_rate(model: DQN, env_id: str, grid: np.ndarray, episodes: int) -> tuple[float, int]:
    """Baseline: per-step ``model.predict`` on one env, the first ``episodes`` of each value."""
    param = SHIFTS[env_id].param
    seeds = paired_seeds(0, grid.shape[0], episodes)
    steps = 0
    t0 = time.perf_counter()
    for v, value in enumerate(grid):
        env = make_env(env_id, **{param: float(value)})
        for i in range(episodes):
            obs, _ = env.reset(seed=int(seeds[v * episodes + i]))
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, te, tr, _ = env.step(int(action))
                steps += 1
                done = te or tr
        env.close()
    return steps / (time.perf_counter() - t0), steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (under ~2 minutes)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    quick = args.quick
    repeats = 3
    rows = []
    for env_id in ENVS:
        grid = thesis_grid(env_id)
        if env_id == "LunarLander-v3":
            grid = grid[:: 6 if quick else 2]  # Box2D is slow: a sub-grid
        if env_id == "CartPole-v1":
            model, agent = cartpole_agent(10_000 if quick else 20_000), "trained"
        else:
            model, agent = untrained_agent(env_id), "untrained"
        ep_batched = {"LunarLander-v3": 2 if quick else 8}.get(env_id, 10 if quick else 50)
        ep_loop = 1
        b = [batched_rate(model, env_id, grid, ep_batched) for _ in range(repeats)]
        lo = [
            loop_rate(model, env_id, grid[:: max(1, len(grid) // 4)], ep_loop)
            for _ in range(repeats)
        ]
        b_rate, l_rate = statistics.median(r for r, _ in b), statistics.median(r for r, _ in lo)
        rows.append((env_id, agent, len(grid), ep_batched, b[0][1], b_rate, lo[0][1], l_rate))
        print(f"{env_id}: batched {b_rate:,.0f} steps/s, loop {l_rate:,.0f} steps/s", flush=True)

    lines = [
        "# Evaluation throughput: batched engine vs per-step SB3 loop",
        "",
        f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, torch threads = 1; "
        f"mode: {'quick' if quick else 'full'}; median of {repeats} repeats.",
        "Batched = `evaluate_q_policies(q_fn, {'uncalibrated': None}, ...)` (V x E episodes, one "
        "batch; LunarLander via SyncVectorEnv, 64 sub-envs); loop = one gymnasium env, "
        "`model.predict` per step, on every 4th grid value, 1 episode each.",
        "",
        "| env | agent | V | E | batched steps | batched steps/s | loop steps | loop steps/s "
        "| ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id, agent, v, e, bs, br, ls, lr in rows:
        lines.append(
            f"| {env_id} | {agent} | {v} | {e} | {bs:,} | {br:,.0f} | {ls:,} | {lr:,.0f} "
            f"| {br / lr:.1f}x |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
