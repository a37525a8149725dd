"""A/B timing of ``craniosim build``: two source trees run alternately, medians per stage.

Usage::

    python benchmarks/build_ab.py OLD_SRC NEW_SRC [--ct CT] [--runs N] [--out DIR]

``OLD_SRC`` and ``NEW_SRC`` are ``src`` folders (each run puts one first on
``PYTHONPATH`` under this interpreter). Each run is ``python -m craniosim build CT --out
DIR/<ab> --overwrite`` under ``/usr/bin/time`` (wall, user, sys, minor page faults) with
the BLAS and numba thread counts pinned to 1; the stage times come from the run's
``summary.json`` (``timing_s`` and ``segmentation.timing_s``). Old and new alternate
(old first, then new first, ...), one warm-up build of each is not counted. Prints the
CPU model, the load average before and after, and a table of medians (min-max).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from craniosim.bench.machine import machine

STAGES = ("load", "segment", "head", "bone", "mandible", "surfaces", "cephalometry", "tissue", "rays", "total")


def _run(src: str, ct: str, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=src, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1")
    with tempfile.NamedTemporaryFile("r", suffix=".time") as tf:
        cmd = ["/usr/bin/time", "-o", tf.name, "-f", "%e %U %S %R", sys.executable, "-m", "craniosim", "build", ct,
               "--out", str(out), "--overwrite", "--quiet"]
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        wall, user, sys_s, minflt = tf.read().split()[-4:]
    summary = json.loads((out / "summary.json").read_text())
    row = {"wall": float(wall), "user": float(user), "sys": float(sys_s), "minflt": float(minflt)}
    row.update({k: float(v) for k, v in summary.get("timing_s", {}).items() if isinstance(v, (int, float))})
    seg = summary.get("segmentation", {}).get("timing_s", {})
    row.update({k: float(seg[k]) for k in ("head", "bone", "mandible") if k in seg})
    return row


def _setup(argv: list[str] | None, description: str, count: str, default: int):
    """The two scripts' command line and warm-up: (args, output folder, the two ``src``
    folders by name), after one untimed build of each (page cache, numba cache, imports)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--ct", default="/work/shared/data/vhf_head_ct.nrrd")
    p.add_argument(f"--{count}", type=int, default=default)
    p.add_argument("--out", default=None, help="folder for the two builds (default: a temporary one)")
    args = p.parse_args(argv)
    base = Path(args.out or tempfile.mkdtemp(prefix="build_ab_"))
    srcs = {"old": str(Path(args.old).resolve()), "new": str(Path(args.new).resolve())}
    print(f"machine: {machine()}; load average before: {os.getloadavg()}")
    for name, src in srcs.items():
        _run(src, args.ct, base / name)
    return args, base, srcs


def main(argv: list[str] | None = None) -> int:
    """Run the A/B comparison; 0 on success."""
    args, base, srcs = _setup(argv, __doc__.splitlines()[0], "runs", 5)
    rows: dict[str, list[dict]] = {"old": [], "new": []}
    for n in range(args.runs):
        for name in (("old", "new") if n % 2 == 0 else ("new", "old")):
            rows[name].append(_run(srcs[name], args.ct, base / name))
    print(f"load average after: {os.getloadavg()}; {args.runs} runs each, interleaved; median (min-max) s")
    keys = ["wall", "user", "sys", "minflt"] + [k for k in STAGES if all(k in r for r in rows["old"] + rows["new"])]
    print(f"{'':14s}{'old':>24s}{'new':>24s}{'new/old':>9s}")
    for k in keys:
        cells = []
        meds = []
        for name in ("old", "new"):
            v = [r[k] for r in rows[name]]
            med = statistics.median(v)
            meds.append(med)
            fmt = "{:.0f}" if k == "minflt" else "{:.2f}"
            cells.append(f"{fmt.format(med)} ({fmt.format(min(v))}-{fmt.format(max(v))})")
        ratio = meds[1] / meds[0] if meds[0] else float("nan")
        print(f"{k:14s}{cells[0]:>24s}{cells[1]:>24s}{ratio:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
