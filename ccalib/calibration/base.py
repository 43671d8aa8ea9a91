"""The calibrator protocol shared by CC-DISC, CC-NN and their variants.

A calibrator maps a batch of observations to per-action offsets ``delta(s, a)``;
the calibrated policy acts greedily on ``Q(s, a) - delta(s, a)`` (thesis §4.6.2, step 5).
The evaluation engine relies only on this protocol.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

QFunction = Callable[[np.ndarray], np.ndarray]
"""``q_fn(obs)``: (B, obs_dim) float32 -> (B, n_actions) float Q-values, no gradients."""


@runtime_checkable
class Calibrator(Protocol):
    """A fitted conformal calibrator."""

    n_actions: int

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_actions) corrections ``delta(s, a)``."""
        ...

    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`offsets`, plus a (B, n_actions) bool mask: True where the
        offset is the fallback (uncalibrated region)."""
        ...


@runtime_checkable
class AdaptiveCalibrator(Calibrator, Protocol):
    """A calibrator whose offsets are updated online at test time (thesis §5.3.5).

    The evaluation engine runs many independent groups at once (one group per shift
    value); each group has its own online state, reset when the group starts, and
    carried across that group's episodes.
    """

    def start(self, n_groups: int) -> object:
        """Fresh online state for ``n_groups`` groups, every group at the fitted offsets."""
        ...

    def online_offsets(
        self, state: object, obs: np.ndarray, groups: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim), (B,) int group ids -> ((B, n_actions) offsets, fallback mask)."""
        ...

    def update(
        self,
        state: object,
        obs: np.ndarray,
        actions: np.ndarray,
        q_taken: np.ndarray,
        targets: np.ndarray,
        groups: np.ndarray,
    ) -> None:
        """Online update after one step of every env in the batch.

        ``obs`` (B, obs_dim) states acted in, ``actions`` (B,), ``q_taken`` (B,) =
        Q(s, a), ``targets`` (B,) TD targets y = r + gamma (1 - terminated) max Q(s', .),
        ``groups`` (B,). Update rule: delta <- delta + eta_t (1[y < Q - delta] - alpha).
        """
        ...
