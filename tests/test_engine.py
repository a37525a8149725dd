"""The engine registry: every engine selectable everywhere, results of the same form,
the elastic engine equal to the FEM reference through every entry point."""

from __future__ import annotations

import json

import numpy as np
import pytest

from craniosim.cli import main
from craniosim.engine import ENGINES, check_engine, model_elastic, solve
from craniosim.errors import SolverError
from craniosim.plan import preset
from craniosim.planner import PlannerSession
from craniosim.reference.compare import compare_bc
from craniosim.reference.fem import solve_fem_model
from craniosim.simulate import animate, simulate, skin_after
from craniosim.surgery import surgery_setup


@pytest.mark.parametrize("plan", [preset("setback", 6), preset("mouth_opening", 10)], ids=["setback", "mouth"])
def test_simulate_elastic_equals_the_fem_reference(phantom_model, plan):
    res = simulate(phantom_model, plan, engine="elastic")
    fem = solve_fem_model(phantom_model, res.setup, cg_rtol=1e-13)
    assert res.engine == "elastic"
    assert np.abs(res.positions - fem.positions).max() < 1e-6
    # the skin follows: the same region displacement as FEM's skin nodes
    skin = phantom_model.skin_nodes
    disp = res.displacement[np.asarray(phantom_model.region_vertices)]
    np.testing.assert_allclose(disp, fem.positions[skin] - phantom_model.nodes[skin], atol=1e-6)


def test_results_have_the_same_form_for_every_engine(phantom_model):
    plan = preset("setback", 6)
    msc, el = (simulate(phantom_model, plan, engine=e) for e in ENGINES)
    for a in ("positions", "displacement"):
        assert getattr(msc, a).shape == getattr(el, a).shape
    assert msc.stats.keys() == el.stats.keys()
    for k in ("prisms", "springs", "nodes"):
        assert msc.stats[k].keys() == el.stats[k].keys()
    assert msc.timing_s.keys() == el.timing_s.keys()
    assert el.solve.strain.shape == msc.solve.strain.shape
    # the two engines disagree (that is what the comparison is for), but both move the chin back
    assert msc.stats["chin"]["mean"] > 1.0 and el.stats["chin"]["mean"] > 1.0


def test_the_elastic_engine_is_built_once_per_model(phantom_model):
    eng = model_elastic(phantom_model)
    setup = surgery_setup(phantom_model, preset("setback", 4))
    simulate(phantom_model, preset("setback", 4), engine="elastic")
    n = eng.n_factorisations
    again = simulate(phantom_model, preset("setback", 7), engine="elastic")  # same pattern: no new factorisation
    assert model_elastic(phantom_model) is eng and eng.n_factorisations == n
    assert again.timing_s["prepare"] < 0.05
    direct = solve(phantom_model, setup.driven, setup.targets, setup.constrained, "elastic")
    assert direct.steps == 0 and direct.reached > setup.driven.size


def test_elastic_animation_frames_are_solves(phantom_model):
    plan = preset("mouth_opening", 10)
    frames = animate(phantom_model, plan, 2, engine="elastic")
    last = simulate(phantom_model, plan, engine="elastic")
    np.testing.assert_allclose(frames[-1].vertices, last.skin_post.vertices, atol=1e-9)


def test_planner_session_uses_its_engine(phantom_model):
    session = PlannerSession(phantom_model, engine="elastic")
    session.set_move("mandible", anterior=-5)
    up = session.update()
    ref = simulate(phantom_model, session.plan(), engine="elastic", force=True)  # the whole mandible: condyles too
    np.testing.assert_allclose(up.skin.vertices, ref.skin_post.vertices, atol=1e-9)
    with pytest.raises(SolverError, match="unknown engine"):
        PlannerSession(phantom_model, engine="fem")


def test_compare_measures_the_elastic_engine(phantom_model):
    setup = surgery_setup(phantom_model, preset("setback", 6))
    res = compare_bc(phantom_model, setup, methods=("elastic",), fem_kwargs={"cg_rtol": 1e-13})
    e = res.methods["elastic"]
    assert e["errors"]["overall"]["max"] < 1e-6 and e["prepare_s"] > 0 and e["time_s"] > 0


def test_a_bad_engine_name_is_one_error(phantom_model, tmp_path, capsys, model_dir):
    with pytest.raises(SolverError, match=r"unknown engine 'fem' \(known: msc, elastic\)"):
        simulate(phantom_model, preset("setback", 6), engine="fem")
    with pytest.raises(SolverError):
        check_engine("MSC")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:  # a usage error: argparse exits 2
        main(["simulate", str(model_dir), "--preset", "setback", "--out", str(out), "--engine", "fem"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and "--engine" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_cli_engine_elastic_writes_the_same_files(tmp_path, model_dir):
    outs = {}
    for engine in ENGINES:
        out = tmp_path / engine
        assert main(["-q", "simulate", str(model_dir), "--preset", "setback", "--out", str(out), "--no-pictures",
                     "--engine", engine]) == 0
        outs[engine] = out
    names = {e: sorted(p.name for p in o.iterdir()) for e, o in outs.items()}
    assert names["msc"] == names["elastic"]
    s = {e: json.loads((o / "summary.json").read_text()) for e, o in outs.items()}
    assert s["elastic"]["engine"] == "elastic" and s["msc"]["engine"] == "msc"
    assert s["msc"].keys() == s["elastic"].keys()
    assert s["msc"]["displacement_mm"].keys() == s["elastic"]["displacement_mm"].keys()
    assert "linear elasticity" in (outs["elastic"] / "report.html").read_text()


@pytest.mark.parametrize("engine", ENGINES)
def test_every_engine_holds_the_rim_over_bone_that_stays(phantom_model, engine):
    """The outer-boundary rule is part of the boundary conditions: the rim rays over
    still bone beyond the free margin are constrained for MSC as for the elastic engine;
    over the moved jaw the rim goes along; outer="free" holds nothing."""
    from craniosim.surgery import outer_nodes

    res = simulate(phantom_model, preset("setback", 6), engine=engine)
    setup = res.setup
    v, nl = phantom_model.n_region, phantom_model.n_node_layers
    rim_v = outer_nodes(phantom_model, "fixed")
    rim_v = rim_v[rim_v < v]
    from scipy.spatial import cKDTree

    from craniosim.surgery import OUTER_MARGIN_MM

    over_moved = np.isin((nl - 1) * v + rim_v, setup.driven)
    x = phantom_model.nodes
    operated = np.concatenate([setup.segment_nodes[n] for n in setup.segment_names if n != "skull"])
    far = cKDTree(x[operated]).query(x[(nl - 1) * v + rim_v])[0] > OUTER_MARGIN_MM
    assert over_moved.any() and far.any() and (~over_moved & ~far).any()
    assert np.isin(setup.held, setup.constrained).all() and not np.isin(setup.held, setup.driven).any()
    assert res.stats["nodes"]["held_rim"] == setup.held.size == nl * far.sum()
    moved = np.linalg.norm(res.positions - phantom_model.nodes, axis=1)
    assert moved[setup.held].max() == 0.0
    assert moved[rim_v[over_moved]].max() > 1.0
    free = simulate(phantom_model, preset("setback", 6), engine=engine, outer="free")
    assert free.setup.held.size == 0 and free.stats["nodes"]["held_rim"] == 0
    assert np.linalg.norm(free.positions - phantom_model.nodes, axis=1)[rim_v[far]].max() > 0.0


def test_msc_solves_with_the_bodies_given(phantom_model):
    """``bodies=setup.bodies`` (every operated segment a body) is what simulate passes to MSC;
    without bodies (or with none, all -1) it is the plain kernel solve of the boundary
    conditions as given (then rule 8), which differs; engine.msc_solve (compare,
    calibrate) with the model's prisms is the same solve; the elastic engine gets the same answer either way (a node driven to rest is a
    node held at rest)."""
    from craniosim import msc
    from craniosim.engine import model_lattice, msc_boundary, msc_solve, volume_limit

    model = phantom_model
    setup = surgery_setup(model, preset("setback", 6))
    d, t, c = setup.boundary(setup.transforms)
    with_bodies = solve(model, d, t, c, "msc", bodies=setup.bodies).positions
    np.testing.assert_array_equal(with_bodies, simulate(model, preset("setback", 6), engine="msc").positions)
    lat = model_lattice(model)
    np.testing.assert_array_equal(with_bodies, msc_solve(lat, d, t, c, bodies=setup.bodies, cells=model.prisms).positions)
    # the engine's MSC is the kernel's solve, then rule 8 (the prisms' volume limit)
    plain = volume_limit(lat, msc.solve(lat, d, t, c).positions, model.prisms, np.concatenate([d, c]),
                         np.r_[np.zeros(d.size, int), np.ones(c.size, int)])[0]
    np.testing.assert_array_equal(solve(model, d, t, c, "msc").positions, plain)
    none = np.full(model.nodes.shape[0], -1)
    np.testing.assert_array_equal(solve(model, d, t, c, "msc", bodies=none).positions, plain)
    assert np.abs(plain - with_bodies).max() > 0.1
    d2, t2, c2, g2, _ = msc_boundary(d, t, c, setup.bodies, model.nodes)
    np.testing.assert_array_equal(g2, setup.bodies[d2])
    assert d2.size > d.size and np.isin(setup.segment_nodes["proximal_l"], d2).all()
    promoted = ~np.isin(d2, d)
    assert np.array_equal(d2, np.sort(d2)) and np.array_equal(np.sort(d2[promoted]), np.sort(c[~np.isin(c, c2)]))
    np.testing.assert_array_equal(t2[promoted], model.nodes[d2[promoted]])
    np.testing.assert_array_equal(t2[~promoted], t)  # setup.boundary's driven nodes are sorted too
    np.testing.assert_allclose(solve(model, d2, t2, c2, "elastic").positions,
                               solve(model, d, t, c, "elastic").positions, atol=1e-9)
    with pytest.raises(SolverError, match="bodies must be an integer array of shape"):
        solve(model, d, t, c, "msc", bodies=none[:5])


def test_msc_animation_frames_use_the_bodies(phantom_model):
    """Animation frames (simulate.animate) are the single solves, bodies included."""
    plan = preset("setback", 6)
    frames = animate(phantom_model, plan, n_frames=3, engine="msc")
    setup = surgery_setup(phantom_model, plan)
    d, t, c = setup.at_fraction(1.0)
    last = solve(phantom_model, d, t, c, "msc", rotations=setup.rotations(d), bodies=setup.bodies).positions
    np.testing.assert_allclose(frames[-1].vertices, skin_after(phantom_model, last).vertices, atol=1e-12)
    assert np.abs(frames[-1].vertices - skin_after(phantom_model, solve(
        phantom_model, d, t, c, "msc", bodies=np.full(phantom_model.nodes.shape[0], -1)).positions).vertices).max() > 0.1


@pytest.mark.parametrize("engine", ENGINES)
def test_solve_setup_takes_everything_from_the_setup(phantom_model, engine):
    """engine.solve_setup solves a setup with its rotations and bodies (what simulate and the
    planner solve): equal to the explicit call; with the plan's own transforms equal to the
    setup's own boundary; other transforms give setup.boundary(transforms), and leaving the
    bodies out (MSC) or the rotations out (a mouth opening, MSC rule 4) changes the answer."""
    from craniosim.engine import solve_setup

    model = phantom_model
    plan = preset("mouth_opening", 10)
    setup = surgery_setup(model, plan)
    res = solve_setup(model, setup, engine)
    full = solve(model, setup.driven, setup.targets, setup.constrained, engine,
                 rotations=setup.rotations(setup.driven), bodies=setup.bodies)
    np.testing.assert_array_equal(res.positions, full.positions)
    np.testing.assert_array_equal(res.positions, simulate(model, plan, engine=engine).positions)
    assert res.boundary_s > 0.0 and full.boundary_s == 0.0
    np.testing.assert_array_equal(solve_setup(model, setup, engine, setup.transforms).positions, res.positions)
    half = setup.transforms_of(plan.moves, fraction=0.5)
    d, t, c = setup.boundary(half)
    np.testing.assert_array_equal(solve_setup(model, setup, engine, half).positions,
                                  solve(model, d, t, c, engine, rotations=setup.rotations(d, half),
                                        bodies=setup.bodies).positions)
    if engine == "msc":
        bare = solve(model, setup.driven, setup.targets, setup.constrained, engine).positions
        unturned = solve(model, setup.driven, setup.targets, setup.constrained, engine, bodies=setup.bodies).positions
        assert np.abs(bare - res.positions).max() > 0.1 and np.abs(unturned - res.positions).max() > 0.01


def test_msc_chin_column_follows_its_bone_as_the_elastic_engine_does(phantom_model):
    """MSC rule 2's held length: over bone moved rigidly 6 mm (BSSO setback), every node
    of the soft pogonion's column (skin, middle, bone) follows the bone within 0.01 of
    the elastic engine's share (before: 0.908 at the skin against the elastic 0.983, lost
    to the skull 50 mm away), and nearly 1:1."""
    m = phantom_model
    res = {e: simulate(m, preset("setback", 6), engine=e) for e in ENGINES}
    ant = np.asarray(m.cephalometry.frame.anterior)
    v = int(np.argmin(np.linalg.norm(m.nodes[: m.n_region] - m.cephalometry.positions()["soft_pogonion"], axis=1)))
    column = [layer * m.n_region + v for layer in range(m.n_node_layers)]
    setup = res["msc"].setup
    bone = setup.targets[np.searchsorted(setup.driven, column[-1])] - m.nodes[column[-1]]
    assert setup.driven[np.searchsorted(setup.driven, column[-1])] == column[-1]  # on the moved bone
    share = {e: (r.positions[column] - m.nodes[column]) @ ant / (bone @ ant) for e, r in res.items()}
    np.testing.assert_allclose(share["msc"], share["elastic"], atol=0.01)
    assert share["msc"][0] > 0.97


def test_the_element_is_chosen_everywhere_and_cached_per_element(phantom_model):
    plan = preset("setback", 6)
    default, p1 = simulate(phantom_model, plan), simulate(phantom_model, plan, element="p1")
    assert default.element == "esbbar" and p1.element == "p1" and simulate(phantom_model, plan, engine="msc").element is None
    assert model_elastic(phantom_model, "p1") is model_elastic(phantom_model, "p1") is not model_elastic(phantom_model)
    assert model_elastic(phantom_model, "p1").element == "p1"
    # each element is its own FEM solution: p1 equals the P1 reference, and differs from esbbar by more than noise
    fem = solve_fem_model(phantom_model, p1.setup, element="p1", cg_rtol=1e-13)
    assert np.abs(p1.positions - fem.positions).max() < 1e-6
    assert np.abs(p1.positions - default.positions).max() > 0.1
    # the animation, the planner, compare and validate solve with the element named
    frames = animate(phantom_model, plan, 1, element="p1")
    np.testing.assert_allclose(frames[-1].vertices, p1.skin_post.vertices, atol=1e-9)
    session = PlannerSession(phantom_model, element="p1")
    session.set_move("mandible", anterior=-5)
    ref = simulate(phantom_model, session.plan(), element="p1", force=True)
    np.testing.assert_allclose(session.update().skin.vertices, ref.skin_post.vertices, atol=1e-9)
    session.set_engine("msc")
    assert session.element is None and session.elastic_element == "p1"
    res = compare_bc(phantom_model, p1.setup, methods=("elastic",), element="p1", fem_kwargs={"cg_rtol": 1e-13})
    assert res.methods["elastic"]["element"] == res.methods["fem"]["element"] == "p1"
    assert res.methods["elastic"]["errors"]["overall"]["max"] < 1e-6
    with pytest.raises(SolverError, match="unknown element 'q2'"):
        simulate(phantom_model, plan, element="q2")
    with pytest.raises(SolverError, match="msc engine has none"):
        simulate(phantom_model, plan, engine="msc", element="p1")


def test_cli_element_flag(tmp_path, capsys, model_dir):
    out = tmp_path / "p1"
    assert main(["-q", "simulate", str(model_dir), "--preset", "setback", "--out", str(out), "--no-pictures",
                 "--element", "p1"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["engine"] == "elastic" and s["element"] == "p1"
    assert "(p1 element)" in (out / "report.html").read_text()
    capsys.readouterr()  # the run's warnings
    bad = tmp_path / "bad"
    assert main(["simulate", str(model_dir), "--preset", "setback", "--out", str(bad), "--engine", "msc",
                 "--element", "p1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--element p1" in err and "msc" in err and len(err.splitlines()) == 1
    assert not bad.exists()
    with pytest.raises(SystemExit) as exc:  # an unknown element: argparse's usage error
        main(["simulate", str(model_dir), "--preset", "setback", "--out", str(bad), "--element", "q2"])
    assert exc.value.code == 2 and not bad.exists()
