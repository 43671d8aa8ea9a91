"""Nonconformity scores and their targets (thesis §4.5.1, §5.3.2-5.3.3; docs/semantics.md#td-target-and-truncation).

TD target (default): y = r + gamma (1 - terminated) max_a' Q(s', a'); a time-limit truncation
bootstraps unless ``truncation_as_terminal`` (the thesis code's behaviour, docs/semantics.md#td-target-and-truncation).
MC target: the discounted return to the episode end, computed backward per episode; an
episode whose last transition is neither terminated nor truncated (the trailing, incomplete
episode of a buffer) is dropped; an episode ending in truncation uses the discounted return
actually observed (no bootstrap), so its targets are biased low near the cut.
Signed score: Q(s, a) - y (one-sided lower bound); unsigned: |Q(s, a) - y|.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import lfilter

from ccalib.calibration.checks import check_choice, check_gamma
from ccalib.calibration.choices import SCORE_KINDS, TARGET_KINDS, ScoreKind, TargetKind
from ccalib.calibration.transitions import Transitions

QFunction = Callable[[np.ndarray], np.ndarray]
"""``q_fn(obs)``: (B, obs_dim) float32 -> (B, n_actions) float Q-values, no gradients."""


def q_values(q_fn: QFunction, obs: np.ndarray, batch_size: int = 8192) -> np.ndarray:
    """Evaluate ``q_fn`` on (N, obs_dim) states in chunks -> (N, n_actions) float64."""
    out = []
    for start in range(0, obs.shape[0], batch_size):
        chunk = obs[start : start + batch_size]
        q = np.asarray(q_fn(chunk), dtype=np.float64)
        if q.ndim != 2 or q.shape[0] != chunk.shape[0]:
            raise ValueError(
                f"q_fn must return (B, n_actions) for (B, obs_dim) input; for B={chunk.shape[0]} "
                f"it returned shape {q.shape}"
            )
        out.append(q)
    return np.concatenate(out, axis=0)


def td_targets(
    t: Transitions, q_fn: QFunction, gamma: float, truncation_as_terminal: bool = False
) -> np.ndarray:
    """(N,) TD targets y = r + gamma (1 - done) max_a' Q(s', a') (thesis §4.5.1).

    ``done`` is ``terminated`` (default) or ``terminated | truncated``.
    """
    gamma = check_gamma(gamma)
    done = t.terminated | t.truncated if truncation_as_terminal else t.terminated
    next_v = q_values(q_fn, t.next_obs).max(axis=1)
    return t.rewards + gamma * (~done) * next_v


def mc_targets(t: Transitions, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Discounted returns to episode end (thesis Theorem 1, §5.3.3).

    Returns ``(targets, valid)``: (N,) float64 and (N,) bool; ``valid`` is False on the
    transitions of incomplete episodes (last step neither terminated nor truncated), whose
    target is NaN.
    """
    gamma = check_gamma(gamma)
    ids = t.episode_ids
    starts = np.flatnonzero(np.concatenate([[True], ids[1:] != ids[:-1]]))
    ends = np.concatenate([starts[1:], [ids.size]])
    targets = np.full(ids.size, np.nan)
    valid = np.zeros(ids.size, dtype=bool)
    for lo, hi in zip(starts, ends, strict=True):
        last = hi - 1
        if not (t.terminated[last] or t.truncated[last]):
            continue  # incomplete episode: its return is unknown
        # G_t = r_t + gamma G_{t+1}: a first-order IIR filter run on the reversed rewards
        targets[lo:hi] = lfilter([1.0], [1.0, -gamma], t.rewards[lo:hi][::-1])[::-1]
        valid[lo:hi] = True
    return targets, valid


def scores(
    t: Transitions,
    q_fn: QFunction,
    gamma: float,
    score: ScoreKind = "signed",
    target: TargetKind = "td",
    truncation_as_terminal: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Nonconformity scores of the transitions (thesis §4.5.1).

    Returns ``(eps, valid)``: (N,) float64 scores (NaN where not valid) and (N,) bool validity
    (all True for TD targets; MC drops incomplete episodes).
    """
    eps, valid, _ = calibration_scores(t, q_fn, gamma, score, target, truncation_as_terminal)
    return eps, valid


def calibration_scores(
    t: Transitions,
    q_fn: QFunction,
    gamma: float,
    score: ScoreKind = "signed",
    target: TargetKind = "td",
    truncation_as_terminal: bool = False,
) -> tuple[np.ndarray, np.ndarray, int]:
    """What a calibrator's ``fit`` starts from: :func:`scores` plus the number of actions
    (read off the same Q forward pass): ``(eps (N,), valid (N,) bool, n_actions)``."""
    if not isinstance(t, Transitions):
        raise ValueError(f"t must be a Transitions, got {type(t).__name__}")
    check_choice("score", score, SCORE_KINDS)
    check_choice("target", target, TARGET_KINDS)
    if target == "td":
        y = td_targets(t, q_fn, gamma, truncation_as_terminal)
        valid = np.ones(len(t), dtype=bool)
    else:
        y, valid = mc_targets(t, gamma)
    q = q_values(q_fn, t.obs)
    if q.shape[1] <= int(t.actions.max()) or int(t.actions.min()) < 0:
        raise ValueError(
            f"actions must lie in [0, n_actions={q.shape[1]}), got range "
            f"[{int(t.actions.min())}, {int(t.actions.max())}]"
        )
    eps = q[np.arange(len(t)), t.actions] - y
    return (np.abs(eps) if score == "unsigned" else eps), valid, int(q.shape[1])


def winsorise(eps: np.ndarray, level: float) -> np.ndarray:
    """(N,) scores clipped to their ``level`` and ``1 - level`` quantiles -> (N,) float64.

    The quantiles are numpy's default (linear) ones over all N scores jointly (every action
    together), as the thesis code's CC-NN did before any neighbour search
    (``score_clip_level=0.01``; ``_clip_scores``,
    foty-hub/msc_thesis@9374447:notebooks/cartpole/ccnn.py#L297-L301). ``level = 0`` returns
    the scores unchanged (clipped to their own min and max).
    """
    e = np.asarray(eps, dtype=np.float64)
    if level == 0.0:
        return e.copy()
    lo, hi = np.quantile(e, [level, 1.0 - level])
    return np.clip(e, lo, hi)
