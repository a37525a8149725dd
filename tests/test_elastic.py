"""The real-time elastic engine: equal to the FEM reference, exact where the answer is
known (rigid motion, patch test), convergent under refinement, and lips that part."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from craniosim.elastic import ElasticEngine, lip_crack, tissue_mesh
from craniosim.errors import PlanError, SolverError
from craniosim.landmarks import Landmarks
from craniosim.plan import Move, Plan, named_points, preset
from craniosim.reference.fem import solve_fem_model
from craniosim.simulate import simulate
from craniosim.surgery import outer_nodes, surgery_setup
from craniosim.surface import Mesh, Surfaces
from craniosim.tissue import DEEP, SUPERFICIAL, Layer, Material, TissueModel, build_tissue


def block(n: int, n_layers: int, size=(60.0, 40.0, 10.0), materials=None) -> TissueModel:
    """A tissue block on an (2n x n) grid of squares cut into triangles, ``n_layers``
    tissue layers: skin at y = -size[2] facing anterior (-y), bone at y = 0."""
    nx, nz = 2 * n, n
    xs, zs = np.meshgrid(np.linspace(0, size[0], nx + 1), np.linspace(0, size[1], nz + 1), indexing="ij")
    idx = np.arange((nx + 1) * (nz + 1)).reshape(nx + 1, nz + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.r_[np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    v = idx.size
    ys = np.linspace(-size[2], 0.0, n_layers + 1)
    nodes = np.concatenate([np.c_[xs.ravel(), np.full(v, y), zs.ravel()] for y in ys])
    prisms = np.concatenate([np.c_[tri + l * v, tri + (l + 1) * v] for l in range(n_layers)])
    mats = materials or [Material(youngs_kpa=15.0 * (1 + l)) for l in range(n_layers)]
    nothing = np.zeros((0, 2), np.int64)
    return TissueModel(
        nodes=nodes, node_layer=np.repeat(np.arange(n_layers + 1), v), prisms=prisms,
        prism_layer=np.repeat(np.arange(n_layers), len(tri)), springs=nothing, spring_rest=np.zeros(0),
        spring_kind=np.zeros(0, np.int8), spring_layer=np.zeros(0, np.int32),
        layers=tuple(Layer(f"l{i}", m) for i, m in enumerate(mats)), region_vertices=np.arange(v), region_faces=tri,
        attachment=np.ones(v, np.uint8), bone_face=np.arange(v), thickness=np.full(v, size[2]), hit=np.ones(v, bool),
        skin=Mesh(nodes[:v], tri), bone=Mesh(nodes[-v:], tri), bone_piece=np.ones(len(tri), np.int64),
        landmarks=Landmarks(-1e9, np.zeros(3), np.zeros(3), np.zeros(3), {}),
    )


def chin_probe(model: TissueModel) -> np.ndarray:
    """Region skin vertices within 5 mm of the soft-tissue chin (the most anterior skin
    vertex within 4 mm of the midline and of the bony pogonion's height)."""
    pog = named_points(model.bone, model.bone_piece, model.landmarks)["pogonion"]
    s = model.nodes[: model.n_region]
    near = (np.abs(s[:, 0] - model.landmarks.midline_x) < 4) & (np.abs(s[:, 2] - pog[2]) < 4)
    tip = np.flatnonzero(near)[np.argmin(s[near, 1])]
    return np.flatnonzero(np.linalg.norm(s - s[tip], axis=1) < 5)


def lip_nodes(model: TissueModel, half_width: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Skin vertices of the upper and of the lower lip at the midline (within
    ``half_width`` mm of it, 6 mm of the lip level, in front of the mouth)."""
    lm = model.landmarks
    p = model.nodes[: model.n_region]
    box = (np.abs(p[:, 0] - lm.midline_x) <= half_width) & (p[:, 1] <= lm.stomion[1] + 15) & (np.abs(p[:, 2] - lm.lip_z) <= 6)
    return np.flatnonzero(box & (p[:, 2] > lm.lip_z)), np.flatnonzero(box & (p[:, 2] <= lm.lip_z))


def lip_gap(positions: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> float:
    """Vertical gap (mm) between the lowest upper-lip and the highest lower-lip vertex."""
    return float(positions[upper, 2].min() - positions[lower, 2].max())


@pytest.fixture(scope="module")
def phantom_engine(phantom_model):
    return ElasticEngine(phantom_model)


# ----------------------------------------------------------------------------- the reference


def test_elastic_equals_fem_on_the_phantom(phantom_model, phantom_engine):
    bc = surgery_setup(phantom_model, preset("setback", 6))
    el = phantom_engine.solve_bc(bc)
    fem = solve_fem_model(phantom_model, bc, cg_rtol=1e-13)
    assert np.abs(el.positions - fem.positions).max() < 1e-6
    assert el.ghosts.shape[0] > 0 and np.abs(el.ghosts - fem.info["ghost_positions"]).max() < 1e-6
    chin = chin_probe(phantom_model)
    move = el.positions[chin] - phantom_model.nodes[chin]
    assert 4.0 < np.mean(move[:, 1]) <= 6.0 + 1e-9  # the chin goes back with the bone, never past it


def test_factorisation_is_cached_by_boundary_pattern(phantom_model, phantom_engine):
    setback = surgery_setup(phantom_model, preset("setback", 6))
    first = phantom_engine.solve_bc(setback)
    again = phantom_engine.solve_bc(surgery_setup(phantom_model, preset("setback", 3)))
    assert not again.factorised  # the same prescribed nodes: one back-substitution
    # linear: half the move, half the displacement
    d3 = again.positions - phantom_model.nodes
    d6 = first.positions - phantom_model.nodes
    np.testing.assert_allclose(d3, 0.5 * d6, atol=1e-9)
    # another segment moved: the free side walls lie beside every segment but the skull
    # (the osteotomies, not the moves, choose them), the same pattern
    chin = phantom_engine.solve_bc(surgery_setup(phantom_model, preset("genioplasty", 5)))
    assert not chin.factorised
    # free side walls everywhere: a new pattern, factorised once
    free = phantom_engine.solve_bc(surgery_setup(phantom_model, preset("genioplasty", 5), outer="free"))
    assert free.factorised
    assert not phantom_engine.solve_bc(surgery_setup(phantom_model, preset("genioplasty", 2), outer="free")).factorised
    assert not phantom_engine.solve_bc(setback).factorised  # still cached
    # fewer prescribed nodes: a new pattern, factorised once
    fewer = SimpleNamespace(driven=setback.driven, targets=setback.targets, constrained=setback.constrained[::2])
    other = phantom_engine.solve_bc(fewer)
    assert other.factorised and not phantom_engine.solve_bc(fewer).factorised
    assert other.info["n_prescribed_nodes"] < first.info["n_prescribed_nodes"]


def test_bad_boundary_is_rejected(phantom_engine):
    with pytest.raises(SolverError):
        phantom_engine.solve([0, 1], [[0, 0, 0]])
    with pytest.raises(SolverError):
        phantom_engine.solve([10**7], [[0, 0, 0]])
    with pytest.raises(SolverError):
        phantom_engine.solve([0], [[np.nan, 0, 0]])
    with pytest.raises(SolverError):  # nothing holds the tissue
        ElasticEngine(block(2, 1)).solve([], np.zeros((0, 3)))


# ----------------------------------------------------------------------------- exact answers


def test_rigid_translation_of_all_bone_translates_the_tissue(phantom_model, phantom_engine):
    shift = np.array([1.5, -4.0, 2.5])
    bone = phantom_model.bone_nodes
    res = phantom_engine.solve(bone, phantom_model.nodes[bone] + shift)
    np.testing.assert_allclose(res.positions - phantom_model.nodes, np.broadcast_to(shift, res.positions.shape), atol=1e-9)
    np.testing.assert_allclose(res.ghosts - phantom_engine.mesh.nodes[phantom_model.nodes.shape[0]:], np.broadcast_to(shift, res.ghosts.shape), atol=1e-9)


def _patch_case(poisson: float = Material().poisson):
    """An irregular block (one material), a linear field ``u = A x + b`` and its boundary
    and inside nodes: (model, exact positions, boundary, inside)."""
    rng = np.random.default_rng(7)
    model = block(4, 4, materials=[Material(poisson=poisson)] * 4)
    model.nodes += rng.uniform(-0.5, 0.5, size=model.nodes.shape)  # irregular tetrahedra
    a = rng.normal(scale=0.05, size=(3, 3))
    b = rng.normal(size=3)
    x = model.nodes
    boundary = np.union1d(np.r_[np.arange(model.n_region), model.bone_nodes], outer_nodes(model, "fixed"))
    inside = np.setdiff1d(np.arange(x.shape[0]), boundary)
    return model, x + x @ a.T + b, boundary, inside


def test_patch_test():
    """u = A x + b imposed on every boundary node of an irregular block (one material);
    the inside reproduces it exactly."""
    model, exact, boundary, inside = _patch_case()
    assert inside.size == 3 * 3 * 7  # the inner node layers' inner grid vertices
    engine = ElasticEngine(model)
    assert engine.info["n_tets_inverted"] == 0
    res = engine.solve(boundary, exact[boundary])
    np.testing.assert_allclose(res.positions[inside], exact[inside], atol=1e-9)


def test_stiffness_summed_by_node_blocks_is_scikit_fems(phantom_model, phantom_engine):
    """linear_stiffness sums the element matrices by 3 x 3 node blocks: the same sparsity
    and the same entries (to rounding) as scikit-fem's own assembly, on the phantom's
    tetrahedra with a different material in every one; dofs not interleaved per node
    are left to scikit-fem."""
    from skfem import asm

    from craniosim.elastic import _node_block_csr, _stiffness_form, linear_stiffness, vector_basis

    tets = phantom_engine.tets.tets
    basis = vector_basis(tissue_mesh(phantom_model).nodes, tets)
    rng = np.random.default_rng(3)
    lam, mu = rng.uniform(10.0, 100.0, tets.shape[0]), rng.uniform(1.0, 10.0, tets.shape[0])
    ours = linear_stiffness(basis, lam, mu)
    theirs = asm(_stiffness_form(), basis, lam=lam[:, None], mu=mu[:, None]).tocsr()
    theirs.sort_indices()
    assert np.array_equal(ours.indptr, theirs.indptr) and np.array_equal(ours.indices, theirs.indices)
    np.testing.assert_allclose(ours.data, theirs.data, rtol=1e-12, atol=1e-12 * abs(theirs.data).max())
    local = np.ones((2, 6, 6))
    assert _node_block_csr(local, np.array([[0, 1], [2, 3], [4, 5], [6, 7], [8, 9], [10, 11]]), 12) is None


# ----------------------------------------------------------------------------- outer boundary


def test_outer_rules_on_a_block():
    m = block(3, 2)
    v = m.n_region
    rim = outer_nodes(m, "fixed")
    r = rim[rim < v]
    x, z = m.nodes[r, 0], m.nodes[r, 2]
    on_edge = np.isclose(x, 0) | np.isclose(x, 60) | np.isclose(z, 0) | np.isclose(z, 40)
    assert on_edge.all() and r.size == 2 * (6 + 3)  # every boundary vertex of the 7 x 4 grid
    assert rim.size == 3 * r.size and outer_nodes(m, "free").size == 0
    # "still": the rays over driven bone are free, the others held
    bone = m.bone_nodes
    driven = bone[m.nodes[bone, 0] > 30]
    still = outer_nodes(m, "still", driven, margin_mm=0.0)
    ray_driven = np.isin(2 * v + rim % v, driven)
    np.testing.assert_array_equal(still, rim[~ray_driven])
    assert np.array_equal(outer_nodes(m, "still"), rim)
    # with a margin, the rays over still bone within it of driven bone are free as well
    bx = m.nodes[2 * v + rim % v, 0]
    near = bx >= 40.0 - 10.0 - 1e-9  # driven bone from x = 40 mm
    np.testing.assert_array_equal(outer_nodes(m, "still", driven, margin_mm=10.0), rim[~near])
    assert (near & ~ray_driven).any()
    with pytest.raises(PlanError):
        outer_nodes(m, "glued")


def test_tissue_beyond_the_operated_region_does_not_move(phantom_model, phantom_engine):
    """6 mm setback: with the default rule the rim over bone that stays, beyond the
    margin beside the moved bone, does not move (with free side walls it does, by up
    to the full bone move next to it); the chin and the lower lip still follow the mandible."""
    from scipy.spatial import cKDTree

    from craniosim.surgery import OUTER_MARGIN_MM

    bc = surgery_setup(phantom_model, preset("setback", 6))
    bc_free = surgery_setup(phantom_model, preset("setback", 6), outer="free")
    x = phantom_model.nodes
    v, nl = phantom_model.n_region, phantom_model.n_node_layers
    rim = outer_nodes(phantom_model, "fixed")
    rim_v = rim[rim < v]
    over_moved = np.isin((nl - 1) * v + rim_v, bc.driven)
    operated = np.concatenate([bc.segment_nodes[n] for n in bc.segment_names if n != "skull"])
    gap = cKDTree(x[operated]).query(x[(nl - 1) * v + rim_v])[0]  # from the operated bone
    far = gap > OUTER_MARGIN_MM
    assert over_moved.any() and far.any() and (~over_moved & ~far).any()
    np.testing.assert_array_equal(np.intersect1d(bc.held, np.arange(v)), np.sort(rim_v[far]))
    still = phantom_engine.solve_bc(bc).positions - x
    free = phantom_engine.solve_bc(bc_free).positions - x
    assert np.abs(still[rim_v[far]]).max() == 0.0
    assert np.linalg.norm(free[rim_v[far]], axis=1).max() > 0.3  # free walls drift (0.65 mm measured)
    assert np.linalg.norm(still[rim_v[over_moved]], axis=1).max() > 3.0  # the side wall over the jaw goes along
    chin = chin_probe(phantom_model)
    _, lower = lip_nodes(phantom_model)
    assert np.mean(still[chin, 1]) > 5.0 and np.mean(still[lower, 1]) > 3.0


# ----------------------------------------------------------------------------- refinement


def test_refinement_converges_on_a_smooth_problem():
    """Bone moved by a smooth bump; the skin's displacement at the centre converges:
    the change between successive halvings of the mesh size shrinks every time."""
    probe = []
    for n, layers in ((2, 1), (4, 2), (8, 4), (16, 8)):
        m = block(n, layers)
        x = m.nodes
        bone = m.bone_nodes
        bump = np.sin(np.pi * x[bone, 0] / 60.0) * np.sin(np.pi * x[bone, 2] / 40.0)
        u = np.c_[1.0 * bump, -2.0 * bump, np.zeros(bone.size)]
        res = ElasticEngine(m).solve(bone, x[bone] + u)
        centre = np.flatnonzero(np.isclose(x[: m.n_region, 0], 30) & np.isclose(x[: m.n_region, 2], 20))
        probe.append(res.positions[centre[0]] - x[centre[0]])
    d = np.linalg.norm(np.diff(probe, axis=0), axis=1)  # measured: 0.161, 0.115, 0.055 mm
    assert d[1] < d[0] and d[2] < 0.6 * d[1]
    assert -2.0 < probe[-1][1] < 0.0  # the skin follows the bone's push, less than it


def test_chin_is_a_property_of_the_tissue_not_of_the_layer_count(phantom_model):
    """3, 5 and 7 node layers (the same two materials, each split evenly): the chin's
    displacement in a 6 mm setback changes by less than 0.1 mm (measured: 0.01 mm with
    the mesh detector's lip level, 0.063 mm with the cephalometric one 0.4 mm higher,
    where the lip split cuts a different row of prisms)."""
    surfaces = Surfaces(phantom_model.skin, phantom_model.bone, phantom_model.bone_piece)
    chin = []
    for k in (1, 2, 3):
        layers = tuple(Layer(f"superficial{i}", SUPERFICIAL, fraction=0.5 / k) for i in range(k)) + tuple(
            Layer(f"deep{i}", DEEP, fraction=0.5 / k) for i in range(k))
        m = build_tissue(surfaces, landmarks=phantom_model.landmarks, layers=layers)
        # the whole mandible 6 mm back (as measured when this test was written; forced: the
        # condyles move too), not the BSSO preset: a property of the layering, not of the cut
        whole = Plan("whole mandible setback 6 mm", moves=(Move("mandible", np.array([0.0, 6.0, 0.0])),))
        res = ElasticEngine(m).solve_bc(surgery_setup(m, whole, force=True))
        probe = chin_probe(m)
        chin.append(np.mean(res.positions[probe] - m.nodes[probe], axis=0))
    chin = np.array(chin)
    assert np.linalg.norm(chin - chin[0], axis=1).max() < 0.1
    assert 4.0 < chin[0, 1] <= 6.0


# ----------------------------------------------------------------------------- lips


def test_lip_crack_rule_on_the_phantom(phantom_model):
    prisms, ghost_of, info = lip_crack(phantom_model)
    n, v = phantom_model.nodes.shape[0], phantom_model.n_region
    assert info["lip_crack_prisms"] > 0 and ghost_of.size == phantom_model.n_node_layers * info["lip_ghost_vertices"]
    changed = (prisms != phantom_model.prisms).any(axis=1)
    assert changed.sum() <= info["lip_crack_prisms"]
    assert (prisms[changed] >= n).any(axis=1).all() and (prisms[~changed] < n).all()
    # a ghost sits on its original's ray and node layer
    assert np.array_equal(ghost_of % v, np.tile(ghost_of[: ghost_of.size // phantom_model.n_node_layers] % v,
                                                 phantom_model.n_node_layers))
    welded, none, _ = lip_crack(phantom_model, split_lips=False)
    assert np.array_equal(welded, phantom_model.prisms) and none.size == 0
    mesh = tissue_mesh(phantom_model)
    np.testing.assert_array_equal(mesh.nodes[n:], phantom_model.nodes[ghost_of])


def test_lip_crack_follows_the_msc_split(vhf_model):
    """The elastic crack runs along the edges MSC's springs were cut at (the model's mouth,
    commissure to commissure): each cut region edge is one spring per tissue layer, and a
    prism spans the slit exactly when its outer triangle has such an edge."""
    from craniosim.geometry import unique_edges
    from craniosim.tissue import Mouth, SPRING_EDGE, lip_split

    m = vhf_model
    v = m.n_region
    e = unique_edges(m.region_faces)
    mouth = Mouth.from_dict(m.info["mouth"])
    assert mouth.found
    cut = lip_split(m.nodes[:v], e, np.full(e.shape[0], SPRING_EDGE), m.landmarks, v, mouth=mouth)
    assert m.info["lip_split_springs"] == (m.n_node_layers - 1) * int(cut.sum()) > 0
    keys = set((np.sort(e[cut], axis=1) @ np.array([v, 1])).tolist())
    rv = m.prisms[:, :3] % v
    span = np.zeros(m.prisms.shape[0], bool)
    for i, j in ((0, 1), (1, 2), (0, 2)):
        span |= np.isin(np.minimum(rv[:, i], rv[:, j]) * v + np.maximum(rv[:, i], rv[:, j]), list(keys))
    _, _, info = lip_crack(m)
    assert info["lip_crack_prisms"] == int(span.sum())
    # the crack reaches the corners: spanning prisms within 8 mm (one edge) of each commissure
    xs = m.nodes[:v][rv[span], 0]
    assert xs.min() <= mouth.right[0] + 8.0 and xs.max() >= mouth.left[0] - 8.0


def test_lips_part_when_the_mouth_opens(phantom_model, phantom_engine):
    """Mouth opening 15°: with the slit cracked the lower lip leaves the upper one
    (FEM and elastic agree); welded lips drag each other and the gap barely grows."""
    bc = surgery_setup(phantom_model, preset("mouth_opening", 15))
    upper, lower = lip_nodes(phantom_model)
    assert upper.size and lower.size
    x = phantom_model.nodes
    rest = lip_gap(x, upper, lower)
    el = phantom_engine.solve_bc(bc).positions
    fem = solve_fem_model(phantom_model, bc, cg_rtol=1e-13).positions
    welded = ElasticEngine(phantom_model, split_lips=False).solve_bc(bc).positions
    welded_fem = solve_fem_model(phantom_model, bc, split_lips=False).positions
    drop = -np.mean(el[lower, 2] - x[lower, 2])  # how far the lower lip goes down
    assert drop > 5.0
    for split in (el, fem):
        assert lip_gap(split, upper, lower) - rest > 0.6 * drop
    for weld in (welded, welded_fem):
        assert lip_gap(weld, upper, lower) - rest < 0.2 * drop
    assert np.abs(el - fem).max() < 1e-6


def test_each_lip_holds_on_to_its_own_jaw_only(phantom_model, phantom_engine):
    """A ghost on the bone layer is the bone corner of a prism given to the other lip: it
    is free (holding it with its original tied the upper lip's spanning prisms to the
    mandible: a 4 mm setback pulled labrale superius back 1.26 mm)."""
    from craniosim.validate import landmark_movements

    mesh = phantom_engine.mesh
    setup = surgery_setup(phantom_model, preset("setback", 4.0))
    d, t, c = mesh.boundary(setup.driven, setup.targets, setup.constrained)
    bottom = mesh.ghost_of >= (mesh.n_node_layers - 1) * mesh.n_region
    ghosts = mesh.n_model + np.arange(mesh.ghost_of.size)
    assert bottom.any() and not np.isin(ghosts[bottom], np.concatenate([d, c])).any()
    res = simulate(phantom_model, preset("setback", 4.0), engine="elastic")
    lm = landmark_movements(phantom_model, res.setup, res.displacement, ["labrale_superius", "labrale_inferius"])
    assert abs(lm["labrale_superius"]["sagittal_mm"]) < 0.6
    assert lm["labrale_inferius"]["sagittal_mm"] < -2.5


# ----------------------------------------------------------------------------- elements


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere vertices and triangles: an icosahedron split ``level`` times."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(level):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        m01, m12, m20 = v.shape[0] + inv.reshape(3, -1)
        v = np.concatenate([v, 0.5 * (v[ue[:, 0]] + v[ue[:, 1]])])
        a, b, c = f.T
        f = np.concatenate([np.c_[a, m01, m20], np.c_[b, m12, m01], np.c_[c, m20, m12], np.c_[m01, m12, m20]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def thick_sphere(level: int, node_layers: int, inner=10.0, outer=15.0):
    """A spherical shell of prisms like the tissue's (node layer 0 outside, the last inside)."""
    v, f = icosphere(level)
    nodes = np.concatenate([v * r for r in np.linspace(outer, inner, node_layers)])
    prisms = np.concatenate([np.c_[f + k * v.shape[0], f + (k + 1) * v.shape[0]] for k in range(node_layers - 1)])
    return nodes, prisms, np.arange(nodes.shape[0] - v.shape[0], nodes.shape[0])


def lame_sphere(points, nu, inner=10.0, outer=15.0, u0=0.5, youngs=15.0):
    """Lamé's thick sphere, inner surface moved ``u0`` outward, outer surface free:
    u_r = A r + B / r^2 with sigma_rr(outer) = 3 kappa A - 4 mu B / outer^3 = 0."""
    from craniosim.elastic import lame

    lam, mu = lame(youngs, nu)
    kappa = lam + 2 * mu / 3
    b = u0 / (4 * mu * inner / (3 * kappa * outer ** 3) + 1 / inner ** 2)
    a = 4 * mu * b / (3 * kappa * outer ** 3)
    r = np.linalg.norm(points, axis=1)
    return points / r[:, None] * (a * r + b / r ** 2)[:, None]


def sphere_error(element: str, nu: float, level: int = 2, node_layers: int = 3) -> float:
    """RMS error of the FEM field (with ``element``) against Lamé's, over every node, / u0."""
    from craniosim.reference.fem import solve_fem

    nodes, prisms, inner = thick_sphere(level, node_layers)
    exact = lame_sphere(nodes, nu)
    res = solve_fem(nodes, prisms, np.zeros(prisms.shape[0], np.int64), [15.0], [nu], inner, nodes[inner] + exact[inner],
                    element=element, cg_rtol=1e-12)
    assert res.info["element"] == element
    return float(np.sqrt(np.mean(np.sum((res.positions - nodes - exact) ** 2, axis=1))) / 0.5)


def test_nearly_incompressible_sphere_locks_p1_not_the_mean_dilatation_elements():
    """Lamé's thick sphere (radii 10 / 15 mm, 3 node layers, the inner surface moved
    0.5 mm outward, nu = 0.499): linear tetrahedra lock (13 % RMS error of the field,
    measured), the elements with the dilatation averaged over each prism do not (0.3-0.5 %),
    the nodally averaged ones in between (7 %); refined laterally the mean dilatation
    element's error halves (0.40 -> 0.19 %) and it hardly depends on Poisson's ratio."""
    err = {e: sphere_error(e, 0.499) for e in ("p1", "bbar", "anp", "esbbar", "esnp")}
    assert err["p1"] > 0.1
    assert err["bbar"] < 0.01 and err["esbbar"] < 0.01
    assert err["anp"] < 0.6 * err["p1"] and err["esnp"] < 0.6 * err["p1"]
    assert sphere_error("bbar", 0.499, level=3) < 0.6 * err["bbar"]
    assert sphere_error("bbar", 0.45) < 0.01 and sphere_error("p1", 0.45) > 0.04  # p1 0.053 at 0.45


def _irregular_block():
    rng = np.random.default_rng(11)
    model = block(2, 2, materials=[Material(youngs_kpa=15.0, poisson=0.45), Material(youngs_kpa=40.0, poisson=0.49)])
    model.nodes += rng.uniform(-0.8, 0.8, size=model.nodes.shape)
    return model


@pytest.mark.parametrize("element", ["p1", "bbar", "anp", "esnp", "esbbar", "fsbbar"])
def test_element_is_symmetric_positive_definite_and_rigid_motions_cost_nothing(element):
    from craniosim.elastic import ELEMENTS

    assert element in ELEMENTS
    model = _irregular_block()
    eng = ElasticEngine(model, element=element)
    assert eng.info["element"] == element
    k = eng.k.toarray()
    x = eng.mesh.nodes - eng.mesh.nodes.mean(axis=0)
    rigid = [np.tile(np.eye(3)[i], (x.shape[0], 1)) for i in range(3)] + [np.cross(np.eye(3)[i], x) for i in range(3)]
    for r in rigid:
        assert np.abs(k @ r.ravel()).max() < 1e-10 * np.abs(k).max() * np.abs(r).max()
    np.testing.assert_allclose(k, k.T, atol=1e-12 * np.abs(k).max())
    free = np.setdiff1d(np.arange(x.shape[0]), model.bone_nodes)
    fd = (3 * free[:, None] + np.arange(3)).ravel()
    lo = np.linalg.eigvalsh(k[np.ix_(fd, fd)])
    assert lo[0] > 1e-6 * lo[-1]  # positive definite with the bone held
    # and positive semi-definite on the whole: six zero modes, no negative one
    full = np.linalg.eigvalsh(k)
    assert full[0] > -1e-9 * full[-1] and np.count_nonzero(full < 1e-9 * full[-1]) == 6


def test_elements_reduce_to_p1_when_nothing_is_averaged():
    """The deviatoric / volumetric split with every tetrahedron its own domain is the
    linear tetrahedron: 2 mu dev eps : dev eps + kappa (tr eps)^2 = 2 mu eps : eps + lam (tr eps)^2."""
    from scipy.sparse import diags

    from craniosim.elastic import (divergence_operator, element_stiffness, lame, smoothing_groups, strain_operators,
                                   tetrahedra)

    model = _irregular_block()
    t = tetrahedra(model.nodes, model.prisms)
    lam, mu = lame(np.array([15.0, 40.0]), np.array([0.45, 0.49]))
    lam_t, mu_t = lam[model.prism_layer[t.tet_prism]], mu[model.prism_layer[t.tet_prism]]
    a = smoothing_groups(t.tets, t.tet_prism, model.nodes.shape[0], "tet")
    assert a.shape == (t.tets.shape[0],) * 2 and np.array_equal(a.toarray(), np.eye(a.shape[0]))
    ops = strain_operators(model.nodes, t.tets, t.volume)
    div = divergence_operator(model.nodes, t.tets, t.volume)
    w = 2.0 * mu_t / t.volume
    k = sum(op.T @ diags(w * (1.0 if c < 3 else 2.0)) @ op for c, op in enumerate(ops))
    k = k + div.T @ diags((lam_t + 2.0 * mu_t / 3.0 - 2.0 * mu_t / 3.0) / t.volume) @ div
    p1 = element_stiffness(model.nodes, t, lam_t, mu_t, "p1")
    np.testing.assert_allclose(k.toarray(), p1.toarray(), atol=1e-10 * abs(p1).max())
    # every domain kind's weights sum to 1 per tetrahedron, and the domains count as they should
    for kind, count in (("prism", model.prisms.shape[0]), ("node", model.nodes.shape[0])):
        g = smoothing_groups(t.tets, t.tet_prism, model.nodes.shape[0], kind)
        assert g.shape[0] == count
        np.testing.assert_allclose(np.asarray(g.sum(axis=0)).ravel(), 1.0)
    with pytest.raises(SolverError):
        smoothing_groups(t.tets, t.tet_prism, model.nodes.shape[0], "cell")


@pytest.mark.parametrize("element", ["bbar", "anp", "esnp", "esbbar", "fsbbar"])
def test_compiled_stiffness_equals_the_sparse_products(phantom_model, element):
    """:func:`craniosim.elastic_kernels.smoothed_stiffness_kernel` (one node row at a time)
    is the sparse-product assembly to rounding, and symmetric to the last bit, on an
    irregular block and on the phantom (lips cracked, slivers) on the same sparsity; on a
    regular block (axis-aligned tetrahedra, whose entries cancel to exactly zero in one
    summation order and to rounding in another) the patterns differ by such entries only."""
    from craniosim.elastic import element_stiffness, lame, stiffness_by_products, tetrahedra

    for model, same_pattern in ((_irregular_block(), True), (block(3, 2), False), (phantom_model, True)):
        mesh = tissue_mesh(model)
        t = tetrahedra(mesh.nodes, mesh.prisms)
        lam, mu = lame(mesh.youngs_kpa, mesh.poisson)
        layer = mesh.prism_layer[t.tet_prism]
        k = element_stiffness(mesh.nodes, t, lam[layer], mu[layer], element)
        ref = stiffness_by_products(mesh.nodes, t, lam[layer], mu[layer], element)
        assert abs(k - ref).max() <= 1e-12 * abs(ref).max()
        assert k.nnz == ref.nnz or not same_pattern
        assert (k != k.T).nnz == 0 and k.has_sorted_indices


def test_strain_and_divergence_of_a_linear_field_are_exact():
    from craniosim.elastic import divergence_operator, strain_operators, tetrahedra

    model = _irregular_block()
    t = tetrahedra(model.nodes, model.prisms)
    a = np.random.default_rng(5).normal(size=(3, 3))
    u = (model.nodes @ a.T).ravel()  # u_i = a_ij x_j, grad u = a
    eps = 0.5 * (a + a.T)
    got = [op @ u / t.volume for op in strain_operators(model.nodes, t.tets, t.volume)]
    for c, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (2, 0))):
        np.testing.assert_allclose(got[c], eps[i, j], atol=1e-12)
    np.testing.assert_allclose(divergence_operator(model.nodes, t.tets) @ u / t.volume, np.trace(a), atol=1e-12)


@pytest.mark.parametrize("element", ["p1", "bbar", "anp", "esnp", "esbbar", "fsbbar"])
def test_patch_test_with_each_element(element):
    """As :func:`test_patch_test` with each element, nearly incompressible: exact inside."""
    model, exact, boundary, inside = _patch_case(poisson=0.49)
    res = ElasticEngine(model, element=element).solve(boundary, exact[boundary])
    np.testing.assert_allclose(res.positions[inside], exact[inside], atol=1e-9)


@pytest.mark.parametrize("element", ["bbar", "anp", "esnp", "esbbar", "fsbbar"])
def test_engine_equals_fem_with_each_element(phantom_model, element):
    bc = surgery_setup(phantom_model, preset("setback", 6))
    el = ElasticEngine(phantom_model, element=element).solve_bc(bc)
    fem = solve_fem_model(phantom_model, bc, cg_rtol=1e-13, element=element)
    assert fem.info["element"] == element
    assert np.abs(el.positions - fem.positions).max() < 1e-6
    assert np.abs(el.ghosts - fem.info["ghost_positions"]).max() < 1e-6
    p1 = ElasticEngine(phantom_model, element="p1").solve_bc(bc)
    assert np.abs(el.positions - p1.positions).max() > 0.01  # a different element, a different answer


def test_element_names_are_checked():
    from craniosim.elastic import DEFAULT_ELEMENT, check_element
    from craniosim.reference.fem import solve_fem

    assert check_element(None) == DEFAULT_ELEMENT == "esbbar"
    with pytest.raises(SolverError):
        ElasticEngine(block(2, 1), element="q2")
    nodes, prisms, inner = thick_sphere(0, 2)
    with pytest.raises(SolverError):  # the neo-Hookean model has linear tetrahedra only
        solve_fem(nodes, prisms, np.zeros(prisms.shape[0], np.int64), [15.0], [0.45], inner, nodes[inner],
                  nonlinear=True, element="bbar")


def test_refinement_converges_when_nearly_incompressible():
    """The smooth bump of :func:`test_refinement_converges_on_a_smooth_problem` at
    Poisson's ratio 0.49, meshes 2 x 1 / 4 x 2 / 8 x 4: P1's successive changes grow
    (measured 0.161, 0.195 mm; once more refined, 0.129), the locking-free elements'
    shrink (bbar 0.107, 0.069, then 0.038; esbbar 0.144, 0.062, then 0.038) toward one
    answer (0.011 mm apart at 8 x 4, 0.002 at 16 x 8, where P1 is 0.06 mm away; at 8 x 4
    P1 is 0.17 mm from bbar)."""
    probes = {}
    for element in ("p1", "bbar", "esbbar"):
        probe = []
        for n, layers in ((2, 1), (4, 2), (8, 4)):
            m = block(n, layers, materials=[Material(youngs_kpa=15.0 * (1 + l), poisson=0.49) for l in range(layers)])
            x = m.nodes
            bone = m.bone_nodes
            bump = np.sin(np.pi * x[bone, 0] / 60.0) * np.sin(np.pi * x[bone, 2] / 40.0)
            res = ElasticEngine(m, element=element).solve(bone, x[bone] + np.c_[bump, -2.0 * bump, 0.0 * bump])
            centre = np.flatnonzero(np.isclose(x[: m.n_region, 0], 30) & np.isclose(x[: m.n_region, 2], 20))[0]
            probe.append(res.positions[centre] - x[centre])
        probes[element] = np.array(probe)
    d = {e: np.linalg.norm(np.diff(p, axis=0), axis=1) for e, p in probes.items()}
    assert d["p1"][1] > d["p1"][0]
    for e in ("bbar", "esbbar"):
        assert d[e][1] < 0.7 * d[e][0]
    assert np.linalg.norm(probes["bbar"][-1] - probes["esbbar"][-1]) < 0.02
    assert np.linalg.norm(probes["p1"][-1] - probes["bbar"][-1]) > 0.1


def test_smoothing_domains_are_numbered_alike_when_a_key_would_overflow(phantom_model):
    """The edge and face domains are numbered by one int64 key per sorted node tuple; past
    the key's range (over about 2 million nodes for faces) by the rows themselves, in the
    same lexicographic order."""
    from craniosim.elastic import smoothing_groups, tetrahedra, tissue_mesh

    mesh = tissue_mesh(phantom_model)
    t = tetrahedra(mesh.nodes, mesh.prisms)
    for kind in ("edge", "face"):
        a = smoothing_groups(t.tets, t.tet_prism, mesh.nodes.shape[0], kind)
        b = smoothing_groups(t.tets, t.tet_prism, 3_000_000, kind)  # 3e6^3 > 2^62: the row path
        assert a.shape == b.shape and (a != b).nnz == 0
