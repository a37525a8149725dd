"""The README's side-by-side validation table from ``craniosim validate`` outputs.

Usage::

    craniosim validate phantom --engine msc --out V/phantom_msc      # and elastic, and vhf
    python benchmarks/validation_tables.py V/phantom_msc V/phantom_elastic V/vhf_msc V/vhf_elastic

Prints one markdown table: a row per plan and soft/hard landmark pair, a column per
validation folder (its ratio, with ``✗`` where it falls outside the published range,
``(scan edge)`` where its landmark lies at the edge of the scan's field of view,
``(edentulous)`` where its incisor is of an edentulous arch: the alveolar crest), the
published range and, per column, the number of ratios inside of those measurable.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _why(row: dict) -> str:
    """The short mark of a row that cannot be compared (its ``note`` says why in full)."""
    return " (edentulous)" if "edentulous" in row.get("note", "") else " (scan edge)"


def main(folders: list[str]) -> int:
    runs = [(Path(f).name, json.loads((Path(f) / "validation.json").read_text())) for f in folders]
    keys: list[tuple[str, str]] = []
    values: dict[tuple[str, str], dict[str, dict]] = {}
    for name, data in runs:
        for r in data["rows"]:
            key = (r["plan"], f"{r['soft']} / {r['hard']}")
            if key not in values:
                keys.append(key)
                values[key] = {}
            values[key][name] = r
    head = "| plan | soft / hard | " + " | ".join(n for n, _ in runs) + " | published |"
    print(head)
    print("|" + "---|" * (3 + len(runs)))
    for key in keys:
        cells = []
        rng = ""
        for name, _ in runs:
            r = values[key].get(name)
            if r is None or r["ratio"] is None:
                cells.append("–")
                continue
            cells.append(f"{r['ratio']:.2f}" + ("" if r["inside"] else " ✗" if r.get("measurable", True) else _why(r)))
            rng = f"{r['low']:.2f}–{r['high']:.2f}"
        print(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + f" | {rng} |")
    inside = [f"{sum(bool(r['inside']) for r in d['rows'])} / {len(d['rows']) - n}"
              + (f" ({n} of {len(d['rows'])} not measurable)" if n else "")
              for _, d in runs for n in [sum(not r.get("measurable", True) for r in d["rows"])]]
    print("| **inside the range** | | " + " | ".join(inside) + " | |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
