"""Benchmark: load + segment + surfaces, wall time per stage and peak memory.

Usage::

    python benchmarks/bench_surfaces.py [CT ...] [--json] [--repeat N]

Each CT is a path or the word ``phantom``; default: ``../shared/data/vhf_head_ct.nrrd``
(beside the checkout) and ``phantom``. Every case runs in a fresh subprocess so the
peak resident memory (``resource.getrusage``, ru_maxrss) is that case's own. Targets
(issue 2): vhf (512 x 512 x 234) <= 10 s and <= 3 GB, the phantom <= 5 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CT = REPO.parent / "shared" / "data" / "vhf_head_ct.nrrd"


def run_case(ct: str) -> dict:
    """Load (or generate), segment and extract surfaces once; timings in s."""
    import resource

    import numpy as np

    from craniosim.segment import segment
    from craniosim.surface import extract_surfaces

    t0 = time.perf_counter()
    if ct == "phantom":
        from craniosim.phantom import make_phantom

        volume = make_phantom().volume
    else:
        from craniosim.volume import load_ct

        volume = load_ct(ct)
    t1 = time.perf_counter()
    seg = segment(volume)
    t2 = time.perf_counter()
    surf = extract_surfaces(volume, seg)
    t3 = time.perf_counter()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB
    return {
        "ct": ct,
        "shape_ijk": list(volume.shape_ijk),
        "spacing_mm": [round(float(s), 3) for s in volume.spacing],
        "load_s": t1 - t0,
        "segment_s": t2 - t1,
        "surfaces_s": t3 - t2,
        "total_s": t3 - t0,
        "peak_rss_mb": rss_mb,
        "skin_faces": surf.skin.n_faces,
        "bone_faces": surf.bone.n_faces,
        "mandible_faces": int(np.count_nonzero(surf.bone_piece == 2)),
        "mandible_cm3": seg.info["mandible"].get("volume_mm3", 0.0) / 1000.0,
        "skin_closed": surf.info["skin"]["closed"],
        "segment_detail_s": seg.info["timing_s"],
        "surfaces_detail_s": {k: v for k, v in surf.info["timing_s"].items() if not k.endswith("detail")},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cts", nargs="*", help="CT paths or 'phantom'")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case (the fastest is reported)")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case in this process
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case)))
        return 0
    cts = args.cts or [str(DEFAULT_CT), "phantom"]
    results = []
    for ct in cts:
        runs = []
        for _ in range(max(1, args.repeat)):
            out = subprocess.run([sys.executable, __file__, "--case", ct], capture_output=True, text=True)
            if out.returncode != 0:
                print(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"{ct}: failed", file=sys.stderr)
                return 1
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        results.append(min(runs, key=lambda r: r["total_s"]))
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    head = f"{'case':<28} {'voxels (i j k)':>16} {'load':>6} {'segment':>8} {'surfaces':>9} {'total':>6} {'peak MB':>8}"
    print(head)
    print("-" * len(head))
    for r in results:
        name = Path(r["ct"]).name if r["ct"] != "phantom" else "phantom"
        shape = "x".join(str(n) for n in r["shape_ijk"])
        print(f"{name:<28} {shape:>16} {r['load_s']:6.2f} {r['segment_s']:8.2f} {r['surfaces_s']:9.2f} "
              f"{r['total_s']:6.2f} {r['peak_rss_mb']:8.0f}")
    print("(seconds; phantom 'load' = generation; skin/bone faces: "
          + ", ".join(f"{r['skin_faces']}/{r['bone_faces']}" for r in results) + ")")
    return 0


if __name__ == "__main__":
    sys.exit(main())
