"""MSC against the physically based references on the same model and plan.

``compare(model, plan)`` derives the boundary conditions once
(:func:`craniosim.surgery.surgery_setup`), solves them with the mass-spring
chain (MSC) or the real-time elastic engine (``engine="elastic"``,
:mod:`craniosim.engine`), the classic mass-spring system (MSS, :mod:`.mss`) and finite
elements (:mod:`.fem`), and measures every method's skin displacement against the FEM
reference (:func:`displacement_errors`), overall and per facial region.
``write_comparison`` writes ``comparison.json``, ``comparison.txt`` (the table) and
pictures of the MSC − FEM difference on the face.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SolverError
from ..output import atomic_dir, jsonable
from ..elastic import check_element
from ..engine import DEFAULT_ENGINE, engine_element, model_elastic, model_lattice, msc_solve_setup
from ..surgery import surgery_setup
from ..tissue import face_regions

__all__ = [
    "ComparisonResult",
    "compare",
    "compare_bc",
    "displacement_errors",
    "format_table",
    "write_comparison",
]

#: Error statistics reported per point set, in mm (``within_*`` are shares in [0, 1]).
METRICS = ("mean", "median", "p90", "p95", "max", "within_1mm", "within_2mm")


def _stats(err: np.ndarray, disp: np.ndarray) -> dict:
    if err.size == 0:
        return {"n": 0}
    return {
        "n": int(err.size),
        "mean": float(err.mean()),
        "median": float(np.median(err)),
        "p90": float(np.percentile(err, 90)),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
        "within_1mm": float(np.mean(err <= 1.0 + 1e-9)),
        "within_2mm": float(np.mean(err <= 2.0 + 1e-9)),
        "ref_mean_displacement": float(disp.mean()),
        "ref_max_displacement": float(disp.max()),
    }


def displacement_errors(
    pos: np.ndarray,
    ref: np.ndarray,
    rest: np.ndarray | None = None,
    regions: dict[str, np.ndarray] | None = None,
) -> dict:
    """Point-wise error ``|pos - ref|`` (mm) of predicted positions against a reference.

    ``pos``, ``ref`` (n, 3) predicted and reference positions of the same points (e.g.
    the skin nodes), ``rest`` (n, 3) their rest positions (for the reference
    displacement magnitude reported beside the errors; zero if omitted), ``regions``
    boolean (n,) masks by name. Returns ``{"overall": stats, name: stats, ...}`` with
    stats ``n, mean, median, p90, p95, max`` (mm), ``within_1mm``, ``within_2mm``
    (shares of points) and ``ref_mean_displacement``, ``ref_max_displacement`` (mm).

    Parameters
    ----------
    pos, ref : numpy.ndarray
        (n, 3) predicted and reference positions, mm.
    rest : numpy.ndarray, optional
        (n, 3) rest positions, mm.
    regions : dict of str to numpy.ndarray, optional
        Boolean (n,) masks by region name.

    Returns
    -------
    dict
        ``{"overall": stats, name: stats, ...}``.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    if pos.shape != ref.shape:
        raise SolverError(f"displacement_errors: {pos.shape[0]} points against {ref.shape[0]} reference points")
    err = np.linalg.norm(pos - ref, axis=1)
    disp = np.zeros(err.shape) if rest is None else np.linalg.norm(ref - np.asarray(rest, dtype=np.float64).reshape(-1, 3), axis=1)
    out = {"overall": _stats(err, disp)}
    for name, mask in (regions or {}).items():
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape[0] != err.shape[0]:
            raise SolverError(f"displacement_errors: region {name!r} mask has {m.shape[0]} entries, expected {err.shape[0]}")
        out[name] = _stats(err[m], disp[m])
    return out


@dataclass(eq=False)
class ComparisonResult:
    """MSC, MSS and FEM on one model and plan.

    reference: name of the reference method (``"fem"`` linear or ``"fem_nh"`` neo-Hookean).
    methods:   per method name ``{"time_s", "cpu_s", "iterations", "errors"}`` (errors
               against the reference from :func:`displacement_errors` over the skin nodes;
               the reference's own entry has ``errors`` None; ``cpu_s`` the process CPU
               seconds of the method's whole call, set-up and repeats included).
    positions: per method the (N, 3) solved node positions.
    skin_nodes:(V,) node indices of the skin; ``regions`` boolean (V,) masks over them.
    info:      model, plan and boundary-condition counts.
    """

    reference: str
    methods: dict
    positions: dict
    skin_nodes: np.ndarray
    rest: np.ndarray
    regions: dict
    info: dict = field(default_factory=dict)
    model: object = None

    def to_dict(self) -> dict:
        """JSON-serialisable summary (no arrays).

        Returns
        -------
        dict
            ``{"reference", "info", "methods"}``.
        """
        return {"reference": self.reference, "info": self.info, "methods": self.methods}


def _time_msc(lat, bc, repeats: int):
    res = msc_solve_setup(lat, bc)  # first: may load the kernel
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        res = msc_solve_setup(lat, bc)
        times.append(time.perf_counter() - t0)
    return res, float(np.median(times))


def _time_elastic(model, bc, repeats: int, element: str | None = None):
    t0 = time.perf_counter()
    eng = model_elastic(model, element)
    first = eng.solve_bc(bc)  # a new boundary pattern factorises once
    prepare = time.perf_counter() - t0 - first.info["solve_s"]
    times = []
    res = first
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        res = eng.solve_bc(bc)
        times.append(time.perf_counter() - t0)
    return res, float(np.median(times)), prepare


def _regions(model) -> dict:
    """Facial region masks over the skin nodes (``face_regions``), {} for a model without landmarks."""
    try:
        return {k: np.asarray(v, dtype=bool) for k, v in face_regions(model).items()}
    except Exception:  # noqa: BLE001 - regions are an optional breakdown (e.g. a synthetic model)
        return {}


def compare_bc(
    model,
    bc,
    *,
    reference: str = "fem",
    lattice=None,
    methods: tuple[str, ...] = ("msc", "mss", "mss_shear", "fem"),
    regions: dict | None = None,
    msc_repeats: int = 5,
    fem_kwargs: dict | None = None,
    mss_kwargs: dict | None = None,
    element: str | None = None,
) -> ComparisonResult:
    """Solve one set of boundary conditions with several methods and measure each against a reference.

    Parameters
    ----------
    model : TissueModel
        The model.
    bc : SurgerySetup
        Any object with ``driven``, ``targets``, ``constrained``.
    reference : str
        ``"fem"``, ``"fem_nh"`` or ``"mss"``.
    lattice : craniosim.msc.Lattice, optional
        The MSC lattice (default :func:`craniosim.simulate.model_lattice`).
    methods : tuple of str
        ``msc``, ``elastic`` (the real-time engine: ``time_s`` the median per-plan solve,
        ``prepare_s`` the stiffness and factorisation), ``mss`` (the model's springs), ``mss_shear`` (plus prism side-face
        diagonals), ``fem`` (linear), ``fem_nh`` (neo-Hookean).
    regions : dict of str to numpy.ndarray, optional
        (V,) masks over the skin nodes (default the facial regions).
    msc_repeats : int
        Timed MSC (and elastic) solves (median reported).
    fem_kwargs, mss_kwargs : dict, optional
        Options of the reference solvers.
    element : str or None
        The element of the elastic engine and of the linear FEM (the same one, so that
        they agree within 1e-6 mm; :data:`craniosim.elastic.ELEMENTS`, None: the
        default); ``fem_kwargs["element"]`` wins for the FEM. The neo-Hookean FEM has
        linear tetrahedra only.

    Returns
    -------
    ComparisonResult

    Raises
    ------
    SolverError
        For an unknown method, reference or element.
    """
    from .fem import solve_fem_model
    from .mss import solve_mss_model

    methods = tuple(dict.fromkeys(tuple(methods) + (reference,)))
    known = {"msc", "elastic", "mss", "mss_shear", "fem", "fem_nh"}
    bad = [m for m in methods if m not in known]
    if bad:
        raise SolverError(f"compare: unknown method {bad[0]!r} (known: {', '.join(sorted(known))})")
    if reference not in ("fem", "fem_nh", "mss"):
        raise SolverError(f"compare: reference must be fem, fem_nh or mss, got {reference!r}")
    element = check_element(element)
    positions: dict[str, np.ndarray] = {}
    rows: dict[str, dict] = {}
    for name in methods:
        c0 = time.process_time()
        if name == "msc":
            if lattice is None:
                lattice = model_lattice(model)
            res, t = _time_msc(lattice, bc, msc_repeats)
            positions[name] = res.positions
            rows[name] = {"time_s": t, "iterations": int(res.steps), "violated_springs": int(np.asarray(res.violated).size)}
        elif name == "elastic":
            res, t, prep = _time_elastic(model, bc, msc_repeats, element)
            positions[name] = res.positions
            rows[name] = {"time_s": t, "prepare_s": prep, "n_tets": int(model_elastic(model, element).info["n_tets"]),
                          "element": element}
        elif name in ("mss", "mss_shear"):
            r = solve_mss_model(model, bc, shear=name == "mss_shear", **(mss_kwargs or {}))
            positions[name] = r.positions
            rows[name] = {"time_s": r.time_s, "iterations": r.iterations, "residual_mm": r.residual_mm, "converged": r.converged}
        else:
            fk = dict(fem_kwargs or {})
            if name == "fem":
                fk.setdefault("element", element)
            r = solve_fem_model(model, bc, nonlinear=(name == "fem_nh"), **fk)
            positions[name] = r.positions
            rows[name] = {
                "time_s": r.time_s,
                "iterations": r.iterations,
                "n_tets": r.n_tets,
                **{k: v for k, v in r.info.items() if k in ("element", "load_steps", "n_tets_dropped", "n_tets_inverted", "assemble_s", "solve_s", "min_J")},
            }
        rows[name]["cpu_s"] = time.process_time() - c0
    skin = np.asarray(model.skin_nodes)
    rest = np.asarray(model.nodes)[skin]
    regs = _regions(model) if regions is None else regions
    ref = positions[reference][skin]
    t_ref = rows[reference]["time_s"]
    for name in methods:
        rows[name]["errors"] = None if name == reference else displacement_errors(positions[name][skin], ref, rest, regs)
        rows[name]["time_ratio_to_reference"] = rows[name]["time_s"] / t_ref if t_ref > 0 else None
    info = {
        "nodes": int(np.asarray(model.nodes).shape[0]),
        "springs": int(np.asarray(model.springs).shape[0]),
        "prisms": int(np.asarray(model.prisms).shape[0]),
        "skin_nodes": int(skin.size),
        "driven": int(np.asarray(bc.driven).size),
        "constrained": int(np.asarray(bc.constrained).size),
        "max_bone_move_mm": float(np.linalg.norm(np.asarray(bc.targets) - np.asarray(model.nodes)[np.asarray(bc.driven)], axis=1).max())
        if np.asarray(bc.driven).size
        else 0.0,
        "regions": {k: int(np.count_nonzero(v)) for k, v in regs.items()},
    }
    plan = getattr(bc, "plan", None)
    if plan is not None:
        info["plan"] = getattr(plan, "name", None)
    return ComparisonResult(reference, rows, positions, skin, rest, regs, info, model)


def compare(
    model,
    plan,
    *,
    nonlinear: bool = False,
    reference: str | None = None,
    force: bool = False,
    engine: str = DEFAULT_ENGINE,
    element: str | None = None,
    **kwargs,
) -> ComparisonResult:
    """An engine, MSS and FEM on a model under a plan (see :func:`compare_bc`).

    Parameters
    ----------
    model : TissueModel
        The model.
    plan : Plan
        The plan; its boundary conditions are :func:`craniosim.surgery.surgery_setup`'s.
    nonlinear : bool
        Use the hyperelastic FEM (``"fem_nh"``) as the reference (linear FEM is then solved
        and measured too).
    reference : str, optional
        Name the reference explicitly.
    force : bool
        Allow moves beyond the plan sanity bounds.
    engine : str
        The engine compared with the references (``"msc"`` or ``"elastic"``), unless
        ``methods`` is given.
    element : str or None
        The elastic engine's element, which the linear FEM uses too (:func:`compare_bc`);
        not with ``engine="msc"``.
    **kwargs
        Passed to :func:`compare_bc`.

    Returns
    -------
    ComparisonResult
    """
    if reference is None:
        reference = "fem_nh" if nonlinear else "fem"
    engine_element(engine, element)
    kwargs.setdefault("methods", (engine, "mss", "mss_shear", "fem"))
    bc = surgery_setup(model, plan, force=force)
    return compare_bc(model, bc, reference=reference, element=element, **kwargs)


LABELS = {"msc": "MSC", "elastic": "elastic engine", "mss": "MSS", "mss_shear": "MSS + shear", "fem": "FEM linear", "fem_nh": "FEM neo-Hookean"}


def format_table(result: ComparisonResult) -> str:
    """A plain-text table of a comparison.

    Parameters
    ----------
    result : ComparisonResult
        The comparison.

    Returns
    -------
    str
        Per method its time and skin error against the reference, then the per-region
        errors of each method (mm).
    """
    ref = LABELS.get(result.reference, result.reference)
    lines = [
        f"skin displacement error against {ref} (mm; within = share of {result.skin_nodes.size} skin nodes)",
        f"{'method':<16}{'time s':>9}{'x ref':>8}{'mean':>7}{'median':>7}{'p90':>7}{'p95':>7}{'max':>7}{'<1mm':>7}{'<2mm':>7}",
    ]
    elements = [f"{LABELS.get(n, n)} {r['element']}" for n, r in result.methods.items() if r.get("element")]
    if elements:
        lines.insert(1, "element: " + ", ".join(elements))
    for name, row in result.methods.items():
        ratio = row.get("time_ratio_to_reference")
        head = f"{LABELS.get(name, name):<16}{row['time_s']:>9.4f}{(ratio if ratio is not None else float('nan')):>8.3f}"
        e = row["errors"]
        if e is None:
            lines.append(head + "   (reference)")
            continue
        o = e["overall"]
        lines.append(
            head
            + "".join(f"{o[k]:>7.2f}" for k in ("mean", "median", "p90", "p95", "max"))
            + f"{100 * o['within_1mm']:>6.0f}%{100 * o['within_2mm']:>6.0f}%"
        )
    if result.regions:
        lines.append("")
        lines.append(f"{'region':<12}{'method':<16}{'n':>6}{'mean':>7}{'p95':>7}{'max':>7}{'<1mm':>7}{'ref disp':>10}")
        for region in result.regions:
            for name, row in result.methods.items():
                e = row["errors"]
                if e is None or region not in e or e[region].get("n", 0) == 0:
                    continue
                s = e[region]
                lines.append(
                    f"{region:<12}{LABELS.get(name, name):<16}{s['n']:>6d}{s['mean']:>7.2f}{s['p95']:>7.2f}{s['max']:>7.2f}"
                    f"{100 * s['within_1mm']:>6.0f}%{s['ref_mean_displacement']:>10.2f}"
                )
    return "\n".join(lines)


def render_difference(result: ComparisonResult, path, *, method: str = "msc", view: str = "front", size=(800, 800)) -> Path:
    """Colour map of ``|method - reference|`` on the skin at the reference's positions.

    Parameters
    ----------
    result : ComparisonResult
        The comparison (with its model).
    path : str or Path
        The PNG to write.
    method : str
        The method compared.
    view : str
        ``"front"`` or ``"profile"``.
    size : tuple of int
        Picture size in pixels.

    Returns
    -------
    Path
        ``path``.
    """
    import pyvista as pv

    model = result.model
    pv.OFF_SCREEN = True
    pv.global_theme.multi_samples = 0
    err = np.linalg.norm(result.positions[method][result.skin_nodes] - result.positions[result.reference][result.skin_nodes], axis=1)
    skin = model.skin
    verts = np.asarray(skin.vertices, dtype=np.float64).copy()
    verts[np.asarray(model.region_vertices)] = result.positions[result.reference][result.skin_nodes]
    scal = np.full(verts.shape[0], np.nan)
    scal[np.asarray(model.region_vertices)] = err
    faces = np.asarray(skin.faces, dtype=np.int64)
    poly = pv.PolyData(verts, np.c_[np.full(faces.shape[0], 3), faces].ravel())
    short = {"msc": "MSC", "elastic": "elastic", "mss": "MSS", "mss_shear": "MSS+shear", "fem": "FEM", "fem_nh": "FEM-NH"}
    title = f"{short.get(method, method)} - {short.get(result.reference, result.reference)} distance (mm)"
    poly.point_data["difference"] = scal
    top = float(np.nanmax(scal)) if np.isfinite(scal).any() and np.nanmax(scal) > 0 else 1.0
    p = pv.Plotter(off_screen=True, window_size=list(size))
    p.set_background("white")
    p.add_mesh(
        poly,
        scalars="difference",
        cmap="plasma",
        clim=(0.0, top),
        nan_color=(0.8, 0.8, 0.8),
        smooth_shading=True,
        scalar_bar_args={"title": title, "vertical": False, "position_x": 0.2, "position_y": 0.03, "width": 0.6,
                         "height": 0.07, "color": "black", "fmt": "%.1f", "n_labels": 5, "title_font_size": 20,
                         "label_font_size": 16},
    )
    p.add_text(f"{LABELS.get(method, method)} vs {LABELS.get(result.reference, result.reference)} ({view})",
               position="upper_left", font_size=12, color="black")
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    d = np.array([0.0, -1.0, 0.0]) if view == "front" else np.array([-1.0, 0.0, 0.0])  # LPS: anterior is -y
    p.camera_position = [tuple(centre + 3.2 * radius * d), tuple(centre), (0.0, 0.0, 1.0)]
    p.camera.view_angle = 30.0
    p.reset_camera_clipping_range()
    p.render()
    path = Path(path)
    p.screenshot(str(path))
    p.close()
    return path


def write_comparison(result: ComparisonResult, out_dir, *, pictures: bool = True) -> dict[str, Path]:
    """Write ``comparison.json``, ``comparison.txt`` and the difference pictures, atomically.

    Parameters
    ----------
    result : ComparisonResult
        The comparison.
    out_dir : str or Path
        Output folder.
    pictures : bool
        Render the engine's (MSC's, else the elastic engine's) difference to the reference
        from the front and in profile.

    Returns
    -------
    dict of str to Path
        The files written by name.
    """
    written = {}
    with atomic_dir(out_dir) as tmp:
        (tmp / "comparison.json").write_text(json.dumps(jsonable(result.to_dict()), indent=2))
        (tmp / "comparison.txt").write_text(format_table(result) + "\n")
        names = ["comparison.json", "comparison.txt"]
        shown = next((m for m in ("msc", "elastic") if m in result.positions and m != result.reference), None)
        if pictures and shown is not None and result.model is not None:
            for view in ("front", "profile"):
                name = f"{shown}_minus_{result.reference}_{view}.png"
                render_difference(result, tmp / name, method=shown, view=view)
                names.append(name)
    for n in names:
        written[n] = Path(out_dir) / n
    return written
