"""The planner session: six-DOF moves, updates equal simulate(), plan files, undo, tables, engines.

The browser app on top of it is tested in tests/test_webplanner.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.errors import PlanError, SolverError
from craniosim.geometry import rotation_matrix
from craniosim.plan import DIRECTIONS, load_plan, move_matrix, preset
from craniosim.planner import DOFS, PlannerSession
from craniosim.simulate import simulate


@pytest.fixture(scope="module")
def model(phantom_model):
    return phantom_model


@pytest.fixture(scope="module")
def session(model):
    return PlannerSession(model, segments=["lefort1"])


def test_segments_and_dofs(session):
    assert set(session.segment_names) == {"maxilla", "skull", "mandible"}
    assert "skull" not in session.movable and "maxilla" in session.movable
    assert session.dofs("mandible") == session.dofs("maxilla") == DOFS
    assert DOFS == ("anterior", "superior", "left", "pitch", "roll", "yaw")
    assert session.moves["mandible"].pivot == "condyles" and session.moves["maxilla"].pivot == "upper_centre"
    with pytest.raises(PlanError, match="unknown segment"):
        session.set_move("jaw", anterior=2)
    with pytest.raises(PlanError, match="degree of freedom"):
        session.set_dof("mandible", "twist", 1.0)
    with pytest.raises(PlanError, match="unknown pivot"):
        session.set_pivot("mandible", "no_such_point")


def test_update_matches_simulate(model, session):
    session.set_move("mandible", anterior=-5.0, pitch=4.0, yaw=1.5)
    session.set_move("maxilla", anterior=3.0, superior=1.5, roll=-2.0)
    up = session.update()
    res = simulate(model, session.plan(), force=True)  # the whole mandible moves: condyles too
    np.testing.assert_array_equal(up.skin.vertices, res.skin_post.vertices)
    np.testing.assert_array_equal(up.skin.faces, model.skin.faces)
    np.testing.assert_array_equal(up.bone.vertices, res.bone_post.vertices)
    np.testing.assert_array_equal(up.bone.faces, res.bone_post.faces)
    np.testing.assert_allclose(up.displacement, np.linalg.norm(res.displacement, axis=1), atol=1e-12)
    assert up.displacement.max() > 2.0  # the face really moved
    assert up.solve_s > 0 and session.timings[-1][0] == up.solve_s and up.timing_s["total"] >= up.solve_s
    # the quality numbers are those simulate reports
    q = session.quality(up)
    assert q["springs_outside"] == res.stats["springs"]["outside_limits"]
    assert q["prisms_inverted"] == res.stats["prisms"]["inverted_after"] - res.stats["prisms"]["inverted_before"]
    assert q["prisms_inverted_across_cut"] == res.stats["prisms"]["inverted_across_cut"]
    regions = {r["region"]: r for r in session.region_table(up)}
    assert regions["chin"]["max"] == pytest.approx(res.stats["chin"]["max"])
    # a second, different state: the update is stateless (solved from rest every time)
    session.set_move("maxilla")
    session.set_dof("mandible", "superior", 2.0)
    again = session.update()
    np.testing.assert_array_equal(again.skin.vertices, simulate(model, session.plan(), force=True).skin_post.vertices)
    session.reset()


def test_rotations_compose_about_the_pivot(model, session):
    """pitch, roll and yaw turn about their anatomical axes through the pivot, pitch first."""
    pts = session.points
    session.set_move("maxilla", pitch=3.0, roll=-2.0, yaw=4.0, anterior=1.0)
    m = session.transforms()["maxilla"]
    r = rotation_matrix(DIRECTIONS["superior"], 4.0) @ rotation_matrix(DIRECTIONS["anterior"], -2.0) @ \
        rotation_matrix(DIRECTIONS["left"], 3.0)
    np.testing.assert_allclose(m[:3, :3], r, atol=1e-12)
    c = pts["upper_centre"]
    np.testing.assert_allclose(m[:3, :3] @ c + m[:3, 3], c + [0.0, -1.0, 0.0], atol=1e-9)  # the pivot only translates
    # positive pitch of the mandible opens the mouth: the chin goes down and back
    session.set_move("mandible", pitch=10.0)
    chin = pts["pogonion"]
    moved = move_matrix(session.plan().moves[-1], pts) @ np.append(chin, 1.0)
    assert moved[2] < chin[2] - 1.0 and moved[1] > chin[1] + 1.0
    session.reset()


def test_zero_state_gives_rest(model, session):
    session.set_move("mandible", anterior=4.0)
    session.update()
    session.reset()
    assert session.plan().moves == ()
    up = session.update()
    np.testing.assert_array_equal(up.skin.vertices, model.skin.vertices)
    assert np.all(up.displacement == 0.0)
    assert session.quality(up)["warnings"] == []
    tri = np.sort(up.bone.vertices[up.bone.faces].reshape(-1, 9), axis=0)
    np.testing.assert_array_equal(tri, np.sort(model.bone.vertices[model.bone.faces].reshape(-1, 9), axis=0))


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_save_and_reload_plan(model, session, tmp_path, suffix):
    session.set_move("mandible", anterior=-3.7, left=1.2, pitch=6.5, roll=1.0)
    session.set_move("maxilla", superior=-2.25, yaw=-1.5)
    expected = session.update().skin.vertices
    path = session.save_plan(tmp_path / f"plan{suffix}")
    loaded = load_plan(path)
    np.testing.assert_array_equal(simulate(model, loaded, force=True).skin_post.vertices, expected)
    again = PlannerSession(model, plan=loaded)
    assert again.get_move("mandible") == pytest.approx(
        {"anterior": -3.7, "superior": 0.0, "left": 1.2, "pitch": 6.5, "roll": 1.0, "yaw": 0.0}, abs=1e-9)
    assert again.get_move("maxilla") == pytest.approx(
        {"anterior": 0.0, "superior": -2.25, "left": 0.0, "pitch": 0.0, "roll": 0.0, "yaw": -1.5}, abs=1e-9)
    np.testing.assert_allclose(again.update().skin.vertices, expected, atol=1e-9)
    # load into a running session: one undo step
    session.reset()
    session.load(path)
    assert session.get_move("maxilla")["yaw"] == pytest.approx(-1.5)
    session.undo()
    assert session.plan().moves == ()
    session.reset()


def test_old_style_rotation_plan(model):
    """A plan's rotation about a named axis becomes the matching degree of freedom."""
    s = PlannerSession(model, plan=preset("mouth_opening", 12.0))
    assert s.get_move("mandible")["pitch"] == pytest.approx(12.0)
    np.testing.assert_array_equal(s.update().skin.vertices, simulate(model, preset("mouth_opening", 12.0)).skin_post.vertices)


def test_starting_plan_and_bounds(model):
    s = PlannerSession(model, plan=preset("lefort1", 4.0, impaction=2.0))
    assert s.get_move("maxilla") == {"anterior": 4.0, "superior": 2.0, "left": 0.0, "pitch": 0.0, "roll": 0.0, "yaw": 0.0}
    np.testing.assert_array_equal(s.update().skin.vertices, simulate(model, preset("lefort1", 4.0, impaction=2.0)).skin_post.vertices)
    s.set_move("maxilla", anterior=25.0)
    with pytest.raises(PlanError, match="sanity bound"):
        s.update()


def test_undo_redo_groups(model):
    s = PlannerSession(model)
    for v in (1.0, 2.0, 3.0):  # one drag: one step
        s.set_dof("mandible", "anterior", v, group=("mandible", "anterior"))
    s.seal()
    s.set_dof("mandible", "pitch", 5.0)
    s.set_dof("mandible", "left", 1.0)
    assert s.undo() and s.get_move("mandible")["left"] == 0.0 and s.get_move("mandible")["pitch"] == 5.0
    assert s.undo() and s.get_move("mandible")["pitch"] == 0.0 and s.get_move("mandible")["anterior"] == 3.0
    assert s.undo() and s.get_move("mandible")["anterior"] == 0.0
    assert not s.undo()
    assert s.redo() and s.get_move("mandible")["anterior"] == 3.0
    s.set_dof("mandible", "superior", 1.0)  # a new change drops the redo steps
    assert not s.redo()
    s.set_dof("mandible", "superior", 1.0)  # no change: no step
    assert s.undo() and s.get_move("mandible")["superior"] == 0.0


def test_landmark_table(model):
    s = PlannerSession(model, plan=preset("advancement", 5.0))
    rows = {r["name"]: r for r in s.landmark_table(s.update())}
    assert set(rows) >= {"pogonion", "menton", "condyles"}
    pog = rows["pogonion"]
    assert pog["segment"] == "distal"  # a BSSO advancement moves the distal segment
    assert pog["hard_along"] == pytest.approx(5.0) and pog["hard_mm"] == pytest.approx(5.0) and pog["direction"] == "AP"
    # the soft chin: the skin in front of the bony chin, moved forward by less than the bone
    v = pog["soft_vertex"]
    gap = model.skin.vertices[v] - s.points["pogonion"]
    assert gap @ DIRECTIONS["anterior"] > 2.0 and np.linalg.norm(gap) < 20.0
    assert 0.5 < pog["soft_along"] <= 5.0 + 1e-6
    assert pog["ratio"] == pytest.approx(pog["soft_along"] / 5.0)
    s.reset()
    rows = {r["name"]: r for r in s.landmark_table(s.update())}
    assert rows["pogonion"]["hard_mm"] == 0.0 and rows["pogonion"]["ratio"] is None


def test_elastic_engine(model):
    s = PlannerSession(model, plan=preset("setback", 5.0), engine="elastic")
    up = s.update()
    pog = {r["name"]: r for r in s.landmark_table(up)}["pogonion"]
    assert pog["hard_along"] == pytest.approx(-5.0)
    assert -5.0 - 0.01 <= pog["soft_along"] < -2.0  # the chin goes back with the bone (elastic: 1.0002 of it)
    s.set_engine("msc")
    msc_up = s.update()
    assert not np.array_equal(msc_up.skin.vertices, up.skin.vertices)  # another engine, another answer
    with pytest.raises(SolverError, match="unknown engine"):
        s.set_engine("fem")


def test_cephalometric_ratios(model):
    """With the phantom's cephalometric ground truth, the table gives the published ratios of the operation."""
    from craniosim.cephalometry import load_clinical_ratios
    from craniosim.phantom import ground_truth_landmarks

    lm = {k: v for k, v in ground_truth_landmarks().items() if k != "occlusal_z"}
    published = {(r["operation"], r["soft"], r["hard"]): r["range"] for r in load_clinical_ratios()["ratios"]}
    s = PlannerSession(model, plan=preset("setback", 6.0), landmarks=lm)
    rows = [r for r in s.landmark_table(s.update()) if r["operation"]]
    assert {r["operation"] for r in rows} == {"bsso_setback"}
    pog = next(r for r in rows if r["name"] == "Pog' / Pog")
    assert pog["segment"] == "distal" and pog["range"] == published[("bsso_setback", "soft_pogonion", "pogonion")]
    assert pog["hard_along"] == pytest.approx(-6.0)  # the bony chin goes back 6 mm
    assert pog["soft_along"] < 0 and pog["ratio"] == pytest.approx(pog["soft_along"] / pog["hard_along"])
    assert pog["in_range"] == (pog["range"][0] <= pog["ratio"] <= pog["range"][1])
    # the same head advanced: the advancement's ratios; the maxilla moved: Le Fort I's
    s.load_moves(preset("advancement", 5.0).moves)
    assert {r["operation"] for r in s.landmark_table(s.update()) if r["operation"]} == {"bsso_advancement"}
    s2 = PlannerSession(model, plan=preset("lefort1", 4.0, impaction=2.0), landmarks=lm)
    ops = {r["operation"]: r for r in s2.landmark_table(s2.update()) if r["operation"]}
    assert set(ops) <= {"lefort1_advancement", "lefort1_impaction"} and ops
    assert all(r["segment"] == "maxilla" for r in ops.values())


def test_cephalometric_ratio_the_scan_cannot_measure_is_not_judged(model):
    """With the upper arch edentulous (as vhf's), the Le Fort I lip ratio measures the
    alveolar crest: the planner still shows it, with the reason, and judges it neither in
    nor out of its range; the other ratios are judged as before."""
    import copy
    import dataclasses

    from craniosim.phantom import ground_truth_landmarks

    lm = {k: v for k, v in ground_truth_landmarks().items() if k != "occlusal_z"}
    plan = preset("lefort1", 4.0, impaction=2.0)
    bare = copy.copy(model)
    bare.cephalometry = dataclasses.replace(model.cephalometry, dentate={"upper": False, "lower": True})
    rows = {}
    for name, m in (("dentate", model), ("edentulous", bare)):
        s = PlannerSession(m, plan=plan, landmarks=lm)
        rows[name] = {r["name"]: r for r in s.landmark_table(s.update()) if r["operation"]}
    assert set(rows["dentate"]) == set(rows["edentulous"])
    # the impaction's stomion superius / upper incisor (the phantom's landmarks have no labrale superius)
    lip = [n for n, r in rows["dentate"].items() if r["operation"] == "lefort1_impaction"]
    assert len(lip) == 1, sorted(rows["dentate"])
    for name, r in rows["dentate"].items():
        e = rows["edentulous"][name]
        assert e["ratio"] == r["ratio"] and r["note"] == "" and r["in_range"] is not None
        if name in lip:
            assert e["in_range"] is None and "upper arch is edentulous" in e["note"]
        else:
            assert e["in_range"] == r["in_range"] and e["note"] == ""


def test_planner_locates_a_fold_as_simulate_does(model):
    """The planner's quality names where prisms turn over and whether the skin folds,
    with simulate's rule (the demo's setback: two beneath the skin of the lower face)."""
    s = PlannerSession(model, plan=preset("setback", 6.0))
    s.set_engine("elastic")
    q = s.quality(s.update())
    assert q["prisms_inverted"] - q["prisms_inverted_across_cut"] == 2
    (warn,) = [w for w in q["warnings"] if "inside out" in w]
    assert warn == "2 prisms turned inside out (2 in the lower face; the tissue folds beneath the skin: reduce the move)"
