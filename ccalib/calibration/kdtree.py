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

Two kernels walk the same tree in the same order and compute the same squared distances. The
default (:func:`_select_offsets`) keeps the k nearest in an unsorted array with its largest
tracked by a branch-free scan, filters each leaf's points against the current k-th distance
before touching that array, takes box distances without branches and the score's order
statistic by repeated min / max removal: 1.4-1.8x faster than the binary max-heap of
:func:`_heap_offsets` (benchmarks/results/calibration.md). Without a tie at the k-th distance
the k nearest are one set, so both kernels find the same neighbours and the same offset. A
tie (a point left out at exactly the k-th squared distance: duplicate states) is detected
exactly, and those look-ups are answered by the heap kernel, so every answer, ties included,
is the heap kernel's (``StateTree.offsets(..., kernel="heap")``, kept for the benchmarks and
tests).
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
        self.max_leaf = int((self.stops - self.starts).max()) if n else 0

    def offsets(
        self,
        queries: np.ndarray,
        k: int,
        rank: int,
        radius: float,
        fallback: float,
        kernel: str = "select",
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, d) queries -> ((B,) offsets, (B,) bool fallback): the ``rank``-th (0-based)
        smallest score of each query's k nearest points within ``radius``, or ``fallback``
        where fewer than k lie within it. ``kernel``: "select" (default) or "heap" (the
        binary-heap search it replaces; the same answers, bit for bit)."""
        if kernel not in ("select", "heap"):
            raise ValueError(f"kernel must be 'select' or 'heap', got {kernel!r}")
        q = np.ascontiguousarray(queries, dtype=np.float64)
        out = np.full(q.shape[0], float(fallback))
        far = np.ones(q.shape[0], dtype=np.bool_)
        if self.n < k or not q.shape[0]:
            return out, far
        bound = inclusive_bound(radius)
        args = (self.points, self.scores, self.starts, self.stops, self.children)
        if kernel == "select":
            tie = np.zeros(q.shape[0], dtype=np.bool_)
            _select_offsets(
                *args, self.lows, self.highs, q, int(k), int(rank), float(radius),
                bound * bound, self.stack_size, self.max_leaf, out, far, tie, _MARGIN,
            )  # fmt: skip
            if not tie.any():
                return out, far
            q = np.ascontiguousarray(q[tie])
            tie_out, tie_far = out[tie], far[tie]
            _heap_offsets(
                *args, self.lows, self.highs, q, int(k), int(rank), float(radius),
                bound * bound, self.stack_size, tie_out, tie_far, _MARGIN,
            )  # fmt: skip
            out[tie], far[tie] = tie_out, tie_far
            return out, far
        _heap_offsets(
            *args, self.lows, self.highs, q, int(k), int(rank), float(radius),
            bound * bound, self.stack_size, out, far, _MARGIN,
        )  # fmt: skip
        return out, far

    def within(
        self, queries: np.ndarray, k: int, radius: float, out: np.ndarray | None = None
    ) -> np.ndarray:
        """(B, d) queries -> (B,) bool: whether each look-up falls back, the ``far`` flags of
        :meth:`offsets` (fewer than k points within ``radius``), without finding the k nearest;
        written into ``out`` (a contiguous (B,) bool array) when given.

        A count: boxes wholly beyond cKDTree's bound are skipped, boxes wholly within the
        radius (their farthest corner inside it by a relative margin of 1e-9) add their size,
        the rest are opened down to single points tested as :meth:`offsets` tests its k-th,
        and a look-up stops at k points."""
        q = np.ascontiguousarray(queries, dtype=np.float64)
        far = np.ones(q.shape[0], dtype=np.bool_) if out is None else out
        far[:] = True
        if self.n < k or not q.shape[0]:
            return far
        bound = inclusive_bound(radius)
        _count_far(
            self.points, self.starts, self.stops, self.children, self.lows, self.highs, q,
            int(k), float(radius), bound * bound, self.stack_size, far, _MARGIN,
        )  # fmt: skip
        return far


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
def _heap_offsets(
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
    # the binary max-heap search (the answers _select_offsets reproduces)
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


@numba.njit(cache=True, nogil=True, inline="always")
def _box_sq_flat(
    q: np.ndarray, lows: np.ndarray, highs: np.ndarray, node: int
) -> float:  # pragma: no cover - compiled
    """:func:`_box_sq` without branches (the same value: the gap is 0 inside the box)."""
    s = 0.0
    for j in range(q.shape[0]):
        v = max(lows[node, j] - q[j], q[j] - highs[node, j], 0.0)
        s += v * v
    return s


@numba.njit(cache=True, nogil=True, inline="always")
def _argmax(v: np.ndarray, n: int) -> int:  # pragma: no cover - compiled
    """The first position of the largest of ``v[:n]`` (a max scan, then a search)."""
    m = v[0]
    for j in range(1, n):
        m = max(m, v[j])
    for j in range(n):
        if v[j] == m:
            return j
    return 0


@numba.njit(cache=True, nogil=True, inline="always")
def _order_stat(v: np.ndarray, n: int, r: int) -> float:  # pragma: no cover - compiled
    """The ``r``-th (0-based) smallest of ``v[:n]`` by removing the r smallest or the
    n - 1 - r largest one at a time, whichever is fewer (``v`` is overwritten)."""
    low = r + 1 <= n - r
    for _ in range(r if low else n - 1 - r):
        m = v[0]
        for j in range(1, n):
            m = min(m, v[j]) if low else max(m, v[j])
        for j in range(n):
            if v[j] == m:
                v[j] = np.inf if low else -np.inf
                break
    m = v[0]
    for j in range(1, n):
        m = min(m, v[j]) if low else max(m, v[j])
    return m


@numba.njit(cache=True, nogil=True)
def _select_offsets(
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
    max_leaf: int,
    out: np.ndarray,
    far: np.ndarray,
    tie: np.ndarray,
    margin: float,
) -> None:  # pragma: no cover - compiled
    """:func:`_heap_offsets`' walk with the k nearest kept in an unsorted (k,) array whose
    largest is found by a scan after each replacement. ``tie[qi]`` is set (and the look-up
    left unanswered) when a point is left out at exactly the final k-th squared distance:
    rejected at the current k-th, or evicted while another point keeps that value (the k-th
    never grows, so the last such value is the only candidate)."""
    stack = np.empty(stack_size, dtype=np.int64)
    stack_sq = np.empty(stack_size)
    near = np.empty(k)  # squared distances of the k nearest so far, unsorted
    near_i = np.empty(k, dtype=np.int64)
    chosen = np.empty(k)
    leaf_sq = np.empty(max(max_leaf, 1))
    keep = np.empty(max(max_leaf, 1), dtype=np.int64)
    d = queries.shape[1]
    q = np.empty(d)
    for qi in range(queries.shape[0]):
        for j in range(d):
            q[j] = queries[qi, j]
        count = 0
        worst = bound_sq  # a point is taken while its square is below this
        at = 0  # where the largest of near is
        left_out = -1.0  # the last squared distance a point was left out at the k-th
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
                near_l = _box_sq_flat(q, lows, highs, left)
                near_r = _box_sq_flat(q, lows, highs, right)
                if near_l <= near_r:
                    stack[top], stack_sq[top] = right, near_r
                    stack[top + 1], stack_sq[top + 1] = left, near_l
                else:
                    stack[top], stack_sq[top] = left, near_l
                    stack[top + 1], stack_sq[top + 1] = right, near_r
                top += 2
                continue
            lo = starts[node]
            m = stops[node] - lo
            for t in range(m):
                leaf_sq[t] = _sqdist(q, points, lo + t)
            c = 0  # the leaf's points within the current k-th, in order, without branches
            for t in range(m):
                keep[c] = t
                c += leaf_sq[t] <= worst
            for u in range(c):
                t = keep[u]
                s = leaf_sq[t]
                if s >= worst:
                    if s == worst:
                        left_out = s
                    continue
                if count < k:
                    near[count] = s
                    near_i[count] = lo + t
                    count += 1
                    if count == k:
                        at = _argmax(near, k)
                        worst = near[at]
                    continue
                near[at] = s
                near_i[at] = lo + t
                at = _argmax(near, k)
                if near[at] == worst:
                    left_out = worst
                worst = near[at]
        if count == k and math.sqrt(worst) <= radius:
            if left_out == worst:
                tie[qi] = True
                continue
            for j in range(k):
                chosen[j] = scores[near_i[j]]
            out[qi] = _order_stat(chosen, k, rank)
            far[qi] = False


@numba.njit(cache=True, nogil=True, inline="always")
def _box_far_sq(
    q: np.ndarray, lows: np.ndarray, highs: np.ndarray, node: int
) -> float:  # pragma: no cover - compiled
    """Squared distance from ``q`` to the farthest corner of ``node``'s box."""
    s = 0.0
    for j in range(q.shape[0]):
        v = max(abs(q[j] - lows[node, j]), abs(highs[node, j] - q[j]))
        s += v * v
    return s


@numba.njit(cache=True, nogil=True)
def _count_far(
    points: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    children: np.ndarray,
    lows: np.ndarray,
    highs: np.ndarray,
    queries: np.ndarray,
    k: int,
    radius: float,
    bound_sq: float,
    stack_size: int,
    far: np.ndarray,
    margin: float,
) -> None:  # pragma: no cover - compiled
    """``far[qi]`` cleared where at least k points lie within ``radius`` of query ``qi``: a
    point counts when its squared distance (summed as :func:`_sqdist` sums it) is below
    ``bound_sq`` and its root does not exceed ``radius``, the test of the search kernels'
    k-th (a set of k such points exists exactly when their k-th nearest passes it)."""
    stack = np.empty(stack_size, dtype=np.int64)
    stack_sq = np.empty(stack_size)
    d = queries.shape[1]
    q = np.empty(d)
    inside_sq = radius * radius * (1.0 - margin)  # a box's farthest corner within: all count
    skip_sq = bound_sq * (1.0 + margin)  # a box's nearest point beyond: none counts
    for qi in range(queries.shape[0]):
        for j in range(d):
            q[j] = queries[qi, j]
        count = 0
        stack[0] = 0
        stack_sq[0] = 0.0
        top = 1
        while top > 0 and count < k:
            top -= 1
            if stack_sq[top] > skip_sq:
                continue
            node = stack[top]
            whole = _box_far_sq(q, lows, highs, node) * (1.0 + margin)
            if whole <= inside_sq and whole < bound_sq:
                count += stops[node] - starts[node]
                continue
            left = children[node, 0]
            if left >= 0:  # the nearer child is opened first
                right = children[node, 1]
                near_l = _box_sq_flat(q, lows, highs, left)
                near_r = _box_sq_flat(q, lows, highs, right)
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
                count += s < bound_sq and math.sqrt(s) <= radius
        if count >= k:
            far[qi] = False
