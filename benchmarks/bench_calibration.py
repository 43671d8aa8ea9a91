"""Batched action-selection cost of CC-DISC and CC-NN, kNN index comparison, CC-DISC memory.

Run: ``.venv/bin/python -m benchmarks.bench_calibration [--quick]``. Writes Markdown to stdout
and to ``benchmarks/results/calibration.md``.

Setup per env (obs dim / actions as the real envs): 10,000 calibration transitions from a
uniformly random policy in the gymnasium env (realistic state geometry, no trained agent
needed), a [256, 256] torch MLP Q-network (random weights, one thread) and the thesis
calibrators (CC-DISC alpha 0.01, 6 bins, 50/500; CC-NN alpha 0.1, k 50, 0.9). Baselines in the
same run: the plain DQN forward + argmax, and a naive per-state, per-action dict lookup for
CC-DISC (the shape of the thesis code's inference loop). Times are medians over interleaved
repetitions.
"""

from __future__ import annotations

import copy
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from benchmarks.report import main_one_thread, publish
from ccalib.calibration import CCNN, CCDisc, Transitions
from ccalib.calibration.ccnn import EMBEDDING_INDEX, PRUNE_MAX_SEARCHED, PRUNE_PAUSE
from ccalib.calibration.knn import DEFAULT_INDEX, INDEXES

ENVS = {  # env id -> (obs_dim, n_actions), checked against the env below
    "CartPole-v1": (4, 2),
    "MountainCar-v0": (2, 3),
    "Acrobot-v1": (6, 3),
    "LunarLander-v3": (8, 4),
}
RESULTS = Path(__file__).parent / "results" / "calibration.md"


def random_policy_transitions(env_id: str, n: int, seed: int) -> Transitions:
    """n transitions of a uniformly random policy (time order, episodes reset on done)."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    cols: dict[str, list] = {k: [] for k in ("obs", "a", "r", "next", "term", "trunc")}
    for _ in range(n):
        a = int(rng.integers(env.action_space.n))
        nxt, r, term, trunc, _ = env.step(a)
        for key, val in zip(cols, (obs, a, r, nxt, term, trunc), strict=True):
            cols[key].append(val)
        obs = env.reset(seed=int(rng.integers(2**31)))[0] if term or trunc else nxt
    env.close()
    return Transitions(
        obs=np.array(cols["obs"]),
        actions=np.array(cols["a"]),
        rewards=np.array(cols["r"]),
        next_obs=np.array(cols["next"]),
        terminated=np.array(cols["term"]),
        truncated=np.array(cols["trunc"]),
    )


def make_q(obs_dim: int, n_actions: int, seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """SB3-like DQN Q-network [256, 256] with ReLU; numpy in, numpy out, no grad."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(obs_dim, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, n_actions),
    ).eval()

    def q_fn(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    q_fn.hidden_layers = [  # type: ignore[attr-defined]  # for features="embedding"
        (m.weight.detach().numpy(), m.bias.detach().numpy()) for m in list(net)[:-1:2]
    ]
    return q_fn


def naive_ccdisc_select(cal: CCDisc, table: dict[int, float], q_fn, obs: np.ndarray) -> np.ndarray:
    """Baseline: per state, per action Python lookups in a dict of cell offsets (the shape of
    the thesis code's inference loop). ``table``: cell key -> offset."""
    q = q_fn(obs)
    out = np.empty(obs.shape[0], dtype=np.int64)
    for i in range(obs.shape[0]):
        code = int(cal.state_codes(obs[i : i + 1])[0, 0])
        vals = [
            q[i, a] - table.get(code * cal.n_actions + a, cal.fallback_) for a in range(q.shape[1])
        ]
        out[i] = int(np.argmax(vals))
    return out


def interleaved_medians(fns: dict[str, Callable[[], object]], reps: int) -> dict[str, float]:
    """Median thread-CPU seconds per call of each fn (``time.thread_time``: on a shared
    machine wall time mostly measures the neighbours), calls interleaved round-robin."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for f in fns.values():
        f()  # warm-up
    for _ in range(reps):
        for name, f in fns.items():
            t0 = time.thread_time()
            f()
            times[name].append(time.thread_time() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def selection_table(data, batches: tuple[int, ...], reps: int) -> list[str]:
    """Overhead = calibrator offsets time / DQN selection time (the additive cost, robust to
    machine noise); the end-to-end calibrated selection times are listed beside it."""
    rows = [
        "| env | batch | DQN µs | CC-DISC offsets µs | CC-DISC overhead | DQN + CC-DISC µs | "
        "naive CC-DISC select µs | CC-NN offsets µs | CC-NN overhead | DQN + CC-NN µs | "
        "CC-NN offsets via cKDTree µs | compiled speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id, (t, q_fn, disc, nn) in data.items():
        rng = np.random.default_rng(1)
        table = dict(zip(disc.cell_keys_.tolist(), disc.cell_offset_.tolist(), strict=True))
        for b in batches:
            obs = t.obs[rng.integers(0, len(t), b)] + 0.01 * rng.standard_normal(
                (b, t.obs_dim)
            ).astype(np.float32)
            fns = {
                "dqn": lambda o=obs, q=q_fn: np.argmax(q(o), axis=1),
                "disc": lambda o=obs, q=q_fn, c=disc: np.argmax(q(o) - c.offsets(o), axis=1),
                "disc_only": lambda o=obs, c=disc: c.offsets(o),
                "nn": lambda o=obs, q=q_fn, c=nn: np.argmax(q(o) - c.offsets(o), axis=1),
                "nn_only": lambda o=obs, c=nn: c.offsets(o),
                "nn_ckdtree": lambda o=obs, c=ckdtree_path(nn): c.offsets(o),
            }
            if b <= 250:
                fns["naive"] = lambda o=obs, q=q_fn, c=disc, tb=table: naive_ccdisc_select(
                    c, tb, q, o
                )
            m = interleaved_medians(fns, reps if b > 1 else 5 * reps)
            us = {k: f"{v * 1e6:.0f}" for k, v in m.items()}
            rows.append(
                f"| {env_id} | {b} | {us['dqn']} | {us['disc_only']} | "
                f"{100 * m['disc_only'] / m['dqn']:+.1f} % | {us['disc']} | "
                f"{us.get('naive', '—')} | {us['nn_only']} | "
                f"{100 * m['nn_only'] / m['dqn']:+.0f} % | {us['nn']} | {us['nn_ckdtree']} | "
                f"{m['nn_ckdtree'] / m['nn_only']:.2f}× |"
            )
    return rows


def heap_path(nn: CCNN) -> CCNN:
    """The fitted ``nn`` searching with the compiled tree's binary-heap kernel (the batched
    search before the "select" kernel; the same answers, bit for bit)."""
    ref = copy.copy(nn)
    ref._tree_kernel = "heap"
    return ref


def per_state_offsets(nn: CCNN, obs: np.ndarray) -> None:
    """The naive baseline: one look-up per state (heap kernel)."""
    for i in range(obs.shape[0]):
        nn.offsets_with_fallback(obs[i : i + 1])


KERNEL_HEADER = [
    "| env | k | fallback | DQN µs | naive per-state µs | heap kernel µs | heap / DQN | "
    "select kernel µs | select / DQN | select speed-up | same |",
    "|---|---|---|---|---|---|---|---|---|---|---|",
]


def ccnn_kernel_table(data, ks: tuple[int, ...], reps: int, batch: int = 250) -> list[str]:
    """CC-NN's offsets of every action for a batch of ``batch`` states near the calibration
    data (as in :func:`selection_table`), k in ``ks``: the DQN forward + argmax, one look-up
    per state, the heap kernel batched, the select kernel batched (the default), interleaved
    in one run; same = identical offsets and fallback flags."""
    rows = list(KERNEL_HEADER)
    for env_id, (t, q_fn, _, _) in data.items():
        rng = np.random.default_rng(1)
        obs = t.obs[rng.integers(0, len(t), batch)] + 0.01 * rng.standard_normal(
            (batch, t.obs_dim)
        ).astype(np.float32)
        for k in ks:
            nn = CCNN(alpha=0.1, k=k, max_distance_quantile=0.9).fit(t, q_fn, 0.99)
            heap = heap_path(nn)
            new, old = nn.offsets_with_fallback(obs), heap.offsets_with_fallback(obs)
            same = all(np.array_equal(x, y) for x, y in zip(new, old, strict=True))
            m = interleaved_medians(
                {
                    "dqn": lambda o=obs, q=q_fn: np.argmax(q(o), axis=1),
                    "naive": lambda o=obs, c=heap: per_state_offsets(c, o),
                    "heap": lambda o=obs, c=heap: c.offsets_with_fallback(o),
                    "select": lambda o=obs, c=nn: c.offsets_with_fallback(o),
                },
                reps,
            )
            rows.append(
                f"| {env_id} | {k} | {new[1].mean():.2f} | {m['dqn'] * 1e6:.0f} | "
                f"{m['naive'] * 1e6:.0f} | {m['heap'] * 1e6:.0f} | "
                f"{100 * m['heap'] / m['dqn']:+.0f} % | {m['select'] * 1e6:.0f} | "
                f"{100 * m['select'] / m['dqn']:+.0f} % | {m['heap'] / m['select']:.2f}× | "
                f"{'yes' if same else 'NO'} |"
            )
    return rows


KERNEL_SECTION = "## CC-NN search kernels at batch 250 (k = 50 and 25)"


def kernel_section(reps: int) -> str:
    """The Markdown of the search-kernel section: the random-policy data of :func:`run`."""
    data = {}
    for env_id, (d, a) in ENVS.items():
        t = random_policy_transitions(env_id, 10_000, seed=0)
        data[env_id] = (t, make_q(d, a, seed=0), None, None)
    lines = [
        KERNEL_SECTION,
        "",
        "`python -m benchmarks.bench_calibration` writes this section with the others; "
        '`python -c "from benchmarks.bench_calibration import kernel_report; kernel_report()"` '
        "re-measures it alone (as here: the other sections are from the earlier full run). "
        f"Thread-CPU medians of {reps} interleaved repetitions, load average at start "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (the machine was loaded: "
        "another experiment ran on both cores, so absolute times are noisy; the ratios of "
        "a row are measured in the same run). Per env: 10,000 random-policy calibration "
        "transitions, CC-NN alpha 0.1, cut-off quantile 0.9, state features, every action; "
        "250 query states near the data. DQN = [256, 256] MLP forward + argmax. Naive = one "
        "look-up per state. Heap kernel = the compiled tree's batched search before the "
        'select kernel (`kernel="heap"`); select kernel = the default. Same = identical '
        "offsets and fallback flags.",
        "",
        *ccnn_kernel_table(data, (50, 25), reps),
    ]
    return "\n".join(lines) + "\n"


def kernel_report() -> None:
    """Measure :func:`kernel_section` (one torch / BLAS thread) and put it into
    ``benchmarks/results/calibration.md`` in place of its previous version:
    ``python -c "from benchmarks.bench_calibration import kernel_report; kernel_report()"``."""
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        section = kernel_section(40)
    text = RESULTS.read_text() if RESULTS.exists() else ""
    if KERNEL_SECTION in text:
        head, _, rest = text.partition(KERNEL_SECTION)
        tail = rest[rest.find("\n## ") + 1 :] if "\n## " in rest else ""
        text = head + section + ("\n" + tail if tail else "")
    else:
        marker = "## CC-NN index comparison"
        head, _, rest = text.partition(marker)
        text = head + section + "\n" + marker + rest if rest else text + "\n" + section
    publish(text, RESULTS)


def full_search(nn: CCNN) -> CCNN:
    """The fitted ``nn`` selecting actions from every offset, searched (today's batched search
    with the select kernel, then the argmax): ``select_actions`` never prunes."""
    ref = copy.copy(nn)
    ref._prune_pause = sys.maxsize
    return ref


def pruned_workloads(
    env_ids: tuple[str, ...], k: int
) -> list[tuple[str, str, float, Callable, CCNN, np.ndarray]]:
    """(env, data, shift value, Q-function, CC-NN, (250, obs_dim) states) per env and value:
    the trained benchmark agent (``benchmarks.agents``, where it is cached) calibrated on
    10,000 of its own nominal transitions, with the states it visits at the nominal value and
    both ends of the thesis grid; else 10,000 random-policy transitions, a random [256, 256]
    Q-network and states near the data (as the kernel section)."""
    from benchmarks.agents import cache_path, trained_agent
    from ccalib.agents import resolve_hparams
    from ccalib.calibration import collect_transitions
    from ccalib.envs import SHIFTS, thesis_grid
    from ccalib.fit import fit_calibrator

    out = []
    for env_id in env_ids:
        steps = resolve_hparams(env_id, "dqn", "thesis")["total_timesteps"]
        cal = CCNN(alpha=0.1, k=k, max_distance_quantile=0.9)
        if cache_path(env_id, steps).exists():
            agent = trained_agent(env_id)
            q_fn = agent.q_fn()
            fit_calibrator(
                cal, agent, env_id, n_transitions=10_000, seed=0, gamma=agent.model.gamma
            )
            grid, shift = thesis_grid(env_id), SHIFTS[env_id]
            for value in (shift.nominal, float(grid[0]), float(grid[-1])):
                obs = collect_transitions(q_fn, env_id, 250, seed=1, **{shift.param: value}).obs
                out.append((env_id, "trained DQN", value, q_fn, cal, obs))
            continue
        d, a = ENVS[env_id]
        t = random_policy_transitions(env_id, 10_000, seed=0)
        q_fn = make_q(d, a, seed=0)
        cal.fit(t, q_fn, 0.99)
        rng = np.random.default_rng(1)
        obs = t.obs[rng.integers(0, len(t), 250)] + 0.01 * rng.standard_normal((250, d)).astype(
            np.float32
        )
        out.append((env_id, "random policy", float("nan"), q_fn, cal, obs))
    return out


PRUNED_HEADER = [
    "| env | data | k | shift value | fallback | DQN µs | naive per-state µs | full search µs | "
    "full / DQN | pruned µs | pruned / DQN | speed-up | states searched | same |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def pruned_table(
    ks: tuple[int, ...], reps: int, env_ids: tuple[str, ...] = tuple(ENVS)
) -> list[str]:
    """CC-NN's batched action selection at batch 250 (k in ``ks``), interleaved in one run: the
    DQN forward + argmax; a search per state (today's kernel) + the argmax; today's batched
    search of every offset + the argmax (:func:`full_search`); ``select_actions`` as the
    evaluation runs it (pruned, paused after batches where pruning saved little). The
    calibrator's times get the Q-values; states searched = the share of states the pruned
    path leaves to a search (pruning on); same = identical actions and fallback masks."""
    rows = list(PRUNED_HEADER)
    for k in ks:
        for env_id, label, value, q_fn, cal, obs in pruned_workloads(env_ids, k):
            full = full_search(cal)
            q = np.asarray(q_fn(obs), dtype=np.float64)
            off, mask = cal.offsets_with_fallback(obs)
            cal._prune_pause = 0
            got, got_mask = cal.select_actions(q, obs)
            searched = cal._searched / obs.shape[0]
            cal._prune_pause = 0
            same = np.array_equal(got, (q - off).argmax(axis=1)) and np.array_equal(got_mask, mask)
            m = interleaved_medians(
                {
                    "dqn": lambda o=obs, f=q_fn: np.argmax(f(o), axis=1),
                    "naive": lambda o=obs, c=full: per_state_offsets(c, o),
                    "full": lambda o=obs, qq=q, c=full: c.select_actions(qq, o),
                    "pruned": lambda o=obs, qq=q, c=cal: c.select_actions(qq, o),
                },
                reps,
            )
            shown = "—" if np.isnan(value) else f"{value:g}"
            rows.append(
                f"| {env_id} | {label} | {k} | {shown} | {mask.mean():.2f} | "
                f"{m['dqn'] * 1e6:.0f} | {m['naive'] * 1e6:.0f} | {m['full'] * 1e6:.0f} | "
                f"{100 * m['full'] / m['dqn']:+.0f} % | {m['pruned'] * 1e6:.0f} | "
                f"{100 * m['pruned'] / m['dqn']:+.0f} % | {m['full'] / m['pruned']:.2f}× | "
                f"{100 * searched:.0f} % | {'yes' if same else 'NO'} |"
            )
    return rows


PRUNED_SECTION = "## CC-NN pruned action selection at batch 250 (k = 50 and 25)"


def pruned_section(reps: int) -> str:
    """The Markdown of the pruned-selection section."""
    lines = [
        PRUNED_SECTION,
        "",
        "`python -m benchmarks.bench_calibration` writes this section with the others; "
        '`python -c "from benchmarks.bench_calibration import pruned_report; pruned_report()"` '
        f"re-measures it alone. Thread-CPU medians of {reps} interleaved repetitions, load "
        f"average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (absolute times "
        "on a loaded machine are noisy; the times of a row are measured in the same run). Per "
        "env the thesis-preset DQN (`benchmarks.agents`) calibrated on 10,000 of its own "
        "nominal transitions (CC-NN alpha 0.1, cut-off quantile 0.9, state features, every "
        "action), on the 250 states it visits at the nominal value and both ends of the "
        'thesis grid ("data: trained DQN"); an env without a cached agent gets random-policy '
        'data, a random [256, 256] Q-network and states near the data ("random policy"). '
        "DQN = the Q-network forward + argmax. The other times are the calibrated selection "
        "given the Q-values: naive = one search per state, then the argmax; full search = "
        "today's batched search of every offset (select kernel), then the argmax; pruned = "
        "`CCNN.select_actions` as the evaluation runs it (the fallback flags counted, the "
        "search skipped where the offsets' bounds decide the action; after a batch that still "
        f"searched more than {PRUNE_MAX_SEARCHED:.0%} of its calibrated look-ups the next "
        f"{PRUNE_PAUSE} are searched in full). States searched = the share of states the "
        "pruned path leaves to a search. Same = identical actions and fallback masks.",
        "",
        *pruned_table((50, 25), reps),
    ]
    return "\n".join(lines) + "\n"


def _replace_section(text: str, title: str, section: str, before: str) -> str:
    """``text`` with the section headed ``title`` replaced by ``section`` (or inserted before
    the section headed ``before``, or appended)."""
    if title in text:
        head, _, rest = text.partition(title)
        tail = rest[rest.find("\n## ") + 1 :] if "\n## " in rest else ""
        return head + section + ("\n" + tail if tail else "")
    head, _, rest = text.partition(before)
    return head + section + "\n" + before + rest if rest else text + "\n" + section


def pruned_report() -> None:
    """Measure :func:`pruned_section` (one torch / BLAS thread) and put it into
    ``benchmarks/results/calibration.md`` in place of its previous version."""
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        section = pruned_section(15)
    text = RESULTS.read_text() if RESULTS.exists() else ""
    publish(_replace_section(text, PRUNED_SECTION, section, "## CC-NN index comparison"), RESULTS)


def thesis_ccnn(**options) -> CCNN:
    """CC-NN with the thesis settings of the module docstring (alpha 0.1, k 50, cut-off 0.9)."""
    return CCNN(alpha=0.1, k=50, max_distance_quantile=0.9, **options)


def probe_states(t: Transitions, seed: int, n: int = 250) -> np.ndarray:
    """(n, obs_dim) query states: calibration states nudged off the points themselves."""
    rng = np.random.default_rng(seed)
    return t.obs[rng.integers(0, len(t), n)] + 0.01


def index_table(data, reps: int) -> list[str]:
    rows = [
        "| env | index | fit ms | offsets µs, batch 250 | offsets µs, batch 1 | "
        "agreement with exact |",
        "|---|---|---|---|---|---|",
    ]
    for env_id, (t, q_fn, _, exact) in data.items():
        obs250 = probe_states(t, seed=2)
        obs1 = obs250[:1]
        ref = exact.offsets(obs250)
        for index in INDEXES:
            t0 = time.perf_counter()
            nn = thesis_ccnn(index=index).fit(t, q_fn, 0.99)
            fit_ms = (time.perf_counter() - t0) * 1e3
            m = interleaved_medians(
                {
                    "b": lambda n=nn, o=obs250: n.offsets(o),
                    "one": lambda n=nn, o=obs1: n.offsets(o),
                },
                reps,
            )
            agree = float((nn.offsets(obs250) == ref).mean())
            rows.append(
                f"| {env_id} | {index} | {fit_ms:.0f} | {m['b'] * 1e6:.0f} | "
                f"{m['one'] * 1e6:.0f} | {100 * agree:.1f} % |"
            )
    return rows


def embedding_index_table(data, envs: tuple[str, ...], reps: int) -> list[str]:
    """CC-NN with ``features="embedding"`` (width 256) per index, against brute force (the
    naive baseline) in the same run: fit and batch-250 offsets as thread-CPU time."""
    rows = [
        "| env | index | fit s | fit vs brute | offsets ms, batch 250 | offsets vs brute | "
        "agreement with brute |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        t, q_fn, _, _ = data[env_id]
        obs250 = probe_states(t, seed=3)
        fitted, fit_s = {}, {}
        for index in INDEXES:
            nn = thesis_ccnn(index=index, features="embedding").use_embedding(q_fn.hidden_layers)
            t0 = time.thread_time()
            fitted[index] = nn.fit(t, q_fn, 0.99)
            fit_s[index] = time.thread_time() - t0
        m = interleaved_medians(
            {i: (lambda n=n, o=obs250: n.offsets(o)) for i, n in fitted.items()}, reps
        )
        ref = fitted["brute"].offsets(obs250)
        for index, nn in fitted.items():
            agree = float(np.isclose(nn.offsets(obs250), ref, rtol=1e-9, atol=1e-9).mean())
            rows.append(
                f"| {env_id} | {index} | {fit_s[index]:.2f} | "
                f"{fit_s[index] / fit_s['brute']:.2f}× | {m[index] * 1e3:.1f} | "
                f"{m[index] / m['brute']:.2f}× | {100 * agree:.1f} % |"
            )
    return rows


def action_feature_workloads(data) -> list[tuple[str, Transitions, Callable, np.ndarray]]:
    """(label, calibration transitions, Q-function, (64, obs_dim) query states) of the
    action-as-feature table: every env with the random policy, and the trained benchmark
    agents (``benchmarks.agents``) on states they visit, where neighbourhoods span actions."""
    from benchmarks.agents import trained_agent
    from ccalib.calibration import collect_transitions

    out = [
        (f"{e}, random policy", t, q, probe_states(t, seed=4, n=64))
        for e, (t, q, _, _) in data.items()
    ]
    for env_id in ("CartPole-v1", "LunarLander-v3"):
        q_fn = trained_agent(env_id).q_fn()
        t = collect_transitions(q_fn, env_id, 10_000, seed=0)
        probes = collect_transitions(q_fn, env_id, 64, seed=1).obs
        out.append((f"{env_id}, trained DQN", t, q_fn, probes))
    return out


def action_feature_table(workloads, reps: int) -> list[str]:
    """CC-NN's action-as-feature look-ups (the thesis code's geometry, ledger step 0 settings:
    k 25, cut-off quantile 0.99): the joint [state, action] cKDTree queried once per action
    (the baseline) against ccalib's compiled tree over the same points
    (``ccalib.calibration.kdtree``), offsets of every action for batches of 64 states (the
    evaluation pool); thread-CPU medians, same run."""
    rows = [
        "| workload | joint cKDTree µs / batch | compiled tree µs / batch | speed-up | "
        "same offsets and fallbacks |",
        "|---|---|---|---|---|",
    ]
    for label, t, q_fn, probes in workloads:
        nn = CCNN(alpha=0.1, k=25, max_distance_quantile=0.99, action_as_feature=True)
        nn.fit(t, q_fn, 0.99)
        joint = ckdtree_path(nn)
        m = interleaved_medians(
            {
                "joint": lambda c=joint, p=probes: c.offsets_with_fallback(p),
                "compiled": lambda c=nn, p=probes: c.offsets_with_fallback(p),
            },
            reps,
        )
        same = all(
            np.array_equal(x, y)
            for x, y in zip(
                joint.offsets_with_fallback(probes), nn.offsets_with_fallback(probes), strict=True
            )
        )
        rows.append(
            f"| {label} | {m['joint'] * 1e6:.0f} | {m['compiled'] * 1e6:.0f} | "
            f"{m['joint'] / m['compiled']:.2f}× | {'yes' if same else 'NO'} |"
        )
    return rows


def ckdtree_path(nn: CCNN) -> CCNN:
    """The fitted ``nn`` answering through its cKDTree indexes, as before the compiled tree
    (the baseline the benchmarks compare with; the same answers, bit for bit)."""
    ref = copy.copy(nn)
    ref._trees = None
    return ref


def memory_table(data) -> list[str]:
    rows = [
        "| env | bins | visited cells | calibrated | CC-DISC bytes | dense cells | dense float64 bytes |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id, (t, _, disc, _) in data.items():
        s = disc.summary()
        dense = disc.bins**t.obs_dim * disc.n_actions
        rows.append(
            f"| {env_id} | {disc.bins} | {s['n_cells_visited']} | {s['n_calibrated']} | "
            f"{s['memory_bytes']:,} | {dense:,} | {8 * dense:,} |"
        )
    return rows


def main() -> None:
    main_one_thread(__doc__, "short run (< 2 min)", run)


def run(quick: bool) -> None:
    """Build the data and calibrators, time everything, write the Markdown report."""
    reps = 15 if quick else 60
    n = 10_000
    data = {}
    for env_id, (d, a) in ENVS.items():
        t = random_policy_transitions(env_id, n, seed=0)
        assert t.obs_dim == d, (env_id, t.obs_dim)
        q_fn = make_q(d, a, seed=0)
        disc = CCDisc(alpha=0.01, bins=6, min_calib=50, max_calib=500).fit(t, q_fn, 0.99)
        nn = thesis_ccnn(index="brute").fit(t, q_fn, 0.99)
        data[env_id] = (t, q_fn, disc, nn)
    lines = [
        "# Calibration benchmark",
        "",
        f"`python -m benchmarks.bench_calibration{' --quick' if quick else ''}` — "
        f"{platform.processor() or platform.machine()}, torch {torch.__version__} (1 thread), "
        f"numpy {np.__version__}, BLAS 1 thread; load average at start "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine: absolute "
        f"times are noisy, ratios within a row are interleaved); "
        f"{n:,} random-policy calibration transitions per env; "
        f"thread-CPU-time medians of {reps} interleaved repetitions (batch 1: {5 * reps}).",
        "",
        "## Batched action selection (argmax of Q - delta)",
        "",
        "DQN = [256, 256] MLP forward + argmax. CC-DISC: alpha 0.01, 6 bins, min/max 50/500. "
        "CC-NN: alpha 0.1, k 50, cut-off quantile 0.9, default index (`auto` = "
        f"`{DEFAULT_INDEX}`, chosen from the index table; its look-ups answered by the compiled "
        "tree, `ccalib.calibration.kdtree`). Overhead = offsets time / DQN time. CC-NN via "
        "cKDTree: the same calibrator answering through scipy's bounded search (the same "
        "offsets, bit for bit), in the same run. Naive CC-DISC: forward pass + per-state, per-action Python dict lookups. "
        "Targets (docs/architecture.md, performance): CC-DISC <= +10 %, CC-NN <= +100 % on batched selection.",
        "",
    ]
    data_default = {
        k: (t, q, disc, thesis_ccnn().fit(t, q, 0.99)) for k, (t, q, disc, _) in data.items()
    }
    lines += selection_table(data_default, (1, 250, 1000) if not quick else (1, 250), reps)
    lines += ["", *kernel_section(reps).splitlines()]
    lines += ["", *pruned_section(max(5, reps // 4)).splitlines()]
    lines += ["", "## CC-NN index comparison (k = 50, all four actions)", ""]
    lines += index_table(data, max(5, reps // 3))
    lines += [
        "",
        "## CC-NN index comparison in the Q-network's feature space (`features: embedding`)",
        "",
        "The activations of the last hidden layer (width 256) as features; k = 50, all "
        f"actions. `auto` picks `{EMBEDDING_INDEX}` for embeddings. Ratios: the index's "
        "thread-CPU time over brute force's in the same run (below 1: faster).",
        "",
    ]
    lines += embedding_index_table(
        data, ("CartPole-v1",) if quick else tuple(data), max(3, reps // 5)
    )
    lines += [
        "",
        "## CC-NN with the action as a feature (the thesis code's geometry)",
        "",
        "k 25, cut-off quantile 0.99 (ledger step 0), batches of 64 states, all actions. "
        "Baseline: the joint [state, action] cKDTree, one query per action; ccalib: the "
        "compiled tree over the same points (`ccalib.calibration.kdtree`).",
        "",
    ]
    lines += action_feature_table(action_feature_workloads(data), reps)
    lines += ["", "## CC-DISC memory (grows with visited cells, not bins^dims)", ""]
    lines += memory_table(data)
    text = "\n".join(lines) + "\n"
    publish(text, RESULTS)


if __name__ == "__main__":
    main()
