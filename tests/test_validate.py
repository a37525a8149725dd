"""The built-in clinical validation: soft/hard ratios measured where the answer is known,
and the table of the standard plans on the phantom."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from craniosim.cephalometry import AT_SCAN_EDGE
from craniosim.cli import main
from craniosim.engine import DEFAULT_ENGINE
from craniosim.geometry import apply_transform
from craniosim.validate import STANDARD_PLANS, landmark_movements, standard_plans, validate


def rigid(model, setup):
    """A rigid block engine: every ray's nodes move with the segment under the ray
    (the soft tissue is as stiff as bone), the rest stays."""
    pos = model.nodes.copy()
    v, layers = model.n_region, model.n_node_layers
    for i, name in enumerate(setup.segment_names):
        if name not in setup.transforms:
            continue
        rays = np.flatnonzero(setup.node_segment == i)
        idx = (np.arange(layers)[:, None] * v + rays[None, :]).ravel()
        pos[idx] = apply_transform(setup.transforms[name], model.nodes[idx])
    return pos


def still(model, setup):
    """An engine whose soft tissue never moves."""
    return model.nodes.copy()


@pytest.fixture(scope="module")
def model(phantom_model):
    return phantom_model


@pytest.fixture(scope="module")
def table(model):
    """The phantom's whole validation with one engine (``table("msc")``), made once for
    the tests that read it."""
    made = {}

    def get(engine: str):
        if engine not in made:
            made[engine] = validate(model, engine=engine)
        return made[engine]

    return get


def test_a_rigid_block_gives_ratio_one(model):
    plans = [p for p in standard_plans() if p[0] in ("bsso_setback", "bsso_advancement", "genioplasty_advancement")]
    res = validate(model, engine=rigid, plans=plans)
    rows = [r for r in res.rows if r.soft in ("soft_pogonion", "soft_b")]
    assert len(rows) >= 10
    for r in rows:
        assert r.soft_in_region
        assert r.ratio == pytest.approx(1.0, abs=1e-9), (r.plan, r.ratio_id)
        assert abs(r.hard_move_mm) == pytest.approx(r.amount_mm, rel=1e-3)
    # the move size does not matter for a rigid block
    for t in res.trend():
        assert t["change"] == pytest.approx(0.0, abs=1e-9)
    zero = validate(model, engine=still, plans=plans[:1])
    assert all(r.ratio == pytest.approx(0.0, abs=1e-12) and not r.inside for r in zero.rows)
    assert not zero.all_inside and zero.outside == zero.rows


def test_landmark_movements_of_a_bsso(model):
    from craniosim.surgery import surgery_setup

    setup = surgery_setup(model, standard_plans()[1][2])  # BSSO setback 6 mm
    moved = landmark_movements(model, setup, np.zeros((model.skin.n_vertices, 3)))
    for hard in ("pogonion", "menton", "b_point", "lower_incisor"):
        assert moved[hard]["sagittal_mm"] == pytest.approx(-6.0, abs=0.01)  # back with the distal segment
    for still_lm in ("condylion_l", "gonion_r", "nasion", "ans"):
        assert moved[still_lm]["change_mm"] == 0.0
    assert moved["soft_pogonion"]["change_mm"] == 0.0  # zero skin displacement given
    assert moved["pogonion"]["after"] == pytest.approx(moved["pogonion"]["before"] + np.array([0.0, 6.0, 0.0]))


def test_validation_table_of_the_phantom(model):
    res = validate(model, name="phantom")
    assert res.engine == DEFAULT_ENGINE and res.model == "phantom"
    assert len(res.plans) == len(STANDARD_PLANS)
    ops = {r.operation for r in res.rows}
    assert ops == {op for op, *_ in STANDARD_PLANS}
    assert len(res.rows) == 25
    for r in res.rows:
        assert math.isfinite(r.ratio) and r.low < r.high and r.sources
        assert r.inside == (r.low <= r.ratio <= r.high)
        if r.operation.startswith("bsso"):
            assert abs(r.hard_move_mm) == pytest.approx(r.amount_mm, rel=1e-3)
    trend = {t["ratio_id"]: t for t in res.trend()}
    assert trend["bsso_setback_soft_pogonion"]["amounts"] == [3.0, 6.0, 10.0]
    d = json.loads(json.dumps(res.to_dict()))
    assert d["n_rows"] == 25 and d["n_outside"] == len(res.outside)
    table = res.format_table()
    assert "BSSO setback 10 mm" in table and "change with the move size" in table
    md = res.format_table(markdown=True)
    assert md.splitlines()[1].startswith("|---")


def test_elastic_engine_follows_the_chin_in_a_setback(model):
    """The linear-elastic engine carries the soft chin with the bone (published 0.92-1.05)."""
    res = validate(model, engine="elastic", plans=standard_plans()[1:2])
    pog = next(r for r in res.rows if r.ratio_id == "bsso_setback_soft_pogonion")
    assert 0.9 <= pog.ratio <= 1.05


def test_cli_validate_writes_and_strict_fails(tmp_path, capsys, model_dir):
    out = tmp_path / "v"
    rc = main(["validate", str(model_dir), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "published" in text and "BSSO setback 6 mm" in text
    d = json.loads((out / "validation.json").read_text())
    assert d["n_rows"] == 25
    assert (out / "report.html").read_text().count("<tr>") == 26
    strict = main(["-q", "validate", str(model_dir), "--out", str(tmp_path / "s"), "--strict"])
    assert strict == (0 if d["all_inside"] else 1)


def test_report_shows_profile_landmarks_validation_and_warnings(model, tmp_path):
    from PIL import Image

    from craniosim.report import write_result
    from craniosim.simulate import simulate

    plan = standard_plans()[1][2]
    v = validate(model, plans=standard_plans()[1:2])
    summary = write_result(simulate(model, plan), tmp_path / "out", validation=v, colour_range_mm=8.0, input_name="phantom")
    pics = tmp_path / "out" / "pictures"
    for name in ("profile_overlay", "pre_post_profile", "pre_post_front", "bone_profile", "displacement_profile"):
        assert (pics / f"{name}.png").is_file(), name
    im = np.asarray(Image.open(pics / "profile_overlay.png").convert("RGB")).astype(int)
    red = (im[:, :, 0] > 180) & (im[:, :, 1] < 80) & (im[:, :, 2] < 80)  # the predicted skin outline
    blue = (im[:, :, 2] > 170) & (im[:, :, 0] < 100)  # the pre-operative one
    assert red.sum() > 500 and blue.sum() > 300
    assert summary["colour_range_mm"] == [0.0, 8.0]
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Input: <b>phantom</b>" in page and "BSSO setback 6 mm" in page
    assert "Clinical validation" in page and "soft pogonion" in page.replace("_", " ")
    lm = {r["name"]: r for r in summary["landmarks"]}
    assert lm["pogonion"]["sagittal_mm"] == pytest.approx(-6.0, abs=0.01)
    assert lm["nasion"]["change_mm"] == 0.0
    if summary["springs"]["outside_limits"]:
        assert "Quality warnings" in page and any("springs" in w for w in summary["warnings"])


#: The ratios of the standard plans inside their published ranges on the phantom with the
#: default engine and materials (measured 2026-12-16: 20 of 25 with MSC, 21 with the
#: elastic engine; MSC gained the Le Fort I pronasale when the tissue was attached to
#: bone found in the CT instead of filled points; the elastic engine gained the setback
#: soft B and the bimaxillary upper lip and lost the Le Fort I upper lip (0.65 -> 0.91,
#: above 0.82) when each lip was held by its own jaw only, see the README; it gained the
#: genioplasty chin, 0.94 -> 0.80, when the chin's columns stood on the bone beneath them
#: instead of climbing toward the lower centre; MSC gained the setback soft chin and soft B
#: (0.85-0.91 -> 0.96-0.985) and the genioplasty chin (0.72 -> 0.81) and lost the Le Fort I
#: upper lip (0.78 -> 0.93, above 0.82, as the elastic engine's) with rule 2's held length).
#: A change that moves one of them out of its range fails here; the others (Le Fort I upper
#: lip and subnasale, impaction with MSC) are still outside and listed in the README as what
#: is wrong.
INSIDE_ON_THE_PHANTOM = {
    "msc": {
        ("bsso_setback", 3.0, "bsso_setback_labrale_inferius"),
        ("bsso_setback", 6.0, "bsso_setback_labrale_inferius"),
        ("bsso_setback", 10.0, "bsso_setback_labrale_inferius"),
        ("bsso_advancement", 3.0, "bsso_advancement_soft_pogonion"),
        ("bsso_advancement", 6.0, "bsso_advancement_soft_pogonion"),
        ("bsso_advancement", 10.0, "bsso_advancement_soft_pogonion"),
        ("bsso_advancement", 3.0, "bsso_advancement_soft_b"),
        ("bsso_advancement", 6.0, "bsso_advancement_soft_b"),
        ("bsso_advancement", 10.0, "bsso_advancement_soft_b"),
        ("bsso_setback", 3.0, "bsso_setback_soft_pogonion"),
        ("bsso_setback", 6.0, "bsso_setback_soft_pogonion"),
        ("bsso_setback", 10.0, "bsso_setback_soft_pogonion"),
        ("bsso_setback", 3.0, "bsso_setback_soft_b"),
        ("bsso_setback", 6.0, "bsso_setback_soft_b"),
        ("bsso_setback", 10.0, "bsso_setback_soft_b"),
        ("lefort1_advancement", 3.0, "lefort1_advancement_pronasale"),
        ("lefort1_advancement", 6.0, "lefort1_advancement_pronasale"),
        ("genioplasty_advancement", 5.0, "genioplasty_advancement_soft_pogonion"),
        ("bimaxillary", 4.0, "bimaxillary_soft_pogonion"),
        ("bimaxillary", 4.0, "bimaxillary_labrale_superius"),
    },
    "elastic": {
        ("bimaxillary", 4.0, "bimaxillary_labrale_superius"),
        ("bimaxillary", 4.0, "bimaxillary_soft_pogonion"),
        ("bsso_advancement", 3.0, "bsso_advancement_soft_b"),
        ("bsso_advancement", 3.0, "bsso_advancement_soft_pogonion"),
        ("bsso_advancement", 6.0, "bsso_advancement_soft_b"),
        ("bsso_advancement", 6.0, "bsso_advancement_soft_pogonion"),
        ("bsso_advancement", 10.0, "bsso_advancement_soft_b"),
        ("bsso_advancement", 10.0, "bsso_advancement_soft_pogonion"),
        ("bsso_setback", 3.0, "bsso_setback_labrale_inferius"),
        ("bsso_setback", 3.0, "bsso_setback_soft_b"),
        ("bsso_setback", 3.0, "bsso_setback_soft_pogonion"),
        ("bsso_setback", 6.0, "bsso_setback_labrale_inferius"),
        ("bsso_setback", 6.0, "bsso_setback_soft_b"),
        ("bsso_setback", 6.0, "bsso_setback_soft_pogonion"),
        ("bsso_setback", 10.0, "bsso_setback_labrale_inferius"),
        ("bsso_setback", 10.0, "bsso_setback_soft_b"),
        ("bsso_setback", 10.0, "bsso_setback_soft_pogonion"),
        ("lefort1_advancement", 3.0, "lefort1_advancement_pronasale"),
        ("lefort1_advancement", 6.0, "lefort1_advancement_pronasale"),
        ("lefort1_impaction", 3.0, "lefort1_impaction_lip_shortening"),
    },
}
#: The elastic engine lost the genioplasty chin (0.80 -> 0.75, below 0.77) when its element
#: changed from linear tetrahedra, which lock and are too stiff in shear, to ``esbbar``
#: (2026-12-17; quadratic tetrahedra on the same mesh give 0.78: benchmarks/elastic_elements.py).


@pytest.mark.parametrize("engine", ["msc", "elastic"])
def test_ratios_inside_their_published_ranges_stay_inside(table, engine):
    res = table(engine)
    inside = {(r.operation, r.amount_mm, r.ratio_id) for r in res.rows if r.inside}
    assert INSIDE_ON_THE_PHANTOM[engine] <= inside, sorted(INSIDE_ON_THE_PHANTOM[engine] - inside)
    # and the move size does not change what the chin does (the consistent law)
    chin = [r.ratio for r in res.rows if r.ratio_id == "bsso_setback_soft_pogonion"]
    assert len(chin) == 3 and max(chin) - min(chin) <= 0.1


def test_a_landmark_at_the_edge_of_the_scan_is_not_measured(model):
    """A ratio whose landmark the scan's field of view cuts (vhf's nasal tip) measures the
    scan's edge: it is marked not measurable, never inside, and the table says so."""
    import copy
    import dataclasses

    le_fort = [p for p in standard_plans() if p[0] == "lefort1_advancement"][:1]
    res = validate(model, plans=le_fort)
    prn = [r for r in res.rows if r.soft == "pronasale"]
    assert len(prn) == 1 and prn[0].measurable and prn[0].inside  # 0.19 on the phantom
    cut = copy.copy(model)
    cut.cephalometry = copy.copy(model.cephalometry)
    lm = model.cephalometry.landmarks["pronasale"]
    cut.cephalometry.landmarks = {**model.cephalometry.landmarks,
                                  "pronasale": dataclasses.replace(lm, status="approximated", note=f"{lm.note}; {AT_SCAN_EDGE}")}
    res2 = validate(cut, plans=le_fort)
    rows = {r.soft: r for r in res2.rows}
    assert not rows["pronasale"].measurable and not rows["pronasale"].inside
    assert rows["pronasale"].ratio == pytest.approx(prn[0].ratio)  # still computed, shown
    assert "pronasale" in rows["pronasale"].note and rows["pronasale"] in res2.not_measurable
    assert all(r.measurable for r in res2.rows if r.soft != "pronasale")
    assert not res2.all_inside and res2.to_dict()["n_not_measurable"] == 1
    assert "not measurable" in res2.format_table()


def _edentulous(model, arch: str):
    """The phantom with one arch marked edentulous (as the cephalometry marks vhf's upper)."""
    import copy

    cut = copy.copy(model)
    cut.cephalometry = copy.copy(model.cephalometry)
    cut.cephalometry.dentate = {**model.cephalometry.dentate, arch: False}
    return cut


def test_an_incisor_of_an_edentulous_arch_is_not_measured(model):
    """A ratio to the incisor of an edentulous arch compares the alveolar crest with a range
    of dentate patients: marked not measurable, never inside, still computed and shown; the
    other rows are untouched, and the tables count the measurable rows."""
    from craniosim.report import validation_html

    plans = [p for p in standard_plans() if p[0] in ("lefort1_advancement", "lefort1_impaction")]
    plans += [p for p in standard_plans() if p[0] == "bsso_setback"][:1]
    res = validate(model, plans=plans)
    assert model.cephalometry.dentate == {"upper": True, "lower": True} and not res.not_measurable
    up = validate(_edentulous(model, "upper"), plans=plans)
    assert [r.ratio for r in up.rows] == [r.ratio for r in res.rows]  # the prediction is the same
    bare = {(r.plan, r.ratio_id) for r in up.not_measurable}
    expected = {(r.plan, r.ratio_id) for r in res.rows if "upper_incisor" in (r.soft, r.hard)}
    assert bare == expected and len(expected) == 3  # Ls at 3 and 6 mm, the impaction's stomion
    for r in up.not_measurable:
        assert not r.inside and "upper arch is edentulous" in r.note and "prosthion" in r.note
    assert all(a.inside == b.inside and a.measurable for a, b in zip(up.rows, res.rows)
               if (a.plan, a.ratio_id) not in bare)
    text = up.format_table()
    n = len(up.rows)
    assert f"{n - len(up.outside)} of {n - 3} measurable ratios" in text and f"3 of the {n} not measurable" in text
    assert text.count("upper arch is edentulous") == 3
    page = validation_html(up.to_dict())
    assert page.count(">not measurable</td>") == 3 and "Not measurable on this scan (3)" in page
    low = validate(_edentulous(model, "lower"), plans=plans)
    assert {r.ratio_id for r in low.not_measurable} == {"bsso_setback_labrale_inferius"}
    assert "infradentale" in low.not_measurable[0].note


def test_vhf_upper_incisor_rows_are_not_measurable(vhf_model):
    """vhf's upper arch is edentulous (no tooth density at the incisor site): its
    Le Fort I lip and stomion rows measure prosthion, and are marked so."""
    plans = [p for p in standard_plans() if p[0] in ("lefort1_advancement", "lefort1_impaction")]
    res = validate(vhf_model, plans=plans[:1] + plans[-1:])
    why = {r.ratio_id: r.note for r in res.not_measurable}
    assert vhf_model.cephalometry.dentate["upper"] is False
    assert {k for k, v in why.items() if "edentulous" in v} == {"lefort1_advancement_labrale_superius",
                                                                 "lefort1_impaction_lip_shortening"}
    assert "scan's field of view" in why["lefort1_advancement_pronasale"]  # the nasal tip
    sn = next(r for r in res.rows if r.soft == "subnasale")
    assert sn.measurable  # A point is found on an edentulous maxilla


#: vhf_head_ct.nrrd's measurable rows inside their published ranges (2026-12-18): every
#: BSSO ratio, the bimaxillary chin and, with MSC, the genioplasty chin (the elastic
#: engine's 0.74 is below 0.77). The Le Fort I subnasale is outside with both.
_BSSO = {(op, a, f"{op}_{lm}") for op, lms in (("bsso_setback", ("soft_pogonion", "soft_b", "labrale_inferius")),
                                               ("bsso_advancement", ("soft_pogonion", "soft_b")))
         for a in (3.0, 6.0, 10.0) for lm in lms}
INSIDE_ON_VHF = {
    "msc": _BSSO | {("genioplasty_advancement", 5.0, "genioplasty_advancement_soft_pogonion"),
                    ("bimaxillary", 4.0, "bimaxillary_soft_pogonion")},
    "elastic": _BSSO | {("bimaxillary", 4.0, "bimaxillary_soft_pogonion")},
}
#: Its rows the scan cannot measure: the nasal tip at the scan's edge, the upper incisor of an edentulous arch.
NOT_MEASURABLE_ON_VHF = {
    ("lefort1_advancement", 3.0, "lefort1_advancement_pronasale"),
    ("lefort1_advancement", 6.0, "lefort1_advancement_pronasale"),
    ("lefort1_advancement", 3.0, "lefort1_advancement_labrale_superius"),
    ("lefort1_advancement", 6.0, "lefort1_advancement_labrale_superius"),
    ("lefort1_impaction", 3.0, "lefort1_impaction_lip_shortening"),
    ("bimaxillary", 4.0, "bimaxillary_labrale_superius"),
}


@pytest.mark.parametrize("engine", ["msc", "elastic"])
def test_vhf_ratios_inside_their_published_ranges_stay_inside(vhf_model, engine):
    """The real head's table (README, *Clinical validation*): the rows inside stay inside,
    and what the scan cannot measure is the nasal tip and the edentulous crest."""
    res = validate(vhf_model, engine=engine)
    key = {(r.operation, r.amount_mm, r.ratio_id) for r in res.rows}
    assert len(res.rows) == 25 and NOT_MEASURABLE_ON_VHF <= key and INSIDE_ON_VHF[engine] <= key
    inside = {(r.operation, r.amount_mm, r.ratio_id) for r in res.rows if r.inside}
    assert INSIDE_ON_VHF[engine] <= inside, sorted(INSIDE_ON_VHF[engine] - inside)
    assert {(r.operation, r.amount_mm, r.ratio_id) for r in res.not_measurable} == NOT_MEASURABLE_ON_VHF


#: How far a measurable ratio may move when the skin's triangle target changes by 1 %
#: (benchmarks/mesh_sensitivity.py, 2026-12-18: at most 0.08 on the phantom, MSC's Le Fort I
#: impaction stomion; at most 0.05 on vhf): well inside the published ranges' widths.
MESH_SENSITIVITY = 0.1


@pytest.mark.parametrize("engine", ["msc", "elastic"])
def test_the_table_does_not_hinge_on_the_mesh_resolution(model, table, engine, phantom_mesh_variant):
    """The phantom built with 1 % fewer skin triangles (its most sensitive variant) gives the
    same verdict on every row and ratios within MESH_SENSITIVITY of the default model's."""
    base = table(engine).rows
    other = validate(phantom_mesh_variant, engine=engine).rows
    assert [(r.plan, r.ratio_id) for r in other] == [(r.plan, r.ratio_id) for r in base]
    assert [r.inside for r in other] == [r.inside for r in base]
    moved = [abs(a.ratio - b.ratio) for a, b in zip(base, other)]
    assert max(moved) <= MESH_SENSITIVITY, max(moved)
    assert phantom_mesh_variant.skin.n_faces != model.skin.n_faces  # a different mesh indeed


@pytest.fixture(scope="module")
def phantom_mesh_variant(phantom, phantom_seg):
    from craniosim.pipeline import SurfaceOptions, build_model

    return build_model(phantom.volume, segmentation=phantom_seg, skin_faces=int(round(SurfaceOptions().skin_faces * 0.99)))
