"""Calibration data: greedy rollouts of a frozen agent (thesis §4.6.2 step 1, docs/thesis.md#calibration-table-b2).

Episodes run on the batched simulators (``ccalib.envs.make_sim``), ``n_envs`` at a time.
Episode j starts from the reset seed ``episode_seed(seed, j)``; episodes are written in
start order (j = 0, 1, ...), each contiguous, until exactly ``n`` transitions are written.
The last episode is usually cut short: its last transition then has neither
``terminated`` nor ``truncated`` set (Monte Carlo targets drop such a trailing episode).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ccalib.calibration.transitions import Transitions
from ccalib.envs import EnvRef, episode_seeds, make_sim


def _actions_from(out: np.ndarray, n_rows: int, n_actions: int) -> np.ndarray:
    """Policy output (B,) ints, or q_fn output (B, A) -> greedy (B,) int64 actions."""
    out = np.asarray(out)
    if out.ndim == 2 and out.shape == (n_rows, n_actions):
        return out.argmax(axis=1)
    if out.ndim == 1 and out.shape == (n_rows,) and np.issubdtype(out.dtype, np.integer):
        return out.astype(np.int64)
    raise ValueError(
        f"policy_or_q_fn must return ({n_rows},) int actions or ({n_rows}, {n_actions}) "
        f"Q-values, got shape {out.shape} dtype {out.dtype}"
    )


def collect_transitions(
    policy_or_q_fn: Callable[[np.ndarray], np.ndarray],
    env_id: EnvRef,
    n: int,
    seed: int,
    physics: str = "consistent",
    n_envs: int = 16,
    **params: float,
) -> Transitions:
    """Exactly ``n`` transitions of greedy rollouts in the (nominal unless ``params``) env.

    ``policy_or_q_fn``: (B, obs_dim) float32 -> (B,) int actions, or (B, n_actions) Q-values
    (acted on greedily); told apart by the output's ndim. Deterministic for a given seed.
    Returns a :class:`Transitions` in episode start order with ``episode_ids`` 0, 1, ...
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n={n!r} must be a positive int")
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs={n_envs!r} must be a positive int")
    n = int(n)
    with make_sim(env_id, physics) as sim:  # closed also when the policy raises
        # every episode has at least one transition, so n episodes always suffice
        sim.begin(episode_seeds(seed, np.arange(n)[:, None]), params, capacity=int(n_envs))
        lengths = np.zeros(n, dtype=np.int64)
        ended = np.zeros(n, dtype=bool)
        chunks: list[tuple[np.ndarray, ...]] = []
        first_open = 0  # the first episode (in start order) that has not ended
        while True:
            ids, obs = sim.ids, sim.obs
            actions = _actions_from(policy_or_q_fn(obs), ids.shape[0], sim.n_actions)
            next_obs, rewards, terminated, truncated = sim.step(actions)
            chunks.append(
                (ids, lengths[ids].copy(), obs, actions, rewards, next_obs, terminated, truncated)
            )
            lengths[ids] += 1
            done = terminated | truncated
            ended[ids[done]] = True
            while first_open < n and ended[first_open]:
                first_open += 1
            covered = lengths[:first_open].sum() + (lengths[first_open] if first_open < n else 0)
            if covered >= n:
                break
            sim.retire(done)
    ids, step, obs, actions, rewards, next_obs, term, trunc = (
        np.concatenate(c) for c in zip(*chunks, strict=True)
    )
    # episode start order, then time within the episode
    order = np.lexsort((step, ids))[:n]
    return Transitions(
        obs=obs[order],
        actions=actions[order],
        rewards=rewards[order],
        next_obs=next_obs[order],
        terminated=term[order],
        truncated=trunc[order],
        episode_ids=ids[order],
    )


def bound_states(
    policy_or_q_fn: Callable[[np.ndarray], np.ndarray],
    env_id: EnvRef,
    n_episodes: int,
    seed: int,
    physics: str = "consistent",
    n_envs: int = 16,
) -> np.ndarray:
    """(M, obs_dim) float64 states of ``n_episodes`` whole greedy episodes in the nominal env,
    recorded as the thesis code's ``run_test_episodes`` recorded them for CC-DISC's grid
    bounds (foty-hub/msc_thesis@9374447:src/crl/cons/discretise/grid.py#L11-L41).

    That function reset an SB3 vec env, recorded the reset observation and then the
    observation returned by every step; at an episode's last step SB3 returns the
    observation of the automatic reset, not the terminal one. Per episode that is the states
    acted in, s_0 ... s_{T-1}, plus one fresh initial state. Here episode j (j <
    ``n_episodes``) starts from ``episode_seed(seed, j)`` and the extra initial state of
    episode j is the reset state of ``episode_seed(seed, n_episodes + j)``; rows are episode
    0's states, episode 1's, ..., then the ``n_episodes`` extra initial states.
    Deterministic for a given seed.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)):
        raise ValueError(f"n_episodes={n_episodes!r} must be a positive int")
    if n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes!r} must be a positive int")
    m = int(n_episodes)
    with make_sim(env_id, physics) as sim:
        sim.begin(episode_seeds(seed, np.arange(m)[:, None]), None, capacity=int(n_envs))
        chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        lengths = np.zeros(m, dtype=np.int64)
        while not sim.finished:
            ids, obs = sim.ids, sim.obs
            actions = _actions_from(policy_or_q_fn(obs), ids.shape[0], sim.n_actions)
            _, _, terminated, truncated = sim.step(actions)
            chunks.append((ids, lengths[ids].copy(), obs))
            lengths[ids] += 1
            sim.retire(terminated | truncated)
        extra = sim.reset(episode_seeds(seed, np.arange(m, 2 * m)[:, None]))
    ids, step, obs = (np.concatenate(c) for c in zip(*chunks, strict=True))
    order = np.lexsort((step, ids))
    return np.concatenate([obs[order], extra]).astype(np.float64)
