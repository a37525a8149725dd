"""A/B of what the user waits for: ``craniosim demo`` (and ``simulate``) from two source trees.

Usage::

    python benchmarks/demo_ab.py --old /path/to/old/src [--new /path/to/new/src] [--repeats N]
                                 [--simulate MODEL_DIR] [--out DIR]

Each run is ``craniosim -q demo --out DIR --overwrite`` in a fresh process, exactly as
``craniosim bench`` times its ``demo`` row (:mod:`craniosim.bench.user`:
:func:`~craniosim.bench.user.time_command` with :func:`~craniosim.bench.user.pinned_env`:
BLAS / OpenMP threads pinned to one, bytecode caches on, the package's ``.pyc`` compiled
first, warm kernels), with ``PYTHONPATH`` choosing the source tree (both run by this
Python's ``craniosim`` console script). Old and new alternate (old, new, old, new, ...) so
that both see the same machine state; the table gives the medians of the wall time and
of the CPU time (user + system, children included), the ratio new / old, the median of the
engine's set-up (``timing_s.prepare`` of the run's ``summary.json``: the stiffness and the
factorisation), the CPU model and the load averages before and after. ``--simulate MODEL`` adds ``simulate MODEL
--preset setback --no-pictures`` the same way. Before timing, each tree's kernels are
warmed (``craniosim warmup``: loads them when cached) and each command runs once
untimed. The outputs of the last runs are kept under ``--out`` (``old_demo``,
``new_demo``, ...) for :mod:`benchmarks.compare_outputs`-style diffs.

The demo draws its pictures in a child only where a core is spare
(:func:`craniosim.report.spare_core`: 1-minute load below 1.5 on 2 cores), so on a shared
machine runs of one A/B can mix the two paths; ``CRANIOSIM_FORK=1`` in this script's
environment forces the child (the idle machine's path) for every run.

Measured 2026-12-17 (Intel Xeon, 2 cores, shared: load 1.1-4.3), old main 5a34b88 against
the compiled stiffness kernel, 5 runs each: demo wall 5.49 -> 5.43 s (0.99; CPU 0.96),
engine set-up (``prepare``) 0.57 -> 0.30 s, load 1.1-2.2; with ``CRANIOSIM_FORK=1`` 6.45 ->
5.94 s (0.92; CPU 0.91), load 2.0-2.8; vhf ``simulate --no-pictures`` 1.15 -> 1.02 s (0.89;
CPU 0.89), its ``prepare`` 0.31 -> 0.45 s because it now holds numba's start-up (the first
compiled kernel of the process), which the springs' strain paid before.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from craniosim.bench.machine import machine
from craniosim.bench.user import prepare_tree, time_command
from craniosim.bench.user import tree_env as _env  # each tree's own numba cache beside its sources, warmed below
from craniosim.errors import CraniosimError


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--old", required=True, type=Path, help="the old tree's src folder")
    ap.add_argument("--new", type=Path, default=Path(__file__).resolve().parents[1] / "src", help="the new tree's src folder")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--simulate", metavar="MODEL", help="also time simulate MODEL --preset setback --no-pictures")
    ap.add_argument("--no-demo", action="store_true", help="skip the demo rows")
    ap.add_argument("--out", type=Path, help="folder for the outputs (default a temporary one)")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="demo-ab-"))
    out.mkdir(parents=True, exist_ok=True)
    cs = [str(Path(sys.executable).with_name("craniosim"))]
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    for name, src in trees.items():
        try:
            prepare_tree(src)
        except CraniosimError as exc:
            raise SystemExit(f"{name}: {exc}") from None
        w = subprocess.run(cs + ["-q", "warmup"], env=_env(src), capture_output=True, text=True)
        if w.returncode:
            raise SystemExit(f"{name}: warmup failed: {w.stderr.strip()[-300:]}")
    cases = {}
    if not args.no_demo:
        cases["demo"] = lambda tag: cs + ["-q", "demo", "--out", str(out / f"{tag}_demo"), "--overwrite"]
    if args.simulate:
        cases["simulate --no-pictures"] = lambda tag: cs + ["-q", "simulate", args.simulate, "--preset", "setback",
                                                            "--no-pictures", "--out", str(out / f"{tag}_simulate"),
                                                            "--overwrite"]
    load0 = os.getloadavg()
    runs = {(c, t): [] for c in cases for t in trees}
    for case, argv in cases.items():
        for tag, src in trees.items():  # untimed first run of each
            r = time_command(argv(tag), _env(src))
            if r["rc"]:
                raise SystemExit(f"{tag} {case} failed: {r['err']}")
        for _ in range(max(1, args.repeats)):
            for tag, src in trees.items():
                r = time_command(argv(tag), _env(src))
                if r["rc"]:
                    raise SystemExit(f"{tag} {case} failed: {r['err']}")
                folder = Path(argv(tag)[argv(tag).index("--out") + 1])
                r["prepare_s"] = json.loads((folder / "summary.json").read_text())["timing_s"]["prepare"]
                runs[case, tag].append(r)
    load1 = os.getloadavg()
    print(f"machine: {machine()}")
    print(f"load average before {' '.join(f'{x:.2f}' for x in load0)}, after {' '.join(f'{x:.2f}' for x in load1)}; "
          f"{args.repeats} runs each, interleaved old/new; old {trees['old']}, new {trees['new']}")
    print(f"{'case':26s} {'old wall':>9s} {'new wall':>9s} {'new/old':>8s} {'old cpu':>8s} {'new cpu':>8s} {'new/old':>8s}"
          f" {'old prep':>8s} {'new prep':>8s}   all walls old | new")
    for case in cases:
        o, n = runs[case, "old"], runs[case, "new"]
        ow, nw = np.median([r["wall_s"] for r in o]), np.median([r["wall_s"] for r in n])
        oc, nc = np.median([r["cpu_s"] for r in o]), np.median([r["cpu_s"] for r in n])
        walls = " | ".join(" ".join(f"{r['wall_s']:.2f}" for r in side) for side in (o, n))
        op, npr = np.median([r["prepare_s"] for r in o]), np.median([r["prepare_s"] for r in n])
        print(f"{case:26s} {ow:8.2f}s {nw:8.2f}s {nw / ow:8.3f} {oc:7.2f}s {nc:7.2f}s {nc / oc:8.3f} {op:7.3f}s {npr:7.3f}s   {walls}")
    print(f"outputs: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
