"""CC-NN: nearest-neighbour conformal calibration (thesis §4.7, Algorithm 2; docs/semantics.md#cc-nn).

States are standardised with the mean and population std of ``t.obs`` (a constant
dimension keeps std 1). By default there is one index per action over the calibration points
that took it; delta(s, a) = clipped conformal quantile of the scores of the k nearest points of
action a. Cut-off for action a = the ``max_distance_quantile`` (linear) quantile, over the
points of a, of each point's distance to its k-th nearest *other* point; a query whose k-th
distance exceeds it gets the fallback = the largest offset over all calibration points (each
from its k nearest others). ``action_as_feature=True`` reproduces the thesis code's geometry:
one index over [standardised state, standardised action] (docs/semantics.md#cc-nn), one global cut-off.
``winsorise=0.01`` clips the scores to their 1st-99th percentiles before anything else and
``fallback="max_score"`` makes the fallback the largest (winsorised) score: the thesis code's
two score rules (docs/semantics.md#cc-nn).
"""

from __future__ import annotations

from typing import Any

import numba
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
    NN_FALLBACKS,
    NN_FEATURES,
    SCORE_KINDS,
    SPARSE_ACTIONS,
    TARGET_KINDS,
    FallbackUnmet,
    IndexChoice,
    NNFallback,
    NNFeatures,
    QuantileMode,
    ScoreKind,
    SparseActions,
    TargetKind,
)
from ccalib.calibration.conformal import conformal_rank
from ccalib.calibration.embedding import (
    Layers,
    check_layers,
    embed,
    feature_width,
    layers_from_arrays,
    layers_to_arrays,
)
from ccalib.calibration.fallback import (
    abstained_offsets,
    abstains,
    auto_meta,
    check_auto_options,
    check_fallback,
    rule_value,
)
from ccalib.calibration.kdtree import StateTree
from ccalib.calibration.knn import (
    KNNIndex,
    make_index,
    query_excluding_self,
    resolve_index,
)
from ccalib.calibration.scores import winsorise as winsorised

EMBEDDING_INDEX = "faiss"
"""The index "auto" picks for ``features="embedding"``: on 5,000 CartPole embeddings of width
256 (k = 50) faiss built and self-queried in 0.8 s and answered 1,000 queries in 0.07 s,
brute force 2.1 s / 0.41 s, cKDTree 4.1 s / 0.70 s, scikit-learn's KD-tree 11.7 s / 2.1 s
(docs/semantics.md#cc-nn)."""


TREE_KERNEL = "select"
"""The compiled tree's search kernel (:meth:`ccalib.calibration.kdtree.StateTree.offsets`):
"select", or "heap", the kernel it replaced, which gives the same answers bit for bit (kept
for the benchmarks and tests)."""


def _neighbour_quantile(neighbour_scores: np.ndarray, rank: int) -> np.ndarray:
    """(B, k) scores -> (B,) their order statistic of 0-based ``rank``."""
    return np.partition(neighbour_scores, rank, axis=1)[:, rank]


def _offset_bounds(
    group_scores: list[np.ndarray], k: int, rank: int
) -> tuple[np.ndarray, np.ndarray]:
    """(G,) lowest and (G,) highest calibrated offset of each index: the ``rank``-th smallest
    of any k of an index's n scores lies between the ``rank``-th smallest and the
    ``(n - k + rank)``-th smallest of all n (0-based). NaN for an index too small to search."""
    lo = np.full(len(group_scores), np.nan)
    hi = np.full(len(group_scores), np.nan)
    for g, scores in enumerate(group_scores):
        n = scores.size
        if n >= k + 1:
            ordered = np.sort(scores)
            lo[g], hi[g] = ordered[rank], ordered[n - k + rank]
    return lo, hi


PRUNE_MAX_SEARCHED = 0.7
"""The largest share of a batch's calibrated look-ups (those within the cut-off)
:meth:`CCNN.select_actions` may still have to search for the next batch to be pruned as
well: a count costs about a fifth of a search within the cut-off and as much as one beyond it
(benchmarks/results/calibration.md)."""
PRUNE_PAUSE = 7
"""Batches :meth:`CCNN.select_actions` searches in full after one that saved too little."""
PRUNE_MIN_BATCH = 64
"""Batches of fewer states :meth:`CCNN.select_actions` searches in full: the count's fixed cost
per call outweighs what it saves (a CartPole evaluation job of 75 episodes took 7 % longer than
with the full search when every batch size was pruned)."""


@numba.njit(cache=True, nogil=True)
def _decide(
    q: np.ndarray,
    far: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    fallback: float,
    actions: np.ndarray,
    search: np.ndarray,
    counts: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Per state i (``q`` (B, A), ``far`` (A, B)), Q - delta of action a lies in [q - hi[a],
    q - lo[a]] (the offset bounds), or is q - ``fallback`` where ``far[a, i]``. Decided,
    ``actions[i]`` is the first action with the largest lower end when that end is above every
    other action's upper end; else ``actions[i]`` = -1 and ``search[a, i]`` marks the
    calibrated look-ups of the actions whose upper end reaches the largest lower end (every
    action when a Q-value is NaN). ``counts``: undecided states, look-ups marked, calibrated
    look-ups (not far)."""
    b, n = q.shape
    lower = np.empty(n)
    upper = np.empty(n)
    for i in range(b):
        nan = False
        for a in range(n):
            if far[a, i]:
                lower[a] = q[i, a] - fallback
                upper[a] = lower[a]
            else:
                counts[2] += 1
                lower[a] = q[i, a] - hi[a]
                upper[a] = q[i, a] - lo[a]
            nan = nan or np.isnan(q[i, a])
        best = 0
        for a in range(1, n):
            if lower[a] > lower[best]:
                best = a
        other = -np.inf
        for a in range(n):
            if a != best and upper[a] > other:
                other = upper[a]
        if not nan and lower[best] > other:
            actions[i] = best
            continue
        counts[0] += 1
        actions[i] = -1
        for a in range(n):
            if not far[a, i] and (nan or upper[a] >= lower[best]):
                search[a, i] = True
                counts[1] += 1


@numba.njit(cache=True, nogil=True)
def _finish(
    q: np.ndarray, off: np.ndarray, far: np.ndarray, search: np.ndarray, actions: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``actions[i]`` of each undecided state (-1): the first maximum of q - ``off`` (``off``
    (A, B): the fallback where ``far``, searched where ``search``) over the actions that can
    still be it (far or searched; the others are below it), the first NaN as numpy's argmax
    takes it."""
    for i in range(q.shape[0]):
        if actions[i] >= 0:
            continue
        best, top = -1, -np.inf
        for a in range(q.shape[1]):
            if not (search[a, i] or far[a, i]):
                continue
            v = q[i, a] - off[a, i]
            if np.isnan(v):
                best = a
                break
            if best < 0 or v > top:
                best, top = a, v
        actions[i] = best


class CCNN(BaseCalibrator):
    """Nearest-neighbour conformal calibrator; implements the ``Calibrator`` protocol.

    ``alpha`` in (0, 1); ``k`` >= 1 neighbours; ``max_distance_quantile`` in [0, 1] (0: the
    smallest k-th-neighbour distance is the cut-off, almost every query falls back; 1: the
    largest). ``index``: "auto" (measured default), "brute", "kdtree", "ckdtree", "faiss"
    (exact) or "hnsw" (approximate). ``sparse_actions``: what to do with an action taken by
    fewer than k + 1 calibration points (too few for a cut-off): "fallback" (default: that
    action always gets the fallback offset, it is out of distribution) or "raise".
    ``winsorise`` in [0, 0.5): clip the valid scores (all actions jointly) to their
    ``winsorise`` and ``1 - winsorise`` linear quantiles before the offsets and the fallback
    are computed (0, the default: no clipping; the thesis code used 0.01). ``fallback``:
    "max" (default: the largest per-point offset), "max_score" (the largest score, after
    winsorising; the thesis code's), "global" (the clipped conformal quantile of all the
    (winsorised) scores at ``alpha``), a finite number, or "auto" (chosen by
    :func:`~ccalib.fit.select_fallback` on ``fallback_episodes`` >= 1
    nominal episodes within ``fallback_tolerance`` >= 0; ``fallback_unmet`` "abstain": zero
    offsets when no candidate is within it; docs/semantics.md#fallback-rules).
    ``features``: "state" (default) or "embedding": the neighbours are searched among the
    activations of the Q-network's last hidden layer (thesis §6.2), whose weights
    :meth:`use_embedding` gives before ``fit`` (:func:`ccalib.agents.hidden_layers`; an MLP's
    Linear layers or NatureCNN's convolutions and Linear layers, saved with the calibrator).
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
        winsorise: float = 0.0,
        fallback: NNFallback | float = "max",
        fallback_tolerance: float = 0.01,
        fallback_episodes: int = 100,
        fallback_unmet: FallbackUnmet = "best",
        features: NNFeatures = "state",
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
        self.winsorise = check_float("winsorise", winsorise, ge=0.0, lt=0.5)
        self.fallback = check_fallback(fallback, NN_FALLBACKS)
        self.fallback_tolerance, self.fallback_episodes, self.fallback_unmet = check_auto_options(
            self.fallback, fallback_tolerance, fallback_episodes, fallback_unmet
        )
        self.fallback_auto_: dict[str, Any] | None = None
        self.features = check_choice("features", features, NN_FEATURES)
        self.embedding_: Layers | None = None

    # ------------------------------------------------------------------ fitting
    def use_embedding(self, layers: Layers) -> CCNN:
        """Give the hidden layers of the Q-network whose last activations are the features
        under ``features="embedding"`` (:data:`ccalib.calibration.embedding.Layers`: Linear
        layers (weight (out, in), bias (out,)), after an image input and Conv2d layers for a
        convolutional network); returns self."""
        self.embedding_ = check_layers(layers)
        return self

    def _states(self, x: np.ndarray) -> np.ndarray:
        """(B, obs_dim) states -> (B, F) features: the states, or their embedding."""
        if self.features == "state":
            return x
        if self.embedding_ is None:
            raise ValueError(
                "features='embedding' needs the Q-network's hidden layers: call "
                "use_embedding(ccalib.agents.hidden_layers(model)) before fit"
            )
        return embed(check_layers(self.embedding_, x.shape[1], copy=False), x)

    def _fit(self, x: np.ndarray, a: np.ndarray, e: np.ndarray, ok: np.ndarray) -> None:
        """Standardise the states (or embeddings) and build the per-action indexes
        (Algorithm 2)."""
        x = self._states(x)
        self.mean_ = x.mean(axis=0)
        std = x.std(axis=0)  # population std (ddof=0), as sklearn's StandardScaler
        self.std_ = np.where(std > 0, std, 1.0)
        am, asd = a.mean(), a.std()
        self.action_mean_, self.action_std_ = float(am), float(asd if asd > 0 else 1.0)
        self.points_ = (x[ok] - self.mean_) / self.std_
        self.point_actions_ = a[ok]
        self.point_scores_ = e[ok]
        self.fallback_auto_ = None  # a refit needs a new selection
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

    def _index_kind(self) -> str:
        """``index``; "auto" is :data:`EMBEDDING_INDEX` for embedding features (measured:
        docs/semantics.md#cc-nn), else knn's default."""
        embedding = self.index == "auto" and self.features != "state"
        return EMBEDDING_INDEX if embedding else self.index

    def _build(self) -> None:
        """Indexes, per-point offsets, cut-offs and the fallback (Algorithm 2, lines 3-7)."""
        self._rank, small = (int(v) for v in conformal_rank(self.k, self.alpha, self.quantile))
        self.small_sets_ = bool(small)
        self._indexes: list[KNNIndex | None] = []
        # cKDTree's answers come from the compiled tree (kdtree.py): the same, searched faster
        compiled = resolve_index(self._index_kind()) == "ckdtree"
        self._trees: list[StateTree | None] | None = [] if compiled else None
        self._tree_kernel = TREE_KERNEL  # "heap": the previous kernel, the same answers
        self._rows = self._groups()
        scores = winsorised(self.point_scores_, self.winsorise)  # (N,); a copy when 0
        self._group_scores = [scores[rows] for rows in self._rows]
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
                if self._trees is not None:
                    self._trees.append(None)
                continue
            feats = self._features(self.points_[rows], self.point_actions_[rows])
            index = make_index(self._index_kind(), feats)
            if self._trees is not None:
                self._trees.append(StateTree(feats, self._group_scores[g]))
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
        self._bounds = _offset_bounds(self._group_scores, self.k, self._rank)
        self._prune_pause = 0  # batches select_actions searches in full before counting again
        self._searched = 0  # states the last select_actions left to a search (all: in full)
        self.n_point_sets_ = int(sum(p.size for p in point_offsets))
        self.point_offsets_ = np.concatenate(point_offsets)
        if self.fallback == "max_score":  # ccnn.py#L163: fallback_value = scores.max()
            self.fallback_ = float(scores.max())
        else:
            top = float(self.point_offsets_.max())
            self.fallback_ = rule_value(self.fallback, top, scores, self.alpha, self.quantile)[0]
        self.fallback_base_ = self.fallback_  # the "max" rule's value under "auto"
        if self.fallback_auto_ is not None:  # restored: the selected value
            self.fallback_ = float(self.fallback_auto_["chosen"])

    def action_coords(self) -> np.ndarray:
        """(n_actions,) each action's standardised coordinate under ``action_as_feature``."""
        return self._features(np.zeros((self.n_actions, 0)), np.arange(self.n_actions))[:, -1]

    def calibrated_offsets(self) -> np.ndarray:
        """(M,) per-point offsets of the points in an index (the fallback candidates' base)."""
        self._check_fitted()
        return self.point_offsets_

    def set_fallback(self, value: float, auto: dict[str, Any] | None = None) -> None:
        """Make ``value`` the fallback offset (``auto``: the record of the ``fallback="auto"``
        selection that chose it, kept in the summary and the files)."""
        self._check_fitted()
        self.fallback_, self.fallback_auto_ = float(value), auto

    # ------------------------------------------------------------------ inference
    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim) -> ((B, n_actions) offsets, (B, n_actions) bool fallback mask)."""
        self._check_fitted()
        x = check_obs(obs, self.obs_dim)
        if abstains(self.fallback_auto_):
            return abstained_offsets(x.shape[0], self.n_actions)
        z = (self._states(x) - self.mean_) / self.std_
        b = z.shape[0]
        out = np.full((b, self.n_actions), self.fallback_)
        mask = np.ones((b, self.n_actions), dtype=bool)
        if b == 0:
            return out, mask
        if self._trees is not None:  # the compiled search: cKDTree's answer
            for a in range(self.n_actions):
                g = 0 if self.action_as_feature else a
                tree = self._trees[g]
                if tree is not None:
                    out[:, a], mask[:, a] = tree.offsets(
                        self._features(z, a),
                        self.k,
                        self._rank,
                        self.cutoffs_[g],
                        self.fallback_,
                        kernel=self._tree_kernel,
                    )
            return out, mask
        for a in range(self.n_actions):
            g = 0 if self.action_as_feature else a
            index = self._indexes[g]
            if index is None:
                continue
            # a search bounded by the cut-off: beyond it means the fallback anyway
            dist, idx = index.query_within(self._features(z, a), self.k, self.cutoffs_[g])
            far = dist.max(axis=1) > self.cutoffs_[g]  # inf (beyond the cut-off) is far too
            if (~far).any():
                scores = self._group_scores[g][idx[~far]]
                out[~far, a] = _neighbour_quantile(scores, self._rank)
            mask[:, a] = far
        return out, mask

    def select_actions(self, q: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n_actions) Q-values, (B, obs_dim) states -> ((B,) int64 argmax_a [Q(s, a) -
        delta(s, a)] in float64, first index on ties; (B, n_actions) fallback mask): the
        actions and mask of :meth:`offsets_with_fallback`, bit for bit, searching only where
        the offsets can change the action (docs/semantics.md#cc-nn).

        With the compiled tree every look-up's fallback flag is counted first
        (:meth:`~ccalib.calibration.kdtree.StateTree.within`, which stops at k points within
        the cut-off); a flagged look-up's offset is the fallback, another's lies between the
        bounds of its index's scores (:func:`_offset_bounds`), so Q - delta of each action
        lies in an interval (float rounding is monotone). A state whose best lower end is
        above every other action's upper end is decided (:func:`_decide`); at the others
        only the calibrated look-ups of the actions whose interval reaches the best lower
        end are searched, the rest cannot be the first maximum (:func:`_finish`). When a batch
        still searched more than :data:`PRUNE_MAX_SEARCHED` of its look-ups within the cut-off
        (or had none), the next :data:`PRUNE_PAUSE` batches are searched in full, as
        :meth:`offsets_with_fallback` searches (the counts would cost more than they save),
        and so is a batch of fewer than :data:`PRUNE_MIN_BATCH` states: the same answers
        either way."""
        self._check_fitted()
        x = check_obs(obs, self.obs_dim)
        qv = np.ascontiguousarray(q, dtype=np.float64)
        if qv.shape != (x.shape[0], self.n_actions):
            raise ValueError(f"q must have shape ({x.shape[0]}, {self.n_actions}), got {qv.shape}")
        if abstains(self.fallback_auto_) or self._trees is None or x.shape[0] < PRUNE_MIN_BATCH:
            self._searched = x.shape[0]
            return super().select_actions(qv, x)
        if self._prune_pause > 0:
            self._prune_pause -= 1
            self._searched = x.shape[0]
            return super().select_actions(qv, x)
        z = (self._states(x) - self.mean_) / self.std_
        b, n_actions = qv.shape
        if self.action_as_feature:
            feats = [np.ascontiguousarray(self._features(z, a)) for a in range(n_actions)]
        else:
            feats = [np.ascontiguousarray(z)] * n_actions
        groups = [0 if self.action_as_feature else a for a in range(n_actions)]
        far = np.empty((n_actions, b), dtype=bool)  # one contiguous row per action
        for a, g in enumerate(groups):
            tree = self._trees[g]
            if tree is None:
                far[a] = True
            else:
                tree.within(feats[a], self.k, self.cutoffs_[g], out=far[a])
        lo, hi = self._bounds
        actions = np.empty(b, dtype=np.int64)
        search = np.zeros((n_actions, b), dtype=bool)
        counts = np.zeros(3, dtype=np.int64)  # undecided states, look-ups to search, calibrated
        _decide(qv, far, lo[groups], hi[groups], float(self.fallback_), actions, search, counts)
        self._searched = int(counts[0])
        if not counts[2] or counts[1] > PRUNE_MAX_SEARCHED * counts[2]:
            self._prune_pause = PRUNE_PAUSE
        mask = far.T
        if not counts[0]:
            return actions, mask
        off = np.full((n_actions, b), float(self.fallback_))
        for a, g in enumerate(groups):
            todo = np.flatnonzero(search[a])
            tree = self._trees[g]
            if todo.size and tree is not None:
                off[a, todo] = tree.offsets(
                    feats[a][todo],
                    self.k,
                    self._rank,
                    self.cutoffs_[g],
                    self.fallback_,
                    kernel=self._tree_kernel,
                )[0]
        _finish(qv, off, far, search, actions)
        return actions, mask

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
            **self._option_summary(),
        }

    def _option_summary(self) -> dict[str, Any]:
        """The thesis-code score options, only when they differ from the defaults (so a
        default calibrator's summary is unchanged)."""
        out: dict[str, Any] = {}
        if self.winsorise > 0:
            out["winsorise"] = self.winsorise
        if self.fallback != "max":
            out["fallback_rule"] = self.fallback
        if self.fallback == "auto":
            out["fallback_auto"] = self.fallback_auto_
        if self.fallback_unmet != "best":
            out["fallback_unmet"] = self.fallback_unmet
        if self.features != "state":
            out["features"] = self.features
            out["feature_dim"] = int(self.mean_.size)
        return out

    def _save_meta(self) -> dict[str, Any]:
        return {
            "action_mean": self.action_mean_,
            "action_std": self.action_std_,
            **auto_meta(self.fallback, self.fallback_auto_),
        }

    def _save_arrays(self) -> dict[str, np.ndarray]:
        """The calibration points and scores; the indexes are rebuilt on load
        (deterministically)."""
        return {
            "mean": self.mean_,
            "std": self.std_,
            "points": self.points_,
            "point_actions": self.point_actions_,
            "point_scores": self.point_scores_,
            **(layers_to_arrays(self.embedding_) if self.embedding_ is not None else {}),
        }

    def _restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.action_mean_, self.action_std_ = float(meta["action_mean"]), float(meta["action_std"])
        self.fallback_auto_ = meta.get("fallback_auto")
        self.mean_, self.std_ = arrays["mean"], arrays["std"]
        self.points_ = arrays["points"]
        self.point_actions_ = arrays["point_actions"].astype(np.int64)
        self.point_scores_ = arrays["point_scores"].astype(np.float64)
        n = self.point_scores_.shape[0]
        if self.features == "embedding":
            self.embedding_ = check_layers(layers_from_arrays(arrays), self.obs_dim)
        dim = self.obs_dim if self.embedding_ is None else feature_width(self.embedding_)
        if self.points_.shape != (n, dim) or self.point_actions_.shape != (n,):
            raise ValueError("inconsistent point arrays")
        self._build()
