"""The validation table with the Le Fort I's degloved tissue in contact with its bone (issue 11).

Every standard plan is solved with the setup's boundary conditions, except that the
bone nodes of a Le Fort I segment (:func:`craniosim.surgery.degloved_contact`) are not
driven but in contact with their bone (and the segment's nodes without bone are free):

* ``elastic-slide``: bilateral sliding (:meth:`craniosim.elastic.ElasticEngine.solve_sliding`);
* ``elastic-contact``: frictionless unilateral contact (:meth:`~craniosim.elastic.ElasticEngine.solve_contact`);
* ``msc-contact``: MSC by a projection rule: one solve with the contact nodes free, then
  each node the bone would pass into is driven to that solve's tangential move plus the
  bone's normal move, the others are left free, and MSC solves again.

Plans without a Le Fort I have no contact node and are solved exactly as ``validate``
solves them (checked: the positions equal the engine's, bit for bit).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/midface_validate.py [VHF_MODEL_DIR]``.
"""

from __future__ import annotations

import sys

import numpy as np

from craniosim.engine import model_elastic, model_lattice, msc_solve, solve_setup
from craniosim.pipeline import phantom_model
from craniosim.surgery import degloved_contact
from craniosim.tissue import load_model
from craniosim.validate import validate

CHECKED: list[str] = []


def _split(setup):
    nodes, nrm, g, loose = degloved_contact(setup)
    keep = ~np.isin(setup.driven, np.union1d(nodes, loose))
    return nodes, nrm, g, keep


def _same(model, setup, engine, pos):
    ref = solve_setup(model, setup, engine).positions
    if not np.array_equal(ref, pos):
        raise AssertionError(f"{setup.plan.name}: no contact node, yet the positions differ from {engine}")
    CHECKED.append(setup.plan.name)
    return pos


def elastic_slide(model, setup):
    nodes, nrm, g, keep = _split(setup)
    el = model_elastic(model)
    pos = el.solve_sliding(setup.driven[keep], setup.targets[keep], setup.constrained, nodes, nrm, g).positions
    return pos if nodes.size else _same(model, setup, "elastic", pos)


def elastic_contact(model, setup):
    nodes, nrm, g, keep = _split(setup)
    el = model_elastic(model)
    pos = el.solve_contact(setup.driven[keep], setup.targets[keep], setup.constrained, nodes, nrm, g)[0].positions
    return pos if nodes.size else _same(model, setup, "elastic", pos)


def msc_contact(model, setup):
    nodes, nrm, g, keep = _split(setup)
    lat = model_lattice(model)
    if nodes.size == 0:
        return _same(model, setup, "msc", msc_solve(lat, setup.driven, setup.targets, setup.constrained,
                                                   rotations=setup.rotations(setup.driven), bodies=setup.bodies).positions)
    dk, tk = setup.driven[keep], setup.targets[keep]
    body = setup.bodies.copy()
    body[nodes] = -1
    body[setup.driven[~keep]] = -1
    first = msc_solve(lat, dk, tk, setup.constrained, rotations=setup.rotations(dk), bodies=body).positions
    du = first[nodes] - model.nodes[nodes]
    un = np.einsum("ij,ij->i", du, nrm)
    push = un < g
    at = model.nodes[nodes] + du + (g - un)[:, None] * nrm
    d2 = np.concatenate([dk, nodes[push]])
    o = np.argsort(d2)
    body2 = body.copy()
    body2[nodes[push]] = setup.bodies[nodes[push]]
    rot = np.concatenate([setup.rotations(dk), setup.rotations(nodes[push])])
    return msc_solve(lat, d2[o], np.concatenate([tk, at[push]])[o], setup.constrained, rotations=rot[o],
                     bodies=body2).positions


def main(models):
    engines = {"msc": "msc", "elastic": "elastic", "msc-contact": msc_contact, "elastic-slide": elastic_slide,
               "elastic-contact": elastic_contact}
    cols, rows = [], {}
    for name, m in models:
        for label, e in engines.items():
            res = validate(m, engine=e)
            cols.append(f"{name} {label}")
            for r in res.rows:
                key = (r.plan, f"{r.soft} / {r.hard}", f"{r.low:.2f}–{r.high:.2f}")
                mark = "" if r.inside else (" (scan edge)" if not r.measurable else " ✗")
                rows.setdefault(key, {})[cols[-1]] = f"{r.ratio:.2f}{mark}"
            n_in = sum(r.inside for r in res.rows)
            rows.setdefault(("**inside**", "", ""), {})[cols[-1]] = f"{n_in} / {len(res.rows)}"
    print("| plan | soft / hard | published | " + " | ".join(cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for (plan, sh, pub), vals in rows.items():
        print(f"| {plan} | {sh} | {pub} | " + " | ".join(vals.get(c, "") for c in cols) + " |")
    print(f"\nplans without a Le Fort I solved bit-identically to the engine: {len(CHECKED)} solves")


if __name__ == "__main__":
    ms = [("phantom", phantom_model())]
    if len(sys.argv) > 1:
        ms.append(("vhf", load_model(sys.argv[1])))
    main(ms)
