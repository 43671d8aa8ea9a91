"""Calibration data: transitions observed from a frozen agent in its nominal environment."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Transitions:
    """A time-ordered batch of N transitions ``(s, a, r, s', terminated, truncated)``.

    Shapes: ``obs`` and ``next_obs`` (N, obs_dim) float32; ``actions`` (N,) int64;
    ``rewards`` (N,) float64; ``terminated`` / ``truncated`` (N,) bool;
    ``episode_ids`` (N,) int64, contiguous per episode (defaults to one id per
    terminated-or-truncated boundary).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_ids: np.ndarray = field(default=None)  # type: ignore[assignment,arg-type]

    def __post_init__(self) -> None:
        obs = np.asarray(self.obs, dtype=np.float32)
        if obs.ndim != 2:
            raise ValueError(f"Transitions.obs must be 2-D (N, obs_dim), got shape {obs.shape}")
        n = obs.shape[0]
        if n == 0:
            raise ValueError("Transitions is empty: at least one transition is needed")
        next_obs = np.asarray(self.next_obs, dtype=np.float32)
        if next_obs.shape != obs.shape:
            raise ValueError(
                f"Transitions.next_obs has shape {next_obs.shape}, expected {obs.shape}"
            )
        arrays = {
            "actions": np.asarray(self.actions, dtype=np.int64),
            "rewards": np.asarray(self.rewards, dtype=np.float64),
            "terminated": np.asarray(self.terminated, dtype=bool),
            "truncated": np.asarray(self.truncated, dtype=bool),
        }
        done = arrays["terminated"] | arrays["truncated"]
        if self.episode_ids is None:
            # a new episode starts after every terminated-or-truncated transition
            starts = np.concatenate([[0], done[:-1].astype(np.int64)])
            arrays["episode_ids"] = np.cumsum(starts)
        else:
            arrays["episode_ids"] = np.asarray(self.episode_ids, dtype=np.int64)
        for name, arr in arrays.items():
            if arr.shape != (n,):
                raise ValueError(f"Transitions.{name} has shape {arr.shape}, expected ({n},)")
        object.__setattr__(self, "obs", obs)
        object.__setattr__(self, "next_obs", next_obs)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    def subset(self, index: np.ndarray | slice) -> Transitions:
        """The transitions at ``index`` (a slice or an index / boolean array), order kept."""
        return Transitions(
            obs=self.obs[index],
            actions=self.actions[index],
            rewards=self.rewards[index],
            next_obs=self.next_obs[index],
            terminated=self.terminated[index],
            truncated=self.truncated[index],
            episode_ids=self.episode_ids[index],
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for npz files and the Ray object store)."""
        return {
            "obs": self.obs,
            "actions": self.actions,
            "rewards": self.rewards,
            "next_obs": self.next_obs,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "episode_ids": self.episode_ids,
        }
