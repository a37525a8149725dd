"""Where the lips and chin move with the mesh: a 6 mm setback's skin, cell by cell, on 3/5/9
node layers and 10k/20k/40k skin triangles, MSC beside the elastic engine.

Usage::

    python benchmarks/lips_refinement.py [--vhf PATH] [--phantom-only] [--models DIR]

For each model (the law study's five, :data:`msc_law_study.CONFIGS`) it prints

* the lips and chin means three ways: per vertex (``simulate(...).stats``), weighted by
  the vertices' areas, and as surface means (:func:`craniosim.landmarks.region_means`,
  the mouth slit's triangles torn at the lip level), with the spreads over layers and
  over triangles;
* the lips region cut into cells (height above the lip level: 3 bands each side; distance
  from the midline: 0-10, 10-19 mm, the slit, and 19-25 mm, about the commissures), each
  cell's surface mean MSC / elastic and its skin area (mm²), so that a mesh that moves a
  cell, or puts a different area in it, shows which;
* the chin region by height below / above menton (5 mm bands), the same way.

``--models DIR`` keeps the built models there (``save_model``) and reuses them.
Threads are pinned to one; it prints the machine and the load average.

Findings (main 484ab40, Dec 17; MSC consistent law, default materials)
-----------------------------------------------------------------------
* **The measure.** The lips region is a still upper and a moving lower lip (a step at the
  lip level). A per-vertex mean, or one weighted by the vertices' areas, counts the skin
  within half a triangle of the lip level on the side of the nearest vertex, so it
  measures a different split of lip on every mesh (phantom, vertex areas below / above
  the lip level: 476 / 534 mm² at 10k, 513 / 573 at 20k, 474 / 600 at 40k). The surface
  mean (:func:`craniosim.landmarks.region_means`) integrates the same skin on every mesh:
  the elastic engine's lips spread falls from 0.28 / 0.31 mm (phantom / vhf, per vertex)
  to 0.09 / 0.19, MSC's from 0.72 / 0.58 to 0.51 / 0.11.
* **MSC's layers (phantom).** What is left on the phantom is the layers: 2.94 / 3.00 /
  3.26 mm at 3 / 5 / 9 layers (elastic 3.10 / 3.05 / 3.01); solving without correction
  sweeps, without anchors or without bodies (rules 5 and 6) changes the 9-layer figure by
  < 0.03 mm. The cause was rule 2's hold distance: its wave kept the least length among
  the paths of fewest hops, and a column of 8 thin layers takes 8 hops to its bone, so
  the top two node layers of the 9-layer model were "held" from 37-54 mm away along the
  skin where their columns are 15-18 mm (lower lip 12 mm from the midline: skin hold
  38.6 mm at 9 layers, 15.3 at 3), hence held less and moved more (that column's skin
  1.32 mm against 0.65). With shortest-path holds (this branch): 2.93 / 2.99 / 2.98 mm,
  the columns match (0.64 / 0.65 mm), layers spread 0.06 mm. Rule 3's ``1 / rest``
  weights add a smaller part: their ratio ray spring : layer edge is ``h / dz`` where a
  lattice spring's stiffness ``E A / r`` gives ``h^2 / dz^2``; ``1 / rest^2`` (branch
  b11lips-r2) takes the lips spread from 0.51 to 0.27 mm alone and, with the holds, to
  0.15, but moves MSC 0.003-0.029 mm away from the elastic engine on the BSSO plans.
* **The chin (phantom, triangles).** MSC's chin surface mean drops 0.28 mm at 40k (the
  elastic engine 0.17): in the band 5-10 mm below menton, the submental skin 36-42 mm
  behind the chin's front moves 2-3.4 mm at 40k instead of 5.2-5.7 mm at 10k, next to
  boneless columns that the boundary rule holds at rest (4 constrained nodes within 12 mm
  at 40k, none within 30 mm at 10k): the tissue region's extent, not MSC's law.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from msc_law_study import CONFIGS, area_means, slit_faces, surface_means  # noqa: E402

LIP_Z = (-10.0, -6.0, -3.0, 0.0, 3.0, 6.0, 10.0)  # mm from the lip level
LIP_X = (0.0, 10.0, 19.0, 25.0)  # mm from the midline
CHIN_Z = tuple(range(-10, 35, 5))  # mm from menton


def samples(model, displacement, torn):
    """Sub-triangle centroids, their areas, the field's length there
    (:func:`craniosim.landmarks.surface_samples`) and the region masks of the centroids."""
    from craniosim.landmarks import region_masks, surface_samples

    v = model.n_region
    u = np.asarray(displacement)[np.asarray(model.region_vertices)]
    pos, w, val = surface_samples(model.nodes[:v], model.region_faces, u, model.landmarks.lip_z, torn=torn)
    return pos, w, val, region_masks(pos, model.landmarks)


def cells(model, fields, torn):
    """Lines of the lips cell table and the chin band table for ``fields`` {engine: displacement}."""
    lm = model.landmarks
    s = {e: samples(model, d, torn) for e, d in fields.items()}
    pos, w, _, masks = next(iter(s.values()))
    z, ax = pos[:, 2] - lm.lip_z, np.abs(pos[:, 0] - lm.midline_x)
    lines = ["  lips cells (mm above the lip level x mm from the midline): msc / elastic (area mm2)"]
    for za, zb in zip(LIP_Z[:-1], LIP_Z[1:]):
        row = []
        for xa, xb in zip(LIP_X[:-1], LIP_X[1:]):
            m = masks["lips"] & (z > za) & (z <= zb) & (ax >= xa) & (ax < xb)
            means = [np.average(s[e][2][m], weights=w[m]) if m.any() else np.nan for e in fields]
            row.append(" / ".join(f"{x:4.2f}" for x in means) + f" ({w[m].sum():4.0f})")
        lines.append(f"    z {za:+5.1f}..{zb:+5.1f}: " + " | ".join(row))
    zc = pos[:, 2] - lm.chin_z
    row = []
    for za, zb in zip(CHIN_Z[:-1], CHIN_Z[1:]):
        m = masks["chin"] & (zc >= za) & (zc < zb)
        if m.any():
            row.append(f"{za:+d}: " + "/".join(f"{np.average(s[e][2][m], weights=w[m]):.2f}" for e in fields)
                       + f" ({w[m].sum():.0f})")
    lines.append("  chin by mm from menton: " + ", ".join(row))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vhf", default=str(Path(__file__).resolve().parents[1] / ".." / "shared"
                                         / "data" / "vhf_head_ct.nrrd"))
    ap.add_argument("--phantom-only", action="store_true")
    ap.add_argument("--models", default=None, help="directory to keep and reuse the built models in")
    args = ap.parse_args(argv)
    from craniosim.bench.machine import machine
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model
    from craniosim.plan import preset
    from craniosim.tissue import face_regions, load_model, save_model
    from craniosim.volume import load_ct

    sim = importlib.import_module("craniosim.simulate")
    vols = [("phantom", lambda: make_phantom().volume)]
    if Path(args.vhf).exists() and not args.phantom_only:
        vols.append(("vhf", lambda: load_ct(args.vhf)))
    print(f"machine: {machine()}; load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    for vname, load in vols:
        vol, table = None, []
        for layers, faces in CONFIGS:
            keep = Path(args.models) / f"{vname}_{layers}_{faces}" if args.models else None
            if keep is not None and keep.exists():
                model = load_model(keep)
            else:
                vol = load() if vol is None else vol
                model = build_model(vol, layers=layers, skin_faces=faces)
                if keep is not None:
                    save_model(model, keep)
            torn = slit_faces(model)
            fields, row = {}, {"layers": layers, "faces": faces}
            for eng in ("msc", "elastic"):
                r = sim.simulate(model, preset("setback", 6.0), engine=eng)
                fields[eng] = r.displacement
                row.update({f"{eng} {k}": r.stats[k]["mean"] for k in ("lips", "chin")})
                row.update({f"{eng} {k}": x for k, x in area_means(model, r.displacement, ("lips", "chin")).items()})
                row.update({f"{eng} {k}": x for k, x in surface_means(model, r.displacement, ("lips", "chin")).items()})
            table.append(row)
            n = int(face_regions(model)["lips"].sum())
            print(f"{vname} {layers} layers, {faces} triangles: {n} lips vertices, {int(torn.sum())} torn triangles, "
                  f"{model.info.get('lip_split_springs')} springs cut", flush=True)
            for line in cells(model, fields, torn):
                print(line, flush=True)
        keys = [k for k in table[0] if k not in ("layers", "faces")]
        print(f"\n{vname}: means (mm) per mesh; spread over layers / over triangles")
        print(f"{'':16}" + "".join(f"{k:>20}" for k in keys))
        for r in table:
            print(f"{r['layers']} x {r['faces']:>6}".ljust(16) + "".join(f"{r[k]:>20.3f}" for k in keys))
        by_l = [r for r in table if r["faces"] == CONFIGS[0][1]]
        by_f = [r for r in table if r["layers"] == CONFIGS[0][0]]
        sp = lambda rows, k: max(r[k] for r in rows) - min(r[k] for r in rows)  # noqa: E731
        print("spread".ljust(16) + "".join(f"{sp(by_l, k):>10.2f} / {sp(by_f, k):<7.2f}" for k in keys))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
