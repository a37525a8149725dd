"""The ``craniosim`` command line: a thin layer over the public API.

Every command reports a bad input as one line ``craniosim: error: ...`` on stderr and
exits with status 2, leaving no partial output. Each subcommand has an ``_add_<name>``
function that declares its options and a ``_run_<name>`` function that calls the API.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import sys
import time
import warnings
from collections.abc import Sequence


from .version import __version__
from .errors import CraniosimError, PlanError, SolverError

log = logging.getLogger("craniosim")


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors reported in the project's one-line style (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"craniosim: error: {message}\n")
        raise SystemExit(2)


def _triple(text: str) -> tuple[float, float, float]:
    """Parse ``X,Y,Z`` (mm) into a float triple."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in mm, got {text!r}")
    try:
        return tuple(float(p) for p in parts)  # type: ignore[return-value]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in mm, got {text!r}") from None


def _pair(text: str) -> tuple[float, float]:
    """Parse ``A,B`` into a float pair."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B, got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B, got {text!r}") from None


# ---------------------------------------------------------------------------------------
# Input options shared by every command that reads a CT.


def _add_input_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("ct", help="a CT: DICOM folder, .nii/.nii.gz, .nrrd/.nhdr, .mha/.mhd, or 'phantom'")
    p.add_argument("--series", metavar="UID", help="DICOM SeriesInstanceUID or SeriesNumber to read (default: the CT series with the most slices)")
    p.add_argument("--rescale", type=_pair, metavar="SLOPE,INTERCEPT", help="map stored values to HU as slope*v+intercept")
    p.add_argument("--force", action="store_true", help="accept a non-CT modality or an image that fails the HU sanity check, and resample missing or unevenly spaced slices")


def _load_input(args: argparse.Namespace):
    """Load the CT named on the command line (or the built-in phantom)."""
    from .volume import load_ct

    if args.ct == "phantom":
        from .phantom import make_phantom

        return make_phantom(cache=True).volume
    return load_ct(args.ct, series=args.series, rescale=args.rescale, force=args.force)


# ---------------------------------------------------------------------------------------
# craniosim phantom


def _add_phantom(sub) -> None:
    p = sub.add_parser("phantom", help="write the built-in synthetic head CT")
    p.add_argument("out", help="output image: .nii.gz, .nii, .nrrd or .mha")
    p.add_argument("--spacing", type=float, default=1.0, help="voxel size in mm (default 1.0)")
    p.add_argument("--variant", type=int, default=0, metavar="N",
                   help="which head: 0 the original; N varies head size, soft tissue, jaw class (N %% 3: I, II, III) "
                        "and dentition deterministically")
    _add_overwrite(p)


def _run_phantom(args: argparse.Namespace) -> int:
    from .output import output_file
    from .phantom import make_phantom
    from .volume import SAVE_SUFFIXES, save_volume

    _check_out(args, kind="file", option="phantom output")
    if not str(args.out).lower().endswith(SAVE_SUFFIXES):
        raise CraniosimError(f"phantom output {args.out}: unsupported image type (use {', '.join(SAVE_SUFFIXES)})")
    ph = make_phantom(spacing=args.spacing, variant=args.variant)
    with output_file(args.out, overwrite=args.overwrite, option="phantom output") as tmp:
        save_volume(ph.volume, tmp)
    if not args.quiet and args.variant:
        pv = ph.params
        print(f"phantom variant {pv.variant}: class {pv.jaw_class} (mandible {pv.mandible_mm:+.1f} mm), scale "
              f"{pv.scale:g}, soft tissue {pv.soft_mm:+.1f} mm, fat x{pv.fat_factor:g}, arch {pv.arch_mm:g} mm, "
              f"crown {pv.crown_mm:g} mm -> {args.out}")
    return 0


# ---------------------------------------------------------------------------------------
# Progress on a terminal


class _Progress:
    """Stage messages on stderr (only on a terminal, and not with --quiet); timings with -v."""

    def __init__(self, quiet: bool) -> None:
        self.show = not quiet and sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, text: str) -> None:
        log.info("%6.2f s  %s", time.perf_counter() - self.t0, text)
        if self.show and not log.isEnabledFor(logging.INFO):
            sys.stderr.write(f"\r\033[K[{time.perf_counter() - self.t0:6.1f} s] {text}")
            sys.stderr.flush()

    def done(self) -> None:
        if self.show and not log.isEnabledFor(logging.INFO):
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()


def _add_out(p: argparse.ArgumentParser, help: str, **kw) -> None:
    """``--out`` and ``--overwrite`` (the output rule of :mod:`craniosim.output`)."""
    p.add_argument("--out", help=help, **kw)
    _add_overwrite(p)


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="write into an existing output: replaces only what craniosim wrote there before (other files are kept)")


def _inputs(args: argparse.Namespace) -> list:
    """The files and folders a command reads (an output may not overlap them)."""
    names = ("ct", "model", "plan", "materials", "landmarks")
    return [getattr(args, n) for n in names if getattr(args, n, None) not in (None, "phantom")]


def _out_dir(args: argparse.Namespace):
    """The command's output folder transaction (``--out``, ``--overwrite``, its inputs protected)."""
    from .output import output_dir

    return output_dir(args.out, overwrite=args.overwrite, protect=_inputs(args), option="--out")


def _check_out(args: argparse.Namespace, kind: str = "folder", option: str = "--out") -> None:
    """Refuse a bad output target before any heavy work."""
    from .output import check_output

    check_output(args.out, overwrite=args.overwrite, protect=_inputs(args), kind=kind, option=option)


def _warn_anatomy(checks: list[dict]) -> None:
    """One line on stderr per accepted (failed) anatomy check."""
    for c in checks:
        if c["status"] == "warning":
            sys.stderr.write(f"craniosim: warning: anatomy check {c['name']!r}: {c['message']}\n")


def _write_json(path, data: dict) -> None:
    from .output import jsonable

    path.write_text(json.dumps(jsonable(data), indent=2))


# ---------------------------------------------------------------------------------------
# craniosim surfaces


def _add_segment_args(p: argparse.ArgumentParser) -> None:
    from .pipeline import SegmentOptions, SurfaceOptions

    seg, surf = SegmentOptions, SurfaceOptions  # the defaults live there
    g = p.add_argument_group("segmentation and surfaces")
    g.add_argument("--skin-hu", type=float, default=seg.skin_hu, help=f"air/tissue threshold in HU (default {seg.skin_hu:g})")
    g.add_argument("--bone-hu", type=float, default=seg.bone_hu, help=f"bone threshold in HU (default {seg.bone_hu:g})")
    g.add_argument("--shoulder-cut-z", type=float, metavar="Z", help="drop everything below this LPS z (mm)")
    g.add_argument("--mandible-plane", nargs=2, type=_triple, action="append", metavar=("POINT", "NORMAL"),
                   help="manual mandible split: bone on the NORMAL side of every such plane is mandible (repeatable)")
    g.add_argument("--min-bone-mm3", type=float, default=seg.min_bone_mm3,
                   help=f"drop bone components smaller than this (default {seg.min_bone_mm3:g} mm3)")
    g.add_argument("--no-auto-mandible", action="store_true", help="do not split the mandible off automatically")
    g.add_argument("--skin-faces", type=int, default=surf.skin_faces,
                   help=f"skin triangles after decimation (default {surf.skin_faces}; 0: full resolution)")
    g.add_argument("--bone-faces", type=int, default=surf.bone_faces,
                   help=f"bone triangles after decimation (default {surf.bone_faces}; 0: full resolution)")
    g.add_argument("--smooth-iterations", type=int, default=surf.smooth_iterations,
                   help=f"non-shrinking smoothing iterations (default {surf.smooth_iterations})")
    g.add_argument("--skin-step", type=int, default=surf.skin_step, metavar="N",
                   help=f"contour the skin on N^3-voxel blocks (default {surf.skin_step}: the voxels; 2 leaves a "
                        "quarter of the triangles to decimate; README 'Benchmarks' says what it changes)")
    g.add_argument("--bone-step", type=int, default=surf.bone_step, metavar="N",
                   help=f"contour the bone on N^3-voxel blocks (default {surf.bone_step}; as --skin-step)")
    g.add_argument("--accept-anatomy", action="store_true",
                   help="go on when an anatomy check fails (no mandible, mandible not below the maxilla, a head that "
                        "cannot be turned upright, a face cut by the field of view, implausible landmarks); the "
                        "failures are listed as warnings in summary.json")


def _segment_options(args: argparse.Namespace):
    from .pipeline import SegmentOptions

    return SegmentOptions(skin_hu=args.skin_hu, bone_hu=args.bone_hu, shoulder_cut_z=args.shoulder_cut_z,
                          mandible_planes=args.mandible_plane, min_bone_mm3=args.min_bone_mm3,
                          find_mandible=not args.no_auto_mandible)


def _surface_options(args: argparse.Namespace):
    from .pipeline import SurfaceOptions

    return SurfaceOptions(skin_faces=args.skin_faces, bone_faces=args.bone_faces, smooth_iterations=args.smooth_iterations,
                          skin_step=args.skin_step, bone_step=args.bone_step)


def _add_surfaces(sub) -> None:
    p = sub.add_parser("surfaces", help="segment a CT and write skin, bone and mandible meshes")
    _add_input_args(p)
    _add_segment_args(p)
    _add_out(p, "output folder", required=True)


def _run_surfaces(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from . import anatomy
    from .landmarks import find_landmarks
    from .segment import PIECE_MANDIBLE, PIECE_SKULL, segment
    from .surface import extract_surfaces, mesh_quality, save_mesh, submesh

    seg_opts, surf_opts = _segment_options(args), _surface_options(args)
    seg_opts.validate()
    surf_opts.validate()
    _check_out(args)
    prog = _Progress(args.quiet)
    timing = {}
    t = time.perf_counter()
    prog("loading CT")
    vol = _load_input(args)
    timing["load"] = time.perf_counter() - t
    vol, upright = anatomy.orient(vol, seg_opts.skin_hu)
    anatomy.enforce([upright], args.accept_anatomy)
    t = time.perf_counter()
    prog("segmenting skin and bone")
    seg = segment(vol, **asdict(seg_opts))
    timing["segment"] = time.perf_counter() - t
    t = time.perf_counter()
    prog("extracting surfaces")
    surf = extract_surfaces(vol, seg, **asdict(surf_opts))
    timing["surfaces"] = time.perf_counter() - t
    checks = [upright] + anatomy.check_surfaces(vol, seg, surf, find_mandible=seg_opts.find_mandible)
    anatomy.enforce(checks, args.accept_anatomy)
    try:
        lm = find_landmarks(surf.skin, surf.bone, surf.bone_piece)
        checks += anatomy.check_landmarks(lm, surf.bone, surf.bone_piece)
    except CraniosimError as exc:
        checks.append(anatomy.Check("landmarks", "fail", str(exc)))
    checks = anatomy.enforce(checks, args.accept_anatomy)
    meshes = {"skin": surf.skin, "bone": surf.bone}
    for name, pid in (("mandible", PIECE_MANDIBLE), ("skull", PIECE_SKULL)):
        part = submesh(surf.bone, surf.bone_piece == pid)
        if part.n_faces:  # no empty mesh files
            meshes[name] = part
    prog("writing meshes")
    with _out_dir(args) as tmp:
        for name, mesh in meshes.items():
            for ext in (".ply", ".stl"):
                save_mesh(mesh, tmp / f"{name}{ext}")
        summary = {
            "input": vol.metadata,
            "thresholds_hu": {"skin": seg.skin_hu, "bone": seg.bone_hu},
            "segmentation": seg.info,
            "meshes": {name: mesh_quality(mesh) for name, mesh in meshes.items()},
            "anatomy_checks": checks,
            "timing_s": timing,
            "coordinates": "LPS patient frame, millimetres",
        }
        _write_json(tmp / "summary.json", summary)
    prog.done()
    if not args.quiet:
        q = summary["meshes"]
        mand = q.get("mandible", {}).get("faces", 0)
        print(f"skin {q['skin']['vertices']} vertices / {q['skin']['faces']} triangles; bone {q['bone']['faces']} "
              f"triangles (mandible {mand}) -> {args.out}")
    _warn_anatomy(checks)
    return 0


# ---------------------------------------------------------------------------------------
# craniosim build


def _add_tissue_args(p: argparse.ArgumentParser) -> None:
    from .landmarks import REGIONS
    from .pipeline import NOSE_RULES, TissueOptions

    t = TissueOptions  # the defaults live there
    g = p.add_argument_group("tissue model")
    g.add_argument("--lip-z", type=float, metavar="Z", help="lip level (stomion height, LPS z mm); default: found automatically")
    g.add_argument("--upper-centre", type=_triple, metavar="X,Y,Z", help="ray centre in the upper jaw (LPS mm); default: automatic")
    g.add_argument("--lower-centre", type=_triple, metavar="X,Y,Z", help="ray centre in the lower jaw (LPS mm); default: automatic")
    g.add_argument("--region", default=t.region, choices=REGIONS, help=f"skin region modelled (default {t.region})")
    g.add_argument("--fill", default=t.fill, choices=("average", "local"),
                   help=f"second pass for rays without a bone hit: the mean depth of the bone found within "
                        f"--fill-radius on the skin (local; the nose's rays the mean) or the mean depth of all hits "
                        f"(average, the paper's; default {t.fill})")
    g.add_argument("--fill-radius", type=float, default=t.fill_radius, metavar="MM",
                   help=f"radius of the local average for --fill local (default {t.fill_radius:g} mm)")
    g.add_argument("--max-thickness", type=float, default=t.max_thickness, metavar="MM",
                   help=f"reject bone hits deeper than this (default {t.max_thickness:g} mm)")
    g.add_argument("--layers", type=int, default=t.layers, metavar="N",
                   help=f"node layers from skin to bone (default {t.layers}, as in the paper)")
    g.add_argument("--keep-inverted", action="store_true", help="keep skin triangles whose prisms invert (default: drop and count them)")
    g.add_argument("--patient-layers", action="store_true", help="place layer boundaries from the CT intensity along each ray")
    g.add_argument("--shear", action="store_true", help="add diagonal shear springs across prism side faces")
    g.add_argument("--nose-rule", dest="nose_rule", choices=NOSE_RULES, default=t.nose_rule,
                   help="end the external nose's columns on the nasal skeleton above the Le Fort I line: 'skeleton' "
                   f"all but the mid-sagittal strip below it, 'skeleton_tip' all but the columella (default {t.nose_rule})")
    g.add_argument("--columns", choices=("inverted", "sound"), default=t.columns,
                   help="skin-to-bone columns the ray choice avoids: 'inverted' those turned inside out, 'sound' also "
                   f"collapsed ones (sliver tetrahedra) and folded ones where bone allows (default {t.columns})")
    g.add_argument("--materials", metavar="FILE", help="per-layer material parameters (JSON, as written by 'craniosim calibrate')")
    g.add_argument("--landmarks", metavar="FILE", help="cephalometric landmarks to use instead of the detected ones: a 3D Slicer "
                   "markups file (.mrk.json, e.g. the model's landmarks.mrk.json corrected in Slicer)")


def _tissue_options(args: argparse.Namespace):
    from .pipeline import TissueOptions
    from .tissue import read_materials

    return TissueOptions(
        lip_z=args.lip_z,
        upper_centre=args.upper_centre,
        lower_centre=args.lower_centre,
        region=args.region,
        fill=args.fill,
        layers=args.layers,
        fill_radius=args.fill_radius,
        max_thickness=args.max_thickness,
        drop_inverted=not args.keep_inverted,
        patient_layers=args.patient_layers,
        shear=args.shear,
        nose_rule=args.nose_rule,
        columns=args.columns,
        materials=read_materials(args.materials) if args.materials else None,
    )


def _add_build(sub) -> None:
    p = sub.add_parser("build", help="build the layered tissue model of a CT (or the phantom)")
    _add_input_args(p)
    _add_segment_args(p)
    _add_tissue_args(p)
    _add_out(p, "model folder (model.vtu, model.npz, summary.json)", required=True)


def _build(args: argparse.Namespace, prog: _Progress):
    from .pipeline import BuildOptions, build_model

    from .pipeline import CephalometryOptions

    options = BuildOptions(_segment_options(args), _surface_options(args), _tissue_options(args),
                           CephalometryOptions(landmark_overrides=getattr(args, "landmarks", None)))
    options.validate()  # bad options (and materials and landmark files) fail before the CT is read
    _check_out(args)
    prog("loading CT")
    t = time.perf_counter()
    vol = _load_input(args)
    load_s = time.perf_counter() - t
    prog("segmenting, contouring and building the tissue model")
    model = build_model(vol, options, accept_anatomy=args.accept_anatomy)
    _warn_anatomy(model.info.get("anatomy_checks", []))
    model.info.setdefault("timing_s", {})["load"] = load_s
    model.info["input"] = vol.metadata
    from pathlib import Path

    model.info["input_name"] = "phantom" if args.ct == "phantom" else Path(args.ct).name
    return model


def _run_build(args: argparse.Namespace) -> int:
    from .tissue import save_model

    prog = _Progress(args.quiet)
    model = _build(args, prog)
    prog("writing the model")
    with _out_dir(args) as tmp:
        save_model(model, tmp)
    prog.done()
    if not args.quiet:
        print(f"{model.nodes.shape[0]} nodes, {model.springs.shape[0]} springs, {model.prisms.shape[0]} prisms "
              f"({model.n_region} region skin vertices) -> {args.out}")
    return 0


# ---------------------------------------------------------------------------------------
# craniosim simulate


def _add_plan_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    from .plan import PRESETS

    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--plan", metavar="FILE", help="plan file (YAML or JSON; see examples/)")
    g.add_argument("--preset", choices=PRESETS, help="a preset operation")
    p.add_argument("--amount", type=float, help="preset size: mm for moves, degrees for mouth_opening")
    p.add_argument("--force", action="store_true", help="allow moves beyond the sanity bounds")


def _plan(args: argparse.Namespace):
    from .plan import load_plan, preset

    if args.plan:
        return load_plan(args.plan)
    return preset(args.preset, args.amount) if args.preset else None


def _add_engine_arg(p: argparse.ArgumentParser) -> None:
    from .elastic import DEFAULT_ELEMENT, ELEMENTS
    from .engine import DEFAULT_ENGINE, ENGINES

    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help=f"solver: msc (mass-spring chain) or elastic (linear elasticity, factorised; default {DEFAULT_ENGINE})")
    p.add_argument("--element", choices=ELEMENTS, default=None,
                   help=f"the elastic engine's element (default {DEFAULT_ELEMENT}: edge-smoothed, does not lock; p1: plain "
                        "linear tetrahedra; README, 'Elements'); not with --engine msc")


def _engine_element(args: argparse.Namespace) -> str | None:
    """The element of ``--engine``/``--element``, checked before anything is loaded (None for MSC)."""
    from .engine import DEFAULT_ENGINE, engine_element

    engine, element = getattr(args, "engine", DEFAULT_ENGINE), getattr(args, "element", None)
    if engine == "msc" and element is not None:
        raise SolverError(f"--element {element} is the elastic engine's: the msc engine has no element")
    return engine_element(engine, element)


def _load_model_arg(args: argparse.Namespace):
    from .tissue import load_model, read_materials

    model = load_model(args.model)
    if getattr(args, "materials", None):
        materials = read_materials(args.materials)
        try:
            model = model.with_materials(materials)
        except CraniosimError as exc:
            raise type(exc)(f"{args.materials}: {exc}") from None
    return model


def _plan_errors_name_the_file(args: argparse.Namespace):
    """Plan problems found against the model (unknown segment, a move too large) name the plan file."""
    import contextlib

    @contextlib.contextmanager
    def guard():
        try:
            yield
        except PlanError as exc:
            if getattr(args, "plan", None) and not str(exc).startswith(str(args.plan)):
                raise PlanError(f"{args.plan}: {exc}") from None
            raise

    return guard()


def _check_plan(args: argparse.Namespace, plan) -> None:
    """What can be checked of a plan without the model (every model has the segments
    ``skull`` and ``mandible`` and those the plan cuts): known segments, moves within the
    sanity bounds. A plan refused here loads no model and no solver."""
    from .plan import validate
    from .segment import PIECE_MANDIBLE, PIECE_NAMES, PIECE_SKULL

    names = {spec.name for spec in plan.segments} | {PIECE_NAMES[PIECE_SKULL], PIECE_NAMES[PIECE_MANDIBLE]}
    with _plan_errors_name_the_file(args):
        validate(plan, names, force=getattr(args, "force", False))


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="apply a surgical plan to a model and predict the face")
    p.add_argument("model", help="model folder written by 'craniosim build'")
    _add_plan_args(p)
    _add_out(p, "output folder", required=True)
    p.add_argument("--materials", metavar="FILE", help="override the model's per-layer materials (JSON)")
    _add_engine_arg(p)
    p.add_argument("--no-pictures", action="store_true", help="skip the pictures")
    p.add_argument("--frames", type=int, default=10, help="animation frames for rotation plans (default 10)")
    p.add_argument("--colour-range", "--color-range", type=float, metavar="MM", dest="colour_range",
                   help="top of the displacement pictures' colour scale in mm (default: the plan's largest bone move)")
    p.add_argument("--validate", action="store_true",
                   help="also run the clinical validation (standard plans) and add its table to the report")


def _pictures_ahead(args: argparse.Namespace, model=None, plan=None):
    """A picture worker started now, before the solve (its child prepares the renderer
    meanwhile and, given the model and the plan, draws the pictures that need no solve;
    craniosim.report.PictureWorker), or nothing with --no-pictures."""
    import contextlib
    import functools

    if getattr(args, "no_pictures", False):
        return contextlib.nullcontext(None)
    from .report import early_pictures, start_pictures

    early = None
    if model is not None and plan is not None:
        early = functools.partial(early_pictures, model, plan, force=bool(getattr(args, "force", False)))
    return start_pictures(early=early)


def _simulate_and_write(model, plan, out, args, prog: _Progress, extra: dict | None = None, pictures=None,
                        meanwhile=None) -> dict:
    from .jit import ensure_warm
    from .surgery import surgery_setup

    with _plan_errors_name_the_file(args):
        surgery_setup(model, plan, force=args.force)  # a bad plan is refused before the solver's libraries load
    ensure_warm()
    from .report import write_result
    from .simulate import simulate

    from .engine import DEFAULT_ENGINE

    cr = getattr(args, "colour_range", None)
    if cr is not None and not cr > 0:
        raise PlanError(f"--colour-range must be a positive number of mm, got {cr:g}")
    engine, element = getattr(args, "engine", DEFAULT_ENGINE), _engine_element(args)
    prog(f"solving ({engine}{', ' + element if element else ''})")
    with _plan_errors_name_the_file(args):
        res = simulate(model, plan, force=args.force, engine=engine, element=element)
    validation = None
    if getattr(args, "validate", False):
        from .validate import validate

        prog("clinical validation (standard plans)")
        validation = validate(model, engine=engine, force=args.force, name=str(model.info.get("input_name", "")),
                              element=element)
    prog("writing meshes, pictures and report")
    summary = write_result(res, out, pictures=pictures or not getattr(args, "no_pictures", False),
                           n_frames=getattr(args, "frames", 10),
                           extra_summary=extra, colour_range_mm=cr, validation=validation, meanwhile=meanwhile)
    out = args.out
    prog.done()
    for w in summary.get("warnings", []):
        sys.stderr.write(f"craniosim: warning: {w}\n")
    if validation is not None and not args.quiet:
        print(validation.format_table())
    if not args.quiet:
        d = summary["displacement_mm"]["overall"]
        print(f"{plan.name}: skin displacement max {d.get('max', 0):.2f} mm, mean {d.get('mean', 0):.2f} mm; "
              f"{engine} solve {1000 * summary['timing_s']['solve']:.2f} ms -> {out}/report.html")
    return summary


def _run_simulate(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise PlanError(f"--frames must be at least 1, got {args.frames}")
    _check_out(args)
    _engine_element(args)
    prog = _Progress(args.quiet)
    plan = _plan(args)
    _check_plan(args, plan)
    prog("loading the model")
    model = _load_model_arg(args)  # a missing or broken model is refused before anything starts
    with _pictures_ahead(args, model, plan) as pictures, _out_dir(args) as tmp:
        _simulate_and_write(model, plan, tmp, args, prog, pictures=pictures)
    return 0


# ---------------------------------------------------------------------------------------
# craniosim validate


def _add_validate(sub) -> None:
    p = sub.add_parser("validate", help="clinical validation: predicted soft/hard tissue ratios of the standard plans "
                                        "against their published ranges")
    p.add_argument("model", help="model folder written by 'craniosim build', or 'phantom'")
    _add_engine_arg(p)
    p.add_argument("--out", default="validation", help="folder for validation.json, validation.md and report.html "
                                                       "(default ./validation)")
    _add_overwrite(p)
    p.add_argument("--materials", metavar="FILE", help="override the model's per-layer materials (JSON)")
    p.add_argument("--strict", action="store_true", help="exit with status 1 when a ratio falls outside its published range")
    p.add_argument("--force", action="store_true", help="allow moves beyond the sanity bounds")


def _run_validate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .report import validation_files
    from .validate import validate

    _check_out(args)
    element = _engine_element(args)
    prog = _Progress(args.quiet)
    prog("loading the model")
    if args.model == "phantom":
        from .pipeline import phantom_model

        model, name = phantom_model(), "phantom"
        if args.materials:
            from .tissue import read_materials

            model = model.with_materials(read_materials(args.materials))
    else:
        model = _load_model_arg(args)
        name = str(model.info.get("input_name") or Path(args.model).name)
    prog(f"solving the standard plans ({args.engine}{', ' + element if element else ''})")
    result = validate(model, engine=args.engine, force=args.force, name=name, element=element)
    with _out_dir(args) as tmp:
        for fname, text in validation_files(result).items():
            (tmp / fname).write_text(text)
    prog.done()
    if not args.quiet:
        print(result.format_table())
        print(f"-> {Path(args.out) / 'validation.json'}, {Path(args.out) / 'report.html'}")
    return 1 if args.strict and not result.all_inside else 0


# ---------------------------------------------------------------------------------------
# craniosim demo


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="phantom -> model -> 6 mm BSSO setback -> pictures and report")
    _add_out(p, "output folder (default demo_out)", default="demo_out")
    from .plan import PRESETS

    p.add_argument("--preset", default="setback", choices=PRESETS, help="the operation (default setback)")
    p.add_argument("--amount", type=float, default=6.0, help="size of the move (default 6 mm)")
    _add_engine_arg(p)


def _run_demo(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .phantom import make_phantom
    from .pipeline import build_model
    from .plan import preset
    from .tissue import save_model

    _check_out(args)
    plan = preset(args.preset, args.amount)
    _check_plan(args, plan)
    _engine_element(args)
    prog = _Progress(args.quiet)
    t0 = time.perf_counter()
    prog("generating the phantom head CT")
    vol = make_phantom(cache=True).volume  # sampled once, then read from the cache (the same voxels)
    prog("building the tissue model")
    model = build_model(vol)
    del vol  # (the picture worker's child is forked from a smaller process)
    build_s = time.perf_counter() - t0
    out = Path(args.out)
    args.force = False
    # the picture worker starts once the model is built: its child's set-up (the rendering
    # libraries, the window, the shaders) and the pictures that need no solve then run beside
    # the solve (one process) instead of taking turns with the build's own children; the
    # model is written while the child draws the rest (the solve does not change it)

    def write_model() -> None:
        prog("writing the model")
        save_model(model, tmp / "model")

    with _pictures_ahead(args, model, plan) as pictures, _out_dir(args) as tmp:
        _simulate_and_write(model, plan, tmp, args, prog, extra={"demo": {"build_s": build_s}}, pictures=pictures,
                            meanwhile=write_model)
    if not args.quiet:
        print(f"demo finished in {time.perf_counter() - t0:.1f} s; open {out / 'report.html'}")
    return 0


# ---------------------------------------------------------------------------------------
# craniosim compare / calibrate / bench


def _add_compare(sub) -> None:
    p = sub.add_parser("compare", help="an engine against a classic mass-spring system and FEM on the same model and plan")
    p.add_argument("model", help="model folder written by 'craniosim build'")
    _add_plan_args(p)
    _add_out(p, "output folder (comparison.json, table, difference picture)", required=True)
    p.add_argument("--materials", metavar="FILE", help="override the model's per-layer materials (JSON)")
    _add_engine_arg(p)
    p.add_argument("--nonlinear", action="store_true", help="use the hyperelastic FEM reference instead of linear elasticity")
    p.add_argument("--no-pictures", action="store_true", help="skip the difference pictures")


def _run_compare(args: argparse.Namespace) -> int:
    from .jit import ensure_warm

    _check_out(args)
    element = _engine_element(args)
    prog = _Progress(args.quiet)
    plan = _plan(args)
    _check_plan(args, plan)
    model = _load_model_arg(args)
    from .reference.compare import compare, format_table, write_comparison  # the solvers: after the cheap checks

    ensure_warm()
    prog(f"solving {args.engine}, MSS and FEM")
    with _plan_errors_name_the_file(args):
        result = compare(model, plan, nonlinear=args.nonlinear, force=args.force, engine=args.engine, element=element)
    prog("writing the comparison")
    with _out_dir(args) as tmp:
        write_comparison(result, tmp, pictures=not args.no_pictures)
    prog.done()
    if not args.quiet:
        print(format_table(result))
    return 0


def _add_calibrate(sub) -> None:
    p = sub.add_parser("calibrate", help="fit MSC's per-layer materials to the clinical ranges, the FEM reference, or both")
    p.add_argument("model", help="model folder written by 'craniosim build', or 'phantom'")
    _add_out(p, "parameter file to write (.json, with its report beside it as <name>.calibration.json; accepted by "
                "build/simulate/validate --materials), or a folder for materials.json and calibration.json", required=True)
    p.add_argument("--target", choices=("clinic", "fem", "both"), default="fem",
                   help="clinic: the validation ratios inside their published ranges with the upper face still; fem: the "
                        "FEM reference's skin; both: clinic + --fem-weight x fem (default fem)")
    p.add_argument("--layers", type=int, metavar="N", default=None,
                   help="node layers: the phantom's model is built with N (default 3); a model folder must have N")
    p.add_argument("--train", nargs="+", default=None, metavar="PRESET[:AMOUNT]",
                   help="training plans (default: the standard plans at 6 mm, Le Fort I impaction 3 mm, genioplasty 5 mm)")
    p.add_argument("--test", nargs="+", default=None, metavar="PRESET[:AMOUNT]",
                   help="held-out plans (default: the standard plans' 3 and 10 mm moves and the bimaxillary plan)")
    p.add_argument("--params", default="alpha,beta,d_max", help="parameters to fit per layer (of alpha,beta,d_max,s_max,c_max)")
    p.add_argument("--fem-weight", type=float, default=None, metavar="W",
                   help="--target both: weight of the mean skin error against FEM, per mm (default 1)")
    p.add_argument("--max-evals", type=int, default=600, metavar="N",
                   help="evaluations of the local search after the grids (default 600)")
    p.add_argument("--nonlinear", action="store_true", help="fit to the hyperelastic FEM instead of linear elasticity")
    p.add_argument("--materials", metavar="FILE", help="start from these per-layer materials (JSON)")
    p.add_argument("--check", nargs="+", default=None, metavar="MODEL_DIR|phantom",
                   help="other models (the same layers) to measure the fit on, on the same plans (a held-out model)")
    from .elastic import DEFAULT_ELEMENT, ELEMENTS

    p.add_argument("--element", choices=ELEMENTS, default=None,
                   help=f"the elastic engine's element: it solves the linear FEM reference and the MSC-vs-elastic "
                        f"numbers (default {DEFAULT_ELEMENT})")


def _calibration_model(source: str, layers):
    """(model, name) of a calibrate model argument: a model folder, or 'phantom' built with ``layers`` node layers."""
    from pathlib import Path

    from .errors import ModelError

    if source == "phantom":
        from .phantom import make_phantom
        from .pipeline import build_model, phantom_model

        return (phantom_model() if layers in (None, 3) else build_model(make_phantom().volume, layers=layers)), "phantom"
    from .tissue import load_model

    model = load_model(source)
    if layers is not None and layers != model.n_node_layers:
        raise ModelError(f"{source}: the model has {model.n_node_layers} node layers, not --layers "
                         f"{layers} (rebuild it with 'craniosim build --layers {layers}')")
    return model, str(model.info.get("input_name") or Path(source).name)


def _plans_arg(items):
    from .reference.calibrate import plan_entry

    if items is None:
        return None
    plans = []
    for it in items:
        name, _, amount = it.partition(":")
        try:
            size = float(amount) if amount else None
        except ValueError:
            raise PlanError(f"plan {it!r}: the amount after ':' must be a number") from None
        plans.append(plan_entry(name, size))
    return plans


def _run_calibrate(args: argparse.Namespace) -> int:
    from .errors import InputError
    from .reference.calibrate import FEM_WEIGHT, calibrate, format_calibration, write_calibration

    from .jit import ensure_warm

    from .output import output_file

    if args.layers is not None and args.layers < 2:
        raise InputError(f"--layers must be at least 2 node layers, got {args.layers}")
    if args.max_evals < 1:
        raise InputError(f"--max-evals must be at least 1, got {args.max_evals}")
    if args.fem_weight is not None and (args.target != "both" or not args.fem_weight >= 0):
        raise InputError("--fem-weight needs --target both" if args.target != "both"
                         else f"--fem-weight must be >= 0, got {args.fem_weight:g}")

    as_file = str(args.out).lower().endswith(".json")
    _check_out(args, kind="file" if as_file else "folder")
    train, test = _plans_arg(args.train), _plans_arg(args.test)
    prog = _Progress(args.quiet)
    model, name = _calibration_model(args.model, args.layers)
    if args.materials:
        from .tissue import read_materials

        try:
            model = model.with_materials(read_materials(args.materials))
        except CraniosimError as exc:
            raise type(exc)(f"{args.materials}: {exc}") from None
    checks = {}
    for src in args.check or ():
        other, other_name = _calibration_model(src, model.n_node_layers)
        checks[other_name if other_name not in checks and other_name != name else src] = other
    ensure_warm()
    prog(f"calibrating against {'the clinical ranges' if args.target == 'clinic' else args.target}")
    params = tuple(p.strip() for p in args.params.split(",") if p.strip())
    result = calibrate(model, train, test, target=args.target, params=params, nonlinear=args.nonlinear,
                       fem_weight=FEM_WEIGHT if args.fem_weight is None else args.fem_weight, max_evals=args.max_evals,
                       check_models=checks, element=args.element)
    if as_file:
        with output_file(args.out, overwrite=args.overwrite, protect=_inputs(args), option="--out") as tmp:
            write_calibration(result, tmp, model=name)
    else:
        with _out_dir(args) as tmp:
            write_calibration(result, tmp, model=name)
    prog.done()
    if not args.quiet:
        print(format_calibration(result))
    return 0


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: what the user waits for, MSC at the paper's sizes and larger, MSS and FEM")
    p.add_argument("--quick", action="store_true", help="MSC only, without the 100x lattices (3 repeats)")
    p.add_argument("--user", action="store_true",
                   help="only what the user waits for (the craniosim commands) and its rows of issue 15's table")
    p.add_argument("--repeats", type=int, default=7, help="timed MSC solves per lattice (median reported; default 7)")
    p.add_argument("--runs", type=int, default=3, help="runs of each command and reference solve (median; default 3)")
    p.add_argument("--ct", metavar="CT", help="CT for the build and simulate timings (default vhf_head_ct.nrrd, else phantom)")
    p.add_argument("--nonlinear", action="store_true", help="add the hyperelastic FEM to the reference table (slow)")
    p.add_argument("--engine", choices=("msc", "elastic", "both"), default="both",
                   help="engines timed on the real models beside MSS and FEM (default both)")
    from .elastic import DEFAULT_ELEMENT, ELEMENTS

    p.add_argument("--element", choices=ELEMENTS, default=None,
                   help=f"the element of the elastic engine and the linear FEM timed (default {DEFAULT_ELEMENT})")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    _add_overwrite(p)


def _run_bench(args: argparse.Namespace) -> int:
    if args.repeats < 1 or args.runs < 1:
        raise CraniosimError(f"--repeats and --runs must be at least 1, got {args.repeats}, {args.runs}")
    if args.json is not None:
        from .output import check_output

        check_output(args.json, overwrite=args.overwrite, kind="file", option="--json")
    if args.quick and args.user:
        raise CraniosimError("--quick and --user exclude each other (--quick times MSC only)")
    if args.element is not None and (args.engine == "msc" or args.quick or args.user):
        raise CraniosimError(f"--element {args.element} is the elastic engine's and the FEM's: it needs the reference "
                             "table (not --quick or --user) with --engine elastic or both")
    out: dict = {}
    if not args.quick:
        from .bench.user import format_user, user_benchmark

        user = user_benchmark(args.ct, repeats=args.runs)
        print("What the user waits for (craniosim commands, each a fresh process)")
        print(format_user(user), flush=True)
        print()
        out["user"] = user
        from .bench.user import then_and_now

        then = then_and_now(args.ct, repeats=args.runs)
        if then is not None:
            print("The issue's code and this one, alternately (benchmarks/then_and_now.py: build and demo)")
            print(then.get("table") or then["error"], flush=True)
            print()
            out["then_and_now"] = then
    if args.user:
        from .bench.user import format_targets, issue_targets

        out["targets"] = issue_targets(out["user"], then=out.get("then_and_now"))
        print("Issue 15's rows of this table, against their targets")
        print(format_targets(out["targets"]))
    else:
        _bench_solvers(args, out)
    if args.json:
        from .output import output_file

        with output_file(args.json, overwrite=args.overwrite, option="--json") as tmp:
            _write_json(tmp, out)
    return 0


def _bench_solvers(args: argparse.Namespace, out: dict) -> None:
    """``craniosim bench``'s solver tables (MSC lattices, the one-pass baseline, the
    reference solvers) and issue 15's table, into ``out``."""
    import os

    from threadpoolctl import threadpool_limits

    from .bench import benchmark, format_benchmark, machine
    from .msc import warmup

    with threadpool_limits(limits=1):
        warm = warmup()
        print(f"MSC kernel on the example lattices; machine: {machine()}; load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; kernel warm-up (compile or load from cache) {warm:.2f} s")
        rows = benchmark(quick=args.quick) if args.quick else benchmark(repeats=args.repeats)
    print(format_benchmark(rows), flush=True)
    out.update({"msc": rows, "msc_warmup_s": warm})
    if not args.quick:
        from .bench.user import kernel_baseline

        base = kernel_baseline()
        if base:
            print()
            print("MSC solve() against a one-pass wavefront baseline on the same springs (benchmarks/bench_kernel.py)")
            print(base, flush=True)
            out["kernel_baseline"] = base
        from .bench.suite import benchmark_suite, format_suite

        engines = ("msc", "elastic") if args.engine == "both" else (args.engine,)
        methods = engines + ("mss", "mss_shear", "fem") + (("fem_nh",) if args.nonlinear else ())
        suite = benchmark_suite(methods=methods, repeats=args.runs, element=args.element)
        print()
        print("Reference solvers on the same models (6 mm setback)")
        print(format_suite(suite))
        out["reference"] = suite
        from .bench.user import format_targets, issue_targets

        targets = issue_targets(out.get("user"), base, suite, out.get("then_and_now"))
        print()
        print("Issue 15 in one table: each row measured above, in this run, against its target")
        print(format_targets(targets))
        out["targets"] = targets


def _add_warmup(sub) -> None:
    sub.add_parser("warmup", help="compile the solver kernels into the cache now (done by 'make demo'; else on first use)")


def _run_warmup(args: argparse.Namespace) -> int:
    from .jit import warmup
    from .phantom import cached_codes, make_phantom, phantom_cache_dir

    info = warmup()
    t = time.perf_counter()
    ph = make_phantom(cache=True)  # the demo's CT: sampled now, read from the cache by the demo
    phantom_s = time.perf_counter() - t
    if not args.quiet:
        print(f"kernels ready in {info['total']:.2f} s (MSC {info['msc']:.2f} s, MSS {info['mss']:.2f} s); "
              f"cache: {info['cache']}" + ("" if info["stamped"] else " (not writable: compiled for this run only)"))
        folder = phantom_cache_dir()
        stored = cached_codes(folder, 1.0, 0, ph.codes.shape) is not None
        print(f"phantom voxels ready in {phantom_s:.2f} s: {folder}"
              + ("" if stored else " (not writable: sampled by each run)"))
    return 0


# ---------------------------------------------------------------------------------------
# craniosim serve (the planner in the browser) and craniosim planner (retired: points to serve)


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="the interactive planner in the browser: move bone segments, the face follows")
    p.add_argument("model", help="model folder written by 'craniosim build'")
    _add_plan_args(p, required=False)
    p.add_argument("--segments", default="", metavar="PRESET,...",
                   help="extra segments to offer, e.g. lefort1,genioplasty (a cut segment stays unless moved itself)")
    p.add_argument("--materials", metavar="FILE", help="override the model's per-layer materials (JSON)")
    _add_engine_arg(p)
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0: any free port)")
    p.add_argument("--host", default=None,
                   help="listen on this interface instead of 127.0.0.1 (others can then reach the planner)")
    p.add_argument("--open", action="store_true", help="open the page in the system's browser")
    p.add_argument("--landmarks", metavar="MRK_JSON",
                   help="cephalometric landmarks of this head (3D Slicer markups, LPS or RAS): the landmark table then "
                        "gives the published soft/hard ratios of the operation")
    p.add_argument("--workdir", default=".", help="folder for the page's default plan file and export folder")
    p.add_argument("--overwrite", action="store_true",
                   help="let the page replace existing plan files and craniosim's earlier results in an export folder "
                        "(the page has the same switch)")


def _run_serve(args: argparse.Namespace) -> int:
    from .webplanner import serve

    element = _engine_element(args)
    plan = _plan(args)
    landmarks = None
    if args.landmarks:
        from .cephalometry import read_markups

        landmarks = read_markups(args.landmarks)
    model = _load_model_arg(args)
    segments = [s for s in args.segments.split(",") if s]  # a segment the plan cuts itself is not added twice
    return serve(model, plan=plan, segments=segments, engine=args.engine, host=args.host or "127.0.0.1", port=args.port,
                 allow_remote=args.host is not None, open_browser=args.open, force=args.force, workdir=args.workdir,
                 quiet=args.quiet, landmarks=landmarks, overwrite=args.overwrite, protect=_inputs(args), element=element)


def _add_planner(sub) -> None:
    p = sub.add_parser("planner", help="retired: the planner runs in the browser now ('craniosim serve')")
    p.add_argument("model", nargs="?", default="MODEL_DIR", help="model folder")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def _run_planner(args: argparse.Namespace) -> int:
    raise CraniosimError(f"the desktop planner is retired; run the planner in the browser: craniosim serve {args.model} "
                         "[--plan PLAN | --preset NAME] [--open]")


# ---------------------------------------------------------------------------------------
# craniosim batch


def _add_batch(sub) -> None:
    p = sub.add_parser("batch", help="many cases on Dask: build, simulate every plan, validate; one cohort table")
    p.add_argument("cases", help="CASES file (.csv or .yaml): id, ct (path or phantom:N), plans, landmarks, engine, "
                                 "materials, build options")
    p.add_argument("--out", required=True, help="batch folder: one folder per case, cohort.csv/.parquet/.html")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes, one thread each "
                                                            "(default: the CPU count)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (e.g. tcp://host:8786) instead "
                                                          "of a LocalCluster; the workers must see --out")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="skip the cases already complete in --out")
    g.add_argument("--overwrite", action="store_true", help="run every case again into a folder of an earlier batch")
    p.add_argument("--no-pictures", action="store_true", help="skip the pictures of each plan")
    p.add_argument("--frames", type=int, default=10, help="animation frames for rotation plans (default 10)")
    p.add_argument("--dashboard", default=":8787", metavar="ADDRESS",
                   help="LocalCluster dashboard address (default :8787; 'none' for no dashboard)")


def _run_batch(args: argparse.Namespace) -> int:
    from .batch import read_cases, run_batch

    cases = read_cases(args.cases)
    dashboard = None if args.dashboard.lower() in ("none", "off", "") else args.dashboard
    res = run_batch(cases, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                    overwrite=args.overwrite, pictures=not args.no_pictures, frames=args.frames, quiet=args.quiet,
                    dashboard=dashboard, cases_file=str(args.cases))
    c = res["counts"]
    if not args.quiet:
        print(f"{len(res['records'])} cases: {c['ok']} ok, {c['partial']} with a failed plan, {c['failed']} failed"
              f" ({c['skipped']} already complete); {len(res['rows'])} rows in {res['elapsed_s']:.1f} s -> "
              f"{res['files']['html']}")
    return 0


# ---------------------------------------------------------------------------------------
# command table

_COMMANDS = {
    "phantom": (_add_phantom, _run_phantom),
    "surfaces": (_add_surfaces, _run_surfaces),
    "build": (_add_build, _run_build),
    "simulate": (_add_simulate, _run_simulate),
    "validate": (_add_validate, _run_validate),
    "demo": (_add_demo, _run_demo),
    "compare": (_add_compare, _run_compare),
    "calibrate": (_add_calibrate, _run_calibrate),
    "serve": (_add_serve, _run_serve),
    "planner": (_add_planner, _run_planner),
    "bench": (_add_bench, _run_bench),
    "warmup": (_add_warmup, _run_warmup),
    "batch": (_add_batch, _run_batch),
}


class _NotSelected(Exception):
    """Raised by :func:`build_parser` to skip declaring the options of a command not used."""


def _selected_command(argv: Sequence[str] | None) -> str | None:
    """The command named in ``argv`` (its first token that is one), or None."""
    for token in sys.argv[1:] if argv is None else argv:
        if token in _COMMANDS:
            return token
    return None


def build_parser(argv: Sequence[str] | None = None, *, all_commands: bool = True) -> argparse.ArgumentParser:
    """The argument parser of the ``craniosim`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments to be parsed (default ``sys.argv[1:]``); used with
        ``all_commands=False`` only.
    all_commands : bool
        Declare the options of every command (default). With False only the command named
        in ``argv`` gets its options (the others are listed with their help line), so that
        ``craniosim --help`` and a usage error import none of the stages' modules.

    Returns
    -------
    argparse.ArgumentParser
        One subcommand per entry of the command table; usage errors exit with status 2.

    Examples
    --------
    >>> build_parser(["build", "phantom", "--out", "m"], all_commands=False).parse_args(
    ...     ["build", "phantom", "--out", "m"]).skin_faces
    10000
    """
    parser = _Parser(prog="craniosim", description="Craniofacial surgery simulation (mass-spring chain).")
    parser.add_argument("--version", action="version", version=f"craniosim {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log stage timings")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log stage timings")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress output")

    selected = None if all_commands else _selected_command(argv)

    class _Sub:
        """Subparser factory that gives every command the common -v/-q options."""

        def add_parser(self, name: str, **kw):
            p = sub.add_parser(name, parents=[common], **kw)
            if not all_commands and name != selected:
                raise _NotSelected  # listed with its help line; its options are not needed
            return p

    for add, _ in _COMMANDS.values():
        try:
            add(_Sub())
        except _NotSelected:
            pass
    return parser


#: The older two generations' thresholds of Python's cyclic garbage collector while a
#: command runs (CPython's default is 10 and 10; the youngest generation keeps its
#: default). A command imports numba, scipy and VTK, hundreds of thousands of objects that
#: live as long as the process: with the default, one ``craniosim demo`` ran 33 collections
#: of the middle generation and 3 of all in its main process, 0.22-0.27 s; with these, 7 and
#: 0, 0.09-0.12 s (``gc.callbacks``, 2026-12-18). Garbage cycles still die young as before.
GC_OLDER_THRESHOLDS = (100, 100)


@contextlib.contextmanager
def _collect_less_often():
    """Raise the older generations' collection thresholds to :data:`GC_OLDER_THRESHOLDS`
    for the block (never lower them); restore the caller's thresholds after it."""
    old = gc.get_threshold()
    gc.set_threshold(old[0], max(old[1], GC_OLDER_THRESHOLDS[0]), max(old[2], GC_OLDER_THRESHOLDS[1]))
    try:
        yield
    finally:
        gc.set_threshold(*old)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0, 2 for a bad input (one line ``craniosim: error: ...`` on stderr),
        130 when interrupted.

    Examples
    --------
    >>> main(["simulate", "no_such_model", "--preset", "setback", "--out", "unused", "--frames", "0"])
    2
    """
    parser = build_parser(argv, all_commands=False)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="craniosim: %(message)s",
        stream=sys.stderr,
        force=True,
    )
    with warnings.catch_warnings(), _collect_less_often():
        if args.verbose:
            logging.captureWarnings(True)  # library warnings as log lines, with -v only
        else:
            warnings.simplefilter("ignore")  # numpy, pyvista and VTK warnings are not the user's business
        _quiet_native_libraries(args.command)
        try:
            return _COMMANDS[args.command][1](args)
        except CraniosimError as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if not isinstance(exc, PlanError):  # plan files use their own names (upper_centre is a point)
                msg = _cli_words(msg, _option_names(parser, args.command))
            sys.stderr.write(f"craniosim: error: {msg}\n")
            return 2
        except KeyboardInterrupt:
            sys.stderr.write("craniosim: interrupted\n")
            return 130
        finally:
            logging.captureWarnings(False)


def console() -> None:
    """The ``craniosim`` command: :func:`main`, then the exit without the interpreter's teardown.

    Once :func:`main` has returned, every output file is written and closed (the output
    rule writes into a temporary folder and renames it), so what is left is freeing every
    module and object one by one (numba's compiled code, VTK, the arrays): 0.2-0.3 s of
    a 1.1 s ``simulate`` and up to a second under load, with nothing for the user. After
    flushing the standard streams and the log handlers the process ends with
    ``os._exit``, unless another thread or a child process still runs (a Dask cluster
    closing, a server), in which case the normal exit waits for them.
    """
    import os
    import threading

    rc = main()
    mp = sys.modules.get("multiprocessing")
    if threading.active_count() > 1 or (mp is not None and mp.active_children()):
        sys.exit(rc)
    forked = sys.modules.get("craniosim.forked")
    if forked is not None:  # children that end by themselves (done by now, as a rule): reaped
        forked.reap_ended(block=True)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can reach it
            pass
    os._exit(rc)


#: API argument names that the command line spells differently.
_API_TO_CLI = {"mandible_planes": "--mandible-plane", "find_mandible": "--no-auto-mandible",
               "drop_inverted": "--keep-inverted", "n_frames": "--frames"}


def _option_names(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """API argument name -> the command's option (``lip_z`` -> ``--lip-z``)."""
    names = dict(_API_TO_CLI)
    for action in parser._actions:  # noqa: SLF001 - argparse keeps subparsers only here
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:  # noqa: SLF001
            for a in action.choices[command]._actions:  # noqa: SLF001
                longs = [o for o in a.option_strings if o.startswith("--")]
                if longs and "_" in a.dest:
                    names[a.dest] = longs[0]
    return names


def _cli_words(message: str, names: dict[str, str]) -> str:
    """A message with API argument names replaced by the command-line options.

    Examples
    --------
    >>> _cli_words("lip level: give it with lip_z", {"lip_z": "--lip-z"})
    'lip level: give it with --lip-z'
    """
    import re

    for api, opt in sorted(names.items(), key=lambda kv: -len(kv[0])):
        message = re.sub(rf"(?<![\w.\-/]){re.escape(api)}(?![\w\-])", opt, message)
    return message


def _quiet_native_libraries(command: str) -> None:
    """Silence what VTK and ITK print on their own (warnings of the C++ libraries), from the
    moment each is imported: a command refused for a bad input never loads them."""
    if command in ("surfaces", "build", "phantom"):
        _when_imported("SimpleITK", lambda sitk: sitk.ProcessObject.SetGlobalWarningDisplay(False))
    if command != "bench":
        _when_imported("vtkmodules", _quiet_vtk)  # the package: its extension modules come right after


def _quiet_vtk(_package=None) -> None:
    from vtkmodules.vtkCommonCore import vtkObject

    vtkObject.GlobalWarningDisplayOff()


class _ImportHook:
    """A ``sys.meta_path`` finder that calls ``hook(module)`` right after ``name`` is first
    imported, then steps aside (see :func:`_when_imported`)."""

    def __init__(self, name: str, hook) -> None:
        self.name, self.hook = name, hook

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname != self.name:
            return None
        import importlib.util

        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)  # the other finders' answer
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = _HookedLoader(spec.loader, self.hook)
        return spec


class _HookedLoader:
    """A module loader that runs a hook on the module once it is executed."""

    def __init__(self, loader, hook) -> None:
        self.loader, self.hook = loader, hook

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module) -> None:
        self.loader.exec_module(module)
        self.hook(module)


def _when_imported(name: str, hook) -> None:
    """Call ``hook(module)`` when module ``name`` is imported: now if it already is, else
    right after its first import.

    Examples
    --------
    >>> seen = []
    >>> _when_imported("json", lambda m: seen.append(m.__name__))
    >>> seen
    ['json']
    """
    if name in sys.modules:
        hook(sys.modules[name])
        return
    if not any(isinstance(f, _ImportHook) and f.name == name for f in sys.meta_path):
        sys.meta_path.insert(0, _ImportHook(name, hook))
