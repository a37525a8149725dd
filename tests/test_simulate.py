"""Surgery end to end on the phantom: boundary conditions, predictions, outputs, CLI errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from craniosim.cli import main
from craniosim.engine import DEFAULT_ENGINE, ENGINES
from craniosim.plan import Move, Plan, preset
from craniosim.segment import PIECE_MANDIBLE, PIECE_NONE
from craniosim.simulate import simulate
from craniosim.surgery import FOLLOW_MM, surgery_setup
from craniosim.tissue import face_regions, prism_volumes


@pytest.fixture(scope="module")
def model(phantom_model):
    return phantom_model


def test_boundary_conditions_of_a_setback(model):
    """A BSSO setback: nodes on the distal segment are driven 6 mm back, nodes on the
    proximal segments (rami, condyles) and the skull are constrained; free bottom nodes
    follow the nearest attached one within FOLLOW_MM, except a nose-rule model's boneless
    nose columns, which stay free."""
    bc = surgery_setup(model, preset("setback", 6))
    bottom = model.bone_nodes
    names = bc.segment_names
    seg = bc.node_segment
    attached = np.asarray(model.attachment) != PIECE_NONE
    distal = bottom[(seg == names.index("distal")) & attached]
    proximal = bottom[np.isin(seg, [names.index("proximal_l"), names.index("proximal_r")]) & attached]
    assert distal.size and proximal.size
    assert set(distal.tolist()) <= set(bc.driven.tolist())
    assert set(proximal.tolist()) <= set(bc.constrained.tolist())
    mand = bottom[np.asarray(model.attachment) == PIECE_MANDIBLE]
    free = bottom[np.asarray(model.attachment) == PIECE_NONE]
    # every mandible node is on the distal or a proximal segment
    assert set(mand.tolist()) <= set(distal.tolist()) | set(proximal.tolist())
    # second-pass nodes join the nearest attached node's segment within FOLLOW_MM, else stay free
    # (the driven nodes also hold the rim nodes the side walls move: upper nodes, and the
    # bottom nodes of rim rays with no segment)
    on_bone = np.isin(bc.driven, bottom[seg >= 0])
    followers = set(bc.driven[on_bone].tolist()) - set(distal.tolist())
    assert followers <= set(free.tolist())
    assert np.allclose(bc.targets[on_bone] - model.nodes[bc.driven[on_bone]], [0.0, 6.0, 0.0])
    assert not set(bc.constrained.tolist()) & set(bc.driven.tolist())
    attached_nodes = bottom[attached]
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(model.nodes[attached_nodes]).query(model.nodes[free])
    # (beyond FOLLOW_MM a free node is neither driven nor constrained, unless it is on the
    # rim, whose side walls the outer-boundary rule prescribes)
    beyond = set(free[dist > FOLLOW_MM].tolist()) - set(((model.n_node_layers - 1) * model.n_region + bc.rim).tolist())
    assert beyond.isdisjoint(set(bc.constrained.tolist()) | set(bc.driven.tolist()))
    assert set(bc.held.tolist()) <= set(bc.constrained.tolist())
    # ... but the boneless nose columns of a model built with the nose rule
    # (surgery.nose_rule_columns; none with the rule off) are left free by design: the
    # follow rule does not tie them to the lip's maxilla beside them (only the outer rule
    # holds those on the rim)
    from craniosim.surgery import nose_rule_columns

    base = (model.n_node_layers - 1) * model.n_region
    nose_free = set((base + nose_rule_columns(model)).tolist()) & set(free.tolist())
    assert (nose_free - set((base + bc.rim).tolist())).isdisjoint(set(bc.constrained.tolist()) | set(bc.driven.tolist()))
    assert set(free[dist <= FOLLOW_MM].tolist()) - nose_free <= set(bc.constrained.tolist()) | set(bc.driven.tolist())
    # (the held rim rays' upper nodes are constrained too, but are not bone nodes)
    assert on_bone.sum() + np.intersect1d(bc.constrained, bottom).size <= bottom.size


def test_setback_moves_chin_back_and_leaves_upper_face(model):
    res = simulate(model, preset("setback", 6))
    regions = face_regions(model)
    d = res.displacement[model.region_vertices]
    chin = regions["chin"]
    assert chin.any()
    # the chin's soft tissue follows the bone posterior (+y) by a sizeable fraction of 6 mm
    assert np.median(d[chin, 1]) > 2.0
    # ... and by no more than the published ratios' upper end (soft / hard pogonion up to
    # 1.05): MSC's consistent law never passes on more than the bone move (tests/test_msc.py),
    # a nearly incompressible continuum may by a little (the elastic engine: 6.01 mm)
    assert np.median(d[chin, 1]) <= 6.0 * 1.05
    # the upper face stays still
    fore = regions["forehead"]
    assert fore.any()
    assert np.abs(d[fore]).max() <= 0.2
    # the chain bounds spring lengths, not prism orientation: a handful of prisms at the
    # borders between the moved distal segment and the fixed rami and skull turn over
    # (counted, reported). The BSSO's split is a shear line through the cheek (tissue
    # over the ramus stays, over the body moves 6 mm), where a few springs may end beyond
    # their limits.
    assert res.stats["prisms"]["inverted_before"] == 0
    assert res.stats["springs"]["outside_limits"] <= 0.002 * res.stats["springs"]["total"]
    # (the free margin's nodes, with no bone found under them, lag beside the driven chin:
    # measured 14 of 6346 prisms, 10 when they were tied to filled points; 17 of 6348 with
    # msc rule 2's held length, tissue over the distal segment following it 1:1 beside
    # tissue over the still rami: a regression named in the README)
    p = res.stats["prisms"]
    assert p["inverted_after"] - p["inverted_across_cut"] <= 0.003 * p["total"]
    # the moved distal segment is in the result, 6 mm back
    seg = list(res.setup.segment_names).index("distal")
    moved = res.bone_post.vertices[np.unique(res.bone_post.faces[res.bone_post_segment == seg])]
    orig = model.bone.vertices[np.unique(model.bone.faces[res.setup.face_segment == seg])]
    assert moved.mean(axis=0) - orig.mean(axis=0) == pytest.approx([0, 6, 0], abs=1e-6)


def test_empty_plan_changes_nothing(model):
    res = simulate(model, Plan("nothing"))
    assert np.array_equal(res.skin_post.vertices, model.skin.vertices)
    assert np.abs(res.displacement).max() == 0.0
    zero = simulate(model, Plan("zero", moves=(Move("mandible", np.zeros(3)),)))
    assert np.abs(zero.displacement).max() == 0.0


def test_mouth_opening_opens_the_mouth(model):
    res = simulate(model, preset("mouth_opening", 12))
    regions = face_regions(model)
    z = model.skin.vertices[model.region_vertices, 2]
    lips = regions["lips"]
    lip_z = model.landmarks.lip_z
    upper = lips & (z > lip_z)
    lower = lips & (z <= lip_z)
    d = res.displacement[model.region_vertices]
    assert np.median(d[lower, 2]) < -1.0  # lower lip goes down
    assert abs(np.median(d[upper, 2])) < abs(np.median(d[lower, 2])) / 3
    # the mouth opens: the lips part by several mm, the chin goes down with the jaw
    assert np.median(d[upper, 2]) - np.median(d[lower, 2]) > 5.0
    assert np.median(d[regions["chin"], 2]) < -3.0


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory, model):
    from craniosim.report import write_result

    out = tmp_path_factory.mktemp("demo") / "out"
    res = simulate(model, preset("mouth_opening", 10))
    write_result(res, out, n_frames=3, size=(320, 320))
    return out


def test_outputs_exist_and_pictures_are_not_blank(demo_dir):
    import imageio.v2 as imageio

    summary = json.loads((demo_dir / "summary.json").read_text())
    for stem in ("skin_post", "bone_post"):
        for ext in (".stl", ".ply", ".obj", ".vtp"):
            assert (demo_dir / f"{stem}{ext}").stat().st_size > 1000
    names = {"pre_front", "post_front", "superimposed_front", "displacement_front", "pre_profile", "post_profile",
             "superimposed_profile", "displacement_profile", "bone_profile", "animation"}
    assert names <= set(summary["files"])
    for name, rel in summary["files"].items():
        img = np.asarray(imageio.imread(demo_dir / rel))
        if name in names - {"animation"}:  # the rendered views; composites and the 2-D profile have their own size
            assert img.shape[:2] == (320, 320), name
        assert img.astype(float).var() > 50.0, f"{name} looks blank"
    assert len(list((demo_dir / "frames").glob("frame_*.png"))) == 4
    for key in ("overall", "lips", "chin", "cheeks", "nose"):
        assert key in summary["displacement_mm"]
    assert summary["timing_s"]["solve"] > 0 and summary["engine"] == DEFAULT_ENGINE


def test_report_refers_only_to_existing_files(demo_dir):
    html = (demo_dir / "report.html").read_text()
    refs = re.findall(r'(?:href|src)="([^"]+)"', html)
    assert refs
    local = [r for r in refs if not r.startswith("data:")]
    assert local
    for r in local:
        assert (demo_dir / r).is_file(), r
    # superimposed and displacement (front, profile), pre/post side by side (front, profile),
    # the profile overlay, the bone
    assert html.count("data:image/png;base64,") >= 8
    assert "pre-operative and predicted" in html and "mid-sagittal profile" in html


def test_vtp_carries_displacement(demo_dir):
    import pyvista as pv

    poly = pv.read(demo_dir / "skin_post.vtp")
    summary = json.loads((demo_dir / "summary.json").read_text())
    assert poly["displacement_mm"].max() == pytest.approx(summary["displacement_mm"]["overall"]["max"], rel=1e-6)


@pytest.mark.parametrize("plan_text, match", [
    ('{"moves": [{"segment": "maxila", "translate": {"posterior": 3}}]}', "unknown segment"),
    ('{"segments": [{"name": "chin", "piece": "mandible", "cuts": [{"point": [0, 0, -900], "normal": "inferior"}]}],'
     ' "moves": [{"segment": "chin", "translate": {"anterior": 3}}]}', "no bone"),
    ('{"moves": [{"segment": "mandible", "translate": {"posterior": 35}}]}', "sanity bound"),
    ('{"moves": [{"segment": "mandible", "translate": [0, NaN, 0]}]}', "non-finite"),
])
def test_invalid_plans_exit_2_without_output(tmp_path, capsys, model_dir, plan_text, match):
    plan = tmp_path / "plan.json"
    plan.write_text(plan_text)
    out = tmp_path / "out"
    assert main(["simulate", str(model_dir), "--plan", str(plan), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and re.search(match, err), err
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_force_allows_a_large_move(tmp_path, model_dir):
    plan = tmp_path / "plan.json"
    plan.write_text('{"moves": [{"segment": "mandible", "translate": {"posterior": 21}}]}')
    out = tmp_path / "out"
    assert main(["-q", "simulate", str(model_dir), "--plan", str(plan), "--out", str(out), "--force", "--no-pictures"]) == 0
    assert (out / "summary.json").is_file()


def test_outputs_never_carry_identifying_dicom_fields(tmp_path):
    """build + simulate from a DICOM series with identifying tags: no output file mentions them."""
    from dicom_series import IDENTIFYING, write_series

    from craniosim.phantom import make_phantom

    vol = make_phantom(spacing=2.0).volume
    write_series(vol, tmp_path / "dcm")
    model_out, sim_out = tmp_path / "model", tmp_path / "sim"
    assert main(["-q", "build", str(tmp_path / "dcm"), "--out", str(model_out)]) == 0
    assert main(["-q", "simulate", str(model_out), "--preset", "setback", "--out", str(sim_out), "--no-pictures"]) == 0
    files = [f for d in (model_out, sim_out) for f in d.rglob("*") if f.is_file()]
    assert len(files) > 8
    needles = [v.encode() for v in IDENTIFYING.values()]
    for f in files:
        data = f.read_bytes()
        for needle in needles:
            assert needle not in data, f"{needle!r} found in {f.name}"
    summary = json.loads((model_out / "summary.json").read_text()) if (model_out / "summary.json").exists() else {}
    assert "PatientName" not in json.dumps(summary)


@pytest.mark.parametrize("engine", ENGINES)
def test_real_ct_setback_gives_a_plausible_face(vhf_model, engine):
    """vhf_head_ct.nrrd, 6 mm mandibular setback, each engine: the chin and lower lip go
    back by a sizeable fraction of the move, the forehead stays within 0.2 mm and the nose
    tip within 0.3 mm, at most 0.2 % of the prisms invert away from the osteotomy (those
    across it counted and reported), and with MSC, which keeps them, every spring ends
    within its limits (the elastic engine has none: the springs it strains past MSC's are
    reported in ``stats``: 8 here)."""
    model = vhf_model
    res = simulate(model, preset("setback", 6), engine=engine)
    regions = face_regions(model)
    d = res.displacement[model.region_vertices]
    assert np.median(d[regions["chin"], 1]) > 1.5  # posterior
    z = model.nodes[: model.n_region, 2]
    lower_lip = regions["lips"] & (z <= model.landmarks.lip_z)
    assert np.median(d[lower_lip, 1]) > 1.0
    assert np.linalg.norm(d[regions["forehead"]], axis=1).max() <= 0.2
    # the nose tip: nose vertices within 5 mm of its most anterior one (the whole nose
    # region reaches down to the alar base beside the upper lip, which moves: 0.57 mm here)
    x = model.nodes[: model.n_region]
    nose = np.flatnonzero(regions["nose"])
    tip = nose[np.linalg.norm(x[nose] - x[nose[np.argmin(x[nose, 1])]], axis=1) <= 5.0]
    assert np.linalg.norm(d[tip], axis=1).max() <= 0.3
    if engine == "msc":
        assert res.stats["springs"]["outside_limits"] == 0
    p = res.stats["prisms"]
    assert p["inverted_before"] == 0
    # with the BSSO the split tears the tissue at the rami too, so more prisms span a cut
    assert p["inverted_after"] - p["inverted_across_cut"] <= 0.002 * p["total"]
    assert p["inverted_across_cut"] <= 0.3 * p["across_cut"]


def test_skin_outside_the_region_is_blended(model):
    """Skin just outside the modelled region follows it smoothly (harmonic extension,
    within BLEND_MM); skin farther away does not move."""
    from scipy.spatial import cKDTree

    from craniosim.simulate import BLEND_MM

    res = simulate(model, preset("mouth_opening", 10))
    mag = np.linalg.norm(res.displacement, axis=1)
    outside = np.ones(model.skin.n_vertices, dtype=bool)
    outside[model.region_vertices] = False
    dist, _ = cKDTree(model.skin.vertices[model.region_vertices]).query(model.skin.vertices[outside])
    near, far = dist <= BLEND_MM, dist > BLEND_MM
    assert np.all(mag[outside][far] == 0.0)
    assert mag[outside][near].max() > 0.5
    # maximum principle: the extension never exceeds the region's largest displacement
    assert mag[outside].max() <= mag[model.region_vertices].max() + 1e-9
    # region vertices sit exactly at the solved skin nodes
    np.testing.assert_allclose(res.skin_post.vertices[model.region_vertices], res.positions[model.skin_nodes], rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- mouth opening quality


def test_straddling_rule_splits_the_quality_counts(model):
    """A prism straddles the osteotomy when its column stands on bone that moves differently
    (:func:`craniosim.surgery.straddling`); the counts inside and outside add up, and in a
    mouth opening exactly the columns over both mandible and skull bone straddle."""
    from craniosim.surgery import motion_groups, straddling

    setup = surgery_setup(model, preset("mouth_opening", 20), force=True)
    prisms, springs = straddling(setup)
    g = motion_groups(setup)
    rays = model.prisms[:, :3] % model.n_region
    both = ((g[rays] == 0).any(axis=1)) & ((g[rays] == 1).any(axis=1))
    np.testing.assert_array_equal(prisms, both)
    a, b = g[model.springs[:, 0] % model.n_region], g[model.springs[:, 1] % model.n_region]
    np.testing.assert_array_equal(springs, ((a == 0) & (b == 1)) | ((a == 1) & (b == 0)))
    assert 0 < prisms.sum() < 0.1 * prisms.size
    res = simulate(model, preset("mouth_opening", 20), force=True, engine="msc")
    p, s = res.stats["prisms"], res.stats["springs"]
    assert p["inverted_straddling"] + p["inverted_outside_osteotomy"] == p["inverted_after"]
    assert s["outside_limits_straddling"] + s["outside_limits_outside_osteotomy"] == s["outside_limits"]
    assert p["straddling"] == int(prisms.sum()) and s["straddling"] == int(springs.sum())
    # a plan that moves nothing has nothing to straddle
    none = straddling(surgery_setup(model, preset("none")))
    assert not none[0].any() and not none[1].any()


def test_a_fold_is_located_and_told_apart_from_a_folded_skin(model):
    """The demo's setback (elastic) turns two prisms over beneath the chin's skin, which
    keeps its orientation: located in the lower face, no skin triangle counted as turned
    over, and the warning says the tissue folds beneath the skin. Pushing a skin node
    through the tissue flips its skin triangles: then the warning says the skin folds."""
    from craniosim.report import quality_warnings
    from craniosim.simulate import where_folded

    res = simulate(model, preset("setback", 6.0), engine="elastic")
    p = res.stats["prisms"]
    assert p["inverted_outside_osteotomy"] == 2 and p["inverted_by_region"] == {"lower_face": 2}
    assert p["skin_flipped"] == 0
    (warn,) = [w for w in quality_warnings({"prisms": p, "springs": {}}) if "inside out" in w]
    assert warn.startswith("2 prisms turned inside out away from the osteotomy (2 in the lower face)")
    assert "beneath the skin" in warn
    # a chin skin node moved across the opposite edge of one of its skin triangles (to the
    # parallelogram's fourth corner): that triangle turns over, and its prism with it
    chin = face_regions(model)["chin"]
    outer = np.flatnonzero((model.prism_layer == 0) & chin[model.prisms[:, :3] % model.n_region].all(axis=1))
    v, a, b = model.prisms[outer[len(outer) // 2], :3]
    pos = model.nodes.copy()
    pos[v] = pos[a] + pos[b] - pos[v]
    vol = prism_volumes(pos, model.prisms)
    around = (model.prisms[:, :3] == v).any(axis=1) & (model.prism_layer == 0)
    everywhere = np.ones(model.prisms.shape[0], dtype=bool)
    w = where_folded(model, pos, vol <= 0, everywhere)
    assert 1 <= w["skin_flipped"] <= int(around.sum()) and w["inverted_by_region"].get("chin", 0) >= 1
    assert where_folded(model, pos, vol <= 0, ~around)["skin_flipped"] == 0  # only the counted ones
    folded = quality_warnings({"prisms": {"inverted_outside_osteotomy": 3, **w}, "springs": {}})
    assert any("skin triangles there turned over: the predicted skin surface folds" in x for x in folded)


def test_mouth_opening_tissue_turns_with_the_jaw(model):
    """The consistent law turns the tissue's rigid vectors with the rotated mandible
    (``rotations``, msc rule 4): in a 20 degree opening no more prisms turn inside out than
    with translation-only rigid vectors (measured on the phantom: 40 against 44 when rule 4
    came, 38 against 40 before rule 2's held length, 45 against 45 with it; at 15 degrees
    22 against 23), and a plan without rotation is solved exactly as before (bit for bit)."""
    from craniosim import msc
    from craniosim.engine import model_lattice

    setup = surgery_setup(model, preset("mouth_opening", 20), force=True)
    lat = model_lattice(model)
    from craniosim.tissue import prism_volumes

    turned = msc.solve(lat, setup.driven, setup.targets, setup.constrained, rotations=setup.rotations(setup.driven))
    still = msc.solve(lat, setup.driven, setup.targets, setup.constrained)
    n_turned = int((prism_volumes(turned.positions, model.prisms) <= 0).sum())
    n_still = int((prism_volumes(still.positions, model.prisms) <= 0).sum())
    assert n_turned <= n_still
    back = surgery_setup(model, preset("setback", 6))
    rot = back.rotations(back.driven)
    assert not rot.any()
    a = msc.solve(lat, back.driven, back.targets, back.constrained, rotations=rot)
    b = msc.solve(lat, back.driven, back.targets, back.constrained)
    assert np.array_equal(a.positions, b.positions)


#: The hard limits (s_max, c_max) the default layers had before they were set from the
#: hyperelastic reference (craniosim.tissue.materials.HARD_STRETCH).
EARLIER_LIMITS = {"superficial": (0.4, 0.3), "deep": (0.3, 0.3), "dermis": (0.25, 0.2), "fat": (0.5, 0.4),
                  "muscle": (0.4, 0.3)}


def _with_limits(model, limits):
    import dataclasses

    return model.with_materials({l.name: dataclasses.replace(l.material, s_max=limits[l.name][0], c_max=limits[l.name][1])
                                 for l in model.layers})


def test_mouth_opening_20_degrees_could_not_be_clean_with_the_earlier_limits(model):
    """With the earlier hard limits the phantom's 20 degree opening could not keep every
    spring within them: pairs of a lower-lip bone node (on the lower teeth, driven) and an
    upper-lip one (on the upper teeth, still), joined by springs only around the
    commissures, end farther apart than springs at their stretch limits reach
    (:func:`craniosim.surgery.shortfall_pairs`; measured: 130 pairs, up to 6.1 mm short, the
    shortest rest paths needing 30-53 % stretch). The hyperelastic reference strains the
    tissue there further (test below); with the limits set from it every pair can be met,
    and at 15 degrees every pair could be met with the earlier ones too."""
    from craniosim.surgery import shortfall_pairs
    from craniosim.tissue.elements import Mouth

    earlier = _with_limits(model, EARLIER_LIMITS)
    setup = surgery_setup(earlier, preset("mouth_opening", 20), force=True)
    driven, held, short, needed = shortfall_pairs(setup)
    assert driven.size > 50 and short.max() > 3.0 and needed.min() > 0.25
    v, lip = model.n_region, model.landmarks.lip_z
    names = np.array(setup.segment_names)
    assert set(names[setup.node_segment[driven % v]]) == {"mandible"}
    assert set(names[setup.node_segment[held % v]]) == {"skull"}
    assert (model.nodes[driven, 2] < lip).all() and (model.nodes[held, 2] > lip).all()
    mouth = Mouth.from_dict(model.info["mouth"])  # every node of a pair lies between the commissures
    for n in (driven, held):
        assert ((model.nodes[n, 0] > mouth.right[0]) & (model.nodes[n, 0] < mouth.left[0])).all()
    assert shortfall_pairs(surgery_setup(earlier, preset("mouth_opening", 15), force=True))[0].size == 0
    assert shortfall_pairs(surgery_setup(model, preset("mouth_opening", 20), force=True))[0].size == 0


def test_the_hard_limits_hold_what_the_hyperelastic_reference_does(model):
    """The default hard limits come from the physical reference: in the phantom's 20 degree
    opening the neo-Hookean FEM on the same model and boundary conditions keeps 99.9 % of
    each layer's springs away from the osteotomy within them, while it takes hundreds
    beyond the earlier limits (measured 267; 339 with the paper's mean fill depth for the
    columns without bone); and MSC with them lies nearer that reference than with the
    earlier ones (with the mean fill depth: skin mean / p90 2.18 / 6.13 against 2.71 / 6.69
    mm; with the local one, the default, 2.07 / 5.70 with the new limits), drags the nose
    less (0.68 against 4.15 mm; the reference 0.89) and, with rule 8's volume limit,
    turns no prism over away from the osteotomy (the reference none; before rule 8, 5
    against 21 with the mean depth, 6 with the local one)."""
    from craniosim.engine import _spring_state
    from craniosim.reference.fem import solve_fem_model
    from craniosim.surgery import straddling
    from craniosim.tissue import HARD_COMPRESSION, HARD_STRETCH, prism_volumes

    plan = preset("mouth_opening", 20)
    setup = surgery_setup(model, plan, force=True)
    cut_p, cut_s = straddling(setup)
    ref = solve_fem_model(model, setup, nonlinear=True).positions
    strain, _ = _spring_state(model, ref)
    for layer in range(len(model.layers)):
        s = strain[(model.spring_layer == layer) & ~cut_s]
        assert np.quantile(s, 0.999) < HARD_STRETCH and np.quantile(s, 0.001) > -HARD_COMPRESSION
    earlier = _with_limits(model, EARLIER_LIMITS)
    old = earlier.spring_material_arrays()
    old_s, old_c = old["s_max"], old["c_max"]
    assert np.count_nonzero(((strain > old_s) | (strain < -old_c)) & ~cut_s) > 200
    assert np.count_nonzero((prism_volumes(ref, model.prisms) <= 0) & ~cut_p) == 0
    v = model.n_region
    nose = face_regions(model)["nose"]
    out = {}
    for name, m in (("now", model), ("earlier", earlier)):
        r = simulate(m, plan, force=True, engine="msc")
        err = np.linalg.norm(r.positions[:v] - ref[:v], axis=1)
        out[name] = (err.mean(), np.quantile(err, 0.9), r.stats["nose"]["mean"], r.stats["prisms"]["inverted_outside_osteotomy"])
    now, before = out["now"], out["earlier"]
    assert now[0] < before[0] - 0.3 and now[1] < before[1] - 0.3
    ref_nose = np.linalg.norm(ref[:v][nose] - model.nodes[:v][nose], axis=1).mean()
    assert abs(now[2] - ref_nose) < 0.5 < abs(before[2] - ref_nose)
    assert now[3] == 0


def test_mouth_opening_20_degrees_is_clean_outside_the_osteotomy(model):
    """The goal: a 20 degree mouth opening inverts no prism outside the osteotomy and leaves
    no spring beyond its limits. Met since MSC's rule 8 (the prisms' volume limit,
    engine.volume_limit): before it 6 prisms turned inside out here (5 with the paper's
    mean fill depth for the columns without bone, 21 with the earlier hard limits), in
    the cheeks' columns 34-39 mm deep beside ones of 17-24 mm, where the hyperelastic
    reference turns none."""
    res = simulate(model, preset("mouth_opening", 20), force=True, engine="msc")
    assert res.stats["springs"]["outside_limits"] == 0
    assert res.stats["prisms"]["inverted_outside_osteotomy"] == 0


def test_mouth_opening_20_degrees_is_clean_on_a_real_ct(vhf_model):
    """The goal on a real CT, met since MSC's rule 8: before it 1 prism turned inside out
    (a 38.5 mm column beside ones of 25 mm below the lip level; 7 with the paper's mean
    fill depth, 21 with the earlier hard limits, 18 while a margin ray by the gonial
    angle, judged from its fill point, held its side wall at rest)."""
    res = simulate(vhf_model, preset("mouth_opening", 20), force=True, engine="msc")
    assert res.stats["springs"]["outside_limits"] == 0
    assert res.stats["prisms"]["inverted_outside_osteotomy"] == 0


def test_mouth_opening_20_degrees_keeps_every_spring_within_its_limits_on_a_real_ct(vhf_model):
    """On vhf_head_ct.nrrd the 20 degree opening's boundary conditions admit the springs'
    limits: no driven node ends farther from a constrained or held one than springs at
    their stretch limits reach (surgery.stretch_shortfall). Before the region's holes were
    told apart from its rim (surgery.model_rim), 178 pairs with a hole's held node fell
    short by up to 11.4 mm, and MSC left 235 springs beyond their limits outside the
    osteotomy (41 with the holes freed; 87 with MSC rule 2's held length, which carries the
    tissue over the turning jaw farther, 79 with the shortest-path holds; 37 with rule 7's
    correction sweeps, which end by themselves instead of at the cap of 100 per step, 28
    with rule 8's volume limit; the elastic engine 211 -> 148). With the hard limits set from the hyperelastic reference
    (which strains 130 springs away from the osteotomy beyond the earlier ones) none is
    left beyond them, and no more prisms turn over than with the earlier ones (1 and 1 on
    the default model; 7 against 21 with the paper's mean fill depth for the columns
    without bone)."""
    from craniosim.surgery import stretch_shortfall

    setup = surgery_setup(vhf_model, preset("mouth_opening", 20), force=True)
    assert stretch_shortfall(setup) == (0, 0.0)
    res = simulate(vhf_model, preset("mouth_opening", 20), force=True, engine="msc")
    assert res.stats["springs"]["outside_limits"] == 0
    earlier = simulate(_with_limits(vhf_model, EARLIER_LIMITS), preset("mouth_opening", 20), force=True, engine="msc")
    assert earlier.stats["springs"]["outside_limits_outside_osteotomy"] > 20
    assert res.stats["prisms"]["inverted_outside_osteotomy"] <= min(1, earlier.stats["prisms"]["inverted_outside_osteotomy"])


def test_chin_and_lips_converge_with_layers(model, phantom):
    """Refinement (issue 11 item 1): the chin and lips of a 6 mm BSSO setback move by the same
    mean to within 0.3 mm with 3 and 5 node layers (measured 5.12 / 5.15 mm chin, 2.56 / 2.59 mm
    lips; benchmarks/msc_law_study.py has 9 layers and 20k / 40k skin triangles too)."""
    from craniosim.pipeline import build_model

    five = build_model(phantom.volume, layers=5)
    assert five.n_node_layers == 5 and model.n_node_layers == 3
    a = simulate(model, preset("setback", 6)).stats
    b = simulate(five, preset("setback", 6)).stats
    for region in ("chin", "lips"):
        assert a[region]["mean"] > 1.0
        assert abs(a[region]["mean"] - b[region]["mean"]) <= 0.3, region


_WORKER_SCRIPT = r'''
import functools, json, os, sys, time
from pathlib import Path
import craniosim.render as R
import craniosim.report as rep
from craniosim.errors import CraniosimError
from craniosim.plan import preset
from craniosim.simulate import simulate
from craniosim.tissue import load_model

model, tmp = load_model(sys.argv[1]), Path(sys.argv[2])
result = simulate(model, preset("mouth_opening", 10))  # a rotation: pictures and an animation
size, parent, out = (160, 160), os.getpid(), {}

def files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()
            and p.suffix in (".png", ".gif")}

def write(name, **kw):
    rep.write_result(result, tmp / name, n_frames=2, size=size, **kw)
    return files(tmp / name)

os.environ["CRANIOSIM_FORK"] = "0"
ref = write("in_caller")
os.environ["CRANIOSIM_FORK"] = "1"
out["n_files"] = len(ref)
with rep.start_pictures(size) as worker:  # started ahead: prepares while the caller solves
    out["ahead_forked"] = worker.forked
    out["ahead"] = write("ahead", pictures=worker) == ref
out["late"] = write("late") == ref  # started by write_result
# started ahead with the pictures that need no solve: drawn meanwhile and kept; for another
# plan (other bone, other colours) or when they cannot be made, dropped and drawn again
early = functools.partial(rep.early_pictures, model, preset("mouth_opening", 10))
with rep.start_pictures(size, early=early) as worker:
    out["early"] = write("early", pictures=worker) == ref
with rep.start_pictures(size, early=functools.partial(rep.early_pictures, model, preset("setback", 6))) as worker:
    out["early_other"] = write("early_other", pictures=worker) == ref
def unmade(size):
    raise CraniosimError("no set-up")

with rep.start_pictures(size, early=unmade) as worker:
    out["early_error"] = write("early_error", pictures=worker) == ref
os.environ["CRANIOSIM_FORK"] = "0"  # the same rule in the caller: kept for the plan, dropped for another
scene_ps = rep.picture_set(result, tmp / "x", size=size, landmarks=rep.landmark_table(result))
with R.Scene(size, in_memory=True) as sc:
    e = rep.draw_early(rep.early_pictures(model, preset("mouth_opening", 10), size=size), sc)
    out["matches_same"] = e.matches(scene_ps)
    out["matches_other"] = rep.early_pictures(model, preset("setback", 6), size=size).matches(scene_ps)
    out["matches_size"] = rep.early_pictures(model, preset("mouth_opening", 10), size=(96, 96)).matches(scene_ps)
os.environ["CRANIOSIM_FORK"] = "1"
draw, prepare = rep.draw_pictures, R.Scene.prepare

def crash(ps, scene):
    if os.getpid() != parent:
        os._exit(3)
    return draw(ps, scene)

rep.draw_pictures = crash
out["crash"] = write("crash") == ref  # redone in the caller

def crash_ahead(self):
    if os.getpid() != parent:
        os._exit(3)
    return prepare(self)

R.Scene.prepare = crash_ahead
with rep.start_pictures(size) as worker:
    time.sleep(0.5)  # the child is gone before the pictures are sent
    out["crash_ahead"] = write("crash_ahead", pictures=worker) == ref
R.Scene.prepare = prepare

def hang(ps, scene):
    if os.getpid() != parent:
        time.sleep(600)
    return draw(ps, scene)

rep.draw_pictures, rep.PICTURE_TIMEOUT_S = hang, 3.0
t0 = time.monotonic()
out["hang"] = write("hang") == ref  # killed after the timeout, redone here
out["hang_s"] = time.monotonic() - t0

def fail(ps, scene):
    raise CraniosimError("cannot draw")

rep.draw_pictures = fail
try:
    write("fail")
    out["fail"] = "no error"
except CraniosimError as exc:
    out["fail"] = str(exc)
with rep.start_pictures(size) as worker:  # never given its pictures (a refused plan)
    pass
try:
    os.waitpid(-1, os.WNOHANG)
    out["children_left"] = True
except ChildProcessError:
    out["children_left"] = False
out["left"] = sorted(p.name for p in tmp.iterdir())
print(json.dumps(out))
'''


def test_a_spare_core_is_what_the_setting_or_the_load_says(monkeypatch):
    import os

    from craniosim import report

    monkeypatch.setenv("CRANIOSIM_FORK", "0")
    assert report.spare_core() is False
    monkeypatch.setenv("CRANIOSIM_FORK", "1")
    assert report.spare_core() is True
    monkeypatch.delenv("CRANIOSIM_FORK")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(os, "getloadavg", lambda: (1.2, 0.0, 0.0))
    assert report.spare_core() is True
    monkeypatch.setattr(os, "getloadavg", lambda: (1.6, 0.0, 0.0))
    assert report.spare_core() is False
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert report.spare_core() is False


def test_pictures_drawn_in_a_child_are_the_callers_and_failures_fall_back(model_dir, tmp_path):
    """Pictures drawn by a forked child (started ahead or by write_result) are byte for byte
    the pictures drawn in the caller; a child that crashes, or hangs past the timeout, is
    redone in the caller; a drawing error fails write_result with its one-line message,
    nothing written; no child is left behind."""
    import os

    env = dict(os.environ, CRANIOSIM_FORK="1")  # fork whatever the machine's load (spare_core)
    code = subprocess.run([sys.executable, "-c", _WORKER_SCRIPT, str(model_dir), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=600, env=env)
    assert code.returncode == 0, code.stderr
    got = json.loads(code.stdout.strip().splitlines()[-1])
    assert got["n_files"] >= 12  # the picture set, the animation and its frames
    assert got["ahead_forked"] is True
    same = ("ahead", "late", "early", "early_other", "early_error", "crash", "crash_ahead", "hang")
    assert {k: got[k] for k in same} == dict.fromkeys(same, True)
    assert (got["matches_same"], got["matches_other"], got["matches_size"]) == (True, False, False)
    assert got["hang_s"] < 60
    assert got["fail"] == "cannot draw"
    assert got["children_left"] is False
    assert got["left"] == ["ahead", "crash", "crash_ahead", "early", "early_error", "early_other", "hang", "in_caller",
                           "late"]  # no 'fail', no temporaries
