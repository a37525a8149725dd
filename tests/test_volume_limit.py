"""MSC rule 8: the prisms' volume limit (craniosim.engine.volume_limit)."""

from __future__ import annotations

import numpy as np
import pytest

from craniosim import msc
from craniosim.engine import model_lattice, solve_setup, volume_limit
from craniosim.errors import SolverError
from craniosim.plan import preset
from craniosim.surgery import surgery_setup
from craniosim.tissue import HARD_VOLUME, prism_volumes
from craniosim.tissue.kernels import _wedge_gradient

WEDGE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1.0]])
EDGES = np.array([[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 3], [0, 3], [1, 4], [2, 5]])
CELL = np.arange(6).reshape(1, 6)


def _lattice(s_max: float = 10.0, c_max: float = 0.99) -> msc.Lattice:
    return msc.make_lattice(WEDGE, EDGES, s_max=s_max, c_max=c_max)


def test_the_volume_gradient_is_the_derivative_of_the_volume():
    """The kernel's gradient of a wedge's volume (the divergence theorem's 14 triangles,
    the side faces' centroids the means of their corners) against central differences
    of the volume itself, on a skewed wedge; and the volume it returns is the volume."""
    rng = np.random.default_rng(3)
    x = WEDGE + 0.2 * rng.standard_normal(WEDGE.shape)
    p, g = np.empty((7, 3)), np.empty((7, 3))
    v = _wedge_gradient(x, CELL, 0, p, g)
    assert v == pytest.approx(float(prism_volumes(x, CELL)[0]), abs=1e-14)
    h = 1e-6
    num = np.zeros((6, 3))
    for k in range(6):
        for d in range(3):
            a, b = x.copy(), x.copy()
            a[k, d] += h
            b[k, d] -= h
            num[k, d] = (prism_volumes(a, CELL)[0] - prism_volumes(b, CELL)[0]) / (2 * h)
    np.testing.assert_allclose(g[:6], num, atol=1e-8)
    # a rigid translation changes no volume: the gradient sums to zero
    np.testing.assert_allclose(g[:6].sum(axis=0), 0.0, atol=1e-12)


def test_a_wedge_turned_inside_out_is_given_back_its_least_volume():
    """The top pushed through the fixed base: the free corners move until the wedge has at
    least ``least`` of its rest volume (0.5 mm³); the base does not move."""
    folded = WEDGE.copy()
    folded[3:, 2] = -0.2
    assert prism_volumes(folded, CELL)[0] < 0
    for least in (0.05, 0.25, 0.5):
        out, run = volume_limit(_lattice(), folded, CELL, fixed=[0, 1, 2], least=least)
        assert run > 0
        assert prism_volumes(out, CELL)[0] >= least * 0.5 - 1e-12
        np.testing.assert_array_equal(out[:3], WEDGE[:3])


def test_a_solve_within_every_limit_is_returned_unchanged():
    """Nothing under its least volume: the very array comes back, and no sweep ran (a rigid
    motion, a squeeze to 30 % of the height with the least at 25 %)."""
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    for pos in (WEDGE @ rot.T + [3.0, -2.0, 1.0], WEDGE * [1, 1, 0.3]):
        out, run = volume_limit(_lattice(), pos, CELL, fixed=[0, 1, 2], least=0.25)
        assert out is pos and run == 0


def test_the_length_limits_win():
    """Where the least volume needs a spring beyond its stretch limit (5 %: the top's
    corners cannot rise far enough from the fixed base), the springs end within their
    limits (the length limits are the hard ones) and the wedge is still turned back."""
    folded = WEDGE.copy()
    folded[3:, 2] = -0.2
    lat = _lattice(s_max=0.05, c_max=0.99)
    out, run = volume_limit(lat, folded, CELL, fixed=[0, 1, 2], least=0.9)
    strain = msc.spring_lengths(out, EDGES) / lat.rest - 1
    assert strain.max() <= 0.05 + 1e-9 and strain.min() >= -0.99 - 1e-9
    assert prism_volumes(out, CELL)[0] > 0


def test_a_prism_on_two_bodies_has_no_limit():
    """Fixed corners on two bodies (bone on both sides of an osteotomy, whose cut may tear
    the bone face): the wedge is left as it is; on one body it is corrected."""
    folded = WEDGE.copy()
    folded[3:, 2] = -0.2
    fixed = [0, 1, 2]
    out, run = volume_limit(_lattice(), folded, CELL, fixed, [0, 0, 1], least=0.25)
    assert out is folded and run == 0
    out, run = volume_limit(_lattice(), folded, CELL, fixed, [4, 4, 4], least=0.25)
    assert run > 0 and prism_volumes(out, CELL)[0] > 0


def test_bad_arguments_are_refused():
    with pytest.raises(SolverError, match="least volume"):
        volume_limit(_lattice(), WEDGE, CELL, [0, 1, 2], least=1.0)
    with pytest.raises(SolverError, match="a body for each"):
        volume_limit(_lattice(), WEDGE, CELL, [0, 1, 2], [0, 1])


@pytest.mark.parametrize("plan", [("setback", 6), ("mouth_opening", 20)])
def test_msc_leaves_no_prism_under_its_least_volume_on_the_phantom(phantom_model, plan):
    """The engine's MSC applies rule 8: in the 6 mm setback (7 prisms turned inside out
    away from the osteotomy before it, 15 straddling it) and the 20 degree opening (6 and
    6) no prism whose fixed corners lie on one body is left under its least volume, and
    every spring ends within its limits; the nodes it moves lie nearer the elastic engine
    than before (the setback: 1.77 -> 1.60 mm mean)."""
    from craniosim.engine import _fixed_bodies, msc_boundary, msc_solve

    m = phantom_model
    setup = surgery_setup(m, preset(*plan), force=True)
    res = solve_setup(m, setup, "msc")
    assert res.violated.size == 0
    lat = model_lattice(m)
    rot = setup.rotations(setup.driven)
    raw = msc_solve(lat, setup.driven, setup.targets, setup.constrained, rotations=rot, bodies=setup.bodies)
    d, _, c, g, _ = msc_boundary(setup.driven, setup.targets, setup.constrained, np.asarray(setup.bodies),
                                 lat.positions, rot)
    fixed, bodies = _fixed_bodies(d, c, g)
    again, run = volume_limit(lat, raw.positions, m.prisms, fixed, bodies)
    assert run > 0
    np.testing.assert_array_equal(again, res.positions)
    v0 = prism_volumes(m.nodes, m.prisms)
    body = np.full(m.nodes.shape[0], -1)
    body[fixed] = bodies
    corner = body[m.prisms]
    on_one = np.where(corner >= 0, corner, bodies.max() + 1).min(axis=1) >= np.where(corner >= 0, corner, -1).max(axis=1)
    q = prism_volumes(res.positions, m.prisms) / v0
    assert (q[on_one & (v0 > 0)] >= HARD_VOLUME - 1e-9).all()
    assert (prism_volumes(raw.positions, m.prisms)[on_one] <= 0).sum() >= 6
    if plan[0] == "setback":
        el = solve_setup(m, setup, "elastic").positions
        moved = np.linalg.norm(res.positions - raw.positions, axis=1) > 1e-9
        before = np.linalg.norm(raw.positions[moved] - el[moved], axis=1).mean()
        after = np.linalg.norm(res.positions[moved] - el[moved], axis=1).mean()
        assert after < before - 0.1  # measured 1.77 -> 1.60 mm


def test_a_materials_copy_keeps_its_own_limits():
    """The pattern's tables are kept by the springs array that the copies of
    ``Lattice.with_materials`` share (a calibration solves many materials on one model);
    each copy's length limits are its own: a copy with a 5 % stretch limit answers as a
    lattice built afresh with it, bit for bit, and not as the lattice it was copied from."""
    folded = WEDGE.copy()
    folded[3:, 2] = -0.2
    loose = _lattice()
    tight = loose.with_materials(s_max=0.05)
    assert tight.springs is loose.springs
    a, _ = volume_limit(loose, folded, CELL, [0, 1, 2], least=0.9)
    b, _ = volume_limit(tight, folded, CELL, [0, 1, 2], least=0.9)
    fresh = msc.make_lattice(WEDGE.copy(), EDGES.copy(), s_max=0.05, c_max=0.99)
    c, _ = volume_limit(fresh, folded, CELL, [0, 1, 2], least=0.9)
    np.testing.assert_array_equal(b, c)
    assert np.abs(a - b).max() > 0.01
