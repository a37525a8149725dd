"""What contouring on coarser voxel blocks costs and saves: the bone or the skin surfaces
of a CT made with ``bone_step`` / ``skin_step`` 1 (the default) and coarser, timed, measured
against the surface's full-resolution iso-surface, and the models built on them validated.

Usage::

    python benchmarks/contour_step.py [CT ...] [--surface bone skin] [--steps 1 2] [--repeats 3]

``CT`` is ``phantom`` (the default) or a CT file. The CT is segmented once; for each
surface and step :func:`craniosim.surface.extract_surfaces` makes the surfaces (``bone_step``
or ``skin_step``; the steps alternate, ``repeats`` times, and the medians of that surface's
seconds and of the whole call are printed) and :func:`craniosim.pipeline.build_model`
builds the model on them. The truth is the iso-surface of the mask at the voxels
themselves, as the build contours it before decimation (``extract_surfaces`` with no
decimation and no smoothing: each bone piece's mask with cavities filled in axial slices,
the head mask; the largest component of each).
Printed per step, for the bone:

- the decimated bone against the truth: the distance of its vertices to the truth
  (mean, 95th percentile, largest), and of 50 000 of the truth's vertices to it (mean,
  95th percentile: thin walls the decimated surface lost show here);
- the tissue rays (each model's skin region vertices along their ray directions, the
  rays of every step pooled): where the truth is hit within 80 mm, how far the first hit
  on the decimated bone lies from the truth's (mean, 95th percentile, rays off by more
  than 1 and 3 mm, rays that miss the decimated bone);
- on the phantom, the same rays against its analytic bone (:func:`craniosim.phantom.label_at`,
  the exact surface the voxels sample);

for the skin:

- the decimated skin against the truth as above, and its vertices in the modelled region
  alone (mean, 95th percentile, largest, and how many lie more than 2 mm off);
- on the phantom, the distance of the skin's vertices to its analytic skin (where the
  line along each vertex normal first crosses from air to tissue within 4 mm; mean and
  95th percentile over the modelled region, and the region's vertices with no crossing);

and for both:

- the cephalometric landmarks: the largest shift against step 1 and the landmarks that
  moved more than 0.5 mm;
- the validation table (:func:`craniosim.validate.validate`, MSC and the elastic engine):
  ratios inside their published ranges over the measurable rows, and the largest change
  of a measurable ratio against step 1.

A coarser step that decimates faster but puts the surface farther from the CT's makes
the tissue columns less true; the table says which. BLAS threads are pinned to one.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ENGINES = ("msc", "elastic")
#: Farthest first hit of a ray that counts (mm; twice the default maximum thickness).
RAY_MM = 80.0
#: Truth vertices sampled for the distance to the decimated surface.
SAMPLE = 50_000
#: Half the span (mm) along a skin vertex's normal searched for the phantom's analytic skin.
SKIN_SPAN_MM = 4.0
#: A skin vertex of the modelled region this far (mm) from the truth counts as off.
SKIN_OFF_MM = 2.0
SURFACES = ("bone", "skin")


def truth_surfaces(volume, seg):
    """The skin and bone iso-surfaces at the voxels themselves (LPS mm): what
    :func:`craniosim.surface.extract_surfaces` contours, neither decimated nor smoothed."""
    from craniosim.surface import extract_surfaces

    return extract_surfaces(volume, seg, skin_faces=0, bone_faces=0, smooth_iterations=0)


def analytic_skin_distance(points: np.ndarray, normals: np.ndarray, variant: int = 0, step: float = 0.02) -> np.ndarray:
    """How far each point lies from the phantom's exact skin (mm; inf: no crossing from
    air to tissue within :data:`SKIN_SPAN_MM` along its unit ``normals``, either way), from
    its label function (:func:`craniosim.phantom.label_at`): the crossing nearest the point
    on a ``step`` grid, then bisected."""
    from craniosim.phantom import label_at

    t = np.arange(-SKIN_SPAN_MM, SKIN_SPAN_MM + step / 2, step)
    out = np.full(points.shape[0], np.inf)
    for s in range(0, points.shape[0], 1024):
        o, d = points[s:s + 1024], normals[s:s + 1024]
        air = label_at((o[:, None, :] + t[None, :, None] * d[:, None, :]).reshape(-1, 3), variant).reshape(o.shape[0], -1) == 0
        cross = air[:, 1:] != air[:, :-1]
        hit = np.flatnonzero(cross.any(axis=1))
        mid = np.abs(0.5 * (t[1:] + t[:-1]))
        k = np.where(cross[hit], mid[None, :], np.inf).argmin(axis=1)  # the crossing nearest the point
        lo, hi = t[k], t[k + 1]
        air_lo = air[hit, k]
        for _ in range(10):
            m = 0.5 * (lo + hi)
            same = (label_at(o[hit] + m[:, None] * d[hit], variant) == 0) == air_lo
            lo, hi = np.where(same, m, lo), np.where(same, hi, m)
        out[s + hit] = np.abs(0.5 * (lo + hi))
    return out


def analytic_first_bone(origins: np.ndarray, dirs: np.ndarray, variant: int = 0, step: float = 0.1) -> np.ndarray:
    """The phantom's exact first bone (or tooth) along each ray (mm; inf: none within
    :data:`RAY_MM`), from its label function: sampled every ``step``, then bisected."""
    from craniosim.phantom import label_at

    t = np.arange(1, int(RAY_MM / step) + 1) * step
    out = np.full(origins.shape[0], np.inf)
    for s in range(0, origins.shape[0], 512):
        o, d = origins[s:s + 512], dirs[s:s + 512]
        lab = label_at((o[:, None, :] + t[None, :, None] * d[:, None, :]).reshape(-1, 3), variant).reshape(o.shape[0], -1)
        bone = (lab == 4) | (lab == 5)
        hit = np.flatnonzero(bone.any(axis=1))
        hi = t[bone[hit].argmax(axis=1)]
        lo = hi - step
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            inside = np.isin(label_at(o[hit] + mid[:, None] * d[hit], variant), (4, 5))
            lo, hi = np.where(inside, lo, mid), np.where(inside, mid, hi)
        out[s + hit] = 0.5 * (lo + hi)
    return out


def ray_errors(models: dict, truth, exact=None) -> dict:
    """Per step: first-hit distance on its bone minus the truth's, over every model's rays
    (``exact``: a function of (origins, directions) giving the truth's distances instead)."""
    from craniosim.geometry import RayScene

    origins = np.vstack([m.skin.vertices[m.region_vertices] for m in models.values()])
    dirs = np.vstack([m.ray_dir for m in models.values()])
    t_true = exact(origins, dirs) if exact is not None else RayScene(truth).cast(origins, dirs, RAY_MM)[0]
    hit = np.isfinite(t_true)
    out = {}
    for step, m in models.items():
        t, _ = RayScene(m.bone).cast(origins, dirs, RAY_MM)
        both = hit & np.isfinite(t)
        out[step] = {"rays": int(hit.sum()), "missed": int((hit & ~np.isfinite(t)).sum()),
                     "error": np.abs(t[both] - t_true[both])}
    return out


def _made(volume, seg, surface: str, steps: list[int], repeats: int) -> tuple[dict, dict, dict]:
    """Each step's surfaces, and the medians of ``surface``'s seconds and of the whole call."""
    from craniosim.surface import extract_surfaces

    surfaces, part_s, call_s = {}, {s: [] for s in steps}, {s: [] for s in steps}
    extract_surfaces(volume, seg)  # libraries loaded, the CT's pages touched: every step's run alike
    for _ in range(repeats):
        for s in steps:
            t0 = time.perf_counter()
            surfaces[s] = extract_surfaces(volume, seg, **{f"{surface}_step": s})
            call_s[s].append(time.perf_counter() - t0)
            part_s[s].append(surfaces[s].info["timing_s"][surface])
    return surfaces, {s: statistics.median(v) for s, v in part_s.items()}, {s: statistics.median(v) for s, v in call_s.items()}


def _landmarks_and_table(models: dict, steps: list[int]) -> dict:
    """Per step, the markdown cells of the landmark shifts and of the validation against
    the first step."""
    from craniosim.validate import validate

    base = steps[0]
    valid = {s: {e: validate(models[s], engine=e).rows for e in ENGINES} for s in steps}
    out = {}
    for s in steps:
        m = models[s]
        shifts = {name: float(np.linalg.norm(np.asarray(m.cephalometry[name]) - np.asarray(models[base].cephalometry[name])))
                  for name in models[base].cephalometry.landmarks}
        moved = ", ".join(f"{k} {v:.1f}" for k, v in sorted(shifts.items(), key=lambda kv: -kv[1]) if v > 0.5) or "none"
        cells = [f"{max(shifts.values()):.2f}; {moved}"]
        for e in ENGINES:
            rows, rows0 = valid[s][e], valid[base][e]
            meas = [(a, b) for a, b in zip(rows, rows0) if a.measurable and b.measurable and np.isfinite(a.ratio)
                    and np.isfinite(b.ratio)]
            change = max((abs(a.ratio - b.ratio) for a, b in meas), default=0.0)
            cells.append(f"{sum(bool(a.inside) for a in rows if a.measurable)} / {sum(bool(a.measurable) for a in rows)}, "
                         f"{change:.2f}")
        out[s] = " | ".join(cells)
    return out


def _head(name: str, surface: str, truth, repeats: int, columns: list[str]) -> list[str]:
    """A table's title and header (markdown lines): the step, the seconds, ``columns``, the
    landmarks and each engine's validation."""
    cols = [f"{surface}_step", f"{surface} s", "extract_surfaces s", *columns, "landmarks moved (largest mm; > 0.5 mm)",
            *(f"{e}: inside / measurable, largest change" for e in ENGINES)]
    return [f"\n{name}, the {surface}: truth {truth.n_faces} triangles; medians of {repeats} alternating runs\n",
            "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def _truth_sample(truth) -> np.ndarray:
    """:data:`SAMPLE` of the truth's vertices (all where it has fewer), the same every run."""
    rng = np.random.default_rng(0)
    return truth.vertices[rng.choice(truth.n_vertices, min(SAMPLE, truth.n_vertices), replace=False)]


def _spread(d: np.ndarray, with_max: bool = True) -> str:
    """``mean / p95 (/ max)`` of distances (mm)."""
    text = f"{d.mean():.2f} / {np.percentile(d, 95):.2f}"
    return text + (f" / {d.max():.2f}" if with_max else "")


def measure_bone(volume, seg, truth, name: str, phantom: bool, steps: list[int], repeats: int) -> list[str]:
    """The bone table of one CT (markdown lines); ``truth``: its :func:`truth_surfaces` bone."""
    from craniosim.pipeline import build_model
    from craniosim.surface import distance_to_surface

    surfaces, bone_s, call_s = _made(volume, seg, "bone", steps, repeats)
    models = {s: build_model(volume, segmentation=seg, surfaces=surfaces[s]) for s in steps}
    rays = ray_errors(models, truth)
    exact = ray_errors(models, truth, analytic_first_bone) if phantom else None
    sample = _truth_sample(truth)
    table = _landmarks_and_table(models, steps)
    lines = _head(name, "bone", truth, repeats,
                  ["bone vertices to truth mean / p95 / max mm", "truth to bone mean / p95 mm",
                   "rays: first hit off mean / p95 mm, > 1 / > 3 mm, missed"]
                  + (["rays against the analytic bone: mean / p95 mm, > 1 / > 3 mm, missed"] if exact else []))
    for s in steps:
        r = rays[s]
        err = r["error"]
        ex = ""
        if exact is not None:
            e = exact[s]["error"]
            ex = (f"{e.mean():.2f} / {np.percentile(e, 95):.2f}, {int((e > 1).sum())} / {int((e > 3).sum())} "
                  f"of {exact[s]['rays']}, {exact[s]['missed']} | ")
        lines.append(f"| {s} | {bone_s[s]:.2f} | {call_s[s]:.2f} | "
                     f"{_spread(distance_to_surface(models[s].bone.vertices, truth))} | "
                     f"{_spread(distance_to_surface(sample, models[s].bone), False)} | "
                     f"{err.mean():.2f} / {np.percentile(err, 95):.2f}, {int((err > 1).sum())} / {int((err > 3).sum())} "
                     f"of {r['rays']}, {r['missed']} | {ex}{table[s]} |")
    return lines


def measure_skin(volume, seg, truth, name: str, phantom: bool, steps: list[int], repeats: int) -> list[str]:
    """The skin table of one CT (markdown lines); ``truth``: its :func:`truth_surfaces` skin."""
    from craniosim.geometry import vertex_normals
    from craniosim.pipeline import build_model
    from craniosim.surface import distance_to_surface

    surfaces, skin_s, call_s = _made(volume, seg, "skin", steps, repeats)
    models = {s: build_model(volume, segmentation=seg, surfaces=surfaces[s]) for s in steps}
    sample = _truth_sample(truth)
    table = _landmarks_and_table(models, steps)
    lines = _head(name, "skin", truth, repeats,
                  ["skin vertices to truth mean / p95 / max mm", "truth to skin mean / p95 mm",
                   f"region's vertices to truth mean / p95 / max mm, > {SKIN_OFF_MM:g} mm"]
                  + ([f"region's vertices to the analytic skin mean / p95 mm, none within {SKIN_SPAN_MM:g} mm"]
                     if phantom else []))
    for s in steps:
        m = models[s]
        region = np.unique(m.region_vertices)
        d_region = distance_to_surface(m.skin.vertices[region], truth)
        ex = ""
        if phantom:
            d = analytic_skin_distance(m.skin.vertices[region], vertex_normals(m.skin)[region])
            ok = d[np.isfinite(d)]
            ex = f"{ok.mean():.2f} / {np.percentile(ok, 95):.2f}, {int((~np.isfinite(d)).sum())} of {d.size} | "
        lines.append(f"| {s} | {skin_s[s]:.2f} | {call_s[s]:.2f} | "
                     f"{_spread(distance_to_surface(m.skin.vertices, truth))} | "
                     f"{_spread(distance_to_surface(sample, m.skin), False)} | "
                     f"{_spread(d_region)}, {int((d_region > SKIN_OFF_MM).sum())} of {d_region.size} | {ex}{table[s]} |")
    return lines


def measure(ct: str, surfaces: list[str], steps: list[int], repeats: int) -> list[str]:
    """The tables of one CT (markdown lines), one per surface."""
    from craniosim.phantom import make_phantom
    from craniosim.segment import segment
    from craniosim.volume import load_ct

    volume = make_phantom().volume if ct == "phantom" else load_ct(ct)
    seg = segment(volume)
    truth = truth_surfaces(volume, seg)  # both surfaces' truths from one contouring
    lines = []
    for surface in surfaces:
        study = measure_bone if surface == "bone" else measure_skin
        lines += study(volume, seg, getattr(truth, surface), Path(ct).name, ct == "phantom", steps, repeats)
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the study; 0 on success."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ct", nargs="*", default=["phantom"], help="'phantom' or CT files (default phantom)")
    ap.add_argument("--surface", nargs="+", choices=SURFACES, default=list(SURFACES),
                    help="the surfaces contoured on blocks, one at a time (default both)")
    ap.add_argument("--steps", type=int, nargs="+", default=[1, 2], help="block sizes, the first the "
                                                                          "reference (default 1 2)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each step (default 3)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or min(args.steps) < 1:
        ap.error("--repeats and --steps must be at least 1")
    from craniosim.bench.machine import machine

    t0 = time.perf_counter()
    lines = [f"machine: {machine()}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"]
    for ct in args.ct:
        lines += measure(ct, args.surface, args.steps, args.repeats)
    lines.append(f"\n{time.perf_counter() - t0:.0f} s; load average after {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
