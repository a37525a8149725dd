"""Calibrate MSC's per-layer materials against the clinic, the FEM reference, or both.

An optimiser searches the MSC parameters of every tissue layer (by default ``alpha``,
``beta`` and ``d_max``; the limits and the elastic constants stay) that minimise one of
three objectives over the *training* plans; the *held-out* plans, not used in the fit,
measure the result.

Targets
-------
``"fem"``
    The mean skin-node error ``|x_MSC - x_ref|`` (mm), averaged over the training plans.
    The reference is linear elasticity on the model's prisms (solved by the ``elastic``
    engine of :mod:`craniosim.engine`, which equals :func:`craniosim.reference.fem.solve_fem_model`
    within 1e-6 mm and is factorised once) or, with ``reference="fem_nh"``, the
    neo-Hookean FEM.
``"clinic"``
    The clinical validation of :func:`craniosim.validate.validate` on the training plans
    (soft/hard landmark movement ratios against their published ranges,
    ``craniosim/data/clinical_ratios.yaml``): the sum over the measurable ratios of the
    distance outside the range (0 inside it; a ratio the scan cannot measure, see
    :attr:`craniosim.validate.ValidationRow.measurable`, is left out), plus :data:`STILL_WEIGHT` (10 per mm) times the
    excess of the forehead (largest skin-node movement of the forehead region) over
    :data:`FOREHEAD_MM` (0.2 mm) and of the nose tip (the pronasale) over
    :data:`NOSE_TIP_MM` (0.3 mm) in a 6 mm BSSO setback (a mandible move must leave the
    upper face still).
``"both"``
    ``clinic + fem_weight * fem`` (default :data:`FEM_WEIGHT` = 1 per mm: a 0.1 mm lower
    mean skin error is worth 0.1 of a ratio's distance outside its range).

Split
-----
:func:`default_split`: the standard plans of ``craniosim validate``, training on each
operation once at its middle size (BSSO setback and advancement 6 mm, Le Fort I
advancement 6 mm, Le Fort I impaction 3 mm, genioplasty 5 mm), holding out the other sizes
(BSSO setback and advancement 3 and 10 mm, Le Fort I advancement 3 mm) and the
bimaxillary plan (Le Fort I advancement 4 mm + BSSO setback 4 mm: a combination not
trained on). The same split serves every target, so their scores compare.

Optimiser
---------
Each evaluation is one MSC solve (the compiled kernel, milliseconds) per training plan and,
for the clinic, :func:`craniosim.validate.validate` on plans whose setups and landmark
measuring were found once (:func:`craniosim.validate.prepare_validation`): about 30 ms
per material set on the phantom. The search: (1) a coarse grid over the parameters
shared by all layers (:data:`GRID`, 125 sets for alpha, beta, d_max); (2) a grid over each
layer's own ``alpha`` (:data:`ALPHA_GRID`, 5 per layer) at the best shared ``beta`` and
``d_max``; (3) a bounded Nelder-Mead search (:func:`scipy.optimize.minimize`, parameters
scaled to [0, 1], a first simplex spanning a tenth of every range), run twice from the best
point found (the restart escapes a collapsed simplex), at most ``max_evals`` evaluations in
all. Nelder-Mead needs no gradient, which the clinic objective (piecewise linear, flat
inside the ranges) lacks; on it Powell's line searches stalled at the grid point (phantom,
clinic: 0.627 after Powell, 0.529 after Nelder-Mead from the same point).

Reported for the starting materials and the fit, on the training and held-out plans:
the objective, the ratios inside their ranges, the forehead and nose tip in the 6 mm
setback, MSC against the elastic engine (mean and p90 of the skin-node distance, per
plan: the agreement the defaults are held to is 0.5 mm / 1 mm), springs left beyond their
limits and prisms inverted away from the osteotomy. The parameters are written in the
format of :func:`craniosim.tissue.write_materials` with these numbers as its
``"measured"`` block (``build``, ``simulate`` and ``validate`` read the file).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SolverError
from ..output import atomic_dir, atomic_file
from ..engine import msc_solve_setup
from ..simulate import model_lattice
from ..surgery import surgery_setup
from ..tissue import write_materials
from .compare import LABELS

__all__ = ["BOUNDS", "TARGETS", "CalibrationResult", "MaterialScorer", "calibrate", "calibrate_bc", "default_plans",
           "default_split", "format_calibration", "measured_block", "msc_errors", "plan_entry", "score_materials",
           "write_calibration"]

#: Search bounds of each MSC parameter (inside :data:`craniosim.tissue.materials.MATERIAL_RANGES`, so
#: every fit can be written and read back: ``d_max`` > 0; 0.01 lets a spring deform by 1 % at most).
BOUNDS = {
    "alpha": (0.0, 1.0),
    "beta": (0.05, 20.0),
    "d_max": (0.01, 1.0),
    "s_max": (0.01, 1.0),
    "c_max": (0.01, 0.9),
}
#: Coarse grid values of each parameter (shared by all layers) before the local search.
GRID = {
    "alpha": (0.1, 0.3, 0.5, 0.7, 0.9),
    "beta": (0.5, 1.5, 3.0, 6.0, 12.0),
    "d_max": (0.1, 0.2, 0.3, 0.5, 0.8),
    "s_max": (0.1, 0.3, 0.6),
    "c_max": (0.1, 0.3, 0.6),
}


@dataclass(eq=False)
class CalibrationResult:
    """Fitted MSC materials and what they achieve.

    materials:    layer name -> craniosim.tissue.Material (fitted; E, nu unchanged).
    initial:      layer name -> the model's materials before calibration.
    errors:       {"initial": {"train", "test"}, "calibrated": {"train", "test"}}: mean
                  skin error (mm) against the FEM reference, averaged over the plans (None
                  where no plans).
    per_plan:     per plan: name, set (train/test), initial and calibrated mean / p95 / max.
    evaluations:  objective evaluations (each one MSC solve per training plan).
    time_s:       {"fem": reference solves, "search": optimisation, ...}.
    target:       "fem", "clinic" or "both".
    scores:       {"initial": {"train", "test"}, "calibrated": {...}}: the target's objective.
    measured:     {"initial": ..., "calibrated": ...}: :meth:`MaterialScorer.measure` (plan fits).
    split:        {"train": [plan names], "test": [plan names]}.
    """

    materials: dict
    initial: dict
    errors: dict
    per_plan: list
    evaluations: int
    time_s: dict
    params: tuple
    reference: str
    info: dict = field(default_factory=dict)
    target: str = "fem"
    scores: dict = field(default_factory=dict)
    measured: dict = field(default_factory=dict)
    split: dict = field(default_factory=dict)

    def improved(self) -> bool:
        """Whether the calibrated parameters lower the training objective.

        Returns
        -------
        bool
            True when the calibrated training objective (the FEM error for ``fem``) is below
            the initial one.
        """
        if self.scores:
            return self.scores["calibrated"]["train"] < self.scores["initial"]["train"]
        return self.errors["calibrated"]["train"] < self.errors["initial"]["train"]

    def to_dict(self) -> dict:
        """JSON-serialisable form of the calibration (what the calibration report holds).

        Returns
        -------
        dict
            Target, reference, parameters, scores, errors (mm), whether improved,
            evaluations, time, fitted and initial materials, per-plan errors, split,
            measurements and info.
        """
        from ..output import jsonable

        return _nan_to_none(jsonable({
            "target": self.target,
            "reference": self.reference,
            "params": list(self.params),
            "scores": self.scores,
            "errors_mm": self.errors,
            "improved": self.improved(),
            "evaluations": self.evaluations,
            "time_s": self.time_s,
            "materials": {k: dataclasses.asdict(v) for k, v in self.materials.items()},
            "initial_materials": {k: dataclasses.asdict(v) for k, v in self.initial.items()},
            "split": self.split,
            "per_plan": self.per_plan,
            "measured": self.measured,
            "info": self.info,
        }))


def _nan_to_none(obj):
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _plan_name(bc, i: int) -> str:
    plan = getattr(bc, "plan", None)
    name = getattr(plan, "name", None) if plan is not None else None
    return str(name) if name else f"plan{i}"


def calibrate_bc(
    model,
    train_bcs: list,
    test_bcs: list = (),
    *,
    params: tuple[str, ...] = ("alpha", "beta", "d_max"),
    reference: str = "fem",
    references: list | None = None,
    lattice=None,
    max_evals: int = 600,
    grid: bool = True,
    fem_kwargs: dict | None = None,
) -> CalibrationResult:
    """Fit MSC parameters per layer to FEM on boundary conditions.

    Parameters
    ----------
    model : TissueModel
        The model.
    train_bcs, test_bcs : list
        Objects with ``driven``, ``targets``, ``constrained`` (e.g. :class:`SurgerySetup`).
    params : tuple of str
        Parameters fitted per layer (of ``alpha, beta, d_max, s_max, c_max``).
    reference : str
        ``"fem"`` (linear) or ``"fem_nh"`` (neo-Hookean).
    references : list of numpy.ndarray, optional
        (N, 3) reference positions of train + test in order (skips the FEM solves).
    lattice : craniosim.msc.Lattice, optional
        The MSC lattice (default :func:`craniosim.simulate.model_lattice`).
    max_evals : int
        Bound on the objective evaluations of the local search.
    grid : bool
        Start from the best point of a coarse grid.
    fem_kwargs : dict, optional
        Options of the FEM solver.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    SolverError
        For unknown parameters, no training plan or an unknown reference.
    """
    from .fem import solve_fem_model

    params = tuple(params)
    bad = [p for p in params if p not in BOUNDS]
    if bad or not params:
        raise SolverError(f"calibrate: unknown parameter {bad[0] if bad else '(none)'!r} (known: {', '.join(BOUNDS)})")
    train_bcs, test_bcs = list(train_bcs), list(test_bcs)
    if not train_bcs:
        raise SolverError("calibrate: need at least one training plan")
    all_bcs = train_bcs + test_bcs
    skin = np.asarray(model.skin_nodes)

    t0 = time.perf_counter()
    if references is None:
        if reference not in ("fem", "fem_nh"):
            raise SolverError(f"calibrate: reference must be fem or fem_nh, got {reference!r}")
        references = [solve_fem_model(model, bc, nonlinear=reference == "fem_nh", **(fem_kwargs or {})).positions for bc in all_bcs]
    refs = [np.asarray(r, dtype=np.float64)[skin] for r in references]
    t_fem = time.perf_counter() - t0

    if lattice is None:
        lattice = model_lattice(model)
    layer_of_spring = np.asarray(model.spring_layer, dtype=np.int64)
    layers = list(model.layers)
    n_layers = len(layers)
    init = np.array([[getattr(l.material, p) for p in params] for l in layers], dtype=np.float64)  # (L, P)
    lo = np.array([BOUNDS[p][0] for p in params])
    hi = np.array([BOUNDS[p][1] for p in params])
    counter = {"n": 0}

    def lattice_for(table: np.ndarray):
        per = table[layer_of_spring]  # (M, P)
        return lattice.with_materials(**{p: np.ascontiguousarray(per[:, j]) for j, p in enumerate(params)})

    def errors(table: np.ndarray, bcs, rfs) -> list[np.ndarray]:
        lat = lattice_for(table)
        out = []
        for bc, r in zip(bcs, rfs):
            res = msc_solve_setup(lat, bc)
            out.append(np.linalg.norm(res.positions[skin] - r, axis=1))
        return out

    ntr = len(train_bcs)

    def objective(table: np.ndarray) -> float:
        counter["n"] += 1
        table = np.clip(table, lo, hi)
        try:
            errs = errors(table, train_bcs, refs[:ntr])
        except SolverError:
            return 1e9
        return float(np.mean([e.mean() for e in errs]))

    t1 = time.perf_counter()
    best_table, _, stages = _search(objective, init, lo, hi, params, grid=grid, max_evals=max_evals)
    t_search = time.perf_counter() - t1

    materials = {
        l.name: dataclasses.replace(l.material, **{p: float(best_table[i, j]) for j, p in enumerate(params)})
        for i, l in enumerate(layers)
    }
    initial = {l.name: l.material for l in layers}
    e_init = errors(init, all_bcs, refs)
    e_cal = errors(best_table, all_bcs, refs)
    per_plan = []
    for i, (ei, ec) in enumerate(zip(e_init, e_cal)):
        per_plan.append(
            {
                "plan": _plan_name(all_bcs[i], i),
                "set": "train" if i < ntr else "test",
                "initial": {"mean": float(ei.mean()), "p95": float(np.percentile(ei, 95)), "max": float(ei.max())},
                "calibrated": {"mean": float(ec.mean()), "p95": float(np.percentile(ec, 95)), "max": float(ec.max())},
            }
        )

    def avg(errs, sl):
        sel = errs[sl]
        return float(np.mean([e.mean() for e in sel])) if sel else None

    errs = {
        "initial": {"train": avg(e_init, slice(0, ntr)), "test": avg(e_init, slice(ntr, None))},
        "calibrated": {"train": avg(e_cal, slice(0, ntr)), "test": avg(e_cal, slice(ntr, None))},
    }
    return CalibrationResult(
        materials=materials,
        initial=initial,
        errors=errs,
        per_plan=per_plan,
        evaluations=counter["n"],
        time_s={"fem": t_fem, "search": t_search},
        params=params,
        reference=reference,
        info={"optimizer": ("shared grid + per-layer alpha grid + " if grid else "") + "bounded Nelder-Mead (scipy, twice)",
              "objective": "mean skin error (mm), mean over training plans", "stages": stages},
    )


#: Upper-face stillness limits in a 6 mm BSSO setback (mm): forehead region, nose tip.
FOREHEAD_MM = 0.2
NOSE_TIP_MM = 0.3
#: The plan the stillness is measured in: (operation, amount in mm).
STILL_PLAN = ("bsso_setback", 6.0)
#: Clinic objective: weight of each mm of forehead or nose-tip movement beyond its limit.
STILL_WEIGHT = 10.0
#: ``both``: weight of each mm of mean skin error against the FEM reference.
FEM_WEIGHT = 1.0
#: Agreement with the elastic engine the defaults are held to (mean, p90 of the skin error, mm).
AGREE_MEAN_MM = 0.5
AGREE_P90_MM = 1.0
#: The targets.
TARGETS = ("fem", "clinic", "both")
#: Nelder-Mead: the first simplex spans this share of every parameter's range.
SIMPLEX_STEP = 0.1
#: Grid of each layer's own alpha, at the best shared beta and d_max.
ALPHA_GRID = (0.0, 0.2, 0.4, 0.6, 0.8)
#: The training plans of :func:`default_split`: (operation, amount in mm) of the standard plans.
TRAIN_SPLIT = (("bsso_setback", 6.0), ("bsso_advancement", 6.0), ("lefort1_advancement", 6.0),
               ("lefort1_impaction", 3.0), ("genioplasty_advancement", 5.0))


def default_split() -> tuple[list, list]:
    """The training and held-out plans: the standard plans of ``craniosim validate`` split by :data:`TRAIN_SPLIT`.

    Returns
    -------
    tuple of list of (operation, amount, Plan)
        Training plans (each operation once, at its middle size) and held-out plans (the
        other sizes and the bimaxillary plan).

    Examples
    --------
    >>> train, test = default_split()
    >>> [p.name for _, _, p in train][:2], [p.name for _, _, p in test][-1]
    (['BSSO setback 6 mm', 'BSSO advancement 6 mm'], 'bimaxillary: Le Fort I advancement 4 mm + BSSO setback 4 mm')
    """
    from ..validate import standard_plans

    keys = set(TRAIN_SPLIT)
    plans = standard_plans()
    return [e for e in plans if (e[0], e[1]) in keys], [e for e in plans if (e[0], e[1]) not in keys]


def default_plans() -> tuple[list, list]:
    """The plans of :func:`default_split` without their operations.

    Returns
    -------
    tuple of list of Plan

    Examples
    --------
    >>> [len(p) for p in default_plans()]
    [5, 6]
    """
    train, test = default_split()
    return [p for _, _, p in train], [p for _, _, p in test]


def plan_entry(name: str, amount: float | None = None):
    """A preset as a calibration plan: (operation of the ratio table or None, amount, Plan).

    The presets of the standard plans (``setback``, ``advancement``, ``lefort1``,
    ``lefort1_impaction``, ``genioplasty``, ``bimaxillary``) carry their operation, so the
    clinic target measures their ratios; other presets (``mouth_opening``...) count for the
    FEM target only.

    Parameters
    ----------
    name : str
        A preset (:data:`craniosim.plan.PRESETS`).
    amount : float, optional
        Its size (mm or degrees; None: the preset's default).

    Returns
    -------
    tuple
        ``(operation or None, amount, Plan)``.

    Raises
    ------
    PlanError
        For an unknown preset or a bad amount.

    Examples
    --------
    >>> plan_entry("setback", 3)[:2], plan_entry("mouth_opening", 10)[0]
    (('bsso_setback', 3.0), None)
    """
    from ..plan import preset
    from ..validate import STANDARD_PLANS

    ops = {p: op for op, p, _, _ in STANDARD_PLANS}
    params = next((kw for _, p, _, kw in STANDARD_PLANS if p == name), {})
    plan = preset(name, amount, **params)
    return ops.get(name), (None if amount is None else float(amount)), plan


def _as_entries(plans) -> list:
    out = []
    for p in plans:
        if isinstance(p, tuple):
            out.append(p)
        else:
            out.append((None, None, p))
    return out


def _still_key(entry) -> bool:
    return (entry[0], entry[1]) == STILL_PLAN


class MaterialScorer:
    """Measures MSC materials of one model on training and held-out plans (the calibration's objective).

    Everything that does not depend on the materials is found once: the plans' setups,
    the landmark measuring of the clinical validation, the FEM reference and the elastic
    engine's answer, the prisms each osteotomy tears. Then :meth:`objective` costs one MSC
    solve per training plan.

    Parameters
    ----------
    model : TissueModel
        The model (with cephalometric landmarks for the ``clinic`` and ``both`` targets).
    train, test : list
        Plans: :class:`craniosim.plan.Plan` or ``(operation, amount, Plan)`` as
        :func:`plan_entry` gives (the operation names the ratios of the validation table).
    target : str
        ``"fem"``, ``"clinic"`` or ``"both"`` (see the module notes).
    params : tuple of str
        Parameters per layer (of ``alpha, beta, d_max, s_max, c_max``).
    reference : str
        ``"fem"`` (linear, through the elastic engine) or ``"fem_nh"`` (neo-Hookean).
    fem_weight : float
        Weight of the FEM term in ``both`` (per mm).
    force : bool
        Allow moves beyond the plan sanity bounds.
    ratios : dict, optional
        The ratio table (:func:`craniosim.cephalometry.load_clinical_ratios`; default the shipped one).
    element : str or None
        The element of the elastic engine that solves the linear FEM reference
        (:data:`craniosim.elastic.ELEMENTS`; None: the default).

    Raises
    ------
    SolverError
        For an unknown target, reference, parameter or element, or no training plan.
    ModelError
        For the clinic target on a model without cephalometric landmarks.
    """

    def __init__(self, model, train, test=(), *, target: str = "fem", params: tuple[str, ...] = ("alpha", "beta", "d_max"),
                 reference: str = "fem", fem_weight: float = FEM_WEIGHT, force: bool = False, ratios: dict | None = None,
                 element: str | None = None):
        from ..elastic import check_element
        from ..engine import model_lattice, solve
        from ..errors import ModelError
        from ..plan import preset
        from ..surgery import across_cut, surgery_setup
        from ..tissue import face_regions
        from ..validate import landmark_probe, prepare_validation

        if target not in TARGETS:
            raise SolverError(f"calibrate: target must be one of {', '.join(TARGETS)}, got {target!r}")
        if reference not in ("fem", "fem_nh"):
            raise SolverError(f"calibrate: reference must be fem or fem_nh, got {reference!r}")
        #: the elastic engine's element (the linear reference; the neo-Hookean FEM has P1 only)
        self.element = check_element(element)
        params = tuple(params)
        bad = [p for p in params if p not in BOUNDS]
        if bad or not params:
            raise SolverError(f"calibrate: unknown parameter {bad[0] if bad else '(none)'!r} (known: {', '.join(BOUNDS)})")
        if not fem_weight >= 0:
            raise SolverError(f"calibrate: the FEM weight must be >= 0, got {fem_weight}")
        self.entries = {"train": _as_entries(train), "test": _as_entries(test)}
        if not self.entries["train"]:
            raise SolverError("calibrate: need at least one training plan")
        self.model, self.target, self.params, self.reference = model, target, params, reference
        self.fem_weight = float(fem_weight)
        self.clinic = getattr(model, "cephalometry", None) is not None
        if target != "fem" and not self.clinic:
            raise ModelError("calibrate: the clinic target needs the model's cephalometric landmarks "
                             "(rebuild it with 'craniosim build')")
        t0 = time.perf_counter()
        if self.clinic:
            self.prepared = {k: prepare_validation(model, plans=e, ratios=ratios, force=force) for k, e in self.entries.items()}
            self.setups = {k: pv.setups for k, pv in self.prepared.items()}
        else:
            self.prepared = None
            self.setups = {k: [surgery_setup(model, p, force=force) for _, _, p in e] for k, e in self.entries.items()}
        # the stillness plan: a training plan if one is the 6 mm setback, else solved beside them
        self.still_index = next((i for i, e in enumerate(self.entries["train"]) if _still_key(e)), None)
        self.still_setup = (self.setups["train"][self.still_index] if self.still_index is not None
                            else surgery_setup(model, preset("setback", STILL_PLAN[1]), force=force))
        self.skin = np.asarray(model.skin_nodes)
        self.regions = face_regions(model)
        self.tip = landmark_probe(model, self.still_setup, ["pronasale"]) if self.clinic else None
        self.torn = {k: [across_cut(s) for s in v] for k, v in self.setups.items()}
        t1 = time.perf_counter()
        self.elastic = {k: [solve(model, s.driven, s.targets, s.constrained, "elastic", element=self.element).positions
                            for s in v] for k, v in self.setups.items()}
        if reference == "fem":
            self.refs = self.elastic
        else:
            from .fem import solve_fem_model

            self.refs = {k: [solve_fem_model(model, s, nonlinear=True).positions for s in v] for k, v in self.setups.items()}
        self.time_s = {"setup": t1 - t0, "reference": time.perf_counter() - t1}
        self.lattice = model_lattice(model)
        self.layer_of_spring = np.asarray(model.spring_layer, dtype=np.int64)
        self.lo = np.array([BOUNDS[p][0] for p in params])
        self.hi = np.array([BOUNDS[p][1] for p in params])
        self.evaluations = 0

    def table(self, materials: dict | None = None) -> np.ndarray:
        """(L, P) parameter table of materials by layer name (None: the model's own).

        Parameters
        ----------
        materials : dict of str to Material, optional
            Materials by layer name; layers not named keep the model's.

        Returns
        -------
        numpy.ndarray
            Row per tissue layer, column per parameter.
        """
        mats = {l.name: l.material for l in self.model.layers}
        mats.update(materials or {})
        return np.array([[getattr(mats[l.name], p) for p in self.params] for l in self.model.layers], dtype=np.float64)

    def materials(self, table: np.ndarray) -> dict:
        """The model's materials with the parameters of ``table``.

        Parameters
        ----------
        table : numpy.ndarray
            (L, P) parameters.

        Returns
        -------
        dict of str to Material
        """
        return {l.name: dataclasses.replace(l.material, **{p: float(table[i, j]) for j, p in enumerate(self.params)})
                for i, l in enumerate(self.model.layers)}

    def _solve(self, table: np.ndarray, setups) -> list:
        per = np.asarray(table, dtype=np.float64)[self.layer_of_spring]
        lat = self.lattice.with_materials(**{p: np.ascontiguousarray(per[:, j]) for j, p in enumerate(self.params)})
        return [msc_solve_setup(lat, s) for s in setups]

    def _clinic_rows(self, which: str, results: list) -> list:
        from ..validate import validate

        pos = {id(s): r.positions for s, r in zip(self.setups[which], results)}

        def msc_engine(model, setup):
            return pos[id(setup)]

        msc_engine.__name__ = "msc"
        return validate(self.model, engine=msc_engine, prepared=self.prepared[which]).rows

    def _still(self, table: np.ndarray, train_results: list) -> dict:
        from ..simulate import skin_after

        res = train_results[self.still_index] if self.still_index is not None else self._solve(table, [self.still_setup])[0]
        d = np.linalg.norm(res.positions[self.skin] - self.model.nodes[self.skin], axis=1)
        out = {name: float(d[self.regions[name]].max()) if self.regions[name].any() else 0.0 for name in ("forehead", "nose")}
        tip = float("nan")
        if self.tip is not None and self.tip.names:
            disp = skin_after(self.model, res.positions).vertices - self.model.skin.vertices
            tip = self.tip.movements(disp)["pronasale"]["change_mm"]
        return {"forehead_max_mm": out["forehead"], "nose_max_mm": out["nose"], "nose_tip_mm": tip}

    @staticmethod
    def _outside(rows: list) -> tuple[float, int, int]:
        # NaN: the hard landmark does not move (no material changes it); not measurable: the
        # published range does not apply to this scan (a landmark at the scan's edge, the
        # incisor of an edentulous arch), so no material should be fitted to it
        rows = [r for r in rows if r.measurable and math.isfinite(r.ratio)]
        return sum(max(r.low - r.ratio, r.ratio - r.high, 0.0) for r in rows), sum(r.inside for r in rows), len(rows)

    def _fem_error(self, which: str, results: list) -> list:
        return [np.linalg.norm(r.positions[self.skin] - ref[self.skin], axis=1) for r, ref in zip(results, self.refs[which])]

    def _still_penalty(self, still: dict) -> float:
        tip = still["nose_tip_mm"]
        return STILL_WEIGHT * (max(0.0, still["forehead_max_mm"] - FOREHEAD_MM)
                               + (max(0.0, tip - NOSE_TIP_MM) if math.isfinite(tip) else 0.0))

    def _score(self, clinic: float | None, still: dict | None, fem: float) -> float:
        if self.target == "fem":
            return fem
        c = clinic + self._still_penalty(still)
        return c if self.target == "clinic" else c + self.fem_weight * fem

    def objective(self, table: np.ndarray) -> float:
        """The target's objective on the training plans (lower is better).

        Parameters
        ----------
        table : numpy.ndarray
            (L, P) parameters (clipped to :data:`BOUNDS`).

        Returns
        -------
        float
            The objective (1e9 where MSC refuses the materials).
        """
        self.evaluations += 1
        table = np.clip(table, self.lo, self.hi)
        try:
            results = self._solve(table, self.setups["train"])
        except SolverError:
            return 1e9
        fem = float(np.mean([e.mean() for e in self._fem_error("train", results)])) if self.target != "clinic" else 0.0
        if self.target == "fem":
            return fem
        clinic = self._outside(self._clinic_rows("train", results))[0]
        return self._score(clinic, self._still(table, results), fem)

    def measure(self, table: np.ndarray) -> dict:
        """Everything the calibration reports about one material set, training and held out.

        Parameters
        ----------
        table : numpy.ndarray
            (L, P) parameters.

        Returns
        -------
        dict
            ``score`` and ``fem_mean_mm`` per set, ``clinic`` per set (``inside``, ``n``,
            ``outside_sum``, ``rows``), ``size_trend_max`` (the largest change of a ratio
            between the smallest and largest move of an operation), ``still`` (6 mm setback), ``plans`` (per plan:
            name, set, FEM mean / p95 / max, elastic mean / p90, springs beyond limits,
            prisms inverted away from the osteotomy) and ``elastic_worst`` (mean, p90).
        """
        from ..tissue import prism_volumes

        table = np.asarray(table, dtype=np.float64)  # as given (the search keeps to BOUNDS; a start may not)
        out: dict = {"score": {}, "fem_mean_mm": {}, "clinic": {}, "plans": []}
        still = None
        all_rows: list = []
        for which in ("train", "test"):
            if not self.setups[which]:
                out["score"][which] = out["fem_mean_mm"][which] = None
                continue
            results = self._solve(table, self.setups[which])
            errs = self._fem_error(which, results)
            fem = float(np.mean([e.mean() for e in errs]))
            out["fem_mean_mm"][which] = fem
            clinic_sum = None
            if self.clinic:
                rows = self._clinic_rows(which, results)
                all_rows += rows
                clinic_sum, n_in, n = self._outside(rows)
                out["clinic"][which] = {"inside": n_in, "n": n, "outside_sum": clinic_sum,
                                        "rows": [{"plan": r.plan, "ratio_id": r.ratio_id, "ratio": r.ratio if math.isfinite(r.ratio) else None,
                                                  "range": [r.low, r.high], "inside": r.inside, "measurable": r.measurable}
                                                 for r in rows]}
            if which == "train":
                still = self._still(table, results)
                out["still"] = still
            out["score"][which] = (self._score(clinic_sum if clinic_sum is not None else 0.0, still, fem)
                                   if (self.target == "fem" or self.clinic) else None)
            for i, (s, r, e) in enumerate(zip(self.setups[which], results, errs)):
                ee = np.linalg.norm(r.positions[self.skin] - self.elastic[which][i][self.skin], axis=1)
                vol = prism_volumes(r.positions, self.model.prisms)
                out["plans"].append({
                    "plan": _plan_name(s, i), "set": which,
                    "fem": {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max())},
                    "elastic": {"mean": float(ee.mean()), "p90": float(np.percentile(ee, 90))},
                    "springs_outside_limits": int(np.asarray(r.violated).size),
                    "prisms_inverted_outside_cut": int(np.count_nonzero((vol <= 0) & ~self.torn[which][i])),
                })
        out["elastic_worst"] = {"mean": max(p["elastic"]["mean"] for p in out["plans"]),
                                "p90": max(p["elastic"]["p90"] for p in out["plans"])}
        if all_rows:
            from ..validate import ValidationResult

            changes = [abs(t["change"]) for t in ValidationResult(rows=all_rows, engine="msc").trend()
                       if math.isfinite(t["change"])]
            out["size_trend_max"] = max(changes) if changes else None
        return out


def _search(objective, init: np.ndarray, lo: np.ndarray, hi: np.ndarray, params: tuple, *, grid: bool, max_evals: int):
    """Coarse shared grid, per-layer alpha grid, then bounded Nelder-Mead; returns (best table, best value, stages)."""
    from scipy.optimize import minimize

    n_layers = init.shape[0]
    best_table, best_f = init.copy(), objective(init)
    stages = {"start": best_f}
    if grid:
        for combo in itertools.product(*[GRID[p] for p in params]):
            table = np.tile(np.array(combo, dtype=np.float64), (n_layers, 1))
            f = objective(table)
            if f < best_f:
                best_table, best_f = table, f
        stages["shared grid"] = best_f
        if "alpha" in params and n_layers > 1:
            j = params.index("alpha")
            base = best_table.copy()
            for alphas in itertools.product(ALPHA_GRID, repeat=n_layers):
                table = base.copy()
                table[:, j] = alphas
                f = objective(table)
                if f < best_f:
                    best_table, best_f = table, f
            stages["layer alpha grid"] = best_f
    span = hi - lo

    def packed(z: np.ndarray) -> float:
        return objective(lo + np.clip(z, 0.0, 1.0).reshape(n_layers, len(params)) * span)

    # Nelder-Mead in the parameters scaled to [0, 1], twice (a restart with a fresh simplex
    # escapes a collapsed one); each simplex spans SIMPLEX_STEP of every range, stepping inward
    for _ in range(2):
        z0 = np.clip(((best_table - lo) / span).ravel(), 0.0, 1.0)
        steps = np.where(z0 + SIMPLEX_STEP <= 1.0, SIMPLEX_STEP, -SIMPLEX_STEP)
        simplex = np.vstack([z0] + [z0 + np.eye(z0.size)[k] * steps[k] for k in range(z0.size)])
        res = minimize(packed, z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * z0.size,
                       options={"maxfev": max(1, int(max_evals) // 2), "xatol": 1e-3, "fatol": 1e-5,
                                "initial_simplex": simplex})
        if res.fun < best_f:
            best_table = np.clip(lo + np.clip(res.x, 0.0, 1.0).reshape(n_layers, len(params)) * span, lo, hi)
            best_f = float(res.fun)
    stages["Nelder-Mead"] = best_f
    return best_table, best_f, stages


def calibrate(
    model,
    train_plans: list | None = None,
    test_plans: list | None = None,
    *,
    target: str = "fem",
    params: tuple[str, ...] = ("alpha", "beta", "d_max"),
    reference: str | None = None,
    nonlinear: bool = False,
    fem_weight: float = FEM_WEIGHT,
    force: bool = False,
    max_evals: int = 600,
    grid: bool = True,
    ratios: dict | None = None,
    check_models: dict | None = None,
    element: str | None = None,
) -> CalibrationResult:
    """Fit MSC per-layer parameters of a model to the clinic, the FEM reference, or both.

    Parameters
    ----------
    model : TissueModel
        The model.
    train_plans, test_plans : list, optional
        Training and held-out plans, each a Plan or ``(operation, amount, Plan)``
        (:func:`plan_entry`); None: :func:`default_split`.
    target : str
        ``"fem"``, ``"clinic"`` or ``"both"`` (module notes).
    params : tuple of str
        Parameters fitted per layer.
    reference : str, optional
        ``"fem"`` or ``"fem_nh"`` (default from ``nonlinear``).
    nonlinear : bool
        Fit to the hyperelastic FEM.
    fem_weight : float
        Weight of the FEM term of ``both`` (per mm of mean skin error).
    force : bool
        Allow moves beyond the plan sanity bounds.
    max_evals : int
        Bound on the Nelder-Mead search's evaluations.
    grid : bool
        Start from the best point of the coarse grids.
    ratios : dict, optional
        The ratio table of the clinic target (default the shipped one).
    check_models : dict of str to TissueModel, optional
        Other models (the same layer names) on which the start and the fit are measured
        too, on the same plans (a held-out model: ``measured["other_models"]``).
    element : str or None
        The elastic engine's element, which solves the linear FEM reference and the
        MSC-vs-elastic numbers (:data:`craniosim.elastic.ELEMENTS`; None: the default).

    Returns
    -------
    CalibrationResult
        With ``measured`` (:meth:`MaterialScorer.measure` of the start and of the fit).
    """
    d_train, d_test = default_split()
    train = d_train if train_plans is None else list(train_plans)
    test = d_test if test_plans is None else list(test_plans)
    if reference is None:
        reference = "fem_nh" if nonlinear else "fem"
    scorer = MaterialScorer(model, train, test, target=target, params=params, reference=reference,
                            fem_weight=fem_weight, force=force, ratios=ratios, element=element)
    init = scorer.table()
    t0 = time.perf_counter()
    best, _, stages = _search(scorer.objective, init, scorer.lo, scorer.hi, scorer.params, grid=grid, max_evals=max_evals)
    t_search = time.perf_counter() - t0
    m0, m1 = scorer.measure(init), scorer.measure(best)
    measured = {"initial": m0, "calibrated": m1}
    fitted = scorer.materials(best)
    for name, other in (check_models or {}).items():
        names = [l.name for l in other.layers]
        if names != [l.name for l in model.layers]:
            raise SolverError(f"calibrate: the model {name!r} has the layers {names}, not {[l.name for l in model.layers]}")
        sc = MaterialScorer(other, train, test, target=target, params=params, reference=reference,
                            fem_weight=fem_weight, force=force, ratios=ratios, element=element)
        measured.setdefault("other_models", {})[name] = {"initial": sc.measure(sc.table()),
                                                         "calibrated": sc.measure(sc.table(fitted))}
    per_plan = [{"plan": a["plan"], "set": a["set"],
                 "initial": a["fem"], "calibrated": b["fem"]} for a, b in zip(m0["plans"], m1["plans"])]
    return CalibrationResult(
        materials=fitted,
        initial={l.name: l.material for l in model.layers},
        errors={"initial": m0["fem_mean_mm"], "calibrated": m1["fem_mean_mm"]},
        per_plan=per_plan,
        evaluations=scorer.evaluations,
        time_s={"fem": scorer.time_s["reference"], "setup": scorer.time_s["setup"], "search": t_search},
        params=scorer.params,
        reference=reference,
        info={"optimizer": ("shared grid + per-layer alpha grid + " if grid else "") + "bounded Nelder-Mead (scipy, twice)",
              "objective": _objective_text(target, fem_weight), "stages": stages, "element": scorer.element},
        target=target,
        scores={"initial": m0["score"], "calibrated": m1["score"]},
        measured=measured,
        split={k: [_plan_name(s, i) for i, s in enumerate(v)] for k, v in scorer.setups.items()},
    )


def _objective_text(target: str, fem_weight: float) -> str:
    fem = "mean skin error against the FEM reference (mm), mean over the training plans"
    clinic = (f"sum over the training plans' ratios of the distance outside the published range, + {STILL_WEIGHT:g} per mm "
              f"of forehead beyond {FOREHEAD_MM} mm and nose tip beyond {NOSE_TIP_MM} mm (BSSO setback 6 mm)")
    return {"fem": fem, "clinic": clinic, "both": f"{clinic}, + {fem_weight:g} x the {fem}"}[target]


def score_materials(model, materials: dict | None = None, train_plans: list | None = None, test_plans: list | None = None,
                    *, target: str = "clinic", **kwargs) -> dict:
    """Measure materials on a model without fitting (what :func:`calibrate` reports for its fit).

    Parameters
    ----------
    model : TissueModel
        The model.
    materials : dict of str to Material, optional
        Materials by layer name (None: the model's own).
    train_plans, test_plans : list, optional
        As :func:`calibrate` (None: :func:`default_split`).
    target : str
        The objective of ``score``.
    **kwargs
        Passed to :class:`MaterialScorer`.

    Returns
    -------
    dict
        :meth:`MaterialScorer.measure`.
    """
    d_train, d_test = default_split()
    scorer = MaterialScorer(model, d_train if train_plans is None else train_plans,
                            d_test if test_plans is None else test_plans, target=target, **kwargs)
    return scorer.measure(scorer.table(materials))


def msc_errors(model, bcs: list, references: list, *, lattice=None) -> list[dict]:
    """MSC with a model's own materials against reference positions, per plan.

    Parameters
    ----------
    model : TissueModel
        The model.
    bcs : list
        Boundary conditions (``driven``, ``targets``, ``constrained``; ``plan`` for the name).
    references : list of numpy.ndarray
        (N, 3) reference positions per plan (mm).
    lattice : craniosim.msc.Lattice, optional
        The MSC lattice.

    Returns
    -------
    list of dict
        ``{"plan", "mean", "p95", "max"}`` of the skin-node error (mm).
    """
    if lattice is None:
        lattice = model_lattice(model)
    skin = np.asarray(model.skin_nodes)
    out = []
    for i, (bc, ref) in enumerate(zip(bcs, references)):
        res = msc_solve_setup(lattice, bc)
        e = np.linalg.norm(res.positions[skin] - np.asarray(ref)[skin], axis=1)
        out.append({"plan": _plan_name(bc, i), "mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max())})
    return out


def measured_block(result: CalibrationResult, model: str = "") -> dict:
    """What a fitted materials file carries as its ``"measured"`` block.

    Parameters
    ----------
    result : CalibrationResult
        The calibration.
    model : str
        What it was fitted on (a CT name, ``phantom``).

    Returns
    -------
    dict
        Target, model, law, node layers, the elastic engine's element (the linear
        reference's and the MSC-vs-elastic numbers'), optimiser and objective, the training and
        held-out plans, and for the starting materials (``default_materials`` when they
        are the defaults, else ``initial_materials``) and ``these_materials``: the objective,
        the mean skin error against FEM, the ratios inside their ranges, the forehead and
        nose tip in the 6 mm setback and the worst MSC-vs-elastic mean / p90.
    """
    from ..msc import DEFAULT_LAW
    from ..tissue import default_layers

    names = list(result.initial)
    defaults = {l.name: l.material for l in default_layers(len(names) + 1)}
    start = "default_materials" if defaults == result.initial else "initial_materials"
    out: dict = {"target": result.target, "model": model, "law": DEFAULT_LAW, "node_layers": len(names) + 1,
                 "reference": result.reference, "element": result.info.get("element"),
                 "optimizer": result.info.get("optimizer"),
                 "objective": result.info.get("objective"), "train_plans": result.split.get("train", []),
                 "held_out_plans": result.split.get("test", []),
                 "mean_skin_error_vs_fem_mm": {start: result.errors["initial"], "these_materials": result.errors["calibrated"]}}
    if result.measured:
        _summary(out, start, result.measured)
        for name, meas in result.measured.get("other_models", {}).items():
            _summary(out.setdefault("other_models", {}).setdefault(name, {}), start, meas)
    return _nan_to_none(out)


def _summary(out: dict, start: str, measured: dict) -> None:
    for key, which in ((start, "initial"), ("these_materials", "calibrated")):
        m = measured[which]
        if m.get("clinic"):
            out.setdefault("ratios_inside", {})[key] = {k: f"{v['inside']} / {v['n']}" for k, v in m["clinic"].items()}
            out.setdefault("ratios_outside_sum", {})[key] = {k: round(v["outside_sum"], 4) for k, v in m["clinic"].items()}
        out.setdefault("score", {})[key] = {k: None if v is None else round(v, 4) for k, v in m["score"].items()}
        out.setdefault("mean_skin_error_vs_fem", {})[key] = {k: None if v is None else round(v, 4)
                                                             for k, v in m["fem_mean_mm"].items()}
        out.setdefault("setback_6mm", {})[key] = {k: round(v, 4) if v is not None and math.isfinite(v) else None
                                                  for k, v in m.get("still", {}).items()}
        out.setdefault("size_trend_max", {})[key] = None if m.get("size_trend_max") is None else round(m["size_trend_max"], 4)
        out.setdefault("msc_vs_elastic_worst_plan_mm", {})[key] = {k: round(v, 3) for k, v in m["elastic_worst"].items()}


def write_calibration(result: CalibrationResult, out, *, model: str = "") -> dict[str, Path]:
    """Write the fitted parameters (with their :func:`measured_block`) and the calibration report.

    ``out`` ending in ``.json``: the parameter file itself (for ``build``/``simulate``
    ``--materials``), with the report beside it as ``<stem>.calibration.json``;
    otherwise a folder receiving ``materials.json`` and ``calibration.json``. Returns
    ``{"materials": path, "report": path}``.

    Parameters
    ----------
    result : CalibrationResult
        The calibration.
    out : str or Path
        A ``.json`` file or a folder.
    model : str
        What was calibrated (for the measured block).

    Returns
    -------
    dict of str to Path
        ``{"materials": path, "report": path}``.
    """
    out = Path(out)
    report = json.dumps(result.to_dict(), indent=2) + "\n"
    measured = measured_block(result, model)
    if out.suffix.lower() == ".json":
        rep = out.with_name(out.stem + ".calibration.json")
        with atomic_file(rep) as tmp:
            tmp.write_text(report)
        write_materials(result.materials, out, measured=measured)
        return {"materials": out, "report": rep}
    with atomic_dir(out) as tmp:
        write_materials(result.materials, tmp / "materials.json", measured=measured)
        (tmp / "calibration.json").write_text(report)
    return {"materials": out / "materials.json", "report": out / "calibration.json"}


def format_calibration(result: CalibrationResult) -> str:
    """A plain-text summary of a calibration.

    Parameters
    ----------
    result : CalibrationResult
        The calibration.

    Returns
    -------
    str
        Errors before and after (mm), the fitted parameters per layer.
    """
    e = result.errors

    def f(x):
        return "-" if x is None else f"{x:.3f}"

    lines = []
    if result.scores and result.target != "fem":
        sc = result.scores
        lines.append(f"target {result.target}: objective   train {f(sc['initial']['train'])} -> {f(sc['calibrated']['train'])}"
                     f"   held-out {f(sc['initial']['test'])} -> {f(sc['calibrated']['test'])}")
    lines.append(
        f"MSC vs {LABELS.get(result.reference, result.reference)}: mean skin error (mm)   train {f(e['initial']['train'])} -> {f(e['calibrated']['train'])}"
        f"   held-out {f(e['initial']['test'])} -> {f(e['calibrated']['test'])}   ({result.evaluations} evaluations,"
        f" {result.time_s['search']:.1f} s search, {result.time_s['fem']:.1f} s FEM)")
    if result.measured:
        m0, m1 = result.measured["initial"], result.measured["calibrated"]
        for which, label in (("train", "train"), ("test", "held-out")):
            if which in m1.get("clinic", {}):
                a, b = m0["clinic"][which], m1["clinic"][which]
                lines.append(f"ratios inside their published range, {label}: {a['inside']}/{a['n']} -> {b['inside']}/{b['n']}"
                             f" (distance outside {a['outside_sum']:.3f} -> {b['outside_sum']:.3f})")
        st0, st1 = m0["still"], m1["still"]
        lines.append(f"BSSO setback 6 mm: forehead {st0['forehead_max_mm']:.3f} -> {st1['forehead_max_mm']:.3f} mm"
                     f" (limit {FOREHEAD_MM}), nose tip {st0['nose_tip_mm']:.3f} -> {st1['nose_tip_mm']:.3f} mm (limit {NOSE_TIP_MM})")
        w0, w1 = m0["elastic_worst"], m1["elastic_worst"]
        if m1.get("size_trend_max") is not None:
            lines.append(f"largest change of a ratio with the move size (3 -> 10 mm): {m0['size_trend_max']:.3f} -> "
                         f"{m1['size_trend_max']:.3f}")
        lines.append(f"MSC vs elastic, worst plan: mean {w0['mean']:.2f} -> {w1['mean']:.2f} mm, p90 {w0['p90']:.2f} -> {w1['p90']:.2f} mm"
                     f" (held to {AGREE_MEAN_MM} / {AGREE_P90_MM})")
        outside = [r for r in m1.get("clinic", {}).get("train", {}).get("rows", []) + m1.get("clinic", {}).get("test", {}).get("rows", [])
                   if not r["inside"] and r["ratio"] is not None]
        for r in outside:
            what = "outside" if r.get("measurable", True) else "not measurable"
            lines.append(f"  {what}: {r['plan']}: {r['ratio_id']} {r['ratio']:.2f} (published {r['range'][0]:.2f}-{r['range'][1]:.2f})")
    for other, meas in result.measured.get("other_models", {}).items():
        a, b = meas["initial"], meas["calibrated"]
        inside = ", ".join(f"{label} {a['clinic'][w]['inside']}/{a['clinic'][w]['n']} -> {b['clinic'][w]['inside']}/{b['clinic'][w]['n']}"
                           for w, label in (("train", "train"), ("test", "held-out")) if w in b.get("clinic", {}))
        lines.append(f"on {other}: ratios inside {inside or '-'}; forehead {b['still']['forehead_max_mm']:.3f} mm, nose tip "
                     f"{b['still']['nose_tip_mm']:.3f} mm; MSC vs elastic worst plan {b['elastic_worst']['mean']:.2f} / "
                     f"{b['elastic_worst']['p90']:.2f} mm; FEM error train {b['fem_mean_mm']['train']:.3f} mm")
    width = max((len(n) for n in result.materials), default=0) + 2
    for name, m in result.materials.items():
        m0 = result.initial[name]
        lines.append(f"  {name:<{width}}" + "  ".join(f"{p} {getattr(m0, p):.3g} -> {getattr(m, p):.3g}" for p in result.params))
    return "\n".join(lines)
