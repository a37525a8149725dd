"""Compare two craniosim output folders: summary.json numbers and mesh / model hashes.

Usage: python benchmarks/compare_outputs.py BASELINE_DIR NEW_DIR [BASELINE_DIR NEW_DIR ...]

For each pair: every ``summary.json`` (recursively) must hold the same values except
timing fields (keys containing ``timing``, ending in ``_s``, or ``time_s``) and the
version string; every STL/PLY/OBJ/VTP/VTK/VTU mesh or model grid must have the same sha256; every array
of a ``model.npz`` must be bit-identical (its JSON ``meta`` compared like a summary).
Exit status 0 when all match, 1 otherwise.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

MESHES = (".stl", ".ply", ".obj", ".vtp", ".vtk", ".vtu")


def _timing_key(key: str) -> bool:
    return "timing" in key or key.endswith("_s") or key in ("time_s", "build_s", "craniosim_version")


def _diff(a, b, path: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if _timing_key(str(k)):
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'new' if k not in a else 'baseline'}")
            else:
                _diff(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} != {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{path}[{i}]", out)
    elif a != b and not (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b)):
        out.append(f"{path}: {a!r} != {b!r}")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def compare(base: Path, new: Path) -> list[str]:
    problems: list[str] = []
    counts = {"summary": 0, "mesh": 0, "npz_arrays": 0}
    for b in sorted(base.rglob("*")):
        if not b.is_file():
            continue
        rel = b.relative_to(base)
        n = new / rel
        if b.name == "summary.json" or b.suffix.lower() in MESHES or b.name == "model.npz":
            if not n.exists():
                problems.append(f"{rel}: missing in {new}")
                continue
        if b.name == "summary.json":
            _diff(json.loads(b.read_text()), json.loads(n.read_text()), str(rel), problems)
            counts["summary"] += 1
        elif b.suffix.lower() in MESHES:
            if _sha(b) != _sha(n):
                problems.append(f"{rel}: sha256 differs")
            counts["mesh"] += 1
        elif b.name == "model.npz":
            with np.load(b) as za, np.load(n) as zb:
                if set(za.files) != set(zb.files):
                    problems.append(f"{rel}: arrays {sorted(set(za.files) ^ set(zb.files))} differ")
                for k in sorted(set(za.files) & set(zb.files)):
                    if k == "meta":
                        _diff(json.loads(str(za[k])), json.loads(str(zb[k])), f"{rel}:meta", problems)
                    elif za[k].dtype != zb[k].dtype or za[k].shape != zb[k].shape or za[k].tobytes() != zb[k].tobytes():
                        problems.append(f"{rel}:{k}: array differs")
                    counts["npz_arrays"] += 1
    if not base.is_dir():
        problems.append(f"{base}: no such folder")
    elif not any(counts.values()):
        problems.append(f"{base}: nothing to compare (no summary.json, mesh or model.npz)")
    print(f"{base} vs {new}: {counts['summary']} summary.json, {counts['mesh']} meshes, "
          f"{counts['npz_arrays']} model.npz arrays compared; {len(problems)} differences")
    for p in problems[:40]:
        print("  " + p)
    return problems


def main(argv: list[str]) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__)
        return 2
    bad = 0
    for i in range(0, len(argv), 2):
        bad += len(compare(Path(argv[i]), Path(argv[i + 1])))
    print("ALL IDENTICAL" if not bad else f"{bad} differences")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
