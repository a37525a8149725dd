"""Where a large mouth opening leaves springs beyond their limits and prisms inverted, and why.

Issue 11 item 1's last goal: a 20 degree mouth opening (``preset("mouth_opening", 20)``)
inverts no prism outside the osteotomy and leaves no spring beyond its limits. This
script measures, on the phantom and ``vhf_head_ct.nrrd`` (default 3-layer models), for
MSC and the elastic engine:

* the counts (``simulate``'s ``stats``), and the springs beyond their limits outside the
  osteotomy by kind, tissue layer, the state of their two ends (d driven, c constrained,
  h held rim, f free), the segment under their rays, and how far beyond the limit;
* where they are (:func:`where_table`): per facial region (``face_regions``), whether
  the column stands on bone found in the CT or is a no-bone margin column filled to the
  mean depth, the column's depth, and the distance from the nearest commissure;
* MSC with 0 / 1 / 10 / 100 / 1000 correction sweeps per step, the consistent law's
  default cap 10000 (``craniosim.msc.LAW_SWEEPS``; its rule 7 ends the sweeps itself, so
  30000 gives the same answer) and 30000 (``sweeps=``): counts, sweeps run, time, and
  how far the nose moves (the sweeps' pull on springs past their stretch limits drags
  tissue over still bone along);
* **feasibility** (:func:`craniosim.surgery.stretch_shortfall`): the pairs of a driven
  node (at its target) and a constrained or held node (at rest) that end farther apart
  than the longest path of springs each at its stretch limit ``rest (1 + s_max)``
  (:func:`craniosim.surgery.shortfall_pairs`: where they lie, and the mean strain their
  shortest rest path would need). Such
  a pair proves that *every* placement of the free nodes leaves a spring on every path
  between them beyond its limit: no law can meet the goal under these boundary
  conditions;
* which held rim rays lie on *holes* of the region (boundary loops other than the
  largest) rather than on its outer rim (:func:`craniosim.surgery.model_rim` keeps only
  the nose's holes as walls), and two experiments: every boundary loop a wall (the rule
  before ``model_rim``) and every hole interior, the nose's too
  (``craniosim.surgery.model_rim`` replaced for the run);
* the no-bone margin columns (no bone found beneath, given a fill point at the mean
  depth): the margin's rim rays are judged by the nearest column on found bone, on the
  skin (:func:`craniosim.surgery.margin_columns`, the rule since 2026-12-17 18:30: their
  side walls and free bottom nodes); one experiment measures the follow rule on the
  skin for every margin column inside the region too (a margin column takes the segment
  of the nearest column on bone found in the CT, by skin distance, within
  ``FOLLOW_MM``), with the 6 mm BSSO setback's largest change (MSC and elastic), since
  the rule belongs to every plan.

* **the physical reference** (``--no-reference`` skips it): the hyperelastic FEM
  (``reference.fem.solve_fem_model(..., nonlinear=True)``: neo-Hookean, linear
  tetrahedra, load steps with Newton) on the same model and boundary conditions, the
  same counts and tables, and its tetrahedra that turn over (those of a sliver, under
  1e-3 of the median volume at rest, counted apart): what the goal asks of MSC measured
  on what a large-deformation continuum does with this tissue, and MSC's and the elastic
  engine's skin distance from it (mean / p90 mm).

Usage::

    python benchmarks/mouth_opening_diagnosis.py [--angle 20] [--models phantom,vhf] [--no-reference]
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np
import scipy.sparse as sps
from scipy.sparse.csgraph import connected_components

import craniosim.surgery as surgery
from craniosim.engine import model_lattice, msc_solve_setup
from craniosim.geometry import unique_edges
from craniosim.plan import preset
from craniosim.simulate import simulate
from craniosim.surgery import shortfall_pairs, straddling, stretch_shortfall, surgery_setup
from craniosim.tissue import face_regions, prism_volumes
from craniosim.tissue.elements import Mouth

REPO = Path(__file__).resolve().parents[1]
VHF = REPO.parent / "shared" / "data" / "vhf_head_ct.nrrd"


def boundary_loops(region_faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, 2) boundary edges and the loop label of each."""
    e, cnt = unique_edges(region_faces, n, return_counts=True)
    b = e[cnt == 1]
    g = sps.coo_matrix((np.ones(b.shape[0]), (b[:, 0], b[:, 1])), shape=(n, n))
    return b, connected_components(g, directed=False)[1][b[:, 0]]


def every_loop(model) -> np.ndarray:
    """Experiment: every boundary loop is a wall (the rim before holes were told apart)."""
    return surgery.rim_vertices(model.region_faces, model.n_region)


def outer_loop_only(model) -> np.ndarray:
    """Experiment: only the outer rim is a wall, the nose's holes are interior too."""
    return surgery.rim_vertices(model.region_faces, model.n_region, walls=np.zeros(model.n_region, dtype=bool))


def skin_follow(setup):
    """Experiment: free margin rays take the segment of the nearest column on found bone, by skin."""
    from scipy.spatial import cKDTree

    model, v = setup.model, setup.model.n_region
    found = np.flatnonzero(np.asarray(model.attachment) != 0)
    ns = setup.node_segment.copy()
    free = np.flatnonzero(ns < 0)
    if free.size and found.size:
        d, i = cKDTree(model.nodes[found]).query(model.nodes[free])
        ok = d <= surgery.FOLLOW_MM
        ns[free[ok]] = setup.node_segment[found[i[ok]]]
    setup.node_segment = ns
    setup.segment_nodes = {n: model.bone_nodes[ns == k] for k, n in enumerate(setup.segment_names)}
    bodies = np.full(model.nodes.shape[0], -1, dtype=np.int64)
    for k, n in enumerate(setup.segment_names):
        if n != "skull":
            bodies[setup.segment_nodes[n]] = k
    setup.bodies = bodies
    setup.rim_distance = surgery.rim_segment_distance(setup)
    setup.rim_free = surgery.operated_rim(setup)
    setup.driven, setup.targets, setup.constrained, setup.held = setup.outer_boundary(setup.transforms)
    return setup


def margin_experiments(model, plan) -> None:
    """The follow rule measured on the skin for every margin column (the rim's are already)."""
    from craniosim.engine import solve_setup

    back = preset("setback", 6)
    rest = {e: solve_setup(model, surgery_setup(model, back), e).positions for e in ("msc", "elastic")}
    s2 = skin_follow(surgery_setup(model, plan, force=True))
    cut_p, cut_s = straddling(s2)
    parts = []
    for e in ("msc", "elastic"):
        r = solve_setup(model, s2, e)
        inv = prism_volumes(r.positions, model.prisms) <= 0
        change = np.linalg.norm(solve_setup(model, skin_follow(surgery_setup(model, back)), e).positions - rest[e], axis=1)
        parts.append(f"{e}: inverted outside {int((inv & ~cut_p).sum())}, springs beyond limits outside "
                     f"{int((~cut_s[r.violated]).sum())}; 6 mm setback changes by up to {change.max():.3f} mm "
                     f"at {int((change > 0).sum())} nodes")
    print(f"  experiment, follow rule measured on the skin for every margin column: infeasible pairs "
          f"{stretch_shortfall(s2)[0]}; " + "; ".join(parts))


def load(name: str):
    from craniosim.pipeline import build_model, phantom_model

    if name == "phantom":
        return phantom_model()
    from craniosim.volume import load_ct

    return build_model(load_ct(VHF))


def describe(model, res, label: str) -> None:
    st = res.stats
    print(f"  {label}: inverted outside/straddling {st['prisms']['inverted_outside_osteotomy']}/"
          f"{st['prisms']['inverted_straddling']}, springs beyond limits outside/straddling "
          f"{st['springs']['outside_limits_outside_osteotomy']}/{st['springs']['outside_limits_straddling']}, "
          f"chin {st['chin']['mean']:.2f} lips {st['lips']['mean']:.2f} cheeks {st['cheeks']['mean']:.2f} "
          f"nose {st['nose']['mean']:.2f} mm")


def springs_table(model, res) -> None:
    s, v = res.setup, model.n_region
    _, cut_s = straddling(s)
    viol = np.asarray(res.solve.violated, dtype=np.int64)
    out = viol[~cut_s[viol]]
    state = np.full(model.nodes.shape[0], "f")
    state[s.constrained], state[s.driven], state[s.held] = "c", "d", "h"
    mats = model.spring_material_arrays()
    strain = res.solve.strain
    seg_name = np.array(list(s.segment_names) + ["free"])
    seg = np.where(s.node_segment >= 0, s.node_segment, len(s.segment_names))
    lz = model.landmarks.lip_z
    rows = Counter()
    for m in out:
        a, b = model.springs[m]
        segs = "+".join(sorted({seg_name[seg[a % v]], seg_name[seg[b % v]]}))
        side = "below" if max(model.nodes[a % v, 2], model.nodes[b % v, 2]) < lz else "above/at"
        rows[(("edge", "vertical", "shear")[int(model.spring_kind[m])], int(model.spring_layer[m]),
              "".join(sorted(state[[a, b]])), segs, side, "stretch" if strain[m] > 0 else "compress")] += 1
    print("    springs beyond limits outside the osteotomy: kind, layer, ends, segment, skin vs lip level, sign: count")
    for k, c in sorted(rows.items(), key=lambda kv: -kv[1])[:12]:
        print("     ", " ".join(str(x) for x in k), ":", c)
    excess = np.where(strain[out] > 0, strain[out] - mats["s_max"][out], -mats["c_max"][out] - strain[out])
    if excess.size:
        h = np.histogram(excess, bins=[0, 1e-4, 1e-3, 1e-2, 0.1, 1.0, np.inf])[0]
        print(f"    beyond the limit by (strain) <1e-4 {h[0]}, 1e-4..1e-3 {h[1]}, 1e-3..0.01 {h[2]}, "
              f"0.01..0.1 {h[3]}, 0.1..1 {h[4]}, >1 {h[5]}; both ends prescribed "
              f"{int(np.sum(np.isin(state[model.springs[out]], list('dch')).all(axis=1)))}")


def commissure_distance(model, points: np.ndarray) -> np.ndarray:
    """Distance (mm) from each point to the nearer commissure of the model's mouth slit."""
    mouth = Mouth.from_dict(model.info["mouth"]) if "mouth" in model.info else None
    if mouth is None or not mouth.found:
        return np.full(len(points), np.nan)
    return np.minimum(np.linalg.norm(points - mouth.left, axis=1), np.linalg.norm(points - mouth.right, axis=1))


def where_table(model, res) -> None:
    """Where the springs beyond their limits and the inverted prisms outside the osteotomy lie."""
    s, v, nl = res.setup, model.n_region, model.n_node_layers
    cut_p, cut_s = straddling(s)
    regions = face_regions(model)
    skin = model.nodes[:v]
    depth = np.linalg.norm(model.nodes[(nl - 1) * v + np.arange(v)] - skin, axis=1)
    bone = np.asarray(model.attachment) != 0
    viol = np.asarray(res.solve.violated, dtype=np.int64)
    out = viol[~cut_s[viol]]
    inv = np.flatnonzero((prism_volumes(res.positions, model.prisms) <= 0) & ~cut_p)
    for label, rays in (("springs beyond limits", model.springs[out] % v), ("inverted prisms", model.prisms[inv, :3] % v)):
        if rays.shape[0] == 0:
            print(f"    {label} outside the osteotomy: none")
            continue
        first = rays[:, 0]
        reg = Counter(next((k for k in ("lips", "chin", "nose", "cheeks", "forehead") if regions[k][r]), "other")
                      for r in first)
        nob = int((~bone[rays]).any(axis=1).sum())
        dc = commissure_distance(model, skin[rays].mean(axis=1))
        h = np.histogram(depth[rays].max(axis=1), bins=[0, 10, 20, 30, np.inf])[0]
        hc = np.histogram(dc, bins=[0, 10, 20, 40, np.inf])[0]
        print(f"    {label} outside the osteotomy {rays.shape[0]}: regions {dict(reg)}; touching a no-bone column {nob}; "
              f"deepest column <10/10-20/20-30/>30 mm {h.tolist()}; from the nearer commissure <10/10-20/20-40/>40 mm {hc.tolist()}")


def pairs_table(model, setup) -> None:
    """Where the pairs that no placement can meet lie, and the stretch they would need."""
    d, c, short, need = shortfall_pairs(setup)
    if d.size == 0:
        print("  feasibility: every driven/constrained pair can be met within the stretch limits")
        return
    v = model.n_region
    names = np.array(list(setup.segment_names) + ["free"])
    seg = lambda n: Counter(names[setup.node_segment[n % v]].tolist())  # noqa: E731
    dc = np.r_[commissure_distance(model, model.nodes[d]), commissure_distance(model, model.nodes[c])]
    print(f"  feasibility: {d.size} driven/constrained pairs end farther apart than the longest path of springs at "
          f"their stretch limits allows (worst {short.max():.2f} mm short); {np.unique(d).size} driven nodes "
          f"{dict(seg(np.unique(d)))}, {np.unique(c).size} constrained {dict(seg(np.unique(c)))}, node layers "
          f"{np.bincount(np.r_[d, c] // v, minlength=model.n_node_layers).tolist()}; ends from the nearer "
          f"commissure median {np.nanmedian(dc):.1f}, max {np.nanmax(dc):.1f} mm; their shortest rest paths would need a mean stretch of "
          f"{need.min():.0%}-{need.max():.0%} (median {np.median(need):.0%})")


def reference_table(model, plan, answers: dict) -> None:
    """The hyperelastic FEM on the same boundary conditions: counts, where, and the engines' distance."""
    from types import SimpleNamespace

    from craniosim.engine import _spring_state
    from craniosim.reference.fem import solve_fem_model
    from craniosim.elastic import tetrahedra

    setup = surgery_setup(model, plan, force=True)
    cut_p, cut_s = straddling(setup)
    t0 = time.perf_counter()
    fem = solve_fem_model(model, setup, nonlinear=True)
    dt = time.perf_counter() - t0
    pos = fem.positions
    strain, viol = _spring_state(model, pos)
    inv = prism_volumes(pos, model.prisms) <= 0
    mesh = tetrahedra(model.nodes, model.prisms)

    def signed(p):
        a, b, c, d = (p[mesh.tets[:, i]] for i in range(4))
        return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0

    v0, v1 = signed(model.nodes), signed(pos)
    flip = np.sign(v1) != np.sign(v0)
    sliver = np.abs(v0) < 1e-3 * np.median(np.abs(v0))
    steps = fem.info.get("steps", [])
    print(f"  neo-Hookean FEM (the physical reference; {len(steps)} load steps, last residual "
          f"{steps[-1]['residual'] if steps else float('nan'):.1e}, {dt:.1f} s): inverted prisms outside/straddling "
          f"{int((inv & ~cut_p).sum())}/{int((inv & cut_p).sum())}, tetrahedra turned over {int(flip.sum())} "
          f"({int((flip & sliver).sum())} of them slivers), springs beyond MSC's limits outside/straddling "
          f"{int((~cut_s[viol]).sum())}/{int(cut_s[viol].sum())}, max stretch {100 * strain.max():.0f} %, "
          f"max compression {-100 * strain.min():.0f} %")
    res = SimpleNamespace(setup=setup, positions=pos, solve=SimpleNamespace(violated=viol, strain=strain))
    springs_table(model, res)
    where_table(model, res)
    skin = np.arange(model.n_region)
    for engine, r in answers.items():
        err = np.linalg.norm(r.positions[skin] - pos[skin], axis=1)
        print(f"    {engine} skin against it: mean {err.mean():.2f}, p90 {np.quantile(err, 0.9):.2f} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angle", type=float, default=20.0)
    ap.add_argument("--models", default="phantom,vhf")
    ap.add_argument("--no-reference", action="store_true", help="skip the hyperelastic FEM")
    args = ap.parse_args()
    print(f"cpu: {os.cpu_count()} logical cores; load average {os.getloadavg()}")
    plan = preset("mouth_opening", args.angle)
    for name in args.models.split(","):
        t0 = time.perf_counter()
        model = load(name)
        print(f"\n{name}: {args.angle:g} degree mouth opening (model built in {time.perf_counter() - t0:.1f} s)")
        answers = {}
        for engine in ("msc", "elastic"):
            res = answers[engine] = simulate(model, plan, force=True, engine=engine)
            describe(model, res, engine)
            springs_table(model, res)
            where_table(model, res)
        if not args.no_reference:
            reference_table(model, plan, answers)
        setup = surgery_setup(model, plan, force=True)
        cut_p, cut_s = straddling(setup)
        lat = model_lattice(model)
        nose = np.flatnonzero(face_regions(model)["nose"])
        for sweeps in (0, 1, 10, 100, 1000, 10000, 30000):
            t1 = time.perf_counter()
            r = msc_solve_setup(lat, setup, sweeps=sweeps)
            dt = time.perf_counter() - t1
            inv = prism_volumes(r.positions, model.prisms) <= 0
            moved = np.linalg.norm(r.positions[nose] - model.nodes[nose], axis=1).mean()
            print(f"  msc sweeps={sweeps}: springs beyond limits outside {int((~cut_s[r.violated]).sum())}, "
                  f"inverted outside {int((inv & ~cut_p).sum())}, nose {moved:.2f} mm, {r.sweeps} sweeps in "
                  f"{1e3 * dt:.1f} ms")
        pairs_table(model, setup)
        b, loop = boundary_loops(model.region_faces, model.n_region)
        big = np.bincount(loop).argmax()
        on_hole = np.zeros(model.n_region, dtype=bool)
        on_hole[b[loop != big].ravel()] = True
        held_rays = np.unique(setup.held % model.n_region)
        print(f"  rim: {np.unique(b.ravel()).size} boundary vertices in {np.unique(loop).size} loops "
              f"(outer {np.unique(b[loop == big].ravel()).size}); held rim rays {held_rays.size}, "
              f"{int(on_hole[held_rays].sum())} of them on holes")
        original = surgery.model_rim
        for label, rim in (("every loop a wall (before model_rim)", every_loop),
                           ("every hole interior, the nose's too", outer_loop_only)):
            surgery.model_rim = rim
            try:
                s2 = surgery_setup(model, plan, force=True)
                pairs, worst = stretch_shortfall(s2)
                print(f"  experiment, {label}: infeasible pairs {pairs} (worst {worst:.2f} mm)")
                for engine in ("msc", "elastic"):
                    describe(model, simulate(model, plan, force=True, engine=engine), engine)
            finally:
                surgery.model_rim = original
        margin_experiments(model, plan)


if __name__ == "__main__":
    main()
