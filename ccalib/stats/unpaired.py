"""The headline ratio of two independent groups of agents, e.g. domain-randomised DQN against
plain DQN: their seeds are different agents, so no per-seed ratio pairs them (the paired
ratios of :mod:`~ccalib.stats.ratios` compare a policy with its own calibrated self)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccalib.stats._checks import as_float_array, check_finite
from ccalib.stats.bootstrap import as_generator, check_reps, replicates
from ccalib.stats.improvement_probability import wins
from ccalib.stats.ratios import iqm


@dataclass(frozen=True)
class UnpairedHeadline:
    """``headline`` = mean over shifts of the per-shift IQM ratio; ``ci_lo``/``ci_hi`` its
    percentile bootstrap interval; ``per_shift`` (n_shifts,) the per-shift ratios;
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

    Args:
        mu_a: (n_a, n_shifts) mean returns of group a's seeds.
        mu_b: (n_b, n_shifts) mean returns of group b's seeds, same shift order.
        r_min: minimum episode return; every IQM of b must exceed it.
    """
    a, b = _group(mu_a, "mu_a"), _group(mu_b, "mu_b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"mu_a and mu_b need the same shift values; got {a.shape} and {b.shape}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    reps, rng = check_reps(reps), as_generator(seed)

    def ratio(ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
        if np.any(ib <= r_min):
            raise ValueError(f"an IQM of mu_b is not above r_min = {r_min}; the ratio is undefined")
        return (ia - r_min) / (ib - r_min)

    def by_shift(x: np.ndarray) -> np.ndarray:
        return iqm(x, axis=-2)  # (..., n_seeds, n_shifts) -> (..., n_shifts)

    per_shift = ratio(iqm(a, axis=0), iqm(b, axis=0))
    boot = ratio(replicates(a, by_shift, reps, rng), replicates(b, by_shift, reps, rng))
    q = [(1 - level) / 2, (1 + level) / 2]
    lo, hi = np.quantile(boot.mean(axis=1), q)
    beats = wins(a[:, None, :], b[None, :, :])  # (n_a, n_b, S)
    p = float(beats.mean(axis=(0, 1)).mean())
    w_a = rng.multinomial(len(a), np.full(len(a), 1 / len(a)), size=reps)  # (reps, n_a)
    w_b = rng.multinomial(len(b), np.full(len(b), 1 / len(b)), size=reps)
    p_boot = np.einsum("ri,iks,rk->r", w_a, beats, w_b, optimize=True) / (
        len(a) * len(b) * a.shape[1]
    )
    p_lo, p_hi = np.quantile(p_boot, q)
    return UnpairedHeadline(
        float(per_shift.mean()), float(lo), float(hi), per_shift, p, float(p_lo), float(p_hi)
    )
