"""Conformal calibration of Q-functions: CC-DISC, CC-NN and their parts (thesis ch. 4-5)."""

from ccalib.calibration.base import AdaptiveCalibrator, Calibrator, QFunction
from ccalib.calibration.ccdisc import AdaptiveCCDisc, CCDisc, OnlineState
from ccalib.calibration.ccnn import CCNN
from ccalib.calibration.collect import collect_transitions
from ccalib.calibration.conformal import conformal_quantile
from ccalib.calibration.coverage import CoverageReport, beta_reference, coverage
from ccalib.calibration.discretise import TileCoding, TreePartition, UniformGrid
from ccalib.calibration.scores import mc_targets, scores, td_targets
from ccalib.calibration.transitions import Transitions

__all__ = [
    "CCNN",
    "AdaptiveCCDisc",
    "AdaptiveCalibrator",
    "CCDisc",
    "Calibrator",
    "CoverageReport",
    "OnlineState",
    "QFunction",
    "TileCoding",
    "Transitions",
    "TreePartition",
    "UniformGrid",
    "beta_reference",
    "collect_transitions",
    "conformal_quantile",
    "coverage",
    "mc_targets",
    "scores",
    "td_targets",
]
