"""The elastic engine's set-up: the stiffness's assembly and the factorisation's ordering / solver.

Usage::

    python benchmarks/elastic_setup.py [--repeats N] [MODEL_DIR ...]

On the phantom (always) and each model folder given (e.g. a ``craniosim build`` of vhf),
with the default element and the 6 mm setback's boundary pattern, it prints the CPU time
(medians of ``--repeats``, BLAS threads pinned to one):

* of the stiffness by the compiled kernel (:func:`craniosim.elastic.element_stiffness`)
  and by scipy's sparse products (:func:`craniosim.elastic.stiffness_by_products`), and
  their largest difference relative to the largest entry;
* of factorising the free block ``K_ff`` with SuperLU (symmetric mode, as the engine does)
  under the column orderings scipy offers (``MMD_AT_PLUS_A``, the engine's; ``COLAMD``;
  ``MMD_ATA``), and with ``NATURAL`` after reordering the nodes (3 x 3 blocks kept) by
  reverse Cuthill-McKee (``scipy.sparse.csgraph``) or, where the packages are installed,
  by METIS nested dissection (``pymetis``); and sparse Cholesky / LDLᵀ factorisations
  (``cholespy``: CHOLMOD; ``qdldl``) where installed: the factors' non-zeros, the time, and
  the answer's difference from the engine's for one right-hand side.

Measured 2026-12-17 (2 cores, load 3-4; CPU seconds): the phantom's esbbar stiffness
0.07 s by the kernel against 0.25-0.4 s by the products (1e-15 apart); ``K_ff`` (9 573
dofs) factorises in 0.20 s with ``MMD_AT_PLUS_A`` (3.72 M non-zeros), 0.8 s with COLAMD
(5.7 M), 0.7 s with ``MMD_ATA`` (5.8 M), 0.6 s after RCM (7.0 M); METIS nested dissection
0.18 s (3.8 M), CHOLMOD (cholespy, its bundled reference BLAS) 0.26 s, QDLDL 0.25 s; vhf
(6 381 dofs): 0.08 s / 1.79 M with ``MMD_AT_PLUS_A``, METIS 0.085 s / 1.97 M, CHOLMOD 0.11
s, QDLDL 0.09 s. SuperLU's minimum degree stays: nothing measured was faster by more than
the noise, and none of the others is a dependency.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def _cpu(fn, repeats: int):
    """Median CPU seconds of ``repeats`` calls, and the last result."""
    times, out = [], None
    for _ in range(max(1, repeats)):
        t0 = time.process_time()
        out = fn()
        times.append(time.process_time() - t0)
    return float(np.median(times)), out


def _free_block(model):
    """The engine, its stiffness's free block for the setback and the free nodes."""
    from craniosim.elastic import ElasticEngine
    from craniosim.plan import preset
    from craniosim.surgery import surgery_setup

    eng = ElasticEngine(model)
    setup = surgery_setup(model, preset("setback", 6))
    d, _, c = eng.mesh.boundary(setup.driven, setup.targets, setup.constrained)
    pres = np.union1d(np.union1d(d, c), eng.orphans)
    free = np.setdiff1d(np.arange(eng.mesh.nodes.shape[0]), pres)
    fd = (3 * free[:, None] + np.arange(3)).ravel()
    return eng, eng.k[fd][:, fd].tocsc(), free


def _node_graph(kff):
    """The free nodes' graph (one vertex per 3 x 3 block, no self loops)."""
    from scipy.sparse import csr_matrix

    r = kff.tocsr()[0::3][:, 0::3].tocsr()
    g = csr_matrix((np.ones(r.nnz), r.indices, r.indptr), shape=r.shape)
    g.setdiag(0)
    g.eliminate_zeros()
    return g


def report(name: str, model, repeats: int) -> list[str]:
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    from scipy.sparse.linalg import splu

    from craniosim.elastic import element_stiffness, lame, stiffness_by_products, tetrahedra

    eng, kff, free = _free_block(model)
    m = eng.mesh
    t = tetrahedra(m.nodes, m.prisms)
    lam, mu = lame(m.youngs_kpa, m.poisson)
    layer = m.prism_layer[t.tet_prism]
    args = (m.nodes, t, lam[layer], mu[layer], eng.element)
    tk, k = _cpu(lambda: element_stiffness(*args), repeats)
    tp, ref = _cpu(lambda: stiffness_by_products(*args), repeats)
    rows = [f"{name}: {t.tets.shape[0]} tetrahedra, element {eng.element}, K nnz {k.nnz}; stiffness: kernel {tk:.3f} s, "
            f"sparse products {tp:.3f} s ({tp / tk:.1f}x), largest difference {abs(k - ref).max() / abs(ref).max():.1e} "
            f"of the largest entry",
            f"  K_ff: {kff.shape[0]} dofs, {kff.nnz} non-zeros; factorisations (CPU s, factor non-zeros, answer vs the engine's):"]
    b = np.random.default_rng(0).standard_normal(kff.shape[0])
    sym = dict(diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    t0, lu = _cpu(lambda: splu(kff, permc_spec="MMD_AT_PLUS_A", **sym), repeats)
    x0 = lu.solve(b)

    def row(label, secs, nnz, x):
        shown = f"{nnz:10d}" if nnz >= 0 else f"{'-':>10s}"
        rows.append(f"    {label:44s} {secs:7.3f} s {shown}  {np.abs(x - x0).max() / np.abs(x0).max():8.1e}")

    row("SuperLU MMD_AT_PLUS_A (the engine)", t0, lu.L.nnz + lu.U.nnz, x0)
    for spec in ("COLAMD", "MMD_ATA"):
        ts, f = _cpu(lambda: splu(kff, permc_spec=spec, **sym), repeats)
        row(f"SuperLU {spec}", ts, f.L.nnz + f.U.nnz, f.solve(b))
    g = _node_graph(kff)

    def by_nodes(label, order_fn):
        tn, order = _cpu(order_fn, repeats)
        p3 = (3 * np.asarray(order, dtype=np.int64)[:, None] + np.arange(3)).ravel()
        kp = kff[p3][:, p3].tocsc()
        tf, f = _cpu(lambda: splu(kp, permc_spec="NATURAL", **sym), repeats)
        x = np.empty_like(b)
        x[p3] = f.solve(b[p3])
        row(f"{label} + SuperLU NATURAL", tn + tf, f.L.nnz + f.U.nnz, x)

    by_nodes("node RCM", lambda: reverse_cuthill_mckee(g, symmetric_mode=True))
    try:
        import pymetis

        adj = pymetis.CSRAdjacency(g.indptr.astype(np.int64), g.indices.astype(np.int64))
        by_nodes("node METIS ND (pymetis)", lambda: pymetis.nested_dissection(adjacency=adj)[0])
    except ImportError:
        rows.append("    (pymetis not installed)")
    kr = kff.tocsr()
    try:
        import cholespy

        def chol():
            return cholespy.CholeskySolverD(kr.shape[0], kr.indptr.astype(np.int32), kr.indices.astype(np.int32),
                                            kr.data.copy(), cholespy.MatrixType.CSR)

        tc, ch = _cpu(chol, repeats)
        x = np.zeros_like(b)
        ch.solve(b, x)
        row("CHOLMOD (cholespy)", tc, -1, x)
    except ImportError:
        rows.append("    (cholespy not installed)")
    try:
        import qdldl
        from scipy.sparse import triu

        tq, q = _cpu(lambda: qdldl.Solver(triu(kff, format="csc")), repeats)
        row("QDLDL (AMD, LDL^T)", tq, -1, q.solve(b))
    except ImportError:
        rows.append("    (qdldl not installed)")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="*", help="model folders (craniosim build)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from craniosim.bench.machine import machine
    from craniosim.pipeline import phantom_model
    from craniosim.tissue import load_model

    load0 = os.getloadavg()
    rows = report("phantom", phantom_model(), args.repeats)
    for folder in args.models:
        rows += report(folder, load_model(folder), args.repeats)
    print(f"machine: {machine()}; load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f}; "
          f"medians of {args.repeats}")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
