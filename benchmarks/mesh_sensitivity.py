"""How much the validation table depends on the meshes' resolution: the same CT built with
the default triangle targets and with targets 1 % above and below, each validated with both
engines.

Usage::

    python benchmarks/mesh_sensitivity.py [CT ...] [--change 0.01] [--out DIR]

``CT`` is ``phantom`` (the default) or a CT file. For each CT the model is built with the
default options (``skin_faces`` 10 000, ``bone_faces`` 20 000) and four variants, each
target in turn ``change`` above and below; each model is validated
(:func:`craniosim.validate.validate`) with MSC and the elastic engine. Printed per CT and
engine: one row per ratio with the default model's value, the variants' range and the
spread (the largest minus the smallest of the five), ``*`` on rows the scan cannot
measure; then per model the ratios inside their published ranges, and the largest spread
over the measurable rows. A prediction whose ratios moved more under a 1 % change of the
meshes than the published ranges are wide would say more about the mesh than about the
patient. With ``--out`` each variant's ``validation.json`` is written there
(``DIR/<ct>/<variant>_<engine>.json``). BLAS threads are pinned to one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ENGINES = ("msc", "elastic")


def variants(change: float) -> dict[str, dict]:
    """The default build and the four one-target variants (name -> build options)."""
    from craniosim.pipeline import SurfaceOptions

    defaults = SurfaceOptions()
    skin, bone = int(defaults.skin_faces), int(defaults.bone_faces)
    out: dict[str, dict] = {"default": {}}
    for key, base in (("skin_faces", skin), ("bone_faces", bone)):
        for sign, word in ((-1, "minus"), (1, "plus")):
            out[f"{key} {word}"] = {key: int(round(base * (1 + sign * change)))}
    return out


def measure(ct: str, change: float, out: Path | None) -> dict:
    """Build and validate every variant of one CT; returns {variant: {engine: rows}}."""
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model
    from craniosim.validate import validate
    from craniosim.volume import load_ct

    volume = make_phantom().volume if ct == "phantom" else load_ct(ct)
    results: dict[str, dict] = {}
    for name, options in variants(change).items():
        t0 = time.perf_counter()
        model = build_model(volume, **options)
        results[name] = {}
        for engine in ENGINES:
            res = validate(model, engine=engine, name=f"{Path(ct).name} {name}")
            results[name][engine] = [r.to_dict() for r in res.rows]
            if out is not None:
                folder = out / Path(ct).name
                folder.mkdir(parents=True, exist_ok=True)
                (folder / f"{name.replace(' ', '_')}_{engine}.json").write_text(json.dumps(res.to_dict(), indent=1))
        sys.stderr.write(f"{ct} {name} {options or ''}: {time.perf_counter() - t0:.1f} s\n")
    return results


def report(ct: str, results: dict) -> list[str]:
    """The tables of one CT (markdown lines)."""
    names = list(results)
    lines = []
    for engine in ENGINES:
        rows = {n: results[n][engine] for n in names}
        base = rows["default"]
        lines += [f"\n{Path(ct).name}, {engine}:\n",
                  "| plan | soft / hard | default | variants | spread | published |", "|---|---|---|---|---|---|"]
        worst = 0.0
        for i, r in enumerate(base):
            vals = [rows[n][i]["ratio"] for n in names]
            if any(v is None for v in vals):  # a hard landmark that did not move
                lines.append(f"| {r['plan']} | {r['soft']} / {r['hard']} | – | – | – | {r['low']:.2f}–{r['high']:.2f} |")
                continue
            spread = max(vals) - min(vals)
            measurable = all(rows[n][i].get("measurable", True) for n in names)
            if measurable:
                worst = max(worst, spread)
            others = [v for n, v in zip(names, vals) if n != "default"]
            lines.append(f"| {r['plan']} | {r['soft']} / {r['hard']}{'' if measurable else ' *'} | {r['ratio']:.2f} | "
                         f"{min(others):.2f}–{max(others):.2f} | {spread:.2f} | {r['low']:.2f}–{r['high']:.2f} |")
        counts = ", ".join(f"{n} {sum(bool(x['inside']) for x in rows[n])} / "
                           f"{sum(bool(x.get('measurable', True)) for x in rows[n])}" for n in names)
        lines.append(f"\ninside / measurable: {counts}; largest spread of a measurable row {worst:.2f}"
                     " (* not measurable on this scan)")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the study; 0 on success."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ct", nargs="*", default=["phantom"], help="'phantom' or CT files (default phantom)")
    ap.add_argument("--change", type=float, default=0.01, help="relative change of each target (default 0.01)")
    ap.add_argument("--out", type=Path, help="folder for each variant's validation.json")
    args = ap.parse_args(argv)
    if not 0 < args.change < 0.5:
        ap.error("--change must lie between 0 and 0.5")
    t0 = time.perf_counter()
    from craniosim.bench.machine import machine

    lines = [f"machine: {machine()}; "
             f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; targets changed by "
             f"{100 * args.change:g} % (variants: {', '.join(f'{n} {o}' for n, o in variants(args.change).items() if o)})"]
    for ct in args.ct:
        lines += report(ct, measure(ct, args.change, args.out))
    lines.append(f"\n{time.perf_counter() - t0:.0f} s; load average after "
                 f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
