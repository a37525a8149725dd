"""Time :func:`craniosim.msc.solve` against a one-pass wavefront baseline on the same springs.

Usage::

    python benchmarks/bench_kernel.py [--repeats N] [--old PATH/TO/old_msc.py] [--phantom] [NAME ...]

The *baseline* is the least any MSC wavefront solve must do: reset the node states, place
the driven nodes, then per step discover the next wavefront and give each semi-active
node the mean of one proposal per active spring (the same proposal arithmetic, CSR
arrays, node numbering and material table as the real kernel) -- no correction sweeps,
no constrained-node anchoring, no map-back to the user's numbering, no input checks.
``solve`` does all of that as well; its time over the baseline's is the price of the
correction sweeps and the bookkeeping.

``--old`` loads a second copy of the msc module from a file (e.g. ``git show
0fb1573:src/craniosim/msc.py > /tmp/msc_old.py``) and times its ``solve`` in the same
run, interleaved with the others, so old and new compare on the same machine state.
Threads are pinned to one (BLAS and numba); medians of ``--repeats`` repeats.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True, error_model="numpy")  # compiled as the kernel is
def one_pass(rest, indptr, nbr, hrest, hmat, mtab, driven, targets, constrained,
             level, disp, queue):
    """The baseline: discovery + one proposal per active spring + the mean."""
    n = rest.shape[0]
    for i in range(n):
        level[i] = -1
        disp[i, 0] = 0.0
        disp[i, 1] = 0.0
        disp[i, 2] = 0.0
    for i in range(constrained.shape[0]):
        level[constrained[i]] = -2
    qn = 0
    for i in range(driven.shape[0]):
        d = driven[i]
        level[d] = 0
        for c in range(3):
            disp[d, c] = targets[i, c] - rest[d, c]
        queue[qn] = d
        qn += 1
    end = 0
    k = -1
    while qn > end:
        nxt = qn
        for qi in range(end, nxt):
            s = queue[qi]
            ax = 0.0
            ay = 0.0
            az = 0.0
            cnt = 0
            for h in range(indptr[s], indptr[s + 1]):
                t = nbr[h]
                lt = level[t]
                if lt == -1:
                    level[t] = k + 2
                    queue[qn] = t
                    qn += 1
                if lt != k or k < 0:
                    continue
                mid = hmat[h]
                r = hrest[h]
                ux = rest[s, 0] - rest[t, 0]
                uy = rest[s, 1] - rest[t, 1]
                uz = rest[s, 2] - rest[t, 2]
                oma = mtab[mid, 0]
                wx = ux - oma * disp[t, 0]
                wy = uy - oma * disp[t, 1]
                wz = uz - oma * disp[t, 2]
                wl = np.sqrt(wx * wx + wy * wy + wz * wz)
                dr = wl - r
                de = (mtab[mid, 2] * r) * (-np.expm1(-(mtab[mid, 1] / r) * abs(dr)))
                ln = r + de if dr > 0.0 else (r - de if dr < 0.0 else r)
                ln = min(max(ln, r * mtab[mid, 3]), r * mtab[mid, 4])
                sc = ln / wl
                ax += disp[t, 0] + (wx * sc - ux)
                ay += disp[t, 1] + (wy * sc - uy)
                az += disp[t, 2] + (wz * sc - uz)
                cnt += 1
            if cnt > 0:
                disp[s, 0] = ax / cnt
                disp[s, 1] = ay / cnt
                disp[s, 2] = az / cnt
        end = nxt
        k += 1
    return k




def load_module(path: str, name: str = "craniosim._bench_old_msc"):
    """A second copy of an msc module from ``path``, as a submodule of craniosim."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cases(names, phantom: bool):
    from craniosim.bench import lattices

    for name in names:
        ex = lattices.example(name)
        yield name, (ex.lattice.positions, ex.lattice.springs, ex.lattice.rest,
                     {k: getattr(ex.lattice, k) for k in ("alpha", "beta", "d_max", "s_max", "c_max")}), \
            ex.driven, ex.targets, ex.constrained
    if phantom:
        from craniosim.pipeline import phantom_model
        from craniosim.plan import preset
        from craniosim.surgery import surgery_setup

        model = phantom_model()
        bc = surgery_setup(model, preset("setback", 6.0))
        yield "phantom", (model.nodes, model.springs, model.spring_rest,
                          model.spring_material_arrays()), bc.driven, bc.targets, bc.constrained


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--old", default=None, help="path of an older msc.py to time as well")
    ap.add_argument("--phantom", action="store_true", help="also the phantom model's 6 mm setback")
    args = ap.parse_args(argv)
    from craniosim import msc
    from craniosim.bench import lattices

    mods = {"new": msc}
    if args.old:
        mods = {"old": load_module(args.old), "new": msc}
    names = args.names or [n for n in lattices.BENCHMARKS if not n.endswith("100")]
    print(f"CPU: {cpu_model()}  cores: {os.cpu_count()}  load average: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}  python {platform.python_version()}")
    print(f"threads pinned to 1; median of {args.repeats} repeats (interleaved); times in ms")
    keys = [f"{k} solve" for k in mods if not (k == "new" and hasattr(msc, "LAWS"))]
    keys += [f"new {law}" for law in getattr(msc, "LAWS", ())]
    cols = ["baseline"] + keys + [f"{k}/base" for k in keys]
    if "old" in mods:
        cols += [f"{k}/old" for k in keys if k.startswith("new")]
    head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:13]:>13}" for c in cols)
    print(head)
    print("-" * len(head))
    for name, (pos, springs, rest, mats), d, t, c in cases(names, args.phantom):
        lats = {k: m.make_lattice(pos, springs, rest=rest, **mats) for k, m in mods.items()}
        lat = lats["new"]
        n = lat.n_nodes
        # the baseline on the new lattice's own arrays (same numbering and material table)
        di = lat._node_rank[np.asarray(d, dtype=np.int64)]
        order = np.argsort(di, kind="stable")
        di = np.ascontiguousarray(di[order])
        ti = np.ascontiguousarray(np.asarray(t, dtype=np.float64)[order])
        ci = np.ascontiguousarray(lat._node_rank[np.asarray(c, dtype=np.int64)])
        ws = (np.empty(n, dtype=np.int32), np.empty((n, 3)), np.empty(n, dtype=lat.nbr.dtype))
        base = lambda: one_pass(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,  # noqa: E731
                                di, ti, ci, *ws)
        runs = {"baseline": base}
        for k, m in mods.items():
            if k == "new" and hasattr(m, "LAWS"):
                for law in m.LAWS:
                    runs[f"{k} {law}"] = (lambda m=m, L=lats[k], law=law: m.solve(L, d, t, c, law=law))
            else:
                runs[f"{k} solve"] = (lambda m=m, L=lats[k]: m.solve(L, d, t, c))
        for f in runs.values():  # warm: compile / load caches, allocate workspaces
            f()
        times = {k: [] for k in runs}
        for _ in range(args.repeats):
            for k, f in runs.items():
                t0 = time.perf_counter()
                f()
                times[k].append(time.perf_counter() - t0)
        med = {k: float(np.median(v)) for k, v in times.items()}
        vals = [med["baseline"] * 1e3] + [med[k] * 1e3 for k in keys]
        vals += [med[k] / med["baseline"] for k in keys]
        if "old" in mods:
            vals += [med[k] / med["old solve"] for k in keys if k.startswith("new")]
        print(f"{name:<9} {n:>7} {lat.n_springs:>8} " + " ".join(f"{v:>13.3f}" for v in vals),
              flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
