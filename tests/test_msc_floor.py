"""``benchmarks/bench_kernel.py``'s ``seq floor`` (:func:`one_pass_visits`): the consistent
law's one pass reading the kernel's visiting sequence gives the kernel's positions bit
for bit when the kernel checks no limit and runs no sweep, so ``seq/base`` prices the
law's own arithmetic as the kernel computes it."""

from __future__ import annotations

import numpy as np

from craniosim import msc


def test_seq_floor_is_the_kernel_without_checks_and_sweeps(bench_kernel, kernel_examples):
    bk = bench_kernel
    for name, lat, d, t, c in kernel_examples:
        n = lat.n_nodes
        hold, info = msc._hold_for(lat, d, c, None)
        seq = msc._visits(lat, hold, d, c)
        lev, queue, corr, chk, moved, stamp, clock, hop = msc._workspace(lat)
        pos = np.empty((n, 3))
        msc._KERNELS[1](lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                        np.full(n, np.inf), lat._node_rank, lat.positions, d, t, c, 0, True,
                        lev, np.empty((n, 3)), queue, corr, chk, moved, stamp, clock, seq, info,
                        pos, np.empty(n, dtype=np.int32))
        msc._release(lat, (lev, queue, corr, chk, moved, stamp, clock, hop))
        out = np.empty((n, 3))
        ws = (np.empty(n, dtype=np.int32), np.empty((n, 3)), np.empty(n, dtype=lat.nbr.dtype))
        o = np.argsort(lat._node_rank[d])  # wavefront 0 in memory order, as the kernel's
        bk.one_pass_visits(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                           lat._node_rank, lat.positions, d[o], np.ascontiguousarray(t[o]), c,
                           *ws, out, seq, msc._VISIT)
        assert np.array_equal(out, pos), name
        # and a moved driven node changes both (the comparison is not of rest states)
        assert not np.array_equal(out, lat.positions), name
