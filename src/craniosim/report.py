"""Writing a prediction to a folder: meshes, numbers, pictures and ``report.html``.

Layout of the output folder::

    skin_post.{stl,ply,obj,vtp}   post-operative skin; PLY and VTP carry per-vertex
                                  ``displacement_mm`` (magnitude) and ``displacement``
    skin_pre.vtp                  pre-operative skin
    bone_post.{stl,ply,obj,vtp}   moved bone; VTP/PLY carry each vertex's ``segment`` index
    summary.json                  counts, timings, displacement statistics, model quality
    plan.json                     the plan as resolved on this model (LPS mm)
    pictures/*.png                profile_overlay (the mid-sagittal tracing, pre and
                                  predicted, landmarks with their change), pre/post side
                                  by side, superimposed, displacement (fixed colour
                                  range), bone_profile (segments in fixed colours)
    animation.gif, frames/        for plans with a rotation
    report.html                   self-contained page (pictures embedded) linking the files:
                                  input, plan in anatomical words, quality warnings,
                                  landmark table (before, after, change), the clinical
                                  validation table when run

Nothing identifying from the input's DICOM header is ever written.
"""

from __future__ import annotations

import base64
import contextlib
import gc
import html
import json
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .version import __version__
from .heap import kept_heap
from .output import atomic_dir, jsonable
from .plan import plan_to_dict
from .profile import draw_profile, side_by_side
from .engine import ENGINE_LABELS
from .render import Scene, render_animation, render_bone, render_pre_views, render_result_views
from .simulate import Result, animate, fold_places
from .geometry import Mesh, closed_outward, vertex_labels
from .surface import save_mesh

MESH_FORMATS = (".stl", ".ply", ".obj", ".vtp")


def result_summary(result: Result) -> dict:
    """The machine-readable summary of a prediction.

    Parameters
    ----------
    result : Result
        A prediction.

    Returns
    -------
    dict
        JSON-serialisable: version, engine, plan, model counts and info, segments, displacement per
        region (mm), prism, spring and node numbers, timings (s).
    """
    m = result.model
    return jsonable(
        {
            "craniosim_version": __version__,
            "engine": result.engine,
            "element": result.element,
            "outer_boundary": result.setup.outer,
            "plan": plan_to_dict(result.plan),
            "model": {
                "nodes": int(m.nodes.shape[0]),
                "springs": int(m.springs.shape[0]),
                "prisms": int(m.prisms.shape[0]),
                "node_layers": m.n_node_layers,
                "region_vertices": m.n_region,
                "layers": [{"name": layer.name, **layer.material.__dict__} for layer in m.layers],
                "info": m.info,
            },
            "segments": list(result.setup.segment_names),
            "moved_segments": sorted(result.setup.transforms),
            "displacement_mm": {k: v for k, v in result.stats.items() if k not in ("prisms", "springs", "nodes")},
            "prisms": result.stats.get("prisms"),
            "springs": result.stats.get("springs"),
            "nodes": result.stats.get("nodes"),
            "timing_s": result.timing_s,
        }
    )


def landmark_table(result: Result) -> list[dict]:
    """The cephalometric landmarks before and after a prediction (empty without landmarks).

    Parameters
    ----------
    result : Result
        A prediction.

    Returns
    -------
    list of dict
        Per landmark: ``name``, ``label`` (abbreviation), ``tissue``, ``before``, ``after``
        (LPS mm), ``change_mm``, ``sagittal_mm`` (+ anterior), ``vertical_mm`` (+ superior).
    """
    from .cephalometry import LANDMARKS
    from .validate import landmark_movements

    if getattr(result.model, "cephalometry", None) is None:
        return []
    moved = landmark_movements(result.model, result.setup, result.displacement)
    return [{"name": n, "label": LANDMARKS[n][0], "tissue": m["tissue"], "before": m["before"], "after": m["after"],
             "change_mm": m["change_mm"], "sagittal_mm": m["sagittal_mm"], "vertical_mm": m["vertical_mm"],
             "on_model": m["in_region"]} for n, m in moved.items()]


def quality_warnings(summary: dict) -> list[str]:
    """Plain-language warnings about a prediction's quality (also printed by the CLI).

    Parameters
    ----------
    summary : dict
        As :func:`result_summary` makes it.

    Returns
    -------
    list of str
        Springs outside their limits, prisms inverted away from the osteotomy, condyles
        moved out of their fossae (forced plans).

    Examples
    --------
    >>> quality_warnings({"springs": {"outside_limits": 3, "total": 100}, "prisms": {}})
    ['3 of 100 springs end outside their length limits: the tissue there is deformed beyond what the model allows']

    The elastic engine keeps no length limits; the springs it strains past the chain's
    are named as such:

    >>> quality_warnings({"engine": "elastic", "prisms": {}, "springs": {"outside_limits": 2, "total": 100,
    ...                   "max_stretch_percent": 53.6, "max_compression_percent": 41.4}})
    ["2 of 100 springs end outside the mass-spring chain's length limits: the elastic solution strains the tissue there beyond what the chain's materials allow (stretch up to 54 %, compression up to 41 %)"]

    A summary written before folds were located (no ``skin_flipped``) is told in general terms:

    >>> quality_warnings({"prisms": {"inverted_outside_osteotomy": 2}, "springs": {}})
    ['2 prisms turned inside out away from the osteotomy: the predicted tissue folds there']
    """
    out = []
    sp = summary.get("springs") or {}
    if sp.get("outside_limits"):
        across = sp.get("outside_limits_straddling")
        note = f" ({across} of them straddle the osteotomy)" if across else ""
        if summary.get("engine") == "elastic":
            strain = ", ".join(f"{w} up to {sp[k]:.0f} %" for w, k in (("stretch", "max_stretch_percent"),
                                                                      ("compression", "max_compression_percent"))
                               if sp.get(k) is not None)
            out.append(f"{sp['outside_limits']} of {sp.get('total', '?')} springs end outside the mass-spring chain's "
                       f"length limits{note}: the elastic solution strains the tissue there beyond what the "
                       f"chain's materials allow" + (f" ({strain})" if strain else ""))
        else:
            out.append(f"{sp['outside_limits']} of {sp.get('total', '?')} springs end outside their length limits{note}: "
                       "the tissue there is deformed beyond what the model allows")
    pr = summary.get("prisms") or {}
    if "inverted_outside_osteotomy" in pr:  # the straddling rule (craniosim.surgery.straddling)
        extra = pr["inverted_outside_osteotomy"]
    else:
        extra = pr.get("inverted_after", 0) - pr.get("inverted_before", 0) - pr.get("inverted_across_cut", 0)
    if extra > 0:
        where = pr.get("inverted_by_region") or {}
        at = f" ({fold_places(where)})" if where else ""
        if "skin_flipped" not in pr:  # a summary without the skin's count (older)
            out.append(f"{extra} prisms turned inside out away from the osteotomy{at}: the predicted tissue folds there")
        elif pr["skin_flipped"]:
            out.append(f"{extra} prisms turned inside out away from the osteotomy{at}, and {pr['skin_flipped']} skin "
                       "triangles there turned over: the predicted skin surface folds")
        else:
            out.append(f"{extra} prisms turned inside out away from the osteotomy{at}: the tissue folds beneath the "
                       "skin (no skin triangle turned over), so the prediction there is not reliable")
    share = ((summary.get("model") or {}).get("info") or {}).get("attachment_share") or {}
    low = [f"{k} {100 * v:.0f} %" for k, v in share.items() if k in ("chin", "lips", "cheeks", "nose") and v is not None and v < 0.9]
    if low:
        out.append("tissue columns standing on bone found in the CT: only " + ", ".join(low) + " (the rest has no bone found beneath it)")
    for side, mm in (summary.get("condyle_shift_mm") or {}).items():
        if mm > 1.0:
            out.append(f"the {'left' if side.endswith('l') else 'right'} condyle moves {mm:.1f} mm (forced): "
                       "out of its glenoid fossa")
    return out


def _has_rotation(result: Result) -> bool:
    return any(abs(mv.rotation_deg) > 0 for mv in result.plan.moves)


@contextlib.contextmanager
def _collector_off_old_objects():
    """Keep Python's cyclic garbage collector off the objects alive now (the model, the
    loaded libraries) while the outputs are written: the rendering modules' imports would
    otherwise set off full collections over all of them (about 0.1 s of CPU on vhf).
    They are collected as before afterwards."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _write_meshes(result: Result, folder: Path, mag: np.ndarray) -> None:
    """``skin_post``, ``bone_post`` (every mesh format) and ``skin_pre.vtp`` into ``folder``."""
    for ext in MESH_FORMATS:
        data = {"displacement_mm": mag, "displacement": result.displacement} if ext in (".ply", ".vtp") else None
        save_mesh(result.skin_post, folder / f"skin_post{ext}", point_data=data)
    save_mesh(result.skin_pre, folder / "skin_pre.vtp")
    # segments are separate parts of bone_post, so each vertex has one segment
    vseg = vertex_labels(result.bone_post.faces, result.bone_post_segment, result.bone_post.n_vertices)
    for ext in MESH_FORMATS:
        data = {"segment": vseg} if ext in (".ply", ".vtp") else None
        save_mesh(result.bone_post, folder / f"bone_post{ext}", point_data=data)


@dataclass(eq=False)
class PictureSet:
    """What the pictures of a prediction are drawn from (plain data: it is sent to the
    process that draws them, :class:`PictureWorker`).

    ``folder`` is the output folder being written; the pictures go to ``folder/pictures``,
    an animation to ``folder/animation.gif`` and ``folder/frames``.
    """

    folder: Path
    size: tuple[int, int]
    stills: bool  #: the picture set (else only the animation)
    skin_pre: Mesh
    skin_post: Mesh
    magnitude: np.ndarray  #: (n,) skin displacement magnitude (mm)
    top: float  #: top of the displacement colour range (mm)
    box: np.ndarray  #: (6,) the box every picture frames (mm)
    bone_pre: Mesh
    bone_post: Mesh
    bone_post_segment: np.ndarray
    moved_faces: np.ndarray  #: (F0,) bool over ``bone_pre``'s faces: the bone that moves
    segment_names: tuple[str, ...]
    title: str
    frame: object = None  #: the model's head frame (cephalometry), for the profile tracing
    landmarks: dict | None = None
    frames: list[Mesh] | None = None  #: animation frames (skin meshes), if any


def _picture_box(model) -> np.ndarray:
    """The pictures' bounds: the modelled skin's box, 8 mm wider on every side (6,)."""
    face = model.nodes[model.skin_nodes]
    return np.concatenate([face.min(axis=0) - 8.0, face.max(axis=0) + 8.0])


def _moved_faces(setup) -> np.ndarray:
    """(F,) bool over the bone triangles: those of a segment the plan moves."""
    return np.isin(setup.face_segment, [i for i, n in enumerate(setup.segment_names) if n in setup.transforms])


def picture_set(result: Result, folder: Path, *, stills: bool = True, size: tuple[int, int] = (800, 800),
                top: float = 1.0, landmarks: list[dict] | None = None, frames: list[Mesh] | None = None) -> PictureSet:
    """The :class:`PictureSet` of a prediction.

    Parameters
    ----------
    result : Result
        A prediction.
    folder : Path
        The output folder.
    stills : bool
        Draw the picture set (else only the animation, if ``frames``).
    size : tuple of int
        Picture size in pixels.
    top : float
        Top of the displacement colour range (mm).
    landmarks : list of dict, optional
        :func:`landmark_table` rows (for the profile tracing).
    frames : list of Mesh, optional
        Animation frames.

    Returns
    -------
    PictureSet
    """
    bc = result.setup
    ceph = getattr(result.model, "cephalometry", None)
    lms = None
    if ceph is not None:
        lms = {r["name"]: {k: np.asarray(v) if k in ("before", "after") else v for k, v in r.items()}
               for r in (landmarks or [])}
    return PictureSet(
        folder=Path(folder), size=(int(size[0]), int(size[1])), stills=bool(stills), skin_pre=result.skin_pre,
        skin_post=result.skin_post, magnitude=np.linalg.norm(result.displacement, axis=1), top=float(top),
        box=_picture_box(result.model), bone_pre=result.model.bone,
        bone_post=result.bone_post, bone_post_segment=result.bone_post_segment, moved_faces=_moved_faces(bc),
        segment_names=tuple(bc.segment_names), title=result.plan.name, frame=None if ceph is None else ceph.frame,
        landmarks=lms, frames=frames)


@dataclass(eq=False)
class EarlyPictures:
    """The pictures of a prediction that need no solve (the pre-operative skin, the bone
    after the plan), drawn by a :class:`PictureWorker` started ahead while its caller
    solves (:func:`early_pictures`); :func:`draw_pictures` keeps them where the picture
    set it is then given has the very same inputs (else it draws everything itself).

    ``drawn`` maps picture names to their paths under :data:`EARLY_FOLDER`.
    """

    size: tuple[int, int]
    skin_pre: Mesh
    box: np.ndarray
    cull: bool  #: the pre-operative skin drawn without back faces (closed and outward)
    bone_pre: Mesh
    bone_post: Mesh
    bone_post_segment: np.ndarray
    moved_faces: np.ndarray
    segment_names: tuple[str, ...]
    drawn: dict | None = None

    def matches(self, ps: PictureSet) -> bool:
        """Whether ``ps`` draws these pictures from the same inputs, to the last bit.

        Parameters
        ----------
        ps : PictureSet
            The prediction's picture set.

        Returns
        -------
        bool
        """
        def same(a: Mesh, b: Mesh) -> bool:
            return _same(a.vertices, b.vertices) and _same(a.faces, b.faces)

        return (bool(ps.stills) and tuple(ps.size) == tuple(self.size) and same(ps.skin_pre, self.skin_pre)
                and _same(ps.box, self.box) and same(ps.bone_pre, self.bone_pre) and same(ps.bone_post, self.bone_post)
                and _same(ps.bone_post_segment, self.bone_post_segment) and _same(ps.moved_faces, self.moved_faces)
                and tuple(ps.segment_names) == tuple(self.segment_names)
                and (closed_outward(ps.skin_pre) and closed_outward(ps.skin_post)) == self.cull)


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and bool(np.array_equal(a, b))


#: Where a worker started ahead draws its :class:`EarlyPictures` before the output folder
#: is known (in memory only; moved to the output folder when the picture set comes).
EARLY_FOLDER = Path("/craniosim-early-pictures")


def early_pictures(model, plan, *, force: bool = False, size: tuple[int, int] = (800, 800)) -> EarlyPictures:
    """The inputs of the pictures that need no solve, as :func:`picture_set` will give them
    for ``simulate(model, plan, force=force)`` (the plan's surgery set-up, computed here).

    Parameters
    ----------
    model : TissueModel
        The model.
    plan : Plan
        The plan.
    force : bool
        As given to :func:`craniosim.simulate.simulate`.
    size : tuple of int
        Picture size in pixels.

    Returns
    -------
    EarlyPictures
        Not drawn yet.
    """
    from .surgery import moved_bone, surgery_setup

    setup = surgery_setup(model, plan, force=force)
    bone_post, bone_seg = moved_bone(setup)
    return EarlyPictures(
        size=(int(size[0]), int(size[1])), skin_pre=model.skin, box=_picture_box(model),
        cull=closed_outward(model.skin), bone_pre=model.bone, bone_post=bone_post, bone_post_segment=bone_seg,
        moved_faces=_moved_faces(setup), segment_names=tuple(setup.segment_names))


def draw_early(early: EarlyPictures, scene: Scene) -> EarlyPictures:
    """Draw the pre-operative pictures and the bone's under :data:`EARLY_FOLDER`.

    Parameters
    ----------
    early : EarlyPictures
        What to draw.
    scene : Scene
        The window.

    Returns
    -------
    EarlyPictures
        ``early`` with ``drawn`` set.
    """
    folder = EARLY_FOLDER / "pictures"
    scene.resize(early.size)
    drawn = render_pre_views(early.skin_pre, folder, bounds=early.box, cull=early.cull, size=early.size, scene=scene)
    drawn["bone_profile"] = render_bone(early.bone_pre, early.bone_post, early.bone_post_segment,
                                        folder / "bone_profile.png", size=early.size, moved_faces=early.moved_faces,
                                        segment_names=early.segment_names, scene=scene)
    early.drawn = drawn
    return early


def draw_pictures(ps: PictureSet, scene: Scene, early: EarlyPictures | None = None) -> dict[str, Path]:
    """Draw a picture set (and its animation) in ``scene``; the files are complete when it
    is flushed.

    Parameters
    ----------
    ps : PictureSet
        What to draw.
    scene : Scene
        The window (its files are kept in memory with ``in_memory``).
    early : EarlyPictures, optional
        Pictures drawn in ``scene`` already (:func:`draw_early`): kept where they
        :meth:`~EarlyPictures.matches` ``ps``, else dropped and drawn again.

    Returns
    -------
    dict of str to Path
        File by picture name (``pre_front`` ..., ``animation``).
    """
    pics: dict[str, Path] = {}
    folder = ps.folder / "pictures"
    drawn: dict[str, Path] = {}
    if early is not None and early.drawn:
        if early.matches(ps):
            scene.rebase(EARLY_FOLDER, ps.folder)
            drawn = {k: ps.folder / Path(v).relative_to(EARLY_FOLDER) for k, v in early.drawn.items()}
        else:
            scene.discard(EARLY_FOLDER)
    scene.resize(ps.size)
    if ps.stills:
        pics.update(render_result_views(ps.skin_pre, ps.skin_post, ps.magnitude, folder, size=ps.size, bounds=ps.box,
                                        clim=(0.0, ps.top), scene=scene, drawn=drawn))
        pics["bone_profile"] = drawn["bone_profile"] if "bone_profile" in drawn else render_bone(
            ps.bone_pre, ps.bone_post, ps.bone_post_segment, folder / "bone_profile.png", size=ps.size,
            moved_faces=ps.moved_faces, segment_names=ps.segment_names, scene=scene)
        # composed from the rendered pixels (no file read back)
        for view in ("profile", "front"):
            pics[f"pre_post_{view}"] = side_by_side(
                [scene.picture(pics[f"pre_{view}"]), scene.picture(pics[f"post_{view}"])], ["pre-operative", "predicted"],
                folder / f"pre_post_{view}.png", title=ps.title, save=scene.write)
        if ps.frame is not None:
            pics["profile_overlay"] = draw_profile(ps.frame, ps.skin_pre, ps.skin_post, ps.bone_pre, ps.bone_post,
                                                   folder / "profile_overlay.png", landmarks=ps.landmarks or {},
                                                   title=ps.title, save=scene.write)
    if ps.frames:
        pics["animation"] = render_animation(ps.frames, ps.folder / "animation.gif", frame_dir=ps.folder / "frames",
                                             scene=scene)
    return pics


#: Seconds :class:`PictureWorker` waits for its child's pictures before drawing them itself.
PICTURE_TIMEOUT_S = 120.0
#: The most bytes of a :class:`PictureSet` a worker started ahead takes (shared memory,
#: reserved but not used until written); a larger one is drawn in the caller.
PICTURE_INBOX_BYTES = 256 << 20


class _Inbox:
    """A :class:`PictureSet` handed to a forked child that was started before it existed:
    the pickled value goes into shared memory mapped before the fork, its length through a
    pipe (8 bytes, so the sender never waits for the child). In the caller the value is
    kept as it is (a child that failed is redone there)."""

    def __init__(self, value: PictureSet | None = None) -> None:
        import mmap

        self.value = value
        self._map = None if value is not None else mmap.mmap(-1, PICTURE_INBOX_BYTES)
        self._r, self._w = (None, None) if value is not None else os.pipe()

    def forked(self) -> None:
        """In the caller, after the fork: the child holds the read end."""
        if self._r is not None:
            os.close(self._r)
            self._r = None

    def send(self, value: PictureSet) -> bool:
        """Hand the value over (the caller keeps it too); False when it is too large."""
        self.value = value
        if self._w is None:
            return True
        data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        ok = len(data) <= len(self._map)
        try:
            if ok:
                self._map[:len(data)] = data
                os.write(self._w, len(data).to_bytes(8, "little"))
        except OSError:  # the child is gone: the caller draws
            pass
        finally:
            os.close(self._w)
            self._w = None
        return ok

    def receive(self) -> PictureSet:
        """The value: the caller's own, or (in the child) the one sent, waiting for it."""
        if self.value is not None:
            return self.value
        if self._w is not None:  # the child's copy of the write end: EOF when the caller goes
            os.close(self._w)
            self._w = None
        head = b""
        while len(head) < 8:
            chunk = os.read(self._r, 8 - len(head))
            if not chunk:
                raise EOFError("the pictures were never sent")
            head += chunk
        n = int.from_bytes(head, "little")
        return pickle.loads(self._map[:n])

    def close(self) -> None:
        for name in ("_r", "_w"):
            fd = getattr(self, name)
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, name, None)
        if self._map is not None:
            self._map.close()
            self._map = None


def spare_core() -> bool:
    """Whether this machine has a core to spare for a picture child: at least two cores
    for this process and a 1-minute load average below the cores less one half
    (``CRANIOSIM_FORK=1`` in the environment: always; ``0``: never, see
    :func:`craniosim.forked.fork_enabled`).

    On a 2-core machine loaded 4 to 8 (other programs), a child drawing while the caller
    solves slowed the solve (0.56 to 1.08 s, medians of 7) and the whole command; on a
    machine with a free core the child's work is off the caller's path.

    Returns
    -------
    bool

    Examples
    --------
    >>> isinstance(spare_core(), bool)
    True
    """
    setting = os.environ.get("CRANIOSIM_FORK")
    if setting in ("0", "1"):
        return setting == "1"
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return cores >= 2 and os.getloadavg()[0] < cores - 0.5


def _draw_files(inbox: _Inbox, size: tuple[int, int], early=None) -> tuple[dict[str, Path], dict[Path, bytes]]:
    """The picture set's names and files, drawn in an in-memory scene (in a child, after
    preparing the scene and drawing what ``early()`` gives, :class:`EarlyPictures`, while
    the picture set is computed)."""
    if inbox.value is None:  # in a child started ahead: a short life, no cycles worth collecting, and a
        gc.disable()  # collection would touch (and so copy) every object inherited from the caller
    # the renders' and the encoder's big blocks reuse freed pages (craniosim.heap; measured
    # on the phantom's set drawn in the caller: 23-27k page faults -> 10-13k)
    with kept_heap(), Scene(size, in_memory=True) as scene:
        drawn = None
        if inbox.value is None:
            scene.prepare()
            if early is not None:
                try:
                    drawn = draw_early(early(size=size), scene)
                except Exception:  # noqa: BLE001 - a plan refused, say: the picture set decides
                    scene.discard(EARLY_FOLDER)
                    drawn = None
            # Pillow too (the side-by-side pictures, the profile tracing), not on the drawing's path
            import PIL.ImageDraw  # noqa: F401
            import PIL.ImageFont  # noqa: F401
        ps = inbox.receive()
        names = draw_pictures(ps, scene) if drawn is None else draw_pictures(ps, scene, early=drawn)
        scene.flush()
        return names, dict(scene.files)


class PictureWorker:
    """Draws a prediction's pictures in a forked child process (:mod:`craniosim.forked`)
    while the caller writes the meshes; started ahead (:func:`start_pictures`, before the
    solve) the child also imports the rendering libraries, opens its window and
    prepares its shaders (:meth:`craniosim.render.Scene.prepare`) while the caller solves.

    The child writes nothing: it sends the encoded files back and the caller writes them
    into its output folder (the output rule holds as before). A child that fails, crashes
    or does not answer within :data:`PICTURE_TIMEOUT_S` is redone in the caller, so an
    error is raised there, as without the child; where forking is off
    (:func:`craniosim.forked.fork_enabled`), or no core is spare (:func:`spare_core`: on a
    busy machine a child only takes turns from the caller, and costs more than it saves),
    everything is drawn in the caller. Use it as a context manager (the child is stopped
    on the way out if its pictures were not taken).

    Parameters
    ----------
    size : tuple of int
        Picture size in pixels.
    value : PictureSet, optional
        The picture set, when it is known already (then nothing is prepared ahead).
    early : callable, optional
        Started ahead: called in the child after its preparation (as ``early(size=size)``),
        it gives the :class:`EarlyPictures` the child draws meanwhile (:func:`early_pictures`).
    """

    def __init__(self, size: tuple[int, int] = (800, 800), value: PictureSet | None = None, early=None) -> None:
        from . import forked

        self.size = (int(size[0]), int(size[1]))
        self._inbox = None
        if forked.fork_enabled() and spare_core():
            try:
                self._inbox = _Inbox(value)
            except OSError:  # no shared memory or pipe to be had: drawn in the caller
                self._inbox = None
        self._job = None
        if self._inbox is not None:
            self._job = forked.start(_draw_files, self._inbox, self.size, None if value is not None else early,
                                     timeout_s=PICTURE_TIMEOUT_S)
            if self._job.forked:
                self._inbox.forked()
            else:  # no fork after all
                self._inbox.close()
                self._inbox, self._job = None, None
        self._value = value

    @property
    def forked(self) -> bool:
        """Whether a child draws the pictures."""
        return self._job is not None

    def __enter__(self) -> "PictureWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.cancel()

    def send(self, ps: PictureSet) -> None:
        """Hand the picture set over (the child starts drawing).

        Parameters
        ----------
        ps : PictureSet
            What to draw (:func:`picture_set`).
        """
        self._value = ps
        if self._inbox is not None and not self._inbox.send(ps):
            self.cancel()  # too large for the inbox: drawn in the caller

    def files(self) -> tuple[dict[str, Path], dict[Path, bytes]]:
        """The pictures' names and files (path -> bytes): the child's, else drawn here.

        Returns
        -------
        tuple of dict
        """
        if self._value is None:
            raise ValueError("PictureWorker.files() before send()")
        if self._job is not None:
            try:
                return self._job.result()
            finally:
                self.cancel()
        return _draw_files(_Inbox(self._value), self.size)

    def cancel(self) -> None:
        """Stop the child (if any) and release the inbox."""
        job, self._job = self._job, None
        if job is not None:
            job.cancel()
        if self._inbox is not None:
            self._inbox.close()
            self._inbox = None


def start_pictures(size: tuple[int, int] = (800, 800), early=None) -> PictureWorker:
    """A :class:`PictureWorker` started ahead: call it before the solve (once the inputs
    are checked) and pass it to :func:`write_result` (``pictures=worker``).

    Parameters
    ----------
    size : tuple of int
        Picture size in pixels.
    early : callable, optional
        Gives the :class:`EarlyPictures` the child draws while the caller solves, e.g.
        ``functools.partial(early_pictures, model, plan)`` (called in the child with
        ``size=size``; kept only
        where the picture set then sent draws them from the same inputs).

    Returns
    -------
    PictureWorker
    """
    return PictureWorker(size, early=early)


def write_result(result: Result, out_dir: str | Path, *, pictures: "bool | PictureWorker" = True,
                 animation: bool | None = None,
                 n_frames: int = 10, size: tuple[int, int] = (800, 800), extra_summary: dict | None = None,
                 colour_range_mm: float | None = None, validation=None, input_name: str | None = None,
                 meanwhile=None) -> dict:
    """Write every output of ``result`` into ``out_dir`` (atomically) and return the summary.

    Meshes ``skin_post`` / ``bone_post`` (STL, PLY, OBJ, VTP), ``skin_pre.vtp``,
    ``plan.json``, ``summary.json``, pictures, an animation and ``report.html``.

    Parameters
    ----------
    result : Result
        A prediction from :func:`craniosim.simulate.simulate`.
    out_dir : str or Path
        Output folder (replaced file by file only when everything was written).
    pictures : bool or PictureWorker
        Render the pictures; a worker from :func:`start_pictures` draws them (else one
        is started here: the pictures are drawn in a child while the meshes are written).
    animation : bool, optional
        Render an animation (default: only for plans with a rotation).
    n_frames : int
        Animation frames.
    size : tuple of int
        Picture size in pixels.
    extra_summary : dict, optional
        More entries for ``summary.json``.
    colour_range_mm : float, optional
        Top of the displacement pictures' colour range (mm); default: the plan's largest
        bone movement rounded up to a whole mm (the same scale for plans of one size).
    validation : ValidationResult, optional
        A clinical validation (:func:`craniosim.validate.validate`) to include.
    input_name : str, optional
        The input's name for the report (default: the model's ``info["input_name"]``).
    meanwhile : callable, optional
        Called with no arguments once the meshes are written, while the pictures are
        drawn in their child (other writing of the caller's, such as the demo's model).

    Returns
    -------
    dict
        The summary written to ``summary.json``.

    Examples
    --------
    >>> import tempfile
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> from craniosim.simulate import simulate
    >>> summary = write_result(simulate(phantom_model(), preset("setback", 6)), tempfile.mkdtemp(), pictures=False)
    >>> summary["moved_segments"], summary["plan"]["name"]
    (['distal'], 'BSSO setback 6 mm')
    """
    summary = result_summary(result)
    summary["condyle_shift_mm"] = dict(result.setup.condyle_shift_mm or {})
    summary["input"] = input_name or result.model.info.get("input_name") or ""
    landmarks = landmark_table(result)
    summary["landmarks"] = jsonable(landmarks)
    summary["warnings"] = quality_warnings(summary)
    if validation is not None:
        summary["validation"] = validation.to_dict()
    moves = result.setup.targets - result.model.nodes[result.setup.driven]
    biggest = float(np.linalg.norm(moves, axis=1).max()) if moves.size else 0.0
    top = float(colour_range_mm) if colour_range_mm else max(1.0, float(np.ceil(biggest - 1e-9)))
    summary["colour_range_mm"] = [0.0, top]
    if extra_summary:
        summary.update(jsonable(extra_summary))
    t0 = time.perf_counter()
    worker = pictures if isinstance(pictures, PictureWorker) else None
    pictures = bool(pictures)
    with contextlib.ExitStack() as stack:
        if worker is not None:
            stack.enter_context(worker)
        stack.enter_context(_collector_off_old_objects())
        tmp = stack.enter_context(atomic_dir(out_dir))
        files: dict[str, str] = {}
        if animation is None:
            animation = _has_rotation(result)
        if pictures or animation:
            # the pictures are drawn in a child process (started ahead, or now) while the
            # meshes are written here; the child sends the files, written here
            frames = None
            if animation:
                frames = [result.skin_pre] + animate(result.model, result.plan, n_frames, force=True, engine=result.engine,
                                                    outer=result.setup.outer, element=result.element)
            ps = picture_set(result, tmp, stills=pictures, size=size, top=top, landmarks=landmarks, frames=frames)
            if worker is None or worker.size != ps.size:
                if worker is not None:
                    worker.cancel()
                worker = stack.enter_context(PictureWorker(size, ps))
            worker.send(ps)
        _write_meshes(result, tmp, np.linalg.norm(result.displacement, axis=1))
        if meanwhile is not None:
            meanwhile()
        if pictures or animation:
            names, data = worker.files()
            _put_files(tmp, data)
            files.update({k: str(v.relative_to(tmp)) for k, v in names.items()})
        summary["timing_s"]["write_outputs"] = time.perf_counter() - t0
        summary["files"] = files
        (tmp / "plan.json").write_text(json.dumps(summary["plan"], indent=2))
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
        (tmp / "report.html").write_text(report_html(summary, tmp))
    return summary


def _put_files(folder: Path, data: dict[Path, bytes]) -> None:
    """Write files sent by a picture worker (each must lie inside ``folder``)."""
    root = folder.resolve()
    for path, content in data.items():
        path = Path(path)
        if root not in path.resolve().parents:
            raise ValueError(f"a picture outside the output folder: {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)


def _img(path: Path, alt: str, width: int = 380) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    mime = "image/gif" if path.suffix == ".gif" else "image/png"
    return (f'<figure><img alt="{html.escape(alt)}" style="width:{width}px" src="data:{mime};base64,{data}">'
            f'<figcaption>{html.escape(alt)}</figcaption></figure>')


def _table(rows: dict) -> str:
    head = "<tr><th>region</th><th>n</th><th>max (mm)</th><th>mean (mm)</th><th>p95 (mm)</th></tr>"
    body = []
    for name, s in rows.items():
        if not isinstance(s, dict) or "n" not in s:
            continue
        cells = [html.escape(name), str(s["n"])] + [f"{s[k]:.2f}" if k in s else "–" for k in ("max", "mean", "p95")]
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(body)}</table>"


def _fmt(v) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:+.2f}"


def landmark_table_html(rows: list[dict]) -> str:
    """The landmark table (before, after, change) as HTML.

    Parameters
    ----------
    rows : list of dict
        Rows with ``name``, ``label``, ``before``, ``after`` (LPS mm), ``change_mm``,
        ``sagittal_mm`` and ``vertical_mm``.

    Returns
    -------
    str
        An HTML ``<table>``.
    """
    head = ("<tr><th>landmark</th><th></th><th>before L, P, S (mm)</th><th>after L, P, S (mm)</th>"
            "<th>change (mm)</th><th>sagittal (+ forward)</th><th>vertical (+ up)</th></tr>")
    body = []
    for r in rows:
        pos = lambda p: ", ".join(f"{c:.1f}" for c in p)  # noqa: E731
        style = "" if r["change_mm"] >= 0.05 else " style='color:#888'"
        body.append(f"<tr{style}><td style='text-align:left'>{html.escape(r['name'].replace('_', ' '))}</td>"
                    f"<td>{html.escape(r['label'])}</td><td>{pos(r['before'])}</td><td>{pos(r['after'])}</td>"
                    f"<td>{r['change_mm']:.2f}</td><td>{_fmt(r['sagittal_mm'])}</td><td>{_fmt(r['vertical_mm'])}</td></tr>")
    return f"<table>{head}{''.join(body)}</table>"


def validation_html(v: dict) -> str:
    """The clinical validation section (a :meth:`ValidationResult.to_dict`) as HTML.

    Parameters
    ----------
    v : dict
        A :meth:`ValidationResult.to_dict` mapping.

    Returns
    -------
    str
        The HTML section.
    """
    head = ("<tr><th>plan</th><th>soft / hard landmark</th><th>hard (mm)</th><th>soft (mm)</th><th>ratio</th>"
            "<th>published</th><th></th><th>source</th></tr>")
    body = []
    for r in v.get("rows", []):
        ratio = "–" if r["ratio"] is None else f"{r['ratio']:.2f}"
        if r["inside"]:
            mark = "<td style='color:#070'>inside</td>"
        elif r.get("measurable", True):
            mark = "<td style='color:#b00;font-weight:bold'>outside</td>"
        else:  # the published range does not apply to this scan: why, in full
            mark = f"<td style='color:#666' title='{html.escape(r.get('note', ''), quote=True)}'>not measurable</td>"
        d = "" if r["direction"] == "anteroposterior" else " (vertical)"
        body.append(f"<tr><td style='text-align:left'>{html.escape(r['plan'])}</td>"
                    f"<td style='text-align:left'>{html.escape(r['soft'])} / {html.escape(r['hard'])}{d}</td>"
                    f"<td>{_fmt(r['hard_move_mm'])}</td><td>{_fmt(r['soft_move_mm'])}</td><td>{ratio}</td>"
                    f"<td>{r['low']:.2f}–{r['high']:.2f}</td>{mark}"
                    f"<td style='text-align:left;font-size:85%'>{html.escape('; '.join(r['sources']))}</td></tr>")
    trend = []
    for t in v.get("trend", []):
        vals = ", ".join(f"{a:g} mm: {'–' if x is None else f'{x:.2f}'}" for a, x in zip(t["amounts"], t["ratios"]))
        ch = "–" if t["change"] is None else f"{t['change']:+.2f}"
        trend.append(f"<li>{html.escape(t['ratio_id'])}: {vals} (change {ch})</li>")
    nm = [r for r in v.get("rows", []) if not r.get("measurable", True)]
    n, out, n_nm = v.get("n_rows", 0), v.get("n_outside", 0), len(nm)
    element = f", {html.escape(str(v['element']))} element" if v.get("element") else ""
    parts = [f"<h2>Clinical validation ({html.escape(str(v.get('engine')))} engine{element})</h2>",
             f"<p><b>{n - out} of {n - n_nm}</b> measurable soft/hard movement ratios inside their published range"
             + (f" ({n_nm} of {n} not measurable on this scan, below)" if n_nm else "") + ". Ratio = the soft "
             "landmark's movement along the bony movement (sagittal for advancement and setback, vertical for "
             "impaction) divided by the hard landmark's.</p>",
             f"<table>{head}{''.join(body)}</table>"]
    if nm:
        parts.append(f"<p>Not measurable on this scan ({len(nm)}):</p><ul>"
                     + "".join(f"<li>{html.escape(r['plan'])}, {html.escape(r['soft'])} / {html.escape(r['hard'])}: "
                               f"{html.escape(r.get('note', ''))}</li>" for r in nm) + "</ul>")
    if trend:
        parts.append("<p>Change with the move size:</p><ul>" + "".join(trend) + "</ul>")
    if v.get("warnings"):
        parts.append("<p class='warn'>" + "<br>".join(html.escape(w) for w in v["warnings"]) + "</p>")
    return "\n".join(parts)


def report_html(summary: dict, folder: Path) -> str:
    """A self-contained HTML page of a prediction.

    Parameters
    ----------
    summary : dict
        As :func:`write_result` makes it.
    folder : Path
        The output folder (pictures are embedded, meshes linked).

    Returns
    -------
    str
        The HTML.
    """
    files = summary.get("files", {})
    plan = summary["plan"]["name"]
    title = f"craniosim prediction: {plan}"
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:1500px}figure{display:inline-block;margin:0.5em;"
        "vertical-align:top}img{border:1px solid #ccc}table{border-collapse:collapse;margin:0.5em 0}"
        "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}pre{background:#f4f4f4;padding:1em}"
        ".warn{background:#fff3cd;border:1px solid #e0b000;padding:0.6em 1em}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<p>" + (f"Input: <b>{html.escape(str(summary['input']))}</b>. " if summary.get("input") else "")
        + f"Plan: <b>{html.escape(plan)}</b> (moved: {html.escape(', '.join(summary.get('moved_segments', [])) or 'nothing')}). "
        f"craniosim {html.escape(str(summary.get('craniosim_version')))}, "
        f"{html.escape(ENGINE_LABELS.get(summary.get('engine'), str(summary.get('engine'))))}"
        + (f" ({html.escape(str(summary['element']))} element)" if summary.get("element") else "") + " prediction. "
        "Coordinates: LPS patient frame, millimetres.</p>",
    ]
    if summary.get("warnings"):
        parts.append("<div class='warn'><b>Quality warnings</b><ul>"
                     + "".join(f"<li>{html.escape(w)}</li>" for w in summary["warnings"]) + "</ul></div>")
    if "profile_overlay" in files:
        parts.append("<h2>Profile</h2>" + _img(folder / files["profile_overlay"], "mid-sagittal profile: before (dashed) "
                                               "and predicted (solid), landmarks with their change", 640))
    if "pre_post_profile" in files:
        parts.append(_img(folder / files["pre_post_profile"], "pre-operative and predicted, from the right", 760))
    if summary.get("landmarks"):
        parts.append("<h2>Landmarks</h2>" + landmark_table_html(summary["landmarks"]))
    if summary.get("validation"):
        parts.append(validation_html(summary["validation"]))
    lo, hi = summary.get("colour_range_mm", [0, 0])
    for view in ("front", "profile"):
        names = [f"superimposed_{view}", f"displacement_{view}"] + ([f"pre_post_{view}"] if view == "front" else [])
        figs = [_img(folder / files[n], n.replace("_", " ") + (f" (colour range {lo:g}-{hi:g} mm)" if n.startswith("disp") else ""),
                     760 if n.startswith("pre_post") else 380) for n in names if n in files]
        if figs:
            parts.append(f"<h2>{view.capitalize()}</h2>" + "".join(figs))
    extra = [n for n in ("bone_profile", "animation") if n in files]
    if extra:
        parts.append("<h2>Bone and motion</h2>" + "".join(_img(folder / files[n], n.replace("_", " ")) for n in extra))
    parts.append("<h2>Skin displacement</h2>" + _table(summary.get("displacement_mm", {})))
    checks = ((summary.get("model") or {}).get("info") or {}).get("anatomy_checks") or []
    if checks:
        rows = "".join(f"<tr><td>{html.escape(str(c.get('name')))}</td><td>{html.escape(str(c.get('status')))}</td>"
                       f"<td style='text-align:left'>{html.escape(str(c.get('message')))}</td></tr>" for c in checks)
        parts.append("<h2>Anatomy checks</h2><table><tr><th>check</th><th>result</th><th>detail</th></tr>" + rows + "</table>")
    share = ((summary.get("model") or {}).get("info") or {}).get("attachment_share") or {}
    if share:  # how much of the modelled tissue stands on bone found in the CT (the rest: the free margin)
        parts.append("<h2>Tissue on bone found in the CT</h2><table><tr>" + "".join(f"<th>{html.escape(k)}</th>" for k in share)
                     + "</tr><tr>" + "".join(f"<td>{'–' if v is None else f'{100 * v:.0f} %'}</td>" for v in share.values()) + "</tr></table>")
    nums = {k: summary.get(k) for k in ("model", "prisms", "springs", "nodes", "condyle_shift_mm", "timing_s")}
    nums["model"] = {k: v for k, v in (nums["model"] or {}).items() if k != "info"}
    parts.append("<h2>Numbers</h2><pre>" + html.escape(json.dumps(nums, indent=2)) + "</pre>")
    parts.append("<h2>Plan</h2><pre>" + html.escape(json.dumps(summary["plan"], indent=2)) + "</pre>")
    links = sorted(p.name for p in folder.iterdir() if p.is_file() and p.suffix in MESH_FORMATS + (".json",))
    parts.append("<h2>Files</h2><ul>" + "".join(f'<li><a href="{html.escape(n)}">{html.escape(n)}</a></li>' for n in links) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts)


def validation_files(result) -> dict[str, str]:
    """The files of a clinical validation: ``validation.json``, ``validation.md`` (the
    table) and ``report.html`` (its report section as a page), name -> text.

    Parameters
    ----------
    result : ValidationResult
        From :func:`craniosim.validate.validate`.

    Returns
    -------
    dict of str to str
    """
    d = result.to_dict()
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>craniosim validation</title><style>"
            "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #bbb;"
            "padding:3px 8px;text-align:right}.warn{background:#fff3cd;padding:0.6em}</style></head><body>"
            f"<h1>craniosim validation{': ' + html.escape(result.model) if result.model else ''}</h1>"
            + validation_html(d) + "</body></html>")
    return {"validation.json": json.dumps(d, indent=2), "validation.md": result.format_table(markdown=True) + "\n",
            "report.html": page}


def write_validation(result, out_dir: str | Path) -> Path:
    """Write :func:`validation_files` into ``out_dir``, atomically.

    Parameters
    ----------
    result : ValidationResult
        From :func:`craniosim.validate.validate`.
    out_dir : str or Path
        The folder.

    Returns
    -------
    Path
        ``out_dir``.
    """
    with atomic_dir(out_dir) as tmp:
        for name, text in validation_files(result).items():
            (tmp / name).write_text(text)
    return Path(out_dir)
