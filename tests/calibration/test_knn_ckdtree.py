"""The cKDTree build CC-NN uses (``knn.ckdtree``: sliding-midpoint splits, leaves of 32) answers
every query as scipy's default tree does and as a brute-force search does: the same distances,
bit for bit, and the same neighbours in the same order."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ccalib.calibration.knn import ckdtree, ckdtree_sqdist, inclusive_bound


def brute_force(points: np.ndarray, queries: np.ndarray, k: int, bound: float):
    """(B, k) distances (inf beyond ``bound``, as cKDTree) and rows (n there), nearest first."""
    sq = ckdtree_sqdist(queries[:, None, :] - points[None, :, :])  # cKDTree's summation order
    order = np.argsort(sq, axis=1, kind="stable")[:, :k]
    dist = np.sqrt(np.take_along_axis(sq, order, axis=1))
    within = dist < bound
    return np.where(within, dist, np.inf), np.where(within, order, points.shape[0])


@pytest.mark.parametrize("dim", [1, 2, 4, 6, 8, 9])
@pytest.mark.parametrize("k", [1, 25, 50])
@pytest.mark.parametrize("radius", [np.inf, 1.0])
def test_ckdtree_answers_as_the_default_tree_and_brute_force(dim, k, radius):
    rng = np.random.default_rng(10 * dim + k)
    # clustered points (as a trained agent's states) and queries partly off the data
    centres = rng.normal(scale=3.0, size=(5, dim))
    points = centres[rng.integers(5, size=3_000)] + rng.normal(size=(3_000, dim))
    queries = np.concatenate([points[:100] + 0.05, rng.normal(scale=4.0, size=(100, dim))])
    bound = inclusive_bound(radius)
    ours = ckdtree(points).query(queries, k=k, workers=1, distance_upper_bound=bound)
    default = cKDTree(points).query(queries, k=k, workers=1, distance_upper_bound=bound)
    for got, want in zip(ours, default, strict=True):
        np.testing.assert_array_equal(got, want)
    dist, rows = (a.reshape(200, k) for a in ours)
    want_dist, want_rows = brute_force(points, queries, k, bound)
    np.testing.assert_array_equal(dist, want_dist)
    np.testing.assert_array_equal(rows, want_rows)
    if np.isfinite(radius):
        assert np.isinf(dist).any() and np.isfinite(dist).any()  # the bound prunes some
