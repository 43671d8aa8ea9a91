"""Batched, paired evaluation of policies over a grid of environment shifts (thesis §5.1.3).

All ``len(values) * episodes`` episodes of a policy run as one batch of a
:class:`~ccalib.envs.EpisodeSim`; finished episodes leave the active set and the only Python
loop is over time steps. Episode ``i`` at shift value index ``v`` starts from the reset seed
``episode_seed(seed, v, i)`` for every policy (common random numbers, docs/semantics.md#paired-evaluation-episodes), so two
identical policies get identical returns and differences between policies are paired.
Every simulator an evaluation starts is closed before it returns, also when it raises.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass

import numpy as np

from ccalib.calibration.base import AdaptiveCalibrator, Calibrator, QFunction, calibrated_actions
from ccalib.envs import (
    EnvRef,
    EpisodeSim,
    check_gym_shift,
    episode_seeds,
    make_sim,
    shift_spec,
    validate_shift,
)

Policy = Callable[[np.ndarray], np.ndarray]
"""``policy(obs)``: (B, obs_dim) float32 -> (B,) int actions (greedy, deterministic)."""


@dataclass(frozen=True)
class PolicyEvaluation:
    """Results of one policy over a shift grid.

    ``returns`` / ``lengths`` (V, E): undiscounted return and number of steps of episode e at
    shift value v. ``action_change`` (V,): fraction of decisions where the chosen action
    differs from argmax_a Q(s, a) at the same state. ``fallback`` (V,): fraction of the
    offset look-ups, one per (state, action) pair, that hit the calibrator's fallback.
    Both are 0 for the uncalibrated policy.
    """

    returns: np.ndarray
    lengths: np.ndarray
    action_change: np.ndarray
    fallback: np.ndarray

    @property
    def mean_returns(self) -> np.ndarray:
        """(V,) mean return per shift value."""
        return self.returns.mean(axis=1)


def _check_grid(
    env_id: EnvRef, param: str | None, values: Sequence[float] | np.ndarray
) -> np.ndarray:
    """The (V,) grid; for a :class:`GymEnv`, ``param=None`` is the nominal env (one value)."""
    if isinstance(env_id, str):
        shift_spec(env_id, param)  # type: ignore[arg-type]
    grid = np.asarray(values, dtype=np.float64)
    if grid.ndim != 1 or grid.size == 0:
        raise ValueError(f"values must be a non-empty 1-D grid of {param} values, got {values!r}")
    if isinstance(env_id, str):
        validate_shift(env_id, param, grid)  # type: ignore[arg-type]
    elif param is None and grid.size != 1:
        raise ValueError(
            f"param=None (the nominal env) takes one placeholder value, got {values!r}"
        )
    elif param is not None:
        check_gym_shift(env_id, param, grid)
    return grid


def _check_count(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}={value!r} must be a positive int")
    return int(value)


def paired_seeds(
    seed: int, n_values: int, episodes: int, grid_index: Sequence[int] | None = None
) -> np.ndarray:
    """(V * E,) reset seeds, row-major over (value v, episode i): ``episode_seed(seed, g, i)``
    with ``g = grid_index[v]`` (default ``v``): a slice of a grid keeps the full grid's seeds."""
    g = np.arange(n_values) if grid_index is None else np.asarray(grid_index, dtype=np.int64)
    if g.shape != (n_values,) or (g.size and g.min() < 0):
        raise ValueError(f"grid_index must be {n_values} non-negative ints, got {grid_index!r}")
    vv, ii = np.meshgrid(g, np.arange(episodes), indexing="ij")
    return episode_seeds(seed, np.stack([vv.ravel(), ii.ravel()], axis=1))


def _start_sims(
    stack: ExitStack,
    n_sims: int,
    env_id: EnvRef,
    param: str | None,
    grid: np.ndarray,
    episodes: int,
    seed: int,
    physics: str,
    grid_index: Sequence[int] | None = None,
) -> list[EpisodeSim]:
    """``n_sims`` simulators, each queued with the same V * E paired episodes.

    Each is entered on ``stack`` as soon as it exists, so closing the stack closes every
    simulator started so far (also when a later one fails to start).
    """
    seeds = paired_seeds(seed, grid.shape[0], episodes, grid_index)
    values = np.repeat(grid, episodes)
    sims = []
    for _ in range(n_sims):
        sim = stack.enter_context(make_sim(env_id, physics))
        sim.begin(seeds, {} if param is None else {param: values})
        sims.append(sim)
    return sims


def _check_policy_actions(actions: np.ndarray, n: int, n_actions: int) -> np.ndarray:
    a = np.asarray(actions)
    if a.shape != (n,) or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"policy must return a ({n},) integer array of actions, got shape {a.shape} "
            f"dtype {a.dtype}"
        )
    return a


def evaluate(
    policy: Policy,
    env_id: EnvRef,
    param: str | None,
    values: Sequence[float] | np.ndarray,
    episodes: int,
    seed: int,
    physics: str = "consistent",
) -> np.ndarray:
    """Undiscounted returns (V, E) of ``policy`` at each shift value (docs/architecture.md#stable-public-interfaces).

    ``policy`` is called once per time step on the (B, obs_dim) float32 states of all running
    episodes. Episodes are capped at the env's time limit.
    """
    grid = _check_grid(env_id, param, values)
    episodes = _check_count("episodes", episodes)
    returns = np.zeros(grid.shape[0] * episodes)
    with ExitStack() as stack:
        (sim,) = _start_sims(stack, 1, env_id, param, grid, episodes, seed, physics)
        while not sim.finished:
            ids = sim.ids
            actions = _check_policy_actions(policy(sim.obs), ids.shape[0], sim.n_actions)
            _, rewards, terminated, truncated = sim.step(actions)
            returns[ids] += rewards
            sim.retire(terminated | truncated)
    return returns.reshape(grid.shape[0], episodes)


def greedy(q_fn: QFunction, calibrator: Calibrator | None = None) -> Policy:
    """The greedy policy argmax_a [Q(s, a) - delta(s, a)] (thesis §4.6.2 step 5) as a
    (B, obs_dim) -> (B,) int64 callable; ``calibrator=None`` gives argmax_a Q(s, a)."""

    def policy(obs: np.ndarray) -> np.ndarray:
        q = np.asarray(q_fn(obs), dtype=np.float64)
        if calibrator is not None:
            return calibrated_actions(calibrator, q, obs)[0]
        return q.argmax(axis=1)

    return policy


class _Tally:
    """Per-shift-value counters of decisions, changed actions and fallback look-ups."""

    def __init__(self, n_values: int) -> None:
        self.decisions = np.zeros(n_values)
        self.changed = np.zeros(n_values)
        self.lookups = np.zeros(n_values)
        self.fallbacks = np.zeros(n_values)

    def add(self, groups: np.ndarray, changed: np.ndarray, fallback: np.ndarray | None) -> None:
        v = self.decisions.shape[0]
        self.decisions += np.bincount(groups, minlength=v)
        self.changed += np.bincount(groups, weights=changed, minlength=v)
        if fallback is not None:
            self.lookups += np.bincount(groups, minlength=v) * fallback.shape[1]
            self.fallbacks += np.bincount(groups, weights=fallback.sum(axis=1), minlength=v)

    def fractions(self) -> tuple[np.ndarray, np.ndarray]:
        change = np.divide(
            self.changed, self.decisions, out=np.zeros_like(self.changed), where=self.decisions > 0
        )
        fb = np.divide(
            self.fallbacks, self.lookups, out=np.zeros_like(self.fallbacks), where=self.lookups > 0
        )
        return change, fb


def _q_values(q_fn: QFunction, obs: np.ndarray, n_actions: int) -> np.ndarray:
    q = np.asarray(q_fn(obs), dtype=np.float64)
    if q.shape != (obs.shape[0], n_actions):
        raise ValueError(
            f"q_fn must return ({obs.shape[0]}, {n_actions}) Q-values, got shape {q.shape}"
        )
    return q


def evaluate_q_policies(
    q_fn: QFunction,
    calibrators: Mapping[str, Calibrator | None],
    env_id: EnvRef,
    param: str | None,
    values: Sequence[float] | np.ndarray,
    episodes: int,
    seed: int,
    physics: str = "consistent",
    gamma: float = 0.99,
    grid_index: Sequence[int] | None = None,
) -> dict[str, PolicyEvaluation]:
    """Evaluate the greedy policy of ``q_fn`` under each calibrator, on paired episodes.

    ``calibrators``: name -> fitted :class:`Calibrator`, or None for the uncalibrated greedy
    policy. Each step makes one ``q_fn`` call on the concatenated running states of all
    policies. An :class:`AdaptiveCalibrator` gets ``start(V)`` once, then per step
    ``online_offsets`` and ``update`` with groups = shift value index and TD targets
    y = r + gamma (1 - terminated) max_a' Q(s', a') from one more batched ``q_fn`` call on the
    next states of all adaptive policies (thesis §5.3.5). All E episodes of a shift value run
    in parallel, so each update sees one step of every running episode of that group.

    ``grid_index``: the indices of ``values`` in a larger grid (default ``0..V-1``), whose
    episodes' seeds they keep (:func:`paired_seeds`). Shift values never interact (adaptive
    state is per group), so the slices of a grid, evaluated apart, give the whole grid's result.
    """
    if not calibrators:
        raise ValueError("calibrators is empty: give at least one policy (None = uncalibrated)")
    if not 0.0 <= float(gamma) <= 1.0:
        raise ValueError(f"gamma={gamma!r} must lie in [0, 1]")
    grid = _check_grid(env_id, param, values)
    episodes = _check_count("episodes", episodes)
    names = list(calibrators)
    cals = [calibrators[n] for n in names]
    for name, cal in zip(names, cals, strict=True):
        if cal is not None and not isinstance(cal, Calibrator):
            raise ValueError(f"calibrators[{name!r}] is not a Calibrator (got {type(cal)!r})")
    n_values = grid.shape[0]
    with ExitStack() as stack:
        sims = _start_sims(
            stack, len(names), env_id, param, grid, episodes, seed, physics, grid_index
        )
        returns, lengths, tallies = _run_paired(q_fn, cals, sims, episodes, n_values, gamma)

    out = {}
    for p, name in enumerate(names):
        change, fb = tallies[p].fractions()
        out[name] = PolicyEvaluation(
            returns=returns[p].reshape(n_values, episodes),
            lengths=lengths[p].reshape(n_values, episodes),
            action_change=change,
            fallback=fb,
        )
    return out


def _run_paired(
    q_fn: QFunction,
    cals: list[Calibrator | None],
    sims: list[EpisodeSim],
    episodes: int,
    n_values: int,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray, list[_Tally]]:
    """Step policy ``p`` (greedy under ``cals[p]``) on ``sims[p]`` until every sim finishes.

    Returns ``returns`` (P, V * E) float64, ``lengths`` (P, V * E) int64 (queue order) and
    the P per-policy tallies; see :func:`evaluate_q_policies`.
    """
    n_policies, n_total = len(sims), n_values * episodes
    n_actions = sims[0].n_actions
    adaptive = [isinstance(c, AdaptiveCalibrator) for c in cals]
    online = [c.start(n_values) if isinstance(c, AdaptiveCalibrator) else None for c in cals]
    returns = np.zeros((n_policies, n_total))
    lengths = np.zeros((n_policies, n_total), dtype=np.int64)
    tallies = [_Tally(n_values) for _ in range(n_policies)]

    while not all(s.finished for s in sims):
        running = [p for p, s in enumerate(sims) if not s.finished]
        obs = [sims[p].obs for p in running]
        q_all = _q_values(q_fn, np.concatenate(obs), n_actions)
        bounds = np.cumsum([0] + [o.shape[0] for o in obs])
        steps = []
        for j, p in enumerate(running):
            sim, cal, q = sims[p], cals[p], q_all[bounds[j] : bounds[j + 1]]
            groups = sim.ids // episodes
            greedy_a = q.argmax(axis=1)
            if cal is None:
                actions, fb = greedy_a, None
            else:
                if adaptive[p]:
                    off, fb = cal.online_offsets(online[p], obs[j], groups)  # type: ignore[attr-defined]
                    actions = (q - off).argmax(axis=1)
                else:  # the same actions and mask as (q - offsets).argmax, maybe fewer searches
                    actions, fb = calibrated_actions(cal, q, obs[j])
            tallies[p].add(groups, actions != greedy_a, None if fb is None else np.asarray(fb))
            ids = sim.ids
            next_obs, rewards, terminated, truncated = sim.step(actions)
            returns[p, ids] += rewards
            lengths[p, ids] += 1
            steps.append((p, obs[j], actions, q, next_obs, rewards, terminated, groups))
            sim.retire(terminated | truncated)
        _update_adaptive(q_fn, n_actions, gamma, cals, online, adaptive, steps)
    return returns, lengths, tallies


def _update_adaptive(
    q_fn: QFunction,
    n_actions: int,
    gamma: float,
    cals: list[Calibrator | None],
    online: list[object],
    adaptive: list[bool],
    steps: list[tuple],
) -> None:
    """Online update of every adaptive calibrator after one step, one q_fn call for all."""
    todo = [s for s in steps if adaptive[s[0]]]
    if not todo:
        return
    q_next = _q_values(q_fn, np.concatenate([s[4] for s in todo]), n_actions).max(axis=1)
    start = 0
    for p, obs, actions, q, next_obs, rewards, terminated, groups in todo:
        stop = start + next_obs.shape[0]
        # a time-limit truncation bootstraps; only a true termination cuts the target (docs/semantics.md#td-target-and-truncation)
        targets = rewards + gamma * (1.0 - terminated) * q_next[start:stop]
        q_taken = q[np.arange(actions.shape[0]), actions]
        cals[p].update(online[p], obs, actions, q_taken, targets, groups)  # type: ignore[union-attr]
        start = stop
