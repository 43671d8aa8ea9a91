"""CC-DISC: discretised conformal calibration (thesis §4.6, Algorithm 1; docs/semantics.md#cc-disc-cells-and-fallback).

Every cell (state code, action) keeps its most recent ``max_calib`` scores (time order). A
cell with at least ``min_calib`` of them gets the clipped conformal quantile of its scores;
every other cell, unseen ones included, gets the fallback = the largest calibrated offset
(gap expansion, thesis §4.5.3), or, when no cell is calibrated, the clipped conformal quantile
of all scores. Cells are stored as sorted unique int64 keys and looked up with
``np.searchsorted``: memory grows with the visited cells, never with bins^dims.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccalib.calibration.base import BaseCalibrator
from ccalib.calibration.checks import (
    ParamError,
    check_alpha,
    check_bool,
    check_choice,
    check_int,
    check_quantile_mode,
    check_quantiles,
)
from ccalib.calibration.choices import (
    DISCRETISER_KINDS,
    SCORE_KINDS,
    TARGET_KINDS,
    TILE_AGGREGATES,
    TREE_CRITERIA,
    DiscretiserKind,
    QuantileMode,
    ScoreKind,
    TargetKind,
    TileAggregate,
    TreeCriterion,
)
from ccalib.calibration.conformal import (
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

MAX_BINS = 1000
_SENTINEL = np.iinfo(np.int64).max  # larger than every real key: searchsorted never overruns


class CCDisc(BaseCalibrator):
    """Discretised conformal calibrator; implements :class:`~ccalib.calibration.base.Calibrator`.

    Parameters follow thesis Table B.2 and docs/semantics.md#cc-disc-cells-and-fallback. ``alpha`` in (0, 1); ``bins`` in
    1..1000; ``quantiles`` = (lo, hi) with 0 <= lo < hi <= 1 (the grid's range per dimension);
    ``1 <= min_calib <= max_calib``. ``discretiser``: "grid" (:class:`UniformGrid`), "tile"
    (:class:`TileCoding`, ``n_tilings`` >= 1, ``tile_aggregate``) or "tree"
    (:class:`TreePartition`, ``max_depth`` >= 0, ``min_samples_leaf`` >= 1,
    ``tree_criterion``); the options of the other discretisers are checked but unused.
    ``score``/``target``/``truncation_as_terminal``: see :mod:`ccalib.calibration.scores`.
    ``quantile``: "exact" or "reference" (docs/semantics.md#conformal-quantile).
    """

    def __init__(
        self,
        alpha: float = 0.01,
        bins: int = 6,
        quantiles: tuple[float, float] = (0.1, 0.9),
        min_calib: int = 50,
        max_calib: int = 500,
        discretiser: DiscretiserKind = "grid",
        score: ScoreKind = "signed",
        target: TargetKind = "td",
        truncation_as_terminal: bool = False,
        quantile: QuantileMode = "exact",
        n_tilings: int = 4,
        tile_aggregate: TileAggregate = "max",
        max_depth: int = 6,
        min_samples_leaf: int = 50,
        tree_criterion: TreeCriterion = "median",
    ) -> None:
        self.alpha = check_alpha(alpha)
        self.bins = check_int("bins", bins, 1, MAX_BINS)
        self.quantiles = check_quantiles(quantiles)
        self.min_calib = check_int("min_calib", min_calib, 1)
        self.max_calib = check_int("max_calib", max_calib, 1)
        if self.min_calib > self.max_calib:
            raise ParamError(
                ("min_calib", "max_calib"),
                f"min_calib ({self.min_calib}) must not exceed max_calib ({self.max_calib}): "
                "a cell could never be calibrated",
            )
        self.discretiser = check_choice("discretiser", discretiser, DISCRETISER_KINDS)
        self.score = check_choice("score", score, SCORE_KINDS)
        self.target = check_choice("target", target, TARGET_KINDS)
        self.truncation_as_terminal = check_bool("truncation_as_terminal", truncation_as_terminal)
        self.quantile = check_quantile_mode(quantile)
        self.n_tilings = check_int("n_tilings", n_tilings, 1)
        self.tile_aggregate = check_choice("tile_aggregate", tile_aggregate, TILE_AGGREGATES)
        self.max_depth = check_int("max_depth", max_depth, 0)
        self.min_samples_leaf = check_int("min_samples_leaf", min_samples_leaf, 1)
        self.tree_criterion = check_choice("tree_criterion", tree_criterion, TREE_CRITERIA)
        self._disc: Discretiser = self._make_discretiser()

    # ------------------------------------------------------------------ construction
    def _make_discretiser(self) -> Discretiser:
        if self.discretiser == "grid":
            return UniformGrid(self.bins, self.quantiles)
        if self.discretiser == "tile":
            return TileCoding(self.bins, self.quantiles, self.n_tilings, self.tile_aggregate)
        return TreePartition(self.max_depth, self.min_samples_leaf, self.tree_criterion)

    # ------------------------------------------------------------------ fitting
    def _fit(self, x: np.ndarray, a: np.ndarray, e: np.ndarray, ok: np.ndarray) -> None:
        """Algorithm 1: discretise, keep the most recent scores per cell, calibrate.

        The grid's lo/hi use all states, as docs/semantics.md#cc-disc-cells-and-fallback specifies "quantiles of t.obs"; the
        tree is grown on the valid states and their scores.
        """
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
        self._build_lookup()

    def _build_lookup(self) -> None:
        cal = self.cell_calibrated_
        self._lookup_keys = np.append(self.cell_keys_[cal], _SENTINEL)
        self._lookup_values = np.append(self.cell_offset_[cal], self.fallback_)
        self._action_range = np.arange(self.n_actions, dtype=np.int64)

    # ------------------------------------------------------------------ inference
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

    def _save_meta(self) -> dict[str, Any]:
        disc_params, _ = self._disc.get_state()
        return {
            "discretiser_state": disc_params,
            "fallback": self.fallback_,
            "fallback_small": self.fallback_small_,
            "n_scores": self.n_scores_,
        }

    def _save_arrays(self) -> dict[str, np.ndarray]:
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

    def _restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        disc_cls = DISCRETISERS[meta["discretiser_state"]["kind"]]
        disc_arrays = {k[5:]: v for k, v in arrays.items() if k.startswith("disc_")}
        self._disc = disc_cls.from_state(meta["discretiser_state"], disc_arrays)
        self.fallback_ = float(meta["fallback"])
        self.fallback_small_ = bool(meta["fallback_small"])
        self.n_scores_ = int(meta["n_scores"])
        self.cell_keys_ = arrays["cell_keys"].astype(np.int64)
        self.cell_n_ = arrays["cell_n"].astype(np.int64)
        self.cell_calibrated_ = arrays["cell_calibrated"].astype(bool)
        self.cell_small_ = arrays["cell_small"].astype(bool)
        self.cell_offset_ = arrays["cell_offset"].astype(np.float64)
        sizes = {a.shape for a in (self.cell_n_, self.cell_calibrated_, self.cell_offset_)}
        if sizes != {self.cell_keys_.shape} or np.any(np.diff(self.cell_keys_) <= 0):
            raise ValueError("inconsistent cell tables")
        self._build_lookup()
