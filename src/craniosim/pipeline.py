"""CT volume -> tissue model: the stage options, their defaults, and :func:`build_model`.

This is the one place where the options of the model-building stages and their
defaults live, as small frozen dataclasses: :class:`SegmentOptions`
(:func:`craniosim.segment.segment`), :class:`SurfaceOptions`
(:func:`craniosim.surface.extract_surfaces`), :class:`CephalometryOptions`
(:func:`craniosim.cephalometry.find_cephalometry`) and :class:`TissueOptions`
(:func:`craniosim.tissue.build_tissue`), gathered in :class:`BuildOptions`.

The cephalometric landmarks are found between the surfaces and the tissue: their
stomion gives the tissue model its lip level (unless the user gives ``lip_z`` or
landmarks), and they are stored in the model (``TissueModel.cephalometry``) so that
plans place their osteotomies by them. The command
line reads its defaults from them and validates them before any heavy work.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field
from typing import Any

from . import anatomy, forked
from .errors import ModelError
from .heap import kept_heap
from .landmarks import REGIONS, Landmarks, find_landmarks
from .output import jsonable
from .segment import BONE_HU, SKIN_HU, segment
from .surface import SURFACE_LIBRARIES, check_contour_step, extract_surfaces, start_skin_surface
from .tissue import BONE_MARGIN_MM, COLUMN_RULES, COLUMNS_DEFAULT, Material, TissueModel, build_tissue

__all__ = ["BuildOptions", "CephalometryOptions", "SegmentOptions", "SurfaceOptions", "TissueOptions", "NOSE_RULES", "build_model", "nasal_skeleton", "phantom_model"]


def _kwargs(options) -> dict[str, Any]:
    return {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}


@dataclass(frozen=True)
class SegmentOptions:
    """Options of :func:`craniosim.segment.segment`.

    Attributes
    ----------
    skin_hu : float
        Air / tissue threshold (HU).
    bone_hu : float
        Bone threshold (HU).
    shoulder_cut_z : float or None
        Drop everything below this LPS z (mm).
    mandible_planes : sequence or None
        Manual mandible split: (point, normal) pairs in LPS mm.
    min_bone_mm3 : float
        Bone components smaller than this are dropped (mm³).
    find_mandible : bool
        Split the mandible off automatically.

    Examples
    --------
    >>> SegmentOptions().skin_hu, SegmentOptions().bone_hu
    (-300.0, 250.0)
    """

    skin_hu: float = SKIN_HU
    bone_hu: float = BONE_HU
    shoulder_cut_z: float | None = None
    mandible_planes: Any = None
    min_bone_mm3: float = 1500.0
    find_mandible: bool = True

    def validate(self) -> None:
        """Raise :class:`~craniosim.errors.ModelError` for an impossible option."""
        if not self.min_bone_mm3 >= 0:
            raise ModelError(f"min_bone_mm3 must be >= 0, got {self.min_bone_mm3:g}")


@dataclass(frozen=True)
class SurfaceOptions:
    """Options of :func:`craniosim.surface.extract_surfaces`.

    Attributes
    ----------
    skin_faces : int or None
        Skin triangles after decimation (0 or None: full resolution).
    bone_faces : int or None
        Bone triangles after decimation, shared by skull and mandible (0 or None: full).
    smooth_iterations : int
        Non-shrinking smoothing iterations.
    skin_step, bone_step : int
        Contour the head mask, and the bone pieces, on blocks of this many voxels a side
        (default 1: the voxels themselves; 2 leaves about a quarter of the triangles to
        decimate; README, "Benchmarks", says what it changes and what it saves).

    Examples
    --------
    >>> SurfaceOptions().skin_faces
    10000
    """

    skin_faces: int | None = 10000
    bone_faces: int | None = 20000
    smooth_iterations: int = 20
    skin_step: int = 1
    bone_step: int = 1

    def validate(self) -> None:
        """Raise :class:`~craniosim.errors.ModelError` for an impossible option."""
        for name in ("skin_faces", "bone_faces", "smooth_iterations"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ModelError(f"{name} must be >= 0, got {value}")
        for name in ("skin_step", "bone_step"):
            check_contour_step(name, getattr(self, name))


@dataclass(frozen=True)
class CephalometryOptions:
    """Options of the cephalometric landmarks (:func:`craniosim.cephalometry.find_cephalometry`).

    Attributes
    ----------
    cephalometry : bool
        Find the landmarks (needed by the anatomical osteotomies of plans).
    landmark_overrides : str, Path, mapping or None
        A 3D Slicer markups file (``.mrk.json``) or a mapping label -> LPS position (mm)
        replacing detected landmarks.

    Examples
    --------
    >>> CephalometryOptions().cephalometry
    True
    """

    cephalometry: bool = True
    landmark_overrides: Any = None

    def validate(self) -> None:
        """Raise :class:`~craniosim.errors.InputError` for an unreadable overrides file."""
        from pathlib import Path

        if isinstance(self.landmark_overrides, (str, Path)):
            from .cephalometry import read_markups

            read_markups(self.landmark_overrides)


@dataclass(frozen=True)
class TissueOptions:
    """Options of :func:`craniosim.tissue.build_tissue` (see it for their meaning).

    Attributes
    ----------
    landmarks : Landmarks or None
        Landmarks to use instead of the automatic ones.
    lip_z : float or None
        Lip level, LPS z (mm).
    upper_centre, lower_centre : tuple or None
        Ray centres (LPS mm).
    region : str
        One of :data:`craniosim.landmarks.REGIONS`.
    layers : int or sequence of Layer
        Node layers from skin to bone (3: the paper's), or the tissue layers.
    fill : str
        Second pass for rays with no bone hit: ``"local"`` (the mean depth of the bone
        found within ``fill_radius`` on the skin; the nose's rays the mean) or
        ``"average"`` (the paper's: the mean depth of every ray with a hit).
    fill_radius : float
        Radius of the local average (mm).
    max_thickness, min_thickness : float
        Bone hits deeper / shallower than this are rejected (mm).
    shear : bool
        Diagonal springs across prism side faces.
    patient_layers : bool
        Layer boundaries from the CT intensity along each ray.
    materials : dict of str to Material or None
        Layer materials by layer name.
    drop_inverted : bool
        Drop skin triangles whose prisms invert.
    split_lips : bool
        Cut the springs across the mouth slit.
    retry : bool
        Cast rays without an accepted bone hit again (inward normal, nearest bone) before any fill.
    bone_margin : float or None
        Keep only skin with real bone beneath plus this free margin (mm); None: the whole region.
    nose_rule : str
        One of :data:`NOSE_RULES`: end the external nose's columns on the nasal skeleton
        above the Le Fort I line (:func:`nasal_skeleton`; ``build_tissue(nose=)``); needs
        the cephalometry. Default ``"off"`` (README, *Clinical validation*; measured in
        ``docs/history.md``, *The midface candidates*).
    columns : str
        One of :data:`craniosim.tissue.COLUMN_RULES`: ``"inverted"`` (default) or
        ``"sound"`` (no collapsed columns, hence no sliver tetrahedra; see
        :func:`craniosim.tissue.build_tissue`).

    Examples
    --------
    >>> TissueOptions(max_thickness=0.2).validate()
    Traceback (most recent call last):
    ...
    craniosim.errors.ModelError: need max_thickness > min_thickness >= 0, got 0.2, 0.5
    """

    landmarks: Landmarks | None = None
    lip_z: float | None = None
    upper_centre: Any = None
    lower_centre: Any = None
    region: str = "face"
    layers: Any = 3
    fill: str = "local"
    fill_radius: float = 15.0
    max_thickness: float = 40.0
    min_thickness: float = 0.5
    shear: bool = False
    patient_layers: bool = False
    materials: dict[str, Material] | None = None
    drop_inverted: bool = True
    split_lips: bool = True
    retry: bool = True
    bone_margin: float | None = BONE_MARGIN_MM
    nose_rule: str = "off"
    columns: str = COLUMNS_DEFAULT

    def validate(self) -> None:
        """Raise :class:`~craniosim.errors.ModelError` for an impossible option."""
        if self.region not in REGIONS:
            raise ModelError(f"unknown region {self.region!r}: choose one of {', '.join(REGIONS)}")
        if self.fill not in ("average", "local"):
            raise ModelError(f"fill must be 'average' or 'local', got {self.fill!r}")
        if not (self.max_thickness > self.min_thickness >= 0):
            raise ModelError(f"need max_thickness > min_thickness >= 0, got {self.max_thickness}, {self.min_thickness}")
        if self.columns not in COLUMN_RULES:
            raise ModelError(f"unknown column rule {self.columns!r}: choose one of {', '.join(COLUMN_RULES)}")
        if self.nose_rule not in NOSE_RULES:
            raise ModelError(f"unknown nose rule {self.nose_rule!r}: choose one of {', '.join(NOSE_RULES)}")
        if self.bone_margin is not None and not self.bone_margin >= 0:
            raise ModelError(f"bone_margin must be >= 0 mm or None, got {self.bone_margin}")
        if isinstance(self.layers, int) and self.layers < 2:
            raise ModelError(f"a tissue model needs at least 2 node layers, got {self.layers}")


@dataclass(frozen=True)
class BuildOptions:
    """The options of every stage of :func:`build_model`.

    Examples
    --------
    >>> BuildOptions.from_kwargs(skin_faces=5000, region="lower-face").surfaces.skin_faces
    5000
    """

    segment: SegmentOptions = field(default_factory=SegmentOptions)
    surfaces: SurfaceOptions = field(default_factory=SurfaceOptions)
    tissue: TissueOptions = field(default_factory=TissueOptions)
    cephalometry: CephalometryOptions = field(default_factory=CephalometryOptions)

    @classmethod
    def from_kwargs(cls, **options: Any) -> "BuildOptions":
        """Route flat keyword options (as :func:`build_model` takes them) to their stage.

        Raises
        ------
        TypeError
            For an option no stage has.

        Parameters
        ----------
        **options
            Fields of :class:`SegmentOptions`, :class:`SurfaceOptions`, :class:`TissueOptions`
            and :class:`CephalometryOptions`.

        Returns
        -------
        BuildOptions
            The options grouped by stage.
        """
        parts = {}
        for name, kind in (("segment", SegmentOptions), ("surfaces", SurfaceOptions), ("tissue", TissueOptions),
                           ("cephalometry", CephalometryOptions)):
            keys = {f.name for f in dataclasses.fields(kind)}
            parts[name] = kind(**{k: options.pop(k) for k in list(options) if k in keys})
        if options:
            raise TypeError(f"build_model: unknown option(s) {', '.join(sorted(options))}")
        return cls(**parts)

    def validate(self) -> None:
        """Check every stage's options (cheap; before the CT is loaded)."""
        self.segment.validate()
        self.surfaces.validate()
        self.tissue.validate()
        self.cephalometry.validate()


def build_model(volume, options: BuildOptions | None = None, *, segmentation=None, surfaces=None,
                accept_anatomy: bool = False, **kwargs: Any) -> TissueModel:
    """The whole pipeline: CT volume -> segmentation -> surfaces -> tissue model.

    Parameters
    ----------
    volume : Volume
        The head CT (HU, LPS mm).
    options : BuildOptions, optional
        Options of every stage (default: :class:`BuildOptions` defaults).
    segmentation : Segmentation, optional
        The segmentation of ``volume``, if already made (with ``options.segment``).
    surfaces : Surfaces, optional
        Its surfaces, if already extracted (with ``options.surfaces``).
    accept_anatomy : bool
        Build even when an anatomy check (:mod:`craniosim.anatomy`) fails; the failures
        are kept as warnings in ``info["anatomy_checks"]``.
    **kwargs
        Or flat stage options (``skin_hu=...``, ``skin_faces=...``, ``region=...``), routed
        by :meth:`BuildOptions.from_kwargs`; not together with ``options``.

    Returns
    -------
    TissueModel
        The model with its cephalometric landmarks (``cephalometry``, unless switched
        off); stage timings in ``info["timing_s"]``, the segmentation's numbers in
        ``info["segmentation"]``.

    Raises
    ------
    ModelError
        For impossible options, a CT without bone, a failed anatomy check (an upside-down
        head that cannot be turned upright, no mandible, a face cut by the field of
        view, implausible landmarks; see ``accept_anatomy``), or a model that cannot be
        built.

    Examples
    --------
    >>> from craniosim import make_phantom
    >>> model = build_model(make_phantom(spacing=2.0).volume, skin_faces=8000)  # 2 mm voxels: about 1.5 s
    >>> model.n_node_layers, model.info["prisms_inverted"], model.info["skin_triangles"] <= 8000
    (3, 0, True)
    """
    if options is None:
        options = BuildOptions.from_kwargs(**kwargs)
    elif kwargs:
        raise TypeError("build_model: give either options or keyword options, not both")
    options.validate()
    with kept_heap():
        return _build(volume, options, segmentation, surfaces, accept_anatomy)


def _build(volume, options: BuildOptions, segmentation, surfaces, accept_anatomy: bool) -> TissueModel:
    """:func:`build_model` after its options are checked."""
    t0 = time.perf_counter()
    skin = []  # the skin surface needs only the head mask: made in a child while the bone is segmented
    orienting = None
    if segmentation is None:  # judged in a thread while the head mask is made (numpy lets go of the lock)
        orienting = _Orienting(volume, options.segment.skin_hu)

    def oriented(given) -> Any:
        """The orientation check's result (raised now when it fails): the upright volume,
        or :class:`_Turned` to segment it again when the head was turned upright."""
        nonlocal orienting, upright
        if orienting is not None:
            upright_volume, upright = orienting.result()
            orienting = None
            anatomy.enforce([upright], accept_anatomy)
            if upright_volume is not given:
                raise _Turned(upright_volume)
        return given

    def start_skin(head, start_kji) -> None:
        oriented(volume)  # before any fork: no thread left, and the head mask is of the upright head
        forked.wait_imports()  # the child's libraries are in
        skin.append(start_skin_surface(volume, head, start_kji, skin_faces=options.surfaces.skin_faces,
                                       smooth_iterations=options.surfaces.smooth_iterations,
                                       skin_step=options.surfaces.skin_step))

    if segmentation is None and surfaces is None:  # the surfaces' libraries load while the head mask is made
        forked.import_meanwhile(*SURFACE_LIBRARIES, "scipy.ndimage")  # and the mandible's growth
    upright = anatomy.Check("orientation", "skipped", "segmentation given: not judged")
    ceph_prep = None  # made while the skull's child works (when the surfaces are made here)
    try:
        if segmentation is None:
            hook = start_skin if surfaces is None else None
            try:
                seg = segment(volume, **_kwargs(options.segment), on_head=hook)
                oriented(volume)
            except _Turned as turned:  # the segmentation of the volume as stored is dropped
                volume = turned.volume
                seg = segment(volume, **_kwargs(options.segment), on_head=hook)
        else:
            seg = segmentation
        t1 = time.perf_counter()
        if surfaces is None:
            def meanwhile(volume=volume, seg=seg) -> None:
                """While the skull's child works: the later stages' libraries, and what the
                cephalometry reads from the CT and the segmentation alone."""
                nonlocal ceph_prep
                _load_later_stages()
                if options.cephalometry.cephalometry:
                    from .cephalometry import prepare_cephalometry

                    ceph_prep = prepare_cephalometry(volume, seg)

            surfaces = extract_surfaces(volume, seg, **_kwargs(options.surfaces), skin=skin[0] if skin else None,
                                        meanwhile=meanwhile)
    finally:
        if orienting is not None:  # an error before the check was collected: no thread left behind
            orienting.join()
        forked.wait_imports()  # no import thread left behind on an error
        for job in skin:
            job.cancel()  # collected already, or an error: no child left behind
    t2 = time.perf_counter()
    checks = [upright] + anatomy.check_surfaces(volume, seg, surfaces, find_mandible=options.segment.find_mandible)
    anatomy.enforce(checks, accept_anatomy)
    ceph = None
    tissue = options.tissue
    if options.cephalometry.cephalometry:
        from .cephalometry import find_cephalometry

        ceph = find_cephalometry(volume, seg, surfaces, overrides=options.cephalometry.landmark_overrides,
                                 prepared=ceph_prep)
        if tissue.landmarks is None and tissue.lip_z is None:
            # the cephalometric stomion is the lip level (the user's lip_z or landmarks win)
            lm = find_landmarks(surfaces.skin, surfaces.bone, surfaces.bone_piece, stomion_z=ceph.lip_z,
                                upper_centre=tissue.upper_centre, lower_centre=tissue.lower_centre)
            tissue = dataclasses.replace(tissue, landmarks=lm)
    t3 = time.perf_counter()
    kw = _kwargs(tissue)
    nose = nasal_skeleton(ceph, kw.pop("nose_rule"))
    model = build_tissue(surfaces, volume=volume, nose=nose, **kw)
    model.cephalometry = ceph
    t4 = time.perf_counter()
    checks += anatomy.check_landmarks(model.landmarks, model.bone, model.bone_piece)
    model.info["anatomy_checks"] = anatomy.enforce(checks, accept_anatomy)
    timing = dict(model.info.get("timing_s", {}))
    timing.update({"segment": t1 - t0, "surfaces": t2 - t1, "cephalometry": t3 - t2, "tissue": t4 - t3,
                   "total": t4 - t0})
    model.info["timing_s"] = timing
    model.info["segmentation"] = jsonable(getattr(seg, "info", {}))
    model.info["surfaces"] = {"skull_decimated_in": surfaces.info.get("skull_decimated_in", "given")}
    return model


class _Turned(Exception):
    """The orientation check turned the head upright: the segmentation starts again on
    ``volume`` (not an error; never leaves :func:`build_model`)."""

    def __init__(self, volume) -> None:
        super().__init__("the head was turned upright")
        self.volume = volume


class _Orienting:
    """:func:`craniosim.anatomy.orient` in a thread: while it judges the head's orientation
    (a few numpy passes over a subsampled copy, most of them without Python's lock) the
    head mask of the volume as stored is made. The head is nearly always stored upright
    (orient returns the very volume it was given): then the head mask is the one it needs;
    otherwise the segmentation starts again on the turned volume. Errors are raised by
    :meth:`result`."""

    def __init__(self, volume, skin_hu: float) -> None:
        import threading

        self._out: list = []

        def run() -> None:
            try:
                self._out.append((True, anatomy.orient(volume, skin_hu)))
            except BaseException as exc:  # noqa: BLE001 - raised again by result()
                self._out.append((False, exc))

        self._thread = threading.Thread(target=run, name="craniosim-orient", daemon=True)
        self._thread.start()

    def join(self) -> None:
        self._thread.join()

    def result(self):
        """(volume, Check) as :func:`craniosim.anatomy.orient` returns them (after the thread ended)."""
        self._thread.join()
        ok, value = self._out[0]
        if not ok:
            raise value
        return value


#: Modules the stages after the surfaces import: Embree's ray scene (tissue rays) and
#: VTK's XML writers (``model.vtu``).
LATER_LIBRARIES = ("embreex.rtcore_scene", "embreex.mesh_construction", "vtkmodules.vtkIOXML")


#: The tissue build's nose rules (``TissueOptions.nose_rule``): ``"off"`` (every column
#: takes the bone its ray reaches), ``"skeleton"`` (the nose's columns end on the nasal
#: skeleton but the mid-sagittal strip below it, branch b11nose), ``"skeleton_tip"`` (only
#: the anatomical columella keeps its ray's bone; the tip lobule hangs from the skeleton).
NOSE_RULES = ("off", "skeleton", "skeleton_tip")


def nasal_skeleton(ceph, rule: str = "skeleton") -> "NasalSkeleton | None":
    """The external nose and the bone that holds it, from the cephalometry.

    The nasal skeleton is the skull's bone :data:`craniosim.landmarks.NASAL_CLEARANCE_MM`
    above the Le Fort I line (:data:`craniosim.osteotomy.LEFORT_ABOVE_ANS_MM` above ANS,
    the highest cut of the presets): the nasal bones, the frontal processes of the
    maxilla and the piriform rim above the cut.

    Parameters
    ----------
    ceph : craniosim.cephalometry.Cephalometry or None
        The cephalometric landmarks.
    rule : str
        One of :data:`NOSE_RULES`; ``"off"`` gives None, ``"skeleton_tip"`` the
        anatomical columella (needs the pronasale).

    Returns
    -------
    NasalSkeleton or None
        None for ``"off"``, without cephalometry or when ANS, the soft nasion or the
        subnasale (for ``"skeleton_tip"`` also the pronasale) is missing.

    Examples
    --------
    >>> nasal_skeleton(None) is None
    True
    """
    import numpy as np

    from .landmarks import NASAL_CLEARANCE_MM, NasalSkeleton
    from .osteotomy import LEFORT_ABOVE_ANS_MM

    if rule not in NOSE_RULES:
        raise ModelError(f"unknown nose rule {rule!r}: choose one of {', '.join(NOSE_RULES)}")
    need = ("ans", "soft_nasion", "subnasale") + (("pronasale",) if rule == "skeleton_tip" else ())
    if rule == "off" or ceph is None or any(ceph.landmarks[k].status == "missing" for k in need):
        return None
    up = np.asarray(ceph.frame.superior, dtype=np.float64)
    floor = np.asarray(ceph["ans"], dtype=np.float64) + (LEFORT_ABOVE_ANS_MM + NASAL_CLEARANCE_MM) * up
    tip = np.asarray(ceph["pronasale"], dtype=np.float64) if rule == "skeleton_tip" else None
    return NasalSkeleton(ceph.frame, np.asarray(ceph["soft_nasion"], dtype=np.float64),
                         np.asarray(ceph["subnasale"], dtype=np.float64), floor, up, pronasale=tip)


def _load_later_stages() -> None:
    """Load what the cephalometry and tissue stages and the model writer use (scipy's k-d
    tree and image filters, :data:`LATER_LIBRARIES`, the prisms', the plane fit's and the
    section's compiled kernels from numba's cache) while a child decimates the skull."""
    import importlib

    import numpy as np
    import scipy.ndimage  # noqa: F401
    import scipy.spatial  # noqa: F401

    from .cephalometry_kernels import warmup as section_warmup
    from .nearest import warmup as nearest_warmup
    from .tissue.elements import prism_volumes

    for name in LATER_LIBRARIES:
        try:
            importlib.import_module(name)
        except ImportError:  # raised again where the module is used
            pass
    prism_volumes(np.zeros((6, 3)), np.arange(6).reshape(1, 6))
    nearest_warmup()
    section_warmup()


@functools.lru_cache(maxsize=1)
def phantom_model() -> TissueModel:
    """The model of the built-in phantom with default options, built once per process.

    Shared by the examples and the tests; treat it as read-only.

    Returns
    -------
    TissueModel

    Examples
    --------
    >>> phantom_model() is phantom_model()
    True
    """
    from .phantom import make_phantom

    return build_model(make_phantom().volume)
