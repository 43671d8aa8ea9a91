"""k-nearest-neighbour indexes for CC-NN (thesis §2.3.1, §4.7.2).

Every index answers ``query(q, k) -> (dist, idx)``: (B, k) Euclidean distances (float64,
ascending not guaranteed) and (B, k) int64 row numbers into the indexed points, and
``query_within(q, k, radius)``: the same with every neighbour beyond ``radius`` reported at
distance inf (scipy's tree stops searching there; the others search fully). Exact:
"brute" (BLAS distances, chunked), "kdtree" (scikit-learn), "ckdtree" (scipy), "faiss"
(faiss-cpu ``IndexFlatL2``, float32). Approximate: "hnsw" (hnswlib, for large state spaces).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from ccalib.calibration.choices import INDEXES

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

# chosen by benchmarks/bench_calibration.py (see benchmarks/results/calibration.md)
DEFAULT_INDEX = "ckdtree"


class KNNIndex(Protocol):
    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]: ...

    def query_within(
        self, q: np.ndarray, k: int, radius: float
    ) -> tuple[np.ndarray, np.ndarray]: ...


class _FullSearch:
    """``query_within`` for indexes that cannot bound their search: search fully, then mark
    the neighbours beyond the radius (their row numbers are left as found)."""

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def query_within(self, q: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        dist, idx = self.query(q, k)
        return np.where(dist > radius, np.inf, dist), idx


class BruteIndex(_FullSearch):
    """Exact kNN by ||q||^2 - 2 q.p + ||p||^2 (one matmul per chunk) and ``argpartition``;
    the k selected distances are then recomputed directly (no cancellation error)."""

    def __init__(self, points: np.ndarray, chunk: int = 256) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.sq = (self.points**2).sum(axis=1)
        self.chunk = chunk

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        out_d = np.empty((q.shape[0], k))
        out_i = np.empty((q.shape[0], k), dtype=np.int64)
        for lo in range(0, q.shape[0], self.chunk):
            qc = q[lo : lo + self.chunk]
            d2 = self.sq - 2.0 * (qc @ self.points.T)  # ||q||^2 is constant per row
            if k < d2.shape[1]:
                idx = np.argpartition(d2, k - 1, axis=1)[:, :k]
            else:
                idx = np.broadcast_to(np.arange(d2.shape[1]), d2.shape).copy()
            diff = qc[:, None, :] - self.points[idx]
            out_d[lo : lo + self.chunk] = np.sqrt((diff**2).sum(axis=2))
            out_i[lo : lo + self.chunk] = idx
        return out_d, out_i


class SklearnKDTree(_FullSearch):
    """scikit-learn ``KDTree`` (the thesis code's choice)."""

    def __init__(self, points: np.ndarray) -> None:
        from sklearn.neighbors import KDTree

        self.tree = KDTree(np.asarray(points, dtype=np.float64), leaf_size=40)

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        dist, idx = self.tree.query(q, k=k)
        return dist, idx.astype(np.int64)


def ckdtree(points: np.ndarray) -> cKDTree:
    """scipy's ``cKDTree`` over (n, d) points, split at sliding midpoints (``balanced_tree=False``)
    into leaves of up to 32 points. The search is exact whatever the splits: it computes the
    same distances in the same order, so it returns the same neighbours in the same order (ties
    at the k-th distance aside) as the default tree (median splits, leaves of 16), at 0.98 - 1.32x
    its speed (benchmarks/results/knn.md; 1.6x on a LunarLander ledger evaluation's queries)."""
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(points, dtype=np.float64), leafsize=32, balanced_tree=False)


class ScipyCKDTree:
    """scipy ``cKDTree`` (:func:`ckdtree`), single-threaded (``workers=1``)."""

    def __init__(self, points: np.ndarray) -> None:
        self.tree = ckdtree(points)

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.query_within(q, k, np.inf)

    def query_within(self, q: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`query`, searching only within ``radius`` (inclusive): a neighbour
        beyond it comes back as distance inf (index n). The tree prunes the search there, so
        queries far from the data (most of them under a distribution shift) are cheap."""
        bound = inclusive_bound(radius)
        dist, idx = self.tree.query(q, k=k, workers=1, distance_upper_bound=bound)
        if k == 1:  # scipy drops the neighbour axis for k = 1
            dist, idx = dist[:, None], idx[:, None]
        return dist, idx.astype(np.int64)


def inclusive_bound(radius: float) -> float:
    """cKDTree's ``distance_upper_bound`` that keeps a neighbour at exactly ``radius``
    (scipy's bound is strict)."""
    return float(np.nextafter(radius, np.inf)) if np.isfinite(radius) else np.inf


def ckdtree_sqdist(diff: np.ndarray) -> np.ndarray:
    """(..., d) coordinate differences -> (...) squared Euclidean distances, summed in the order
    of scipy's ``sqeuclidean_distance_double`` (``scipy/spatial/ckdtree/src/distance.h``: four
    accumulators over whole blocks of four dimensions, then the remaining dimensions one by
    one), so they equal cKDTree's bit for bit (tests/calibration/test_kdtree.py)."""
    sq = diff * diff
    n = sq.shape[-1]
    blocks = n - n % 4
    if blocks:
        acc = [sq[..., j] for j in range(4)]
        for lo in range(4, blocks, 4):
            acc = [acc[j] + sq[..., lo + j] for j in range(4)]
        s = ((acc[0] + acc[1]) + acc[2]) + acc[3]
    else:
        s = np.zeros(sq.shape[:-1])
    for j in range(blocks, n):
        s = s + sq[..., j]
    return s


class FaissFlat(_FullSearch):
    """faiss ``IndexFlatL2`` (exact, float32 distances), one thread."""

    def __init__(self, points: np.ndarray) -> None:
        import faiss

        faiss.omp_set_num_threads(1)
        self.index = faiss.IndexFlatL2(points.shape[1])
        self.index.add(np.ascontiguousarray(points, dtype=np.float32))

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        d2, idx = self.index.search(np.ascontiguousarray(q, dtype=np.float32), k)
        return np.sqrt(np.maximum(d2, 0.0)).astype(np.float64), idx.astype(np.int64)


class HNSWIndex(_FullSearch):
    """hnswlib HNSW graph (approximate; deterministic: fixed seed, one thread)."""

    def __init__(self, points: np.ndarray, m: int = 16, ef: int = 200, seed: int = 0) -> None:
        import hnswlib

        n, d = points.shape
        self.index = hnswlib.Index(space="l2", dim=d)
        self.index.init_index(max_elements=n, ef_construction=ef, M=m, random_seed=seed)
        self.index.set_num_threads(1)
        self.index.add_items(np.ascontiguousarray(points, dtype=np.float32), np.arange(n))
        self.ef = ef

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        self.index.set_ef(max(self.ef, k))
        idx, d2 = self.index.knn_query(np.ascontiguousarray(q, dtype=np.float32), k=k)
        return np.sqrt(np.maximum(d2, 0.0)).astype(np.float64), idx.astype(np.int64)


def resolve_index(kind: str) -> str:
    """The index an ``index`` option names ("auto" is :data:`DEFAULT_INDEX`)."""
    return DEFAULT_INDEX if kind == "auto" else kind


def make_index(kind: str, points: np.ndarray) -> KNNIndex:
    """Build index ``kind`` ("auto" = :data:`DEFAULT_INDEX`) over (n, d) points."""
    kind = resolve_index(kind)
    builders = {
        "brute": BruteIndex,
        "kdtree": SklearnKDTree,
        "ckdtree": ScipyCKDTree,
        "faiss": FaissFlat,
        "hnsw": HNSWIndex,
    }
    if kind not in builders:
        raise ValueError(f"index must be one of {('auto', *INDEXES)}, got {kind!r}")
    try:
        return builders[kind](points)  # type: ignore[no-any-return]
    except ImportError as err:
        raise ValueError(f"index {kind!r} needs a missing optional package: {err}") from err


def query_excluding_self(
    index: KNNIndex, points: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """k nearest *other* indexed points of every indexed point: (n, k) dist, (n, k) idx.

    Queries k + 1 neighbours and drops the point itself (or, if an exact duplicate pushed it
    out of the list, the farthest of the k + 1).
    """
    dist, idx = index.query(points, k + 1)
    order = np.argsort(dist, axis=1, kind="stable")
    dist = np.take_along_axis(dist, order, axis=1)
    idx = np.take_along_axis(idx, order, axis=1)
    drop = idx == np.arange(points.shape[0])[:, None]
    drop[~drop.any(axis=1), -1] = True
    first = drop.argmax(axis=1)  # one dropped column per row
    keep = np.ones_like(drop)
    keep[np.arange(drop.shape[0]), first] = False
    n = points.shape[0]
    return dist[keep].reshape(n, k), idx[keep].reshape(n, k)
