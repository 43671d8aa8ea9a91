"""The named choices of calibrator parameters, as ``Literal`` types and tuples.

The constructors annotate their parameters with these types, so the registry
(:mod:`ccalib.calibration.registry`) and every model derived from it (the service's spec) see
the allowed values; the tuples, derived with :func:`typing.get_args`, are what the checks in
:mod:`ccalib.calibration.checks` test against. Add a value here and everything follows.
"""

from __future__ import annotations

from typing import Literal, get_args

ScoreKind = Literal["signed", "unsigned"]
"""Nonconformity score: Q - y (one-sided) or |Q - y| (thesis §4.5.1, §5.3.2)."""
TargetKind = Literal["td", "mc"]
"""Score target: TD target or Monte-Carlo return (thesis §4.5.1, §5.3.3)."""
QuantileMode = Literal["exact", "reference"]
"""Conformal quantile convention (docs/semantics.md#conformal-quantile, :mod:`ccalib.calibration.conformal`)."""
DiscretiserKind = Literal["grid", "tile", "tree"]
"""CC-DISC state-space discretiser (thesis §2.3, §4.6.1, §5.3.1)."""
TileAggregate = Literal["max", "mean"]
"""How tile coding combines its per-tiling offsets."""
TreeCriterion = Literal["median", "variance"]
"""Split rule of the tree partition."""
ExactIndex = Literal["brute", "kdtree", "ckdtree", "faiss"]
"""Exact nearest-neighbour indexes of CC-NN (thesis §2.3.1, §4.7.2)."""
ApproxIndex = Literal["hnsw"]
"""Approximate nearest-neighbour indexes of CC-NN."""
IndexChoice = Literal["auto", ExactIndex, ApproxIndex]
"""What CC-NN's ``index`` accepts: "auto" (the measured default) or an index name."""
SparseActions = Literal["raise", "fallback"]
"""CC-NN's policy for an action with fewer than k + 1 calibration points."""
NNFallback = Literal["max", "max_score", "global", "auto"]
"""CC-NN's fallback rule (or a number): the largest per-point offset ("max"), the largest
(winsorised) score ("max_score", the thesis code's; docs/semantics.md#cc-nn), the conformal
quantile of all scores ("global") or chosen on nominal episodes ("auto";
docs/semantics.md#fallback-rules)."""
NNFeatures = Literal["state", "embedding"]
"""CC-NN's feature space: the (standardised) states, or the activations of the Q-network's
last hidden layer (thesis §6.2; docs/semantics.md#cc-nn)."""
DiscFallback = Literal["max", "global", "auto"]
"""CC-DISC's fallback rule (or a number): the largest calibrated offset ("max"), the
conformal quantile of all scores ("global") or chosen on nominal episodes ("auto";
docs/semantics.md#fallback-rules)."""
FallbackUnmet = Literal["best", "abstain"]
"""What ``fallback: auto`` does when no candidate keeps the held-out nominal return within
tolerance: keep the candidate with the best held-out return ("best"), or abstain (the
calibrator's offsets become 0, so its policy is the uncalibrated one;
docs/semantics.md#fallback-rules)."""
GridBounds = Literal["calibration", "episodes"]
"""Where CC-DISC's grid takes its lo/hi from: the calibration states, or the states of
separate greedy episodes (the thesis code's; docs/semantics.md#cc-disc-cells-and-fallback)."""

SCORE_KINDS: tuple[ScoreKind, ...] = get_args(ScoreKind)
TARGET_KINDS: tuple[TargetKind, ...] = get_args(TargetKind)
QUANTILE_MODES: tuple[QuantileMode, ...] = get_args(QuantileMode)
DISCRETISER_KINDS: tuple[DiscretiserKind, ...] = get_args(DiscretiserKind)
TILE_AGGREGATES: tuple[TileAggregate, ...] = get_args(TileAggregate)
TREE_CRITERIA: tuple[TreeCriterion, ...] = get_args(TreeCriterion)
EXACT_INDEXES: tuple[ExactIndex, ...] = get_args(ExactIndex)
APPROX_INDEXES: tuple[ApproxIndex, ...] = get_args(ApproxIndex)
INDEXES: tuple[str, ...] = (*EXACT_INDEXES, *APPROX_INDEXES)
INDEX_CHOICES: tuple[IndexChoice, ...] = get_args(IndexChoice)
SPARSE_ACTIONS: tuple[SparseActions, ...] = get_args(SparseActions)
NN_FALLBACKS: tuple[NNFallback, ...] = get_args(NNFallback)
NN_FEATURES: tuple[NNFeatures, ...] = get_args(NNFeatures)
DISC_FALLBACKS: tuple[DiscFallback, ...] = get_args(DiscFallback)
GRID_BOUNDS: tuple[GridBounds, ...] = get_args(GridBounds)
FALLBACK_UNMET: tuple[FallbackUnmet, ...] = get_args(FallbackUnmet)
