"""Compiled kernels of :mod:`craniosim.cephalometry` (numba, ``cache=True``; warmed by :mod:`craniosim.jit`)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def section_points_kernel(u: np.ndarray, v: np.ndarray, w: float, point: np.ndarray, normal: np.ndarray,
                          anterior: np.ndarray, superior: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The compiled kernel of :func:`section_points`: row ``r * u.size + c`` of ``out`` gets
    ``((w normal + point) + u[c] anterior) + v[r] superior``, each product and sum rounded
    on its own, in that order (as :meth:`craniosim.cephalometry.HeadFrame.to_lps` sums).

    Parameters
    ----------
    u, v : numpy.ndarray
        Columns (anterior) and rows (superior) of the section, mm.
    w : float
        The section's distance from the plane, mm.
    point, normal, anterior, superior : numpy.ndarray
        (3,) the head frame.
    out : numpy.ndarray
        (v.size * u.size, 3) float64, written.
    """
    nu = u.size
    for r in range(v.size):
        for c in range(nu):
            row = r * nu + c
            for a in range(3):
                x = w * normal[a]
                x = x + point[a]
                x = x + u[c] * anterior[a]
                out[row, a] = x + v[r] * superior[a]


@numba.njit(cache=True, nogil=True)
def centred_kernel(a: np.ndarray, b: np.ndarray, ca: np.ndarray, cb: np.ndarray, da: np.ndarray,
                   db: np.ndarray) -> None:  # pragma: no cover - compiled
    """The compiled kernel of :func:`centred`: the column means of two (k, 3) arrays and the
    arrays less their means.

    Parameters
    ----------
    a, b : numpy.ndarray
        (k, 3) float64, k >= 1.
    ca, cb : numpy.ndarray
        (3,) float64, written: the means.
    da, db : numpy.ndarray
        (k, 3) float64, written: ``a - ca``, ``b - cb``.
    """
    k = a.shape[0]
    for c in range(3):
        s, t = a[0, c], b[0, c]
        for i in range(1, k):  # row after row (numpy's sum down a column of a C array)
            s += a[i, c]
            t += b[i, c]
        ca[c] = s / k
        cb[c] = t / k
    for i in range(k):
        for c in range(3):
            da[i, c] = a[i, c] - ca[c]
            db[i, c] = b[i, c] - cb[c]


def centred(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two point sets' means and the sets less them: ``a.mean(axis=0)``, ``b.mean(axis=0)``,
    ``a - ca``, ``b - cb``, the same bits, in one compiled pass.

    numpy sums a column of a C-ordered (k, 3) array row after row (the reduced axis is
    the outer one: no pairwise summation) and divides by k; so does this.

    Parameters
    ----------
    a, b : numpy.ndarray
        (k, 3) float64 points, k >= 1.

    Returns
    -------
    ca, cb : numpy.ndarray
        (3,) the means.
    da, db : numpy.ndarray
        (k, 3) ``a - ca`` and ``b - cb``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> a, b = rng.normal(size=(1001, 3)), rng.normal(size=(1001, 3))
    >>> ca, cb, da, db = centred(a, b)
    >>> all(np.array_equal(x, y) for x, y in ((ca, a.mean(axis=0)), (cb, b.mean(axis=0)), (da, a - a.mean(axis=0))))
    True
    """
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3)
    if a.shape[0] == 0 or b.shape != a.shape:
        raise ValueError("centred needs two (k, 3) arrays of the same k >= 1")
    ca, cb = np.empty(3), np.empty(3)
    da, db = np.empty_like(a), np.empty_like(b)
    centred_kernel(a, b, ca, cb, da, db)
    return ca, cb, da, db


@numba.njit(cache=True, nogil=True)
def field_chords_kernel(hu: np.ndarray, kji: np.ndarray, lo: np.float32, ok: np.ndarray) -> None:  # pragma: no cover - compiled
    """The compiled kernel of :func:`field_chords`.

    Parameters
    ----------
    hu : numpy.ndarray
        (K, J, I) the CT.
    kji : numpy.ndarray
        (n, 3) float64 fractional voxel indices (k, j, i).
    lo : numpy.float32
        The padding value.
    ok : numpy.ndarray
        (n,) bool, written.
    """
    nk, nj, ni = hu.shape
    first = np.full(nk * ni, -2, np.int64)  # -2: the line not read yet, -1: padding only
    last = np.full(nk * ni, -1, np.int64)
    for p in range(kji.shape[0]):
        k, j, i = np.int64(np.rint(kji[p, 0])), np.int64(np.rint(kji[p, 1])), np.int64(np.rint(kji[p, 2]))
        if not (0 <= k < nk and 0 <= j < nj and 0 <= i < ni):
            ok[p] = False
            continue
        key = k * ni + i
        if first[key] == -2:
            first[key] = -1
            for jj in range(nj):
                if hu[k, jj, i] != lo:
                    if first[key] < 0:
                        first[key] = jj
                    last[key] = jj
        ok[p] = 0 <= first[key] <= j <= last[key]


def field_chords(hu: np.ndarray, kji: np.ndarray, lo) -> np.ndarray:
    """Which points lie in the image and on the chord of non-padding voxels of their line.

    A point (fractional voxel indices, rounded to the nearest voxel) is inside when it
    lies in the image and, along its line of constant k and i, between the first and the
    last voxel whose value is not ``lo`` (the field-of-view test of
    :func:`craniosim.cephalometry.in_field_of_view`).

    Parameters
    ----------
    hu : numpy.ndarray
        (K, J, I) the CT.
    kji : numpy.ndarray
        (n, 3) fractional voxel indices (k, j, i), finite.
    lo : float
        The padding value.

    Returns
    -------
    numpy.ndarray
        (n,) bool.

    Examples
    --------
    >>> hu = np.full((1, 5, 2), -1024.0, np.float32); hu[0, 1:4, 0] = -990.0
    >>> field_chords(hu, np.array([[0, 2.4, 0], [0, 0.4, 0], [0, 2, 1], [0, 7, 0]]), -1024.0).tolist()
    [True, False, False, False]
    """
    hu = np.asarray(hu)
    kji = np.ascontiguousarray(kji, dtype=np.float64).reshape(-1, 3)
    ok = np.empty(kji.shape[0], np.bool_)
    field_chords_kernel(hu, kji, hu.dtype.type(lo), ok)
    return ok


def section_points(frame, u: np.ndarray, v: np.ndarray, w: float = 0.0) -> np.ndarray:
    """LPS points of a section's grid: rows ``v`` x columns ``u`` on the plane ``w`` of a head frame.

    The same bits as ``frame.to_lps`` of the grid's frame coordinates ``(w, u[c], v[r])``
    listed row by row, without making that (n, 3) array or to_lps' temporaries.

    Parameters
    ----------
    frame : craniosim.cephalometry.HeadFrame
        The head frame.
    u, v : numpy.ndarray
        Columns (anterior) and rows (superior), mm.
    w : float
        Distance from the mid-sagittal plane, mm.

    Returns
    -------
    numpy.ndarray
        (v.size * u.size, 3) LPS mm, row ``r * u.size + c`` for ``(u[c], v[r])``.

    Examples
    --------
    >>> from craniosim.cephalometry import head_frame
    >>> f = head_frame(np.array([1.0, 2, 3]), np.array([1.0, 0.2, 0]))
    >>> u, v = np.array([0.0, 1.5]), np.array([-2.0, 0.25, 7.0])
    >>> wuv = np.stack(np.broadcast_arrays(0.5, u[None, :], v[:, None]), axis=-1).reshape(-1, 3)
    >>> bool(np.array_equal(section_points(f, u, v, 0.5), f.to_lps(wuv)))
    True
    """
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64).reshape(-1)  # noqa: E731
    u, v = f64(u), f64(v)
    out = np.empty((v.size * u.size, 3))
    section_points_kernel(u, v, float(w), f64(frame.point), f64(frame.normal), f64(frame.anterior),
                          f64(frame.superior), out)
    return out


def warmup() -> None:
    """Compile (or load from numba's cache) the kernels on a tiny section and point set.

    Examples
    --------
    >>> warmup()
    """
    one = np.ones(1)
    section_points_kernel(one, one, 0.0, np.zeros(3), np.ones(3), np.ones(3), np.ones(3), np.empty((1, 3)))
    centred(np.eye(3), np.eye(3))
    field_chords(np.zeros((1, 1, 1), np.float32), np.zeros((1, 3)), -1.0)
