"""Exact nearest neighbours of points that move a little between queries (a warm start).

Iterative closest points (the mid-sagittal plane's fit in :mod:`craniosim.cephalometry`)
asks a fixed point set, again and again, for the nearest neighbour of every point of a
copy that moves only a little between the iterations. :class:`WarmNearest` answers the
first query with scipy's k-d tree and every later one on a uniform grid of the fixed
points, starting from the previous answer: the distance to last time's neighbour bounds
the search to the grid cells within that ball. The answer is exact -- the same distances
as :meth:`scipy.spatial.cKDTree.query` to the last bit (the same sums of squares, in the
same order, then the square root), and the same neighbour up to ties between points at
exactly the same distance -- at a fraction of the k-d tree's time. The kernel is
compiled by numba (``cache=True``; warmed by :mod:`craniosim.jit`).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["WarmNearest", "keep_pairs"]


@numba.njit(cache=True, nogil=True)
def _grid(points: np.ndarray, h: float):  # pragma: no cover - compiled
    """Cells of edge ``h`` (mm) over the points' box: origin, cells per axis, each cell's
    first entry in ``order`` (CSR, one more entry than cells) and the points by cell."""
    n = points.shape[0]
    lo = np.empty(3)
    dims = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = points[:, a].min()
        dims[a] = int((points[:, a].max() - lo[a]) / h) + 1
    cell = np.empty(n, np.int64)
    for i in range(n):
        c = 0
        for a in range(3):
            c = c * dims[a] + min(max(int((points[i, a] - lo[a]) / h), 0), dims[a] - 1)
        cell[i] = c
    order = np.argsort(cell, kind="mergesort")
    start = np.zeros(dims[0] * dims[1] * dims[2] + 1, np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(start.size - 1):
        start[c + 1] += start[c]
    return lo, dims, start, order


@numba.njit(cache=True, nogil=True)
def _nearest(points, lo, h, dims, start, order, queries, guess, dist, idx):  # pragma: no cover - compiled
    """For each query: the nearest point within the ball through its guess (exact)."""
    for qi in range(queries.shape[0]):
        q0, q1, q2 = queries[qi, 0], queries[qi, 1], queries[qi, 2]
        bj = guess[qi]
        d0, d1, d2 = q0 - points[bj, 0], q1 - points[bj, 1], q2 - points[bj, 2]
        best = d0 * d0 + d1 * d1 + d2 * d2
        r = np.sqrt(best) * (1.0 + 1e-9) + 1e-9  # a point on the ball's rim is inside
        c0a = max(int(np.floor((q0 - r - lo[0]) / h)), 0)
        c0b = min(int(np.floor((q0 + r - lo[0]) / h)), dims[0] - 1)
        c1a = max(int(np.floor((q1 - r - lo[1]) / h)), 0)
        c1b = min(int(np.floor((q1 + r - lo[1]) / h)), dims[1] - 1)
        c2a = max(int(np.floor((q2 - r - lo[2]) / h)), 0)
        c2b = min(int(np.floor((q2 + r - lo[2]) / h)), dims[2] - 1)
        if c2a <= c2b:
            for c0 in range(c0a, c0b + 1):
                for c1 in range(c1a, c1b + 1):
                    base = (c0 * dims[1] + c1) * dims[2]
                    for k in range(start[base + c2a], start[base + c2b + 1]):  # the cells c2a..c2b
                        p = order[k]
                        d0, d1, d2 = q0 - points[p, 0], q1 - points[p, 1], q2 - points[p, 2]
                        s = d0 * d0 + d1 * d1 + d2 * d2
                        if s < best:
                            best, bj = s, p
        dist[qi] = np.sqrt(best)
        idx[qi] = bj


class WarmNearest:
    """Exact nearest neighbours in a fixed point set, warm-started from the last query.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) the fixed points (mm); n >= 1.
    cell_mm : float
        Edge of the grid's cells (mm): the speed, never the answer, depends on it.

    Examples
    --------
    >>> from scipy.spatial import cKDTree
    >>> rng = np.random.default_rng(1)
    >>> pts, q = rng.uniform(0, 50, (500, 3)), rng.uniform(0, 50, (300, 3))
    >>> nn = WarmNearest(pts)
    >>> d0, j0 = nn.query(q)                 # the first query: the k-d tree
    >>> d1, j1 = nn.query(q + 0.7)           # later ones: the grid, from the last answer
    >>> d_ref, j_ref = cKDTree(pts).query(q + 0.7)
    >>> bool(np.array_equal(d1, d_ref) and np.array_equal(j1, j_ref))
    True
    """

    def __init__(self, points: np.ndarray, cell_mm: float = 8.0) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if self.points.shape[0] == 0:
            raise ValueError("WarmNearest needs at least one point")
        extent = float(np.ptp(self.points, axis=0).max())
        self.cell_mm = max(float(cell_mm), extent / 128.0)  # at most 129^3 cells
        self._grid = None
        self._last: np.ndarray | None = None

    def query(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and index of the nearest fixed point of each query point.

        Parameters
        ----------
        queries : numpy.ndarray
            (m, 3) points (mm); the same number of points at every call (each one
            continues from its own last answer).

        Returns
        -------
        dist : numpy.ndarray
            (m,) Euclidean distances (mm), bit-identical to :meth:`scipy.spatial.cKDTree.query`'s.
        index : numpy.ndarray
            (m,) int64 indices into ``points``.
        """
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        if self._last is None or self._last.shape[0] != q.shape[0]:
            from scipy.spatial import cKDTree

            dist, idx = cKDTree(self.points).query(q)
            idx = idx.astype(np.int64)
        else:
            if self._grid is None:
                self._grid = _grid(self.points, self.cell_mm)
            lo, dims, start, order = self._grid
            dist = np.empty(q.shape[0])
            idx = np.empty(q.shape[0], dtype=np.int64)
            _nearest(self.points, lo, self.cell_mm, dims, start, order, q, self._last, dist, idx)
        self._last = idx
        return dist, idx


@numba.njit(cache=True, nogil=True)
def _keep(moved, points, idx, dist, limit, src, dst, res, start):  # pragma: no cover - compiled
    """Copy the pairs with ``dist <= limit``, in order, to rows ``start, ...``; the next free row."""
    k = start
    for i in range(dist.shape[0]):
        if dist[i] <= limit:
            for a in range(3):
                src[k, a] = moved[i, a]
                dst[k, a] = points[idx[i], a]
            res[k] = dist[i]
            k += 1
    return k


def keep_pairs(moved: np.ndarray, points: np.ndarray, idx: np.ndarray, dist: np.ndarray, limit: float,
               src: np.ndarray, dst: np.ndarray, res: np.ndarray, start: int = 0) -> int:
    """Gather the close pairs of a nearest-point query into preallocated rows.

    Row ``start + n`` of ``src``, ``dst`` and ``res`` gets the n-th query ``i`` (in query
    order) with ``dist[i] <= limit``: ``moved[i]``, its partner ``points[idx[i]]`` and
    ``dist[i]`` -- the same values, in the same order, as
    ``moved[sel]``, ``points[idx[sel]]``, ``dist[sel]`` with ``sel = dist <= limit``.

    Parameters
    ----------
    moved : numpy.ndarray
        (m, 3) float64 query points.
    points : numpy.ndarray
        (n, 3) float64 fixed points.
    idx, dist : numpy.ndarray
        (m,) int64 partner indices and float64 distances (:meth:`WarmNearest.query`).
    limit : float
        Largest distance kept.
    src, dst : numpy.ndarray
        (r, 3) float64 C-contiguous outputs with room for the kept pairs.
    res : numpy.ndarray
        (r,) float64 output.
    start : int
        First row written.

    Returns
    -------
    int
        The row after the last one written.

    Examples
    --------
    >>> pts = np.arange(12.0).reshape(4, 3)
    >>> src, dst, res = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4)
    >>> keep_pairs(pts + 0.5, pts, np.array([0, 1, 2, 3]), np.array([1.0, 3.0, 0.5, 2.0]), 2.0, src, dst, res)
    3
    >>> res[:3].tolist(), dst[:3, 0].tolist()
    ([1.0, 0.5, 2.0], [0.0, 6.0, 9.0])
    """
    return int(_keep(moved, points, idx, dist, float(limit), src, dst, res, int(start)))


def warmup() -> None:
    """Compile (or load from numba's cache) the kernels on a tiny set.

    Examples
    --------
    >>> warmup()
    """
    nn = WarmNearest(np.eye(3))
    nn.query(np.eye(3))
    dist, idx = nn.query(np.eye(3) + 0.1)
    out = np.empty((3, 3))
    keep_pairs(np.eye(3), nn.points, idx, dist, 1.0, out, np.empty((3, 3)), np.empty(3))
