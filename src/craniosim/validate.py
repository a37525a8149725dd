"""Clinical validation built in: predicted soft/hard tissue movement ratios against the literature.

:func:`validate` runs the standard plan set (:data:`STANDARD_PLANS`: BSSO setback and
advancement 3, 6 and 10 mm, Le Fort I advancement 3 and 6 mm and impaction 3 mm,
genioplasty advancement 5 mm, bimaxillary) on a tissue model with the chosen engine and,
for every published ratio of its operation (:func:`craniosim.cephalometry.load_clinical_ratios`),
measures

    ratio = (soft landmark's movement along d) / (hard landmark's movement along d)

where ``d`` is the bony movement's direction: the head frame's anterior axis for
anteroposterior ratios (advancement, setback), its superior axis for vertical ones
(impaction). The hard landmark moves rigidly with the segment that carries it (the bone
face nearest to it); the soft landmark's movement is the predicted skin displacement at
the landmark (barycentric on the nearest skin triangle). Each ratio is marked inside or
outside its published range, with its citation; :meth:`ValidationResult.trend` says how
each ratio changes with the move size (3 -> 10 mm).

Until paired pre/post-operative CTs can be used, this table is the project's accuracy
statement (the README shows it for the phantom and vhf_head_ct.nrrd).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .engine import DEFAULT_ENGINE, engine_element
from .errors import ModelError, SolverError
from .plan import Plan, preset
from .tissue import TissueModel

__all__ = ["STANDARD_PLANS", "LandmarkProbe", "PreparedValidation", "ValidationRow", "ValidationResult", "citation",
           "landmark_movements", "landmark_probe", "prepare_validation", "standard_plans",
           "validate"]

#: The standard plan set: (operation of the ratio table, preset, amount, preset parameters).
STANDARD_PLANS: tuple[tuple[str, str, float, dict], ...] = (
    ("bsso_setback", "setback", 3.0, {}),
    ("bsso_setback", "setback", 6.0, {}),
    ("bsso_setback", "setback", 10.0, {}),
    ("bsso_advancement", "advancement", 3.0, {}),
    ("bsso_advancement", "advancement", 6.0, {}),
    ("bsso_advancement", "advancement", 10.0, {}),
    ("lefort1_advancement", "lefort1", 3.0, {}),
    ("lefort1_advancement", "lefort1", 6.0, {}),
    ("lefort1_impaction", "lefort1_impaction", 3.0, {}),
    ("genioplasty_advancement", "genioplasty", 5.0, {}),
    ("bimaxillary", "bimaxillary", 4.0, {"mandible_setback": 4.0}),
)

#: Hard-landmark movements smaller than this (mm) give no ratio (NaN).
MIN_HARD_MOVE_MM = 0.1


def standard_plans() -> list[tuple[str, float, Plan]]:
    """The standard plans as (operation, amount in mm, Plan).

    Returns
    -------
    list of (str, float, Plan)
        Operation, amount (mm) and plan of every standard plan.

    Examples
    --------
    >>> [(op, a, p.name) for op, a, p in standard_plans()][:2]
    [('bsso_setback', 3.0, 'BSSO setback 3 mm'), ('bsso_setback', 6.0, 'BSSO setback 6 mm')]
    """
    return [(op, amount, preset(name, amount, **params)) for op, name, amount, params in STANDARD_PLANS]


def citation(key: str, sources: dict) -> str:
    """A short citation of a source of the ratio table ("Joss CU et al., J Oral Maxillofac Surg 2010;68:2792-2801").

    Parameters
    ----------
    key : str
        The source's key in ``sources``.
    sources : dict
        The ``sources`` table of :func:`~craniosim.cephalometry.load_clinical_ratios`.

    Returns
    -------
    str
        First author (with "et al."), journal, year, volume, issue, pages and DOI or PMID where known.

    Examples
    --------
    >>> from craniosim.cephalometry import load_clinical_ratios
    >>> citation("joss2010", load_clinical_ratios()["sources"])
    'Joss CU et al., J Oral Maxillofac Surg 2010;68(11):2792-2801'
    """
    s = sources.get(key, {})
    authors = str(s.get("authors", key))
    first = authors.split(",")[0].strip()
    who = first + (" et al." if ("," in authors or "et al" in authors) and "et al" not in first else "")
    if authors.startswith("("):
        who = ""
    where = str(s.get("journal", ""))
    year = s.get("year")
    if year:
        where += f" {year}"
    if s.get("volume"):
        where += f";{s['volume']}" + (f"({s['issue']})" if s.get("issue") else "")
        if s.get("pages"):
            where += f":{s['pages']}"
    if s.get("doi"):
        where += f", doi:{s['doi']}"
    elif s.get("pmid"):
        where += f", PMID {s['pmid']}"
    return ", ".join(x for x in (who, where.strip()) if x)


@dataclass
class ValidationRow:
    """One published ratio measured on one plan.

    Attributes
    ----------
    plan, operation : str
        The plan's name ("BSSO setback 6 mm") and its operation in the ratio table.
    amount_mm : float
        Size of the plan's main move (mm).
    ratio_id, soft, hard, direction : str
        The ratio (``clinical_ratios.yaml`` id), its landmarks and direction.
    hard_move_mm, soft_move_mm : float
        Movement of the hard and soft landmark along the bony direction (mm, signed:
        + anterior / superior).
    ratio : float
        ``soft_move_mm / hard_move_mm`` (NaN when the hard landmark does not move).
    low, high, typical : float
        The published range and the usual value.
    inside : bool
        ``low <= ratio <= high``.
    sources : list of str
        Citations.
    verified : str
        What was checked of the published numbers (``abstract`` or ``issue``).
    soft_in_region : bool
        Whether the soft landmark lies on the modelled skin region.
    measurable : bool
        False where the published ratio cannot be compared on this scan (never
        ``inside``; tables mark it "not measurable", the ratio is still computed and
        shown): the scan's field of view cuts the skin at one of the landmarks
        (:attr:`craniosim.cephalometry.Landmark.at_scan_edge`: the point found is the
        edge of the scan, not the structure), or the ratio's incisor is of an edentulous
        arch (:attr:`craniosim.cephalometry.Cephalometry.dentate`: the point found is the
        alveolar crest, and the published ranges are of dentate patients).
    note : str
        Why a ratio is not measurable.
    """

    plan: str
    operation: str
    amount_mm: float
    ratio_id: str
    soft: str
    hard: str
    direction: str
    hard_move_mm: float
    soft_move_mm: float
    ratio: float
    low: float
    high: float
    typical: float
    inside: bool
    sources: list = field(default_factory=list)
    verified: str = ""
    soft_in_region: bool = True
    measurable: bool = True
    note: str = ""

    def to_dict(self) -> dict:
        """JSON-serialisable form of the row.

        Returns
        -------
        dict
            The row's fields; non-finite ``hard_move_mm``, ``soft_move_mm`` and ``ratio`` become None.
        """
        d = dict(self.__dict__)
        for k in ("hard_move_mm", "soft_move_mm", "ratio"):
            d[k] = None if not math.isfinite(d[k]) else float(d[k])
        return d


@dataclass
class ValidationResult:
    """The validation table of one model and engine.

    Attributes
    ----------
    rows : list of ValidationRow
        One per (plan, published ratio), in plan order.
    engine : str
        The engine used.
    model : str
        What was validated (an input name or path).
    element : str or None
        The elastic engine's element (None for MSC and engine functions).
    plans : list of dict
        Per plan: name, operation, amount, quality numbers (springs outside limits,
        inverted prisms) and solve time.
    warnings : list of str
        Quality warnings of the plans' predictions.
    """

    rows: list
    engine: str
    model: str = ""
    plans: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    element: str | None = None

    @property
    def all_inside(self) -> bool:
        """Whether every ratio lies inside its published range (one not measurable does not)."""
        return not self.outside

    @property
    def outside(self) -> list:
        """The rows not inside their published range (the not measurable ones too: nothing shows them inside)."""
        return [r for r in self.rows if not r.inside]

    @property
    def not_measurable(self) -> list:
        """The rows that cannot be compared on this scan (:attr:`ValidationRow.measurable`)."""
        return [r for r in self.rows if not r.measurable]

    def trend(self) -> list[dict]:
        """How each ratio changes with the move size, for operations run at several sizes.

        Returns
        -------
        list of dict
            ``ratio_id``, ``operation``, ``amounts`` (mm), ``ratios`` and ``change`` (ratio
            at the largest minus at the smallest move).
        """
        out = []
        seen: dict[str, list] = {}
        for r in self.rows:
            seen.setdefault(r.ratio_id, []).append(r)
        for rid, rows in seen.items():
            if len({r.amount_mm for r in rows}) < 2:
                continue
            rows = sorted(rows, key=lambda r: r.amount_mm)
            ratios = [r.ratio for r in rows]
            change = ratios[-1] - ratios[0] if all(math.isfinite(x) for x in (ratios[0], ratios[-1])) else float("nan")
            out.append({"ratio_id": rid, "operation": rows[0].operation, "amounts": [r.amount_mm for r in rows],
                        "ratios": ratios, "change": change})
        return out

    def to_dict(self) -> dict:
        """JSON-serialisable form (what ``validation.json`` holds).

        Returns
        -------
        dict
            Engine, model, rows, trend, plans and warnings; non-finite numbers as None.
        """
        from .output import jsonable

        trend = [{**t, "ratios": [None if not math.isfinite(x) else x for x in t["ratios"]],
                  "change": None if not math.isfinite(t["change"]) else t["change"]} for t in self.trend()]
        return jsonable({
            "engine": self.engine,
            "element": self.element,
            "model": self.model,
            "all_inside": self.all_inside,
            "n_rows": len(self.rows),
            "n_outside": len(self.outside),
            "n_not_measurable": len(self.not_measurable),
            "rows": [r.to_dict() for r in self.rows],
            "trend": trend,
            "plans": self.plans,
            "warnings": self.warnings,
        })

    def format_table(self, *, markdown: bool = False) -> str:
        """The table as text (``markdown=True``: a Markdown table, as in the README).

        Columns: plan, ratio (soft / hard landmark), predicted ratio, published range,
        inside/outside, first citation; then the change with the move size.

        Parameters
        ----------
        markdown : bool, optional
            Write a Markdown table instead of aligned plain text.

        Returns
        -------
        str
            The table, its count of ratios inside their range and the trend lines.
        """
        head = ["plan", "soft / hard", "hard mm", "soft mm", "ratio", "published", "", "source"]
        body = []
        for r in self.rows:
            ratio = f"{r.ratio:.2f}" if math.isfinite(r.ratio) else "–"
            mark = "inside" if r.inside else "OUTSIDE" if r.measurable else "not measurable"
            src = r.sources[0] if r.sources else ""
            if markdown:
                src = src.split(",")[0] + (" et al." if "et al." in src and "et al." not in src.split(",")[0] else "")
            body.append([r.plan, f"{r.soft} / {r.hard}" + ("" if r.direction == "anteroposterior" else " (vertical)"),
                         f"{r.hard_move_mm:+.2f}", f"{r.soft_move_mm:+.2f}", ratio, f"{r.low:.2f}–{r.high:.2f}", mark, src])
        lines = []
        if markdown:
            lines.append("| " + " | ".join(h or "range" for h in head) + " |")
            lines.append("|" + "---|" * len(head))
            lines += ["| " + " | ".join(row) + " |" for row in body]
        else:
            widths = [max(len(str(x)) for x in col) for col in zip(head, *body)] if body else [len(h) for h in head]
            widths[-1] = 0
            lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip())
            lines += ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip() for row in body]
        n_out, n_nm = len(self.outside), len(self.not_measurable)
        lines.append(f"{len(self.rows) - n_out} of {len(self.rows) - n_nm} measurable ratios inside their published range "
                     f"({self.engine} engine{', ' + self.element + ' element' if self.element else ''}"
                     f"{', ' + self.model if self.model else ''})"
                     + (f"; {n_nm} of the {len(self.rows)} not measurable on this scan" if n_nm else ""))
        for r in self.not_measurable:
            lines.append(f"not measurable: {r.plan}, {r.soft} / {r.hard}: {r.note}")
        trend = self.trend()
        if trend:
            lines.append("change with the move size:")
            for t in trend:
                vals = ", ".join(f"{a:g} mm {x:.2f}" if math.isfinite(x) else f"{a:g} mm –" for a, x in zip(t["amounts"], t["ratios"]))
                ch = f"{t['change']:+.2f}" if math.isfinite(t["change"]) else "–"
                lines.append(f"  {t['ratio_id']}: {vals} (change {ch})")
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# measuring


def _predict(model: TissueModel, plan: Plan, engine, force: bool, setup=None, element: str | None = None):
    """(setup, skin displacement (n_skin, 3), stats, seconds) of one plan (``setup``: already resolved)."""
    from .simulate import simulate, skin_after
    from .surgery import surgery_setup

    t0 = time.perf_counter()
    if callable(engine):
        if setup is None:
            setup = surgery_setup(model, plan, force=force)
        positions = np.asarray(engine(model, setup), dtype=np.float64)
        skin = skin_after(model, positions)
        return setup, skin.vertices - model.skin.vertices, {}, time.perf_counter() - t0
    res = simulate(model, plan, force=force, engine=engine, element=element)
    return res.setup, res.displacement, res.stats, time.perf_counter() - t0


def _skin_sampler(model: TissueModel, points: np.ndarray):
    """(triangle vertices, barycentric weights, in_region) of the skin point nearest each point."""
    from .geometry import closest_points

    tri, bary, _ = closest_points(model.skin, points)
    in_region = np.zeros(model.skin.n_vertices, dtype=bool)
    in_region[np.asarray(model.region_vertices)] = True
    region = in_region[model.skin.faces[tri]].all(axis=1)
    return model.skin.faces[tri], bary, region


def _hard_moves(setup, points: np.ndarray) -> np.ndarray:
    """(n, 3) rigid movement of each point with the segment of its nearest bone face."""
    from scipy.spatial import cKDTree

    bone = setup.model.bone
    cen = bone.vertices[bone.faces].mean(axis=1)
    ok = setup.face_segment >= 0
    idx = np.flatnonzero(ok)[cKDTree(cen[ok]).query(points)[1]]
    out = np.zeros_like(points)
    for i, p in enumerate(points):
        name = setup.segment_names[setup.face_segment[idx[i]]]
        if name in setup.transforms:
            m = setup.transforms[name]
            out[i] = m[:3, :3] @ p + m[:3, 3] - p
    return out


@dataclass(eq=False)
class LandmarkProbe:
    """How the landmarks of one plan are measured, found once (what does not depend on the solve).

    Attributes
    ----------
    names : list of str
        The landmarks, in order.
    tissue : dict of str to str
        Name -> ``"hard"`` or ``"soft"``.
    before : dict of str to numpy.ndarray
        Name -> position before the operation (mm).
    hard_moves : dict of str to numpy.ndarray
        Hard landmark -> its rigid movement with the segment of its nearest bone face (mm).
    soft : list of str
        The soft landmarks (rows of ``faces``, ``bary``, ``in_region``).
    faces, bary : numpy.ndarray
        (S, 3) skin vertices of the nearest skin triangle of each soft landmark and the
        landmark's barycentric weights on it.
    in_region : numpy.ndarray
        (S,) whether that triangle lies on the modelled skin region.
    anterior, superior : numpy.ndarray
        The head frame's axes.
    """

    names: list
    tissue: dict
    before: dict
    hard_moves: dict
    soft: list
    faces: np.ndarray
    bary: np.ndarray
    in_region: np.ndarray
    anterior: np.ndarray
    superior: np.ndarray

    def movements(self, displacement: np.ndarray) -> dict[str, dict]:
        """Where each landmark goes for a predicted skin displacement (see :func:`landmark_movements`).

        Parameters
        ----------
        displacement : numpy.ndarray
            (n_skin, 3) predicted displacement of every skin vertex (mm).

        Returns
        -------
        dict of str to dict
            As :func:`landmark_movements`.
        """
        moves = dict(self.hard_moves)
        region = {}
        if self.soft:
            dv = (np.asarray(displacement)[self.faces] * self.bary[:, :, None]).sum(axis=1)
            moves.update(zip(self.soft, dv))
            region = dict(zip(self.soft, self.in_region))
        out: dict[str, dict] = {}
        for n in self.names:
            d = np.asarray(moves[n], dtype=np.float64)
            out[n] = {"tissue": self.tissue[n], "before": self.before[n], "after": self.before[n] + d, "change": d,
                      "change_mm": float(np.linalg.norm(d)), "sagittal_mm": float(d @ self.anterior),
                      "vertical_mm": float(d @ self.superior), "in_region": bool(region.get(n, True))}
        return out


def landmark_probe(model: TissueModel, setup, names=None) -> LandmarkProbe:
    """The measuring of the landmarks of one plan, prepared once for many predictions.

    Parameters
    ----------
    model : TissueModel
        A model with ``cephalometry``.
    setup : SurgerySetup
        The plan resolved on it (:func:`craniosim.surgery.surgery_setup`).
    names : iterable of str, optional
        The landmarks (default: every one found).

    Returns
    -------
    LandmarkProbe
        Its :meth:`~LandmarkProbe.movements` equals :func:`landmark_movements` for any displacement.
    """
    from .cephalometry import LANDMARKS

    ceph = model.cephalometry
    pos = ceph.positions()
    names = [n for n in (pos if names is None else names) if n in pos]
    hard = [n for n in names if LANDMARKS[n][1] == "hard"]
    soft = [n for n in names if LANDMARKS[n][1] == "soft"]
    hard_moves = dict(zip(hard, _hard_moves(setup, np.array([pos[n] for n in hard])))) if hard else {}
    if soft:
        faces, bary, in_region = _skin_sampler(model, np.array([pos[n] for n in soft]))
    else:
        faces, bary, in_region = np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=bool)
    return LandmarkProbe(names=names, tissue={n: LANDMARKS[n][1] for n in names}, before={n: pos[n] for n in names},
                         hard_moves=hard_moves, soft=soft, faces=faces, bary=bary, in_region=in_region,
                         anterior=np.asarray(ceph.frame.anterior, dtype=np.float64),
                         superior=np.asarray(ceph.frame.superior, dtype=np.float64))


def landmark_movements(model: TissueModel, setup, displacement: np.ndarray, names=None) -> dict[str, dict]:
    """Where each cephalometric landmark goes in a prediction.

    Hard-tissue landmarks move rigidly with the segment of their nearest bone face;
    soft-tissue landmarks with the predicted skin at them (barycentric on the nearest
    skin triangle).

    Parameters
    ----------
    model : TissueModel
        A model with ``cephalometry``.
    setup : SurgerySetup
        The plan resolved on it (:func:`craniosim.surgery.surgery_setup`).
    displacement : numpy.ndarray
        (n_skin, 3) predicted displacement of every skin vertex (mm).
    names : iterable of str, optional
        The landmarks (default: every one found).

    Returns
    -------
    dict of str to dict
        Name -> ``tissue`` ("hard"/"soft"), ``before``, ``after``, ``change`` (3-vectors, mm),
        ``change_mm`` (length), ``sagittal_mm`` / ``vertical_mm`` (along the head frame's
        anterior / superior axes) and ``in_region`` (soft: on the modelled skin).
    """
    return landmark_probe(model, setup, names).movements(displacement)


@dataclass(eq=False)
class PreparedValidation:
    """The standard plans resolved on one model and their landmark measuring, found once.

    :func:`validate` with ``prepared=`` and an engine function then costs the engine's
    solves and a few array operations per plan (the calibration evaluates hundreds of
    material sets this way). Made by :func:`prepare_validation`.

    Attributes
    ----------
    model : TissueModel
        The model.
    plans : list of (operation, amount, Plan)
        The plans.
    ratios : dict
        The ratio table.
    setups : list of SurgerySetup
        One per plan.
    probes : list of LandmarkProbe
        One per plan.
    """

    model: TissueModel
    plans: list
    ratios: dict
    setups: list
    probes: list


def _wanted_landmarks(table: dict) -> list[str]:
    return sorted({r[k] for r in table["ratios"] for k in ("soft", "hard")})


def prepare_validation(model: TissueModel, *, plans=None, ratios=None, force: bool = False) -> PreparedValidation:
    """Resolve the standard plans on a model and prepare their landmark measuring once.

    Parameters
    ----------
    model : TissueModel
        A model with cephalometric landmarks.
    plans : list of (operation, amount, Plan), optional
        Default :func:`standard_plans`.
    ratios : dict, optional
        A ratio table (default: the shipped one).
    force : bool
        Allow moves beyond the plan sanity bounds.

    Returns
    -------
    PreparedValidation

    Raises
    ------
    ModelError
        For a model without cephalometric landmarks.
    """
    from .cephalometry import load_clinical_ratios
    from .surgery import surgery_setup

    if getattr(model, "cephalometry", None) is None:
        raise ModelError("the model has no cephalometric landmarks: rebuild it with 'craniosim build' to validate it")
    table = load_clinical_ratios() if ratios is None else ratios
    plans = standard_plans() if plans is None else list(plans)
    wanted = _wanted_landmarks(table)
    setups = [surgery_setup(model, plan, force=force) for _, _, plan in plans]
    probes = [landmark_probe(model, s, wanted) for s in setups]
    return PreparedValidation(model=model, plans=plans, ratios=table, setups=setups, probes=probes)


#: The incisor landmarks and their arch: on an edentulous arch (``Cephalometry.dentate``)
#: the landmark found is the alveolar crest (prosthion, infradentale), not an incisor.
INCISOR_ARCH = {"upper_incisor": "upper", "lower_incisor": "lower"}


def not_measurable_reason(ratio: dict, ceph) -> str:
    """Why a published ratio cannot be compared on this scan ("" when it can).

    Two reasons: a landmark at the edge of the scan's field of view (the point found is the
    scan's edge, not the structure), and an incisor of an edentulous arch (the point found
    is the alveolar crest, and the published ratios are of dentate patients: the lip over an
    edentulous crest has no crown behind it).

    Parameters
    ----------
    ratio : dict
        A ratio of the table (:func:`craniosim.cephalometry.load_clinical_ratios`: its
        ``soft`` and ``hard`` landmark names).
    ceph : Cephalometry
        The scan's landmarks (``landmarks``, ``dentate``).

    Returns
    -------
    str
        The reason, one sentence; "" when the ratio can be measured.

    Examples
    --------
    >>> from craniosim.cephalometry import load_clinical_ratios
    >>> from craniosim.pipeline import phantom_model
    >>> ceph = phantom_model().cephalometry
    >>> lip = next(r for r in load_clinical_ratios()["ratios"] if r["id"] == "lefort1_advancement_labrale_superius")
    >>> not_measurable_reason(lip, ceph)
    ''
    >>> import dataclasses
    >>> not_measurable_reason(lip, dataclasses.replace(ceph, dentate={"upper": False, "lower": True}))[:31]
    'the upper arch is edentulous: u'
    """
    names = (ratio["soft"], ratio["hard"])
    edge = [n for n in names if n in ceph.landmarks and ceph.landmarks[n].at_scan_edge]
    if edge:
        return (f"{' and '.join(edge)} at the edge of the scan's field of view: the point found is the "
                "scan's edge, not the structure")
    bare = [n for n in names if n in INCISOR_ARCH and not ceph.dentate.get(INCISOR_ARCH[n], True)]
    if bare:
        arch = INCISOR_ARCH[bare[0]]
        crest = "prosthion" if arch == "upper" else "infradentale"
        return (f"the {arch} arch is edentulous: {bare[0]} is the alveolar crest ({crest}), and the "
                "published range is of dentate patients")
    return ""


def validate(model: TissueModel, *, engine: str | Callable = DEFAULT_ENGINE, plans=None, ratios=None, force: bool = False,
             name: str = "", prepared: PreparedValidation | None = None, element: str | None = None) -> ValidationResult:
    """Run the standard plans and compare the predicted soft/hard ratios with the literature.

    Parameters
    ----------
    model : TissueModel
        A model with cephalometric landmarks (``model.cephalometry``; built by
        :func:`craniosim.pipeline.build_model`).
    engine : str or callable
        ``"msc"`` or ``"elastic"`` (:data:`craniosim.engine.ENGINES`), or a function ``(model, setup) -> (N, 3) node
        positions`` (a test engine).
    plans : list of (operation, amount, Plan), optional
        Default :func:`standard_plans`.
    ratios : dict, optional
        A ratio table as :func:`craniosim.cephalometry.load_clinical_ratios` returns
        (default: the shipped one).
    force : bool
        Allow moves beyond the plan sanity bounds.
    name : str
        What is validated (shown in the table).
    prepared : PreparedValidation, optional
        The plans, ratio table, setups and landmark measuring found once
        (:func:`prepare_validation`; replaces ``plans`` and ``ratios``); an engine function
        then receives the prepared setups.
    element : str or None
        The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`; None: its
        default); not with MSC or an engine function.

    Returns
    -------
    ValidationResult

    Raises
    ------
    ModelError
        For a model without cephalometric landmarks.
    SolverError
        For an unknown engine or element, or an element named with MSC or an engine function.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> res = validate(phantom_model(), plans=standard_plans()[1:2])
    >>> res.rows[0].plan, res.rows[0].soft, res.rows[0].hard, round(res.rows[0].hard_move_mm, 3)
    ('BSSO setback 6 mm', 'soft_pogonion', 'pogonion', -6.0)
    """
    from .cephalometry import load_clinical_ratios

    if callable(engine):
        if element is not None:
            raise SolverError(f"validate: an element ({element!r}) is the elastic engine's, not an engine function's")
    else:
        element = engine_element(engine, element)
    ceph = getattr(model, "cephalometry", None)
    if ceph is None:
        raise ModelError("the model has no cephalometric landmarks: rebuild it with 'craniosim build' to validate it")
    if prepared is not None:
        table, plans = prepared.ratios, prepared.plans
    else:
        table = load_clinical_ratios() if ratios is None else ratios
        plans = standard_plans() if plans is None else plans
    frame = ceph.frame
    axes = {"anteroposterior": np.asarray(frame.anterior, dtype=np.float64),
            "vertical": np.asarray(frame.superior, dtype=np.float64)}
    wanted = _wanted_landmarks(table)
    rows: list[ValidationRow] = []
    plan_info: list[dict] = []
    warnings: list[str] = []
    eng_name = engine if isinstance(engine, str) else getattr(engine, "__name__", "custom")
    for i, (operation, amount, plan) in enumerate(plans):
        setup, disp, stats, secs = _predict(model, plan, engine, force,
                                            prepared.setups[i] if prepared is not None and callable(engine) else None,
                                            element)
        probe = prepared.probes[i] if prepared is not None else landmark_probe(model, setup, wanted)
        moved = probe.movements(disp)
        info = {"plan": plan.name, "operation": operation, "amount_mm": amount, "solve_s": secs}
        springs = stats.get("springs", {}).get("outside_limits")
        prisms = stats.get("prisms", {})
        inv = prisms.get("inverted_after", 0) - prisms.get("inverted_before", 0) - prisms.get("inverted_across_cut", 0)
        if springs is not None:
            info["springs_outside_limits"] = springs
            info["prisms_inverted_outside_cut"] = int(max(inv, 0))
            if springs:
                warnings.append(f"{plan.name}: {springs} springs end outside their limits")
            if inv > 0:
                warnings.append(f"{plan.name}: {inv} prisms inverted away from the osteotomy")
        plan_info.append(info)
        for r in table["ratios"]:
            if r["operation"] != operation or r["soft"] not in moved or r["hard"] not in moved:
                continue
            lo, hi = r["range"]
            d = axes.get(r["direction"], axes["anteroposterior"])
            h = float(moved[r["hard"]]["change"] @ d)
            s = float(moved[r["soft"]]["change"] @ d)
            ratio = s / h if abs(h) >= MIN_HARD_MOVE_MM else float("nan")
            note = not_measurable_reason(r, ceph)
            rows.append(ValidationRow(
                plan=plan.name, operation=operation, amount_mm=float(amount), ratio_id=r["id"], soft=r["soft"],
                hard=r["hard"], direction=r["direction"], hard_move_mm=h, soft_move_mm=s, ratio=ratio,
                low=float(lo), high=float(hi), typical=float(r["typical"]),
                inside=bool(not note and math.isfinite(ratio) and lo <= ratio <= hi),
                sources=[citation(k2, table["sources"]) for k2 in r["sources"]], verified=str(r.get("verified", "")),
                soft_in_region=moved[r["soft"]]["in_region"], measurable=not note, note=note,
            ))
    return ValidationResult(rows=rows, engine=str(eng_name), model=name, plans=plan_info, warnings=warnings,
                            element=element)
