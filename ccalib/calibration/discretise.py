"""State-space discretisers for CC-DISC (thesis §2.3, §4.6.1, §5.3.1).

A discretiser maps states to integer *state codes*, one per tiling: ``state_codes(obs)`` is
(B, n_tilings) int64, with tiling j's codes in ``[j * n_codes, (j + 1) * n_codes)``. CC-DISC
appends the action (cell key = code * n_actions + a), so a cell is (bins..., action). Codes are
mixed-radix integers, never indices into a dense bins^dims array: storage follows the visited
cells only.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ccalib.calibration.checks import check_choice, check_int, check_obs, check_quantiles
from ccalib.calibration.choices import (
    TILE_AGGREGATES,
    TREE_CRITERIA,
    TileAggregate,
    TreeCriterion,
)

_INT64_MAX = np.iinfo(np.int64).max


def float_obs(obs: np.ndarray, obs_dim: int) -> np.ndarray:
    """(B, obs_dim) float states as given (float32 stays float32: every use promotes it
    exactly), else a float64 copy (:func:`check_obs`); ParamError on a wrong shape."""
    if isinstance(obs, np.ndarray) and obs.dtype.kind == "f" and obs.shape[1:] == (obs_dim,):
        return obs
    return check_obs(obs, obs_dim)


def n_grid_codes(discretiser: str, bins: int, dims: int, n_tilings: int = 1) -> int:
    """The state codes of a ``"grid"`` (bins**dims) or ``"tile"`` ((bins + 1)**dims per
    tiling) discretiser over ``dims`` dimensions; CC-DISC's cells are these times the actions,
    keyed in int64 (a grid over many dimensions cannot be built)."""
    if discretiser == "grid":
        return bins**dims
    return (bins + 1) ** dims * n_tilings


def _radix(base: int, dims: int) -> np.ndarray:
    """(dims,) int64 place values base**d; ValueError if base**dims overflows int64."""
    if base**dims > _INT64_MAX:
        raise ValueError(f"{base}**{dims} cells do not fit in int64 keys; use fewer bins or 'tree'")
    return np.array([base**d for d in range(dims)], dtype=np.int64)


class Discretiser(Protocol):
    """What CC-DISC needs from a discretiser."""

    obs_dim: int
    n_tilings: int
    n_codes: int  # codes per tiling

    def fit(self, obs: np.ndarray, scores: np.ndarray) -> Discretiser: ...

    def state_codes(self, obs: np.ndarray) -> np.ndarray: ...

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]: ...


class UniformGrid:
    """Uniform bins between per-dimension quantiles of the calibration states (thesis §2.3).

    lo/hi = numpy linear ``quantiles`` of ``obs`` per dimension; bin = clip(floor((x - lo) /
    (hi - lo) * bins), 0, bins - 1) (docs/semantics.md#cc-disc-cells-and-fallback). A degenerate dimension (hi == lo) takes the
    limit of that rule: bin 0 for x <= lo, bins - 1 above.
    """

    kind = "grid"

    def __init__(self, bins: int = 6, quantiles: tuple[float, float] = (0.1, 0.9)) -> None:
        self.bins = check_int("bins", bins, 1)
        self.quantiles = check_quantiles(quantiles)
        self.n_tilings = 1
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None

    def fit(self, obs: np.ndarray, scores: np.ndarray | None = None) -> UniformGrid:
        """Set lo/hi from (N, obs_dim) states; ``scores`` are unused."""
        x = np.asarray(obs, dtype=np.float64)
        lo, hi = np.quantile(x, self.quantiles, axis=0)
        self._set(lo, hi)
        return self

    def _set(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo, self.hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.obs_dim = int(self.lo.size)
        self._degenerate = self.hi <= self.lo
        self._any_degenerate = bool(self._degenerate.any())
        self._width = np.where(self._degenerate, 1.0, self.hi - self.lo)
        self._base = self.bins
        self._place = _radix(self._base, self.obs_dim)
        self.n_codes = self._base**self.obs_dim
        # float place values: the dot product is then BLAS and exact (codes < 2**53 checked)
        self._place_f = self._place.astype(np.float64) if self.n_codes < 2**53 else None

    def _encode(self, b: np.ndarray) -> np.ndarray:
        """(..., d) float or int bin indices -> (...) int64 mixed-radix codes."""
        if self._place_f is not None:
            return (b @ self._place_f).astype(np.int64)
        return b.astype(np.int64) @ self._place

    def _scaled(self, x: np.ndarray) -> np.ndarray:
        """(B, d) float64 positions (x - lo) / (hi - lo) * bins of float states ``x`` (float32
        is promoted exactly), degenerate dims mapped to 0 / +big; in place after the first op."""
        z = x - self.lo
        z /= self._width
        z *= self.bins
        if self._any_degenerate:
            z = np.where(self._degenerate, np.where(x > self.lo, float(self.bins), 0.0), z)
        return z

    def bin_indices(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, obs_dim) int64 bin index per dimension."""
        if self.lo is None:
            raise RuntimeError("UniformGrid is not fitted: call fit(obs) first")
        z = self._scaled(float_obs(obs, self.obs_dim))
        return np.clip(np.floor(z), 0, self.bins - 1).astype(np.int64)

    def state_codes(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, 1) int64 mixed-radix cell codes."""
        if self.lo is None:
            raise RuntimeError("UniformGrid is not fitted: call fit(obs) first")
        z = self._scaled(float_obs(obs, self.obs_dim))
        np.clip(np.floor(z, out=z), 0, self.bins - 1, out=z)
        return self._encode(z)[:, None]

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        assert self.lo is not None and self.hi is not None
        return {"kind": self.kind, "bins": self.bins, "quantiles": list(self.quantiles)}, {
            "lo": self.lo,
            "hi": self.hi,
        }

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> UniformGrid:
        grid = cls(params["bins"], tuple(params["quantiles"]))  # type: ignore[arg-type]
        grid._set(arrays["lo"], arrays["hi"])
        return grid


class TileCoding(UniformGrid):
    """``n_tilings`` uniform grids, tiling j shifted by j / n_tilings of a bin (thesis §2.3).

    Tiling j: bin = clip(floor((x - lo) / (hi - lo) * bins + j / n_tilings), 0, bins - 1 + [j > 0])
    (a shifted tiling needs one more tile to cover [lo, hi]); tiling 0 is exactly
    :class:`UniformGrid`. CC-DISC calibrates every tiling's cells separately and aggregates
    the per-tiling offsets with ``aggregate`` ("max", conservative, or "mean").
    """

    kind = "tile"

    def __init__(
        self,
        bins: int = 6,
        quantiles: tuple[float, float] = (0.1, 0.9),
        n_tilings: int = 4,
        aggregate: TileAggregate = "max",
    ) -> None:
        super().__init__(bins, quantiles)
        self.n_tilings = check_int("n_tilings", n_tilings, 1)
        self.aggregate = check_choice("aggregate", aggregate, TILE_AGGREGATES)

    def _set(self, lo: np.ndarray, hi: np.ndarray) -> None:
        super()._set(lo, hi)
        self._base = self.bins + 1
        self._place = _radix(self._base, self.obs_dim)
        self.n_codes = self._base**self.obs_dim
        self._place_f = self._place.astype(np.float64) if self.n_codes < 2**53 else None
        if self.n_codes * self.n_tilings > _INT64_MAX:
            raise ValueError("tile coding cells do not fit in int64 keys; use fewer bins")

    def state_codes(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_tilings) int64 codes, tiling j offset by j * n_codes."""
        if self.lo is None:
            raise RuntimeError("TileCoding is not fitted: call fit(obs) first")
        z = self._scaled(float_obs(obs, self.obs_dim))
        j = np.arange(self.n_tilings)
        # all tilings at once: (T, B, d) bins of z + j / T; tiling j > 0 is one tile wider
        b = np.floor(z + (j / self.n_tilings)[:, None, None])
        np.clip(b, 0, self.bins, out=b)
        np.minimum(b[0], self.bins - 1, out=b[0])
        codes = self._encode(b.reshape(-1, self.obs_dim)).reshape(self.n_tilings, -1)
        codes += (j * self.n_codes)[:, None]
        return codes.T

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        params, arrays = super().get_state()
        params.update(n_tilings=self.n_tilings, aggregate=self.aggregate)
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> TileCoding:
        tiles = cls(
            params["bins"],
            tuple(params["quantiles"]),  # type: ignore[arg-type]
            params["n_tilings"],
            params["aggregate"],
        )
        tiles._set(arrays["lo"], arrays["hi"])
        return tiles


class TreePartition:
    """A deterministic data-driven binary partition of the state space (thesis §2.3, §5.3.1).

    Built depth first (left child first) from the calibration states. A node becomes a leaf
    at ``max_depth`` or when no admissible split exists; a split is admissible when both
    children keep at least ``min_samples_leaf`` states.

    * ``criterion="median"``: try dimensions in decreasing order of the node's spread
      relative to the whole data (std in node / global std, ties by dimension index) and split
      at the node's median (left: x <= median); the first admissible one wins.
    * ``criterion="variance"``: among thresholds at the node's 10 %, 20 %, ..., 90 % linear
      quantiles of every dimension, take the admissible split with the smallest summed
      squared deviation of the scores in the children (first in (dim, quantile) order on
      ties), if it reduces the node's own.

    Leaves are numbered 0.. in creation order; a leaf is one state code (one tiling).
    """

    kind = "tree"
    _VAR_LEVELS = np.linspace(0.1, 0.9, 9)

    def __init__(
        self,
        max_depth: int = 6,
        min_samples_leaf: int = 50,
        criterion: TreeCriterion = "median",
    ) -> None:
        self.max_depth = check_int("max_depth", max_depth, 0)
        self.min_samples_leaf = check_int("min_samples_leaf", min_samples_leaf, 1)
        self.criterion = check_choice("criterion", criterion, TREE_CRITERIA)
        self.n_tilings = 1
        self.feature: np.ndarray | None = None

    def _split(
        self, x: np.ndarray, s: np.ndarray, global_std: np.ndarray
    ) -> tuple[int, float] | None:
        """Best admissible (dimension, threshold) for the node's states x (m, d), or None."""
        m = x.shape[0]
        if m < 2 * self.min_samples_leaf:
            return None
        if self.criterion == "median":
            spread = x.std(axis=0) / global_std
            for d in np.argsort(-spread, kind="stable"):
                thr = float(np.median(x[:, d]))
                n_left = int(np.count_nonzero(x[:, d] <= thr))
                if min(n_left, m - n_left) >= self.min_samples_leaf:
                    return int(d), thr
            return None
        best: tuple[int, float] | None = None
        best_sse = float(((s - s.mean()) ** 2).sum())
        for d in range(x.shape[1]):
            for thr in np.quantile(x[:, d], self._VAR_LEVELS):
                left = x[:, d] <= thr
                n_left = int(left.sum())
                if min(n_left, m - n_left) < self.min_samples_leaf:
                    continue
                sl, sr = s[left], s[~left]
                sse = float(((sl - sl.mean()) ** 2).sum() + ((sr - sr.mean()) ** 2).sum())
                if sse < best_sse:
                    best, best_sse = (d, float(thr)), sse
        return best

    def fit(self, obs: np.ndarray, scores: np.ndarray) -> TreePartition:
        """Grow the tree on (N, obs_dim) states and their (N,) scores (used by "variance")."""
        x = np.asarray(obs, dtype=np.float64)
        s = np.asarray(scores, dtype=np.float64)
        self.obs_dim = x.shape[1]
        std = x.std(axis=0)
        global_std = np.where(std > 0, std, 1.0)
        feature: list[int] = []
        threshold: list[float] = []
        left: list[int] = []
        right: list[int] = []
        leaf: list[int] = []
        n_leaves = 0

        def new_node() -> int:
            feature.append(-1)
            threshold.append(0.0)
            left.append(-1)
            right.append(-1)
            leaf.append(-1)
            return len(feature) - 1

        stack = [(new_node(), np.arange(x.shape[0]), 0)]
        while stack:
            node, idx, depth = stack.pop()
            split = None if depth >= self.max_depth else self._split(x[idx], s[idx], global_std)
            if split is None:
                leaf[node] = n_leaves
                n_leaves += 1
                continue
            d, thr = split
            go_left = x[idx, d] <= thr
            feature[node], threshold[node] = d, thr
            left[node], right[node] = new_node(), new_node()
            # push right first so the left subtree is built (and numbered) first
            stack.append((right[node], idx[~go_left], depth + 1))
            stack.append((left[node], idx[go_left], depth + 1))
        self._set(
            np.array(feature, np.int64),
            np.array(threshold, np.float64),
            np.array(left, np.int64),
            np.array(right, np.int64),
            np.array(leaf, np.int64),
            self.obs_dim,
        )
        return self

    def _set(self, feature, threshold, left, right, leaf, obs_dim) -> None:  # type: ignore[no-untyped-def]
        self.feature, self.threshold, self.left, self.right, self.leaf = (
            feature,
            threshold,
            left,
            right,
            leaf,
        )
        self.obs_dim = int(obs_dim)
        self.n_codes = int(leaf.max()) + 1
        self._depth = self.max_depth
        self._descent, self._levels = _descent_tables(feature, threshold, left, right)

    def leaves(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B,) int64 leaf numbers, by a vectorised descent (x <= threshold:
        left; a leaf is its own child, so every row takes the tree's depth in steps)."""
        if self.feature is None:
            raise RuntimeError("TreePartition is not fitted: call fit(obs, scores) first")
        x = float_obs(obs, self.obs_dim)
        flat = x.ravel()
        row_start = np.arange(0, flat.size, self.obs_dim)
        feature, threshold, child = self._descent
        node = np.zeros(x.shape[0], dtype=np.int64)
        for _ in range(self._levels):
            go_left = flat[row_start + feature[node]] <= threshold[node]
            node = child[2 * node + go_left]
        return self.leaf[node]

    def state_codes(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, 1) int64 leaf codes."""
        return self.leaves(obs)[:, None]

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        assert self.feature is not None
        params = {
            "kind": self.kind,
            "max_depth": self.max_depth,
            "min_samples_leaf": self.min_samples_leaf,
            "criterion": self.criterion,
            "obs_dim": self.obs_dim,
        }
        arrays = {
            "feature": self.feature,
            "threshold": self.threshold,
            "left": self.left,
            "right": self.right,
            "leaf": self.leaf,
        }
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> TreePartition:
        tree = cls(params["max_depth"], params["min_samples_leaf"], params["criterion"])
        tree._set(
            arrays["feature"],
            arrays["threshold"],
            arrays["left"],
            arrays["right"],
            arrays["leaf"],
            params["obs_dim"],
        )
        return tree


def _descent_tables(
    feature: np.ndarray, threshold: np.ndarray, left: np.ndarray, right: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], int]:
    """The tree as descent tables ((n,) feature, (n,) threshold, (2n,) child: [2i] right,
    [2i + 1] left child of node i; a leaf is feature 0, threshold +inf and its own child) and
    its depth (the longest root-to-leaf path)."""
    nodes = np.arange(feature.size)
    is_leaf = feature < 0
    child = np.stack([np.where(is_leaf, nodes, right), np.where(is_leaf, nodes, left)], axis=1)
    tables = (np.maximum(feature, 0), np.where(is_leaf, np.inf, threshold), child.ravel())
    depth = np.zeros(feature.size, dtype=np.int64)
    for i in np.flatnonzero(~is_leaf):  # a parent is numbered before its children
        depth[left[i]] = depth[right[i]] = depth[i] + 1
    return tables, int(depth.max())


DISCRETISERS: dict[str, Any] = {"grid": UniformGrid, "tile": TileCoding, "tree": TreePartition}
