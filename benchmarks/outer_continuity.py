"""Continuity of the prediction in the segments' transforms: the skin change for a move eps.

For each preset (6 mm BSSO setback, 4 mm Le Fort I, bimaxillary) and each segment with bone,
the segment is moved anterior by eps (added to its own move, if any) and the largest skin
vertex change against eps = 0 is printed, for both engines. A continuous prediction changes
the skin by O(eps).

    OMP_NUM_THREADS=1 python benchmarks/outer_continuity.py [MODEL_DIR ...] [--outer still]
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np

from craniosim.engine import solve_setup
from craniosim.pipeline import phantom_model
from craniosim.plan import DIRECTIONS, Move, Plan, preset
from craniosim.simulate import skin_after
from craniosim.surgery import surgery_setup

EPS = (0.0, 1e-3, 0.01, 0.1)
PRESETS = (("setback", 6.0), ("lefort1", 4.0), ("bimaxillary", None))


def with_eps(plan: Plan, segment: str, eps: float) -> tuple[Move, ...]:
    ant = DIRECTIONS["anterior"]
    moves, done = [], False
    for m in plan.moves:
        if m.segment == segment:
            m = Move(m.segment, np.asarray(m.translation, float) + eps * ant, m.rotation_deg, m.axis, m.centre)
            done = True
        moves.append(m)
    if not done and eps != 0:  # eps 0: the plan itself (the segment has no transform)
        moves.append(Move(segment, eps * ant))
    return tuple(moves)


def sweep(model, name, amount, engine, outer):
    plan = preset(name, amount) if amount is not None else preset(name)
    setup = surgery_setup(model, plan, outer=outer)
    rows = []
    for seg in setup.segment_names:
        if setup.segment_nodes[seg].size == 0:
            continue
        skins = []
        for eps in EPS:
            tr = setup.transforms_of(with_eps(plan, seg, eps), force=True)
            res = solve_setup(model, setup, engine, tr)
            skins.append(skin_after(model, res.positions).vertices)
        rows.append((seg, [float(np.linalg.norm(s - skins[0], axis=1).max()) for s in skins[1:]]))
    return plan.name, rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("models", nargs="*")
    ap.add_argument("--outer", default="still")
    ap.add_argument("--engines", default="msc,elastic")
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, load {os.getloadavg()[0]:.1f}; outer={args.outer}")
    models = [("phantom", phantom_model())]
    if args.models:
        from craniosim.tissue import load_model

        models += [(p, load_model(p)) for p in args.models]
    print("model | plan | engine | segment | max skin change (mm) for eps = " + ", ".join(f"{e:g}" for e in EPS[1:]) + " mm")
    for label, model in models:
        for name, amount in PRESETS:
            for engine in args.engines.split(","):
                pname, rows = sweep(model, name, amount, engine, args.outer)
                for seg, ch in rows:
                    print(f"{label} | {pname} | {engine} | {seg} | " + " ".join(f"{c:.4f}" for c in ch)
                          + ("  <-- jump" if any(c > 5 * e + 1e-6 for c, e in zip(ch, EPS[1:])) else ""))


if __name__ == "__main__":
    main()
