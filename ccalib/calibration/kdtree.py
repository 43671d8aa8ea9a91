"""A compiled kd-tree for CC-NN's look-ups over states (thesis §4.7.2; docs/semantics.md#cc-nn).

:meth:`StateTree.offsets` answers a batch of look-ups (query states, the points of one action,
or all points with the action as a feature) in one compiled pass each: a search bounded by the
cut-off with a max-heap of the k nearest, then the ``rank``-th of their scores (the calibrated
offset), or the fallback where fewer than k lie within the cut-off; no (B, k) arrays in between.

It gives cKDTree's answer (``index: ckdtree``, the default for states), bit for bit: a squared
distance is summed in cKDTree's order (:func:`~ccalib.calibration.knn.ckdtree_sqdist`), a point
is within reach when it is below cKDTree's bound for the cut-off
(:func:`~ccalib.calibration.knn.inclusive_bound`), and a look-up falls back unless its k-th
distance does not exceed the cut-off, the test ``query_within`` + ``dist.max(axis=1) > cutoff``
makes. Ties at the k-th distance aside (a measure-zero event for continuous states), the k
neighbours, and so the offset, are cKDTree's. A box is skipped only when its nearest point is
farther than the current k-th distance by a relative margin of 1e-9, far above the rounding
of a sum of squares (tests/calibration/test_kdtree.py checks against cKDTree and brute force). Single-threaded (numba, no parallel loops), compiled once per machine
and cached beside this file.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ccalib.calibration.knn import inclusive_bound

LEAF_SIZE = 64
"""Points per leaf. Sliding-midpoint splits with leaves of 64 measured fastest (8 to 128 tried,
and median splits: 1.2-1.7x slower on LunarLander states, random-policy and trained agents')."""
_MARGIN = 1e-9
"""Relative margin on squared distances within which a box is still opened."""


class StateTree:
    """kd-tree over (n, d) float64 points with per-point scores, for :meth:`offsets` on
    batches of queries.

    Sliding-midpoint splits of the widest side of each box (the middle of the side, moved to
    leave a point on each side), down to ``leaf_size`` points; each node keeps the bounding box
    of its points. Built with numpy, deterministic.
    """

    def __init__(self, points: np.ndarray, scores: np.ndarray, leaf_size: int = LEAF_SIZE) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or np.shape(scores) != (pts.shape[0],):
            raise ValueError(
                f"points must be (n, d) and scores (n,), got {pts.shape} and {np.shape(scores)}"
            )
        n, d = pts.shape
        order = np.arange(n)
        starts, stops, children = [0], [n], [[-1, -1]]
        lows = [pts.min(axis=0) if n else np.zeros(d)]
        highs = [pts.max(axis=0) if n else np.zeros(d)]
        todo = [0]
        depth = [0]  # of each node
        while todo:
            node = todo.pop()
            lo, hi = starts[node], stops[node]
            width = highs[node] - lows[node]
            dim = int(np.argmax(width)) if d else 0
            if hi - lo <= leaf_size or d == 0 or width[dim] <= 0.0:
                continue  # a leaf (all its points equal when the box is flat)
            part = order[lo:hi]
            order[lo:hi] = part[np.argsort(pts[part, dim], kind="stable")]
            # sliding midpoint: split at the middle of the widest side, at least one point a side
            middle = 0.5 * (lows[node][dim] + highs[node][dim])
            mid = lo + int(np.searchsorted(pts[order[lo:hi], dim], middle, side="right"))
            mid = min(max(mid, lo + 1), hi - 1)
            for a, b in ((lo, mid), (mid, hi)):
                box = pts[order[a:b]]
                starts.append(a)
                stops.append(b)
                lows.append(box.min(axis=0))
                highs.append(box.max(axis=0))
                children.append([-1, -1])
                todo.append(len(starts) - 1)
                depth.append(depth[node] + 1)
            children[node] = [len(starts) - 2, len(starts) - 1]
        self.n = n
        self.points = np.ascontiguousarray(pts[order])
        self.scores = np.ascontiguousarray(np.asarray(scores, dtype=np.float64)[order])
        self.starts = np.asarray(starts, dtype=np.int64)
        self.stops = np.asarray(stops, dtype=np.int64)
        self.children = np.asarray(children, dtype=np.int64).reshape(-1, 2)
        self.lows = np.ascontiguousarray(np.asarray(lows, dtype=np.float64).reshape(-1, d))
        self.highs = np.ascontiguousarray(np.asarray(highs, dtype=np.float64).reshape(-1, d))
        # a depth-first walk holds at most one pending sibling per level, plus the pair pushed
        self.stack_size = max(depth) + 4

    def offsets(
        self, queries: np.ndarray, k: int, rank: int, radius: float, fallback: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, d) queries -> ((B,) offsets, (B,) bool fallback): the ``rank``-th (0-based)
        smallest score of each query's k nearest points within ``radius``, or ``fallback``
        where fewer than k lie within it."""
        q = np.ascontiguousarray(queries, dtype=np.float64)
        out = np.full(q.shape[0], float(fallback))
        far = np.ones(q.shape[0], dtype=np.bool_)
        if self.n >= k and q.shape[0]:
            bound = inclusive_bound(radius)
            _neighbour_offsets(
                self.points,
                self.scores,
                self.starts,
                self.stops,
                self.children,
                self.lows,
                self.highs,
                q,
                int(k),
                int(rank),
                float(radius),
                bound * bound,
                self.stack_size,
                out,
                far,
                _MARGIN,
            )
        return out, far


@numba.njit(cache=True, nogil=True, inline="always")
def _sqdist(q: np.ndarray, points: np.ndarray, i: int) -> float:  # pragma: no cover - compiled
    """Squared distance from ``q`` to ``points[i]`` summed as cKDTree sums it: four
    accumulators over whole blocks of four dimensions, then the rest one by one."""
    d = q.shape[0]
    blocks = d - d % 4
    s = 0.0
    if blocks:
        t0 = q[0] - points[i, 0]
        t1 = q[1] - points[i, 1]
        t2 = q[2] - points[i, 2]
        t3 = q[3] - points[i, 3]
        a0, a1, a2, a3 = t0 * t0, t1 * t1, t2 * t2, t3 * t3
        for j in range(4, blocks, 4):
            t0 = q[j] - points[i, j]
            t1 = q[j + 1] - points[i, j + 1]
            t2 = q[j + 2] - points[i, j + 2]
            t3 = q[j + 3] - points[i, j + 3]
            a0 = a0 + t0 * t0
            a1 = a1 + t1 * t1
            a2 = a2 + t2 * t2
            a3 = a3 + t3 * t3
        s = ((a0 + a1) + a2) + a3
    for j in range(blocks, d):
        t = q[j] - points[i, j]
        s = s + t * t
    return s


@numba.njit(cache=True, nogil=True, inline="always")
def _box_sq(
    q: np.ndarray, lows: np.ndarray, highs: np.ndarray, node: int
) -> float:  # pragma: no cover
    """Squared distance from ``q`` to the nearest point of ``node``'s box."""
    s = 0.0
    for j in range(q.shape[0]):
        below = lows[node, j] - q[j]
        above = q[j] - highs[node, j]
        if below > 0.0:
            s += below * below
        elif above > 0.0:
            s += above * above
    return s


@numba.njit(cache=True, nogil=True)
def _neighbour_offsets(
    points: np.ndarray,
    scores: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    children: np.ndarray,
    lows: np.ndarray,
    highs: np.ndarray,
    queries: np.ndarray,
    k: int,
    rank: int,
    radius: float,
    bound_sq: float,
    stack_size: int,
    out: np.ndarray,
    far: np.ndarray,
    margin: float,
) -> None:  # pragma: no cover - compiled
    stack = np.empty(stack_size, dtype=np.int64)
    stack_sq = np.empty(stack_size)
    heap = np.empty(k)  # max-heap of the k smallest squared distances so far
    heap_i = np.empty(k, dtype=np.int64)
    chosen = np.empty(k)
    d = queries.shape[1]
    q = np.empty(d)
    for qi in range(queries.shape[0]):
        for j in range(d):
            q[j] = queries[qi, j]
        count = 0
        worst = bound_sq  # a point is taken while its square is below this
        stack[0] = 0
        stack_sq[0] = 0.0
        top = 1
        while top > 0:
            top -= 1
            if stack_sq[top] > worst * (1.0 + margin):
                continue
            node = stack[top]
            left = children[node, 0]
            if left >= 0:  # the nearer child is walked first
                right = children[node, 1]
                near_l = _box_sq(q, lows, highs, left)
                near_r = _box_sq(q, lows, highs, right)
                if near_l <= near_r:
                    stack[top], stack_sq[top] = right, near_r
                    stack[top + 1], stack_sq[top + 1] = left, near_l
                else:
                    stack[top], stack_sq[top] = left, near_l
                    stack[top + 1], stack_sq[top + 1] = right, near_r
                top += 2
                continue
            for i in range(starts[node], stops[node]):
                s = _sqdist(q, points, i)
                if s >= worst:
                    continue
                if count < k:  # sift up
                    j = count
                    count += 1
                    while j > 0:
                        parent = (j - 1) >> 1
                        if heap[parent] >= s:
                            break
                        heap[j] = heap[parent]
                        heap_i[j] = heap_i[parent]
                        j = parent
                else:  # replace the largest, sift down
                    j = 0
                    while True:
                        c = 2 * j + 1
                        if c >= k:
                            break
                        if c + 1 < k and heap[c + 1] > heap[c]:
                            c += 1
                        if heap[c] <= s:
                            break
                        heap[j] = heap[c]
                        heap_i[j] = heap_i[c]
                        j = c
                heap[j] = s
                heap_i[j] = i
                if count == k:
                    worst = heap[0]
        if count == k and math.sqrt(heap[0]) <= radius:
            for j in range(k):
                chosen[j] = scores[heap_i[j]]
            out[qi] = np.partition(chosen, rank)[rank]
            far[qi] = False
