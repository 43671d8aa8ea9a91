"""The headline ratio of two independent groups of agents, e.g. domain-randomised DQN against
plain DQN: their seeds are different agents, so no per-seed ratio pairs them (the paired
ratios of :mod:`~ccalib.stats.ratios` compare a policy with its own calibrated self)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ccalib.stats._checks import NanPolicy, as_float_array, check_finite
from ccalib.stats.bootstrap import as_generator, check_reps, replicates
from ccalib.stats.improvement_probability import wins
from ccalib.stats.ratios import iqm


@dataclass(frozen=True)
class UnpairedHeadline:
    """``headline`` = mean over shifts of the per-shift IQM ratio; ``ci_lo``/``ci_hi`` its
    percentile bootstrap interval; ``per_shift`` (n_shifts,) the per-shift ratios (NaN at a
    shift value left out of the grid, see ``below_r_min``);
    ``p_improvement`` (with ``p_lo``/``p_hi``) the probability that a seed of a beats a seed
    of b, averaged over shifts."""

    headline: float
    ci_lo: float
    ci_hi: float
    per_shift: np.ndarray
    p_improvement: float
    p_lo: float
    p_hi: float


def _group(x: object, name: str) -> np.ndarray:
    arr = as_float_array(x, name)
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f"{name} must be (n_seeds, n_shifts) with n_seeds >= 1; got {arr.shape}")
    check_finite(arr, name, "raise")
    return arr


def unpaired_headline(
    mu_a: object,
    mu_b: object,
    r_min: float,
    *,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
    below_r_min: NanPolicy = "raise",
) -> UnpairedHeadline:
    """Headline of group ``a`` over group ``b``, seeds resampled independently per group.

    Per shift value j: ``R_j = (IQM_i a_ij - r_min) / (IQM_k b_kj - r_min)`` (the IQM over
    each group's seeds of its mean returns, thesis §5.1's ratio taken between the groups'
    IQMs); the headline is ``mean_j R_j``. Its CI: ``reps`` resamples of a's seeds (jointly
    across shifts), then ``reps`` of b's from the same generator, ratio per resample pair,
    percentile interval at ``level``.

    ``p_improvement``: rliable's unpaired probability of improvement (Agarwal et al. 2021),
    per shift ``P_j = (1/(n_a n_b)) sum_{i,k} 1[a_ij > b_kj] + 0.5 1[a_ij = b_kj]`` (Mann-Whitney
    U / (n_a n_b)), averaged over shifts; its CI from ``reps`` further multinomial resamples
    of each group's seeds (counts ``w``: ``P*_j = w_a' G_j w_b / (n_a n_b)``).

    ``below_r_min="omit"`` applies the paired reports' rule (docs/semantics.md: a mean return
    at or below r_min makes a ratio meaningless and is left out of every statistic): such a
    (seed, shift) entry of either group is a missing value, each IQM uses its group's other
    seeds at that shift (in every resample too), a shift value where either group has none
    left is not in the grid (``per_shift`` is NaN there), and resamples whose statistic is
    undefined (every drawn seed of a group missing at a shift) are dropped with a warning.
    P(improvement) compares the returns themselves and uses every entry, as the paired one.

    Args:
        mu_a: (n_a, n_shifts) mean returns of group a's seeds.
        mu_b: (n_b, n_shifts) mean returns of group b's seeds, same shift order.
        r_min: minimum episode return. With ``below_r_min="raise"`` (default) every IQM of b
            must exceed it; ``"omit"``: see above.
    """
    a, b = _group(mu_a, "mu_a"), _group(mu_b, "mu_b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"mu_a and mu_b need the same shift values; got {a.shape} and {b.shape}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    if below_r_min not in ("raise", "omit"):
        raise ValueError(f"below_r_min must be 'raise' or 'omit'; got {below_r_min!r}")
    reps, rng = check_reps(reps), as_generator(seed)
    a_used, b_used, used = _above_r_min(a, b, r_min, below_r_min)

    def ratio(ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
        if np.any(ib <= r_min):
            raise ValueError(f"an IQM of mu_b is not above r_min = {r_min}; the ratio is undefined")
        return (ia - r_min) / (ib - r_min)

    def by_shift(x: np.ndarray) -> np.ndarray:
        return iqm(x, axis=-2, nan_policy=below_r_min)  # (..., n_seeds, S) -> (..., S)

    per_shift = np.full(a.shape[1], np.nan)
    per_shift[used] = ratio(by_shift(a_used), by_shift(b_used))
    boot = ratio(
        replicates(a_used, by_shift, reps, rng), replicates(b_used, by_shift, reps, rng)
    ).mean(axis=1)  # NaN where ratio() met an all-missing (NaN) IQM
    defined = ~np.isnan(boot)
    if not defined.all():
        warnings.warn(
            f"{int((~defined).sum())} bootstrap resample(s) had an undefined statistic (all drawn "
            "seeds of a group at or below r_min at a shift value) and were dropped",
            RuntimeWarning,
            stacklevel=2,
        )
    q = [(1 - level) / 2, (1 + level) / 2]
    lo, hi = np.quantile(boot[defined], q)
    beats = wins(a[:, None, :], b[None, :, :])  # (n_a, n_b, S)
    p = float(beats.mean(axis=(0, 1)).mean())
    w_a = rng.multinomial(len(a), np.full(len(a), 1 / len(a)), size=reps)  # (reps, n_a)
    w_b = rng.multinomial(len(b), np.full(len(b), 1 / len(b)), size=reps)
    p_boot = np.einsum("ri,iks,rk->r", w_a, beats, w_b, optimize=True) / (
        len(a) * len(b) * a.shape[1]
    )
    p_lo, p_hi = np.quantile(p_boot, q)
    return UnpairedHeadline(
        float(np.mean(per_shift[used])), float(lo), float(hi), per_shift, p, float(p_lo),
        float(p_hi),
    )  # fmt: skip


def _above_r_min(
    a: np.ndarray, b: np.ndarray, r_min: float, below_r_min: NanPolicy
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a', b', used): with ``"omit"``, a and b with entries at or below r_min as NaN and only
    the shift columns where both keep a seed; ``used`` (n_shifts,) marks those columns."""
    if below_r_min == "raise":
        return a, b, np.ones(a.shape[1], dtype=bool)
    a_m, b_m = np.where(a > r_min, a, np.nan), np.where(b > r_min, b, np.nan)
    used = np.asarray(~(np.isnan(a_m).all(axis=0) | np.isnan(b_m).all(axis=0)))
    if not used.any():
        raise ValueError(f"no shift value has a mean return above r_min = {r_min} in both groups")
    return a_m[:, used], b_m[:, used], used
