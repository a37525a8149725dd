"""MSC, the elastic engine, MSS and FEM timed on the same models and plans, with the accuracy against FEM."""

from __future__ import annotations

from pathlib import Path

from ..errors import SolverError
from ..pipeline import build_model
from ..plan import preset
from ..reference.compare import LABELS, compare
from .machine import machine

__all__ = ["PAPER_SKIN_FACES", "benchmark_suite", "default_models", "format_suite", "vhf_path"]


#: skin triangles of the phantom model that give the paper's face size (about 8100 nodes
#: and 21000 springs against the paper's 7884 and 19724)
PAPER_SKIN_FACES = 16000


def vhf_path() -> Path | None:
    """``vhf_head_ct.nrrd``: ``$CRANIOSIM_VHF``, else ``shared/data`` beside the checkout.

    Returns
    -------
    Path or None
        None when the file is not found.
    """
    import os

    env = os.environ.get("CRANIOSIM_VHF")
    if env:
        return Path(env) if Path(env).exists() else None
    here = Path(__file__).resolve()
    for up in here.parents:
        cand = up / "shared" / "data" / "vhf_head_ct.nrrd"
        if cand.exists():
            return cand
    return None


def default_models(names=("phantom", "vhf")) -> dict:
    """The benchmark models.

    Parameters
    ----------
    names : tuple of str
        ``phantom`` (the built-in head at the paper's face size) and ``vhf`` (the model of
        ``vhf_head_ct.nrrd`` with default options; left out when the file is not found).

    Returns
    -------
    dict of str to TissueModel
        Build times in each model's ``info["timing_s"]``.

    Raises
    ------
    SolverError
        For an unknown name.
    """
    models = {}
    for name in names:
        if name == "phantom":
            from ..phantom import make_phantom

            models[name] = build_model(make_phantom().volume, skin_faces=PAPER_SKIN_FACES)
        elif name == "vhf":
            path = vhf_path()
            if path is None:
                continue
            from ..volume import load_ct

            models[name] = build_model(load_ct(path))
        else:
            raise SolverError(f"benchmark: unknown model {name!r} (phantom, vhf)")
    return models


def benchmark_suite(
    models=None,
    plans=None,
    *,
    methods: tuple[str, ...] = ("msc", "elastic", "mss", "mss_shear", "fem"),
    reference: str = "fem",
    msc_repeats: int = 7,
    repeats: int = 3,
    element: str | None = None,
) -> list[dict]:
    """Time MSC, the elastic engine, MSS and FEM on the same models and plans, with the accuracy against FEM.

    ``models``: a mapping name -> TissueModel (or (name, model) pairs; default
    :func:`default_models`); ``plans``: Plans (default: a 6 mm mandibular setback). Returns one row per (model, plan) with
    ``model, plan, nodes, springs, prisms, tets``, per method ``<m>_s`` (MSC and the
    elastic engine: median of ``msc_repeats`` warm solves), ``elastic_prepare_s`` (the
    elastic engine's stiffness assembly and factorisation), ``mss_iterations``, ``<m>_over_msc`` time ratios,
    ``<m>_spread`` (the slowest of the ``repeats`` over the fastest, wall clock),
    ``<m>_cpu_spread`` (the same of the process CPU seconds of each run's call: the
    repeatability of the solver's own work; on a shared machine a run that other
    programs keep off the cores for a while is slower by the wall clock but not in CPU
    time, so one such run of three decides the wall-clock spread, not the CPU one) and
    the skin error of each non-reference method against the reference:
    ``<m>_mean_mm, <m>_p95_mm, <m>_max_mm, <m>_within_1mm, <m>_within_2mm``.
    Every time is the median of ``repeats`` comparisons, run with the BLAS / OpenMP
    thread pools limited to one thread (threadpoolctl), so that the solvers do not fight
    other programs for the cores and the times repeat, after one comparison per model
    that is not counted (``<m>_first_s``: its time): a process's first solve pays once for
    what no later one does (the solvers' imports, the allocator's first pages; the
    phantom's FEM 1.42 s the first time and 0.73-0.83 s in the four after it, measured
    2026-12-17 with the ``esbbar`` element), which is not the repeatability the spread measures;
    and with the C heap kept (:func:`craniosim.heap.kept_heap`, as the build and
    :func:`craniosim.reference.fem.solve_fem` keep it), so that one solver's freed pages
    serve the next instead of being returned and faulted in again (the phantom's FEM,
    three suites of 3 each: slowest / fastest 1.11-1.46x with only the FEM's own heap kept,
    1.04-1.09x with the suite's, 1.07-2.48x with neither).

    Parameters
    ----------
    models : mapping or sequence of (str, TissueModel), optional
        The models (default :func:`default_models`).
    plans : sequence of Plan, optional
        The plans (default a 6 mm mandibular setback).
    methods : tuple of str, optional
        The methods timed.
    reference : str, optional
        The method the others' errors are measured against.
    msc_repeats : int, optional
        Warm solves timed for MSC and the elastic engine.
    repeats : int, optional
        Comparisons each time is the median of.
    element : str or None, optional
        The element of the elastic engine and the linear FEM
        (:func:`craniosim.reference.compare.compare_bc`; None: the default).

    Returns
    -------
    list of dict
        One row per (model, plan), with the keys above.
    """
    from threadpoolctl import threadpool_limits

    from ..heap import kept_heap

    with threadpool_limits(limits=1), kept_heap():
        return _suite(models, plans, methods, reference, msc_repeats, repeats, element)


def _suite(models, plans, methods, reference, msc_repeats, repeats, element) -> list[dict]:
    import numpy as np

    if models is None:
        models = default_models()
    plans = [preset("setback", 6)] if plans is None else list(plans)
    items = list(models.items()) if hasattr(models, "items") else list(models)
    rows = []
    for name, model in items:
        # once per model, its first plan, not counted (docstring)
        first = compare(model, plans[0], reference=reference, methods=methods, msc_repeats=msc_repeats, element=element)
        for pi, plan in enumerate(plans):
            runs = [compare(model, plan, reference=reference, methods=methods, msc_repeats=msc_repeats,
                            element=element) for _ in range(max(1, repeats))]
            res = runs[-1]
            times = {m: [r.methods[m]["time_s"] for r in runs] for m in res.methods}
            cpu = {m: [r.methods[m].get("cpu_s", 0.0) for r in runs] for m in res.methods}
            median_s = {m: float(np.median(v)) for m, v in times.items()}
            row = {
                "model": name,
                "plan": getattr(plan, "name", str(plan)),
                "reference": LABELS.get(reference, reference),
                "nodes": res.info["nodes"],
                "springs": res.info["springs"],
                "prisms": res.info["prisms"],
                "tets": res.methods.get(reference, {}).get("n_tets"),
                "max_bone_move_mm": res.info["max_bone_move_mm"],
            }
            build = getattr(model, "info", {}).get("timing_s", {}).get("total")
            if build is not None:
                row["model_build_s"] = float(build)
            row["repeats"] = max(1, repeats)
            t_msc = median_s.get("msc")
            for m, r in res.methods.items():
                row[f"{m}_s"] = median_s[m]
                if pi == 0 and m in first.methods:
                    row[f"{m}_first_s"] = float(first.methods[m]["time_s"])
                if min(times[m]) > 0:
                    row[f"{m}_spread"] = max(times[m]) / min(times[m])  # slowest / fastest repeat
                if min(cpu[m]) > 0:
                    row[f"{m}_cpu_spread"] = max(cpu[m]) / min(cpu[m])
                if t_msc and m != "msc":
                    row[f"{m}_over_msc"] = median_s[m] / t_msc
                if m == "elastic":
                    row["elastic_prepare_s"] = r["prepare_s"]
                if m.startswith("mss"):
                    row[f"{m}_iterations"] = r["iterations"]
                    row[f"{m}_converged"] = r["converged"]
                if m.startswith("fem"):
                    row[f"{m}_iterations"] = r["iterations"]
                e = r["errors"]
                if e is not None:
                    o = e["overall"]
                    for k in ("mean", "p95", "max"):
                        row[f"{m}_{k}_mm"] = o[k]
                    row[f"{m}_within_1mm"] = o["within_1mm"]
                    row[f"{m}_within_2mm"] = o["within_2mm"]
            rows.append(row)
    return rows


def format_suite(rows: list[dict]) -> str:
    """:func:`benchmark_suite` rows as two plain-text tables.

    Parameters
    ----------
    rows : list of dict
        As :func:`benchmark_suite` returns them.

    Returns
    -------
    str
        Times (and ratios to MSC), then the skin accuracy against the FEM reference (mm),
        with the machine.
    """
    order = ("msc", "elastic", "mss", "mss_shear", "fem", "fem_nh")
    present = [m for m in order if any(f"{m}_s" in r for r in rows)]
    short = {"msc": "MSC", "elastic": "Elast", "mss": "MSS", "mss_shear": "MSS+sh", "fem": "FEM", "fem_nh": "FEM-NH"}
    prep = any("elastic_prepare_s" in r for r in rows)
    head = f"{'model':<10}{'plan':<26}{'nodes':>6}{'springs':>8}{'tets':>7}"
    head += "".join(f"{short[m] + ' s':>10}" for m in present)
    head += f"{'Elast prep s':>13}" if prep else ""
    head += "".join(f"{short[m] + '/MSC':>11}" for m in present if m != "msc")
    lines = [head]
    nan = float("nan")
    for r in rows:
        line = f"{r['model'][:9]:<10}{r['plan'][:25]:<26}{r['nodes']:>6d}{r['springs']:>8d}{(r['tets'] or 0):>7d}"
        line += "".join(f"{r.get(f'{m}_s', nan):>10.4f}" for m in present)
        line += f"{r.get('elastic_prepare_s', nan):>13.3f}" if prep else ""
        line += "".join(f"{r.get(f'{m}_over_msc', nan):>11.1f}" for m in present if m != "msc")
        lines.append(line)
    lines.append("")
    lines.append(f"{'model':<10}{'plan':<26}{'method':<8}{'mean mm':>8}{'p95 mm':>8}{'max mm':>8}{'<1mm':>7}{'<2mm':>7}")
    for r in rows:
        for m in present:
            if f"{m}_mean_mm" in r:
                lines.append(
                    f"{r['model'][:9]:<10}{r['plan'][:25]:<26}{short[m]:<8}{r[f'{m}_mean_mm']:>8.2f}{r[f'{m}_p95_mm']:>8.2f}"
                    f"{r[f'{m}_max_mm']:>8.2f}{100 * r[f'{m}_within_1mm']:>6.0f}%{100 * r[f'{m}_within_2mm']:>6.0f}%"
                )
    import os

    reps = rows[0].get("repeats", 1) if rows else 1
    refs = [m for m in present if m not in ("msc", "elastic")]  # the reference solvers (the elastic
    # engine's first run of a model factorises, the later ones reuse it: not a repeat)
    spread = [r[f"{m}_spread"] for r in rows for m in refs if f"{m}_spread" in r]
    cpu = [r[f"{m}_cpu_spread"] for r in rows for m in refs if f"{m}_cpu_spread" in r]
    if spread:
        lines.append(f"(slowest / fastest of the {reps} runs of each reference solve: {min(spread):.2f}-{max(spread):.2f}x"
                     + (f" wall clock, {min(cpu):.2f}-{max(cpu):.2f}x CPU time)" if cpu else ")"))
    firsts = [f"{r['model']} {short.get(m, m)} {r[f'{m}_first_s']:.2f} s" for r in rows for m in refs if f"{m}_first_s" in r]
    if firsts:
        lines.append(f"(each model's first comparison, not counted: {', '.join(firsts)})")
    lines.append(f"(errors against {rows[0].get('reference', 'FEM') if rows else 'FEM'}; times: medians of {reps} runs, "
                 f"BLAS threads pinned to 1; machine: {machine()}; load average "
                 f"{' '.join(f'{x:.2f}' for x in os.getloadavg())})")
    return "\n".join(lines)
