"""Conformal calibration of Q-functions: CC-DISC, CC-NN and their parts (thesis ch. 4-5)."""

from ccalib.calibration.adaptive import AdaptiveCCDisc, OnlineState
from ccalib.calibration.base import AdaptiveCalibrator, BaseCalibrator, Calibrator, QFunction
from ccalib.calibration.ccdisc import CCDisc
from ccalib.calibration.ccnn import CCNN
from ccalib.calibration.checks import ParamError
from ccalib.calibration.collect import collect_transitions
from ccalib.calibration.conformal import conformal_quantile
from ccalib.calibration.coverage import CoverageReport, beta_reference, coverage
from ccalib.calibration.discretise import TileCoding, TreePartition, UniformGrid
from ccalib.calibration.registry import (
    METHOD_NAMES,
    calibrator_from_files,
    calibrator_to_files,
    make_calibrator,
)
from ccalib.calibration.scores import mc_targets, scores, td_targets
from ccalib.calibration.transitions import Transitions

__all__ = [
    "CCNN",
    "METHOD_NAMES",
    "AdaptiveCCDisc",
    "AdaptiveCalibrator",
    "BaseCalibrator",
    "CCDisc",
    "Calibrator",
    "CoverageReport",
    "OnlineState",
    "ParamError",
    "QFunction",
    "TileCoding",
    "Transitions",
    "TreePartition",
    "UniformGrid",
    "beta_reference",
    "calibrator_from_files",
    "calibrator_to_files",
    "collect_transitions",
    "conformal_quantile",
    "coverage",
    "make_calibrator",
    "mc_targets",
    "scores",
    "td_targets",
]
