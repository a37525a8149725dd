"""Why the maxillary validation rows sit above their ranges (issue 11): columns, motion, sliding.

For the Le Fort I rows (labrale superius / upper incisor, subnasale / A point after a 6 mm
advancement, stomion superius / upper incisor after a 3 mm impaction) it prints, per model:

1. the six skin columns nearest each soft landmark: column depth, the height of its bone
   node against the landmarks, its segment and boundary condition (driven / constrained /
   free), and how far the skin and the bone node move forward (MSC and elastic);
2. the elastic engine's motion down the midline of the upper lip (anterior and vertical);
3. the elastic ratios under candidate boundary conditions, by sliding contact
   (:meth:`craniosim.elastic.ElasticEngine.solve_sliding`: normal move prescribed, tangential
   free): B the upper lip's columns below the vestibular fornix (A point height, at most
   20 mm above the incisal edge), C1 every bone node of the Le Fort I segment (its facial
   surface degloved), C2 C1 plus the skull's bone nodes within 5 or 10 mm of that segment
   (degloved above the cut toward the piriform rim, bone that stays: normal move 0),
   E the lip's columns below the fornix with their bone node free.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/midface_diagnosis.py [VHF_MODEL_DIR]``.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from craniosim.elastic import ElasticEngine
from craniosim.engine import model_lattice, msc_solve, solve_setup
from craniosim.geometry import apply_transform, face_normals
from craniosim.pipeline import phantom_model
from craniosim.plan import preset
from craniosim.simulate import skin_after
from craniosim.surgery import surgery_setup
from craniosim.tissue import load_model
from craniosim.validate import landmark_probe

NAMES = ["labrale_superius", "upper_incisor", "subnasale", "a_point", "stomion_superius", "pronasale"]


def bone_normals(m, cols):
    v, nl = m.n_region, m.n_node_layers
    sk, bn = m.nodes[cols], m.nodes[(nl - 1) * v + cols]
    f = np.asarray(m.bone_face)[cols]
    n = face_normals(m.bone)[np.maximum(f, 0)]
    ray = (sk - bn) / np.linalg.norm(sk - bn, axis=1, keepdims=True)
    n = np.where((f >= 0)[:, None], n, ray)
    n = np.where((np.einsum("ij,ij->i", n, ray) < 0)[:, None], -n, n)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def ratios(m, setup, pos, vertical):
    mv = landmark_probe(m, setup, NAMES).movements(skin_after(m, pos).vertices - m.skin.vertices)
    if vertical:
        return {"Sts/UI": mv["stomion_superius"]["vertical_mm"] / mv["upper_incisor"]["vertical_mm"]}
    return {k: mv[a]["sagittal_mm"] / mv[b]["sagittal_mm"]
            for k, a, b in (("Ls/UI", "labrale_superius", "upper_incisor"), ("Sn/A", "subnasale", "a_point"),
                            ("Prn/A", "pronasale", "a_point"))}


def main(name, m):
    ceph, v, nl = m.cephalometry, m.n_region, m.n_node_layers
    fr = ceph.frame
    sk, bn = m.nodes[:v], m.nodes[(nl - 1) * v:]
    pos = ceph.positions()
    up = lambda p: fr.to_frame(np.atleast_2d(p))[:, 2]  # noqa: E731
    ant = lambda p: fr.to_frame(np.atleast_2d(p))[:, 1]  # noqa: E731
    print(f"## {name}: landmark heights (superior, mm): " + ", ".join(
        f"{k} {up(pos[k])[0]:.1f}" for k in ("upper_incisor", "a_point", "ans", "subnasale", "labrale_superius",
                                             "stomion_superius") if k in pos))
    el = ElasticEngine(m)
    mouth = m.info["mouth"]
    mx, mz = np.asarray(mouth["x"]), np.asarray(mouth["z"])
    o = np.argsort(mx)
    mx, mz = mx[o], mz[o]
    fornix = min(up(pos["a_point"])[0], up(pos["upper_incisor"])[0] + 20.0)
    lip = (sk[:, 0] >= mx[0]) & (sk[:, 0] <= mx[-1]) & (sk[:, 2] > np.interp(sk[:, 0], mx, mz)) & \
        (up(sk) < up(pos["subnasale"])[0])
    for plan, vertical in ((preset("lefort1_advancement", 6), False), (preset("lefort1_impaction", 3), True)):
        s = surgery_setup(m, plan)
        ax = fr.superior if vertical else fr.anterior
        drv = np.isin((nl - 1) * v + np.arange(v), s.driven)
        con = np.isin((nl - 1) * v + np.arange(v), s.constrained)
        u = {e: solve_setup(m, s, e).positions - m.nodes for e in ("msc", "elastic")}
        print(f"### {plan.name}")
        for lm in (("stomion_superius",) if vertical else ("labrale_superius", "subnasale")):
            print(f"{lm}: column | dist mm | depth mm | bone up mm | segment | BC | skin / bone move, MSC | elastic")
            d = np.linalg.norm(sk - pos[lm], axis=1)
            for r in np.argsort(d)[:6]:
                b = (nl - 1) * v + r
                seg = s.segment_names[s.node_segment[r]] if s.node_segment[r] >= 0 else "-"
                bc = "driven" if drv[r] else "constrained" if con[r] else "free"
                print(f"  {r:6d} | {d[r]:4.1f} | {np.linalg.norm(sk[r] - bn[r]):5.1f} | {up(bn[r])[0]:6.1f} | {seg} | {bc} | "
                      f"{u['msc'][r] @ ax:5.2f} / {u['msc'][b] @ ax:5.2f} | {u['elastic'][r] @ ax:5.2f} / {u['elastic'][b] @ ax:5.2f}")
        if not vertical:
            w = fr.to_frame(sk)
            mid = np.flatnonzero((np.abs(w[:, 0]) < 3) & (w[:, 2] > up(pos["stomion_superius"])[0] - 3)
                                 & (w[:, 2] < up(pos["subnasale"])[0] + 12))
            print("midline of the upper lip, elastic: skin up | u anterior | u superior | bone up | BC")
            for r in mid[np.argsort(w[mid, 2])]:
                bc = "driven" if drv[r] else "constrained" if con[r] else "free"
                print(f"  {w[r, 2]:6.1f} | {u['elastic'][r] @ fr.anterior:5.2f} | {u['elastic'][r] @ fr.superior:5.2f} | "
                      f"{up(bn[r])[0]:6.1f} | {bc}")
        t = s.transforms["maxilla"]
        onmax = s.node_segment == s.segment_names.index("maxilla")
        onskull = s.node_segment == s.segment_names.index("skull")
        near = cKDTree(bn[onmax]).query(bn)[0]
        out = {"main": ratios(m, s, el.solve(s.driven, s.targets, s.constrained).positions, vertical)}
        lat = model_lattice(m)
        msc_out = {"main": ratios(m, s, solve_setup(m, s, "msc").positions, vertical)}
        variants = {"B vestibule below the fornix": np.flatnonzero(lip & onmax & (up(bn) < fornix)),
                    "C1 Le Fort I segment": np.flatnonzero(onmax),
                    "C2 C1 + skull within 5 mm": np.flatnonzero(onmax | (onskull & (near <= 5.0))),
                    "C2 C1 + skull within 10 mm": np.flatnonzero(onmax | (onskull & (near <= 10.0)))}
        spacing = float(np.median(cKDTree(bn[onmax]).query(bn[onmax], k=2)[0][:, 1]))
        line = onmax & (np.abs(up(bn) - fornix) <= spacing / 2)
        for base in ("C1 Le Fort I segment", "C2 C1 + skull within 5 mm"):
            cols = variants[base]
            variants[f"D {base[:2]} less the fornix line ({int(line.sum())})"] = cols[~line[cols]]
        for label, cols in variants.items():
            nodes = (nl - 1) * v + cols
            nrm = bone_normals(m, cols)
            g = np.einsum("ij,ij->i", np.where(onmax[cols][:, None], apply_transform(t, bn[cols]) - bn[cols], 0.0), nrm)
            keep = ~np.isin(s.driven, nodes)
            res = el.solve_sliding(s.driven[keep], s.targets[keep], np.setdiff1d(s.constrained, nodes), nodes, nrm, g)
            out[f"{label} ({cols.size} nodes)"] = ratios(m, s, res.positions, vertical)
            # MSC by a projection rule: a first solve with the sliding nodes free, then driven to
            # that solve's tangential move plus the bone's normal move
            dk, tk = s.driven[keep], s.targets[keep]
            ck = np.setdiff1d(s.constrained, nodes)
            body = s.bodies.copy()
            body[nodes] = -1
            first = msc_solve(lat, dk, tk, ck, rotations=s.rotations(dk), bodies=body).positions
            du = first[nodes] - m.nodes[nodes]
            at = m.nodes[nodes] + du - np.einsum("ij,ij->i", du, nrm)[:, None] * nrm + g[:, None] * nrm
            d2 = np.concatenate([dk, nodes])
            o2 = np.argsort(d2)
            second = msc_solve(lat, d2[o2], np.concatenate([tk, at])[o2], ck,
                               rotations=np.concatenate([s.rotations(dk), np.zeros((nodes.size, 3))])[o2],
                               bodies=s.bodies).positions
            msc_out[f"{label} ({cols.size} nodes)"] = ratios(m, s, second, vertical)
        cols = variants["B vestibule below the fornix"]
        nodes = (nl - 1) * v + cols
        keep = ~np.isin(s.driven, nodes)
        out["E vestibule's bone nodes free"] = ratios(m, s, el.solve(s.driven[keep], s.targets[keep], s.constrained).positions,
                                                      vertical)
        print("ratios under candidate boundary conditions: elastic | MSC (projection rule)")
        for k, r in out.items():
            r2 = msc_out.get(k, {})
            print(f"  {k:44s} " + "  ".join(f"{a} {b:.2f}" for a, b in r.items()) + "  |  "
                  + "  ".join(f"{a} {b:.2f}" for a, b in r2.items()))


if __name__ == "__main__":
    main("phantom", phantom_model())
    if len(sys.argv) > 1:
        main("vhf", load_model(sys.argv[1]))
