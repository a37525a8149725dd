"""The tissue block's outer boundary and the MSC sources: the prediction is continuous in the moves."""

from __future__ import annotations

import numpy as np

from craniosim.segment import PIECE_NONE
import pytest

from craniosim.engine import solve as engine_solve
from craniosim.engine import solve_setup
from craniosim.geometry import apply_transform
from craniosim.plan import DIRECTIONS, Move, preset
from craniosim.simulate import skin_after
from craniosim.surgery import OUTER_MARGIN_MM, model_rim, outer_reach, outer_targets, rim_vertices, surgery_setup

EPS = (1e-3, 0.01, 0.1)
#: A move eps may change the skin by at most C eps (plus float noise).
C = 5.0


def _moves_plus(plan, segment, eps):
    """The plan's moves with ``segment`` moved anterior by ``eps`` more (eps 0: the plan itself)."""
    ant = DIRECTIONS["anterior"]
    out, done = [], False
    for m in plan.moves:
        if m.segment == segment:
            m = Move(m.segment, np.asarray(m.translation, float) + eps * ant, m.rotation_deg, m.axis, m.centre)
            done = True
        out.append(m)
    if not done and eps:
        out.append(Move(segment, eps * ant))
    return tuple(out)


def _skin(model, setup, moves, engine):
    tr = setup.transforms_of(moves, force=True)
    return skin_after(model, solve_setup(model, setup, engine, tr).positions).vertices


def _sweep(model, plan, engine, segments=None):
    setup = surgery_setup(model, plan)
    worst = []
    for seg in segments or setup.segment_names:
        if setup.segment_nodes[seg].size == 0:
            continue
        base = _skin(model, setup, _moves_plus(plan, seg, 0.0), engine)
        for eps in EPS:
            change = float(np.linalg.norm(_skin(model, setup, _moves_plus(plan, seg, eps), engine) - base, axis=1).max())
            worst.append((change - C * eps, seg, eps, change))
    return max(worst)


@pytest.mark.parametrize("plan", [preset("setback", 6), preset("lefort1", 4), preset("bimaxillary")],
                         ids=["setback", "lefort1", "bimaxillary"])
def test_elastic_skin_is_continuous_in_every_segments_move(phantom_model, plan):
    """Moving any segment by eps (0.001, 0.01, 0.1 mm; from no transform at all for a
    segment the plan keeps still) changes the skin by at most 5 eps. Before the side walls
    followed their bone, 0 -> 0.001 mm of proximal_l in the 6 mm setback freed its rim
    rays and moved the skin by 2.0 mm."""
    excess, seg, eps, change = _sweep(phantom_model, plan, "elastic")
    assert excess <= 1e-6, f"{seg} moved {eps} mm changed the skin by {change:.4f} mm"


PLANS = [preset("setback", 6), preset("lefort1", 4), preset("bimaxillary")]
OPERATED = lambda setup: tuple(n for n in setup.segment_names if n != "skull")  # noqa: E731


@pytest.mark.parametrize("plan", PLANS, ids=["setback", "lefort1", "bimaxillary"])
def test_msc_skin_is_continuous_in_every_operated_segments_move(phantom_model, plan):
    """Moving any segment but the skull by eps (0.001, 0.01, 0.1 mm; from no transform at
    all for a segment the plan keeps still: proximal_l/_r in the setback, the mandible in
    the Le Fort I) changes the MSC skin by at most 5 eps. Before every operated segment
    was a wavefront source whether it moved or not (engine.msc_boundary), 0 -> 0.001 mm of
    proximal_l in the 6 mm setback moved the skin by 3.8 mm."""
    excess, seg, eps, change = _sweep(phantom_model, plan, "msc", OPERATED(surgery_setup(phantom_model, plan)))
    assert excess <= 1e-6, f"{seg} moved {eps} mm changed the skin by {change:.4f} mm"


def test_msc_skin_is_continuous_on_vhf(vhf_model):
    """The same on vhf_head_ct.nrrd, 6 mm setback, every segment but the skull (before:
    1.8 mm for proximal_l 0 -> 0.001 mm)."""
    plan = preset("setback", 6)
    excess, seg, eps, change = _sweep(vhf_model, plan, "msc", OPERATED(surgery_setup(vhf_model, plan)))
    assert excess <= 1e-6, f"{seg} moved {eps} mm changed the skin by {change:.4f} mm"


@pytest.mark.xfail(strict=True, reason="MSC: the skull (the fixed frame) is constrained while still and "
                   "driven once it moves (a hold becomes a wavefront source); the switch moves the skin 2.3 mm. "
                   "The planner does not offer the skull unless a plan moves it.")
def test_msc_skin_is_continuous_when_the_skull_starts_to_move(phantom_model):
    excess, seg, eps, change = _sweep(phantom_model, preset("setback", 6), "msc", ("skull",))
    assert excess <= 1e-6, f"{seg} moved {eps} mm changed the skin by {change:.4f} mm"


def test_msc_still_segments_are_wavefront_sources(phantom_model):
    """6 mm setback: the still proximal segments' bone nodes are constrained in the boundary
    conditions every engine gets, and MSC starts its wavefront from them at rest (level 0,
    not moved); the skull's stay constrained (level -2). Segments moved alike predict what
    one segment so moved predicts (the BSSO's three segments moved 2 mm anterior equal the
    unsplit mandible moved 2 mm anterior, bit for bit)."""
    model = phantom_model
    setup = surgery_setup(model, preset("setback", 6))
    prox = np.concatenate([setup.segment_nodes["proximal_l"], setup.segment_nodes["proximal_r"]])
    assert np.isin(prox, setup.constrained).all()
    assert (setup.bodies[prox] >= 0).all() and (setup.bodies[setup.segment_nodes["skull"]] == -1).all()
    res = engine_solve(model, setup.driven, setup.targets, setup.constrained, "msc", bodies=setup.bodies)
    assert (res.native.level[prox] == 0).all()
    np.testing.assert_array_equal(res.positions[prox], model.nodes[prox])
    assert (res.native.level[setup.segment_nodes["skull"]] == -2).all()
    ant = 2.0 * DIRECTIONS["anterior"]
    moves = tuple(Move(s, ant) for s in OPERATED(setup) if setup.segment_nodes[s].size)
    split = _skin(model, setup, moves, "msc")
    whole = surgery_setup(model, preset("none"))
    assert set(OPERATED(whole)) == {"mandible"}
    np.testing.assert_array_equal(split, _skin(model, whole, (Move("mandible", ant),), "msc"))


def test_side_walls_follow_their_bone(phantom_model):
    """6 mm setback: the side walls within 10 mm of the operated segments (every segment but
    the skull) are free, the others are prescribed (held at rest over the still skull);
    with the skull moved 1 mm as well, the prescribed walls over it far from the other
    segments move rigidly with it, and a free wall stays free."""
    model = phantom_model
    plan = preset("setback", 6)
    setup = surgery_setup(model, plan)
    v, nl = model.n_region, model.n_node_layers
    rim = model_rim(model)
    np.testing.assert_array_equal(rim, setup.rim)
    names = list(setup.segment_names)
    dist = setup.rim_distance
    operated = [i for i, n in enumerate(names) if n != "skull"]
    free = (dist[:, operated] <= OUTER_MARGIN_MM).any(axis=1)
    np.testing.assert_array_equal(setup.rim_free, free)
    assert free.any() and (~free).any()
    up = lambda rays: (np.arange(nl - 1)[:, None] * v + rays[None, :]).ravel()  # noqa: E731
    fixed = np.union1d(setup.driven, setup.constrained)
    assert not np.isin(up(rim[free]), fixed).any()  # free walls: neither driven nor held
    assert np.isin(up(rim[~free]), setup.held).all()  # the others, beyond the taper: at rest
    assert np.isin(setup.held, setup.constrained).all() and not np.isin(setup.held, setup.driven).any()
    t = np.eye(4)
    t[:3, 3] = DIRECTIONS["anterior"]
    tr = dict(setup.transforms, skull=t)
    d, tg, c = setup.boundary(tr)
    skull = names.index("skull")
    others = np.delete(dist, skull, axis=1).min(axis=1)
    rigid = ~free & (setup.node_segment[rim] == skull) & (others >= OUTER_MARGIN_MM)
    assert rigid.any()
    at = dict(zip(d.tolist(), tg))
    nodes = up(rim[rigid])
    np.testing.assert_allclose(np.array([at[i] for i in nodes]), model.nodes[nodes] + DIRECTIONS["anterior"], atol=1e-12)
    assert not np.isin(up(rim[free]), np.union1d(d, c)).any()


def test_holes_inside_the_region_are_not_walls(phantom_model):
    """The region's holes (skin triangles dropped where a column tangled) have tissue on
    every side: no outer-boundary rule holds or drives their rays, except the nose's
    (the nasal tip, whose cartilage the layers do not model), which stay walls; the outer
    rim is every boundary vertex of the largest loop."""
    from craniosim.geometry import unique_edges
    from craniosim.tissue import face_regions

    model = phantom_model
    v, nl = model.n_region, model.n_node_layers
    every = rim_vertices(model.region_faces, v)
    rim = model_rim(model)
    assert np.isin(rim, every).all()
    holes = np.setdiff1d(every, rim)
    assert holes.size >= 20  # the phantom: 71 vertices on 16 holes of 3-13 vertices (cheeks, jaw, forehead)
    nose = np.asarray(face_regions(model)["nose"], dtype=bool)
    assert not nose[holes].any() and nose[rim].any()
    e, count = unique_edges(model.region_faces, v, return_counts=True)
    assert np.isin(rim, e[count == 1]).all()
    for outer in ("still", "fixed"):
        setup = surgery_setup(model, preset("mouth_opening", 20), force=True, outer=outer)
        up = (np.arange(nl - 1)[:, None] * v + holes[None, :]).ravel()  # skin and inner layers
        assert not np.isin(up, np.union1d(setup.held, setup.driven)).any(), outer
        assert not np.isin(up, setup.constrained).any(), outer


def test_outer_targets_share_the_move_continuously():
    """Two rays 5 mm apart on two segments: the shares follow (1 - d/h)^2 normalised; the
    identity moves like no transform; the prescription scales with the move."""
    x = np.array([[0.0, 0, 1], [5, 0, 1], [0, 0, 0], [5, 0, 0]])
    d = np.array([[0.0, 5.0], [5.0, 0.0]])
    owned = np.array([True, True])

    def moved(a, h=10.0, other=None):
        t = np.eye(4)
        t[0, 3] = a
        idx, tg = outer_targets(x, np.array([0, 1]), 2, 2, d, [t, other], owned, h)
        return idx, tg - x[idx]

    idx, u = moved(1.0)
    assert idx.tolist() == [0, 1]  # the bone layer (2, 3) follows its segment as bone nodes
    w = 0.25  # (1 - 5 / 10)^2
    np.testing.assert_allclose(u[:, 0], [1 / (1 + w), w / (1 + w)])
    np.testing.assert_allclose(moved(1e-3)[1], 1e-3 * u)  # linear in the move
    np.testing.assert_array_equal(moved(1.0, other=np.eye(4))[1], u)  # identity == no transform
    np.testing.assert_array_equal(moved(1.0, h=5.0)[1][:, 0], [1.0, 0.0])  # beyond the taper: its own bone only
    idx, tg = outer_targets(x, np.array([0, 1]), 2, 2, d, [None, None], np.array([False, True]), 10.0)
    assert idx.tolist() == [0, 1, 2] and np.array_equal(tg, x[idx])  # a ray with no bone: all its nodes


def test_mouth_opening_frees_the_walls_beside_the_jaw(phantom_model):
    """20 degree mouth opening (chin about 30 mm): the walls within 10 mm of the jaw are free,
    the others lie over the skull and are held at rest (brute force); the driven nodes are
    the jaw's bone nodes only, at every fraction of the move."""
    model = phantom_model
    setup = surgery_setup(model, preset("mouth_opening", 20), force=True)
    v, nl = model.n_region, model.n_node_layers
    jaw = setup.segment_nodes["mandible"]
    rim = model_rim(model)
    bone = model.nodes[(nl - 1) * v + rim]
    gap = np.linalg.norm(bone[:, None, :] - model.nodes[jaw][None, :, :], axis=2).min(axis=1)
    # a ray with no bone (a free margin node) is measured on the skin
    no_bone = np.asarray(model.attachment)[rim] == PIECE_NONE
    assert no_bone.any()
    skin_gap = np.linalg.norm(model.nodes[rim][:, None, :] - model.nodes[jaw % v][None, :, :], axis=2).min(axis=1)
    gap[no_bone] = skin_gap[no_bone]
    np.testing.assert_array_equal(setup.rim_free, gap <= OUTER_MARGIN_MM)
    expect = np.setdiff1d((np.arange(nl)[:, None] * v + rim[gap > OUTER_MARGIN_MM][None, :]).ravel(), setup.driven)
    np.testing.assert_array_equal(setup.held, expect)
    np.testing.assert_array_equal(setup.driven, np.sort(jaw))
    np.testing.assert_array_equal(setup.at_fraction(0.3)[0], setup.driven)


def test_a_margin_ray_is_judged_by_the_bone_beside_it(vhf_model):
    """A rim ray of the free margin (no bone found under it: its bottom node is a fill
    point) takes the side wall and the segment of the nearest column on found bone, on the
    skin (surgery.margin_columns). On vhf_head_ct.nrrd one such ray by the gonial angle,
    its skin 4.4 mm from skin over the mandible, has its fill point 17.3 mm from the
    mandible's bone nodes: judged from the fill point its wall was held at rest, alone in
    that stretch of rim, and a 20 degree mouth opening turned 18 prisms inside out beside
    it with MSC (the elastic engine 6); judged by the bone beside it its wall is free and
    its bottom goes with the mandible (measured: MSC 7, the elastic engine 1, with the
    paper's mean fill depth; with the local fill depth, the default, MSC 1 and 0). Rays
    held before are free now: two with the local fill depth (fill points 12.8 and 15.5 mm
    from the jaw's bone), five with the mean depth (10.6-17.3 mm)."""
    from scipy.spatial import cKDTree

    from craniosim.simulate import simulate
    from craniosim.surgery import margin_columns, operated_rim

    m = vhf_model
    v, nl = m.n_region, m.n_node_layers
    anchor = margin_columns(m)
    rim = model_rim(m)
    judged = rim[anchor[rim] != rim]
    assert judged.size >= 5 and (np.asarray(m.attachment)[judged] == PIECE_NONE).all()
    assert (np.asarray(m.attachment)[anchor[judged]] != PIECE_NONE).all()
    assert (np.linalg.norm(m.nodes[judged] - m.nodes[anchor[judged]], axis=1) <= 5.0).all()
    setup = surgery_setup(m, preset("mouth_opening", 20), force=True)
    assert (setup.node_segment[judged] == setup.node_segment[anchor[judged]]).all()
    # the rule before: the wall judged from the ray's own fill point
    jaw = np.setdiff1d(setup.segment_nodes["mandible"], (nl - 1) * v + judged)  # as the rule before had them
    own = cKDTree(m.nodes[jaw]).query(m.nodes[(nl - 1) * v + rim])[0]
    free_now = operated_rim(setup)
    pinned = np.flatnonzero(free_now & (own > OUTER_MARGIN_MM))
    assert pinned.size >= 2 and np.isin(rim[pinned], judged).all()
    assert own[pinned].max() > 15.0  # measured: 2 rays, 12.8 and 15.5 mm
    assert not np.isin(rim[pinned], setup.held % v).any()
    gonial = rim[pinned[np.argmax(own[pinned])]]
    assert setup.node_segment[gonial] == setup.segment_names.index("mandible")
    msc = simulate(m, preset("mouth_opening", 20), force=True, engine="msc").stats["prisms"]
    elastic = simulate(m, preset("mouth_opening", 20), force=True, engine="elastic").stats["prisms"]
    assert msc["inverted_outside_osteotomy"] <= 1 and elastic["inverted_outside_osteotomy"] == 0
    # in a BSSO setback the gonial ray's bottom stays with the still proximal segment
    back = surgery_setup(m, preset("setback", 6))
    assert (nl - 1) * v + gonial in back.constrained
    assert back.segment_names[back.node_segment[gonial]].startswith("proximal")


def test_a_column_without_bone_follows_bone_of_its_own_jaw(phantom_model):
    """The follow rule ties a column without bone to the segment of the nearest bottom node
    on found bone *of its own jaw* (its ray's side of the lip level, as the build aims
    it). The phantom's lower lip at the stomion has one such column: its estimated
    bottom lies 5.3 mm from a column on the skull above the lip level, but it is lower
    lip, and in a BSSO setback it goes with the distal segment."""
    from scipy.spatial import cKDTree

    from craniosim.surgery import FOLLOW_MM

    m = phantom_model
    v, nl = m.n_region, m.n_node_layers
    setup = surgery_setup(m, preset("setback", 6))
    names = list(setup.segment_names)
    att = np.asarray(m.attachment)
    bottom = m.nodes[(nl - 1) * v + np.arange(v)]
    upper = m.nodes[:v, 2] > m.landmarks.lip_z
    found, loose = np.flatnonzero(att != PIECE_NONE), np.flatnonzero(att == PIECE_NONE)
    dist, near = cKDTree(bottom[found]).query(bottom[loose])
    crossed = (upper[found[near]] != upper[loose]) & (dist <= FOLLOW_MM)
    lip = loose[crossed & ~upper[loose]]
    assert lip.size == 1 and abs(m.nodes[lip[0], 2] - m.landmarks.lip_z) < 1.0
    assert names[setup.node_segment[found[near[loose == lip[0]]][0]]] == "skull"  # nearest of any jaw
    assert names[setup.node_segment[lip[0]]] == "distal"
    # every column the rule tied lies within FOLLOW_MM of a bottom on found bone of its own
    # jaw and segment
    rim = model_rim(m)
    for r in np.setdiff1d(loose[setup.node_segment[loose] >= 0], rim):
        same = found[(upper[found] == upper[r]) & (setup.node_segment[found] == setup.node_segment[r])]
        assert np.linalg.norm(bottom[same] - bottom[r], axis=1).min() <= FOLLOW_MM
