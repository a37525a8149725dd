"""Anatomical osteotomies: BSSO, Le Fort I, genioplasty, bimaxillary, mouth opening.

Each preset must move the intended segment and only it, the BSSO must leave the
condyles and rami exactly in place, the attachments must follow the cut (soft tissue
over the chin belongs to the chin segment), and plan files with osteotomies round trip.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from craniosim.cephalometry import LANDMARKS
from craniosim.errors import PlanError
from craniosim.plan import (
    CONDYLE_SEAT_MM,
    Move,
    Plan,
    load_plan,
    named_points,
    plan_from_dict,
    plan_to_dict,
    preset,
    resolve,
)
from craniosim.segment import PIECE_MANDIBLE, PIECE_SKULL
from craniosim.simulate import simulate
from craniosim.surgery import moved_bone, surgery_setup


@pytest.fixture(scope="module")
def model(phantom_model):
    assert phantom_model.cephalometry is not None
    return phantom_model


def _vertices_of(setup, name):
    i = setup.segment_names.index(name)
    return np.unique(setup.model.bone.faces[setup.face_segment == i])


def _segment_at(setup, point):
    """The segment of the bone face nearest to a point (how landmarks ride on segments)."""
    bone = setup.model.bone
    c = bone.vertices[bone.faces].mean(axis=1)
    return setup.segment_names[setup.face_segment[int(np.argmin(np.linalg.norm(c - point, axis=1)))]]


def _moved_vertices(setup):
    """(segment name -> max vertex displacement in mm) of the bone after the plan."""
    bone, seg = moved_bone(setup)
    out = {}
    for i, name in enumerate(setup.segment_names):
        rest = setup.model.bone.faces[setup.face_segment == i]
        post = bone.faces[seg == i]
        if not rest.size:
            continue
        # moved_bone keeps each segment's faces in order: compare corner by corner
        d = np.linalg.norm(bone.vertices[post] - setup.model.bone.vertices[rest], axis=2)
        out[name] = float(d.max())
    return out


def test_bsso_leaves_condyles_and_rami_in_place(model):
    setup = surgery_setup(model, preset("setback", 6))
    assert setup.segment_names[:3] == ("proximal_l", "proximal_r", "distal")
    moved = _moved_vertices(setup)
    # the proximal segments (condyle, coronoid, ramus) and the skull: exactly in place
    assert moved["proximal_l"] == 0.0 and moved["proximal_r"] == 0.0 and moved["skull"] == 0.0
    assert moved["distal"] == pytest.approx(6.0, abs=1e-9)
    assert "mandible" not in moved  # the split takes the whole mandible
    assert setup.condyle_shift_mm == {"condyle_l": 0.0, "condyle_r": 0.0}
    pts = setup.points
    bone = model.bone
    for side in ("l", "r"):
        prox = bone.vertices[_vertices_of(setup, f"proximal_{side}")]
        # the condylion, coronoid tip and gonion lie on their proximal segment
        for lm in (f"condylion_{side}", f"coronoid_{side}", f"gonion_{side}"):
            assert np.linalg.norm(prox - pts[lm], axis=1).min() < 3.0, lm
            assert _segment_at(setup, pts[lm]) == f"proximal_{side}", lm
        # and the molar region and chin do not
        for lm in (f"mental_foramen_{side}", "pogonion"):
            assert np.linalg.norm(prox - pts[lm], axis=1).min() > 5.0, lm
    for lm in ("pogonion", "menton", "b_point", "lower_incisor", "mental_foramen_l", "mental_foramen_r"):
        assert _segment_at(setup, pts[lm]) == "distal", lm
    # the soft tissue attached to the rami stays: those nodes are constrained
    prox_nodes = np.concatenate([setup.segment_nodes["proximal_l"], setup.segment_nodes["proximal_r"]])
    assert prox_nodes.size and set(prox_nodes.tolist()) <= set(setup.constrained.tolist())


@pytest.mark.parametrize("name, amount, params, segment, translation, rotation", [
    ("setback", 6.0, {}, "distal", [0.0, 6.0, 0.0], 0.0),
    ("advancement", 5.0, {}, "distal", [0.0, -5.0, 0.0], 0.0),
    ("lefort1", 4.0, {"impaction": 2.0}, "maxilla", [0.0, -4.0, 2.0], 0.0),
    ("lefort1_impaction", 3.0, {}, "maxilla", [0.0, 0.0, 3.0], 0.0),
    ("lefort1_setback", 3.0, {}, "maxilla", [0.0, 3.0, 0.0], 0.0),
    ("lefort1", 0.0, {"cant": 3.0}, "maxilla", [0.0, 0.0, 0.0], 3.0),
    ("genioplasty", 5.0, {"vertical": -2.0}, "chin", [0.0, -5.0, -2.0], 0.0),
    ("genioplasty_setback", 3.0, {}, "chin", [0.0, 3.0, 0.0], 0.0),
    ("mouth_opening", 15.0, {}, "mandible", [0.0, 0.0, 0.0], 15.0),
])
def test_each_preset_moves_its_segment_and_only_it(model, name, amount, params, segment, translation, rotation):
    plan = preset(name, amount, **params)
    setup = surgery_setup(model, plan)
    assert sorted(setup.transforms) == [segment]
    mv = plan.moves[0]
    assert mv.translation.tolist() == pytest.approx(translation) and mv.rotation_deg == rotation
    moved = _moved_vertices(setup)
    for other, d in moved.items():
        if other != segment:
            assert d == 0.0, other
    assert moved[segment] > 1.0
    # the driven nodes are exactly the segment's attachment nodes
    assert np.array_equal(setup.driven, np.sort(setup.segment_nodes[segment]))


def test_segments_hold_their_landmarks(model):
    pts = named_points(model.bone, model.bone_piece, model.landmarks, model.cephalometry)
    lf = surgery_setup(model, preset("lefort1", 4))
    maxilla = model.bone.vertices[_vertices_of(lf, "maxilla")]
    assert lf.segment_names == ("maxilla", "skull", "mandible")
    for lm in ("upper_incisor", "a_point", "ans"):  # the traditional cut carries the ANS
        assert _segment_at(lf, pts[lm]) == "maxilla", lm
    for lm in ("nasion", "condylion_l", "pogonion"):
        assert _segment_at(lf, pts[lm]) != "maxilla", lm
    assert np.linalg.norm(maxilla - pts["nasion"], axis=1).min() > 20.0
    # the maxilla is the skull below the cut and in front of the pterygomaxillary plane
    s, a = model.cephalometry.frame.superior, model.cephalometry.frame.anterior
    cen = model.bone.vertices[model.bone.faces].mean(axis=1)
    mx = cen[lf.face_segment == lf.segment_names.index("maxilla")]
    assert (mx @ s).max() <= pts["lefort1"] @ s and (mx @ a).min() >= pts["lefort1_back"] @ a
    assert pts["lefort1"] @ s == pytest.approx(pts["ans"] @ s + 3.0)
    keep = surgery_setup(model, preset("lefort1", 4, keep_ans=True))
    kept = cen[keep.face_segment == keep.segment_names.index("maxilla")]
    assert (kept @ s).max() < (mx @ s).max() - 5.0  # the ANS-preserving cut is lower
    assert _segment_at(keep, pts["ans"]) == "skull"
    g = surgery_setup(model, preset("genioplasty", 5))
    chin = model.bone.vertices[_vertices_of(g, "chin")]
    for lm in ("pogonion", "menton", "gnathion"):
        assert _segment_at(g, pts[lm]) == "chin", lm
    for lm in ("b_point", "lower_incisor", "gonion_l"):
        assert _segment_at(g, pts[lm]) == "mandible", lm
    for side in ("l", "r"):  # the cut passes below the mental foramina (the nerve stays out)
        mf = pts[f"mental_foramen_{side}"]
        assert (mf - pts["genioplasty"]) @ pts["genioplasty_normal"] < -3.0
    assert np.linalg.norm(chin - pts["lower_incisor"], axis=1).min() > 8.0  # the teeth stay


def test_bimaxillary_moves_maxilla_and_distal(model):
    plan = preset("bimaxillary", 4, mandible_setback=3)
    assert plan.name == "bimaxillary: Le Fort I advancement 4 mm + BSSO setback 3 mm"
    setup = surgery_setup(model, plan)
    assert sorted(setup.transforms) == ["distal", "maxilla"]
    moved = _moved_vertices(setup)
    assert moved["proximal_l"] == moved["proximal_r"] == moved["skull"] == 0.0
    assert moved["maxilla"] == pytest.approx(4.0) and moved["distal"] == pytest.approx(3.0)


def test_soft_tissue_over_the_chin_belongs_to_the_chin(model):
    """Ray attachments follow the osteotomy: bone faces are labelled per segment, so the
    tissue over the chin segment is driven with it and the tissue over the rest of the
    mandible is not."""
    setup = surgery_setup(model, preset("genioplasty", 5))
    chin = setup.segment_names.index("chin")
    bf = np.asarray(model.bone_face)
    on_chin = (bf >= 0) & (setup.face_segment[np.maximum(bf, 0)] == chin)
    assert on_chin.sum() > 20
    nodes = model.bone_nodes
    assert set(nodes[on_chin].tolist()) <= set(setup.driven.tolist())
    on_mand = (bf >= 0) & (setup.face_segment[np.maximum(bf, 0)] == setup.segment_names.index("mandible"))
    assert set(nodes[on_mand].tolist()) <= set(setup.constrained.tolist())
    # the skin node nearest the soft pogonion rides on the chin segment
    sp = model.cephalometry["soft_pogonion"]
    r = int(np.argmin(np.linalg.norm(model.nodes[: model.n_region] - sp, axis=1)))
    assert setup.node_segment[r] == chin
    res = simulate(model, preset("genioplasty", 5))
    d = res.displacement[model.region_vertices[r]]
    assert d[1] < -2.0  # forward with the chin


def test_whole_mandible_translation_unseats_the_condyles(model):
    whole = Plan("whole mandible back", moves=(Move("mandible", np.array([0.0, 3.0, 0.0])),))
    with pytest.raises(PlanError, match="condyle 3.0 mm out of its glenoid fossa"):
        surgery_setup(model, whole)
    forced = surgery_setup(model, whole, force=True)
    assert forced.condyle_shift_mm["condyle_l"] == pytest.approx(3.0)
    small = Plan("seat", moves=(Move("mandible", np.array([0.0, 0.5 * CONDYLE_SEAT_MM, 0.0])),))
    assert surgery_setup(model, small).condyle_shift_mm["condyle_r"] == pytest.approx(0.5 * CONDYLE_SEAT_MM)
    # a proximal segment moved forward unseats its condyle too
    plan = preset("setback", 6)
    bad = Plan(plan.name, plan.segments, plan.moves + (Move("proximal_l", np.array([0.0, -4.0, 0.0])),))
    with pytest.raises(PlanError, match="proximal_l"):
        surgery_setup(model, bad)
    # mouth opening rotates about the condylar axis: allowed
    assert max(surgery_setup(model, preset("mouth_opening", 20)).condyle_shift_mm.values()) < 1e-9
    # after a BSSO the mandible is split: moving it is an error that says what to move
    with pytest.raises(PlanError, match="proximal_l, proximal_r, distal"):
        surgery_setup(model, Plan("x", plan.segments, (Move("mandible", np.array([0.0, 1.0, 0.0])),)))


def test_osteotomies_need_landmarks(model):
    import dataclasses

    bare = dataclasses.replace(model, cephalometry=None)
    with pytest.raises(PlanError, match="bsso osteotomy is placed by the cephalometric landmarks"):
        surgery_setup(bare, preset("setback", 6))
    # plans with explicit planes still work without landmarks (crude pogonion / menton)
    assert "chin" in surgery_setup(bare, preset("genioplasty", 5, height=12.0)).transforms


def test_named_points_are_the_cephalometric_landmarks(model):
    pts = named_points(model.bone, model.bone_piece, model.landmarks, model.cephalometry)
    for name, lm in model.cephalometry.landmarks.items():
        if lm.status != "missing":
            assert np.array_equal(pts[name], lm.position), name
    assert set(LANDMARKS) - {k for k, v in model.cephalometry.landmarks.items() if v.status == "missing"} <= set(pts)
    from craniosim.phantom import ground_truth_landmarks

    gt = ground_truth_landmarks()
    assert np.linalg.norm(pts["pogonion"] - gt["pogonion"]) < 2.0
    assert np.linalg.norm(pts["menton"] - gt["menton"]) < 2.0


@pytest.mark.parametrize("text", [
    "name: t\nosteotomies: [bsso]\nmoves: [{segment: distal, translate: {posterior: 6}}]\n",
    "osteotomies: [lefort1, bsso]\nmoves: [{segment: maxilla, translate: {anterior: 3, superior: 2}},"
    " {segment: distal, translate: {posterior: 4}}]\n",
    "osteotomies: [{type: lefort1, keep_ans: true}]\nmoves: [{segment: maxilla, rotate: {degrees: 2, axis: anterior,"
    " about: upper_incisor}}]\n",
    "osteotomies: [genioplasty]\nmoves: [{segment: chin, translate: {anterior: 5, superior: 1}}]\n",
    "preset: bimaxillary\namount: 3\nparams: {mandible_setback: 2}\n",
])
def test_plan_files_with_osteotomies_round_trip(model, tmp_path, text):
    path = tmp_path / "plan.yaml"
    path.write_text(text)
    plan = load_plan(path)
    pts = named_points(model.bone, model.bone_piece, model.landmarks, model.cephalometry)
    direct = surgery_setup(model, plan)
    for again in (plan_from_dict(json.loads(json.dumps(plan_to_dict(plan)))),  # with named planes
                  plan_from_dict(json.loads(json.dumps(plan_to_dict(resolve(plan, pts)))))):  # LPS planes
        setup = surgery_setup(model, again)
        assert setup.segment_names == direct.segment_names
        assert np.array_equal(setup.face_segment, direct.face_segment)
        np.testing.assert_allclose(setup.targets, direct.targets, atol=1e-5)


def test_bad_osteotomy_entries(tmp_path):
    with pytest.raises(PlanError, match="unknown osteotomy"):
        plan_from_dict({"osteotomies": ["lefort3"], "moves": [{"segment": "x", "translate": [0, 0, 0]}]})
    with pytest.raises(PlanError, match="needs a 'type'"):
        plan_from_dict({"osteotomies": [{"keep_ans": True}]})
    with pytest.raises(PlanError, match="unknown key 'depth'"):
        plan_from_dict({"osteotomies": [{"type": "bsso", "depth": 3}]})
    with pytest.raises(PlanError, match="keep_ans: expected true or false"):
        plan_from_dict({"osteotomies": [{"type": "lefort1", "keep_ans": 3}]})
    with pytest.raises(PlanError, match="rest segment"):
        plan_from_dict({"segments": [{"name": "d", "piece": "mandible", "rest": True, "cuts": [{"point": [0, 0, 0],
                                                                                                "normal": "left"}]}]})
    with pytest.raises(PlanError, match="unknown parameter"):
        preset("setback", 6, impaction=2)


def test_model_files_keep_the_landmarks(model, model_dir):
    from craniosim.tissue import load_model

    again = load_model(model_dir)
    assert again.cephalometry is not None
    for name, lm in model.cephalometry.landmarks.items():
        b = again.cephalometry.landmarks[name]
        assert b.status == lm.status and np.array_equal(np.isnan(b.position), np.isnan(lm.position))
        assert np.allclose(b.position[np.isfinite(b.position)], lm.position[np.isfinite(lm.position)])
    assert (model_dir / "landmarks.mrk.json").is_file()
    assert again.landmarks.source["lip_z"] == "cephalometry"
    assert again.landmarks.lip_z == pytest.approx(model.cephalometry.lip_z)
    # plans resolve the same on the reloaded model
    a, b = surgery_setup(model, preset("bimaxillary")), surgery_setup(again, preset("bimaxillary"))
    assert np.array_equal(a.face_segment, b.face_segment)


def test_vhf_lip_level_is_the_cephalometric_stomion(vhf_model):
    """vhf_head_ct.nrrd (closed lips, edentulous): the lip level is the notch between the
    lips on the mid-sagittal section (59.4 mm), not the mesh detector's 64.9 mm."""
    lm = vhf_model.landmarks
    assert lm.source["lip_z"] == "cephalometry"
    assert lm.lip_z == pytest.approx(vhf_model.cephalometry.lip_z)
    assert 58.0 < lm.lip_z < 61.0
    setup = surgery_setup(vhf_model, preset("setback", 6))
    assert max(setup.condyle_shift_mm.values()) == 0.0
    assert setup.segment_nodes["proximal_l"].size and setup.segment_nodes["distal"].size


@pytest.mark.parametrize("which", ["phantom_model", "vhf_model"])
def test_genioplasty_cuts_below_the_foramina_and_the_soft_chin_rides_on_the_chin(which, request):
    """The genioplasty cut runs where surgeons cut: above pogonion and menton (the chin
    segment holds both), below B point and 3-5 mm below the mental foramina. The soft
    tissue in front of pogonion stands on the chin segment it covers: its columns run
    perpendicular to the chin (from the soft pogonion's 5 mm neighbourhood, within 2 mm of
    the skin node's height), not up toward the lower centre, which on vhf_head_ct.nrrd
    tied 4 of the 5 nearest columns to the still mandible 3-5 mm above the pogonion."""
    m = request.getfixturevalue(which)
    ceph = m.cephalometry
    setup = surgery_setup(m, preset("genioplasty", 5))
    p0, n = setup.points["genioplasty"], setup.points["genioplasty_normal"]

    def depth(name):  # mm on the chin's side of the cut
        return float((ceph[name] - p0) @ n)

    assert 3.0 <= depth("pogonion") < depth("menton")
    assert depth("b_point") <= -2.0
    for side in "lr":
        assert -5.0 < depth(f"mental_foramen_{side}") < -3.0
    chin = setup.segment_names.index("chin")
    skin = m.nodes[: m.n_region]
    near = np.flatnonzero(np.linalg.norm(skin - ceph["soft_pogonion"], axis=1) < 5.0)
    assert near.size >= 3
    bf = np.asarray(m.bone_face)[near]
    assert (bf >= 0).all() and (setup.face_segment[bf] == chin).all()
    assert (setup.node_segment[near] == chin).all()
    rise = (m.nodes[np.asarray(m.bone_nodes)[near]] - skin[near]) @ np.asarray(ceph.frame.superior)
    assert np.abs(rise).max() < 2.0
