"""The one-body consistent kernel that reads the wavefront's plan (msc._propagate_planned,
msc._plan_wave): the same bits as the kernel that finds the wavefront itself
(msc._KERNELS[1] with the visiting sequence), the plan kept per boundary pattern and made
again for a new one, and a plan made for another boundary refused (code -6)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from craniosim import msc
from craniosim.bench import lattices
from craniosim.errors import SolverError


def _fresh(lat):
    """``lat`` with an empty scratch (nothing kept from earlier solves)."""
    return dataclasses.replace(lat, _scratch={})


def _reference(lat, d, t, c, sweeps=10000):
    """The consistent law's one-body kernel that discovers the wavefront itself, as solve
    ran it before the plan: (positions, level, steps, sweeps)."""
    lat = _fresh(lat)
    n = lat.n_nodes
    hold, info = msc._hold_for(lat, d, c, None)
    seq = msc._visits(lat, hold, d, c)
    lev, queue, corr, chk, moved, stamp, clock, hop = msc._workspace(lat)
    pos = np.empty((n, 3))
    level = np.empty(n, dtype=np.int32)
    code, steps, nsw = msc._KERNELS[1](lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat,
                                       lat._mtab, lat._gap, lat._node_rank, lat.positions, d, t,
                                       c, sweeps, True, lev, np.full((n, 3), np.nan), queue,
                                       corr, chk, moved, stamp, clock, seq, info, pos, level)
    assert code == 0
    return pos, level, steps, nsw


def _cases():
    """(name, lattice, driven, targets, constrained): the examples, a push, a boundary with
    nodes cut off from every driven node (never reached) and one with no driven node."""
    out = []
    for name in ("figure7", "moon", "face"):
        ex = lattices.example(name)
        out.append((name, ex.lattice, ex.driven, ex.targets, ex.constrained))
    push = lattices.figure7(move=(-0.8, 0.3, 0.0))
    out.append(("figure7-push", push.lattice, push.driven, push.targets, push.constrained))
    # a chain 0-1-2-3-4 with node 2 constrained: 3 and 4 are never reached
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])
    chain = msc.make_lattice(pos, [[0, 1], [1, 2], [2, 3], [3, 4]], alpha=0.3, beta=4.0,
                             d_max=0.3, s_max=0.1, c_max=0.1)
    out.append(("cut-off", chain, [0], [[0.6, 0.2, 0.0]], [2]))
    out.append(("no-driven", chain, np.zeros(0, dtype=np.int64), np.zeros((0, 3)), [2]))
    return out


@pytest.mark.parametrize("case", _cases(), ids=lambda c: c[0])
def test_planned_kernel_gives_the_discovering_kernels_bits(case):
    name, lat, d, t, c = case
    d = np.ascontiguousarray(d, dtype=np.int64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    c = np.ascontiguousarray(c, dtype=np.int64)
    for sweeps in (10000, 0, 3):
        pos, level, steps, nsw = _reference(lat, d, t, c, sweeps)
        lt = _fresh(lat)
        res = msc.solve(lt, d, t, c, sweeps=sweeps)
        assert "plan" in lt._scratch, name  # the planned kernel ran
        assert np.array_equal(res.positions, pos), (name, sweeps)
        assert np.array_equal(res.level, level), (name, sweeps)
        assert (res.steps, res.sweeps) == (steps, nsw), (name, sweeps)
    if name == "moon":  # the comparison is of moved states, with sweeps
        assert nsw > 0 and not np.array_equal(pos, lat.positions)
    if name == "cut-off":
        assert res.level.tolist() == [0, 1, -2, -1, -1]
        assert np.array_equal(res.positions[3:], lat.positions[3:])


def test_plan_kept_per_pattern_and_made_again_for_a_new_one():
    ex = lattices.example("face")
    lat = _fresh(ex.lattice)
    c_b = ex.constrained[: ex.constrained.size // 2]
    first = msc.solve(lat, ex.driven, ex.targets, ex.constrained)
    plan = lat._scratch["plan"][1]
    again = msc.solve(lat, ex.driven, ex.targets * 1.01, ex.constrained)  # same pattern
    assert lat._scratch["plan"][1] is plan
    other = msc.solve(lat, ex.driven, ex.targets, c_b)  # a new pattern: a new plan
    assert lat._scratch["plan"][1] is not plan
    back = msc.solve(lat, ex.driven, ex.targets, ex.constrained)
    assert np.array_equal(back.positions, first.positions) and back.sweeps == first.sweeps
    ref = _reference(ex.lattice, np.ascontiguousarray(ex.driven, dtype=np.int64),
                     np.ascontiguousarray(ex.targets * 1.01), np.ascontiguousarray(ex.constrained, dtype=np.int64))
    assert np.array_equal(again.positions, ref[0])
    ref_b = _reference(ex.lattice, np.ascontiguousarray(ex.driven, dtype=np.int64),
                       np.ascontiguousarray(ex.targets), np.ascontiguousarray(c_b, dtype=np.int64))
    assert np.array_equal(other.positions, ref_b[0])
    assert not np.array_equal(other.positions, first.positions)


def test_a_plan_for_another_boundary_is_refused():
    ex = lattices.example("moon")
    lat = _fresh(ex.lattice)
    d = np.ascontiguousarray(ex.driven, dtype=np.int64)
    t = np.ascontiguousarray(ex.targets, dtype=np.float64)
    c = np.ascontiguousarray(ex.constrained, dtype=np.int64)
    d2 = d[1:].copy()  # another wavefront 0
    hold2, _ = msc._hold_for(_fresh(lat), d2, c, None)
    pf, pi = msc._plan(_fresh(lat), hold2, d2, c)
    n = lat.n_nodes
    lev, queue, corr, chk, moved, stamp, clock, hop = msc._workspace(lat)
    out = msc._propagate_planned(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                                 lat._gap, lat._node_rank, lat.positions, d, t, c, 10000, lev,
                                 np.empty((n, 3)), queue, corr, chk, moved, stamp, clock, pf, pi,
                                 np.empty((n, 3)), np.empty(n, dtype=np.int32))
    assert out[0] == -6
    # a truncated plan too (its sections no longer add up)
    out = msc._propagate_planned(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                                 lat._gap, lat._node_rank, lat.positions, d2, t[1:].copy(), c,
                                 10000, lev, np.empty((n, 3)), queue, corr, chk, moved, stamp,
                                 clock, pf, pi[:-1].copy(), np.empty((n, 3)),
                                 np.empty(n, dtype=np.int32))
    assert out[0] == -6
    msc._release(lat, (lev, queue, corr, chk, moved, stamp, clock, hop))
    hold, _info = msc._hold_for(lat, d, c, None)  # kept on the lattice for this pattern
    lat._scratch["plan"] = (hold, (pf, pi))  # a wrong plan kept with this pattern's holds
    with pytest.raises(SolverError, match="internal error"):
        msc.solve(lat, d, t, c)


def test_other_paths_keep_their_kernels():
    """anchor=False and rotations run the kernels that find the wavefront (no plan); the
    paper's law reads none."""
    ex = lattices.example("figure7")
    for kw in ({"anchor": False}, {"rotations": np.tile([0.0, 0.0, 0.05], (len(ex.driven), 1))},
               {"law": "paper"}):
        lat = _fresh(ex.lattice)
        msc.solve(lat, ex.driven, ex.targets, ex.constrained, **kw)
        assert "plan" not in lat._scratch, kw
