"""What MSC rule 8 (the prisms' volume limit, :func:`craniosim.engine.volume_limit`) costs.

Usage::

    python benchmarks/bench_volume_limit.py [--repeat 31] [--models phantom,vhf]

For each model (the phantom; ``vhf_head_ct.nrrd`` built with the default options) and
each of ``craniosim validate``'s standard plans and the 15 and 20 degree mouth
openings, MSC is solved as the engine solves it (:func:`craniosim.engine.msc_solve`)
with the model's prisms (rule 8) and without them, alternately in one process, BLAS and
numba threads pinned to 1. Prints the CPU model, the load average, and per plan the
median solve time of each (ms), their ratio, the sweeps rule 8 ran and the prisms it
found under their least volume (those with a limit: not on two bodies).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from craniosim.bench.machine import machine  # noqa: E402
from craniosim.engine import (  # noqa: E402
    _fixed_bodies,
    _volume_graph,
    model_lattice,
    msc_boundary,
    msc_solve,
    volume_limit,
)
from craniosim.plan import preset  # noqa: E402
from craniosim.surgery import surgery_setup  # noqa: E402
from craniosim.tissue import HARD_VOLUME, prism_volumes  # noqa: E402
from craniosim.validate import standard_plans  # noqa: E402

VHF = Path(__file__).resolve().parents[2] / "shared" / "data" / "vhf_head_ct.nrrd"


def _model(name: str):
    from craniosim.pipeline import build_model, phantom_model

    if name == "phantom":
        return phantom_model()
    from craniosim.volume import load_ct

    return build_model(load_ct(VHF))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=31)
    ap.add_argument("--models", default="phantom,vhf")
    args = ap.parse_args()
    print(f"{machine()}; load average " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    plans = [(f"{op} {amount:g}", plan) for op, amount, plan in standard_plans()]
    plans += [("mouth opening 15", preset("mouth_opening", 15)), ("mouth opening 20", preset("mouth_opening", 20))]
    print("| model | plan | without rule 8 (ms) | with (ms) | ratio | sweeps | prisms under the limit |")
    print("|---|---|---|---|---|---|---|")
    for name in args.models.split(","):
        model = _model(name)
        lat = model_lattice(model)
        ratios = []
        for label, plan in plans:
            s = surgery_setup(model, plan, force=True)
            rot = s.rotations(s.driven)

            def run(cells):
                return msc_solve(lat, s.driven, s.targets, s.constrained, rotations=rot, bodies=s.bodies, cells=cells)

            raw = run(None)
            run(model.prisms)
            t_off, t_on = [], []
            for _ in range(args.repeat):  # alternate, in one process
                t = time.perf_counter()
                run(None)
                t_off.append(time.perf_counter() - t)
                t = time.perf_counter()
                run(model.prisms)
                t_on.append(time.perf_counter() - t)
            d, _, c, g, _ = msc_boundary(s.driven, s.targets, s.constrained, np.asarray(s.bodies), lat.positions, rot)
            fixed, bodies = _fixed_bodies(d, c, g)
            _, sweeps = volume_limit(lat, raw.positions, model.prisms, fixed, bodies)
            vmin = _volume_graph(lat, model.prisms, HARD_VOLUME, fixed, bodies)[0]
            under = int(np.count_nonzero(prism_volumes(raw.positions, model.prisms) < vmin))
            a, b = np.median(t_off) * 1e3, np.median(t_on) * 1e3
            ratios.append(b / a)
            print(f"| {name} | {label} | {a:.2f} | {b:.2f} | {b / a:.2f} | {sweeps} | {under} |", flush=True)
        print(f"| {name} | all | | | {min(ratios):.2f}-{max(ratios):.2f} | | |")
    print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
