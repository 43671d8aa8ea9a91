"""CC-DISC: discretised conformal calibration (thesis §4.6, Algorithm 1; docs/semantics.md#cc-disc-cells-and-fallback).

Every cell (state code, action) keeps its most recent ``max_calib`` scores (time order). A
cell with at least ``min_calib`` of them gets the clipped conformal quantile of its scores;
every other cell, unseen ones included, gets the fallback = the largest calibrated offset
(gap expansion, thesis §4.5.3), or, when no cell is calibrated, the clipped conformal quantile
of all scores. Cells are stored as sorted unique int64 keys; the offsets are looked up per
state code, in a dense table when there are at most 4,096 (code, action) cells, else by
``np.searchsorted`` on the calibrated codes: memory then grows with the visited cells, never
with bins^dims.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from ccalib.calibration.base import BaseCalibrator
from ccalib.calibration.checks import (
    ParamError,
    check_alpha,
    check_bool,
    check_choice,
    check_int,
    check_obs,
    check_quantile_mode,
    check_quantiles,
)
from ccalib.calibration.choices import (
    DISC_FALLBACKS,
    DISCRETISER_KINDS,
    GRID_BOUNDS,
    SCORE_KINDS,
    TARGET_KINDS,
    TILE_AGGREGATES,
    TREE_CRITERIA,
    DiscFallback,
    DiscretiserKind,
    FallbackUnmet,
    GridBounds,
    QuantileMode,
    ScoreKind,
    TargetKind,
    TileAggregate,
    TreeCriterion,
)
from ccalib.calibration.conformal import (
    grouped_conformal,
    keep_most_recent,
)
from ccalib.calibration.discretise import (
    DISCRETISERS,
    Discretiser,
    TileCoding,
    TreePartition,
    UniformGrid,
    float_obs,
)
from ccalib.calibration.fallback import (
    abstained_offsets,
    abstains,
    auto_meta,
    check_auto_options,
    check_fallback,
    rule_value,
)

MAX_BINS = 1000
_SENTINEL = np.iinfo(np.int64).max  # larger than every real key: searchsorted never overruns
_DENSE_MAX_CELLS = 1 << 12  # (code, action) cells up to which the lookup table is dense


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

    The thesis code's details (docs/semantics.md#cc-disc-cells-and-fallback), each off by
    default: ``grid_bounds="episodes"`` takes the grid's (and tile coding's) lo/hi from the
    states of ``bound_episodes`` >= 1 separate greedy episodes given with
    :meth:`use_bound_states` (:func:`~ccalib.calibration.collect.bound_states`) instead of the
    calibration states; ``fallback_floor_zero`` floors the fallback at 0 (0 when no cell is
    calibrated); ``drop_last_transition`` leaves the last transition out.

    ``fallback`` (docs/semantics.md#fallback-rules): "max" (default), "global", a finite
    number, or "auto" (chosen by :func:`~ccalib.fit.select_fallback`
    on ``fallback_episodes`` >= 1 nominal episodes, within ``fallback_tolerance`` >= 0;
    ``fallback_unmet`` "abstain": zero offsets when no candidate is within it);
    ``fallback_floor_zero`` floors whichever value the rule gives at 0.
    """

    cell_offset_: np.ndarray
    cell_calibrated_: np.ndarray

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
        grid_bounds: GridBounds = "calibration",
        bound_episodes: int = 50,
        fallback_floor_zero: bool = False,
        drop_last_transition: bool = False,
        fallback: DiscFallback | float = "max",
        fallback_tolerance: float = 0.01,
        fallback_episodes: int = 100,
        fallback_unmet: FallbackUnmet = "best",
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
        self.grid_bounds = check_choice("grid_bounds", grid_bounds, GRID_BOUNDS)
        self.bound_episodes = check_int("bound_episodes", bound_episodes, 1)
        self.fallback_floor_zero = check_bool("fallback_floor_zero", fallback_floor_zero)
        self.drop_last_transition = check_bool("drop_last_transition", drop_last_transition)
        self.fallback = check_fallback(fallback, DISC_FALLBACKS)
        self.fallback_tolerance, self.fallback_episodes, self.fallback_unmet = check_auto_options(
            self.fallback, fallback_tolerance, fallback_episodes, fallback_unmet
        )
        self.fallback_auto_: dict[str, Any] | None = None
        self.bound_obs_: np.ndarray | None = None
        self.n_bound_states_ = 0
        self._disc: Discretiser = self._make_discretiser()

    # ------------------------------------------------------------------ construction
    def _make_discretiser(self) -> Discretiser:
        if self.discretiser == "grid":
            return UniformGrid(self.bins, self.quantiles)
        if self.discretiser == "tile":
            return TileCoding(self.bins, self.quantiles, self.n_tilings, self.tile_aggregate)
        return TreePartition(self.max_depth, self.min_samples_leaf, self.tree_criterion)

    @property
    def bound_episodes_needed(self) -> int:
        """How many separate greedy episodes :meth:`use_bound_states` must cover before
        ``fit``: ``bound_episodes`` with ``grid_bounds="episodes"`` and a grid or tile
        discretiser, else 0."""
        if self.grid_bounds == "episodes" and self.discretiser != "tree":
            return self.bound_episodes
        return 0

    def use_bound_states(self, obs: np.ndarray) -> CCDisc:
        """Give the (M, obs_dim) states whose ``quantiles`` become the grid's lo/hi under
        ``grid_bounds="episodes"`` (the thesis code's 50 greedy episodes,
        foty-hub/msc_thesis@9374447:src/crl/cons/discretise/tile_coder.py#L15-L24); returns
        self, so ``cal.use_bound_states(states).fit(t, q_fn, gamma)``."""
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"bound states must be a non-empty (M, obs_dim) array, got {x.shape}")
        self.bound_obs_ = x.copy()
        return self

    def _grid_states(self, x: np.ndarray) -> np.ndarray:
        """The (M, d) states the grid's lo/hi come from: the calibration states ``x`` or,
        with ``grid_bounds="episodes"``, those of :meth:`use_bound_states`."""
        if self.grid_bounds == "calibration":
            return x
        if self.bound_obs_ is None:
            raise ValueError(
                "grid_bounds='episodes' needs the states of bound_episodes separate greedy "
                "episodes: call use_bound_states(bound_states(...)) before fit"
            )
        self.n_bound_states_ = int(self.bound_obs_.shape[0])
        return check_obs(self.bound_obs_, x.shape[1], "bound states")

    def _fallback(
        self, value: np.ndarray, calibrated: np.ndarray, e: np.ndarray
    ) -> tuple[float, bool]:
        """(fallback, whether it comes from a clipped set) of the ``fallback`` rule
        (:func:`~ccalib.calibration.fallback.rule_value`): "max" = the largest calibrated
        offset, or the clipped conformal quantile of all valid scores ``e`` when no cell is
        calibrated. ``fallback_floor_zero``: the thesis code's running maximum started at 0
        (``qhat_global = 0``, foty-hub/msc_thesis@9374447:src/crl/cons/calib.py#L268,
        #L282-L283): max(0, the rule's value); "max" is 0 when no cell is calibrated."""
        top = float(value[calibrated].max()) if calibrated.any() else None
        return rule_value(
            self.fallback, top, e, self.alpha, self.quantile, self.fallback_floor_zero
        )

    def calibrated_offsets(self) -> np.ndarray:
        """(M,) offsets of the calibrated cells (the fallback candidates' base)."""
        self._check_fitted()
        return self.cell_offset_[self.cell_calibrated_]

    def set_fallback(self, value: float, auto: dict[str, Any] | None = None) -> None:
        """Give every uncalibrated cell the offset ``value`` (``auto``: the record of the
        ``fallback="auto"`` selection that chose it, kept in the summary and the files)."""
        self._check_fitted()
        self.fallback_, self.fallback_small_ = float(value), False
        self.cell_offset_ = np.where(self.cell_calibrated_, self.cell_offset_, self.fallback_)
        self.fallback_auto_ = auto
        self._build_lookup()

    # ------------------------------------------------------------------ fitting
    def _fit(self, x: np.ndarray, a: np.ndarray, e: np.ndarray, ok: np.ndarray) -> None:
        """Algorithm 1: discretise, keep the most recent scores per cell, calibrate.

        The grid's lo/hi use all states, as docs/semantics.md#cc-disc-cells-and-fallback specifies "quantiles of t.obs"; the
        tree is grown on the valid states and their scores. ``drop_last_transition``: the
        last row is left out first, as the thesis code's ``for trans in buffer[:-1]``
        (foty-hub/msc_thesis@9374447:src/crl/cons/calib.py#L157).
        """
        if self.drop_last_transition:
            x, a, e, ok = x[:-1], a[:-1], e[:-1], ok[:-1]
            if not ok.any():
                raise ValueError("drop_last_transition leaves no valid score to calibrate on")
        disc = self._make_discretiser()
        if isinstance(disc, TreePartition):
            disc.fit(x[ok], e[ok])
        else:
            disc.fit(self._grid_states(x), None)  # type: ignore[arg-type]
        self._disc = disc
        n_tilings = disc.n_tilings
        if disc.n_codes * n_tilings * self.n_actions >= _SENTINEL:
            raise ValueError("too many cells for int64 keys; use fewer bins or 'tree'")
        keys = (disc.state_codes(x[ok]) * self.n_actions + a[ok][:, None]).ravel()
        s = np.repeat(e[ok], n_tilings)  # row-major ravel keeps time order within each cell
        keep = keep_most_recent(keys, self.max_calib)
        labels, value, n, small = grouped_conformal(keys[keep], s[keep], self.alpha, self.quantile)
        calibrated = n >= self.min_calib
        self.fallback_, self.fallback_small_ = self._fallback(value, calibrated, e[ok])
        self.fallback_auto_ = None  # a refit needs a new selection
        self.fallback_base_ = self.fallback_  # the "max" rule's value under "auto"
        self.cell_keys_ = labels
        self.cell_n_ = n
        self.cell_calibrated_ = calibrated
        self.cell_small_ = small & calibrated
        self.cell_offset_ = np.where(calibrated, value, self.fallback_)
        self.n_scores_ = int(ok.sum())
        self._build_lookup()

    def _build_lookup(self) -> None:
        """Per-state-code tables of the calibrated cells, so a batch costs a few numpy calls.

        Row r of ``_lookup_values`` (R + 1, A) holds the offsets of one state code (the
        fallback where (code, a) is not calibrated), ``_lookup_miss`` (R + 1, A) the fallback
        mask; the last row is that of every other code. Dense (row = code) when there are at
        most ``_DENSE_MAX_CELLS`` (code, action) cells (37 kB), else the rows are the
        calibrated codes only, found with ``np.searchsorted`` in ``_lookup_keys``.
        """
        cal = self.cell_calibrated_
        codes, actions = np.divmod(self.cell_keys_[cal], self.n_actions)
        n_codes = self._disc.n_codes * self._disc.n_tilings
        self._lookup_dense = n_codes * self.n_actions <= _DENSE_MAX_CELLS
        disc = self._disc  # a plain grid with float place values: the compiled look-up
        self._grid_compiled = (
            isinstance(disc, UniformGrid) and disc.kind == "grid" and disc._place_f is not None
        )
        if self._lookup_dense:
            rows, n_rows = codes, n_codes
            self._lookup_keys = np.empty(0, dtype=np.int64)
        else:
            unique = np.unique(codes)
            rows, n_rows = np.searchsorted(unique, codes), unique.size
            self._lookup_keys = np.append(unique, _SENTINEL)
        self._lookup_values = np.full((n_rows + 1, self.n_actions), self.fallback_)
        self._lookup_miss = np.ones((n_rows + 1, self.n_actions), dtype=bool)
        self._lookup_values[rows, actions] = self.cell_offset_[cal]
        self._lookup_miss[rows, actions] = False

    def _lookup_rows(self, codes: np.ndarray) -> np.ndarray:
        """int64 state codes (any shape) -> their rows of the lookup tables (last: no cell)."""
        last = self._lookup_values.shape[0] - 1
        if self._lookup_dense:
            # as uint64 a negative code (from a NaN state) is huge: it lands on the last row
            return np.minimum(codes.view(np.uint64), last)
        pos = np.searchsorted(self._lookup_keys, codes)
        return np.where(self._lookup_keys[pos] == codes, pos, last)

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
        if self._grid_compiled:
            x = float_obs(obs, self.obs_dim)  # validates the shape of obs
            if abstains(self.fallback_auto_):
                return abstained_offsets(x.shape[0], self.n_actions)
            return self._grid_lookup(x)
        codes = self._disc.state_codes(obs)  # (B, T); validates the shape of obs
        if abstains(self.fallback_auto_):
            return abstained_offsets(codes.shape[0], self.n_actions)
        rows = self._lookup_rows(codes.T)  # (T, B): reductions over tilings run on slabs
        if rows.shape[0] == 1:  # one tiling: the hot path
            return np.take(self._lookup_values, rows[0], 0), np.take(self._lookup_miss, rows[0], 0)
        values = np.take(self._lookup_values, rows, 0)  # (T, B, A)
        agg = values.max(axis=0) if self.tile_aggregate == "max" else values.mean(axis=0)
        return agg, np.logical_or.reduce(np.take(self._lookup_miss, rows, 0), axis=0)

    def _grid_lookup(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The grid's offsets and mask of (B, obs_dim) float states in one compiled pass: the
        bin of every dimension (``UniformGrid.state_codes``' arithmetic, in its order), the
        code, its row of the lookup tables (a NaN state's: the last) and the row's values."""
        grid = self._disc
        assert isinstance(grid, UniformGrid) and grid.lo is not None
        b = x.shape[0]
        out = np.empty((b, self.n_actions))
        miss = np.empty((b, self.n_actions), dtype=bool)
        keys = self._lookup_keys[:-1]  # without the sentinel (dense: empty, unused)
        _grid_rows_gather(
            np.ascontiguousarray(x),
            grid.lo,
            grid._width,
            grid._degenerate,
            grid._place,
            float(grid.bins),
            self._lookup_dense,
            keys,
            self._lookup_values,
            self._lookup_miss,
            out,
            miss,
        )
        return out, miss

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
            **self._option_summary(),
        }

    def _option_summary(self) -> dict[str, Any]:
        """The thesis-code options, only when they differ from the defaults (so a default
        calibrator's summary is unchanged)."""
        out: dict[str, Any] = {}
        if self.bound_episodes_needed:
            out.update(grid_bounds=self.grid_bounds, bound_episodes=self.bound_episodes)
            out["n_bound_states"] = self.n_bound_states_
        if self.fallback_floor_zero:
            out["fallback_floor_zero"] = True
        if self.drop_last_transition:
            out["drop_last_transition"] = True
        if self.fallback != "max":
            out["fallback_rule"] = self.fallback
        if self.fallback == "auto":
            out["fallback_auto"] = self.fallback_auto_
        if self.fallback_unmet != "best":
            out["fallback_unmet"] = self.fallback_unmet
        return out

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
            self._lookup_miss,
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
            **({"n_bound_states": self.n_bound_states_} if self.bound_episodes_needed else {}),
            **auto_meta(self.fallback, self.fallback_auto_),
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
        self.n_bound_states_ = int(meta.get("n_bound_states", 0))
        self.fallback_auto_ = meta.get("fallback_auto")
        self.cell_keys_ = arrays["cell_keys"].astype(np.int64)
        self.cell_n_ = arrays["cell_n"].astype(np.int64)
        self.cell_calibrated_ = arrays["cell_calibrated"].astype(bool)
        self.cell_small_ = arrays["cell_small"].astype(bool)
        self.cell_offset_ = arrays["cell_offset"].astype(np.float64)
        sizes = {a.shape for a in (self.cell_n_, self.cell_calibrated_, self.cell_offset_)}
        if sizes != {self.cell_keys_.shape} or np.any(np.diff(self.cell_keys_) <= 0):
            raise ValueError("inconsistent cell tables")
        self._build_lookup()


@numba.njit(cache=True, nogil=True)
def _grid_rows_gather(
    x: np.ndarray,
    lo: np.ndarray,
    width: np.ndarray,
    degenerate: np.ndarray,
    place: np.ndarray,
    bins: float,
    dense: bool,
    keys: np.ndarray,
    values: np.ndarray,
    miss: np.ndarray,
    out: np.ndarray,
    out_miss: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Per state: bin = clip(floor((x - lo) / width * bins), 0, bins - 1) per dimension (a
    degenerate one: bins - 1 above lo, else 0), code = sum(bin * place), its lookup row (dense:
    the code; else its position among ``keys``; no cell, or a NaN: the last row), its values."""
    last = values.shape[0] - 1
    top = bins - 1.0
    for i in range(x.shape[0]):
        code = 0
        nan = False
        for j in range(x.shape[1]):
            xf = np.float64(x[i, j])
            if degenerate[j]:
                z = bins if xf > lo[j] else 0.0
            else:
                z = np.floor(((xf - lo[j]) / width[j]) * bins)
                if math.isnan(z):
                    nan = True
                    break
            z = min(max(z, 0.0), top)
            code += np.int64(z) * place[j]
        if nan:
            row = last
        elif dense:
            row = min(code, last)
        else:
            pos = np.searchsorted(keys, code)
            row = pos if pos < keys.shape[0] and keys[pos] == code else last
        for a in range(values.shape[1]):
            out[i, a] = values[row, a]
            out_miss[i, a] = miss[row, a]
