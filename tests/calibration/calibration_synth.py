"""Synthetic Q-functions and transitions for the calibration tests (no agents, no envs)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from ccalib.calibration import Transitions


def mlp_q(obs_dim: int, n_actions: int, seed: int = 0, hidden: int = 16):
    """A fixed random 1-hidden-layer tanh MLP in numpy: (B, obs_dim) -> (B, n_actions)."""
    rng = np.random.default_rng(seed)
    w1 = rng.standard_normal((obs_dim, hidden)) / math.sqrt(obs_dim)
    b1 = rng.standard_normal(hidden) * 0.1
    w2 = rng.standard_normal((hidden, n_actions))
    b2 = rng.standard_normal(n_actions)

    def q_fn(obs: np.ndarray) -> np.ndarray:
        return np.tanh(np.asarray(obs, dtype=np.float64) @ w1 + b1) @ w2 + b2

    return q_fn


def random_transitions(
    n: int, obs_dim: int, n_actions: int, rng: np.random.Generator, episode_len: int = 25
) -> Transitions:
    """n transitions in episodes of ``episode_len`` (random terminated/truncated ends), with
    a trailing incomplete episode when n is not a multiple of ``episode_len``."""
    obs = rng.standard_normal((n, obs_dim)).astype(np.float32)
    obs[:, 0] *= 2.0  # anisotropic, so standardisation matters
    next_obs = (obs + 0.1 * rng.standard_normal((n, obs_dim))).astype(np.float32)
    step = np.arange(n) % episode_len
    end = (step == episode_len - 1) & (np.arange(n) < n - n % episode_len)
    term = end & (rng.random(n) < 0.5)
    trunc = end & ~term
    return Transitions(
        obs=obs,
        actions=rng.integers(0, n_actions, n),
        rewards=rng.standard_normal(n),
        next_obs=next_obs,
        terminated=term,
        truncated=trunc,
    )


def exact_k(n: int, alpha: float) -> int:
    """ceil((n + 1)(1 - alpha)) in exact rational arithmetic on alpha's decimal literal."""
    return math.ceil((n + 1) * (1 - Fraction(str(alpha))))


def clipped_kth(values, alpha: float) -> float:
    """The calibrators' rule, slowly: k-th smallest with k clipped to n."""
    s = sorted(float(v) for v in values)
    return s[min(exact_k(len(s), alpha), len(s)) - 1]


def env_transitions(env_id: str, n: int, seed: int) -> Transitions:
    """n transitions of a uniformly random policy in the real env (its state geometry)."""
    import gymnasium as gym

    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(n):
        a = int(rng.integers(env.action_space.n))
        nxt, r, term, trunc, _ = env.step(a)
        rows.append((obs, a, r, nxt, term, trunc))
        obs = env.reset(seed=int(rng.integers(2**31)))[0] if term or trunc else nxt
    env.close()
    cols = list(zip(*rows, strict=True))
    return Transitions(
        obs=np.array(cols[0]),
        actions=np.array(cols[1]),
        rewards=np.array(cols[2], dtype=np.float64),
        next_obs=np.array(cols[3]),
        terminated=np.array(cols[4]),
        truncated=np.array(cols[5]),
    )
