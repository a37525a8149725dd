"""Time :func:`craniosim.msc.solve` against a one-pass wavefront baseline on the same springs.

Usage::

    python benchmarks/bench_kernel.py [--repeats N] [--old PATH/TO/old_msc.py] [--phantom] [NAME ...]

The *baseline* is the least any MSC wavefront solve must do for the same output: from the
user's driven nodes, targets and constrained nodes (user numbering) to the positions of
all nodes in the user's numbering, in a new array per call as :func:`solve` returns them.
It resets the node states, places the driven nodes, then per step discovers the next
wavefront and gives each semi-active node the mean of one proposal per active spring
(the paper's rule: the same proposal arithmetic, CSR arrays, internal node numbering and
material table as the real kernel, compiled with the same numba options), and maps the
positions back. It does not check input, anchor to constrained nodes, check limits,
correct (the sweeps), or return levels, strains or a result object. ``solve`` does all of
that as well; its time over the baseline's is the price of the limit checks, the
correction sweeps and the bookkeeping.

Columns: ``new paper`` and ``new consistent`` are repeated solves of the same problem
(as an interactive drag or an animation does: the consistent law then reads the
wavefront's plan kept for the boundary pattern, :func:`craniosim.msc._plan`, where the
baseline discovers its wavefront every call); ``consistent, new set`` solves with the
consistent law's hold distances (and plan) recomputed every time (as for a new
constrained set: a new model or a new plan); with ``--old`` also ``old set``, the same with the old module
(without ``groups``, as its other columns), and ``new set/old``. ``--phases`` adds an estimate of where the time goes (see
:func:`phases`).

``--floor`` adds ``law floor``: :func:`one_pass_consistent`, the baseline with the
consistent law's proposals (one body), and ``floor/base``: the part of ``new
consistent/base`` that is the law's own arithmetic, not checks, sweeps or bookkeeping;
and ``seq floor``, ``seq/base``: :func:`one_pass_visits`, the same with the rigidities
and spring constants read as the kernel reads them (its visiting sequence,
:func:`craniosim.msc._visits`). ``law floor`` reads rule 2's rigidity per half-edge
(:func:`craniosim.msc._rigidity`), a random read per active spring that the kernel does
not make, so it can take longer than the kernel's own placement (module notes of
:mod:`craniosim.msc`); ``seq floor`` is the law's one pass as the kernel computes it.

``--phantom`` adds the phantom model's 6 mm setback as the boundary conditions give it
(``phantom``) and as the engine solves it (``phantom5``: every segment but the skull a
wavefront source and a body, rule 5 of :mod:`craniosim.msc`; an ``--old`` module solves
the same sources without bodies, so ``new consistent/old`` there is the price of rule 5;
with ``--old-groups`` it solves them with its bodies too, so the column compares the two
modules' several-body kernels).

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

from craniosim.msc import _proposal  # noqa: E402


@njit(cache=True, error_model="numpy", inline="always")
def _start_pass(rest, node_rank, driven, targets, constrained, level, disp, queue):
    """Both baselines' start: every node at rest and unreached, the constrained marked,
    the driven placed as wavefront 0; returns the queue's length."""
    n = rest.shape[0]
    for i in range(n):
        level[i] = -1
        disp[i, 0] = 0.0
        disp[i, 1] = 0.0
        disp[i, 2] = 0.0
    for i in range(constrained.shape[0]):
        level[node_rank[constrained[i]]] = -2
    qn = 0
    for i in range(driven.shape[0]):
        d = node_rank[driven[i]]
        level[d] = 0
        for c in range(3):
            disp[d, c] = targets[i, c] - rest[d, c]
        queue[qn] = d
        qn += 1
    return qn


@njit(cache=True, error_model="numpy", inline="always")
def _positions(rest_e, node_rank, disp, pos_e):
    """Both baselines' output: positions in the user's numbering."""
    for i in range(rest_e.shape[0]):
        ii = node_rank[i]
        for c in range(3):
            pos_e[i, c] = rest_e[i, c] + disp[ii, c]


@njit(cache=True, error_model="numpy")  # compiled as the kernel is
def one_pass(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
             constrained, level, disp, queue, pos_e):
    """The baseline: discovery + one proposal per active spring + the mean, from the
    user's boundary condition to the positions in the user's numbering."""
    qn = _start_pass(rest, node_rank, driven, targets, constrained, level, disp, queue)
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
    _positions(rest_e, node_rank, disp, pos_e)
    return k


@njit(cache=True, error_model="numpy", inline="always")
def _law_proposal(rest, disp, s, t, r, oma, dmr, bor, lo, hi):
    """Both floors' proposal for S by the active spring from A = ``t`` under the
    consistent law (one body): the kernel's own :func:`craniosim.msc._proposal` (the
    orientation vector with rigidity ``oma``, the deformation ``dmr (1 - exp(-bor |dr|))``
    capped at ``|dr|``, the length clipped to ``[lo, hi]``), without rotations."""
    return _proposal(rest, disp, rest[s, 0], rest[s, 1], rest[s, 2], t, r, lo, hi, bor, dmr, oma, True, False, disp)


@njit(cache=True, error_model="numpy", inline="always")
def _consistent_pass(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
                     constrained, level, disp, queue, pos_e, rigidity, seq, width):
    """Both floors' pass: :func:`one_pass` with the consistent law's proposals for one body
    (:func:`_law_proposal`, the mean weighted by ``1 / rest`` with the constrained
    neighbours' "stay at rest" proposals); each active spring's rigidity and constants
    computed per half-edge from ``rigidity`` (``width == 0``) or read from the next record
    of the visiting sequence ``seq`` (records of ``width`` values)."""
    qn = _start_pass(rest, node_rank, driven, targets, constrained, level, disp, queue)
    end = 0
    k = -1
    ri = 0
    while qn > end:
        nxt = qn
        for qi in range(end, nxt):
            s = queue[qi]
            ax = 0.0
            ay = 0.0
            az = 0.0
            wsum = 0.0
            for h in range(indptr[s], indptr[s + 1]):
                t = nbr[h]
                lt = level[t]
                if lt == -1:
                    level[t] = k + 2
                    queue[qn] = t
                    qn += 1
                if k < 0:
                    continue
                if lt == -2:  # a constrained neighbour proposes "stay at rest"
                    wsum += 1.0 / hrest[h]
                    continue
                if lt != k:
                    continue
                r = hrest[h]
                if width == 0:
                    mid = hmat[h]
                    px, py, pz = _law_proposal(rest, disp, s, t, r, rigidity[h], mtab[mid, 2] * r,
                                               mtab[mid, 1] / r, r * mtab[mid, 3], r * mtab[mid, 4])
                    wt = 1.0 / r
                else:
                    v = width * ri
                    ri += 1
                    px, py, pz = _law_proposal(rest, disp, s, t, r, seq[v], seq[v + 5], seq[v + 4],
                                               seq[v + 2], seq[v + 3])
                    wt = seq[v + 1]
                ax += wt * px
                ay += wt * py
                az += wt * pz
                wsum += wt
            if wsum > 0.0:
                disp[s, 0] = ax / wsum
                disp[s, 1] = ay / wsum
                disp[s, 2] = az / wsum
        end = nxt
        k += 1
    _positions(rest_e, node_rank, disp, pos_e)
    return k


@njit(cache=True, error_model="numpy")
def one_pass_consistent(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
                        constrained, level, disp, queue, pos_e, rigidity):
    """``--floor``: :func:`one_pass` with the consistent law's proposals for one body (each
    half-edge's ``1 - alpha`` times rule 2's hold share from ``rigidity``, as
    :func:`craniosim.msc._rigidity` makes it once per boundary pattern, the deformation
    capped at ``|dr|``, the mean weighted by ``1 / rest`` with the constrained neighbours'
    "stay at rest" proposals), still without limit checks, corrections or bookkeeping:
    what the law's own arithmetic costs over the paper's. Its positions are the
    kernel's without checks and sweeps, bit for bit (tests/test_bench.py), as
    :func:`one_pass`'s are the paper law's kernel's without checks, sweeps and anchors."""
    return _consistent_pass(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
                            constrained, level, disp, queue, pos_e, rigidity, rigidity, 0)


@njit(cache=True, error_model="numpy")
def one_pass_visits(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
                    constrained, level, disp, queue, pos_e, seq, width):
    """``--floor``'s ``seq floor``: :func:`one_pass_consistent` with each active spring's
    rigidity and constants read from the kernel's visiting sequence ``seq`` (records of
    ``width`` values: rigidity, ``1 / rest``, the limits, ``beta / rest``, ``d_max rest``;
    :func:`craniosim.msc._visits`), the next record per active spring, as the kernel reads
    them; ``driven`` (and ``targets``) in memory order (ascending ``node_rank``), the
    order of the kernel's wavefront 0 and so of the sequence. Its positions are the kernel's without checks and sweeps, bit for bit
    (tests/test_msc_floor.py)."""
    return _consistent_pass(rest, indptr, nbr, hrest, hmat, mtab, node_rank, rest_e, driven, targets,
                            constrained, level, disp, queue, pos_e, seq, seq, width)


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
            ex.driven, ex.targets, ex.constrained, None
    if phantom:
        from craniosim.pipeline import phantom_model
        from craniosim.plan import preset
        from craniosim.surgery import surgery_setup

        from craniosim.engine import msc_boundary

        model = phantom_model()
        bc = surgery_setup(model, preset("setback", 6.0))
        arrays = (model.nodes, model.springs, model.spring_rest, model.spring_material_arrays())
        yield "phantom", arrays, bc.driven, bc.targets, bc.constrained, None
        # the same plan as the engine solves it: every segment but the skull a body (rule 5);
        # an old module solves the same sources without bodies
        d, t, c, g, _ = msc_boundary(bc.driven, bc.targets, bc.constrained, bc.bodies, model.nodes)
        yield "phantom5", arrays, d, t, c, g


def _timed(runs: dict, repeats: int) -> dict:
    """Median seconds of each callable, ``repeats`` rounds, interleaved, after one warm call."""
    for f in runs.values():  # warm: compile / load caches, allocate workspaces
        f()
    times = {k: [] for k in runs}
    for _ in range(repeats):
        for k, f in runs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


@njit(cache=True, error_model="numpy")
def _map_back(rest_e, node_rank, level, disp, pos_e, level_e):
    """The kernel's last loop alone (internal -> user numbering; a node never reached gets
    its zero displacement there)."""
    for i in range(rest_e.shape[0]):
        ii = node_rank[i]
        li = level[ii]
        level_e[i] = li
        if li == -1:
            disp[ii, 0] = 0.0
            disp[ii, 1] = 0.0
            disp[ii, 2] = 0.0
        for c in range(3):
            pos_e[i, c] = rest_e[i, c] + disp[ii, c]


def phases(msc, lat, d, t, c, law: str, repeats: int) -> dict:
    """Where a solve's time goes, in ms (medians, interleaved), estimated by running the
    kernel's parts alone and the kernel with parts switched off:

    ``start`` (:func:`_start`: reset, boundary checks, wavefront 0), ``hold`` (the
    consistent law's hold distances and rule 2's rigidities, or the wavefront's plan
    where the module has one (:func:`craniosim.msc._plan`, the kernel then
    :func:`craniosim.msc._propagate_planned`, as :func:`solve` runs it), kept between
    solves with the same boundary pattern),
    ``place`` (discovery, proposals, means, the skip test: the kernel with every limit
    check skipped and no sweeps, less start and map-back), ``check`` (the first limit
    check: the kernel without sweeps less the one without checks), ``sweeps`` (the
    kernel less the one without sweeps), ``map_back`` and ``wrapper`` (``solve`` less
    the kernel: input checks, result arrays and object). Runs with parts switched off
    give other positions, so ``check`` and ``sweeps`` are estimates (the later steps'
    work differs a little)."""
    n = lat.n_nodes
    code = msc.LAWS.index(law)
    d = np.ascontiguousarray(d, dtype=np.int64)
    c = np.ascontiguousarray(c, dtype=np.int64)
    t = np.ascontiguousarray(t, dtype=np.float64)
    lev_i, queue, corr, chk, moved, stamp, clock, hop = msc._workspace(lat)
    if law == "consistent":
        hold, info = msc._hold_for(lat, d, c, None)
    else:
        hold, info = np.zeros(0), np.zeros(0, dtype=np.int64)
    disp = np.empty((n, 3))
    pos = np.empty((n, 3))
    level = np.empty(n, dtype=np.int32)
    never = np.full(n, np.inf)  # no node may violate: every check skipped

    plan = None
    if law == "consistent":  # one body: rule 2's share per active spring, as solve passes it
        if hasattr(msc, "_propagate_planned"):  # or the wavefront's plan, as solve runs it
            plan = msc._plan(lat, hold, d, c)
        hold = msc._visits(lat, hold, d, c) if hasattr(msc, "_visits") else msc._rigidity(lat, hold)

    cap = getattr(msc, "LAW_SWEEPS", {}).get(law, 100)  # the law's cap, as solve uses it

    def kernel(gap=lat._gap, sweeps=cap):
        if plan is not None:
            return msc._propagate_planned(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat,
                                          lat._mtab, gap, lat._node_rank, lat.positions, d, t, c,
                                          sweeps, lev_i, disp, queue, corr, chk, moved, stamp,
                                          clock, plan[0], plan[1], pos, level)
        return msc._KERNELS[code](lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat,
                                  lat._mtab, gap, lat._node_rank, lat.positions, d, t, c,
                                  sweeps, True, lev_i, disp, queue, corr, chk, moved,
                                  stamp, clock, hold, info, pos, level)

    def new_holds():  # a new pattern's holds (and, consistent, rigidities); then the kept
        keys = ("hold", "rigidity", "visits", "plan")
        kept = tuple(lat._scratch.pop(key, None) for key in keys)
        hold = msc._hold_for(lat, d, c, None)[0]
        if law == "consistent" and plan is not None:
            msc._plan(lat, hold, d, c)
        elif law == "consistent":
            msc._visits(lat, hold, d, c) if hasattr(msc, "_visits") else msc._rigidity(lat, hold)
        for key, v in zip(keys, kept):  # ones back, so that solve keeps its
            if v is not None:  # own (as repeated solves of one pattern do)
                lat._scratch[key] = v
        return hold

    runs = {
        "solve": lambda: msc.solve(lat, d, t, c, law=law),
        "kernel": kernel,
        "no_sweeps": lambda: kernel(sweeps=0),
        "no_checks": lambda: kernel(gap=never, sweeps=0),
        "start": lambda: msc._start(lat._node_rank, d, t, c, lat._pos, lev_i, disp, queue),
        "hold": new_holds,
        "map_back": lambda: _map_back(lat.positions, lat._node_rank, lev_i, disp, pos, level),
    }
    m = {k: v * 1e3 for k, v in _timed(runs, repeats).items()}
    msc._release(lat, (lev_i, queue, corr, chk, moved, stamp, clock, hop))
    return {"solve": m["solve"], "start": m["start"],
            "hold": m["hold"] if law == "consistent" else 0.0,
            "place": m["no_checks"] - m["start"] - m["map_back"],
            "check": m["no_sweeps"] - m["no_checks"], "sweeps": m["kernel"] - m["no_sweeps"],
            "map_back": m["map_back"], "wrapper": m["solve"] - m["kernel"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--old", default=None, help="path of an older msc.py to time as well")
    ap.add_argument("--phantom", action="store_true", help="also the phantom model's 6 mm setback")
    ap.add_argument("--old-groups", action="store_true",
                    help="the --old module solves phantom5 with its bodies too (its solve needs groups=)")
    ap.add_argument("--phases", action="store_true", help="also where the time goes")
    ap.add_argument("--floor", action="store_true",
                    help="also the consistent law's one-pass (its proposals, no checks or sweeps)")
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
    keys = [f"{k} {law}" for k, m in mods.items() for law in m.LAWS]
    if "old" in mods:
        keys.append("old set")
    keys.append("new set")  # the consistent law with its hold distances recomputed
    cols = ["baseline"] + keys + [f"{k}/base" for k in keys]
    if "old" in mods:
        cols += [f"new {law}/old" for law in msc.LAWS] + ["new set/old"]
    if args.floor:
        cols += ["law floor", "floor/base", "seq floor", "seq/base"]
    head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:14]:>14}" for c in cols)
    print(head)
    print("-" * len(head))
    rows = []
    for name, (pos, springs, rest, mats), d, t, c, g in cases(names, args.phantom):
        lats = {k: m.make_lattice(pos, springs, rest=rest, **mats) for k, m in mods.items()}
        lat = lats["new"]
        n = lat.n_nodes
        # the baseline on the new lattice's own arrays (same numbering and material table)
        di = np.ascontiguousarray(d, dtype=np.int64)
        ti = np.ascontiguousarray(t, dtype=np.float64)
        ci = np.ascontiguousarray(c, dtype=np.int64)
        ws = (np.empty(n, dtype=np.int32), np.empty((n, 3)), np.empty(n, dtype=lat.nbr.dtype))
        base = lambda: one_pass(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,  # noqa: E731
                                lat._node_rank, lat.positions, di, ti, ci, *ws, np.empty((n, 3)))
        runs = {"baseline": base}
        if args.floor and g is None:
            rig = msc._rigidity(lat, msc._hold_for(lat, di, ci, None)[0])
            runs["law floor"] = lambda: one_pass_consistent(  # noqa: E731
                lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab, lat._node_rank,
                lat.positions, di, ti, ci, *ws, np.empty((n, 3)), rig)
            if hasattr(msc, "_VISIT"):  # the kernel's visiting sequence with the constants
                seq = msc._visits(lat, msc._hold_for(lat, di, ci, None)[0], di, ci)
                o = np.argsort(lat._node_rank[di])  # wavefront 0 in memory order, as the kernel
                ds, ts = di[o], np.ascontiguousarray(ti[o])  # puts it (the sequence's order)
                runs["seq floor"] = lambda: one_pass_visits(  # noqa: E731
                    lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                    lat._node_rank, lat.positions, ds, ts, ci, *ws, np.empty((n, 3)), seq,
                    msc._VISIT)
        for k, m in mods.items():
            kw = {"groups": g} if g is not None and (k == "new" or args.old_groups) else {}
            for law in m.LAWS:
                runs[f"{k} {law}"] = (lambda m=m, L=lats[k], law=law, kw=kw: m.solve(L, d, t, c, law=law, **kw))

        def new_set(L=lat):
            L._scratch.pop("hold", None)
            return msc.solve(L, d, t, c, law="consistent", groups=g)

        if "old" in mods:
            def old_set(L=lats["old"], m=mods["old"], kw={"groups": g} if args.old_groups else {}):
                L._scratch.pop("hold", None)
                return m.solve(L, d, t, c, law="consistent", **kw)

            runs["old set"] = old_set
        runs["new set"] = new_set
        med = _timed(runs, args.repeats)
        vals = [med["baseline"] * 1e3] + [med[k] * 1e3 for k in keys]
        vals += [med[k] / med["baseline"] for k in keys]
        if "old" in mods:
            vals += [med[f"new {law}"] / med[f"old {law}"] for law in msc.LAWS]
            vals.append(med["new set"] / med["old set"])
        if args.floor:  # rule 5's bodies (phantom5) have no one-body floor
            f = med.get("law floor", float("nan"))
            vals += [f * 1e3, f / med["baseline"]]
            f = med.get("seq floor", float("nan"))
            vals += [f * 1e3, f / med["baseline"]]
        print(f"{name:<9} {n:>7} {lat.n_springs:>8} " + " ".join(f"{v:>14.3f}" for v in vals),
              flush=True)
        if args.phases:
            rows.append((name, med["baseline"] * 1e3,
                         {law: phases(msc, lat, d, t, c, law, args.repeats) for law in msc.LAWS}))
    if rows:
        print("\nwhere the time goes (ms; bench_kernel.phases: estimates by subtraction)")
        parts = ("start", "hold", "place", "check", "sweeps", "map_back", "wrapper")
        print(f"{'lattice':<9} {'law':<11} {'baseline':>8} {'solve':>8} "
              + " ".join(f"{p:>8}" for p in parts))
        for name, b, per in rows:
            for law, ph in per.items():
                print(f"{name:<9} {law:<11} {b:>8.3f} {ph['solve']:>8.3f} "
                      + " ".join(f"{ph[p]:>8.3f}" for p in parts))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
