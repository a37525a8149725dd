"""Measure the MSC laws on the real tissue pipeline: refinement, move size, mouth opening.

Usage::

    python benchmarks/msc_law_study.py [--vhf PATH] [--json OUT.json] [--quick]

For the phantom and ``vhf_head_ct.nrrd`` (default path ``../shared/data`` beside the
checkout), builds the tissue model with the default materials at 3/5/9 node layers
(10k skin triangles) and at 10k/20k/40k skin triangles (3 layers), and for each MSC law
(:data:`craniosim.msc.LAWS`; ``--laws consistent,elastic`` adds the linear-elastic engine
on the same models, the reference for what the mesh alone changes) reports:

* chin and lips: mean skin displacement (mm) under a 6 mm mandibular setback
  (``simulate(...).stats[region]["mean"]``, a per-vertex mean), the same weighted by the
  vertices' areas (``*_6_area``: a third of each triangle to each corner), and as surface
  means (``*_6_surf``, :func:`craniosim.landmarks.region_means`: the displacement
  integrated over the region's skin, each triangle counted where its parts lie, the
  triangles across the mouth slit split at the lip level), the displacement at the soft
  landmarks labrale inferius, soft B and soft pogonion, and the spread of each over the
  refinements. Only the surface mean compares the same skin on every mesh: the lips
  region is a still upper and a moving lower lip, and a vertex mean (or a vertex's area)
  puts the skin within half a triangle of the lip level on the side of the nearest
  vertex, up to 2.5 mm of lip on the 10k mesh;
* soft/hard ratios at 3 and 10 mm setbacks: chin-region mean displacement / move, and
  soft pogonion (the tissue region's skin vertex nearest the cephalometric soft pogonion)
  displacement along the bone's move / move;
* 15 and 20 degree mouth openings: prisms inverted outside / inside the osteotomy
  (:func:`craniosim.surgery.straddling`: columns over bone that moves differently) and
  springs left outside their limits (all, and those straddling the osteotomy);
* a 6 mm setback: springs outside their limits and prisms inverted outside the osteotomy.

It prints the machine (CPU, cores) and the load average before and after: compare only
numbers from one run.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

CONFIGS = [(3, 10000), (5, 10000), (9, 10000), (3, 20000), (3, 40000)]
LANDMARKS = ("labrale_inferius", "soft_b", "soft_pogonion")
LANDMARK_KEYS = tuple(f"{n}_6" for n in LANDMARKS)


def measure(model, law: str, anchor: bool = True) -> dict:
    import importlib

    from craniosim import msc
    from craniosim.plan import named_points, preset

    sim = importlib.import_module("craniosim.simulate")  # the module (the package exports the function)

    orig = msc.solve
    engine = "elastic" if law == "elastic" else "msc"  # "elastic": the linear-elastic engine, for comparison
    if engine == "msc":
        msc.solve = functools.partial(orig, law=law, anchor=anchor)  # simulate() looks msc.solve up per call
    try:
        out = {}
        r6 = sim.simulate(model, preset("setback", 6.0), engine=engine)
        out["chin_6"] = r6.stats["chin"]["mean"]
        out["lips_6"] = r6.stats["lips"]["mean"]
        out.update(area_means(model, r6.displacement, ("chin", "lips")))
        out.update(surface_means(model, r6.displacement, ("chin", "lips")))
        out.update(landmark_moves(model, r6.displacement, LANDMARKS))
        for reg in ("upper_face", "nose", "forehead", "cheeks"):
            out[f"{reg}_6"] = r6.stats[reg]["mean"] if r6.stats[reg].get("n") else float("nan")
        # the model's cephalometric landmarks: without them named_points falls back to the most
        # anterior point of the mandible's lower part, which on vhf is the lower incisors
        pts = named_points(model.bone, model.bone_piece, model.landmarks, model.cephalometry)
        skin = model.skin.vertices
        reg = np.asarray(model.region_vertices)  # skin vertices of the tissue model
        pog_soft = int(reg[np.argmin(np.linalg.norm(skin[reg] - pts["soft_pogonion"], axis=1))])
        for mm in (3.0, 10.0):
            r = sim.simulate(model, preset("setback", mm), engine=engine)
            move = (r.setup.targets - model.nodes[r.setup.driven]).mean(axis=0)
            unit = move / np.linalg.norm(move)
            out[f"chin_ratio_{mm:g}"] = r.stats["chin"]["mean"] / mm
            out[f"pog_ratio_{mm:g}"] = float(r.displacement[pog_soft] @ unit) / np.linalg.norm(move)
        for deg in (15, 20):
            ro = sim.simulate(model, preset("mouth_opening", float(deg)), force=True, engine=engine)
            p, sp = ro.stats["prisms"], ro.stats["springs"]
            out[f"open{deg}_inverted_outside_cut"] = p["inverted_outside_osteotomy"]
            out[f"open{deg}_inverted_straddling"] = p["inverted_straddling"]
            out[f"open{deg}_inverted_before"] = p["inverted_before"]
            out[f"open{deg}_outside_limits"] = sp["outside_limits"]
            out[f"open{deg}_outside_limits_straddling"] = sp["outside_limits_straddling"]
        out["setback6_outside_limits"] = r6.stats["springs"]["outside_limits"]
        out["setback6_inverted_outside_cut"] = r6.stats["prisms"]["inverted_outside_osteotomy"]
    finally:
        msc.solve = orig
    return out


def area_means(model, displacement: np.ndarray, regions) -> dict:
    """Area-weighted mean displacement (mm) of each region: the surface integral of the
    displacement magnitude over the region's skin divided by its area (each vertex weighted
    by a third of its triangles' area), which, unlike the per-vertex mean of
    ``stats[region]["mean"]``, does not depend on where the decimation puts the vertices
    (a region such as the lips mixes a still upper and a moving lower lip)."""
    from craniosim.tissue import face_regions

    v, f = model.skin.vertices, model.skin.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    w = np.zeros(len(v))
    np.add.at(w, f.ravel(), np.repeat(area / 3.0, 3))
    reg = np.asarray(model.region_vertices)
    mag = np.linalg.norm(displacement[reg], axis=1)
    masks = face_regions(model)
    return {f"{name}_6_area": float(np.average(mag[masks[name]], weights=w[reg][masks[name]])) for name in regions}


def slit_faces(model) -> np.ndarray:
    """The region triangles across the mouth slit (:func:`craniosim.tissue.torn_triangles`
    on the model's mouth; none where the lips were not split), (T,) bool."""
    from craniosim.tissue import Mouth, torn_triangles

    f = np.asarray(model.region_faces, dtype=np.int64)
    if int(model.info.get("lip_split_springs", 0)) == 0:
        return np.zeros(f.shape[0], dtype=bool)
    return torn_triangles(model.nodes[:model.n_region], f, model.landmarks, model.n_region,
                          mouth=Mouth.from_dict(model.info.get("mouth")))


def surface_means(model, displacement: np.ndarray, regions) -> dict:
    """Surface mean displacement (mm) of each region (:func:`craniosim.landmarks.region_means`
    over the region's skin triangles at rest, the mouth slit's triangles torn)."""
    from craniosim.landmarks import region_means

    v = model.n_region
    u = np.asarray(displacement)[np.asarray(model.region_vertices)]
    means = region_means(model.nodes[:v], model.region_faces, u, model.landmarks, torn=slit_faces(model))
    return {f"{name}_6_surf": means[name] for name in regions}


def landmark_moves(model, displacement: np.ndarray, names) -> dict:
    """Displacement magnitude (mm) of the tissue region's skin vertex nearest each
    cephalometric soft-tissue landmark."""
    pos = model.cephalometry.positions()
    skin = model.skin.vertices
    reg = np.asarray(model.region_vertices)
    out = {}
    for name in names:
        i = int(reg[np.argmin(np.linalg.norm(skin[reg] - pos[name], axis=1))])
        out[f"{name}_6"] = float(np.linalg.norm(displacement[i]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vhf", default=str(Path(__file__).resolve().parents[1] / ".." / "shared"
                                         / "data" / "vhf_head_ct.nrrd"))
    ap.add_argument("--json", default=None)
    ap.add_argument("--quick", action="store_true", help="default configuration only")
    ap.add_argument("--laws", default=None,
                    help="comma-separated MSC laws, and 'elastic' for the linear-elastic engine (default: every MSC law)")
    ap.add_argument("--no-anchor", action="store_true", help="solve with anchor=False")
    ap.add_argument("--phantom-only", action="store_true")
    args = ap.parse_args(argv)
    from craniosim import msc
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model
    from craniosim.volume import load_ct

    laws = args.laws.split(",") if args.laws else list(msc.LAWS)
    vols = [("phantom", lambda: make_phantom().volume)]
    if Path(args.vhf).exists() and not args.phantom_only:
        vols.append(("vhf", lambda: load_ct(args.vhf)))
    configs = CONFIGS[:1] if args.quick else CONFIGS
    rows = []
    from craniosim.bench.machine import machine

    print(f"machine: {machine()}; load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    for vname, load in vols:
        vol = load()
        for layers, faces in configs:
            t0 = time.perf_counter()
            model = build_model(vol, layers=layers, skin_faces=faces)
            tb = time.perf_counter() - t0
            for law in laws:
                m = measure(model, law, anchor=not args.no_anchor)
                row = {"volume": vname, "layers": layers, "skin_faces": faces, "law": law,
                       "nodes": int(model.nodes.shape[0]), "springs": int(model.springs.shape[0]),
                       "build_s": tb, **m}
                rows.append(row)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v)
                                  for k, v in row.items()}), flush=True)
    print()
    print(table(rows))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


def spread_of(rows: list[dict], key: str) -> float:
    """max - min of ``key`` over ``rows`` (NaN for fewer than two)."""
    vals = [r[key] for r in rows]
    return max(vals) - min(vals) if len(vals) > 1 else float("nan")


def table(rows: list[dict]) -> str:
    head = (f"{'volume':<8} {'law':<10} {'layers':>6} {'faces':>6} {'chin6':>6} {'lips6':>6} "
            f"{'nose6':>6} {'fore6':>6} {'chinR3':>6} {'chinR10':>7} {'pogR3':>6} {'pogR10':>6} "
            f"{'inv15':>9} {'lim15':>9} {'inv20':>9} {'lim20':>9} {'inv6':>4} {'lim6':>4}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['volume']:<8} {r['law']:<10} {r['layers']:>6} {r['skin_faces']:>6} "
            f"{r['chin_6']:>6.2f} {r['lips_6']:>6.2f} {r['nose_6']:>6.2f} {r['forehead_6']:>6.2f} "
            f"{r['chin_ratio_3']:>6.2f} {r['chin_ratio_10']:>7.2f} {r['pog_ratio_3']:>6.2f} "
            f"{r['pog_ratio_10']:>6.2f} "
            + " ".join(f"{str(r[f'open{d}_inverted_outside_cut']) + '+' + str(r[f'open{d}_inverted_straddling']):>9} "
                       f"{str(r[f'open{d}_outside_limits'] - r[f'open{d}_outside_limits_straddling']) + '+' + str(r[f'open{d}_outside_limits_straddling']):>9}"
                       for d in (15, 20))
            + f" {r['setback6_inverted_outside_cut']:>4} {r['setback6_outside_limits']:>4}")
    lines.append("(inv15/20: prisms inverted outside+inside the osteotomy in a 15/20 degree mouth opening; "
                 "lim15/20: springs beyond their limits outside+straddling; inv6/lim6: the same for a 6 mm setback, "
                 "outside the osteotomy / all)")
    lines.append("")
    for v in sorted({r["volume"] for r in rows}):
        for law in sorted({r["law"] for r in rows}):
            sel = [r for r in rows if r["volume"] == v and r["law"] == law]
            if len(sel) < 2:
                continue
            spread = {k: max(r[k] for r in sel) - min(r[k] for r in sel) for k in ("chin_6", "lips_6")}
            dr = [abs(r["chin_ratio_10"] - r["chin_ratio_3"]) for r in sel]
            dp = [abs(r["pog_ratio_10"] - r["pog_ratio_3"]) for r in sel]
            lines.append(f"{v} {law}: spread over refinements chin {spread['chin_6']:.2f} mm, lips "
                         f"{spread['lips_6']:.2f} mm; |ratio(10) - ratio(3)| chin <= {max(dr):.2f}, "
                         f"pogonion <= {max(dp):.2f}")
            keys = [k for k in sel[0] if k.endswith(("_6_area", "_6_surf")) or k in LANDMARK_KEYS]
            lines.append(f"{v} {law}: spread over refinements, area-weighted means and landmarks (mm): "
                         + ", ".join(f"{k} {max(r[k] for r in sel) - min(r[k] for r in sel):.2f}"
                                     f" ({min(r[k] for r in sel):.2f}-{max(r[k] for r in sel):.2f})" for k in keys))
            by_layers = [r for r in sel if r["skin_faces"] == CONFIGS[0][1]]
            by_faces = [r for r in sel if r["layers"] == CONFIGS[0][0]]
            lines.append(f"{v} {law}: spread over layers / over triangles (mm): "
                         + ", ".join(f"{k} {spread_of(by_layers, k):.2f} / {spread_of(by_faces, k):.2f}"
                                     for k in keys + ["chin_6", "lips_6"]))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
