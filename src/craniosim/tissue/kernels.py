"""Compiled kernels of the tissue elements (numba, ``cache=True``; warmed by :mod:`craniosim.jit`)."""

from __future__ import annotations

import numba
import numpy as np

_QUADS = np.array([[0, 1, 4, 3], [1, 2, 5, 4], [2, 0, 3, 5]], dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def prism_volumes_kernel(x: np.ndarray, prisms: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The compiled kernel of :func:`prism_volumes`: the divergence theorem over the 14 triangles of a wedge.

    Parameters
    ----------
    x : numpy.ndarray
        (N, 3) node positions, mm.
    prisms : numpy.ndarray
        (P, 6) node indices of the wedges.

    Returns
    -------
    numpy.ndarray
        (P,) volumes, mm^3.
    """
    out = np.empty(prisms.shape[0])
    p = np.empty((7, 3))  # the six corners, then a side face's centroid
    for e in range(prisms.shape[0]):
        out[e] = _wedge_volume(x, prisms, e, p)
    return out


@numba.njit(cache=True, inline="always")
def _wedge_volume(x: np.ndarray, prisms: np.ndarray, e: int, p: np.ndarray) -> float:  # pragma: no cover - compiled
    """The signed volume of wedge ``e`` (``p``: a (7, 3) scratch)."""
    _corners(x, prisms, e, p)
    v = _tri(p, 0, 2, 1) + _tri(p, 3, 4, 5)
    for q in range(3):
        _quad_centroid(p, q)
        for k in range(4):
            v += _tri(p, _QUADS[q, k], _QUADS[q, (k + 1) % 4], 6)
    return v / 6.0


@numba.njit(cache=True, inline="always")
def _corners(x: np.ndarray, prisms: np.ndarray, e: int, p: np.ndarray) -> None:  # pragma: no cover - compiled
    """Rows 0-5 of ``p``: the six corners of wedge ``e``."""
    for k in range(6):
        for d in range(3):
            p[k, d] = x[prisms[e, k], d]


@numba.njit(cache=True, inline="always")
def _quad_centroid(p: np.ndarray, q: int) -> None:  # pragma: no cover - compiled
    """Row 6 of ``p``: the centroid of the wedge's side face ``q`` (the mean of its corners)."""
    for d in range(3):
        p[6, d] = 0.25 * (p[_QUADS[q, 0], d] + p[_QUADS[q, 1], d] + p[_QUADS[q, 2], d] + p[_QUADS[q, 3], d])


@numba.njit(cache=True, inline="always")
def _wedge_gradient(x: np.ndarray, prisms: np.ndarray, e: int, p: np.ndarray, g: np.ndarray) -> float:  # pragma: no cover - compiled
    """The signed volume of wedge ``e`` and, in ``g[:6]``, its gradient with respect to
    each corner (``p``, ``g``: (7, 3) scratch; the divergence theorem's 14 triangles)."""
    _corners(x, prisms, e, p)
    g[:, :] = 0.0
    v = _tri_grad(p, g, 0, 2, 1) + _tri_grad(p, g, 3, 4, 5)
    for q in range(3):
        _quad_centroid(p, q)
        for d in range(3):
            g[6, d] = 0.0
        for k in range(4):
            v += _tri_grad(p, g, _QUADS[q, k], _QUADS[q, (k + 1) % 4], 6)
        for k in range(4):  # the centroid is the mean of the quad's corners
            for d in range(3):
                g[_QUADS[q, k], d] += 0.25 * g[6, d]
    for k in range(6):
        for d in range(3):
            g[k, d] /= 6.0
    return v / 6.0


@numba.njit(cache=True, inline="always")
def _tri_grad(p: np.ndarray, g: np.ndarray, a: int, b: int, c: int) -> float:  # pragma: no cover - compiled
    """a . (b x c) of three rows of p, its gradient added to rows a, b, c of g."""
    g[a, 0] += p[b, 1] * p[c, 2] - p[b, 2] * p[c, 1]
    g[a, 1] += p[b, 2] * p[c, 0] - p[b, 0] * p[c, 2]
    g[a, 2] += p[b, 0] * p[c, 1] - p[b, 1] * p[c, 0]
    g[b, 0] += p[c, 1] * p[a, 2] - p[c, 2] * p[a, 1]
    g[b, 1] += p[c, 2] * p[a, 0] - p[c, 0] * p[a, 2]
    g[b, 2] += p[c, 0] * p[a, 1] - p[c, 1] * p[a, 0]
    g[c, 0] += p[a, 1] * p[b, 2] - p[a, 2] * p[b, 1]
    g[c, 1] += p[a, 2] * p[b, 0] - p[a, 0] * p[b, 2]
    g[c, 2] += p[a, 0] * p[b, 1] - p[a, 1] * p[b, 0]
    return _tri(p, a, b, c)


@numba.njit(cache=True, nogil=True)
def volume_limit_kernel(pos: np.ndarray, prisms: np.ndarray, vmin: np.ndarray, free: np.ndarray,
                        cptr: np.ndarray, cidx: np.ndarray, indptr: np.ndarray, nbr: np.ndarray,
                        spring: np.ndarray, lo: np.ndarray, hi: np.ndarray, slack: np.ndarray,
                        sweeps: int) -> int:  # pragma: no cover - compiled
    """The compiled kernel of :func:`craniosim.engine.volume_limit` (MSC rule 8), in place on ``pos``.

    Each sweep (Jacobi) corrects every wedge under its least volume ``vmin`` by the least
    move of its free corners that restores it to first order (along the volume's
    gradient: ``lambda = (vmin - V) / sum |grad|^2``), and every spring of a node this
    rule has moved that lies beyond its length limits back to the nearest limit (half to
    each end when both are free, a free end joining the moved nodes; the whole to the
    moved node when the other is fixed); each node
    moves by the mean of its corrections. The sweeps end when nothing is corrected; if
    that has not happened after ``sweeps``, the length limits alone are swept (they win)
    until nothing is corrected or ``sweeps`` more have run.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) positions, mm; updated in place.
    prisms : numpy.ndarray
        (P, 6) wedges.
    vmin : numpy.ndarray
        (P,) least volume of each wedge, mm^3 (-inf: none).
    free : numpy.ndarray
        (N,) bool: nodes that may move.
    cptr, cidx : numpy.ndarray
        CSR: the wedges of node ``i`` are ``cidx[cptr[i]:cptr[i + 1]]``.
    indptr, nbr, spring : numpy.ndarray
        CSR adjacency: node ``i``'s neighbours ``nbr[indptr[i]:indptr[i + 1]]`` and their springs.
    lo, hi : numpy.ndarray
        (M,) length limits of each spring, mm (a correction ends on them).
    slack : numpy.ndarray
        (M,) how far beyond a limit a length still counts as within it, mm.
    sweeps : int
        The most sweeps.

    Returns
    -------
    int
        Sweeps that corrected something.
    """
    n = pos.shape[0]
    npr = prisms.shape[0]
    p = np.empty((7, 3))
    g = np.empty((7, 3))
    watch = np.zeros(npr, dtype=np.bool_)  # wedges that may be under their volume
    nwatch = 0
    for e in range(npr):
        if _wedge_volume(pos, prisms, e, p) < vmin[e]:
            watch[e] = True
            nwatch += 1
    if nwatch == 0:
        return 0
    moved = np.zeros(n, dtype=np.bool_)  # nodes this rule has moved
    corr = np.zeros((n, 3))
    cnt = np.zeros(n, dtype=np.int64)
    run = 0
    for sweep in range(2 * sweeps):
        # if the volumes and the lengths do not agree within ``sweeps``, the length limits
        # (section 3.3, the hard ones) alone for as many more
        lengths_only = sweep >= sweeps
        any_corr = False
        for e in range(npr):
            if lengths_only or not watch[e]:
                continue
            v = _wedge_gradient(pos, prisms, e, p, g)
            if v >= vmin[e]:
                continue
            den = 0.0
            for k in range(6):
                if free[prisms[e, k]]:
                    den += g[k, 0] ** 2 + g[k, 1] ** 2 + g[k, 2] ** 2
            if den <= 0.0:
                continue
            lam = (vmin[e] - v) / den
            for k in range(6):
                i = prisms[e, k]
                if free[i]:
                    for d in range(3):
                        corr[i, d] += lam * g[k, d]
                    cnt[i] += 1
                    any_corr = True
                    if not moved[i]:
                        moved[i] = True
                        for h in range(cptr[i], cptr[i + 1]):
                            watch[cidx[h]] = True
        for i in range(n):  # the length limits of the springs of moved nodes
            if not moved[i]:
                continue
            for h in range(indptr[i], indptr[i + 1]):
                j = nbr[h]
                if moved[j] and j < i:
                    continue  # corrected from j's side
                s = spring[h]
                ex = pos[j, 0] - pos[i, 0]
                ey = pos[j, 1] - pos[i, 1]
                ez = pos[j, 2] - pos[i, 2]
                ln = np.sqrt(ex * ex + ey * ey + ez * ez)
                if lo[s] - slack[s] <= ln <= hi[s] + slack[s] or ln <= 0.0:
                    continue
                target = hi[s] if ln > hi[s] else lo[s]
                # both ends free: half each (a free end the rule had not moved joins it)
                f = (0.5 if free[j] else 1.0) * (ln - target) / ln
                corr[i, 0] += f * ex
                corr[i, 1] += f * ey
                corr[i, 2] += f * ez
                cnt[i] += 1
                if free[j]:
                    corr[j, 0] -= f * ex
                    corr[j, 1] -= f * ey
                    corr[j, 2] -= f * ez
                    cnt[j] += 1
                    if not moved[j]:
                        moved[j] = True
                        for k in range(cptr[j], cptr[j + 1]):
                            watch[cidx[k]] = True
                any_corr = True
        if not any_corr:
            break
        run += 1
        for i in range(n):
            if cnt[i] > 0:
                for d in range(3):
                    pos[i, d] += corr[i, d] / cnt[i]
                    corr[i, d] = 0.0
                cnt[i] = 0
    return run


@numba.njit(cache=True, inline="always")
def _tri(p: np.ndarray, a: int, b: int, c: int) -> float:  # pragma: no cover - compiled
    """a . (b x c) of three rows of p."""
    return (p[a, 0] * (p[b, 1] * p[c, 2] - p[b, 2] * p[c, 1]) + p[a, 1] * (p[b, 2] * p[c, 0] - p[b, 0] * p[c, 2])
            + p[a, 2] * (p[b, 0] * p[c, 1] - p[b, 1] * p[c, 0]))
