"""Many cases at once: a cohort batch on Dask, from one laptop to a cluster.

:func:`read_cases` reads a CASES file (CSV or YAML) into :class:`CaseSpec` objects;
:func:`run_case` runs one case (CT -> model -> every plan) into its own
folder, exactly as ``craniosim build`` and ``craniosim simulate`` write theirs; and
:func:`run_batch` runs every case on a Dask cluster (``dask.distributed``: a
``LocalCluster`` by default, or an existing scheduler), then writes the cohort table
(``cohort.csv``, ``cohort.parquet``) and ``cohort.html``.

Output folder::

    DIR/<case id>/model/                 as 'craniosim build ... --out' writes it
    DIR/<case id>/plans/<plan label>/    as 'craniosim simulate ... --out' writes it
    DIR/<case id>/case.json              the case's record (status, numbers, errors)
    DIR/cohort.csv, cohort.parquet       one row per case x plan
    DIR/cohort.html                      the cohort summary with plots
    DIR/batch.json                       what ran, with which settings

Robustness: every case is written into a temporary sibling folder and renamed into
place when complete, so a case folder is either absent or whole. A case that fails is
recorded (``case.json`` with ``status: failed`` and a one-line ``error``) and the other
cases go on; a plan that fails is recorded in its row (``status: failed``) and the
case's other plans go on (``status: partial``). ``--resume`` skips every case whose
folder is complete (``ok`` or ``partial``) for the same inputs, runs the others again,
and removes half-written temporary folders left by an interrupted run. Every solve is
deterministic and each case depends only on its own inputs, so the same CASES give the
same outputs (all but the timing fields) whatever the number of workers.

CASES formats
-------------
CSV: a header row, then one case per row. Columns ``id`` and ``ct`` are required;
``plans`` (items ``PRESET[:AMOUNT]`` or a plan file, separated by ``;``), ``landmarks``,
``engine``, ``element`` (the elastic engine's), ``materials``, ``spacing`` (phantom voxel size, mm) and ``force`` are
optional; every other column is a :func:`craniosim.pipeline.build_model` option
(``skin_faces``, ``bone_faces``, ``region``, ...; cells are read as YAML scalars). An
empty cell takes the default.

YAML: a list of cases, or ``{defaults: {...}, cases: [...]}``; each case a mapping with
the same keys, build options under ``options``, ``plans`` a list of ``PRESET[:AMOUNT]``
strings, plan files or ``{preset: NAME, amount: X}`` mappings.

``ct`` is a CT path (DICOM folder or image file) or ``phantom:N`` (the built-in phantom,
variant N; see :func:`craniosim.phantom.make_phantom`). Relative paths are relative to
the CASES file. Without ``plans`` a case runs ``setback:6``.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import html
import io
import json
import logging
import math
import os
import re
import shutil
import socket
import sys
import threading
import time
import traceback
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .elastic import ELEMENTS
from .engine import DEFAULT_ENGINE, ENGINES, engine_element
from .errors import CraniosimError, InputError
from .output import jsonable, output_dir, output_file
from .version import __version__

__all__ = ["CaseSpec", "PlanSpec", "read_cases", "run_case", "run_batch", "cohort_rows", "write_cohort",
           "cohort_html", "worker_environment", "DEFAULT_PLANS"]

log = logging.getLogger("craniosim")

#: Plans a case runs when its CASES entry names none.
DEFAULT_PLANS = ("setback:6",)
#: Environment of every local worker process: one thread each for OpenMP, BLAS, numba,
#: ITK and VTK, so N single-threaded workers use N cores and do not oversubscribe them.
_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS": "1",
    "VTK_SMP_MAX_THREADS": "1",
}
_TOPIC = "craniosim-batch"
_CASE_FILE = "case.json"
_VALIDATION_DIR = "validation"
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_RESERVED = ("cohort.csv", "cohort.parquet", "cohort.html", "batch.json")
_BASE_KEYS = ("id", "ct", "plans", "landmarks", "engine", "element", "materials", "spacing", "force", "accept_anatomy")


def worker_environment() -> dict[str, str]:
    """The environment variables every local worker process starts with.

    Returns
    -------
    dict of str to str
        Thread counts pinned to 1 (OpenMP, OpenBLAS, MKL, numba, ITK, VTK).

    Examples
    --------
    >>> worker_environment()["OMP_NUM_THREADS"]
    '1'
    """
    return dict(_THREAD_ENV)


# ---------------------------------------------------------------------------------------
# the cases


@dataclass(frozen=True)
class PlanSpec:
    """One plan of a case: a preset with its amount, or a plan file.

    Attributes
    ----------
    label : str
        Folder name of the plan's outputs (unique within the case).
    preset : str or None
        A preset of :data:`craniosim.plan.PRESETS`.
    amount : float or None
        The preset's size (mm, degrees for ``mouth_opening``).
    path : str or None
        A plan file (YAML/JSON), absolute.
    """

    label: str
    preset: str | None = None
    amount: float | None = None
    path: str | None = None

    def plan(self):
        """The :class:`craniosim.plan.Plan` (raises :class:`~craniosim.errors.PlanError`).

        Returns
        -------
        craniosim.plan.Plan
            The plan read from ``path``, or else the ``preset`` with ``amount`` (mm).
        """
        from .plan import load_plan, preset

        return load_plan(self.path) if self.path else preset(self.preset, self.amount)


@dataclass(frozen=True)
class CaseSpec:
    """One case of a batch.

    Attributes
    ----------
    id : str
        Case name (letters, digits, ``.``, ``_``, ``-``): its folder's name.
    ct : str
        A CT path (absolute) or ``phantom:N``.
    plans : tuple of PlanSpec
        The plans, in order.
    landmarks : str or None
        Landmark file (3D Slicer markups JSON): cephalometric landmarks replacing the
        detected ones, as ``craniosim build --landmarks FILE``.
    engine : str or None
        Solver engine (:data:`craniosim.engine.ENGINES`; None: the default engine).
    materials : str or None
        Per-layer materials file (JSON), as ``craniosim build --materials``.
    spacing : float or None
        Phantom voxel size (mm; phantom cases only, default 1).
    force : bool
        Allow plan moves beyond the sanity bounds.
    accept_anatomy : bool
        Build even when an anatomy check fails (as ``--accept-anatomy``).
    options : tuple of (str, object)
        :func:`craniosim.pipeline.build_model` options, sorted by name.
    source : str
        Where the case was read (file and row), for messages.
    element : str or None
        The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`; None: its
        default; not with the msc engine).
    """

    id: str
    ct: str
    plans: tuple[PlanSpec, ...]
    landmarks: str | None = None
    engine: str | None = None
    materials: str | None = None
    spacing: float | None = None
    force: bool = False
    accept_anatomy: bool = False
    options: tuple[tuple[str, Any], ...] = ()
    source: str = field(default="", compare=False)
    element: str | None = None

    def solver(self) -> tuple[str, str | None]:
        """The case's engine and element, defaults filled in (the element None for MSC).

        Returns
        -------
        tuple of (str, str or None)
        """
        engine = self.engine or DEFAULT_ENGINE
        return engine, engine_element(engine, self.element)

    @property
    def phantom_variant(self) -> int | None:
        """The phantom variant of a ``phantom:N`` case, else None."""
        if not self.ct.startswith("phantom:"):
            return None
        return int(self.ct.split(":", 1)[1])

    def to_dict(self) -> dict:
        """The case as plain data (what its fingerprint covers).

        Returns
        -------
        dict
            The case's fields without ``source``, JSON-serialisable.
        """
        d = asdict(self)
        d.pop("source")
        d["options"] = dict(self.options)
        return jsonable(d)

    def fingerprint(self) -> str:
        """A hash of the case's inputs and the craniosim version (resume compares it).

        Returns
        -------
        str
            The first 16 hex digits of the SHA-256 of the case and the version.
        """
        text = json.dumps({"case": self.to_dict(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _build_option_names() -> set[str]:
    import dataclasses

    from .pipeline import SegmentOptions, SurfaceOptions, TissueOptions

    names = set()
    for kind in (SegmentOptions, SurfaceOptions, TissueOptions):
        names |= {f.name for f in dataclasses.fields(kind)}
    return names - {"materials", "landmarks"}


def _plan_specs(items: Any, base: Path, where: str) -> tuple[PlanSpec, ...]:
    from .errors import PlanError
    from .plan import PRESETS, preset

    if items is None or items == "" or items == []:
        items = list(DEFAULT_PLANS)
    if isinstance(items, str):
        items = [t for t in re.split(r"[;\s]+", items) if t]
    if not isinstance(items, list):
        raise InputError(f"{where}: plans must be a list, got {type(items).__name__}")
    specs, seen = [], set()
    for it in items:
        if isinstance(it, dict):
            unknown = set(it) - {"preset", "amount", "file", "label"}
            if unknown:
                raise InputError(f"{where}: unknown plan key(s) {', '.join(sorted(unknown))}")
            name, amount, path, label = it.get("preset"), it.get("amount"), it.get("file"), it.get("label")
        elif isinstance(it, str):
            label = None
            if it.lower().endswith((".yaml", ".yml", ".json")):
                name, amount, path = None, None, it
            else:
                name, _, a = it.partition(":")
                path = None
                try:
                    amount = float(a) if a else None
                except ValueError:
                    raise InputError(f"{where}: plan {it!r}: the amount after ':' must be a number") from None
        else:
            raise InputError(f"{where}: a plan must be PRESET[:AMOUNT], a plan file or a mapping, got {it!r}")
        if path is not None:
            p = Path(path) if Path(path).is_absolute() else base / path
            path = str(p.resolve())
            auto = p.stem
        else:
            if name is None:
                raise InputError(f"{where}: a plan needs a preset or a file")
            try:
                preset(str(name), None if amount is None else float(amount))
            except PlanError:
                raise InputError(f"{where}: unknown preset {name!r} (known: {', '.join(PRESETS)})") from None
            except (TypeError, ValueError):
                raise InputError(f"{where}: plan {name!r}: the amount must be a number, got {amount!r}") from None
            name = str(name)
            amount = None if amount is None else float(amount)
            auto = name if amount is None else f"{name}_{amount:g}"
        label = str(label) if label else re.sub(r"[^A-Za-z0-9._-]+", "_", auto)
        base_label, k = label, 2
        while label in seen:
            label, k = f"{base_label}-{k}", k + 1
        seen.add(label)
        specs.append(PlanSpec(label, None if path else name, None if path else amount, path))
    return tuple(specs)


def _case(raw: dict, base: Path, where: str, option_names: set[str]) -> CaseSpec:
    raw = dict(raw)
    cid = raw.pop("id", None)
    if cid is None or str(cid).strip() == "":
        raise InputError(f"{where}: a case needs an 'id'")
    cid = str(cid).strip()
    if not _ID_RE.match(cid):
        raise InputError(f"{where}: case id {cid!r} must be letters, digits, '.', '_' or '-' (a folder name)")
    if cid.lower() in _RESERVED:
        raise InputError(f"{where}: case id {cid!r} is the name of a batch file; choose another")
    ct = raw.pop("ct", None)
    if ct is None or str(ct).strip() == "":
        raise InputError(f"{where}: case {cid!r} needs a 'ct' (a CT path or phantom:N)")
    ct = str(ct).strip()
    spacing = raw.pop("spacing", None)
    if ct.startswith("phantom"):
        m = re.fullmatch(r"phantom(?::(\d+))?", ct)
        if not m:
            raise InputError(f"{where}: case {cid!r}: write the phantom as phantom:N (N = 0, 1, 2, ...), got {ct!r}")
        ct = f"phantom:{int(m.group(1) or 0)}"
        if spacing is not None:
            try:
                spacing = float(spacing)
            except (TypeError, ValueError):
                raise InputError(f"{where}: case {cid!r}: spacing must be a number, got {spacing!r}") from None
            if not 0.5 <= spacing <= 4.0:
                raise InputError(f"{where}: case {cid!r}: phantom spacing must be within 0.5..4 mm, got {spacing:g}")
    else:
        if spacing is not None:
            raise InputError(f"{where}: case {cid!r}: 'spacing' applies to phantom cases only")
        p = Path(ct).expanduser()
        ct = str((p if p.is_absolute() else base / p).resolve())

    def path_of(key: str) -> str | None:
        v = raw.pop(key, None)
        if v is None or str(v).strip() == "":
            return None
        p = Path(str(v).strip()).expanduser()
        return str((p if p.is_absolute() else base / p).resolve())

    landmarks, materials = path_of("landmarks"), path_of("materials")
    engine = raw.pop("engine", None)
    engine = None if engine is None or str(engine).strip() == "" else str(engine).strip()
    if engine is not None and engine not in ENGINES:
        raise InputError(f"{where}: case {cid!r}: unknown engine {engine!r} (known: {', '.join(ENGINES)})")
    element = raw.pop("element", None)
    element = None if element is None or str(element).strip() == "" else str(element).strip()
    if element is not None and element not in ELEMENTS:
        raise InputError(f"{where}: case {cid!r}: unknown element {element!r} (known: {', '.join(ELEMENTS)})")
    if element is not None and (engine or DEFAULT_ENGINE) == "msc":
        raise InputError(f"{where}: case {cid!r}: element {element!r} is the elastic engine's; the msc engine has none")
    force, accept = (_flag(raw.pop(k, False), k, where) for k in ("force", "accept_anatomy"))
    plans = _plan_specs(raw.pop("plans", None), base, f"{where}: case {cid!r}")
    options = dict(raw.pop("options", None) or {})
    for k in list(raw):  # CSV: every other column is a build option
        options[k] = raw.pop(k)
    unknown = sorted(set(options) - option_names)
    if unknown:
        raise InputError(f"{where}: case {cid!r}: unknown option(s) {', '.join(unknown)}")
    from .pipeline import BuildOptions

    try:
        BuildOptions.from_kwargs(**options, landmark_overrides=landmarks).validate()  # also reads the landmark file
    except (CraniosimError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: case {cid!r}: {str(exc).splitlines()[0]}") from None
    opts = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in options.items()))
    return CaseSpec(cid, ct, plans, landmarks, engine, materials, spacing, force, accept, opts, where, element)


def _flag(value: Any, key: str, where: str) -> bool:
    if isinstance(value, bool):
        return value
    if value is None or (isinstance(value, str) and value.strip().lower() in ("", "0", "false", "no", "n")):
        return False
    if isinstance(value, str) and value.strip().lower() in ("1", "true", "yes", "y"):
        return True
    if isinstance(value, int):
        return bool(value)
    raise InputError(f"{where}: {key} must be true or false, got {value!r}")


def _yaml_scalar(text: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def read_cases(path: str | os.PathLike) -> list[CaseSpec]:
    """Read a CASES file (CSV or YAML; see the module notes).

    Parameters
    ----------
    path : str or os.PathLike
        ``.csv``, ``.yaml`` / ``.yml`` (or ``.json``).

    Returns
    -------
    list of CaseSpec
        In file order.

    Raises
    ------
    InputError
        For a missing or malformed file, a duplicate or unsafe id, an unknown preset,
        option or engine; the message names the file and the row.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "cases.csv"
    >>> _ = p.write_text("id,ct,plans,skin_faces\\np1,phantom:1,setback:6;advancement:4,3000\\n")
    >>> [(c.id, c.ct, [s.label for s in c.plans], dict(c.options)) for c in read_cases(p)]
    [('p1', 'phantom:1', ['setback_6', 'advancement_4'], {'skin_faces': 3000})]
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: no such CASES file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({exc})") from None
    base = p.resolve().parent
    names = _build_option_names()
    raws: list[tuple[dict, str]] = []
    if p.suffix.lower() == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        if not reader.fieldnames or "id" not in reader.fieldnames or "ct" not in reader.fieldnames:
            raise InputError(f"{p}: a CASES CSV needs a header row with at least 'id' and 'ct'")
        for row_no, row in enumerate(reader, start=2):
            if None in row:
                raise InputError(f"{p}:{row_no}: more cells than header columns")
            if not any((v or "").strip() for v in row.values()):
                continue
            raw: dict[str, Any] = {}
            for k, v in row.items():
                k = k.strip()
                v = (v or "").strip()
                if v == "":
                    continue
                raw[k] = v if k in ("id", "ct", "plans", "landmarks", "engine", "element", "materials") else _yaml_scalar(v)
            raws.append((raw, f"{p}:{row_no}"))
    elif p.suffix.lower() in (".yaml", ".yml", ".json"):
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InputError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
        defaults: dict = {}
        if isinstance(doc, dict):
            unknown = set(doc) - {"defaults", "cases"}
            if unknown or "cases" not in doc:
                raise InputError(f"{p}: expected a list of cases or a mapping with 'cases' (and 'defaults')")
            defaults = doc.get("defaults") or {}
            doc = doc["cases"]
            if not isinstance(defaults, dict):
                raise InputError(f"{p}: 'defaults' must be a mapping")
        if not isinstance(doc, list):
            raise InputError(f"{p}: expected a list of cases")
        for i, item in enumerate(doc, start=1):
            if not isinstance(item, dict):
                raise InputError(f"{p}: case {i}: expected a mapping, got {type(item).__name__}")
            raw = {**defaults, **item}
            if "spacing" not in item and not str(raw.get("ct", "")).strip().startswith("phantom"):
                raw.pop("spacing", None)  # a default phantom spacing does not apply to a CT
            if isinstance(defaults.get("options"), dict) and isinstance(item.get("options"), dict):
                raw["options"] = {**defaults["options"], **item["options"]}
            unknown = set(raw) - set(_BASE_KEYS) - {"options"}
            if unknown:
                raise InputError(f"{p}: case {i}: unknown key(s) {', '.join(sorted(unknown))} (build options go "
                                 "under 'options')")
            raws.append((raw, f"{p}: case {i}"))
    else:
        raise InputError(f"{p}: CASES must be .csv, .yaml, .yml or .json")
    cases, seen = [], {}
    for raw, where in raws:
        c = _case(raw, base, where, names)
        if c.id in seen:
            raise InputError(f"{where}: duplicate case id {c.id!r} (first at {seen[c.id]})")
        seen[c.id] = where
        cases.append(c)
    if not cases:
        raise InputError(f"{p}: no cases")
    return cases


# ---------------------------------------------------------------------------------------
# one case


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    if isinstance(exc, CraniosimError):
        return msg or type(exc).__name__
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


def _load_volume(spec: CaseSpec):
    from .volume import load_ct

    v = spec.phantom_variant
    if v is None:
        return load_ct(spec.ct), None
    from .phantom import make_phantom

    ph = make_phantom(spacing=1.0 if spec.spacing is None else spec.spacing, variant=v)
    return ph.volume, ph


def _build_options(spec: CaseSpec):
    from .pipeline import BuildOptions
    from .tissue import read_materials

    options = dict(spec.options)
    if spec.materials:
        options["materials"] = read_materials(spec.materials)
    if spec.landmarks:
        options["landmark_overrides"] = spec.landmarks  # as 'craniosim build --landmarks FILE'
    return BuildOptions.from_kwargs(**{k: list(v) if isinstance(v, tuple) else v for k, v in options.items()})


def _simulate(model, plan, spec: CaseSpec):
    from .simulate import simulate

    engine, element = spec.solver()
    return simulate(model, plan, force=spec.force, engine=engine, element=element)


def _plan_record(ps: PlanSpec, summary: dict, t_total: float) -> dict:
    timing = dict(summary.get("timing_s", {}))
    timing["total"] = t_total
    return {
        "label": ps.label,
        "status": "ok",
        "error": None,
        "name": summary["plan"]["name"],
        "folder": f"plans/{ps.label}",
        "moved_segments": summary.get("moved_segments"),
        "displacement_mm": summary.get("displacement_mm"),
        "prisms": summary.get("prisms"),
        "springs": summary.get("springs"),
        "nodes": summary.get("nodes"),
        "timing_s": timing,
    }


_MODEL_KEYS = ("nodes", "springs", "prisms", "node_layers", "region_vertices", "skin_triangles", "bone_triangles",
               "prisms_inverted", "prisms_degenerate", "prisms_overlapping", "triangles_dropped_inverted",
               "hit_fraction", "fills")


def _model_record(model) -> dict:
    info = model.info
    rec = {k: info.get(k) for k in _MODEL_KEYS}
    rec["thickness_median_mm"] = (info.get("thickness_mm") or {}).get("median")
    return jsonable(rec)


def run_case(spec: CaseSpec, out_dir: str | os.PathLike, *, pictures: bool = True, frames: int = 10,
             report: Callable[[str, str, str], None] | None = None, overwrite: bool = False) -> dict:
    """Run one case: CT -> model -> every plan, into ``out_dir/<id>``.

    The model folder is written as ``craniosim build`` writes it, each plan's folder as
    ``craniosim simulate`` writes it (from the saved model, reloaded); all of it as one
    output (:func:`craniosim.output.output_dir`: a temporary sibling folder moved into
    place when complete, with the manifest of craniosim's files), so the case folder is
    whole or as it was. A failure is recorded, not raised.

    Parameters
    ----------
    spec : CaseSpec
        The case.
    out_dir : str or os.PathLike
        The batch folder.
    pictures : bool
        Render each plan's pictures.
    frames : int
        Animation frames for rotation plans.
    report : callable, optional
        Called ``report(event, case_id, plan_label)`` with ``"plan"`` after each plan.
    overwrite : bool
        Replace what craniosim wrote in an existing case folder (an earlier run's).

    Returns
    -------
    dict
        The case record, also written to ``case.json``: ``status`` (``ok``, ``partial``
        when a plan failed, ``failed``), ``error`` (one line), model numbers, per-plan
        records and timings (s).
    """
    out = Path(out_dir).resolve()
    engine, element = spec.solver()
    rec: dict[str, Any] = {"id": spec.id, "status": "failed", "error": None, "fingerprint": spec.fingerprint(),
                           "craniosim_version": __version__, "case": spec.to_dict(),
                           "engine": engine, "element": element, "input": {}, "model": None,
                           "plans": [], "timing_s": {}}
    t_case = time.perf_counter()
    protect = [p for p in (spec.ct, spec.materials, spec.landmarks, *(ps.path for ps in spec.plans)) if p]
    if spec.phantom_variant is not None:
        protect = protect[1:]
    try:
        with output_dir(out / spec.id, overwrite=overwrite, protect=protect, option=f"case {spec.id}") as tmp:
            _run_case_into(tmp, spec, rec, pictures=pictures, frames=frames, report=report)
            rec["timing_s"]["total"] = time.perf_counter() - t_case
            (tmp / _CASE_FILE).write_text(json.dumps(jsonable(rec), indent=2))
    except CraniosimError as exc:  # the case folder itself cannot be written: say so, write nothing
        rec.update(status="failed", error=f"output: {_one_line(exc)}", plans=[], model=None)
        rec["timing_s"]["total"] = time.perf_counter() - t_case
    return jsonable(rec)


def _run_case_into(tmp: Path, spec: CaseSpec, rec: dict, *, pictures: bool, frames: int, report) -> None:
    """The body of :func:`run_case`: everything into the case's temporary folder ``tmp``."""
    from .report import write_result
    from .tissue import load_model, save_model

    stage = "load"
    try:
        t = time.perf_counter()
        volume, phantom = _load_volume(spec)
        load_s = time.perf_counter() - t
        if phantom is not None:
            rec["input"]["phantom"] = asdict(phantom.params)
        rec["input"]["shape_kji"] = list(volume.hu.shape)
        rec["input"]["spacing_mm"] = [float(s) for s in volume.spacing]
        stage = "build"
        from .pipeline import build_model

        t = time.perf_counter()
        model = build_model(volume, _build_options(spec), accept_anatomy=spec.accept_anatomy)
        model.info.setdefault("timing_s", {})["load"] = load_s
        model.info["input"] = volume.metadata
        model.info["input_name"] = spec.ct if spec.phantom_variant is not None else Path(spec.ct).name
        save_model(model, tmp / "model")
        rec["timing_s"]["load"] = load_s
        rec["timing_s"]["build"] = time.perf_counter() - t
        rec["model"] = _model_record(model)
        model = load_model(tmp / "model")  # as 'craniosim simulate MODEL' does
    except Exception as exc:  # noqa: BLE001 -- recorded, the batch goes on
        rec["error"] = f"{stage}: {_one_line(exc)}"
        log.debug("case %s failed:\n%s", spec.id, traceback.format_exc())
        for child in list(tmp.iterdir()):  # no partial output: only the record
            shutil.rmtree(child) if child.is_dir() else child.unlink()
        return
    failed = 0
    for ps in spec.plans:
        t = time.perf_counter()
        try:
            plan = ps.plan()
            res = _simulate(model, plan, spec)
            summary = write_result(res, tmp / "plans" / ps.label, pictures=pictures, n_frames=frames)
            rec["plans"].append(_plan_record(ps, summary, time.perf_counter() - t))
        except Exception as exc:  # noqa: BLE001 -- recorded, the other plans go on
            failed += 1
            rec["plans"].append({"label": ps.label, "status": "failed", "error": _one_line(exc),
                                 "folder": None, "timing_s": {"total": time.perf_counter() - t}})
            log.debug("case %s plan %s failed:\n%s", spec.id, ps.label, traceback.format_exc())
            shutil.rmtree(tmp / "plans" / ps.label, ignore_errors=True)
        if report is not None:
            report("plan", spec.id, ps.label)
    errors = [f"plan {p['label']}: {p['error']}" for p in rec["plans"] if p["status"] == "failed"]
    rec["validation"] = _validate_case(model, spec, tmp / _VALIDATION_DIR)
    if rec["validation"]["status"] != "ok":
        failed += 1
        errors.append(f"validation: {rec['validation']['error']}")
    if report is not None:
        report("plan", spec.id, _VALIDATION_DIR)
    rec["status"] = "ok" if failed == 0 else "partial"
    if failed:
        rec["error"] = errors[0] + (f" (and {failed - 1} more)" if failed > 1 else "")


def _validate_case(model, spec: CaseSpec, out: Path) -> dict:
    """Run the clinical validation of a case's model into ``out``, as ``craniosim validate MODEL --out DIR``.

    Parameters
    ----------
    model : TissueModel
        The case's model (reloaded from its folder).
    spec : CaseSpec
        The case (its engine and ``force``).
    out : Path
        The validation folder (``validation.json``, ``validation.md``, ``report.html``).

    Returns
    -------
    dict
        ``status`` (``ok`` or ``failed``), ``error`` (one line), ``folder``, ``timing_s``
        and ``plans``: per standard plan its name, operation, amount (mm), solve time (s)
        and ``validation`` entries (``id``, ``ratio``, ``lo``, ``hi``, ``typical``,
        ``in_range``: None where the scan cannot measure the ratio, ``soft``, ``hard``,
        ``note``: why not) that :func:`cohort_rows` turns into columns; ``n_inside``,
        ``n_ratios`` and ``n_measurable`` count the rows.
    """
    from .report import write_validation
    from .validate import validate

    t = time.perf_counter()
    try:
        # the name 'craniosim validate' gives the saved model: its input name, else its folder's
        name = str(model.info.get("input_name") or "model")
        engine, element = spec.solver()
        result = validate(model, engine=engine, force=spec.force, name=name, element=element)
        write_validation(result, out)
    except Exception as exc:  # noqa: BLE001 -- recorded, the batch goes on
        log.debug("case %s validation failed:\n%s", spec.id, traceback.format_exc())
        shutil.rmtree(out, ignore_errors=True)
        return {"status": "failed", "error": _one_line(exc), "folder": None, "plans": [],
                "timing_s": {"total": time.perf_counter() - t}}
    plans = []
    for info in result.plans:
        entries = [{"id": r.ratio_id, "ratio": r.ratio if math.isfinite(r.ratio) else None, "lo": r.low,
                    "hi": r.high, "typical": r.typical, "in_range": bool(r.inside) if r.measurable else None,
                    "soft": r.soft, "hard": r.hard, "note": r.note}
                   for r in result.rows if r.plan == info["plan"]]
        plans.append({"name": info["plan"], "operation": info["operation"], "amount_mm": info["amount_mm"],
                      "timing_s": {"solve": info.get("solve_s")}, "validation": entries})
    return {"status": "ok", "error": None, "folder": _VALIDATION_DIR, "n_inside": len(result.rows) - len(result.outside),
            "n_ratios": len(result.rows), "n_measurable": len(result.rows) - len(result.not_measurable),
            "timing_s": {"total": time.perf_counter() - t}, "plans": plans}


def _limit_threads() -> None:
    """One thread for the libraries that read their count at run time (in a worker)."""
    try:
        import SimpleITK as sitk

        sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(1)
    except Exception:  # noqa: BLE001 -- best effort
        pass


def _case_task(spec: CaseSpec, out_dir: str, pictures: bool, frames: int, limit_threads: bool,
               overwrite: bool) -> dict:
    """The Dask task of one case (runs on a worker)."""
    if limit_threads:
        _limit_threads()
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        worker = None

    def report(event: str, case_id: str, label: str) -> None:
        if worker is not None:
            worker.log_event(_TOPIC, {"event": event, "case": case_id, "plan": label})

    return run_case(spec, out_dir, pictures=pictures, frames=frames, report=report, overwrite=overwrite)


# ---------------------------------------------------------------------------------------
# the batch folder


def _read_record(out: Path, case_id: str) -> dict | None:
    try:
        return json.loads((out / case_id / _CASE_FILE).read_text())
    except (OSError, ValueError):
        return None


def _finished(out: Path, spec: CaseSpec) -> dict | None:
    """The record of a complete case folder for the same inputs, else None."""
    rec = _read_record(out, spec.id)
    if rec and rec.get("status") in ("ok", "partial") and rec.get("fingerprint") == spec.fingerprint():
        return rec
    return None


def _clean_temporaries(out: Path) -> list[str]:
    removed = []
    for p in sorted(out.glob(".*.craniosim-*")):  # output_dir's temporaries (and set-aside old files)
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p.name)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def _lock(out: Path):
    """One batch at a time in a folder (``.batch.lock`` holds host and pid)."""
    path = out / ".batch.lock"
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                host, pid = path.read_text().split()
                alive = host != socket.gethostname() or _pid_alive(int(pid))
            except (OSError, ValueError):
                alive = False
            if alive:
                raise InputError(f"{out}: another batch is writing here ({path.read_text().strip()}); "
                                 f"remove {path.name} if it is gone") from None
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(me)
        break
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------
# progress


class _Bar:
    """A progress bar over cases and plans on stderr (a line per case when not a terminal)."""

    def __init__(self, cases: list[CaseSpec], *, quiet: bool, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = self.stream.isatty()
        self.plans_of = {c.id: len(c.plans) + 1 for c in cases}  # + its validation
        self.n_cases, self.n_plans = len(cases), sum(self.plans_of.values())
        self.counted: dict[str, int] = {}
        self.finished: set[str] = set()
        self.cases = self.plans = self.failed = 0
        self.t0 = time.perf_counter()
        self.lock = threading.Lock()

    def _draw(self) -> None:
        if self.quiet or not self.tty:
            return
        frac = self.plans / self.n_plans if self.n_plans else 1.0
        fill = int(round(frac * 30))
        self.stream.write(f"\r\033[K[{'#' * fill}{'.' * (30 - fill)}] cases {self.cases}/{self.n_cases}  plans "
                          f"{self.plans}/{self.n_plans}  failed {self.failed}  {time.perf_counter() - self.t0:6.1f} s")
        self.stream.flush()

    def plan(self, case_id: str) -> None:
        """One plan of a running case is done."""
        with self.lock:
            k = self.counted.get(case_id, 0)
            if case_id in self.finished or k >= self.plans_of.get(case_id, 0):
                return
            self.counted[case_id] = k + 1
            self.plans += 1
            self._draw()

    def case(self, rec: dict, skipped: bool = False) -> None:
        """A case is done (or skipped): its plans all count as done."""
        with self.lock:
            cid = rec["id"]
            self.finished.add(cid)
            self.plans += self.plans_of.get(cid, 0) - self.counted.get(cid, 0)
            self.counted[cid] = self.plans_of.get(cid, 0)
            self.cases += 1
            self.failed += rec.get("status") == "failed"
            if not self.quiet and not self.tty:
                what = "skipped (complete)" if skipped else str(rec.get("status"))
                err = f": {rec['error']}" if rec.get("error") and not skipped else ""
                self.stream.write(f"craniosim: [{self.cases}/{self.n_cases}] case {cid} {what}{err}\n")
                self.stream.flush()
            self._draw()

    def done(self) -> None:
        if not self.quiet and self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------------------
# the cohort table

_ROW_HEAD = ("case", "plan", "status", "error", "plan_name", "ct", "phantom_variant", "jaw_class", "engine", "element")


def _flat(prefix: str, d: Any, out: dict) -> None:
    if isinstance(d, dict):
        for k, v in d.items():
            _flat(f"{prefix}_{k}" if prefix else str(k), v, out)
    elif isinstance(d, (list, tuple)):
        return
    else:
        out[prefix] = d


def _slug(name: str) -> str:
    """``"BSSO setback 6 mm"`` -> ``"bsso_setback_6_mm"`` (a plan name as a row label)."""
    return re.sub(r"[^a-z0-9.]+", "_", name.lower()).strip("_")


def cohort_rows(records: list[dict]) -> list[dict]:
    """One row per case x plan (a failed case: one row) from case records.

    Parameters
    ----------
    records : list of dict
        Case records (:func:`run_case`), in CASES order.

    Returns
    -------
    list of dict
        Rows with the same keys: case and plan identity, status and error, timings
        (``time_*_s``), model quality (``model_*``), per-region skin displacement
        (``disp_<region>_<max|mean|p95>`` mm), prism and spring numbers after the solve,
        and the validation ratios of the plan's ``validation`` entries (``ratio_<id>``, and
        ``ratio_<id>_lo``, ``_hi``, ``_typical``, ``_in_range``). The case's clinical
        validation (``record["validation"]``) adds one row per standard plan, labelled
        ``validation/<plan>`` (a failed validation: one ``validation`` row with its error).
    """
    rows = []
    for rec in records:
        case = rec.get("case", {})
        ph = (rec.get("input") or {}).get("phantom") or {}
        base = {
            "case": rec["id"],
            "ct": case.get("ct"),
            "phantom_variant": ph.get("variant"),
            "jaw_class": ph.get("jaw_class"),
            "engine": rec.get("engine") or case.get("engine") or DEFAULT_ENGINE,
            "element": rec.get("element"),
        }
        common: dict[str, Any] = {}
        _flat("model", rec.get("model") or {}, common)
        for k in ("load", "build"):
            common[f"time_{k}_s"] = (rec.get("timing_s") or {}).get(k)
        plans = list(rec.get("plans") or [])
        val = rec.get("validation") or {}
        if plans and val.get("status") == "failed":
            plans.append({"label": _VALIDATION_DIR, "status": "failed", "error": val.get("error"),
                          "timing_s": val.get("timing_s")})
        for vp in val.get("plans") or []:  # the standard plans of 'craniosim validate': one row each
            plans.append({"label": f"{_VALIDATION_DIR}/{_slug(vp['name'])}", "status": "ok", "error": None,
                          "name": vp["name"], "timing_s": vp.get("timing_s"), "validation": vp.get("validation")})
        if not plans:
            rows.append({**base, "plan": None, "status": rec.get("status"), "error": rec.get("error"),
                         "plan_name": None, **common})
            continue
        for p in plans:
            row = {**base, "plan": p["label"], "status": p["status"], "error": p.get("error"),
                   "plan_name": p.get("name"), **common}
            for k, v in (p.get("timing_s") or {}).items():
                row[f"time_{k}_s"] = v
            for region, s in (p.get("displacement_mm") or {}).items():
                for stat in ("max", "mean", "p95"):
                    row[f"disp_{region}_{stat}"] = s.get(stat) if isinstance(s, dict) else None
            for group in ("prisms", "springs"):
                for k, v in (p.get(group) or {}).items():
                    if isinstance(v, dict):  # counts by name (the folds by facial region): a column each
                        for name, x in v.items():
                            row[f"{group}_{k}_{name}"] = x
                    else:
                        row[f"{group}_{k}"] = v
            for r in p.get("validation") or []:
                rid = r["id"]
                row[f"ratio_{rid}"] = r.get("ratio")
                row[f"ratio_{rid}_lo"] = r.get("lo")
                row[f"ratio_{rid}_hi"] = r.get("hi")
                row[f"ratio_{rid}_typical"] = r.get("typical")
                row[f"ratio_{rid}_in_range"] = r.get("in_range")
            rows.append(row)
    keys: list[str] = list(_ROW_HEAD)
    seen = set(keys)
    for row in rows:
        for k in row:
            if k not in seen:
                seen.add(k)
                keys.append(k)
    return [{k: row.get(k) for k in keys} for row in rows]


def _arrow_column(values: list):
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def write_cohort(rows: list[dict], out_dir: str | os.PathLike, *, overwrite: bool = False) -> tuple[Path, Path]:
    """Write ``cohort.csv`` and ``cohort.parquet`` (atomically).

    Parameters
    ----------
    rows : list of dict
        From :func:`cohort_rows`.
    out_dir : str or os.PathLike
        The batch folder.
    overwrite : bool
        Replace the files of an earlier run.

    Returns
    -------
    tuple of Path
        The CSV and the Parquet file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out_dir)
    keys = list(rows[0]) if rows else list(_ROW_HEAD)
    csv_path, pq_path = out / "cohort.csv", out / "cohort.parquet"
    with output_file(csv_path, overwrite=overwrite) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys)
            for row in rows:
                w.writerow(["" if row[k] is None else (repr(row[k]) if isinstance(row[k], float) else row[k])
                            for k in keys])
    table = pa.table({k: _arrow_column([row[k] for row in rows]) for k in keys})
    with output_file(pq_path, overwrite=overwrite) as tmp:
        pq.write_table(table, tmp)
    return csv_path, pq_path


# ---------------------------------------------------------------------------------------
# the cohort summary page


def _svg_ratio_plot(rid: str, values: list[tuple[str, float, bool | None]], lo: float | None, hi: float | None,
                    typical: float | None, width: int = 640, height: int = 120) -> str:
    """A strip plot of one ratio over the cohort against its published range (SVG)."""
    xs = [v for _, v, _ in values if v is not None and math.isfinite(v)]
    bounds = xs + [b for b in (lo, hi, typical) if b is not None and math.isfinite(b)]
    if not bounds:
        return ""
    a, b = min(bounds + [0.0]), max(bounds + [1.0])
    pad = 0.08 * (b - a or 1.0)
    a, b = a - pad, b + pad
    left, right, top, bottom = 40, width - 20, 18, height - 30

    def X(v: float) -> float:
        return left + (v - a) / (b - a) * (right - left)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img" '
             f'aria-label="ratio {html.escape(rid)}">']
    if lo is not None and hi is not None:
        parts.append(f'<rect x="{X(lo):.1f}" y="{top}" width="{max(1.0, X(hi) - X(lo)):.1f}" height="{bottom - top}" '
                     f'fill="#cfe8cf"><title>published range {lo:g}..{hi:g}</title></rect>')
    if typical is not None:
        parts.append(f'<line x1="{X(typical):.1f}" x2="{X(typical):.1f}" y1="{top}" y2="{bottom}" stroke="#2a7a2a" '
                     f'stroke-dasharray="4 3"><title>typical {typical:g}</title></line>')
    parts.append(f'<line x1="{left}" x2="{right}" y1="{bottom}" y2="{bottom}" stroke="#444"/>')
    for k in range(6):
        v = a + (b - a) * k / 5
        parts.append(f'<line x1="{X(v):.1f}" x2="{X(v):.1f}" y1="{bottom}" y2="{bottom + 4}" stroke="#444"/>'
                     f'<text x="{X(v):.1f}" y="{bottom + 16}" font-size="11" text-anchor="middle">{v:.2f}</text>')
    n = len(values)
    for i, (label, v, inside) in enumerate(values):
        if v is None or not math.isfinite(v):
            continue
        y = top + 8 + (bottom - top - 16) * ((i * 0.618034) % 1.0)  # deterministic jitter
        colour = "#1f5fbf" if inside else "#d03030" if inside is False else "#777"
        parts.append(f'<circle cx="{X(v):.1f}" cy="{y:.1f}" r="4" fill="{colour}" fill-opacity="0.8">'
                     f'<title>{html.escape(label)}: {v:.3f}</title></circle>')
    parts.append(f'<text x="{left}" y="12" font-size="12">{html.escape(rid)} (n = {len(xs)} of {n})</text>')
    parts.append("</svg>")
    return "".join(parts)


def _svg_bars(title: str, items: list[tuple[str, float]], unit: str, width: int = 640) -> str:
    """A horizontal bar chart (SVG)."""
    items = [(k, v) for k, v in items if v is not None and math.isfinite(v)]
    if not items:
        return ""
    h = 22 * len(items) + 30
    vmax = max(v for _, v in items) or 1.0
    left, right = 170, width - 70
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{h}" role="img" '
             f'aria-label="{html.escape(title)}"><text x="4" y="14" font-size="12">{html.escape(title)}</text>']
    for i, (k, v) in enumerate(items):
        y = 24 + 22 * i
        w = (right - left) * v / vmax
        parts.append(f'<text x="{left - 6}" y="{y + 12}" font-size="11" text-anchor="end">{html.escape(k)}</text>'
                     f'<rect x="{left}" y="{y}" width="{w:.1f}" height="16" fill="#6b8fc9"/>'
                     f'<text x="{left + w + 4:.1f}" y="{y + 12}" font-size="11">{v:.2f} {html.escape(unit)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def cohort_html(rows: list[dict], records: list[dict], *, title: str = "craniosim cohort") -> str:
    """The cohort summary page: counts, failures, ratio plots against the published ranges.

    Parameters
    ----------
    rows : list of dict
        From :func:`cohort_rows`.
    records : list of dict
        The case records.
    title : str
        Page title.

    Returns
    -------
    str
        A self-contained HTML page (plots as inline SVG).
    """
    n_ok = sum(r.get("status") == "ok" for r in records)
    n_partial = sum(r.get("status") == "partial" for r in records)
    n_failed = sum(r.get("status") == "failed" for r in records)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}td.l,th.l{text-align:left}"
        ".bad{color:#b00}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>craniosim {html.escape(__version__)}: {len(records)} cases ({n_ok} ok, {n_partial} with a failed plan, "
        f"{n_failed} failed), {len(rows)} rows (case x plan). Table: <a href='cohort.csv'>cohort.csv</a>, "
        "<a href='cohort.parquet'>cohort.parquet</a>.</p>",
    ]
    ratio_ids = [k[len("ratio_"):] for k in (rows[0] if rows else {}) if k.startswith("ratio_") and not
                 k.endswith(("_lo", "_hi", "_typical", "_in_range"))]
    if ratio_ids:
        parts.append("<h2>Soft/hard tissue ratios against the published ranges</h2>"
                     "<p>One dot per case x plan (blue: in range, red: out of range, grey: not measurable on the case's "
                     "scan); green band: the published "
                     "range; dashed line: the typical value.</p>")
        for rid in ratio_ids:
            vals = [(f"{r['case']} / {r['plan']}", r.get(f"ratio_{rid}"), r.get(f"ratio_{rid}_in_range"))
                    for r in rows if r.get(f"ratio_{rid}") is not None]
            los = [r.get(f"ratio_{rid}_lo") for r in rows if r.get(f"ratio_{rid}_lo") is not None]
            his = [r.get(f"ratio_{rid}_hi") for r in rows if r.get(f"ratio_{rid}_hi") is not None]
            typ = [r.get(f"ratio_{rid}_typical") for r in rows if r.get(f"ratio_{rid}_typical") is not None]
            n_in = sum(1 for _, _, i in vals if i)
            n_nm = sum(1 for _, _, i in vals if i is None)
            svg = _svg_ratio_plot(rid, vals, los[0] if los else None, his[0] if his else None, typ[0] if typ else None)
            if svg:
                parts.append(f"<figure>{svg}<figcaption>{html.escape(rid)}: {n_in} of {len(vals) - n_nm} in range"
                             + (f" ({n_nm} not measurable on their scans, grey)" if n_nm else "")
                             + "</figcaption></figure>")
    # displacement and timing per plan label (means over the cohort)
    labels = sorted({r["plan"] for r in rows if r.get("plan") and r.get("status") == "ok"})
    for key, unit, what in (("disp_chin_mean", "mm", "mean chin displacement"),
                            ("disp_overall_max", "mm", "maximum skin displacement"),
                            ("time_total_s", "s", "time per plan")):
        items = []
        for lab in labels:
            vs = [r[key] for r in rows if r.get("plan") == lab and isinstance(r.get(key), (int, float))]
            if vs:
                items.append((lab, float(np.mean(vs))))
        svg = _svg_bars(f"{what} (cohort mean per plan)", items, unit)
        if svg:
            parts.append(f"<figure>{svg}</figure>")
    parts.append("<h2>Cases</h2><table><tr><th class='l'>case</th><th class='l'>input</th><th class='l'>status</th>"
                 "<th>plans</th><th>nodes</th><th>inverted prisms</th><th>build (s)</th><th class='l'>error</th></tr>")
    for rec in records:
        m = rec.get("model") or {}
        ph = (rec.get("input") or {}).get("phantom")
        inp = f"phantom {ph['variant']} (class {ph['jaw_class']})" if ph else Path(str(rec["case"].get("ct"))).name
        ok_plans = sum(p.get("status") == "ok" for p in rec.get("plans") or [])
        cls = " class='l bad'" if rec.get("status") != "ok" else " class='l'"
        build = (rec.get("timing_s") or {}).get("build")
        parts.append(
            f"<tr><td class='l'><a href='{html.escape(rec['id'])}/case.json'>{html.escape(rec['id'])}</a></td>"
            f"<td class='l'>{html.escape(inp)}</td><td{cls}>{html.escape(str(rec.get('status')))}</td>"
            f"<td>{ok_plans}/{len(rec['case'].get('plans', []))}</td><td>{m.get('nodes', '') or ''}</td>"
            f"<td>{'' if m.get('prisms_inverted') is None else m.get('prisms_inverted')}</td>"
            f"<td>{'' if build is None else f'{build:.1f}'}</td>"
            f"<td{cls}>{html.escape(rec.get('error') or '')}</td></tr>")
    parts.append("</table></body></html>")
    return "\n".join(parts)


# ---------------------------------------------------------------------------------------
# the batch


@contextlib.contextmanager
def _client(workers: int | None, scheduler: str | None, dashboard: str | None):
    """A Dask client: on an existing scheduler, or on a new LocalCluster of single-threaded
    worker processes started with :func:`worker_environment`."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        try:
            yield client, None
        finally:
            client.close()
        return
    n = workers or max(1, os.cpu_count() or 1)
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    env = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **_THREAD_ENV}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env, "distributed.scheduler.allowed-failures": 1}):
        try:
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=dashboard,
                                   silence_logs=logging.WARNING if log.isEnabledFor(logging.INFO) else logging.CRITICAL)
        finally:  # the nanny sets them in this process too: put them back
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        try:
            client = Client(cluster)
            try:
                yield client, cluster
            finally:
                client.close()
        finally:
            cluster.close()


def _dashboard_note(client, dashboard: str | None, scheduler: str | None) -> str:
    import importlib.util

    if dashboard is None and not scheduler:
        return "Dask dashboard: off"
    if importlib.util.find_spec("bokeh") is None:
        return "Dask dashboard: not available (install bokeh>=3.1 for it)"
    try:
        link = client.dashboard_link
    except Exception:  # noqa: BLE001
        link = None
    return f"Dask dashboard: {link}" if link else "Dask dashboard: not available"


def run_batch(cases: list[CaseSpec], out_dir: str | os.PathLike, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, overwrite: bool = False, pictures: bool = True,
              frames: int = 10, quiet: bool = False, dashboard: str | None = ":8787",
              cases_file: str | None = None, stream=None) -> dict:
    """Run every case on Dask and write the cohort table and summary.

    Parameters
    ----------
    cases : list of CaseSpec
        From :func:`read_cases`.
    out_dir : str or os.PathLike
        The batch folder.
    workers : int, optional
        Worker processes of the LocalCluster (one thread each; default: the CPU count).
    scheduler : str, optional
        Address of an existing Dask scheduler (then ``workers`` is not used).
    resume : bool
        Skip the complete case folders of an earlier run with the same inputs.
    overwrite : bool
        Run every case again into a folder that holds an earlier batch.
    pictures : bool
        Render each plan's pictures.
    frames : int
        Animation frames for rotation plans.
    quiet : bool
        No progress output.
    dashboard : str or None
        Dashboard address of the LocalCluster (None: no dashboard).
    cases_file : str, optional
        The CASES file (recorded in ``batch.json``).
    stream : file, optional
        Where progress goes (default stderr).

    Returns
    -------
    dict
        ``records`` (case records in CASES order), ``rows`` (the cohort table), ``counts``
        (ok / partial / failed / skipped), ``files``, ``elapsed_s`` and ``timing_s``
        (``cluster_start``: starting the cluster; ``run``: from the first submission to the
        last result; ``total``).

    Raises
    ------
    InputError
        For a folder that holds an earlier batch (without ``resume`` or ``overwrite``),
        a folder locked by a running batch, or a bad worker count.
    """
    stream = stream or sys.stderr
    with _quiet_dask_logs():
        return _run_batch(cases, out_dir, workers=workers, scheduler=scheduler, resume=resume, overwrite=overwrite,
                          pictures=pictures, frames=frames, quiet=quiet, dashboard=dashboard, cases_file=cases_file,
                          stream=stream)


@contextlib.contextmanager
def _quiet_dask_logs():
    """Dask's own INFO/WARNING chatter off in this process (errors still show; -v shows warnings)."""
    import distributed  # noqa: F401 -- configures its loggers on first import: set them after

    loggers = [logging.getLogger(n) for n in ("distributed", "dask", "bokeh", "tornado")]
    saved = [lg.level for lg in loggers]
    level = logging.WARNING if log.isEnabledFor(logging.INFO) else logging.ERROR
    for lg in loggers:
        lg.setLevel(max(level, lg.level))
    try:
        yield
    finally:
        for lg, lv in zip(loggers, saved):
            lg.setLevel(lv)


def _run_batch(cases, out_dir, *, workers, scheduler, resume, overwrite, pictures, frames, quiet, dashboard,
               cases_file, stream) -> dict:
    from distributed import as_completed

    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    if resume and overwrite:
        raise InputError("--resume and --overwrite exclude each other")
    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    out = Path(out_dir).resolve()
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    with _lock(out):
        earlier = (out / "batch.json").exists() or any(_read_record(out, c.id) for c in cases)
        if earlier and not (resume or overwrite):
            raise InputError(f"{out}: holds an earlier batch; use --resume to continue it or --overwrite to redo "
                             "every case")
        removed = _clean_temporaries(out)
        if removed and not quiet:
            stream.write(f"craniosim: removed {len(removed)} half-written folder(s) of an interrupted run\n")
        done: dict[str, dict] = {}
        if resume:
            for c in cases:
                rec = _finished(out, c)
                if rec is not None:
                    done[c.id] = rec
        todo = [c for c in cases if c.id not in done]
        bar = _Bar(cases, quiet=quiet, stream=stream)
        for c in cases:
            if c.id in done:
                bar.case(done[c.id], skipped=True)
        records: dict[str, dict] = dict(done)
        if todo:
            t_start = time.perf_counter()
            with _client(workers, scheduler, dashboard) as (client, cluster):
                timing["cluster_start"] = time.perf_counter() - t_start
                t_run = time.perf_counter()
                if not quiet:
                    where = scheduler or f"LocalCluster, {len(client.scheduler_info().get('workers', {}))} worker " \
                                         "process(es) x 1 thread"
                    stream.write(f"craniosim: {len(todo)} case(s) to run ({len(done)} complete) on {where}; "
                                 f"{_dashboard_note(client, dashboard, scheduler)}\n")
                    stream.flush()

                def on_event(event) -> None:
                    msg = event[1] if isinstance(event, tuple) else event
                    if isinstance(msg, dict) and msg.get("event") == "plan":
                        bar.plan(str(msg.get("case")))

                client.subscribe_topic(_TOPIC, on_event)
                limit = scheduler is None
                futures = {client.submit(_case_task, c, str(out), pictures, frames, limit, earlier, key=f"case-{c.id}-"
                                         f"{uuid.uuid4().hex[:6]}", pure=False, retries=0): c for c in todo}
                try:
                    for fut in as_completed(futures):
                        c = futures[fut]
                        try:
                            rec = fut.result()
                        except Exception as exc:  # noqa: BLE001 -- a worker died or the task could not run
                            rec = _lost_case(out, c, exc, earlier)
                        records[c.id] = rec
                        bar.case(rec)
                except BaseException:
                    with contextlib.suppress(Exception):
                        client.cancel(list(futures))
                    raise
                finally:
                    timing["run"] = time.perf_counter() - t_run
                    with contextlib.suppress(Exception):
                        client.unsubscribe_topic(_TOPIC)
        bar.done()
        ordered = [records[c.id] for c in cases]
        rows = cohort_rows(ordered)
        csv_path, pq_path = write_cohort(rows, out, overwrite=earlier)
        with output_file(out / "cohort.html", overwrite=earlier) as tmp:
            tmp.write_text(cohort_html(rows, ordered))
        counts = {k: sum(r.get("status") == k for r in ordered) for k in ("ok", "partial", "failed")}
        counts["skipped"] = len(done)
        elapsed = time.perf_counter() - t0
        meta = {"craniosim_version": __version__, "cases_file": cases_file, "cases": [c.id for c in cases],
                "counts": counts, "workers": workers, "scheduler": scheduler, "pictures": pictures,
                "files": ["cohort.csv", "cohort.parquet", "cohort.html"]}
        with output_file(out / "batch.json", overwrite=earlier) as tmp:
            tmp.write_text(json.dumps(jsonable(meta), indent=2))
    timing["total"] = elapsed
    return {"records": ordered, "rows": rows, "counts": counts, "elapsed_s": elapsed, "timing_s": timing,
            "files": {"csv": csv_path, "parquet": pq_path, "html": out / "cohort.html"}}


def _lost_case(out: Path, spec: CaseSpec, exc: BaseException, overwrite: bool) -> dict:
    """Record a case whose task did not return (its worker died, or it could not run)."""
    rec = {"id": spec.id, "status": "failed", "error": f"task: {_one_line(exc)}", "fingerprint": spec.fingerprint(),
           "craniosim_version": __version__, "case": spec.to_dict(), "input": {}, "model": None, "plans": [],
           "timing_s": {}}
    with contextlib.suppress(CraniosimError), output_dir(out / spec.id, overwrite=overwrite) as tmp:
        (tmp / _CASE_FILE).write_text(json.dumps(jsonable(rec), indent=2))
    return jsonable(rec)
