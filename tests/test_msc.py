"""Tests of the mass-spring chain solver (craniosim.msc) and its example lattices."""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.bench import lattices
from craniosim.geometry import unique_edges
from craniosim.errors import SolverError
from craniosim.bench import benchmark
from craniosim.msc import LAW_SWEEPS, LAWS, LIMIT_TOL, STALL, animate, make_lattice, solve

MAT = {"alpha": 0.5, "beta": 3.0, "d_max": 0.3, "s_max": 0.3, "c_max": 0.3}


def grid(nx: int, ny: int, nz: int = 1, *, both_diagonals: bool = True, centred=True):
    """A regular grid lattice (1 mm spacing): edges, plus both diagonals of each xy cell."""
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = (ix * ny + iy) * nz + iz
    pos = np.stack([ix, iy, iz], axis=-1).reshape(-1, 3).astype(float)
    if centred:
        pos[:, 0] -= (nx - 1) / 2.0  # symmetric about x = 0 (exact half-integers)
    pairs = [
        (idx[:-1], idx[1:]),
        (idx[:, :-1], idx[:, 1:]),
        (idx[:, :, :-1], idx[:, :, 1:]),
    ]
    if both_diagonals:
        pairs += [(idx[:-1, :-1], idx[1:, 1:]), (idx[1:, :-1], idx[:-1, 1:])]
    springs = np.concatenate([np.stack([a.ravel(), b.ravel()], 1) for a, b in pairs])
    return pos, springs, idx


@pytest.fixture(scope="module")
def face():
    return lattices.face()


@pytest.fixture(scope="module")
def moon():
    return lattices.moon()


# ----------------------------------------------------------------------------- example lattices


def test_example_sizes_follow_the_paper(face, moon):
    v = lattices.FACE_VERTICES
    assert face.lattice.n_nodes == 3 * v == 7884
    edges = unique_edges(face.faces)
    assert face.lattice.n_springs == 2 * len(edges) + 2 * v
    assert abs(face.lattice.n_springs - 19724) / 19724 < 0.01
    # moon: closed genus-0 triangle surface, edges as springs
    assert moon.lattice.n_nodes == 3198
    nf = len(moon.faces)
    assert moon.lattice.n_nodes - moon.lattice.n_springs + nf == 2
    assert moon.lattice.n_springs == 3 * 3198 - 6
    assert abs(moon.lattice.n_springs - 9505) / 9505 < 0.01


# ----------------------------------------------------------------------------- properties


def test_rigid_material_translates_a_free_lattice():
    pos, springs, idx = grid(6, 5, 3)
    lat = make_lattice(pos, springs, **{**MAT, "alpha": 1.0})
    move = np.array([1.5, -0.7, 2.25])
    d = int(idx[2, 1, 0])
    res = solve(lat, [d], pos[[d]] + move)
    assert (res.level >= 0).all()
    np.testing.assert_allclose(res.displacement, np.broadcast_to(move, pos.shape), atol=1e-9)
    np.testing.assert_allclose(res.strain, 0.0, atol=1e-12)
    assert res.violated.size == 0
    assert res.positions[d].tolist() == (pos[d] + move).tolist()


def test_zero_move_changes_nothing_exactly(face, moon):
    for ex in (face, moon):
        lat = ex.lattice
        res = solve(lat, ex.driven, lat.positions[ex.driven], ex.constrained)
        assert np.array_equal(res.positions, lat.positions)
        assert np.array_equal(res.strain, np.zeros(lat.n_springs))
        assert res.violated.size == 0
        assert res.steps > 10


def _within_limits(lat, res):
    length = (res.strain + 1.0) * lat.rest
    lo = lat.rest * (1 - lat.c_max) - 2 * LIMIT_TOL * lat.rest
    hi = lat.rest * (1 + lat.s_max) + 2 * LIMIT_TOL * lat.rest
    return (length >= lo) & (length <= hi)


def test_springs_within_limits_after_solve(face, moon):
    for ex in (face, moon):
        res = solve(ex.lattice, ex.driven, ex.targets, ex.constrained, law="paper")
        assert res.violated.size == 0
        assert _within_limits(ex.lattice, res).all()
        assert np.abs(res.displacement).max() > 4.0  # it did move (5 mm setback / 6.7 mm pull)
    # the consistent law carries the moon's 6.7 mm pull to its fixed cap, where the strain
    # gathers next to the fixed nodes: a few springs stay past their limits (reported)
    res = solve(face.lattice, face.driven, face.targets, face.constrained, law="consistent")
    assert res.violated.size == 0
    res = solve(moon.lattice, moon.driven, moon.targets, moon.constrained, law="consistent")
    ok = _within_limits(moon.lattice, res)
    assert set(res.violated.tolist()) == set(np.flatnonzero(~ok).tolist())
    assert res.violated.size < 0.01 * moon.lattice.n_springs


def test_unsatisfiable_limits_are_reported():
    # pulling the figure 7 strip 6 mm: its springs (30 % stretch at most) cannot reach
    ex = lattices.figure7(move=(6.0, 0.0, 0.0))
    res = solve(ex.lattice, ex.driven, ex.targets, ex.constrained)
    ok = _within_limits(ex.lattice, res)
    assert res.violated.size > 0
    assert set(res.violated.tolist()) == set(np.flatnonzero(~ok).tolist())


def test_constrained_nodes_never_move(face):
    res = solve(face.lattice, face.driven, face.targets, face.constrained)
    c = face.constrained
    assert np.array_equal(res.positions[c], face.lattice.positions[c])
    assert (res.level[c] == -2).all()
    assert (res.level[face.driven] == 0).all()
    assert (res.level != -1).all()  # one connected lattice: every free node is reached
    assert np.array_equal(res.positions[face.driven], face.targets)
    # springs attached to constrained nodes do deform
    sp = face.lattice.springs
    touching = np.isin(sp, c).any(axis=1)
    assert np.abs(res.strain[touching]).max() > 0.01


def test_displacement_decays_with_wavefront_level():
    """The paper's rule: every spring passes on a fraction of the move (a free chain
    too; the consistent law moves a free chain as a rigid body, see below)."""
    # chain along x: pull, push and a sideways move of node 0
    n = 25
    pos = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)
    springs = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    lat = make_lattice(pos, springs, **MAT)
    for move in ([-0.8, 0, 0], [0.8, 0, 0], [0, 1.0, 0.5]):
        res = solve(lat, [0], pos[[0]] + move, law="paper")
        mag = np.linalg.norm(res.displacement, axis=1)
        assert np.array_equal(res.level, np.arange(n))
        assert (np.diff(mag) <= 1e-12).all()
        assert mag[-1] < 0.05 * mag[0]
    # grid: one edge driven, mean displacement per level
    pos, springs, idx = grid(12, 12)
    lat = make_lattice(pos, springs, **MAT)
    d = idx[:, 0, 0]
    res = solve(lat, d, pos[d] + [0.3, -1.0, 0.4], law="paper")
    mag = np.linalg.norm(res.displacement, axis=1)
    per_level = np.array([mag[res.level == k].mean() for k in range(res.steps + 1)])
    assert res.steps == 11
    assert (np.diff(per_level) <= 1e-12).all()
    assert per_level[-1] < 0.1 * per_level[0]


def test_mirror_symmetric_lattice_and_move_give_symmetric_result():
    pos, springs, idx = grid(9, 7, 2)
    mirror = idx[::-1].ravel()[np.argsort(idx.ravel())]  # node -> its mirror image (x -> -x)
    assert np.array_equal(pos[mirror] * [-1, 1, 1], pos)
    lat = make_lattice(pos, springs, **MAT)
    # drive a mirror-symmetric pair with mirrored targets, constrain the far row
    d = np.array([idx[1, 0, 0], idx[7, 0, 0]])
    t = pos[d] + np.array([[0.6, -1.2, 0.5], [-0.6, -1.2, 0.5]])
    c = idx[:, -1, :].ravel()
    for law in LAWS:
        res = solve(lat, d, t, c, law=law)
        assert res.violated.size == 0 or law == "consistent"
        np.testing.assert_allclose(res.positions[mirror] * [-1, 1, 1], res.positions, atol=1e-9)
        assert np.abs(res.displacement[:, 0]).max() > 0.1  # not trivially symmetric


def test_numbering_independence(face):
    rng = np.random.default_rng(7)
    lat = face.lattice
    n, m = lat.n_nodes, lat.n_springs
    perm = rng.permutation(n)  # new index of old node i is inv[i]
    inv = np.argsort(perm)
    sperm = rng.permutation(m)
    springs = inv[lat.springs[sperm]]
    flip = rng.random(m) < 0.5
    springs[flip] = springs[flip][:, ::-1]
    lat2 = make_lattice(lat.positions[perm], springs, **MAT)
    dorder = rng.permutation(face.driven.size)
    res = solve(lat, face.driven, face.targets, face.constrained)
    res2 = solve(lat2, inv[face.driven[dorder]], face.targets[dorder],
                 inv[rng.permutation(face.constrained)])
    np.testing.assert_allclose(res2.positions[inv], res.positions, rtol=0, atol=1e-9)
    # sums run in a position-sorted order, so (no two nodes share a position) it is exact
    assert np.array_equal(res2.positions[inv], res.positions)
    assert np.array_equal(res2.level[inv], res.level)
    np.testing.assert_allclose(res2.strain, res.strain[sperm], rtol=0, atol=1e-9)


def test_bit_identical_repeat_and_cheap_material_swap(face):
    a = solve(face.lattice, face.driven, face.targets, face.constrained)
    b = solve(face.lattice, face.driven, face.targets, face.constrained)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.strain, b.strain)
    assert np.array_equal(a.level, b.level)
    stiff = face.lattice.with_materials(alpha=0.9)
    assert stiff.nbr is face.lattice.nbr  # adjacency shared, not rebuilt
    ref = make_lattice(face.lattice.positions, face.lattice.springs, **{**MAT, "alpha": 0.9})
    c = solve(stiff, face.driven, face.targets, face.constrained)
    d = solve(ref, face.driven, face.targets, face.constrained)
    assert np.array_equal(c.positions, d.positions)
    # the paper's rule: a stiffer tissue carries more of the move to the skin (in the
    # consistent law a uniform change of stiffness changes little: only ratios matter)
    skin = face.layer == 0
    pa = solve(face.lattice, face.driven, face.targets, face.constrained, law="paper")
    pc = solve(stiff, face.driven, face.targets, face.constrained, law="paper")
    assert (np.linalg.norm(pc.displacement[skin], axis=1).mean()
            > np.linalg.norm(pa.displacement[skin], axis=1).mean())


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_figure7_pull_and_push(sign):
    ex = lattices.figure7(move=(sign * 0.6, 0.0, 0.0))
    lat = ex.lattice
    res = solve(lat, ex.driven, ex.targets, ex.constrained)
    p0 = lat.positions
    assert np.array_equal(res.positions[ex.driven], ex.targets)  # pulled vertex at its target
    assert np.array_equal(res.positions[ex.constrained], p0[ex.constrained])
    assert res.violated.size == 0
    assert (res.positions[:, 2] == 0.0).all()  # stays planar
    free = np.setdiff1d(np.arange(lat.n_nodes), np.concatenate([ex.driven, ex.constrained]))
    # the deformation spreads to every free vertex, in the direction of the move
    assert (sign * res.displacement[free, 0] > 1e-3).all()
    assert (res.level[free] > 0).all()
    # pulling stretches the figure, pushing compresses it
    bottom_row = np.arange(4)  # horizontal springs 0-1 .. 3-4 (spring order of figure7)
    hor = np.arange(8)  # all horizontal springs
    assert sign * res.strain[hor].sum() > 0.1
    length = res.positions[4, 0] - res.positions[0, 0]
    assert sign * (length - 4.0) > 0.0
    # springs into the constrained vertices deform too
    assert ex.lattice.springs[bottom_row[0]].tolist() == [0, 1]
    assert sign * res.strain[bottom_row[0]] > 0.0
    # displacement decays from the pulled vertex toward the constrained side
    dx = sign * res.displacement[:, 0]
    per_level = [dx[res.level == k].mean() for k in range(res.steps + 1)]
    assert res.steps == 3
    assert per_level[0] > per_level[1] > per_level[2] > per_level[3] > 0
    assert dx[9] > dx[8] > dx[7] > dx[6] > 0  # along the top row


def test_animate_frames_equal_solves(face):
    angles = [0.0, 4.0, 8.0, 12.0]
    frames = lattices.mouth_opening_frames(face, angles)
    out = animate(face.lattice, face.driven, frames, face.constrained)
    assert out.shape == (4, face.lattice.n_nodes, 3)
    for i in range(4):
        ref = solve(face.lattice, face.driven, frames[i], face.constrained).positions
        assert np.array_equal(out[i], ref)
    np.testing.assert_allclose(out[0], face.lattice.positions, atol=1e-9)
    # the mouth opens: the lower lip moves down, more with a larger angle; the forehead stays
    p0 = face.lattice.positions
    v = lattices.FACE_VERTICES
    lower_lip = np.flatnonzero((face.layer == 0) & (p0[:, 2] < -40) & (p0[:, 2] > -50)
                               & (np.abs(p0[:, 0]) < 15))
    forehead = np.flatnonzero((face.layer == 0) & (p0[:, 2] > 40))
    dz = (out[:, lower_lip, 2] - p0[lower_lip, 2]).mean(axis=1)
    assert dz[3] < dz[2] < dz[1] < -0.5
    assert np.abs(out[3, forehead] - p0[forehead]).max() < 0.5 * abs(dz[3])
    assert lower_lip.size > 10 and v > 0


def test_benchmark_rows():
    rows = benchmark(["figure7", "moon"], repeats=1)
    assert [r["name"] for r in rows] == ["figure7", "moon"]
    moon = rows[1]
    assert moon["nodes"] == 3198 and moon["springs"] == 9588
    assert moon["paper_s"] == 0.015
    assert moon["speedup"] == pytest.approx(0.015 / moon["median_s"])
    assert moon["ns_per_spring"] == pytest.approx(moon["median_s"] / 9588 * 1e9)
    assert rows[0]["speedup"] is None
    assert [r["name"] for r in benchmark(["moon", "moon100"], quick=True)] == ["moon"]


# ----------------------------------------------------------------------------- bad input


def _small():
    pos, springs, idx = grid(3, 3)
    return pos, springs, make_lattice(pos, springs, **MAT)


@pytest.mark.parametrize(
    "springs, kwargs, match",
    [
        ([[0, 9]], {}, "outside"),
        ([[0, -1]], {}, "outside"),
        ([[2, 2]], {}, "zero length"),
        ([[0, 1]], {"rest": [0.0]}, "rest length"),
        ([[0, 1]], {"rest": [1.0, 2.0]}, "shape"),
        ([[0.0, 1.0]], {}, "integer"),
        ([[0, 1, 2]], {}, "shape"),
        ([[0, 1]], {"alpha": 1.5}, "alpha"),
        ([[0, 1]], {"beta": 0.0}, "beta"),
        ([[0, 1]], {"d_max": -0.1}, "d_max"),
        ([[0, 1]], {"s_max": np.nan}, "s_max"),
        ([[0, 1]], {"c_max": 1.0}, "c_max"),
        ([[0, 1]], {"alpha": [0.5, 0.5]}, "alpha"),
    ],
)
def test_bad_lattice_raises(springs, kwargs, match):
    pos, _, _ = grid(3, 3)
    with pytest.raises(SolverError, match=match):
        make_lattice(pos, springs, **kwargs)


def test_bad_positions_raise():
    pos, springs, _ = grid(3, 3)
    bad = pos.copy()
    bad[4, 1] = np.nan
    with pytest.raises(SolverError, match="node 4"):
        make_lattice(bad, springs)
    bad[4, 1] = np.inf
    with pytest.raises(SolverError, match="not finite"):
        make_lattice(bad, springs)
    dup = pos.copy()
    dup[1] = dup[0]
    with pytest.raises(SolverError, match="zero length"):
        make_lattice(dup, springs)
    with pytest.raises(SolverError, match="shape"):
        make_lattice(pos[:, :2], springs)


@pytest.mark.parametrize(
    "driven, targets, constrained, match",
    [
        ([9], [[0, 0, 0]], [], "not a node"),
        ([-1], [[0, 0, 0]], [], "not a node"),
        ([0], [[np.nan, 0, 0]], [], "not finite"),
        ([0], [[np.inf, 0, 0]], [], "not finite"),
        ([0, 0], [[0, 0, 0], [1, 0, 0]], [], "driven twice"),
        ([0], [[0, 0, 0]], [0], "both driven and constrained"),
        ([0], [[0, 0, 0]], [12], "not a node"),
        ([0], [[0, 0, 0], [1, 1, 1]], [], "targets must have shape"),
        ([0], [0, 0, 0], [], "targets must have shape"),
        ([0.0], [[0, 0, 0]], [], "integer"),
        ([[0]], [[0, 0, 0]], [], "1-D"),
    ],
)
def test_bad_boundary_conditions_raise(driven, targets, constrained, match):
    _, _, lat = _small()
    with pytest.raises(SolverError, match=match):
        solve(lat, driven, targets, constrained)


@pytest.mark.parametrize(
    "driven, targets, constrained, message",
    [
        ([0, 9], [[0, 0, 0], [1, 0, 0]], [5], "driven[1] = 9 is not a node index (0..8)"),
        ([-1], [[0, 0, 0]], [5], "driven[0] = -1 is not a node index (0..8)"),
        ([0, 1], [[0, 0, 0], [0, np.nan, 0]], [5], "target 1 (node 1) is not finite"),
        ([0, 1], [[0, 0, 0], [0, 0, -np.inf]], [5], "target 1 (node 1) is not finite"),
        ([3, 3], [[0, 0, 0], [1, 0, 0]], [5], "node 3 is driven twice (driven[1])"),
        ([0, 1], [[0, 0, 0], [1, 0, 0]], [5, 1], "node 1 is both driven and constrained"),
        ([0, 1], [[0, 0, 0], [1, 0, 0]], [5, 12], "constrained[1] = 12 is not a node index (0..8)"),
        ([0, 1], [[0, 0, 0]], [5], "targets must have shape (2, 3), got (1, 3)"),
    ],
)
@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("bodies", [False, True])
def test_bad_boundary_messages_for_every_kernel(driven, targets, constrained, message, law, bodies):
    """The same one-line message whichever kernel solves (each law, one body or several,
    rotations or none), and a refused solve leaves the lattice's cached workspace and holds
    good: the next solve equals one on a fresh lattice, bit for bit."""
    pos, springs, lat = _small()
    k = len(driven)
    bad_kw = {"groups": np.arange(k)} if bodies else {}
    kw = {"groups": np.arange(2)} if bodies else {}
    move = [[0.1, 0, 0], [1.0, 0.2, 0]]
    for rot in (None, np.full((k, 3), 0.1)):
        good = solve(lat, [0, 1], move, [5], law=law, **kw)  # its holds are kept on the lattice
        with pytest.raises(SolverError) as err:
            solve(lat, driven, targets, constrained, law=law, rotations=rot, **bad_kw)
        assert str(err.value) == message
        again = solve(lat, [0, 1], move, [5], law=law, **kw)
        fresh = solve(make_lattice(pos, springs, **MAT), [0, 1], move, [5], law=law, **kw)
        for res in (again, good):
            assert np.array_equal(res.positions, fresh.positions)
            assert np.array_equal(res.level, fresh.level) and res.sweeps == fresh.sweeps


@pytest.mark.parametrize("law", LAWS)
def test_boundary_given_as_arrays_or_lists_solves_alike(law):
    """solve takes the kernel's own arrays (C-contiguous int64 indices, float64 targets)
    without converting them (its fast path) and converts every other form: lists, int32,
    strided views, Fortran-ordered or float32 targets give the same result bit for bit,
    and the boundary arrays are not modified."""
    pos, springs, lat = _small()
    d = np.array([0, 1], dtype=np.int64)
    t = np.array([[0.125, 0.0, 0.0], [1.0, 0.25, 0.0]])  # exact in float32 too
    c = np.array([5], dtype=np.int64)
    ref = solve(make_lattice(pos, springs, **MAT), d.tolist(), t.tolist(), c.tolist(), law=law)
    wide_d = np.array([[0, 7], [1, 7]], dtype=np.int64)[:, 0]  # strided (not contiguous)
    forms = [
        (d, t, c),
        (d.astype(np.int32), t, c.astype(np.int32)),
        (wide_d, np.asfortranarray(t), c),
        (d, t.astype(np.float32), c),
        (tuple(d.tolist()), t, ()),
    ]
    for dd, tt, cc in forms[:4]:
        res = solve(lat, dd, tt, cc, law=law)
        assert np.array_equal(res.positions, ref.positions)
        assert np.array_equal(res.level, ref.level) and res.sweeps == ref.sweeps
    free = solve(lat, *forms[4], law=law)  # no constrained node: a different answer
    assert np.array_equal(free.positions, solve(lat, d, t, np.zeros(0, dtype=np.int64), law=law).positions)
    assert (d == [0, 1]).all() and (c == [5]).all() and (t == [[0.125, 0, 0], [1.0, 0.25, 0]]).all()
    for dd, tt, cc, message in (
        (np.array([0, 9]), t, c, "driven[1] = 9 is not a node index (0..8)"),
        (d, t, np.array([5, 1]), "node 1 is both driven and constrained"),
        (d, t[:1], c, "targets must have shape (2, 3), got (1, 3)"),
        (d.reshape(2, 1), t, c, "driven must be a 1-D array of node indices, got shape (2, 1)"),
        (d, t, c.reshape(1, 1), "constrained must be a 1-D array of node indices, got shape (1, 1)"),
    ):
        with pytest.raises(SolverError) as err:
            solve(lat, dd, tt, cc, law=law)
        assert str(err.value) == message


def test_bad_animate_input_raises():
    _, _, lat = _small()
    with pytest.raises(SolverError, match="target_frames"):
        animate(lat, [0], np.zeros((2, 2, 3)))
    frames = np.zeros((3, 1, 3))
    frames[1, 0, 0] = np.nan
    with pytest.raises(SolverError, match=r"target_frames\[1\]"):
        animate(lat, [0], frames)
    with pytest.raises(SolverError, match="both driven"):
        animate(lat, [0], np.zeros((2, 1, 3)), [0])
    with pytest.raises(SolverError, match="sweeps"):
        solve(lat, [0], [[0, 0, 0]], sweeps=-1)
    with pytest.raises(SolverError, match="sweeps"):
        solve(lat, [0], [[0, 0, 0]], sweeps="many")


def test_empty_boundary_and_unreached_nodes():
    pos, springs, idx = grid(5, 1)
    lat = make_lattice(pos, springs, **MAT)
    res = solve(lat, [], np.zeros((0, 3)))
    assert np.array_equal(res.positions, pos) and (res.level == -1).all() and res.steps == 0
    # node 2 constrained cuts nodes 3, 4 off from the driver at node 0
    res = solve(lat, [0], pos[[0]] + [0.2, 0.1, 0], [2])
    assert res.level.tolist() == [0, 1, -2, -1, -1]
    assert np.array_equal(res.positions[2:], pos[2:])


def test_from_model_and_material_errors():
    from types import SimpleNamespace

    from craniosim.bench import format_benchmark
    from craniosim.msc import warmup
    from craniosim.simulate import model_lattice

    pos, springs, _ = grid(3, 3)
    rest = np.linalg.norm(pos[springs[:, 1]] - pos[springs[:, 0]], axis=1)
    m = len(springs)
    mats = {"alpha": np.full(m, 0.7), "beta": np.full(m, 2.0), "d_max": np.full(m, 0.2),
            "s_max": np.full(m, 0.25), "c_max": np.full(m, 0.2)}
    model_type = type("Model", (SimpleNamespace,), {"__hash__": object.__hash__})  # cacheable like a TissueModel
    model = model_type(nodes=pos, springs=springs, spring_rest=rest, spring_material_arrays=lambda: mats)
    lat = model_lattice(model)
    assert np.array_equal(lat.rest, make_lattice(pos, springs).rest)  # snapped to geometry
    assert lat.alpha.tolist() == [0.7] * m and lat._mtab.shape == (1, 5)
    with pytest.raises(SolverError, match="alpha"):
        lat.with_materials(alpha=-0.1)
    with pytest.raises(SolverError, match="shape"):
        lat.with_materials(beta=np.ones(m + 1))
    # per-spring materials: two distinct rows in the material table
    two = lat.with_materials(alpha=np.where(np.arange(m) % 2 == 0, 0.2, 0.9))
    assert two._mtab.shape == (2, 5)
    assert warmup() > 0.0
    rows = benchmark(["figure7"], repeats=1)
    table = format_benchmark(rows)
    assert "figure7" in table and len(table.splitlines()) == 3


def test_non_numeric_input_raises():
    pos, springs, lat = _small()
    with pytest.raises(SolverError, match="alpha must be numeric"):
        make_lattice(pos, springs, alpha="stiff")
    with pytest.raises(SolverError, match="positions must be numeric"):
        make_lattice([[0, 0, 0], [1, 0]], [[0, 1]])
    with pytest.raises(SolverError, match="targets must be numeric"):
        solve(lat, [0], [["a", 0, 0]])


def _reference_msc(pos, springs, mat, driven, targets, constrained, sweeps, law="paper"):
    """A direct, slow transcription of the algorithm in the msc module docstring."""
    n = len(pos)
    rest = np.linalg.norm(pos[springs[:, 1]] - pos[springs[:, 0]], axis=1)
    mat = {k: np.broadcast_to(np.asarray(v, dtype=float), rest.shape) for k, v in mat.items()}
    adj = [[] for _ in range(n)]
    for e, (i, j) in enumerate(springs):
        adj[i].append((j, e))
        adj[j].append((i, e))
    lo, hi = rest * (1 - mat["c_max"]), rest * (1 + mat["s_max"])
    level = np.full(n, -1)
    level[constrained] = -2
    level[driven] = 0
    disp = np.zeros((n, 3))
    disp[driven] = targets - pos[driven]
    def hold_wave(seeds):  # consistent law: shortest distance (along the springs) to the seeds
        import heapq

        dist = np.full(n, np.inf)
        heap = [(0.0, int(c)) for c in set(int(c) for c in seeds)]
        for _, c in heap:
            dist[c] = 0.0
        heapq.heapify(heap)
        while heap:  # Dijkstra
            x, a = heapq.heappop(heap)
            if x > dist[a]:
                continue
            for t, e in adj[a]:
                if x + rest[e] < dist[t]:
                    dist[t] = x + rest[e]
                    heapq.heappush(heap, (dist[t], t))
        return dist

    hold = hold_wave(np.asarray(constrained, dtype=int))  # to the nearest constrained node
    own = hold_wave(np.asarray(driven, dtype=int))  # to the nearest driven node (the own bone)
    wave, k = list(driven), 0
    while True:
        new = sorted({t for a in wave for t, _ in adj[a] if level[t] == -1})
        if not new:
            return pos + disp, level
        level[new] = k + 1
        for s in new:
            props, weights = [], []
            for t, e in adj[s]:
                if level[t] == -2:  # an anchoring constrained node: "stay at rest"
                    props.append(np.zeros(3))
                    weights.append(1.0 / rest[e])
                    continue
                if level[t] != k:
                    continue
                r = rest[e]
                u = pos[s] - pos[t]
                oma = 1 - mat["alpha"][e]
                if law == "consistent":  # rule 2: the length the holder holds
                    toward = min(r, hold[t] - hold[s]) if own[t] > 0 else 0.0
                    held = max(toward, r * min(1.0, own[s] / hold[s]))
                    oma *= min(1.0, held / hold[s]) if np.isfinite(hold[s]) else 0.0
                w = u - oma * disp[t]
                dr = np.linalg.norm(w) - r
                de = mat["d_max"][e] * r * (1 - np.exp(-mat["beta"][e] * abs(dr) / r))
                if law == "consistent":
                    de = min(de, abs(dr))
                length = np.clip(r + np.sign(dr) * de, lo[e], hi[e])
                props.append(disp[t] + w * length / np.linalg.norm(w) - u)
                weights.append(1.0 / r)
            if law == "consistent":
                disp[s] = np.average(props, axis=0, weights=weights)
            else:
                disp[s] = np.mean(props, axis=0)
        e_prev = np.inf
        for _ in range(sweeps):
            corr = {}
            e_now = 0.0  # rule 7: the squared excess of the violating springs
            for s in new:
                cs, moves = [], False
                for t, e in adj[s]:
                    if level[t] == k + 1:
                        share = 0.5
                    elif level[t] == -2 or 0 <= level[t] <= k:
                        share = 1.0
                    else:
                        continue
                    vec = (pos[s] + disp[s]) - (pos[t] + disp[t])
                    ln = np.linalg.norm(vec)
                    tol = LIMIT_TOL * rest[e]
                    if lo[e] - tol <= ln <= hi[e] + tol:
                        if law == "consistent" and not lo[e] + tol < ln < hi[e] - tol:
                            cs.append(np.zeros(3))  # rule 7: at a limit, counted with 0
                        continue
                    target = hi[e] if ln > hi[e] else lo[e]
                    cs.append(-share * (ln - target) * vec / ln)
                    moves = True
                    e_now += (ln - target) ** 2
                if moves:
                    corr[s] = np.mean(cs, axis=0)
            if not corr:
                break
            if law == "consistent":  # rule 7: the sweeps end when the excess stalls
                if np.isfinite(e_prev) and abs(e_prev - e_now) <= STALL * e_prev:
                    break
                e_prev = e_now
            for s, c in corr.items():
                disp[s] += c
        wave, k = new, k + 1


def test_kernel_matches_a_direct_transcription_of_the_algorithm():
    pos, springs, idx = grid(7, 6, 2)
    driven = idx[0].ravel()
    constrained = idx[-1, :3].ravel()
    targets = pos[driven] + [1.5, 2.5, 0.5]  # a shear the springs cannot fully take
    for law in LAWS:
        for sweeps in (3, 100):
            res = solve(make_lattice(pos, springs, **MAT), driven, targets, constrained,
                        sweeps=sweeps, law=law)
            assert res.sweeps > 3  # corrections conflict: several sweeps in some steps
            ref_pos, ref_level = _reference_msc(pos, springs, MAT, driven, targets,
                                                constrained, sweeps, law)
            assert np.array_equal(res.level, ref_level)
            np.testing.assert_allclose(res.positions, ref_pos, rtol=0, atol=1e-10)
    # per-spring materials (a few distinct ones, shuffled over the springs)
    rng = np.random.default_rng(3)
    m = len(springs)
    per = {"alpha": rng.choice([0.0, 0.4, 0.8, 1.0], m), "beta": rng.choice([1.0, 5.0], m),
           "d_max": rng.choice([0.1, 0.3], m), "s_max": rng.choice([0.2, 0.4], m),
           "c_max": rng.choice([0.1, 0.3], m)}
    lat = make_lattice(pos, springs, **per)
    assert 2 < lat._mtab.shape[0] <= 64
    for law in LAWS:
        res = solve(lat, driven, targets, constrained, law=law)
        ref_pos, _ = _reference_msc(pos, springs, per, driven, targets, constrained,
                                    LAW_SWEEPS[law], law)
        np.testing.assert_allclose(res.positions, ref_pos, rtol=0, atol=1e-10)
        again = make_lattice(pos, springs).with_materials(**per)
        assert np.array_equal(solve(again, driven, targets, constrained, law=law).positions,
                              res.positions)


def test_constrained_nodes_anchor_their_neighbours():
    """With anchor (the default) each constrained neighbour adds the proposal "stay at
    rest", so tissue next to fixed bone moves less than without it."""
    pos, springs, idx = grid(8, 4, 2)
    driven = idx[0].ravel()
    constrained = idx[-1].ravel()
    targets = pos[driven] + [0.0, 1.0, 0.0]
    lat = make_lattice(pos, springs, **MAT)
    held = solve(lat, driven, targets, constrained, law="paper")
    loose = solve(lat, driven, targets, constrained, anchor=False, law="paper")
    near = idx[-2].ravel()  # the column next to the constrained one
    d_held = np.linalg.norm(held.displacement[near], axis=1)
    d_loose = np.linalg.norm(loose.displacement[near], axis=1)
    assert np.all(d_held < d_loose)
    # nodes with no constrained neighbour are placed by the same rule either way
    first = idx[1].ravel()
    np.testing.assert_array_equal(held.displacement[first], loose.displacement[first])
    assert np.abs(held.displacement[constrained]).max() == 0.0


def test_docstring_examples_run():
    import doctest

    from craniosim import msc

    out = doctest.testmod(msc, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert out.attempted >= 8
    assert out.failed == 0


def test_lazy_results_equal_a_direct_computation(face):
    res = solve(face.lattice, face.driven, face.targets, face.constrained)
    lat = face.lattice
    # displacement: the kernel's own numbers, positions = rest + displacement exactly
    assert np.array_equal(lat.positions + res.displacement, res.positions)
    length = np.linalg.norm(res.positions[lat.springs[:, 1]] - res.positions[lat.springs[:, 0]], axis=1)
    np.testing.assert_allclose(res.strain, length / lat.rest - 1.0, rtol=0, atol=1e-12)
    assert res.strain is res.strain  # computed once
    # a solve that leaves springs outside their limits names exactly those
    ex = lattices.figure7(move=(6.0, 0.0, 0.0))
    over = solve(ex.lattice, ex.driven, ex.targets, ex.constrained)
    ok = _within_limits(ex.lattice, over)
    assert over.violated.tolist() == np.flatnonzero(~ok).tolist()
    # results of earlier solves are not overwritten by later ones (no shared workspace)
    again = solve(face.lattice, face.driven, face.targets * 0 + lat.positions[face.driven],
                  face.constrained)
    assert np.array_equal(again.positions, lat.positions)
    assert np.abs(res.displacement).max() > 4.0


def test_skipped_limit_checks_change_nothing():  # noqa: D103
    """The kernel skips the limit check of a node that provably cannot violate a limit;
    with limits so wide that every check is skipped, and so tight that none is, the
    result equals the slow transcription of the algorithm."""
    pos, springs, idx = grid(7, 6, 2)
    driven = idx[0].ravel()
    constrained = idx[-1, :3].ravel()
    targets = pos[driven] + [0.6, 0.9, 0.3]
    for limits in (0.05, 0.3, 0.9):
        mat = {**MAT, "s_max": limits, "c_max": min(limits, 0.9)}
        res = solve(make_lattice(pos, springs, **mat), driven, targets, constrained, law="paper")
        ref_pos, _ = _reference_msc(pos, springs, mat, driven, targets, constrained, 100)
        np.testing.assert_allclose(res.positions, ref_pos, rtol=0, atol=1e-10)


def _check_every_spring(lat):
    """The same lattice with the limit-check skip test disabled (every check runs)."""
    import dataclasses

    return dataclasses.replace(lat, _gap=np.full(lat.n_nodes, -np.inf), _scratch={})


@pytest.mark.parametrize("law", LAWS)
def test_skip_test_is_bit_identical_to_checking_every_spring(face, moon, law):
    """The skip test only leaves out checks that cannot fail: bit-identical results to
    testing every spring, on the examples, a mouth opening (a rotation; also with the
    rotations given, rule 4), two bodies (rule 5), and a pre-stressed
    lattice whose springs across the wavefront start outside their limits (given rest
    lengths; the skip test once measured room from the rest length and missed them)."""
    cases = [(face.lattice, face.driven, face.targets, face.constrained),
             (moon.lattice, moon.driven, moon.targets, moon.constrained)]
    frames = lattices.mouth_opening_frames(face, [12.0])
    cases.append((face.lattice, face.driven, frames[0], face.constrained))
    pos, springs, idx = grid(7, 6, 2)
    geo = np.linalg.norm(pos[springs[:, 0]] - pos[springs[:, 1]], axis=1)
    across = pos[springs[:, 0], 0] == pos[springs[:, 1], 0]  # springs within a wavefront
    for scale in (0.6, 1.5):  # those start 67 % stretched or 33 % compressed
        lat = make_lattice(pos, springs, rest=np.where(across, geo * scale, geo), **MAT)
        cases.append((lat, idx[0].ravel(), pos[idx[0].ravel()] + [0.01, 0.0, 0.0],
                      idx[-1, :3].ravel()))
    cases = [case + ({},) for case in cases]
    k = face.driven.size  # rule 4's kernel (rotating drivers) and rule 5 (two bodies)
    cases.append((face.lattice, face.driven, frames[0], face.constrained,
                  {"rotations": np.tile([np.radians(12.0), 0.0, 0.0], (k, 1))}))
    cases.append((face.lattice, face.driven, face.targets, face.constrained, {"groups": np.arange(k) % 2}))
    for lat, d, t, c, kw in cases:
        fast = solve(lat, d, t, c, law=law, **kw)
        slow = solve(_check_every_spring(lat), d, t, c, law=law, **kw)
        assert np.array_equal(fast.positions, slow.positions)
        assert np.array_equal(fast.level, slow.level)
        assert (fast.steps, fast.sweeps) == (slow.steps, slow.sweeps)


def test_hold_distances_kept_per_constrained_set(face):
    """The consistent law's hold distances are kept for the last constrained set: solving
    with other constrained nodes, then the first ones again, equals solves on fresh
    lattices, bit for bit."""
    ex = face
    sets = [ex.constrained, ex.constrained[: len(ex.constrained) // 3], ex.constrained]
    lat = ex.lattice.with_materials()  # own caches
    for c in sets:
        got = solve(lat, ex.driven, ex.targets, c, law="consistent")
        fresh = solve(ex.lattice.with_materials(), ex.driven, ex.targets, c, law="consistent")
        assert np.array_equal(got.positions, fresh.positions)
    # a changed set changes the answer (the cache is not stale)
    a = solve(lat, ex.driven, ex.targets, sets[1]).positions
    b = solve(lat, ex.driven, ex.targets, sets[0]).positions
    assert not np.array_equal(a, b)


# ----------------------------------------------------------------------------- the consistent law

#: The default superficial material (alpha 0.2, beta 5, d_max 0.3): beta d_max (1 - alpha)
#: = 1.2 > 1, so the paper's rule deforms a spring by more than the imposed change.
SOFT = {"alpha": 0.2, "beta": 5.0, "d_max": 0.3, "s_max": 0.4, "c_max": 0.3}


def chain(n: int, length: float = 4.0):
    """A straight chain of ``n`` equal springs along x of total ``length`` mm."""
    x = np.linspace(0.0, length, n + 1)
    return np.stack([x, 0 * x, 0 * x], 1), np.stack([np.arange(n), np.arange(1, n + 1)], 1)


@pytest.mark.parametrize("move", [[0.0, 1.0, 0.0], [0.8, 0.0, 0.0], [-0.8, 0.0, 0.0],
                                  [0.3, -0.6, 0.9]])
def test_consistent_free_chain_moves_as_a_rigid_body(move):
    """Nothing holds a free chain: pushed, pulled or moved sideways at one end it moves
    1:1 whatever its number of springs (the paper's rule: 0.19, 0.04, 0.002 sideways)."""
    paper = []
    for n in (1, 2, 4, 8):
        pos, sp = chain(n)
        lat = make_lattice(pos, sp, **SOFT)
        res = solve(lat, [0], pos[[0]] + move, law="consistent")
        np.testing.assert_allclose(res.displacement, np.broadcast_to(move, pos.shape), atol=1e-12)
        assert res.violated.size == 0
        paper.append(solve(lat, [0], pos[[0]] + move, law="paper").displacement[-1])
    if move == [0.0, 1.0, 0.0]:
        assert [round(p[1], 2) for p in paper] == [0.19, 0.04, 0.0, 0.0]


def test_consistent_rigid_block_moves_one_to_one():
    pos, springs, idx = grid(6, 5, 3)
    move = np.array([1.5, -0.7, 2.25])
    d = int(idx[2, 1, 0])
    for mat in ({**MAT, "alpha": 1.0}, SOFT):  # rigid material; soft but free: a rigid body
        res = solve(make_lattice(pos, springs, **mat), [d], pos[[d]] + move, law="consistent")
        np.testing.assert_allclose(res.displacement, np.broadcast_to(move, pos.shape), atol=1e-9)
        assert res.violated.size == 0
    # a rigid layer on bone moved as a whole (every bottom node driven) follows it 1:1
    bottom = idx[:, :, 0].ravel()
    res = solve(make_lattice(pos, springs, **{**MAT, "alpha": 1.0}), bottom, pos[bottom] + move,
                law="consistent")
    np.testing.assert_allclose(res.displacement, np.broadcast_to(move, pos.shape), atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_consistent_law_never_overshoots(sign):
    """Pushed (or pulled) along a chain whose far end is fixed, no node moves against the
    push or past it; the paper's rule (def up to 1.2 |dr|) moves the first free node back."""
    pos, sp = chain(4)
    lat = make_lattice(pos, sp, **SOFT)
    # a small push: def = 0.3 (1 - exp(-5 * 0.04)) = 0.054 > |dr| = 0.8 * 0.05
    paper = solve(lat, [0], pos[[0]] + [sign * 0.05, 0, 0], [4], law="paper")
    assert sign * paper.displacement[1, 0] < -0.004  # the overshoot the law removes
    for push in (sign * 0.05, sign * 0.6):
        res = solve(lat, [0], pos[[0]] + [push, 0, 0], [4], law="consistent")
        along = sign * res.displacement[:, 0]
        assert (along >= 0.0).all() and (along <= abs(push) + 1e-12).all()
        assert (np.diff(along) <= 1e-12).all() and along[1] > 0.1 * abs(push)
    push = sign * 0.6
    # sideways, and on a 2-D lattice: never against the move
    res = solve(lat, [0], pos[[0]] + [0, sign, 0], [4], law="consistent")
    assert (sign * res.displacement[:, 1] >= 0.0).all()
    g, springs, idx = grid(8, 4)
    glat = make_lattice(g, springs, **SOFT)
    d, c = idx[0].ravel(), idx[-1].ravel()
    res = solve(glat, d, g[d] + [push, 0.0, 0.0], c, law="consistent")
    assert (sign * res.displacement[:, 0] >= -1e-12).all()
    assert (sign * res.displacement[:, 0] <= abs(push) + 1e-12).all()


def test_consistent_law_converges_under_refinement():
    """A chain fixed at its far end and moved sideways at the other: the displacement at
    its midpoint converges to the continuum profile ((L - x) / L)^(1 - alpha)
    as the chain is cut into more springs; the paper's rule goes to 0 instead."""
    mids, paper = [], []
    for n in (4, 8, 16, 32, 64):
        pos, sp = chain(n)
        lat = make_lattice(pos, sp, **SOFT)
        mids.append(solve(lat, [0], pos[[0]] + [0, 0.2, 0], [n], law="consistent").displacement[n // 2, 1] / 0.2)
        paper.append(solve(lat, [0], pos[[0]] + [0, 0.2, 0], [n], law="paper").displacement[n // 2, 1] / 0.2)
    err = np.abs(np.array(mids) - 0.5 ** 0.8)
    assert (np.diff(err) < 0).all() and err[-1] < 0.001
    # the first spring off the moved end is held by its share own / hold (rule 2): from 4
    # springs on the midpoint is within 0.0015 of the continuum, and it still converges
    assert err[1] < 0.0015 and err[-1] < 0.5 * err[1]
    assert paper[-1] < 1e-6


@pytest.mark.parametrize("move", [[0.0, -0.6, 0.0], [0.6, 0.0, 0.0], [0.4, 0.4, 0.0]])
def test_consistent_layer_over_a_moved_bone_follows_it(move):
    """A 3 mm tissue layer (3 springs deep) on a 40 mm bone plate, its first 9 mm fixed and
    the rest moved rigidly (pushed in, sideways, obliquely): the skin over the moved bone
    follows it nearly 1:1 away from the fixed part (rule 2: S's share own / hold; before,
    every spring of the column lost (1 - alpha) r / hold: 0.77 at 10 mm and 0.91 at 30 mm
    from the fixed bone), and the move still fades over the fixed bone."""
    pos, springs, idx = grid(41, 4, 1)
    bottom = idx[:, 0, 0]
    m = np.array(move)
    res = solve(make_lattice(pos, springs, **SOFT), bottom[10:], pos[bottom[10:]] + m, bottom[:10],
                law="consistent")
    share = res.displacement[idx[:, -1, 0]] @ m / (m @ m)
    assert share[30] > 0.97 and share[40] > 0.99  # 20 and 30 mm from the fixed bone
    assert share[20] > 0.93  # 10 mm
    assert share[5] < 0.01 and 0.1 < share[10] < 0.5  # over the fixed bone; at its edge
    assert (np.diff(share) > -1e-9).all()  # no overshoot, no dip: monotone from fixed to moved
    assert (share <= 1.0 + 1e-9).all()


def _strip(h: float, width: float = 4.0, height: float = 2.0):
    """A planar strip (width x height mm) gridded at spacing h, both cell diagonals."""
    nx, ny = int(round(width / h)) + 1, int(round(height / h)) + 1
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    idx = ix * ny + iy
    pos = np.stack([ix * h, iy * h, 0 * ix], -1).reshape(-1, 3).astype(float)
    pairs = [(idx[:-1], idx[1:]), (idx[:, :-1], idx[:, 1:]), (idx[:-1, :-1], idx[1:, 1:]),
             (idx[1:, :-1], idx[:-1, 1:])]
    springs = np.concatenate([np.stack([a.ravel(), b.ravel()], 1) for a, b in pairs])
    return pos, springs, idx


def test_consistent_law_converges_on_a_refined_lattice():
    """The Figure 7 set-up (left edge fixed, right edge moved) on a strip gridded at 1, 1/2,
    1/4 and 1/8 mm: the displacement at the strip's centre converges."""
    centre = []
    for h in (1.0, 0.5, 0.25, 0.125):
        pos, springs, idx = _strip(h)
        d, c = idx[-1].ravel(), idx[0].ravel()
        res = solve(make_lattice(pos, springs, **SOFT), d, pos[d] + [0, 0.3, 0], c,
                    law="consistent")
        i = int(np.argmin(np.linalg.norm(pos - [2.0, 1.0, 0.0], axis=1)))
        centre.append(res.displacement[i, 1] / 0.3)
        assert res.violated.size == 0
    step = np.abs(np.diff(centre))
    assert (step[1:] < 0.6 * step[:-1]).all() and step[-1] < 0.02
    assert 0.4 < centre[-1] < 0.6


def test_paper_law_is_unchanged_and_bad_law_raises(face):
    """``law="paper"`` is the paper's literal rule: it equals the transcription above and
    the Phase-A kernel (benchmarks/msc_snapshot.py compares it bit for bit)."""
    a = solve(face.lattice, face.driven, face.targets, face.constrained, law="paper")
    b = animate(face.lattice, face.driven, face.targets[None], face.constrained, law="paper")
    assert np.array_equal(a.positions, b[0])
    with pytest.raises(SolverError, match="law must be one of"):
        solve(face.lattice, face.driven, face.targets, face.constrained, law="clinic")


def test_rotations_turn_a_free_body_rigidly():
    """Consistent law, rule 4: a free lattice whose driven node turns with a rotation moves
    as a rigid body (every spring keeps its length, positions are the rotated ones); zero
    rotations equal none bit for bit, and the paper's law ignores rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    pos = rng.uniform(-10, 10, size=(30, 3))
    from scipy.spatial import Delaunay

    tets = Delaunay(pos).simplices
    springs = np.unique(np.sort(np.concatenate([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]), axis=1), axis=0)
    lat = make_lattice(pos, springs, alpha=0.3, beta=2.0, d_max=0.3, s_max=0.3, c_max=0.3)
    rv = np.array([0.0, 0.0, np.radians(20.0)])
    R = Rotation.from_rotvec(rv).as_matrix()
    centre = np.array([5.0, -3.0, 2.0])
    moved = (pos - centre) @ R.T + centre
    res = solve(lat, [0], moved[[0]], rotations=[rv])
    np.testing.assert_allclose(res.positions, moved, atol=1e-9)
    assert res.violated.size == 0
    plain = solve(lat, [0], [pos[0] + 1.0])
    zero = solve(lat, [0], [pos[0] + 1.0], rotations=np.zeros((1, 3)))
    assert np.array_equal(plain.positions, zero.positions)
    p1 = solve(lat, [0], moved[[0]], law="paper")
    p2 = solve(lat, [0], moved[[0]], law="paper", rotations=[rv])
    assert np.array_equal(p1.positions, p2.positions)



def test_a_still_driver_turns_nothing_in_rule_4s_kernel():
    """Rule 4's kernel solves a driver with a zero rotation with the translation's
    arithmetic, bit for bit (so a solve whose rotations are all zero may run the
    translation kernel): two copies of a soft block, one driven with rotation zero and one
    turned; the first copy's answer equals the translation solve's."""
    pos, springs, idx = grid(6, 4, 3)
    n = pos.shape[0]
    pos2 = np.concatenate([pos, pos + [40.0, 0, 0]])
    lat = make_lattice(pos2, np.concatenate([springs, springs + n]), **SOFT)
    drv = np.array([int(idx[0, 0, 0]), int(idx[0, 0, 0]) + n])
    tgt = pos2[drv] + [[0.5, 0.3, 0.2], [0.5, 0.3, 0.2]]
    con = np.array([int(idx[-1, -1, -1]), int(idx[-1, -1, -1]) + n])
    turned = solve(lat, drv, tgt, con, rotations=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.2]])
    plain = solve(lat, drv, tgt, con)
    assert np.array_equal(turned.positions[:n], plain.positions[:n])
    assert not np.array_equal(turned.positions[n:], plain.positions[n:])
    zero = solve(lat, drv, tgt, con, rotations=np.zeros((2, 3)))
    assert np.array_equal(zero.positions, plain.positions)


# ----------------------------------------------------------------------------- rule 5: bodies


def _two_bodies():
    """A 10 x 4 x 3 block (soft, 1 mm grid): its bottom layer split into two bodies at x = 0
    (left: body 0, right: body 1), one constrained node at the far top corner."""
    pos, springs, idx = grid(10, 4, 3)
    lat = make_lattice(pos, springs, **SOFT)
    bottom = idx[:, :, 0].ravel()
    body = np.where(pos[bottom, 0] < 0, 0, 1)
    return lat, pos, bottom, body, np.array([int(idx[-1, -1, -1])])


def test_one_body_is_the_law_without_bodies(face):
    """Every driven node of one body (whatever its number) is the consistent law without
    ``groups``, bit for bit; the paper's law ignores the bodies."""
    ex = face
    plain = solve(ex.lattice, ex.driven, ex.targets, ex.constrained)
    one = solve(ex.lattice, ex.driven, ex.targets, ex.constrained, groups=np.full(ex.driven.size, 7))
    assert np.array_equal(plain.positions, one.positions) and np.array_equal(plain.level, one.level)
    two = np.arange(ex.driven.size) % 2
    paper = solve(ex.lattice, ex.driven, ex.targets, ex.constrained, law="paper")
    assert np.array_equal(paper.positions,
                          solve(ex.lattice, ex.driven, ex.targets, ex.constrained, law="paper", groups=two).positions)
    with pytest.raises(SolverError, match="groups must have shape"):
        solve(ex.lattice, ex.driven, ex.targets, ex.constrained, groups=two[:-1])


def test_bodies_moved_alike_are_one_body():
    """Two bodies translated alike hold nothing of each other: the answer is that of one
    body, bit for bit (the fixed node still holds)."""
    lat, pos, bottom, body, fixed = _two_bodies()
    move = np.array([0.4, -1.0, 0.3])
    one = solve(lat, bottom, pos[bottom] + move, fixed)
    two = solve(lat, bottom, pos[bottom] + move, fixed, groups=body)
    assert np.array_equal(one.positions, two.positions)
    free = solve(lat, bottom, pos[bottom] + move, groups=body)  # and nothing fixed: a rigid body
    np.testing.assert_allclose(free.displacement, np.broadcast_to(move, pos.shape), atol=1e-12)


def test_a_body_at_rest_holds_the_tissue_over_a_moved_one():
    """Body 0 moved, body 1 at rest: the tissue over body 0 fades toward body 1 (it moves
    less than with both in one body, most near the split), the tissue over body 1 stays
    where its bone keeps it, and the answer is continuous as body 1 starts to move."""
    lat, pos, bottom, body, fixed = _two_bodies()
    move = np.where(body[:, None] == 0, [[0.0, -1.0, 0.0]], 0.0)
    held = solve(lat, bottom, pos[bottom] + move, fixed, groups=body).displacement
    one = solve(lat, bottom, pos[bottom] + move, fixed).displacement
    top = (pos[:, 2] == 2) & (pos[:, 1] == 1)
    left_near = top & (pos[:, 0] == -0.5)
    left_far = top & (pos[:, 0] == -4.5)
    assert np.linalg.norm(held[left_near], axis=1).max() < np.linalg.norm(one[left_near], axis=1).min() - 0.05
    assert np.linalg.norm(held[left_near], axis=1).max() < np.linalg.norm(held[left_far], axis=1).min()
    for eps in (1e-3, 1e-2):
        nudged = move + np.where(body[:, None] == 1, [[eps, 0.0, 0.0]], 0.0)
        moved = solve(lat, bottom, pos[bottom] + nudged, fixed, groups=body).displacement
        assert np.abs(moved - held).max() <= 5 * eps


# --- rule 5 read from the bodies' harmonic measures (benchmarks/hold_rules.py: measured, not taken)

def _load_hold_rules():
    from scripts import load_script

    return load_script("hold_rules")


HOLD_RULES = _load_hold_rules()


def test_harmonic_measures_of_a_chain_are_linear_in_the_rest_length():
    """On a chain of unequal springs the harmonic measure of the body at one end falls
    linearly with the distance along the springs (the springs in series, each of
    conductance ``1 / rest``), the measures sum to 1, and a node in tissue without bone
    keeps 0."""
    z = np.array([0.0, 1.0, 3.0, 3.5, 6.0, 10.0, 20.0, 21.0])
    pos = np.c_[np.zeros(8), np.zeros(8), z]
    lat = make_lattice(pos, [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [6, 7]], **SOFT)
    r = lat._node_rank
    h = HOLD_RULES.harmonic_measures(lat, r[[0, 5]], np.array([0, 1]), 2, np.zeros(0, dtype=np.int64))[r]
    np.testing.assert_allclose(h[:6, 1], z[:6] / 10.0, atol=1e-12)
    np.testing.assert_allclose(h[:6].sum(axis=1), 1.0, atol=1e-12)
    assert np.array_equal(h[6:], np.zeros((2, 3)))


@pytest.mark.parametrize("rule", ["harmonic", "harmonic-bodies", "ratio-bodies"])
def test_harmonic_holds_are_the_nearest_holds_on_a_chain(rule):
    """On a 1-D chain from a moved body to a still one, every harmonic hold rule reads
    the distance to the still body (``own (1 - h) / h = hold``), so the answer is rule 5's
    with the nearest node's distance; a moved node pulled sideways, unequal springs."""
    z = np.array([0.0, 1.0, 2.5, 3.0, 5.0, 7.0, 7.5, 9.0])
    pos = np.c_[np.zeros(8), np.zeros(8), z]
    lat = make_lattice(pos, np.c_[np.arange(7), np.arange(1, 8)], **SOFT)
    driven = np.array([0, 7])
    targets = pos[driven] + [[0.0, 0.6, 0.0], [0.0, 0.0, 0.0]]
    near = solve(lat, driven, targets, groups=np.array([0, 1]))
    with HOLD_RULES.hold_rule(rule):
        harm = solve(lat, driven, targets, groups=np.array([0, 1]))
    np.testing.assert_allclose(harm.displacement, near.displacement, atol=1e-9)
    assert near.displacement[3, 1] > 0.05  # the chain is held, not rigid


def _three_bodies():
    """A 13 x 3 x 3 block (soft, 1 mm grid): its bottom layer split into a middle body 0
    (|x| < 2) and two still bodies at the ends, 1 (x < -2) and 2 (x > 2), mirror images."""
    pos, springs, idx = grid(13, 3, 3)
    lat = make_lattice(pos, springs, **SOFT)
    bottom = idx[:, :, 0].ravel()
    x = pos[bottom, 0]
    body = np.where(np.abs(x) < 2, 0, np.where(x < 0, 1, 2))
    return lat, pos, bottom, body


def test_two_still_bodies_mirrored_hold_alike_under_the_harmonic_rule():
    """Two still bodies, mirror images about the moved one's middle: their harmonic
    measures are mirror images, at the middle they hold from the same distance, and the
    skin moves symmetrically (a move along y, which the mirror x -> -x keeps)."""
    lat, pos, bottom, body = _three_bodies()
    r = lat._node_rank
    h = HOLD_RULES.harmonic_measures(lat, r[bottom], body, 3, np.zeros(0, dtype=np.int64))[r]
    key = np.round(pos, 6)
    order = {tuple(k): i for i, k in enumerate(key)}
    mirror = np.array([order[(-k[0], k[1], k[2])] for k in key])
    np.testing.assert_allclose(h[:, 1], h[mirror, 2], atol=1e-12)
    import craniosim.msc as msc

    with HOLD_RULES.hold_rule("harmonic"):
        hold, _ = msc._hold_for(lat, bottom, np.zeros(0, dtype=np.int64), body)
        mid = np.flatnonzero((pos[:, 0] == 0) & (pos[:, 2] > 0))
        hh = hold[:4 * pos.shape[0]].reshape(-1, 4)[r[mid]]
        np.testing.assert_allclose(hh[:, 1], hh[:, 2], rtol=1e-12)
        move = np.where(body[:, None] == 0, [[0.0, 0.8, 0.0]], 0.0)
        d = solve(lat, bottom, pos[bottom] + move, groups=body).displacement
    np.testing.assert_allclose(d, d[mirror], atol=1e-9)
    assert d[mid][:, 1].min() > 0.1 and d[mid][:, 1].max() < 0.8  # held by both, not rigid


def test_the_harmonic_rule_is_continuous_in_a_still_body_s_move():
    """A body at rest starting to move changes the harmonic rule's answer by O(eps): the
    measures depend only on the boundary pattern, the shares on the moves continuously."""
    lat, pos, bottom, body, fixed = _two_bodies()
    move = np.where(body[:, None] == 0, [[0.0, -1.0, 0.0]], 0.0)
    with HOLD_RULES.hold_rule("harmonic"):
        held = solve(lat, bottom, pos[bottom] + move, fixed, groups=body).displacement
    assert not np.allclose(held, solve(lat, bottom, pos[bottom] + move, fixed, groups=body).displacement)
    with HOLD_RULES.hold_rule("harmonic"):
        for eps in (1e-3, 1e-2):
            nudged = move + np.where(body[:, None] == 1, [[eps, 0.0, 0.0]], 0.0)
            moved = solve(lat, bottom, pos[bottom] + nudged, fixed, groups=body).displacement
            assert np.abs(moved - held).max() <= 5 * eps


# ----------------------------------------------------------------------------- rule 6: the cut


def _cut_slab(monkeypatch, move, width):
    """A 16 x 3 x 5 slab (soft, 1 mm grid, 4 mm deep) on two bodies split at x = 0: body 0
    (x < 0) moved by ``move``, body 1 at rest, nothing constrained; rule 6's width
    ``width`` (a new lattice, so the weights are computed again)."""
    import craniosim.msc as msc

    monkeypatch.setattr(msc, "CUT_WIDTH", width)
    pos, springs, idx = grid(16, 3, 5)
    lat = make_lattice(pos, springs, **SOFT)
    bottom = idx[:, :, 0].ravel()
    body = np.where(pos[bottom, 0] < 0, 0, 1)
    mv = np.where(body[:, None] == 0, [move], 0.0)
    return pos, solve(lat, bottom, pos[bottom] + mv, groups=body).displacement


@pytest.mark.parametrize("move", [[0.0, 0.5, 0.0], [0.5, 0.0, 0.0]])
def test_a_cut_pulls_back_the_layer_over_the_moved_body_by_the_strip_profile(monkeypatch, move):
    """Moved along the layer, the skin over body 0 takes on body 1's rest by the strip
    profile ``lam = (2 / pi) atan(exp(-pi x / (2 W z)))`` (``x`` how much farther body 1's
    bone is along the springs, ``z = 4`` mm the depth): the answer without rule 6 times
    ``1 - lam``, exactly in the linear range (the offsets do not compound up the columns),
    1/2 at the cut and fading with the distance from it; the tissue over the still body
    away from the cut does not change (only a body that moves less holds)."""
    import craniosim.msc as msc

    pos, six = _cut_slab(monkeypatch, move, msc.CUT_WIDTH)
    _, five = _cut_slab(monkeypatch, move, 1e-12)  # rule 6's weights vanish
    top = (pos[:, 2] == 4) & (pos[:, 0] < -1)  # the columns the cut's column does not mix
    x = -pos[top, 0] + 0.5  # along the springs: to x = +0.5, then 4 mm down like the own bone
    lam = (2.0 / np.pi) * np.arctan(np.exp(-np.pi * x / (2.0 * 2.0 * 4.0)))
    np.testing.assert_allclose(six[top], five[top] * (1.0 - lam)[:, None], atol=1e-9)
    assert lam.max() > 0.37 and lam.min() < 0.14  # near 1/2 by the cut, fading away from it
    at_cut = (pos[:, 2] == 4) & (pos[:, 0] == -0.5)
    assert np.linalg.norm(six[at_cut], axis=1).max() < 0.7 * np.linalg.norm(five[at_cut], axis=1).min()
    still = pos[:, 0] >= 2
    assert np.array_equal(six[still], five[still])


def test_a_push_along_the_columns_is_not_pulled_back(monkeypatch):
    """Moved along its columns (a push through the layer, the genioplasty's advancement at
    the chin), the tissue over body 0 is as without rule 6, bit for bit: only the move
    across a node's column takes on the still body's rest."""
    import craniosim.msc as msc

    _, six = _cut_slab(monkeypatch, [0.0, 0.0, 0.5], msc.CUT_WIDTH)
    _, five = _cut_slab(monkeypatch, [0.0, 0.0, 0.5], 1e-12)
    assert np.array_equal(six, five)


def test_a_node_takes_the_cut_blend_only_from_drivers_on_its_own_body():
    """Rule 6's share ``f_S`` is of S's own bone move, so it counts only the drivers A that
    stand on S's own body. S (nearest, along the springs, to the moving body D: 6 mm
    through three short springs) is reached first by the wavefront from A, which stands on
    the still body P (20 mm away through A): S then moves with A (at rest) and takes on no
    blend; counting A's share gave S an offset against D's move (vhf's 6 mm setback, two
    submental skin nodes 2 mm forward where the elastic engine moves them 5 mm back)."""
    pos = np.array([[0.0, 0, 0], [0, 0, 10], [0, 0, 20],   # p0 (bone of P), A, S
                    [6, 0, 20], [4.5, 0, 20], [3, 0, 20], [1.5, 0, 20]])  # d0 (bone of D), x1-x3
    springs = np.array([[0, 1], [1, 2], [3, 4], [4, 5], [5, 6], [6, 2]])
    lat = make_lattice(pos, springs, **SOFT)
    driven = np.array([0, 3])
    move = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])  # D moves across S's column
    res = solve(lat, driven, pos[driven] + move, groups=np.array([1, 0]))
    assert res.level[2] == 2 and res.level[6] == 3  # S placed from A alone
    np.testing.assert_array_equal(res.displacement[2], 0.0)
    assert res.displacement[6, 1] > 0.0  # the chain from D moves with it


@pytest.mark.parametrize("op", ["setback", "advancement"])
def test_rule6_settle_ends_within_the_limits_on_the_phantom(phantom_model, op):
    """Rule 6's sweeps over the whole tissue (``_settle``) may run ``SETTLE_SWEEPS`` times
    the per-step cap: with the cap of 100 the phantom's 6 mm BSSO setback (the demo's plan)
    ended with 3 springs 4.6e-9-6.3e-9 of their rest length past their limits and the 6 mm
    advancement with 4 (unconverged sweeps, reported to the user as tissue deformed beyond
    what the model allows); now none (the skin moves by less than 5e-5 mm,
    ``benchmarks/choose_materials.py --diagnose``)."""
    from craniosim.engine import model_lattice, msc_solve_setup
    from craniosim.msc import SETTLE_SWEEPS
    from craniosim.plan import preset
    from craniosim.surgery import surgery_setup

    setup = surgery_setup(phantom_model, preset(op, 6.0))
    lat = model_lattice(phantom_model)
    res = msc_solve_setup(lat, setup)
    assert SETTLE_SWEEPS > 1
    assert res.violated.size == 0
    strain = res.strain
    mats = phantom_model.spring_material_arrays()
    assert strain.max() <= (mats["s_max"] * (1 + LIMIT_TOL)).max() and (strain >= -mats["c_max"] - LIMIT_TOL).all()


def test_rule2_rigidity_kept_per_boundary_pattern():
    """The one-body consistent kernel reads rule 2's rigidity per half-edge, made once per
    boundary pattern and kept with its holds: solving pattern A, then B, then A again on
    one lattice gives, bit for bit, what fresh lattices give for each."""
    import dataclasses

    ex = lattices.example("face")
    c_b = ex.constrained[: ex.constrained.size // 2]  # another constrained set: new holds
    lat = ex.lattice
    first = [solve(lat, ex.driven, ex.targets, c) for c in (ex.constrained, c_b, ex.constrained)]
    for res, c in zip(first, (ex.constrained, c_b, ex.constrained)):
        fresh = solve(dataclasses.replace(lat, _scratch={}), ex.driven, ex.targets, c)
        assert np.array_equal(res.positions, fresh.positions) and res.sweeps == fresh.sweeps
    assert not np.array_equal(first[0].positions, first[1].positions)  # the holds matter



def test_rule2_rigidity_read_in_visiting_order():
    """The one-body consistent kernel reads rule 2's rigidities as one sequence, in the
    order its wavefront visits the active springs (msc._visits): the sequence holds
    exactly the per-half-edge rigidities of the springs from each node to the previous
    wavefront (levels of the solve), node by node in wavefront order, each with its
    spring's constants (1 / rest, the limits, beta / rest, d_max rest: the values the
    other kernels compute per spring, bit for bit); the driven nodes' order does not
    change it; and a kernel given a sequence made for another wavefront refuses to
    return (code -6) rather than give another answer."""
    from craniosim import msc

    ex = lattices.example("moon")
    lat = ex.lattice
    d = np.ascontiguousarray(ex.driven, dtype=np.int64)
    c = np.ascontiguousarray(ex.constrained, dtype=np.int64)
    hold, info = msc._hold_for(lat, d, c, None)
    flat = msc._visits(lat, hold, d, c)
    rec = flat.reshape(-1, msc._VISIT)
    seq = rec[:, 0]
    rig = msc._rigidity(lat, hold)
    res = solve(lat, d, ex.targets, c)
    lev = np.empty(lat.n_nodes, dtype=np.int64)
    lev[lat._node_rank] = res.level  # internal numbering
    owner = np.repeat(np.arange(lat.n_nodes), np.diff(lat.indptr))
    active = (lev[owner] > 0) & (lev[lat.nbr] == lev[owner] - 1)
    assert seq.size == active.sum() < lat.nbr.size
    # each node's active springs, CSR order, and nodes grouped by wavefront (levels ascending)
    first = np.flatnonzero(active)
    by_level = first[np.argsort(lev[owner[first]], kind="stable")]
    assert np.array_equal(np.sort(seq), np.sort(rig[active]))
    lv = lev[owner[by_level]]
    starts = np.searchsorted(lv, np.unique(lv))
    for a, b in zip(starts, list(starts[1:]) + [lv.size]):  # same springs in each wavefront
        assert np.array_equal(np.sort(seq[a:b]), np.sort(rig[by_level[a:b]]))
    # each record's constants are its spring's, computed as the other kernels compute them
    r = lat._hrest[by_level]
    m = lat._mtab[lat._hmat[by_level]]
    consts = np.stack([1.0 / r, r * m[:, 3], r * m[:, 4], m[:, 1] / r, m[:, 2] * r], axis=1)
    for a, b in zip(starts, list(starts[1:]) + [lv.size]):  # the same rows in each wavefront
        key = np.lexsort(rec[a:b, 1:].T[::-1])
        want = np.lexsort(consts[a:b].T[::-1])
        assert np.array_equal(rec[a:b, 1:][key], consts[a:b][want])
    rev = d[::-1].copy()
    assert np.array_equal(msc._visits(dataclasses_replace(lat), msc._hold_for(lat, rev, c, None)[0], rev, c), flat)
    n = lat.n_nodes
    lev_i, queue, corr, chk, moved, stamp, clock, _hop = msc._workspace(lat)
    for bad in (np.append(flat, np.full(msc._VISIT, 0.5)),):  # one too many (a shorter one
        # would be read past its end)
        out = msc._KERNELS[1](lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                              lat._gap, lat._node_rank, lat.positions, d,
                              np.ascontiguousarray(ex.targets, dtype=np.float64), c, 10000, True,
                              lev_i, np.empty((n, 3)), queue, corr, chk, moved, stamp, clock, bad,
                              info, np.empty((n, 3)), np.empty(n, dtype=np.int32))
        assert tuple(out) == (-6, seq.size, seq.size + 1)
    msc._release(lat, (lev_i, queue, corr, chk, moved, stamp, clock, _hop))
    assert np.array_equal(solve(lat, d, ex.targets, c).positions, res.positions)


def dataclasses_replace(lat):
    """A copy of ``lat`` with an empty scratch (nothing kept from earlier solves)."""
    import dataclasses

    return dataclasses.replace(lat, _scratch={})


@pytest.mark.parametrize("law", LAWS)
def test_displacement_of_a_kept_result_survives_later_solves(law):
    """A result's displacement is gathered on first access from its own internal array:
    later solves of the same lattice do not touch a result still held (read after them, it
    equals a fresh lattice's), and the array of a result that is gone is reused by the next
    solve (no new one), with the same bits."""
    ex = lattices.example("face")
    lat = dataclasses_replace(ex.lattice)
    moves = [ex.targets, ex.targets + [0.5, 0.0, 0.2], ex.targets - [0.3, 0.4, 0.0]]
    held = [solve(lat, ex.driven, m, ex.constrained, law=law) for m in moves]
    assert len({id(r._disp) for r in held}) == 3  # each kept result its own array
    for res, m in zip(held, moves):
        fresh = solve(dataclasses_replace(ex.lattice), ex.driven, m, ex.constrained, law=law)
        assert np.array_equal(res.displacement, fresh.displacement)
        assert np.array_equal(res.positions, fresh.positions)
    arr = held[-1]._disp
    del held, res
    again = solve(lat, ex.driven, moves[1], ex.constrained, law=law)
    assert again._disp is arr  # the dropped result's array, reused
    fresh = solve(dataclasses_replace(ex.lattice), ex.driven, moves[1], ex.constrained, law=law)
    assert np.array_equal(again.displacement, fresh.displacement)
    assert np.array_equal(again.strain, fresh.strain)

def _pulled_chain():
    """The smallest lattice whose limits cannot all hold: C (constrained) - S - P (driven),
    1 mm springs at most 1.3 mm long, P pulled from 2 to 3 mm (0.4 mm more than they
    reach); rigid (``alpha = 1``), no anchor, so S's proposal (2 mm: the spring to P at
    rest) leaves only the spring to C past its limit."""
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    lat = make_lattice(pos, [[0, 1], [1, 2]], alpha=1.0, s_max=0.3, c_max=0.3)
    return lat, [2], [[3.0, 0.0, 0.0]], [0]


def test_paper_rule_alternates_with_the_cap_where_limits_conflict():
    """The paper's rule (kept as the paper's law) brings S back onto the one violating
    spring's limit; that spring then stops counting and the next sweep moves S by the
    other spring's whole correction: S alternates between 1.3 and 1.7 mm (alternating
    projections onto two disjoint balls, period 2), so the answer is the cap's parity."""
    lat, d, t, c = _pulled_chain()
    xs = {cap: solve(lat, d, t, c, sweeps=cap, law="paper", anchor=False).positions[1, 0]
          for cap in (100, 101, 300)}
    assert xs[100] == pytest.approx(1.7, abs=1e-12) and xs[300] == pytest.approx(1.7, abs=1e-12)
    assert xs[101] == pytest.approx(1.3, abs=1e-12)


@pytest.mark.parametrize("anchor", [False, True])
def test_consistent_sweeps_converge_whatever_the_cap(anchor):
    """Rule 7: a spring at its limit counts in the mean (with a zero correction), so S
    settles where both springs share the shortfall (1.5 mm, each 0.2 mm past its limit,
    0.5 strain), and the sweeps end by themselves (the excess stalls) long before any
    cap: caps 100, 101 and 300 give the same bits."""
    lat, d, t, c = _pulled_chain()
    res = {cap: solve(lat, d, t, c, sweeps=cap, anchor=anchor) for cap in (100, 101, 300)}
    for cap, r in res.items():
        assert r.sweeps < 10
        assert np.array_equal(r.positions, res[100].positions)
    r = res[100]
    assert r.positions[1, 0] == pytest.approx(1.5, abs=1e-12)
    np.testing.assert_allclose(r.strain, [0.5, 0.5], atol=1e-12)
    assert sorted(r.violated.tolist()) == [0, 1]  # limits that cannot hold are reported


def test_consistent_sweeps_converge_on_a_closing_front(moon):
    """The moon's closing front: with the paper's rule (the consistent law before rule 7)
    four steps ran to the cap of 100 and three of them alternated (the two phases
    0.07-0.23 mm apart), so caps 100 and 101 gave positions 0.23 mm apart. With rule 7
    no step reaches the cap, and caps 100, 101 and 300 give the same bits."""
    res = {cap: solve(moon.lattice, moon.driven, moon.targets, moon.constrained, sweeps=cap)
           for cap in (100, 101, 300)}
    for cap, r in res.items():
        assert np.array_equal(r.positions, res[100].positions)
        assert r.sweeps == res[100].sweeps < 4 * 100


def test_consistent_correction_never_overshoots():
    """One violating spring is brought exactly onto its limit in one sweep, not beyond it
    (the limits can be met: the pull is 0.1 mm less than the springs reach), and the
    infeasible pull leaves S between the two limit spheres, never past either."""
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    lat = make_lattice(pos, [[0, 1], [1, 2]], alpha=1.0, s_max=0.3, c_max=0.3)
    r = solve(lat, [2], [[2.5, 0.0, 0.0]], [0], anchor=False)
    assert r.sweeps == 1 and r.violated.size == 0
    assert r.positions[1, 0] == pytest.approx(1.3, abs=1e-12)  # on the limit, not past it
    lat2, d, t, c = _pulled_chain()
    x = solve(lat2, d, t, c, anchor=False).positions[1, 0]
    assert 1.3 < x < 1.7  # past neither sphere: C's (x <= 1.3) nor P's (x >= 1.7)


def test_consistent_sweeps_meet_limits_that_can_be_met():
    """Where the limits can all hold, rule 7's stopping rule does not end the sweeps early:
    a shear of the 7 x 6 x 2 grid whose corrections conflict for 187 sweeps in one step
    (more than the paper law's cap of 100) ends with every spring within its limits,
    before the consistent law's cap."""
    pos, springs, idx = grid(7, 6, 2)
    driven = idx[0].ravel()
    constrained = idx[-1, :3].ravel()
    lat = make_lattice(pos, springs, **MAT)
    res = solve(lat, driven, pos[driven] + [1.2, 2.0, 0.4], constrained)
    assert 100 < res.sweeps < LAW_SWEEPS["consistent"]
    assert res.violated.size == 0


@pytest.mark.parametrize("law", LAWS)
def test_unreached_and_constrained_nodes_stay_at_rest_whatever_the_arrays_held(monkeypatch, law):
    # the kernel's start resets only the levels: every displacement is written where its node
    # is placed, the constrained nodes at the start and the unreached ones at the map-back;
    # a displacement array full of NaN before the solve must leave no trace
    from craniosim import msc

    run = msc._run

    def poisoned(lattice, d, t, c, sweeps, anchor, code, disp, *args, **kwargs):
        disp.fill(np.nan)
        return run(lattice, d, t, c, sweeps, anchor, code, disp, *args, **kwargs)

    monkeypatch.setattr(msc, "_run", poisoned)
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [9, 9, 9], [10, 9, 9]])
    lat = make_lattice(pos, [[0, 1], [1, 2], [2, 3], [4, 5]], alpha=0.5)
    res = solve(lat, [0], [[0.5, 0.0, 0.0]], [3], law=law)
    assert res.level.tolist() == [0, 1, 2, -2, -1, -1]
    assert np.array_equal(res.positions[3:], pos[3:])
    assert np.array_equal(res.displacement[3:], np.zeros((3, 3)))
    assert np.isfinite(res.positions).all() and res.positions[1, 0] > 1.0
    frames = animate(lat, [0], [[[0.2, 0.0, 0.0]], [[0.4, 0.0, 0.0]]], [3], law=law)
    assert np.array_equal(frames[:, 3:], np.broadcast_to(pos[3:], (2, 3, 3)))
