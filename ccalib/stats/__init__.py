"""Improvement ratios, interquartile means and seed-bootstrap confidence intervals.

The evaluation protocol of thesis §5.1: per seed ``i`` and shift value ``j`` the improvement
ratio ``x_ij = (mu_c - r_min) / (mu_u - r_min)``; per shift value the interquartile mean (IQM)
over seeds (Agarwal et al. 2021, as rliable: ``scipy.stats.trim_mean(x, 0.25)``); the headline
number is the mean over shift values of the per-shift IQMs, and its confidence interval
bootstraps that whole statistic, resampling seeds jointly across shift values (docs/semantics.md#headline-number-and-its-confidence-interval; the
reference code averaged per-shift CI bounds, which is not a CI).

Modules: :mod:`~ccalib.stats.ratios` (ratios, IQM, headline), :mod:`~ccalib.stats.bootstrap`
(seed resamples), :mod:`~ccalib.stats.intervals` (percentile / BCa CIs),
:mod:`~ccalib.stats.improvement_probability`, :mod:`~ccalib.stats.filters` (seed filter,
below-r_min flags) and :mod:`~ccalib.stats.tables` (pandas ratio and summary tables) and
:mod:`~ccalib.stats.unpaired` (the headline between two independent groups of agents),
:mod:`~ccalib.stats.familywise` (intervals and decisions adjusted for a family of comparisons:
max-statistic bootstrap, Bonferroni, Holm) and :mod:`~ccalib.stats.normalised` (the return
difference normalised by the env's return range, defined near r_min).

Conventions (documented choices for the cases the thesis leaves open):

- **Bootstrap resamples seeds** (axis 0) with replacement, with a seeded
  ``numpy.random.Generator``. Resamples are drawn in chunks whose size depends only on the
  data shape, so the same ``(data shape, reps, seed)`` always gives the same resamples; the
  per-shift and headline intervals of one data set therefore share their resamples.
- **One seed**: the bootstrap distribution is a point mass, so the interval is ``(x, x)``;
  a :class:`DegenerateIntervalWarning` says so (a one-seed CI carries no information).
- **NaN** raises ``ValueError`` naming its positions unless ``nan_policy="omit"``: then each
  IQM is taken over the finite entries of its slice (per shift value, and per resample), and
  resamples whose statistic is undefined (every drawn seed missing) are dropped with a warning.
  ``inf`` always raises.
- **mu_u == r_min** makes the ratio a division by zero: :func:`improvement_ratio` raises
  ``ValueError`` by default, or with ``on_zero="nan"`` returns NaN there (with a warning) so
  the entry can be omitted downstream.
- **Mean returns below r_min** make the ratio meaningless (a negative denominator flips its
  sense): :func:`improvement_ratio` warns, :func:`flag_below_r_min` marks such rows, and
  :func:`summarise` does not use them.
"""

from ccalib.stats._checks import NanPolicy
from ccalib.stats.bootstrap import _CHUNK_ELEMENTS as _CHUNK_ELEMENTS
from ccalib.stats.bootstrap import Statistic, bootstrap_distribution
from ccalib.stats.familywise import (
    bonferroni_intervals,
    bonferroni_level,
    bootstrap_p_values,
    family_replicates,
    holm,
    simultaneous_ci,
    simultaneous_intervals,
    simultaneous_percentile_intervals,
)
from ccalib.stats.filters import any_policy_filter, flag_below_r_min, seed_filter
from ccalib.stats.improvement_probability import (
    ProbabilityOfImprovement,
    probability_of_improvement,
)
from ccalib.stats.intervals import CIMethod, DegenerateIntervalWarning, bootstrap_ci
from ccalib.stats.normalised import (
    NormalisedHeadline,
    normalised_difference,
    normalised_headline,
)
from ccalib.stats.ratios import TRIM, headline, improvement_ratio, iqm
from ccalib.stats.tables import RATIO_COLUMNS, ratio_table, summarise
from ccalib.stats.unpaired import UnpairedHeadline, unpaired_headline

__all__ = [
    "RATIO_COLUMNS",
    "TRIM",
    "UnpairedHeadline",
    "CIMethod",
    "DegenerateIntervalWarning",
    "NanPolicy",
    "NormalisedHeadline",
    "ProbabilityOfImprovement",
    "Statistic",
    "bonferroni_intervals",
    "bonferroni_level",
    "bootstrap_ci",
    "bootstrap_distribution",
    "bootstrap_p_values",
    "family_replicates",
    "flag_below_r_min",
    "headline",
    "holm",
    "improvement_ratio",
    "iqm",
    "normalised_difference",
    "normalised_headline",
    "probability_of_improvement",
    "ratio_table",
    "seed_filter",
    "simultaneous_ci",
    "simultaneous_intervals",
    "simultaneous_percentile_intervals",
    "any_policy_filter",
    "summarise",
    "unpaired_headline",
]
