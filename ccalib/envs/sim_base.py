"""The batched-simulator interface :class:`EpisodeSim` and its argument checks.

An :class:`EpisodeSim` is a *queue* of N episodes (reset seed and parameter values per
episode) of which at most ``capacity`` run at a time. Rows of ``obs`` / ``ids`` are the
running episodes; finished episodes leave the active set in :meth:`EpisodeSim.retire`, which
starts queued ones in their place. Every simulator is a context manager: ``with
make_sim(...) as sim:`` releases what it holds (e.g. LunarLander's sub-envs) on exit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from types import TracebackType
from typing import Self

import numpy as np

from ccalib.envs.specs import TIME_LIMITS, check_physics

ParamValues = Mapping[str, float | np.ndarray]
"""Parameter name -> a scalar or an (N,) array of per-episode values."""


class EpisodeSim(ABC):
    """A batch of episodes of one env id, run in lock step (see module docstring)."""

    env_id: str
    obs_dim: int
    n_actions: int

    def __init__(self, physics: str = "consistent") -> None:
        check_physics(physics)
        self.physics = physics
        self.max_steps = TIME_LIMITS[self.env_id]

    @abstractmethod
    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        """Queue N episodes: ``seeds`` (N,) reset seeds, ``params`` scalars or (N,) arrays
        (unspecified parameters nominal), at most ``capacity`` running at once (None: all)."""

    @property
    @abstractmethod
    def ids(self) -> np.ndarray:
        """(B,) int64 queue index of each running episode, in row order."""

    @property
    @abstractmethod
    def obs(self) -> np.ndarray:
        """(B, obs_dim) float32 current observations of the running episodes."""

    @abstractmethod
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every running episode with ``actions`` (B,) int.

        Returns ``next_obs`` (B, obs_dim) float32, ``rewards`` (B,) float64,
        ``terminated`` (B,) bool, ``truncated`` (B,) bool (time limit reached).
        """

    @abstractmethod
    def retire(self, done: np.ndarray) -> None:
        """Drop the rows where ``done`` (B,) is True and start queued episodes."""

    @property
    @abstractmethod
    def finished(self) -> bool:
        """True when no episode is running or queued."""

    @abstractmethod
    def close(self) -> None:
        """Release what the simulator holds (e.g. sub-envs); idempotent, also on ``with`` exit."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def reset(self, seeds: np.ndarray, **params: float | np.ndarray) -> np.ndarray:
        """Start len(seeds) episodes at once; returns their (B, obs_dim) initial observations."""
        self.begin(np.asarray(seeds), params)
        return self.obs

    def _check_actions(self, actions: np.ndarray, n_rows: int) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (n_rows,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions must be a ({n_rows},) integer array, got shape {a.shape} dtype {a.dtype}"
            )
        if n_rows and (a.min() < 0 or a.max() >= self.n_actions):
            raise ValueError(
                f"actions must lie in [0, {self.n_actions - 1}] for {self.env_id}, "
                f"got values in [{a.min()}, {a.max()}]"
            )
        return a.astype(np.int64, copy=False)


def check_seeds(seeds: np.ndarray) -> np.ndarray:
    """(N,) non-negative integer reset seeds as int64 (``ValueError`` otherwise)."""
    s = np.asarray(seeds)
    if s.ndim != 1 or not np.issubdtype(s.dtype, np.integer) or (s.size and s.min() < 0):
        raise ValueError(f"seeds must be a 1-D array of non-negative ints, got {seeds!r}")
    return s.astype(np.int64)


def check_capacity(capacity: int | None, n: int) -> int:
    """Episodes run at once: ``min(capacity, n)``, or ``n`` for ``None``."""
    if capacity is None:
        return n
    if int(capacity) < 1:
        raise ValueError(f"capacity={capacity!r} must be a positive int")
    return min(int(capacity), n)
