"""CC-DISC: discretised conformal calibration (thesis §4.6, Algorithm 1; DESIGN §3, §5).

Every cell (state code, action) keeps its most recent ``max_calib`` scores (time order). A
cell with at least ``min_calib`` of them gets the clipped conformal quantile of its scores;
every other cell, unseen ones included, gets the fallback = the largest calibrated offset
(gap expansion, thesis §4.5.3), or, when no cell is calibrated, the clipped conformal quantile
of all scores. Cells are stored as sorted unique int64 keys and looked up with
``np.searchsorted``: memory grows with the visited cells, never with bins^dims.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccalib.calibration.base import QFunction
from ccalib.calibration.conformal import (
    check_alpha,
    check_quantile_mode,
    clipped_conformal_quantile,
    grouped_conformal,
    keep_most_recent,
)
from ccalib.calibration.discretise import (
    DISCRETISERS,
    Discretiser,
    TileCoding,
    TreePartition,
    UniformGrid,
)
from ccalib.calibration.io import load_calibrator, save_calibrator
from ccalib.calibration.scores import (
    SCORE_KINDS,
    TARGET_KINDS,
    calibration_scores,
    check_choice,
)
from ccalib.calibration.transitions import Transitions

_SENTINEL = np.iinfo(np.int64).max  # larger than every real key: searchsorted never overruns


def _check_int(name: str, value: object, minimum: int) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


class CCDisc:
    """Discretised conformal calibrator; implements :class:`~ccalib.calibration.base.Calibrator`.

    Parameters follow thesis Table B.2 and DESIGN §3. ``discretiser``: "grid"
    (:class:`UniformGrid`), "tile" (:class:`TileCoding`, ``n_tilings``, ``tile_aggregate``)
    or "tree" (:class:`TreePartition`, ``max_depth``, ``min_samples_leaf``,
    ``tree_criterion``). ``score``/``target``/``truncation_as_terminal``: see
    :mod:`ccalib.calibration.scores`. ``quantile``: "exact" or "reference" (DESIGN §5).
    """

    def __init__(
        self,
        alpha: float = 0.01,
        bins: int = 6,
        quantiles: tuple[float, float] = (0.1, 0.9),
        min_calib: int = 50,
        max_calib: int = 500,
        discretiser: str = "grid",
        score: str = "signed",
        target: str = "td",
        truncation_as_terminal: bool = False,
        quantile: str = "exact",
        n_tilings: int = 4,
        tile_aggregate: str = "max",
        max_depth: int = 6,
        min_samples_leaf: int = 50,
        tree_criterion: str = "median",
    ) -> None:
        self.alpha = check_alpha(alpha)
        self.min_calib = _check_int("min_calib", min_calib, 1)
        self.max_calib = _check_int("max_calib", max_calib, 1)
        if self.min_calib > self.max_calib:
            raise ValueError(
                f"min_calib ({min_calib}) must be <= max_calib ({max_calib}): a cell could "
                "never be calibrated"
            )
        self.discretiser = check_choice("discretiser", discretiser, tuple(DISCRETISERS))
        self.score = check_choice("score", score, SCORE_KINDS)
        self.target = check_choice("target", target, TARGET_KINDS)
        if not isinstance(truncation_as_terminal, bool):
            raise ValueError(
                f"truncation_as_terminal must be a bool, got {truncation_as_terminal!r}"
            )
        self.truncation_as_terminal = truncation_as_terminal
        self.quantile = check_quantile_mode(quantile)
        self.bins, self.quantiles = bins, tuple(quantiles)
        self.n_tilings, self.tile_aggregate = n_tilings, tile_aggregate
        self.max_depth, self.min_samples_leaf = max_depth, min_samples_leaf
        self.tree_criterion = tree_criterion
        self._disc: Discretiser = self._make_discretiser()  # validates the discretiser options
        self._fitted = False
        self.n_actions = 0

    # ------------------------------------------------------------------ construction
    def _make_discretiser(self) -> Discretiser:
        if self.discretiser == "grid":
            return UniformGrid(self.bins, self.quantiles)  # type: ignore[arg-type]
        if self.discretiser == "tile":
            return TileCoding(
                self.bins,
                self.quantiles,  # type: ignore[arg-type]
                self.n_tilings,
                self.tile_aggregate,
            )
        return TreePartition(self.max_depth, self.min_samples_leaf, self.tree_criterion)

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a JSON-able dict."""
        return {
            "alpha": self.alpha,
            "bins": self.bins,
            "quantiles": list(self.quantiles),
            "min_calib": self.min_calib,
            "max_calib": self.max_calib,
            "discretiser": self.discretiser,
            "score": self.score,
            "target": self.target,
            "truncation_as_terminal": self.truncation_as_terminal,
            "quantile": self.quantile,
            "n_tilings": self.n_tilings,
            "tile_aggregate": self.tile_aggregate,
            "max_depth": self.max_depth,
            "min_samples_leaf": self.min_samples_leaf,
            "tree_criterion": self.tree_criterion,
        }

    # ------------------------------------------------------------------ fitting
    def fit(self, t: Transitions, q_fn: QFunction, gamma: float) -> CCDisc:
        """Score the transitions with ``q_fn`` (the online network) and calibrate every cell."""
        start = time.perf_counter()
        eps, valid, n_actions = calibration_scores(
            t, q_fn, gamma, self.score, self.target, self.truncation_as_terminal
        )
        return self.fit_scores(t.obs, t.actions, eps, n_actions, valid, _start=start)

    def fit_scores(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        eps: np.ndarray,
        n_actions: int,
        valid: np.ndarray | None = None,
        _start: float | None = None,
    ) -> CCDisc:
        """Calibrate from precomputed scores: ``obs`` (N, d), ``actions`` (N,), ``eps`` (N,).

        ``valid`` (N,) bool marks the scores to use (all by default); the grid's lo/hi use
        all states, as DESIGN §3 specifies "quantiles of t.obs".
        """
        start = time.perf_counter() if _start is None else _start
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"obs must be a non-empty (N, obs_dim) array, got shape {x.shape}")
        a = np.asarray(actions, dtype=np.int64)
        e = np.asarray(eps, dtype=np.float64)
        ok = np.ones(x.shape[0], bool) if valid is None else np.asarray(valid, dtype=bool)
        if a.shape != (x.shape[0],) or e.shape != a.shape or ok.shape != a.shape:
            raise ValueError("obs, actions, eps and valid must have matching lengths")
        if not ok.any():
            raise ValueError("no valid scores to calibrate on (all episodes incomplete?)")
        self.n_actions = _check_int("n_actions", n_actions, 1)
        if a.min() < 0 or a.max() >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {a.min()}..{a.max()}")
        self.obs_dim = x.shape[1]
        disc = self._make_discretiser()
        if isinstance(disc, TreePartition):
            disc.fit(x[ok], e[ok])
        else:
            disc.fit(x, None)  # type: ignore[arg-type]
        self._disc = disc
        n_tilings = disc.n_tilings
        if disc.n_codes * n_tilings * self.n_actions >= _SENTINEL:
            raise ValueError("too many cells for int64 keys; use fewer bins or 'tree'")
        keys = (disc.state_codes(x[ok]) * self.n_actions + a[ok][:, None]).ravel()
        s = np.repeat(e[ok], n_tilings)  # row-major ravel keeps time order within each cell
        keep = keep_most_recent(keys, self.max_calib)
        labels, value, n, small = grouped_conformal(keys[keep], s[keep], self.alpha, self.quantile)
        calibrated = n >= self.min_calib
        if calibrated.any():
            self.fallback_ = float(value[calibrated].max())
            self.fallback_small_ = False
        else:
            self.fallback_, self.fallback_small_ = clipped_conformal_quantile(
                e[ok], self.alpha, self.quantile
            )
        self.cell_keys_ = labels
        self.cell_n_ = n
        self.cell_calibrated_ = calibrated
        self.cell_small_ = small & calibrated
        self.cell_offset_ = np.where(calibrated, value, self.fallback_)
        self.n_scores_ = int(ok.sum())
        self.fit_seconds_ = time.perf_counter() - start
        self._build_lookup()
        self._fitted = True
        return self

    def _build_lookup(self) -> None:
        cal = self.cell_calibrated_
        self._lookup_keys = np.append(self.cell_keys_[cal], _SENTINEL)
        self._lookup_values = np.append(self.cell_offset_[cal], self.fallback_)
        self._action_range = np.arange(self.n_actions, dtype=np.int64)

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError(f"{type(self).__name__} is not fitted: call fit(t, q_fn, gamma)")

    def state_codes(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_tilings) int64 state codes of the fitted discretiser."""
        self._check_fitted()
        return self._disc.state_codes(obs)

    def cell_keys(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(B, obs_dim), (B,) -> (B, n_tilings) int64 cell keys (code * n_actions + action)."""
        a = np.asarray(actions, dtype=np.int64)
        return self.state_codes(obs) * self.n_actions + a[:, None]

    def cell_counts(self, keys: np.ndarray) -> np.ndarray:
        """Number of calibration scores kept in each cell of ``keys`` (any shape; 0 if unseen)."""
        pos = np.searchsorted(self.cell_keys_, keys)
        pos = np.minimum(pos, self.cell_keys_.size - 1)
        return np.where(self.cell_keys_[pos] == keys, self.cell_n_[pos], 0)

    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim) -> ((B, n_actions) offsets, (B, n_actions) bool fallback mask).

        With tile coding the per-tiling offsets are aggregated ("max" or "mean") and the mask
        is True when any tiling's cell fell back.
        """
        self._check_fitted()
        codes = self._disc.state_codes(obs)  # (B, T); validates the shape of obs
        if codes.shape[1] == 1:  # one tiling: stay 2-D, this is the hot path
            keys = codes * self.n_actions + self._action_range  # (B, A)
            pos = np.searchsorted(self._lookup_keys, keys)
            hit = self._lookup_keys[pos] == keys
            return np.where(hit, self._lookup_values[pos], self.fallback_), ~hit
        keys = codes[:, :, None] * self.n_actions + self._action_range  # (B, T, A)
        pos = np.searchsorted(self._lookup_keys, keys)
        hit = self._lookup_keys[pos] == keys
        # a miss lands on a neighbouring key's value (or the sentinel's): replaced here
        values = np.where(hit, self._lookup_values[pos], self.fallback_)
        agg = values.max(axis=1) if self.tile_aggregate == "max" else values.mean(axis=1)
        return agg, ~hit.all(axis=1)

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_actions) corrections delta(s, a)."""
        return self.offsets_with_fallback(obs)[0]

    # ------------------------------------------------------------------ reporting and files
    def summary(self) -> dict[str, Any]:
        """Plain JSON-able description of the fitted calibrator."""
        self._check_fitted()
        return {
            "method": "cc-disc",
            "discretiser": self.discretiser,
            "alpha": self.alpha,
            "quantile": self.quantile,
            "n": self.n_scores_,
            "n_actions": self.n_actions,
            "n_cells_visited": int(self.cell_keys_.size),
            "n_calibrated": int(self.cell_calibrated_.sum()),
            "n_fallback_cells": int((~self.cell_calibrated_).sum()),
            "n_small_sets": int(self.cell_small_.sum()) + int(self.fallback_small_),
            "fallback": self.fallback_,
            "fallback_small": self.fallback_small_,
            "fit_seconds": self.fit_seconds_,
            "memory_bytes": self.memory_bytes(),
        }

    def memory_bytes(self) -> int:
        """Bytes held by the cell tables (grows with visited cells, not bins^dims)."""
        self._check_fitted()
        arrays = [
            self.cell_keys_,
            self.cell_n_,
            self.cell_calibrated_,
            self.cell_small_,
            self.cell_offset_,
            self._lookup_keys,
            self._lookup_values,
        ]
        arrays += list(self._disc.get_state()[1].values())
        return int(sum(a.nbytes for a in arrays))

    def _meta(self) -> dict[str, Any]:
        disc_params, _ = self._disc.get_state()
        return {
            "params": self.get_params(),
            "discretiser_state": disc_params,
            "n_actions": self.n_actions,
            "obs_dim": self.obs_dim,
            "fallback": self.fallback_,
            "fallback_small": self.fallback_small_,
            "n_scores": self.n_scores_,
            "fit_seconds": self.fit_seconds_,
        }

    def _arrays(self) -> dict[str, np.ndarray]:
        _, disc_arrays = self._disc.get_state()
        arrays = {f"disc_{k}": v for k, v in disc_arrays.items()}
        arrays.update(
            cell_keys=self.cell_keys_,
            cell_n=self.cell_n_,
            cell_calibrated=self.cell_calibrated_,
            cell_small=self.cell_small_,
            cell_offset=self.cell_offset_,
        )
        return arrays

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted calibrator to directory ``path`` (npz + json, no pickle)."""
        self._check_fitted()
        save_calibrator(path, type(self).__name__, self._meta(), self._arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CCDisc:
        """Read a calibrator written by :meth:`save`; ValueError on a corrupt file."""
        meta, arrays = load_calibrator(path, cls.__name__)
        try:
            cal = cls(**meta["params"])
            disc_cls = DISCRETISERS[meta["discretiser_state"]["kind"]]
            disc_arrays = {k[5:]: v for k, v in arrays.items() if k.startswith("disc_")}
            cal._disc = disc_cls.from_state(meta["discretiser_state"], disc_arrays)
            cal.n_actions, cal.obs_dim = int(meta["n_actions"]), int(meta["obs_dim"])
            cal.fallback_ = float(meta["fallback"])
            cal.fallback_small_ = bool(meta["fallback_small"])
            cal.n_scores_, cal.fit_seconds_ = int(meta["n_scores"]), float(meta["fit_seconds"])
            cal.cell_keys_ = arrays["cell_keys"].astype(np.int64)
            cal.cell_n_ = arrays["cell_n"].astype(np.int64)
            cal.cell_calibrated_ = arrays["cell_calibrated"].astype(bool)
            cal.cell_small_ = arrays["cell_small"].astype(bool)
            cal.cell_offset_ = arrays["cell_offset"].astype(np.float64)
        except (KeyError, TypeError) as err:
            raise ValueError(f"{path}: calibrator file is incomplete ({err!r})") from err
        sizes = {a.shape for a in (cal.cell_n_, cal.cell_calibrated_, cal.cell_offset_)}
        if sizes != {cal.cell_keys_.shape} or np.any(np.diff(cal.cell_keys_) <= 0):
            raise ValueError(f"{path}: inconsistent cell tables")
        cal._build_lookup()
        cal._fitted = True
        return cal


# ---------------------------------------------------------------------- test-time adaptation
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
    """CC-DISC with per-cell offsets updated online (thesis §5.3.5, facts.md).

    delta <- delta + eta_t (1[y < Q(s, a) - delta] - alpha), eta_t = eta / sqrt(n_visits + 1),
    where n_visits counts this group's earlier online updates of the cell. Every group (one
    per shift value) starts at the fitted offsets; unseen cells start at the fallback and are
    added to the state when first updated. Within one batch all updates read the offsets the
    envs acted with; the j-th update of the same (group, cell) in the batch (0-based, batch
    order) uses n_visits + j. Supports the "grid" and "tree" discretisers (one cell per state).
    """

    def __init__(self, *args: Any, eta: float = 0.01, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.discretiser == "tile":
            raise ValueError("AdaptiveCCDisc supports discretiser 'grid' or 'tree', got 'tile'")
        if not isinstance(eta, int | float) or not eta > 0:
            raise ValueError(f"eta must be a positive float, got {eta!r}")
        self.eta = float(eta)

    def get_params(self) -> dict[str, Any]:
        return {**super().get_params(), "eta": self.eta}

    def start(self, n_groups: int) -> OnlineState:
        """Fresh online state: every group at the fitted offsets."""
        self._check_fitted()
        g = _check_int("n_groups", n_groups, 1)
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
