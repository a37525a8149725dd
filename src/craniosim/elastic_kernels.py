"""Compiled kernel of the elastic engine's stiffness (numba, ``cache=True``; warmed by :mod:`craniosim.jit`).

:func:`smoothed_stiffness_kernel` assembles ``K = sum_D c_D Q_D`` of the smoothed elements of
:func:`craniosim.elastic.element_stiffness` straight into CSR form: each smoothing domain ``D``
has the integrated shape-function gradients ``G_Da = sum_t w_Dt V_t grad N_ta`` of its nodes
``a``, and

* a deviatoric domain adds ``c_D (1/2 (G_a . G_b) I + 1/2 G_b G_aᵀ - 1/3 G_a G_bᵀ)`` to the
  3 x 3 block of nodes ``(a, b)`` (the Hessian's half of ``c_D (eps_D : eps_D - tr(eps_D)^2 / 3)``
  with ``eps_D = sym(sum_a u_a G_Daᵀ)``, ``c_D = 2 mu_D / V_D``),
* a volumetric one adds ``c_D G_a G_bᵀ`` (of ``c_D (sum_a G_Da . u_a)^2``, ``c_D = kappa_D / V_D``).

The rows are built one node at a time (the domains of the node, in domain order, then their
nodes), so the block of ``(a, b)`` and that of ``(b, a)`` are summed over the same domains in the
same order and ``K`` is symmetric to the last bit. No scipy sparse product: the phantom's
esbbar stiffness (19 026 tetrahedra, 1.5 M non-zeros) takes a few tens of milliseconds instead of
the 0.3-0.6 s of ``Hᵀ W H`` with scipy.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["smoothed_stiffness", "smoothed_stiffness_kernel", "warmup"]


def smoothed_stiffness(tets, grads, g_indptr, g_tets, g_weights, g_coef, g_volumetric,
                       n_nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`smoothed_stiffness_kernel` on arrays of any integer / float type and layout
    (converted to the one signature that :func:`warmup` compiles).

    Parameters
    ----------
    tets, grads, g_indptr, g_tets, g_weights, g_coef, g_volumetric, n_nodes :
        As in :func:`smoothed_stiffness_kernel`.

    Returns
    -------
    indptr, indices, data : numpy.ndarray
        The CSR arrays of ``K`` (3N, 3N).

    Examples
    --------
    One tetrahedron as its own deviatoric domain: a rigid translation costs nothing.

    >>> g = np.array([[[-1.0, -1, -1], [1, 0, 0], [0, 1, 0], [0, 0, 1]]]) / 6.0  # V grad N of the unit corner
    >>> ptr, idx, val = smoothed_stiffness([[0, 1, 2, 3]], g, [0, 1], [0], [1.0], [2.0], [0], 4)
    >>> from scipy.sparse import csr_matrix
    >>> k = csr_matrix((val, idx, ptr), shape=(12, 12))
    >>> float(abs(k @ np.tile([1.0, 0.0, 0.0], 4)).max()), k.nnz
    (0.0, 144)
    """
    i64, f64 = np.int64, np.float64
    return smoothed_stiffness_kernel(np.ascontiguousarray(tets, dtype=i64).reshape(-1, 4),
                                     np.ascontiguousarray(grads, dtype=f64).reshape(-1, 4, 3),
                                     np.ascontiguousarray(g_indptr, dtype=i64).reshape(-1),
                                     np.ascontiguousarray(g_tets, dtype=i64).reshape(-1),
                                     np.ascontiguousarray(g_weights, dtype=f64).reshape(-1),
                                     np.ascontiguousarray(g_coef, dtype=f64).reshape(-1),
                                     np.ascontiguousarray(g_volumetric, dtype=i64).reshape(-1), int(n_nodes))


def warmup() -> None:
    """Compile (or load from numba's cache) the kernel on one tetrahedron.

    Examples
    --------
    >>> warmup()
    """
    smoothed_stiffness(np.arange(4).reshape(1, 4), np.zeros((1, 4, 3)), [0, 1, 2], [0, 0], [1.0, 1.0], [1.0, 1.0],
                       [0, 1], 4)


@numba.njit(cache=True, nogil=True, inline="always")
def _row_nodes(i, nd_ptr, nd_group, gn_ptr, gn_node, mark, cols):  # pragma: no cover - compiled
    """The nodes of node ``i``'s domains, each once, into ``cols``; their count (``mark``:
    the row each node was last counted in)."""
    c = 0
    for q in range(nd_ptr[i], nd_ptr[i + 1]):
        d = nd_group[q]
        for e in range(gn_ptr[d], gn_ptr[d + 1]):
            j = gn_node[e]
            if mark[j] != i:
                mark[j] = i
                cols[c] = j
                c += 1
    return c


@numba.njit(cache=True, nogil=True)
def smoothed_stiffness_kernel(tets: np.ndarray, grads: np.ndarray, g_indptr: np.ndarray, g_tets: np.ndarray,
                              g_weights: np.ndarray, g_coef: np.ndarray, g_volumetric: np.ndarray,
                              n_nodes: int):  # pragma: no cover - compiled
    """The smoothed stiffness (module notes) in CSR arrays over the 3N interleaved dofs.

    Parameters
    ----------
    tets : numpy.ndarray
        (T, 4) int64 tetrahedra.
    grads : numpy.ndarray
        (T, 4, 3) ``V_t grad N_ta`` (mm²), the integrated gradients of the shape functions.
    g_indptr, g_tets, g_weights : numpy.ndarray
        The domains as CSR rows over the tetrahedra: domain ``D`` holds tetrahedra
        ``g_tets[g_indptr[D]:g_indptr[D + 1]]`` (int64) with weights ``g_weights`` there.
    g_coef : numpy.ndarray
        (G,) ``c_D`` of each domain (``2 mu_D / V_D`` or ``kappa_D / V_D``).
    g_volumetric : numpy.ndarray
        (G,) int64: 1 for a volumetric domain, 0 for a deviatoric one.
    n_nodes : int
        N.

    Returns
    -------
    indptr, indices, data : numpy.ndarray
        The CSR matrix (3N, 3N), columns sorted within each row.
    """
    n_groups = g_indptr.size - 1
    # each domain's distinct nodes and their G_Da
    mark = np.full(n_nodes, -1, dtype=np.int64)
    gn_ptr = np.zeros(n_groups + 1, dtype=np.int64)
    for d in range(n_groups):
        c = 0
        for p in range(g_indptr[d], g_indptr[d + 1]):
            t = g_tets[p]
            for a in range(4):
                v = tets[t, a]
                if mark[v] != d:
                    mark[v] = d
                    c += 1
        gn_ptr[d + 1] = gn_ptr[d] + c
    n_entries = gn_ptr[n_groups]
    gn_node = np.empty(n_entries, dtype=np.int64)
    gn_vec = np.zeros((n_entries, 3))
    slot = np.empty(n_nodes, dtype=np.int64)
    mark[:] = -1
    for d in range(n_groups):
        c = gn_ptr[d]
        for p in range(g_indptr[d], g_indptr[d + 1]):
            t = g_tets[p]
            w = g_weights[p]
            for a in range(4):
                v = tets[t, a]
                if mark[v] != d:
                    mark[v] = d
                    slot[v] = c
                    gn_node[c] = v
                    c += 1
                s = slot[v]
                for k in range(3):
                    gn_vec[s, k] += w * grads[t, a, k]
    # the node -> (domain entry) incidence, in domain order
    nd_ptr = np.zeros(n_nodes + 1, dtype=np.int64)
    for e in range(n_entries):
        nd_ptr[gn_node[e] + 1] += 1
    for i in range(n_nodes):
        nd_ptr[i + 1] += nd_ptr[i]
    fill = nd_ptr[:-1].copy()
    nd_entry = np.empty(n_entries, dtype=np.int64)
    nd_group = np.empty(n_entries, dtype=np.int64)
    for d in range(n_groups):
        for e in range(gn_ptr[d], gn_ptr[d + 1]):
            v = gn_node[e]
            nd_entry[fill[v]] = e
            nd_group[fill[v]] = d
            fill[v] += 1
    # the node pattern: row i's columns are the nodes of i's domains
    mark[:] = -1
    row_len = np.zeros(n_nodes, dtype=np.int64)
    cols = np.empty(n_nodes, dtype=np.int64)
    for i in range(n_nodes):
        row_len[i] = _row_nodes(i, nd_ptr, nd_group, gn_ptr, gn_node, mark, cols)
    indptr = np.zeros(3 * n_nodes + 1, dtype=np.int64)
    for i in range(n_nodes):
        for r in range(3):
            indptr[3 * i + r + 1] = indptr[3 * i + r] + 3 * row_len[i]
    indices = np.empty(indptr[-1], dtype=np.int64)
    data = np.zeros(indptr[-1])
    pos = np.empty(n_nodes, dtype=np.int64)
    mark[:] = -1
    third = 1.0 / 3.0
    for i in range(n_nodes):
        c = _row_nodes(i, nd_ptr, nd_group, gn_ptr, gn_node, mark, cols)
        if c == 0:
            continue
        row = np.sort(cols[:c])
        for k in range(c):
            pos[row[k]] = k
        base = indptr[3 * i]
        width = 3 * c
        for k in range(c):
            for r in range(3):
                for s in range(3):
                    indices[base + r * width + 3 * k + s] = 3 * row[k] + s
        for q in range(nd_ptr[i], nd_ptr[i + 1]):
            d = nd_group[q]
            ea = nd_entry[q]
            coef = g_coef[d]
            ga0, ga1, ga2 = gn_vec[ea, 0], gn_vec[ea, 1], gn_vec[ea, 2]
            vol = g_volumetric[d] != 0
            for e in range(gn_ptr[d], gn_ptr[d + 1]):
                k = pos[gn_node[e]]
                gb0, gb1, gb2 = gn_vec[e, 0], gn_vec[e, 1], gn_vec[e, 2]
                at = base + 3 * k
                if vol:
                    data[at] += coef * (ga0 * gb0)
                    data[at + 1] += coef * (ga0 * gb1)
                    data[at + 2] += coef * (ga0 * gb2)
                    data[at + width] += coef * (ga1 * gb0)
                    data[at + width + 1] += coef * (ga1 * gb1)
                    data[at + width + 2] += coef * (ga1 * gb2)
                    data[at + 2 * width] += coef * (ga2 * gb0)
                    data[at + 2 * width + 1] += coef * (ga2 * gb1)
                    data[at + 2 * width + 2] += coef * (ga2 * gb2)
                else:
                    dot = 0.5 * (ga0 * gb0 + ga1 * gb1 + ga2 * gb2)
                    # row dof (i, r), column dof (j, s): 1/2 delta_rs G_a.G_b + 1/2 G_b,r G_a,s - 1/3 G_a,r G_b,s
                    data[at] += coef * (dot + 0.5 * (gb0 * ga0) - third * (ga0 * gb0))
                    data[at + 1] += coef * (0.5 * (gb0 * ga1) - third * (ga0 * gb1))
                    data[at + 2] += coef * (0.5 * (gb0 * ga2) - third * (ga0 * gb2))
                    data[at + width] += coef * (0.5 * (gb1 * ga0) - third * (ga1 * gb0))
                    data[at + width + 1] += coef * (dot + 0.5 * (gb1 * ga1) - third * (ga1 * gb1))
                    data[at + width + 2] += coef * (0.5 * (gb1 * ga2) - third * (ga1 * gb2))
                    data[at + 2 * width] += coef * (0.5 * (gb2 * ga0) - third * (ga2 * gb0))
                    data[at + 2 * width + 1] += coef * (0.5 * (gb2 * ga1) - third * (ga2 * gb1))
                    data[at + 2 * width + 2] += coef * (dot + 0.5 * (gb2 * ga2) - third * (ga2 * gb2))
    return indptr, indices, data
