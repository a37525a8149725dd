"""craniosim calibrate against the clinic (validation ranges, upper-face stillness), FEM, or both."""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest

from craniosim.cephalometry import load_clinical_ratios
from craniosim.cli import main
from craniosim.errors import SolverError
from craniosim.reference.calibrate import (FOREHEAD_MM, NOSE_TIP_MM, MaterialScorer, calibrate, default_split,
                                           measured_block, plan_entry, write_calibration)
from craniosim.tissue import read_materials

#: A material set known to keep the upper face still on the phantom (forehead ~0.01 mm, nose tip ~0.1 mm).
KNOWN = {"alpha": 0.5, "beta": 1.0, "d_max": 0.6}


def _known(model) -> dict:
    return {l.name: dataclasses.replace(l.material, **KNOWN) for l in model.layers}


def _ranges_around(rows, half: float) -> dict:
    """The shipped ratio table with each measured ratio's range replaced by ratio +- half."""
    table = copy.deepcopy(load_clinical_ratios())
    by_id = {r["ratio_id"]: r["ratio"] for r in rows}
    for r in table["ratios"]:
        if r["id"] in by_id:
            r["range"] = [by_id[r["id"]] - half, by_id[r["id"]] + half]
    return table


def test_search_bounds_lie_inside_what_a_materials_file_accepts():
    from craniosim.reference.calibrate import BOUNDS
    from craniosim.tissue.materials import MATERIAL_RANGES

    for name, (lo, hi) in BOUNDS.items():
        rlo, rhi, lo_open, hi_open = MATERIAL_RANGES[name]
        assert lo > rlo if lo_open else lo >= rlo, name
        assert rhi is None or (hi < rhi if hi_open else hi <= rhi), name


def test_default_split_holds_out_sizes_and_the_bimaxillary_plan():
    train, test = default_split()
    assert {(op, a) for op, a, _ in train} == {("bsso_setback", 6.0), ("bsso_advancement", 6.0),
                                                ("lefort1_advancement", 6.0), ("lefort1_impaction", 3.0),
                                                ("genioplasty_advancement", 5.0)}
    assert {a for op, a, _ in test if op.startswith("bsso")} == {3.0, 10.0}
    assert "bimaxillary" in {op for op, _, _ in test}
    assert len(train) + len(test) == 11  # the standard plans, each once
    assert plan_entry("mouth_opening", 10)[0] is None and plan_entry("lefort1", 4)[:2] == ("lefort1_advancement", 4.0)


def test_clinic_fit_finds_materials_that_meet_known_ranges(phantom_model):
    """Ranges built around what a known material predicts: starting from the defaults
    (outside them), the clinic fit reaches objective 0 with every training ratio inside,
    and the held-out plan is measured."""
    model = phantom_model
    train = [plan_entry("setback", 6), plan_entry("lefort1", 6)]
    test = [plan_entry("setback", 3)]
    probe = MaterialScorer(model, train, test, target="clinic")
    known = probe.measure(probe.table(_known(model)))
    assert known["still"]["forehead_max_mm"] < FOREHEAD_MM and known["still"]["nose_tip_mm"] < NOSE_TIP_MM
    table = _ranges_around(known["clinic"]["train"]["rows"], 0.02)
    res = calibrate(model, train, test, target="clinic", ratios=table, max_evals=100)
    start, fit = res.measured["initial"], res.measured["calibrated"]
    assert start["clinic"]["train"]["inside"] < start["clinic"]["train"]["n"] and res.scores["initial"]["train"] > 0.02
    assert res.scores["calibrated"]["train"] == pytest.approx(0.0, abs=1e-12)
    assert fit["clinic"]["train"]["inside"] == fit["clinic"]["train"]["n"] == 6
    assert fit["still"]["forehead_max_mm"] <= FOREHEAD_MM and fit["still"]["nose_tip_mm"] <= NOSE_TIP_MM
    assert res.improved() and res.split == {"train": ["BSSO setback 6 mm", "Le Fort I advancement 6 mm"],
                                            "test": ["BSSO setback 3 mm"]}
    assert fit["clinic"]["test"]["n"] == 3 and fit["score"]["test"] is not None
    # the report's numbers are those of the written materials, measured afresh
    again = MaterialScorer(model, train, test, target="clinic", ratios=table)
    assert again.objective(again.table(res.materials)) == pytest.approx(res.scores["calibrated"]["train"], abs=1e-12)


def test_both_is_clinic_plus_weighted_fem_and_the_materials_file_carries_it(phantom_model, tmp_path):
    model = phantom_model
    train, test = [plan_entry("setback", 6)], [plan_entry("advancement", 3)]
    scorers = {t: MaterialScorer(model, train, test, target=t, fem_weight=2.5) for t in ("clinic", "fem", "both")}
    for mats in (None, _known(model)):
        tab = scorers["both"].table(mats)
        both = scorers["both"].objective(tab)
        assert both == pytest.approx(scorers["clinic"].objective(tab) + 2.5 * scorers["fem"].objective(tab), rel=1e-12)
    res = calibrate(model, train, test, target="both", fem_weight=2.5, max_evals=20, grid=False)
    assert res.scores["calibrated"]["train"] <= res.scores["initial"]["train"]
    files = write_calibration(res, tmp_path / "fit.json", model="phantom")
    doc = json.loads(files["materials"].read_text())
    m = doc["measured"]
    assert m == measured_block(res, "phantom")
    assert m["target"] == "both" and m["train_plans"] == ["BSSO setback 6 mm"] and m["node_layers"] == 3
    assert m["element"] == "esbbar"  # the elastic engine's default: the reference the numbers are against
    assert set(m["ratios_inside"]) == {"default_materials", "these_materials"}  # the phantom model has the defaults
    assert m["ratios_inside"]["these_materials"]["train"].endswith("/ 3")
    assert set(m["setback_6mm"]["these_materials"]) == {"forehead_max_mm", "nose_max_mm", "nose_tip_mm"}
    assert read_materials(files["materials"]) == res.materials
    rep = json.loads(files["report"].read_text())
    assert rep["target"] == "both" and rep["measured"]["calibrated"]["clinic"]["test"]["n"] == 2


def test_scorer_refuses_bad_input(phantom_model):

    train = [plan_entry("setback", 6)]
    with pytest.raises(SolverError, match="target"):
        MaterialScorer(phantom_model, train, target="clinics")
    with pytest.raises(SolverError, match="training plan"):
        MaterialScorer(phantom_model, [], target="clinic")
    with pytest.raises(SolverError, match="unknown parameter 'gamma'"):
        MaterialScorer(phantom_model, train, params=("gamma",))


@pytest.mark.parametrize("extra, message", [
    (["--layers", "1"], "--layers must be at least 2"),
    (["--layers", "4"], "has 3 node layers, not --layers 4"),
    (["--fem-weight", "2"], "--fem-weight needs --target both"),
    (["--target", "both", "--fem-weight", "-1"], "--fem-weight must be >= 0"),
    (["--max-evals", "0"], "--max-evals must be at least 1"),
    (["--train", "setbak:6"], "setbak"),
    (["--target", "clinical"], "invalid choice: 'clinical'"),
])
def test_cli_calibrate_bad_input_is_one_line_exit_2(model_dir, tmp_path, capsys, extra, message):
    out = tmp_path / "fit.json"
    try:
        rc = main(["calibrate", str(model_dir), "--out", str(out), "-q", *extra])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and "\n" not in err and message in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_calibrate_clinic_writes_measured_materials(model_dir, tmp_path, capsys):
    out = tmp_path / "fit.json"
    rc = main(["calibrate", str(model_dir), "--target", "clinic", "--train", "setback:6", "--test", "setback:3",
               "--max-evals", "10", "--out", str(out), "--check", str(model_dir)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "target clinic" in text and "ratios inside their published range, held-out" in text
    doc = json.loads(out.read_text())
    m = doc["measured"]
    assert m["target"] == "clinic" and m["held_out_plans"] == ["BSSO setback 3 mm"]
    assert np.isfinite(m["setback_6mm"]["these_materials"]["forehead_max_mm"])
    # the fit measured on another copy of the same model gives the same numbers
    other = m["other_models"][str(model_dir)]
    for key in ("ratios_inside", "setback_6mm", "msc_vs_elastic_worst_plan_mm"):
        assert other[key]["these_materials"] == m[key]["these_materials"], key
    assert (tmp_path / "fit.calibration.json").exists()
    assert set(read_materials(out)) == {"superficial", "deep"}  # the fit reads back as a materials file


def test_the_scorer_measures_against_the_element_named(phantom_model):
    from craniosim.engine import solve

    train = [plan_entry("setback", 6)]
    a, b = (MaterialScorer(phantom_model, train, target="fem", element=e) for e in (None, "p1"))
    assert a.element == "esbbar" and b.element == "p1"
    s = a.setups["train"][0]
    np.testing.assert_array_equal(b.refs["train"][0], solve(phantom_model, s.driven, s.targets, s.constrained, "elastic",
                                                            element="p1").positions)
    tab = a.table()
    assert a.objective(tab) != b.objective(tab)  # a different reference, a different error
    with pytest.raises(SolverError, match="unknown element"):
        MaterialScorer(phantom_model, train, target="fem", element="q2")


def test_clinic_objective_leaves_out_what_the_scan_cannot_measure(phantom_model):
    """With the upper arch edentulous, the Le Fort I lip ratio measures the alveolar crest:
    it is reported as not measurable and no longer counts in the clinic objective (its
    distance outside the range leaves the sum, and the count of ratios drops by one)."""
    train = [plan_entry("lefort1", 6)]
    bare = copy.copy(phantom_model)
    bare.cephalometry = copy.copy(phantom_model.cephalometry)
    bare.cephalometry.dentate = {"upper": False, "lower": True}
    full, cut = (MaterialScorer(m, train, [], target="clinic") for m in (phantom_model, bare))
    a, b = (s.measure(s.table(None))["clinic"]["train"] for s in (full, cut))
    lip = [r for r in a["rows"] if r["ratio_id"] == "lefort1_advancement_labrale_superius"]
    assert len(lip) == 1 and lip[0]["measurable"] and not lip[0]["inside"]  # 0.90 on the phantom
    excess = lip[0]["ratio"] - lip[0]["range"][1]
    assert b["n"] == a["n"] - 1 and b["inside"] == a["inside"]
    assert b["outside_sum"] == pytest.approx(a["outside_sum"] - excess, abs=1e-12)
    assert cut.objective(cut.table(None)) == pytest.approx(full.objective(full.table(None)) - excess, abs=1e-12)
    assert [r["measurable"] for r in b["rows"] if r["ratio_id"] == lip[0]["ratio_id"]] == [False]
