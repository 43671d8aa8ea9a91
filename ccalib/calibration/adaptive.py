"""Test-time adaptation of CC-DISC: per-cell offsets updated online (thesis §5.3.5).

Every evaluation group (one per shift value) carries its own :class:`OnlineState`, started at
the fitted offsets and updated after every step of its envs; see :class:`AdaptiveCCDisc`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ccalib.calibration.ccdisc import CCDisc
from ccalib.calibration.checks import ParamError, check_float, check_int
from ccalib.calibration.fallback import abstained_offsets, abstains


@dataclass
class OnlineState:
    """Per-group online offsets of :class:`AdaptiveCCDisc`.

    ``keys`` (K,) sorted cell keys known so far (fitted cells plus cells met online);
    ``delta`` (G, K) current offsets; ``visits`` (G, K) online updates so far;
    ``calibrated`` (K,) True for cells calibrated at fit time.
    """

    keys: np.ndarray
    delta: np.ndarray
    visits: np.ndarray
    calibrated: np.ndarray

    @property
    def n_groups(self) -> int:
        return int(self.delta.shape[0])


class AdaptiveCCDisc(CCDisc):
    """CC-DISC with per-cell offsets updated online (thesis §5.3.5, docs/semantics.md#test-time-adaptation).

    delta <- delta + eta_t (1[y < Q(s, a) - delta] - alpha), eta_t = eta / sqrt(n_visits + 1),
    where n_visits counts this group's earlier online updates of the cell. Every group (one
    per shift value) starts at the fitted offsets; unseen cells start at the fallback and are
    added to the state when first updated. Within one batch all updates read the offsets the
    envs acted with; the j-th update of the same (group, cell) in the batch (0-based, batch
    order) uses n_visits + j. Supports the "grid" and "tree" discretisers (one cell per state).
    """

    def __init__(self, *args: Any, eta: float = 0.01, **kwargs: Any) -> None:
        """``eta`` > 0: the base step size; every other argument is :class:`CCDisc`'s."""
        super().__init__(*args, **kwargs)
        if self.discretiser == "tile":
            raise ParamError(
                "discretiser",
                "adaptive CC-DISC supports discretiser 'grid' or 'tree' (one cell per state), "
                "got 'tile'",
            )
        self.eta = check_float("eta", eta, gt=0.0)

    def start(self, n_groups: int) -> OnlineState:
        """Fresh online state: every group at the fitted offsets."""
        self._check_fitted()
        g = check_int("n_groups", n_groups, 1)
        k = self.cell_keys_.size
        return OnlineState(
            keys=self.cell_keys_.copy(),
            delta=np.tile(self.cell_offset_, (g, 1)),
            visits=np.zeros((g, k), dtype=np.int64),
            calibrated=self.cell_calibrated_.copy(),
        )

    def _groups(self, state: OnlineState, groups: np.ndarray, b: int) -> np.ndarray:
        gr = np.asarray(groups, dtype=np.int64)
        if gr.shape != (b,) or (b and (gr.min() < 0 or gr.max() >= state.n_groups)):
            raise ValueError(f"groups must be ({b},) ints in [0, {state.n_groups}), got {gr!r}")
        return gr

    def online_offsets(
        self, state: object, obs: np.ndarray, groups: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim), (B,) -> ((B, n_actions) current offsets, fallback-initialised mask)."""
        assert isinstance(state, OnlineState)
        codes = self.state_codes(obs)[:, 0]
        gr = self._groups(state, groups, codes.size)
        if abstains(self.fallback_auto_):  # fallback_unmet="abstain" found no safe fallback
            return abstained_offsets(codes.size, self.n_actions)
        keys = codes[:, None] * self.n_actions + np.arange(self.n_actions)  # (B, A)
        pos = np.minimum(np.searchsorted(state.keys, keys), max(state.keys.size - 1, 0))
        hit = state.keys[pos] == keys if state.keys.size else np.zeros(keys.shape, bool)
        delta = np.where(hit, state.delta[gr[:, None], pos], self.fallback_)
        return delta, ~(hit & state.calibrated[pos])

    def _ensure_keys(self, state: OnlineState, keys: np.ndarray) -> None:
        """Insert unseen ``keys`` into the state at the fallback (keeps ``keys`` sorted)."""
        new = np.setdiff1d(keys, state.keys)
        if new.size == 0:
            return
        where = np.searchsorted(state.keys, new)
        state.keys = np.insert(state.keys, where, new)
        state.delta = np.insert(state.delta, where, self.fallback_, axis=1)
        state.visits = np.insert(state.visits, where, 0, axis=1)
        state.calibrated = np.insert(state.calibrated, where, False)

    def update(
        self,
        state: object,
        obs: np.ndarray,
        actions: np.ndarray,
        q_taken: np.ndarray,
        targets: np.ndarray,
        groups: np.ndarray,
    ) -> None:
        """One online step for every env of the batch (rule in the class docstring)."""
        assert isinstance(state, OnlineState)
        keys = self.cell_keys(obs, actions)[:, 0]
        b = keys.size
        gr = self._groups(state, groups, b)
        q = np.asarray(q_taken, dtype=np.float64)
        y = np.asarray(targets, dtype=np.float64)
        if q.shape != (b,) or y.shape != (b,):
            raise ValueError(f"q_taken and targets must have shape ({b},)")
        self._ensure_keys(state, keys)
        pos = np.searchsorted(state.keys, keys)
        delta_now = state.delta[gr, pos]
        miss = (y < q - delta_now).astype(np.float64)
        # j = how many earlier entries of this batch update the same (group, cell)
        pair = gr * state.keys.size + pos
        order = np.argsort(pair, kind="stable")
        ps = pair[order]
        run_start = np.flatnonzero(np.concatenate([[True], ps[1:] != ps[:-1]]))
        run_len = np.diff(np.concatenate([run_start, [b]]))
        j = np.empty(b, dtype=np.int64)
        j[order] = np.arange(b) - np.repeat(run_start, run_len)
        eta_t = self.eta / np.sqrt(state.visits[gr, pos] + j + 1.0)
        np.add.at(state.delta, (gr, pos), eta_t * (miss - self.alpha))
        np.add.at(state.visits, (gr, pos), 1)
