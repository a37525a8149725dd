"""Paired A/B timing of ``craniosim build``: like ``build_ab.py``, with each pair's difference.

Usage::

    python benchmarks/build_ab_paired.py OLD_SRC NEW_SRC [--ct CT] [--pairs N] [--out DIR]

Each pair is one build of each tree back to back (``build_ab._run``: a fresh process
under ``/usr/bin/time``, BLAS and numba threads pinned to 1), old first in even pairs and
new first in odd ones, after one untimed build of each. On a shared machine whose speed
drifts (other jobs, slow hours) a pair's two builds see nearly the same machine, so the
difference new - old within each pair says more than the two medians apart. Prints the
CPU model, the load average before and after, and per quantity (wall, CPU = user + sys,
the stage times): the medians of old and new, the median of the pairs' differences with
its range, and in how many pairs new took less; and each pair's main numbers.
"""

from __future__ import annotations

import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from build_ab import STAGES, _run, _setup  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run the paired comparison; 0 on success."""
    args, base, srcs = _setup(argv, __doc__.splitlines()[0], "pairs", 6)
    pairs = []
    for n in range(args.pairs):
        row = {}
        for name in (("old", "new") if n % 2 == 0 else ("new", "old")):
            r = _run(srcs[name], args.ct, base / name)
            r["cpu"] = r["user"] + r["sys"]
            row[name] = r
        pairs.append(row)
    print(f"load average after: {os.getloadavg()}; {args.pairs} pairs, s")
    shown = [k for k in ("wall", "cpu", "load", "segment", "surfaces", "cephalometry", "total") if k in pairs[0]["old"]]
    print("pair  " + "  ".join(f"{k[:8]:>13s}" for k in shown) + "   (old / new)")
    for n, r in enumerate(pairs):
        print(f"{n:4d}  " + "  ".join(f"{r['old'][k]:6.2f}/{r['new'][k]:<6.2f}" for k in shown))
    keys = ["wall", "cpu", "user", "sys"] + [k for k in STAGES if all(k in r[s] for r in pairs for s in r)]
    print(f"{'':14s}{'old':>8s}{'new':>8s}{'new-old median (min..max)':>30s}{'new<old':>9s}")
    for k in keys:
        old = [r["old"][k] for r in pairs]
        new = [r["new"][k] for r in pairs]
        d = [b - a for a, b in zip(old, new)]
        cell = f"{statistics.median(d):+.3f} ({min(d):+.2f}..{max(d):+.2f})"
        print(f"{k:14s}{statistics.median(old):8.2f}{statistics.median(new):8.2f}{cell:>30s}"
              f"{sum(x < 0 for x in d):6d}/{len(d)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
