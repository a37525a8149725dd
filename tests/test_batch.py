"""The cohort batch: CASES files, a two-worker LocalCluster on phantom variants, failures,
resume, and equality with the single-case commands."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from craniosim.batch import read_cases, run_batch
from craniosim.cli import main
from craniosim.engine import DEFAULT_ENGINE
from craniosim.errors import InputError

SMALL = "spacing: 2.0\n  options: {skin_faces: 2500, bone_faces: 5000}\n"


def _strip_timing(d):
    """A copy without timing fields (the only fields that may differ between runs)."""
    if isinstance(d, dict):
        return {k: _strip_timing(v) for k, v in d.items()
                if k not in ("timing_s", "elapsed_s", "solve_s") and not k.startswith("time_")}
    if isinstance(d, list):
        return [_strip_timing(v) for v in d]
    return d


def _npz(path: Path) -> dict:
    with np.load(path) as z:
        out = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return out, _strip_timing(meta)


def _same_model(a: Path, b: Path) -> None:
    arr_a, meta_a = _npz(a / "model.npz")
    arr_b, meta_b = _npz(b / "model.npz")
    assert arr_a.keys() == arr_b.keys()
    for k in arr_a:
        np.testing.assert_array_equal(arr_a[k], arr_b[k], err_msg=k)
    assert meta_a == meta_b
    assert _strip_timing(json.loads((a / "summary.json").read_text())) == _strip_timing(
        json.loads((b / "summary.json").read_text()))


def _same_plan(a: Path, b: Path) -> None:
    for name in ("skin_post.ply", "skin_post.stl", "bone_post.ply", "plan.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert _strip_timing(json.loads((a / "summary.json").read_text())) == _strip_timing(
        json.loads((b / "summary.json").read_text()))


# --------------------------------------------------------------------------- CASES files


def test_read_cases_yaml_and_csv(tmp_path):
    (tmp_path / "p.yaml").write_text("name: custom\nmoves:\n  - {segment: mandible, translate: [0, 3, 0]}\n")
    (tmp_path / "cases.yaml").write_text(
        "defaults:\n  plans: [setback:6]\n  spacing: 2\n  options: {skin_faces: 3000}\n"
        "cases:\n"
        "  - {id: a, ct: phantom:1}\n"
        "  - {id: b, ct: phantom:2, plans: [{preset: advancement, amount: 4}, p.yaml, setback, setback], "
        "options: {bone_faces: 6000}}\n"
        "  - {id: c, ct: scans/c.nrrd, materials: m.json}\n"
    )
    a, b, c = read_cases(tmp_path / "cases.yaml")
    assert a.ct == "phantom:1" and a.spacing == 2.0 and dict(a.options) == {"skin_faces": 3000}
    assert [p.label for p in a.plans] == ["setback_6"] and a.phantom_variant == 1
    assert [p.label for p in b.plans] == ["advancement_4", "p", "setback", "setback-2"]
    assert b.plans[1].path == str(tmp_path / "p.yaml") and b.plans[1].plan().name == "custom"
    assert dict(b.options) == {"skin_faces": 3000, "bone_faces": 6000}  # options merge with the defaults
    assert c.ct == str(tmp_path / "scans" / "c.nrrd") and c.materials == str(tmp_path / "m.json")
    assert a.fingerprint() != b.fingerprint() and a.fingerprint() == read_cases(tmp_path / "cases.yaml")[0].fingerprint()
    (tmp_path / "cases.csv").write_text("id,ct,plans,region,force,accept_anatomy\n"
                                        "x,phantom:3,setback:4;genioplasty,lower-face,yes,true\n\ny,phantom,,,,\n")
    x, y = read_cases(tmp_path / "cases.csv")
    assert [p.label for p in x.plans] == ["setback_4", "genioplasty"] and dict(x.options) == {"region": "lower-face"}
    assert x.force and x.accept_anatomy and not y.force and not y.accept_anatomy
    assert y.ct == "phantom:0" and [p.label for p in y.plans] == ["setback_6"]


def test_example_cases_files_read():
    examples = Path(__file__).resolve().parents[1] / "examples" / "cohorts"
    yaml_cases, csv_cases = read_cases(examples / "cohort.yaml"), read_cases(examples / "cohort.csv")
    assert [c.phantom_variant for c in yaml_cases] == [0, 1, 2, 3, 4, 5, None]
    assert yaml_cases[-1].ct.endswith("vhf_head_ct.nrrd") and yaml_cases[-1].spacing is None
    assert all(Path(p.path).exists() for c in yaml_cases for p in c.plans if p.path)
    assert [c.id for c in csv_cases] == ["phantom-1", "phantom-2", "vhf"]


@pytest.mark.parametrize("text, message", [
    ("id,ct\na,phantom:1\na,phantom:2\n", "duplicate case id 'a'"),
    ("id,ct\n../up,phantom:1\n", "must be letters"),
    ("id,ct\ncohort.csv,phantom:1\n", "name of a batch file"),
    ("id,ct,plans\na,phantom:1,lefort9\n", "unknown preset 'lefort9'"),
    ("id,ct,plans\na,phantom:1,setback:far\n", "must be a number"),
    ("id,ct,skin_fces\na,phantom:1,100\n", "unknown option(s) skin_fces"),
    ("id,ct,skin_faces\na,phantom:1,-5\n", "skin_faces must be >= 0"),
    ("id,ct,skin_step\na,phantom:1,0\n", "skin_step must be a whole number of voxels >= 1, got 0"),
    ("id,ct,spacing\na,phantom:1,9\n", "within 0.5..4 mm"),
    ("id,ct,spacing\na,x.nrrd,2\n", "phantom cases only"),
    ("id,ct,engine\na,phantom:1,warp\n", "unknown engine 'warp'"),
    ("id,ct,element\na,phantom:1,q2\n", "unknown element 'q2'"),
    ("id,ct,engine,element\na,phantom:1,msc,p1\n", "the msc engine has none"),
    ("id,ct,force\na,phantom:1,maybe\n", "force must be true or false"),
    ("id,ct,landmarks\na,phantom:1,a.mrk.json\n", "a.mrk.json"),
    ("id\na\n", "at least 'id' and 'ct'"),
])
def test_read_cases_errors_name_the_row(tmp_path, text, message):
    p = tmp_path / "cases.csv"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        read_cases(p)
    assert message in str(exc.value) and str(p) in str(exc.value)


# --------------------------------------------------------------------------- the batch


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    """One batch on a two-worker LocalCluster: phantom variant 2 (class III) with a good and
    a broken plan, variant 1 (class II) as a CT file written by 'craniosim phantom', and a
    case whose CT is missing."""
    root = tmp_path_factory.mktemp("batch")
    assert main(["-q", "phantom", "--variant", "1", "--spacing", "2", str(root / "v1.nrrd")]) == 0
    (root / "broken_plan.yaml").write_text("name: broken\nmoves: [{segment: nowhere}]\n")
    (root / "cases.yaml").write_text(
        "defaults:\n  " + SMALL + "cases:\n"
        "  - {id: v2, ct: phantom:2, plans: [setback:5, broken_plan.yaml], engine: msc}\n"
        "  - {id: file1, ct: v1.nrrd, plans: [setback:6, advancement:4], engine: elastic}\n"
        "  - {id: broken, ct: missing.nrrd}\n"
    )
    cases = read_cases(root / "cases.yaml")
    out = root / "out"
    res = run_batch(cases, out, workers=2, pictures=False, quiet=True, dashboard=None)
    return {"root": root, "cases": cases, "out": out, "res": res}


def test_batch_records_every_case(cohort):
    out, res = cohort["out"], cohort["res"]
    status = {r["id"]: r["status"] for r in res["records"]}
    assert status == {"v2": "partial", "file1": "ok", "broken": "failed"}
    assert res["counts"] == {"ok": 1, "partial": 1, "failed": 1, "skipped": 0}
    broken = json.loads((out / "broken" / "case.json").read_text())
    assert broken["error"].startswith("load: ") and "missing.nrrd" in broken["error"] and "\n" not in broken["error"]
    # no partial output: the record and the manifest of craniosim's files
    assert sorted(p.name for p in (out / "broken").iterdir()) == [".craniosim-manifest.json", "case.json"]
    v2 = json.loads((out / "v2" / "case.json").read_text())
    assert [p["status"] for p in v2["plans"]] == ["ok", "failed"] and "broken_plan" in v2["error"]
    assert sorted(p.name for p in (out / "v2" / "plans").iterdir()) == ["setback_5"]
    assert v2["input"]["phantom"]["jaw_class"] == "III"
    assert v2["validation"]["status"] == "ok" and broken.get("validation") is None
    rows = [r for r in res["rows"] if not r["plan"] or not r["plan"].startswith("validation/")]
    from craniosim.validate import standard_plans

    standard = [plan.name for _, _, plan in standard_plans()]
    assert [r["plan_name"] for r in res["rows"] if r["case"] == "v2"][2:] == standard
    assert [r["plan"] for r in res["rows"] if r["case"] == "v2"][2] == "validation/bsso_setback_3_mm"
    assert [(r["case"], r["plan"], r["status"]) for r in rows] == [
        ("v2", "setback_5", "ok"), ("v2", "broken_plan", "failed"), ("file1", "setback_6", "ok"),
        ("file1", "advancement_4", "ok"), ("broken", None, "failed")]
    assert rows[0]["jaw_class"] == "III" and rows[2]["jaw_class"] is None
    assert [r["engine"] for r in rows] == ["msc", "msc", "elastic", "elastic", DEFAULT_ENGINE]  # the broken case: the default
    for r, amount in ((rows[0], 5.0), (rows[2], 6.0), (rows[3], 4.0)):  # the chin follows the mandible
        assert 0.15 * amount < r["disp_chin_mean"] < amount and r["disp_forehead_max"] < 0.1 * amount
    assert not list(out.glob(".*"))  # no temporary folders or lock left


def test_cohort_table_and_page(cohort):
    import pyarrow.parquet as pq

    from craniosim.validate import standard_plans

    out, rows = cohort["out"], cohort["res"]["rows"]
    with open(out / "cohort.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(rows) == 5 + 2 * len(standard_plans()) and list(table[0]) == list(rows[0])
    assert float(table[0]["disp_chin_mean"]) == rows[0]["disp_chin_mean"]  # repr: exact round trip
    pt = pq.read_table(out / "cohort.parquet")
    assert pt.num_rows == len(rows) and pt.column_names == list(rows[0])
    assert pt.column("disp_chin_mean").to_pylist()[0] == rows[0]["disp_chin_mean"]
    assert pt.schema.field("model_nodes").type == "int64"
    page = (out / "cohort.html").read_text()
    assert "<svg" in page and "broken" in page and "missing.nrrd" in page
    meta = json.loads((out / "batch.json").read_text())
    assert meta["cases"] == ["v2", "file1", "broken"]


def test_batch_case_equals_single_case_commands(cohort, tmp_path):
    """The case folder holds what 'craniosim build' and 'craniosim simulate' write."""
    root, out = cohort["root"], cohort["out"]
    model = tmp_path / "model"
    assert main(["-q", "build", str(root / "v1.nrrd"), "--skin-faces", "2500", "--bone-faces", "5000",
                 "--out", str(model)]) == 0
    assert main(["-q", "simulate", str(model), "--preset", "setback", "--amount", "6", "--no-pictures", "--engine", "elastic",
                 "--out", str(tmp_path / "sim")]) == 0
    _same_model(model, out / "file1" / "model")
    _same_plan(tmp_path / "sim", out / "file1" / "plans" / "setback_6")


def test_batch_validation_equals_craniosim_validate(cohort, tmp_path):
    """Each case's validation folder and its cohort ratio columns are what 'craniosim
    validate MODEL' gives on the case's model (phantom variant 2, MSC; file1, elastic)."""
    out, rows = cohort["out"], cohort["res"]["rows"]
    for case, engine in (("v2", "msc"), ("file1", "elastic")):
        single = tmp_path / case
        assert main(["-q", "validate", str(out / case / "model"), "--engine", engine, "--out", str(single)]) == 0
        got = json.loads((out / case / "validation" / "validation.json").read_text())
        want = json.loads((single / "validation.json").read_text())
        assert _strip_timing(got) == _strip_timing(want) and got["engine"] == engine
        assert (out / case / "validation" / "validation.md").read_text() == (single / "validation.md").read_text()
        def names(d):
            return sorted(p.name for p in d.iterdir() if not p.name.startswith("."))  # the manifest: the case's

        assert names(out / case / "validation") == names(single)
        assert got["n_rows"] >= 20
        vrows = [r for r in rows if r["case"] == case and r["plan"].startswith("validation/")]
        assert [r["plan_name"] for r in vrows] == [p["plan"] for p in want["plans"]]
        by_plan = {r["plan_name"]: r for r in vrows}
        for w in want["rows"]:
            r, rid = by_plan[w["plan"]], w["ratio_id"]
            assert r[f"ratio_{rid}"] == w["ratio"]
            assert r[f"ratio_{rid}_in_range"] == (w["inside"] if w["measurable"] else None)
            assert (r[f"ratio_{rid}_lo"], r[f"ratio_{rid}_hi"], r[f"ratio_{rid}_typical"]) == (
                w["low"], w["high"], w["typical"])
    assert "published range" in (out / "cohort.html").read_text()


def test_resume_after_an_interruption(cohort, tmp_path):
    """An interrupted run left a half-written folder and lost a case: --resume (here on one
    worker) skips the complete cases, cleans up, and writes the same outputs again."""
    cases, src = cohort["cases"], cohort["out"]
    out = tmp_path / "out"
    shutil.copytree(src, out)
    shutil.move(out / "v2", tmp_path / "v2_before")  # v2 lost ...
    half = out / ".v2.craniosim-0badc0de"
    (half / "model").mkdir(parents=True)  # ... while being written
    (half / "model" / "model.npz").write_bytes(b"half")
    stamp = (out / "file1" / "case.json").stat().st_mtime_ns
    with pytest.raises(InputError, match="--resume"):
        run_batch(cases, out, workers=1, pictures=False, quiet=True, dashboard=None)
    log = io.StringIO()
    res = run_batch(cases, out, workers=1, pictures=False, dashboard=None, resume=True, stream=log)
    assert res["counts"] == {"ok": 1, "partial": 1, "failed": 1, "skipped": 1}  # file1 skipped
    text = log.getvalue()  # not a terminal: one line per case, the dashboard's state
    assert "case file1 skipped (complete)" in text and "case broken failed: load: " in text
    assert "removed 1 half-written folder" in text and "Dask dashboard: off" in text
    assert (out / "file1" / "case.json").stat().st_mtime_ns == stamp
    assert not half.exists() and not list(out.glob(".*"))
    # same outputs as the first run (two workers then, one now), timing fields aside
    _same_model(tmp_path / "v2_before" / "model", out / "v2" / "model")
    _same_plan(tmp_path / "v2_before" / "plans" / "setback_5", out / "v2" / "plans" / "setback_5")
    assert _strip_timing(res["rows"]) == _strip_timing(cohort["res"]["rows"])
    assert (out / "cohort.csv").read_text().count("\n") == len(cohort["res"]["rows"]) + 1


def test_case_folder_of_someone_else_is_not_touched(tmp_path):
    """A folder with the case's name that craniosim did not write: the case fails with
    the output rule's message, the folder is left as it was."""
    from craniosim.batch import run_case

    (tmp_path / "cases.csv").write_text("id,ct\ntaken,missing.nrrd\n")
    (spec,) = read_cases(tmp_path / "cases.csv")
    (tmp_path / "out" / "taken").mkdir(parents=True)
    (tmp_path / "out" / "taken" / "notes.txt").write_text("mine")
    rec = run_case(spec, tmp_path / "out")
    assert rec["status"] == "failed" and rec["error"].startswith("output: ") and "not empty" in rec["error"]
    assert sorted(p.name for p in (tmp_path / "out" / "taken").iterdir()) == ["notes.txt"]
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]


def test_cohort_rows_and_page_show_ratios_against_their_ranges():
    from craniosim.batch import cohort_html, cohort_rows

    def rec(cid, ratios):
        plans = [{"label": "setback_6", "status": "ok", "name": "setback", "displacement_mm": {"chin": {"mean": 2.0}},
                  "validation": [{"id": "pog", "ratio": r, "lo": 0.8, "hi": 1.0, "typical": 0.9,
                                  "in_range": 0.8 <= r <= 1.0} for r in ratios]}]
        return {"id": cid, "status": "ok", "case": {"ct": "phantom:1", "plans": [{}]}, "plans": plans, "model": {}}

    rows = cohort_rows([rec("a", [0.85]), rec("b", [1.3]), {"id": "c", "status": "failed", "error": "load: x",
                                                           "case": {"ct": "x.nrrd", "plans": [{}]}, "plans": []}])
    assert [r["ratio_pog"] for r in rows] == [0.85, 1.3, None]
    assert [r["ratio_pog_in_range"] for r in rows] == [True, False, None]
    assert rows[0]["ratio_pog_lo"] == 0.8 and rows[0]["ratio_pog_typical"] == 0.9 and list(rows[2]) == list(rows[0])
    page = cohort_html(rows, [rec("a", [0.85]), rec("b", [1.3])])
    assert page.count("<circle") == 2 and "fill=\"#1f5fbf\"" in page and "fill=\"#d03030\"" in page
    assert "published range 0.8..1" in page and "pog: 1 of 2 in range" in page
