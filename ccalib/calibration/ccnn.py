"""CC-NN: nearest-neighbour conformal calibration (thesis §4.7, Algorithm 2; DESIGN §3).

States are standardised with the mean and population std of ``t.obs`` (a constant
dimension keeps std 1). By default there is one index per action over the calibration points
that took it; delta(s, a) = clipped conformal quantile of the scores of the k nearest points of
action a. Cut-off for action a = the ``max_distance_quantile`` (linear) quantile, over the
points of a, of each point's distance to its k-th nearest *other* point; a query whose k-th
distance exceeds it gets the fallback = the largest offset over all calibration points (each
from its k nearest others). ``action_as_feature=True`` reproduces the thesis code's geometry:
one index over [standardised state, standardised action] (facts.md), one global cut-off.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from ccalib.calibration.base import QFunction
from ccalib.calibration.conformal import check_alpha, check_quantile_mode, conformal_rank
from ccalib.calibration.discretise import check_obs
from ccalib.calibration.io import load_calibrator, save_calibrator
from ccalib.calibration.knn import INDEXES, KNNIndex, make_index, query_excluding_self
from ccalib.calibration.scores import SCORE_KINDS, TARGET_KINDS, calibration_scores, check_choice
from ccalib.calibration.transitions import Transitions


def _neighbour_quantile(neighbour_scores: np.ndarray, rank: int) -> np.ndarray:
    """(B, k) scores -> (B,) their order statistic of 0-based ``rank``."""
    return np.partition(neighbour_scores, rank, axis=1)[:, rank]


class CCNN:
    """Nearest-neighbour conformal calibrator; implements the ``Calibrator`` protocol.

    ``index``: "auto" (measured default), "brute", "kdtree", "ckdtree", "faiss" (exact) or
    "hnsw" (approximate). ``sparse_actions``: what to do with an action taken by fewer than
    k + 1 calibration points (too few for a cut-off): "raise" (default) or "fallback" (that
    action always gets the fallback offset).
    """

    def __init__(
        self,
        alpha: float = 0.1,
        k: int = 50,
        max_distance_quantile: float = 0.9,
        action_as_feature: bool = False,
        index: str = "auto",
        score: str = "signed",
        target: str = "td",
        truncation_as_terminal: bool = False,
        quantile: str = "exact",
        sparse_actions: str = "raise",
    ) -> None:
        self.alpha = check_alpha(alpha)
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or k < 1:
            raise ValueError(f"k must be an int >= 1, got {k!r}")
        self.k = int(k)
        if not isinstance(max_distance_quantile, int | float) or not (
            0.0 <= max_distance_quantile <= 1.0
        ):
            raise ValueError(
                f"max_distance_quantile must be a float in [0, 1], got {max_distance_quantile!r}"
            )
        self.max_distance_quantile = float(max_distance_quantile)
        if not isinstance(action_as_feature, bool):
            raise ValueError(f"action_as_feature must be a bool, got {action_as_feature!r}")
        self.action_as_feature = action_as_feature
        self.index = check_choice("index", index, ("auto", *INDEXES))
        self.score = check_choice("score", score, SCORE_KINDS)
        self.target = check_choice("target", target, TARGET_KINDS)
        self.truncation_as_terminal = bool(truncation_as_terminal)
        self.quantile = check_quantile_mode(quantile)
        self.sparse_actions = check_choice("sparse_actions", sparse_actions, ("raise", "fallback"))
        self._fitted = False
        self.n_actions = 0

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a JSON-able dict."""
        return {
            "alpha": self.alpha,
            "k": self.k,
            "max_distance_quantile": self.max_distance_quantile,
            "action_as_feature": self.action_as_feature,
            "index": self.index,
            "score": self.score,
            "target": self.target,
            "truncation_as_terminal": self.truncation_as_terminal,
            "quantile": self.quantile,
            "sparse_actions": self.sparse_actions,
        }

    # ------------------------------------------------------------------ fitting
    def fit(self, t: Transitions, q_fn: QFunction, gamma: float) -> CCNN:
        """Score the transitions with ``q_fn`` and build the per-action indexes."""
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
    ) -> CCNN:
        """Calibrate from precomputed scores: ``obs`` (N, d), ``actions`` (N,), ``eps`` (N,)."""
        start = time.perf_counter() if _start is None else _start
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"obs must be a non-empty (N, obs_dim) array, got shape {x.shape}")
        a = np.asarray(actions, dtype=np.int64)
        e = np.asarray(eps, dtype=np.float64)
        ok = np.ones(x.shape[0], bool) if valid is None else np.asarray(valid, dtype=bool)
        if a.shape != (x.shape[0],) or e.shape != a.shape or ok.shape != a.shape:
            raise ValueError("obs, actions, eps and valid must have matching lengths")
        if not isinstance(n_actions, int | np.integer) or n_actions < 1:
            raise ValueError(f"n_actions must be an int >= 1, got {n_actions!r}")
        self.n_actions = int(n_actions)
        if a.min() < 0 or a.max() >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {a.min()}..{a.max()}")
        self.obs_dim = x.shape[1]
        self.mean_ = x.mean(axis=0)
        std = x.std(axis=0)  # population std (ddof=0), as sklearn's StandardScaler
        self.std_ = np.where(std > 0, std, 1.0)
        am, asd = a.mean(), a.std()
        self.action_mean_, self.action_std_ = float(am), float(asd if asd > 0 else 1.0)
        self.points_ = (x[ok] - self.mean_) / self.std_
        self.point_actions_ = a[ok]
        self.point_scores_ = e[ok]
        self._build()
        self.fit_seconds_ = time.perf_counter() - start
        self._fitted = True
        return self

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
    def _check_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("CCNN is not fitted: call fit(t, q_fn, gamma) first")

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

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_actions) corrections delta(s, a)."""
        return self.offsets_with_fallback(obs)[0]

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

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the calibration points and scores to directory ``path``; indexes are rebuilt
        on load (deterministically)."""
        self._check_fitted()
        meta = {
            "params": self.get_params(),
            "n_actions": self.n_actions,
            "obs_dim": self.obs_dim,
            "action_mean": self.action_mean_,
            "action_std": self.action_std_,
            "fit_seconds": self.fit_seconds_,
        }
        arrays = {
            "mean": self.mean_,
            "std": self.std_,
            "points": self.points_,
            "point_actions": self.point_actions_,
            "point_scores": self.point_scores_,
        }
        save_calibrator(path, type(self).__name__, meta, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CCNN:
        """Read a calibrator written by :meth:`save`; ValueError on a corrupt file."""
        meta, arrays = load_calibrator(path, cls.__name__)
        try:
            nn = cls(**meta["params"])
            nn.n_actions, nn.obs_dim = int(meta["n_actions"]), int(meta["obs_dim"])
            nn.action_mean_, nn.action_std_ = float(meta["action_mean"]), float(meta["action_std"])
            nn.fit_seconds_ = float(meta["fit_seconds"])
            nn.mean_, nn.std_ = arrays["mean"], arrays["std"]
            nn.points_ = arrays["points"]
            nn.point_actions_ = arrays["point_actions"].astype(np.int64)
            nn.point_scores_ = arrays["point_scores"].astype(np.float64)
        except (KeyError, TypeError) as err:
            raise ValueError(f"{path}: calibrator file is incomplete ({err!r})") from err
        n = nn.point_scores_.shape[0]
        if nn.points_.shape != (n, nn.obs_dim) or nn.point_actions_.shape != (n,):
            raise ValueError(f"{path}: inconsistent point arrays")
        nn._build()
        nn._fitted = True
        return nn
