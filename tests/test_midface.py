"""The midface's boundary conditions (issue 11): sliding contact in the elastic engine.

Known answers: a tissue whose every bone node slides with the normal part of a rigid
translation translates rigidly (zero strain is the unique equilibrium); a sliding node's
displacement along its normal is the prescribed one and its tangential reaction is zero
(frictionless contact); with no sliding node the answer is the Dirichlet solve's, bit for
bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.elastic import ElasticEngine, sliding_frames
from craniosim.errors import SolverError
from craniosim.geometry import apply_transform
from craniosim.plan import preset
from craniosim.surgery import surgery_setup


@pytest.fixture(scope="module")
def engine(phantom_model):
    return ElasticEngine(phantom_model)


def _ray_normals(model, cols):
    v = model.n_region
    out = model.nodes[cols] - model.nodes[(model.n_node_layers - 1) * v + cols]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def test_sliding_frames_are_rotations():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(50, 3))
    n[0] = [0.0, 0.0, -5.0]  # along the helper axis
    f = sliding_frames(n)
    assert np.allclose(f[:, 0], n / np.linalg.norm(n, axis=1, keepdims=True))
    assert np.allclose(np.einsum("sij,skj->sik", f, f), np.eye(3)[None], atol=1e-12)
    assert np.allclose(np.linalg.det(f), 1.0)
    with pytest.raises(SolverError, match="zero length"):
        sliding_frames([[0.0, 0.0, 0.0]])


def test_every_bone_node_sliding_with_a_translation_translates_the_tissue(phantom_model, engine):
    m = phantom_model
    cols = np.arange(m.n_region)
    bone = m.bone_nodes
    nrm = _ray_normals(m, cols)
    t = np.array([1.5, -2.0, 0.7])
    res = engine.solve_sliding([], np.zeros((0, 3)), [], bone, nrm, nrm @ t)
    assert np.abs(res.positions - m.nodes - t).max() < 1e-6


def test_sliding_node_normal_prescribed_tangential_reaction_zero(phantom_model, engine):
    m = phantom_model
    s = surgery_setup(m, preset("lefort1_advancement", 6))
    mx = s.segment_names.index("maxilla")
    cols = np.flatnonzero(s.node_segment == mx)
    nodes = (m.n_node_layers - 1) * m.n_region + cols
    keep = ~np.isin(s.driven, nodes)
    nrm = _ray_normals(m, cols)
    g = np.einsum("ij,ij->i", apply_transform(s.transforms["maxilla"], m.nodes[nodes]) - m.nodes[nodes], nrm)
    res = engine.solve_sliding(s.driven[keep], s.targets[keep], s.constrained, nodes, nrm, g)
    u = res.positions - m.nodes
    assert np.allclose(np.einsum("ij,ij->i", u[nodes], nrm), g, atol=1e-9)
    # the tangential part is free and used: the nodes do not all move with their bone
    tang = u[nodes] - np.einsum("ij,ij->i", u[nodes], nrm)[:, None] * nrm
    assert np.abs(tang).max() > 0.1
    # equilibrium: K u vanishes at free nodes; at sliding nodes the reaction is normal
    full = np.zeros((engine.mesh.nodes.shape[0], 3))
    full[: engine.mesh.n_model] = u
    full[engine.mesh.n_model:] = res.ghosts - engine.mesh.nodes[engine.mesh.n_model:]
    f = (engine.k @ full.reshape(-1)).reshape(-1, 3)
    scale = np.abs(f).max()
    fs = f[nodes]
    ft = fs - np.einsum("ij,ij->i", fs, nrm)[:, None] * nrm
    assert np.abs(ft).max() < 1e-8 * scale
    prescribed = np.union1d(np.union1d(s.driven[keep], s.constrained), nodes)
    free = np.setdiff1d(np.arange(engine.mesh.n_model), prescribed)
    free = free[~np.isin(free, engine.orphans)]
    assert np.abs(f[free]).max() < 1e-8 * scale


def test_no_sliding_node_is_the_dirichlet_solve(phantom_model, engine):
    s = surgery_setup(phantom_model, preset("lefort1_advancement", 6))
    a = engine.solve(s.driven, s.targets, s.constrained)
    b = engine.solve_sliding(s.driven, s.targets, s.constrained, [], np.zeros((0, 3)), [])
    assert np.array_equal(a.positions, b.positions)


def test_sliding_node_that_is_driven_is_refused(phantom_model, engine):
    s = surgery_setup(phantom_model, preset("lefort1_advancement", 6))
    with pytest.raises(SolverError, match="also driven"):
        engine.solve_sliding(s.driven, s.targets, s.constrained, s.driven[:1], [[0.0, 1.0, 0.0]], [0.0])


def test_elastic_sliding_equals_fem_reference(phantom_model, engine):
    from types import SimpleNamespace

    from craniosim.reference.fem import solve_fem_model

    m = phantom_model
    s = surgery_setup(m, preset("lefort1_advancement", 6))
    cols = np.flatnonzero(s.node_segment == s.segment_names.index("maxilla"))
    nodes = (m.n_node_layers - 1) * m.n_region + cols
    keep = ~np.isin(s.driven, nodes)
    nrm = _ray_normals(m, cols)
    g = np.einsum("ij,ij->i", apply_transform(s.transforms["maxilla"], m.nodes[nodes]) - m.nodes[nodes], nrm)
    a = engine.solve_sliding(s.driven[keep], s.targets[keep], s.constrained, nodes, nrm, g)
    bc = SimpleNamespace(driven=s.driven[keep], targets=s.targets[keep], constrained=s.constrained)
    b = solve_fem_model(m, bc, sliding=(nodes, nrm, g))
    assert np.abs(a.positions - b.positions).max() < 1e-6
    assert np.abs(a.ghosts - b.info["ghost_positions"]).max() < 1e-6
    assert b.info["contact_force"].size == nodes.size
    with pytest.raises(SolverError, match="linear elasticity only"):
        solve_fem_model(m, bc, sliding=(nodes, nrm, g), nonlinear=True)


def _segment_contact(m, plan):
    s = surgery_setup(m, preset(*plan))
    cols = np.flatnonzero(s.node_segment == s.segment_names.index("maxilla"))
    nodes = (m.n_node_layers - 1) * m.n_region + cols
    keep = ~np.isin(s.driven, nodes)
    nrm = _ray_normals(m, cols)
    g = np.einsum("ij,ij->i", apply_transform(s.transforms["maxilla"], m.nodes[nodes]) - m.nodes[nodes], nrm)
    return s, keep, nodes, nrm, g


@pytest.mark.parametrize("plan", [("lefort1_advancement", 6), ("lefort1_impaction", 3)])
def test_unilateral_contact_meets_its_conditions_and_the_fem(phantom_model, engine, plan):
    """Frictionless unilateral contact (a convex problem: these conditions fix the answer)."""
    from types import SimpleNamespace

    from craniosim.reference.fem import solve_fem_model

    m = phantom_model
    s, keep, nodes, nrm, g = _segment_contact(m, plan)
    res, on = engine.solve_contact(s.driven[keep], s.targets[keep], s.constrained, nodes, nrm, g)
    assert 0 < on.sum() < on.size  # some tissue leaves the bone, some stays on it
    un = np.einsum("ij,ij->i", res.positions[nodes] - m.nodes[nodes], nrm)
    f = engine.contact_forces(res, nodes)
    fn = np.einsum("ij,ij->i", f, nrm)
    scale = np.abs(f).max()
    assert np.allclose(un[on], g[on], atol=1e-9)  # on the bone
    assert np.all(un[~on] >= g[~on] - 1e-9)  # off it, never into it
    assert np.all(fn[on] >= -1e-9 * scale)  # the bone only pushes
    assert np.abs(f[~on]).max() < 1e-8 * scale  # a released node carries no force
    ft = f[on] - fn[on, None] * nrm[on]
    assert np.abs(ft).max() < 1e-8 * scale  # frictionless
    # the FEM reference, by Lagrange multipliers on the same contact set: the same answer
    bc = SimpleNamespace(driven=s.driven[keep], targets=s.targets[keep], constrained=s.constrained)
    fem = solve_fem_model(m, bc, sliding=(nodes[on], nrm[on], g[on]))
    assert np.abs(fem.positions - res.positions).max() < 1e-6
    assert np.all(-fem.info["contact_force"] >= -1e-9 * np.abs(fem.info["contact_force"]).max())


def test_contact_with_the_bone_retreating_leaves_the_tissue_at_rest(phantom_model, engine):
    m = phantom_model
    s, keep, nodes, nrm, g = _segment_contact(m, ("lefort1_advancement", 6))
    res, on = engine.solve_contact([], np.zeros((0, 3)), s.constrained, nodes, nrm, -np.ones(nodes.size))
    assert not on.any()
    assert np.abs(res.positions - m.nodes).max() < 1e-9


def test_degloved_contact_only_with_a_le_fort_i(phantom_model):
    from craniosim.surgery import degloved_contact

    m = phantom_model
    for plan in (preset("setback", 6), preset("genioplasty", 5)):
        nodes, nrm, g, loose = degloved_contact(surgery_setup(m, plan))
        assert nodes.size == 0 and loose.size == 0
    s = surgery_setup(m, preset("bimaxillary"))
    nodes, nrm, g, loose = degloved_contact(s)
    mx = s.segment_names.index("maxilla")
    v = m.n_region
    assert nodes.size > 100 and np.all(s.node_segment[nodes % v] == mx) and np.all(np.asarray(m.bone_face)[nodes % v] >= 0)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    t = s.transforms["maxilla"]  # a translation: the normal move is the translation's normal part
    assert np.allclose(t[:3, :3], np.eye(3))
    assert np.allclose(g, nrm @ t[:3, 3])
    assert np.all(np.einsum("ij,ij->i", nrm, m.nodes[nodes % v] - m.nodes[nodes]) > 0)  # toward the skin
