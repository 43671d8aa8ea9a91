"""CC-NN: nearest-neighbour conformal calibration (thesis §4.7, Algorithm 2; docs/semantics.md#cc-nn).

States are standardised with the mean and population std of ``t.obs`` (a constant
dimension keeps std 1). By default there is one index per action over the calibration points
that took it; delta(s, a) = clipped conformal quantile of the scores of the k nearest points of
action a. Cut-off for action a = the ``max_distance_quantile`` (linear) quantile, over the
points of a, of each point's distance to its k-th nearest *other* point; a query whose k-th
distance exceeds it gets the fallback = the largest offset over all calibration points (each
from its k nearest others). ``action_as_feature=True`` reproduces the thesis code's geometry:
one index over [standardised state, standardised action] (docs/semantics.md#cc-nn), one global cut-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccalib.calibration.base import BaseCalibrator
from ccalib.calibration.checks import (
    check_alpha,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_obs,
    check_quantile_mode,
)
from ccalib.calibration.choices import (
    INDEX_CHOICES,
    SCORE_KINDS,
    SPARSE_ACTIONS,
    TARGET_KINDS,
    IndexChoice,
    QuantileMode,
    ScoreKind,
    SparseActions,
    TargetKind,
)
from ccalib.calibration.conformal import conformal_rank
from ccalib.calibration.knn import KNNIndex, make_index, query_excluding_self


def _neighbour_quantile(neighbour_scores: np.ndarray, rank: int) -> np.ndarray:
    """(B, k) scores -> (B,) their order statistic of 0-based ``rank``."""
    return np.partition(neighbour_scores, rank, axis=1)[:, rank]


class CCNN(BaseCalibrator):
    """Nearest-neighbour conformal calibrator; implements the ``Calibrator`` protocol.

    ``alpha`` in (0, 1); ``k`` >= 1 neighbours; ``max_distance_quantile`` in [0, 1] (0: the
    smallest k-th-neighbour distance is the cut-off, almost every query falls back; 1: the
    largest). ``index``: "auto" (measured default), "brute", "kdtree", "ckdtree", "faiss"
    (exact) or "hnsw" (approximate). ``sparse_actions``: what to do with an action taken by
    fewer than k + 1 calibration points (too few for a cut-off): "fallback" (default: that
    action always gets the fallback offset, it is out of distribution) or "raise".
    """

    def __init__(
        self,
        alpha: float = 0.1,
        k: int = 50,
        max_distance_quantile: float = 0.9,
        action_as_feature: bool = False,
        index: IndexChoice = "auto",
        score: ScoreKind = "signed",
        target: TargetKind = "td",
        truncation_as_terminal: bool = False,
        quantile: QuantileMode = "exact",
        sparse_actions: SparseActions = "fallback",
    ) -> None:
        self.alpha = check_alpha(alpha)
        self.k = check_int("k", k, 1)
        self.max_distance_quantile = check_float(
            "max_distance_quantile", max_distance_quantile, ge=0.0, le=1.0
        )
        self.action_as_feature = check_bool("action_as_feature", action_as_feature)
        self.index = check_choice("index", index, INDEX_CHOICES)
        self.score = check_choice("score", score, SCORE_KINDS)
        self.target = check_choice("target", target, TARGET_KINDS)
        self.truncation_as_terminal = check_bool("truncation_as_terminal", truncation_as_terminal)
        self.quantile = check_quantile_mode(quantile)
        self.sparse_actions = check_choice("sparse_actions", sparse_actions, SPARSE_ACTIONS)

    # ------------------------------------------------------------------ fitting
    def _fit(self, x: np.ndarray, a: np.ndarray, e: np.ndarray, ok: np.ndarray) -> None:
        """Standardise the states and build the per-action indexes (Algorithm 2)."""
        self.mean_ = x.mean(axis=0)
        std = x.std(axis=0)  # population std (ddof=0), as sklearn's StandardScaler
        self.std_ = np.where(std > 0, std, 1.0)
        am, asd = a.mean(), a.std()
        self.action_mean_, self.action_std_ = float(am), float(asd if asd > 0 else 1.0)
        self.points_ = (x[ok] - self.mean_) / self.std_
        self.point_actions_ = a[ok]
        self.point_scores_ = e[ok]
        self._build()

    def _groups(self) -> list[np.ndarray]:
        """Row numbers (into points_) of each index: one per action, or one for all."""
        if self.action_as_feature:
            return [np.arange(self.point_actions_.size)]
        return [np.flatnonzero(self.point_actions_ == a) for a in range(self.n_actions)]

    def _features(self, z: np.ndarray, action: int | np.ndarray | None) -> np.ndarray:
        if not self.action_as_feature:
            return z
        act = np.broadcast_to(np.asarray(action, dtype=np.float64), (z.shape[0],))
        return np.column_stack([z, (act - self.action_mean_) / self.action_std_])

    def _build(self) -> None:
        """Indexes, per-point offsets, cut-offs and the fallback (Algorithm 2, lines 3-7)."""
        self._rank, small = (int(v) for v in conformal_rank(self.k, self.alpha, self.quantile))
        self.small_sets_ = bool(small)
        self._indexes: list[KNNIndex | None] = []
        self._rows = self._groups()
        self._group_scores = [self.point_scores_[rows] for rows in self._rows]
        self.cutoffs_ = np.full(len(self._rows), np.nan)
        point_offsets = []
        for g, rows in enumerate(self._rows):
            if rows.size < self.k + 1:
                label = "calibration set" if self.action_as_feature else f"action {g}"
                if self.sparse_actions == "raise" or self.action_as_feature:
                    raise ValueError(
                        f"k={self.k} needs at least k + 1 = {self.k + 1} points per index, but "
                        f"{label} has {rows.size}; lower k, collect more transitions, or pass "
                        "sparse_actions='fallback'"
                    )
                self._indexes.append(None)
                continue
            feats = self._features(self.points_[rows], self.point_actions_[rows])
            index = make_index(self.index, feats)
            dist, idx = query_excluding_self(index, feats, self.k)
            self.cutoffs_[g] = np.quantile(dist.max(axis=1), self.max_distance_quantile)
            point_offsets.append(_neighbour_quantile(self._group_scores[g][idx], self._rank))
            self._indexes.append(index)
        if not point_offsets:  # with sparse_actions="fallback" every action may be too sparse
            sizes = ", ".join(f"action {g}: {rows.size}" for g, rows in enumerate(self._rows))
            raise ValueError(
                f"k={self.k} needs at least k + 1 = {self.k + 1} points for some action, but "
                f"no action has that many ({sizes}); lower k or collect more transitions"
            )
        self.n_point_sets_ = int(sum(p.size for p in point_offsets))
        self.fallback_ = float(np.concatenate(point_offsets).max())

    # ------------------------------------------------------------------ inference
    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim) -> ((B, n_actions) offsets, (B, n_actions) bool fallback mask)."""
        self._check_fitted()
        z = (check_obs(obs, self.obs_dim) - self.mean_) / self.std_
        b = z.shape[0]
        out = np.full((b, self.n_actions), self.fallback_)
        mask = np.ones((b, self.n_actions), dtype=bool)
        for a in range(self.n_actions):
            g = 0 if self.action_as_feature else a
            index = self._indexes[g]
            if index is None or b == 0:
                continue
            # a search bounded by the cut-off: a neighbour beyond it means the fallback anyway
            dist, idx = index.query_within(self._features(z, a), self.k, self.cutoffs_[g])
            far = dist.max(axis=1) > self.cutoffs_[g]  # inf (beyond the cut-off) is far too
            if (~far).any():
                scores = self._group_scores[g][idx[~far]]
                out[~far, a] = _neighbour_quantile(scores, self._rank)
            mask[:, a] = far
        return out, mask

    # ------------------------------------------------------------------ reporting and files
    def summary(self) -> dict[str, Any]:
        """Plain JSON-able description of the fitted calibrator."""
        self._check_fitted()
        counts = np.bincount(self.point_actions_, minlength=self.n_actions)
        return {
            "method": "cc-nn",
            "alpha": self.alpha,
            "quantile": self.quantile,
            "k": self.k,
            "index": self.index,
            "n": int(self.point_scores_.size),
            "n_actions": self.n_actions,
            "points_per_action": counts.tolist(),
            "cutoffs": [None if np.isnan(c) else float(c) for c in self.cutoffs_],
            "n_small_sets": self.n_point_sets_ if self.small_sets_ else 0,
            "small_sets": self.small_sets_,
            "fallback": self.fallback_,
            "fit_seconds": self.fit_seconds_,
        }

    def _save_meta(self) -> dict[str, Any]:
        return {"action_mean": self.action_mean_, "action_std": self.action_std_}

    def _save_arrays(self) -> dict[str, np.ndarray]:
        """The calibration points and scores; the indexes are rebuilt on load
        (deterministically)."""
        return {
            "mean": self.mean_,
            "std": self.std_,
            "points": self.points_,
            "point_actions": self.point_actions_,
            "point_scores": self.point_scores_,
        }

    def _restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.action_mean_, self.action_std_ = float(meta["action_mean"]), float(meta["action_std"])
        self.mean_, self.std_ = arrays["mean"], arrays["std"]
        self.points_ = arrays["points"]
        self.point_actions_ = arrays["point_actions"].astype(np.int64)
        self.point_scores_ = arrays["point_scores"].astype(np.float64)
        n = self.point_scores_.shape[0]
        if self.points_.shape != (n, self.obs_dim) or self.point_actions_.shape != (n,):
            raise ValueError("inconsistent point arrays")
        self._build()
