"""The planner in the browser: a trame app over :class:`craniosim.planner.PlannerSession`.

``craniosim serve MODEL_DIR`` (:func:`serve`) starts a local web server (trame, by Kitware)
and prints its address. The page:

* a 3-D view rendered **in the browser** by vtk.js (trame-vtk's local view): the server
  keeps a VTK scene that it never renders; the page gets it once (trame-vtk's scene
  synchronisation) and then only what changed. The skin is split once into the part
  that can move (the modelled region and the skin blended just outside it,
  :func:`moving_part`) and the part that cannot. A change of the plan is answered with
  one message (:data:`SKIN_TOPIC`): the moving part's float32 points, normals and
  displacement values and the bone segments' 4 x 4 transforms (the bone moves by its
  transforms, never by its points); a small component of the page
  (``data/web/planner.js``) writes them into the view's vtk.js objects and draws at
  once: no scene description and no array fetched by hash on the way to the picture.
  The tables (quality, regions, landmarks) follow in the next message. Display changes
  (see-through skin, colour scale, view) go by trame-vtk's scene updates. On the way:
  no websocket compression on the loopback interface, the page's socket on ArrayBuffers
  (not Blobs read back one by one), the opaque skin drawn without its far side
  (:func:`craniosim.geometry.closed_outward`) and sliders that jump rather than glide (``data/web/planner.css``);
* controls (trame-vuetify): the segment, its six degrees of freedom in anatomical words
  (slider and number field each; translations in mm, rotations in degrees about the
  segment's pivot, a named point of the model), the engine (mass-spring chain or
  linear elastic), display switches (bone, translucent skin, pre-operative profile
  outline), front / profile views, undo / redo, saving and loading a plan file,
  exporting the full result (the folder ``craniosim simulate`` writes, by the same
  :func:`craniosim.report.write_result`);
* the skin coloured by its displacement on a fixed scale (0 to ``scale_mm``, labelled),
  the per-region displacement and the named bony points with their soft-tissue
  counterparts (:meth:`PlannerSession.landmark_table`), quality warnings (springs
  outside their limits, inverted prisms) and the time of each step of the last update.

It is laid out for a laptop screen (1366 x 768 and up). It binds the loopback interface
only unless another host is asked for explicitly (``allow_remote``; the command line's
``--host``), since a plan file or export folder typed into the page is written on the
server's disk.
"""

from __future__ import annotations

import asyncio
import ipaddress
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .engine import DEFAULT_ENGINE
from .errors import CraniosimError
from .geometry import Mesh, closed_outward, submesh, vertex_normals
from .plan import Plan, SegmentSpec
from .planner import DOF_RANGES, DOF_WORDS, DOFS, TRANSLATIONS, PlannerSession
from .render import BONE_RGB, PRE_RGB, mesh_bounds
from .simulate import model_blend
from .tissue import TissueModel

#: The skin's colour map and the legend's (ColorBrewer YlOrRd, 9 classes; position 0..1, RGB 0..1):
#: pale where the skin stays, dark red where it moves most.
COLOURS = ((0.0, (1.000, 1.000, 0.800)), (0.125, (1.000, 0.929, 0.627)), (0.25, (0.996, 0.851, 0.463)),
           (0.375, (0.996, 0.698, 0.298)), (0.5, (0.992, 0.553, 0.235)), (0.625, (0.988, 0.306, 0.165)),
           (0.75, (0.890, 0.102, 0.110)), (0.875, (0.741, 0.000, 0.149)), (1.0, (0.502, 0.000, 0.149)))
SCALES_MM = (2.0, 4.0, 8.0, 16.0)
#: Seconds without a change after which the whole scene is put into the shared state.
FULL_SCENE_IDLE_S = 0.4
#: While changes keep coming (a slider dragged), the tables are made at most this often (s);
#: the first change's and the last change's tables always (the last at most this late).
TABLES_EVERY_S = 0.25
#: The topic of the face's messages (:meth:`WebPlanner.refresh`; read by ``data/web/planner.js``).
SKIN_TOPIC = "craniosim.skin"
#: The page's own script (a Vue plugin with the ``craniosim-skin`` component) and style sheet, served by trame.
WEB_MODULE = {
    "serve": {"__craniosim_web": str(Path(__file__).with_name("data") / "web")},
    "scripts": ["__craniosim_web/planner.js"],
    "styles": ["__craniosim_web/planner.css"],
    "vue_use": ["craniosim_planner"],
}
SELECTED_RGB = (0.85, 0.55, 0.35)
LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    """Whether a host name or address is the loopback interface.

    Parameters
    ----------
    host : str
        ``127.0.0.1``, ``::1``, ``localhost``, another name or address.

    Returns
    -------
    bool

    Examples
    --------
    >>> is_loopback("127.0.0.1"), is_loopback("::1"), is_loopback("0.0.0.0"), is_loopback("example.org")
    (True, True, False, False)
    """
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _css_gradient() -> str:
    stops = ", ".join(f"rgb({int(255 * r)},{int(255 * g)},{int(255 * b)}) {100 * t:.1f}%" for t, (r, g, b) in COLOURS)
    return f"linear-gradient(to top, {stops})"


def _fmt(x: float | None, digits: int = 1) -> str:
    return "" if x is None else f"{x:+.{digits}f}" if digits and x else f"{x:.{digits}f}"


def _camera_serializer(parent, instance, obj_id, _context, _depth) -> dict:
    """The camera without its properties: the browser owns the camera once the page is up.

    trame-vtk's own camera serializer sends the server's camera with every scene update,
    which would undo the user's rotation on every slider change; the planner sets the
    browser's camera explicitly instead (:meth:`WebPlanner.view_to`, ``push_camera``).
    """
    from trame_vtk.modules.vtk.serializers.registry import class_name
    from trame_vtk.modules.vtk.serializers.utils import reference_id

    return {"parent": reference_id(parent), "id": obj_id, "type": class_name(instance), "properties": {}}


_LEGACY_CELLS: dict = {}


def _legacy_cells(cells):
    """A cell array in the legacy layout trame-vtk sends, made once per cell array and version.

    trame-vtk's own polydata serialiser exports a new legacy array on every scene update,
    so the (unchanged) triangles of every mesh are copied and hashed again each time.
    """
    from trame_vtk.modules.vtk.serializers.utils import reference_id
    from vtkmodules.vtkCommonCore import vtkIdTypeArray

    key = reference_id(cells)
    hit = _LEGACY_CELLS.get(key)
    if hit is not None and hit[0] == cells.GetMTime() and hit[1] is cells:
        return hit[2]
    arr = vtkIdTypeArray()
    cells.ExportLegacyFormat(arr)
    _LEGACY_CELLS[key] = (cells.GetMTime(), cells, arr)
    return arr


def _polydata_serializer(parent, dataset, dataset_id, context, _depth, requested_fields=None) -> dict | None:
    """trame-vtk's polydata serialiser (same output) with the cell arrays cached (:func:`_legacy_cells`)."""
    from trame_vtk.modules.vtk.serializers.helpers import extract_required_fields, get_array_description
    from trame_vtk.modules.vtk.serializers.registry import class_name
    from trame_vtk.modules.vtk.serializers.utils import get_js_array_type, reference_id

    if not dataset or not dataset.GetPoints():
        return None
    data = dataset.GetPoints().GetData()
    js_type = get_js_array_type(data)
    convert = {} if js_type in ("Float32Array", "Float64Array") else {
        "dataType": "Float32Array" if "32" in js_type else "Float64Array"}
    props: dict = {"points": {**get_array_description(data, context, **convert), "vtkClass": "vtkPoints"}}
    for key, cells in (("verts", dataset.GetVerts()), ("lines", dataset.GetLines()), ("polys", dataset.GetPolys()),
                       ("strips", dataset.GetStrips())):
        if cells and cells.GetNumberOfCells():
            props[key] = {**get_array_description(_legacy_cells(cells), context), "vtkClass": "vtkCellArray"}
    props["fields"] = []
    extract_required_fields(props["fields"], parent, dataset, context, requested_fields or ["Normals", "TCoords"])
    return {"parent": reference_id(parent), "id": dataset_id, "type": class_name(dataset), "properties": props}


def _register_serializers() -> None:
    """Put the planner's camera and polydata serialisers in trame-vtk's registry."""
    from trame_vtk.modules.vtk.serializers.registry import register_instance_serializer

    # trame-vtk (re-)registers its own serializers when its protocol starts: this runs before every push
    for name in ("vtkCamera", "vtkOpenGLCamera"):
        register_instance_serializer(name, _camera_serializer)
    register_instance_serializer("vtkPolyData", _polydata_serializer)


def _part(mesh: Mesh, faces: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """The sub-mesh of the selected faces and the original index of each of its vertices."""
    used = np.unique(mesh.faces[faces])
    remap = np.full(mesh.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return Mesh(mesh.vertices[used], remap[mesh.faces[faces]]), used


def _polydata(mesh: Mesh):
    """A vtkPolyData of a triangle mesh (float32 points)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    pd = vtkPolyData()
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(mesh.vertices, dtype=np.float32), deep=True))
    pd.SetPoints(pts)
    cells = vtkCellArray()
    faces = np.asarray(mesh.faces, dtype=np.int64)
    offsets = np.arange(0, 3 * faces.shape[0] + 1, 3, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True), numpy_to_vtkIdTypeArray(faces.ravel(), deep=True))
    pd.SetPolys(cells)
    return pd


def _set_point_array(pd, name: str, values: np.ndarray, normals: bool = False) -> None:
    from vtkmodules.util.numpy_support import numpy_to_vtk

    arr = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.float32), deep=True)
    arr.SetName(name)
    if normals:
        pd.GetPointData().SetNormals(arr)
    else:
        pd.GetPointData().AddArray(arr)


def _set_points(pd, vertices: np.ndarray) -> None:
    from vtkmodules.util.numpy_support import numpy_to_vtk

    pd.GetPoints().SetData(numpy_to_vtk(np.ascontiguousarray(vertices, dtype=np.float32), deep=True))
    pd.Modified()


def moving_part(model: TissueModel) -> tuple[np.ndarray, np.ndarray]:
    """The part of the skin a plan can move: the modelled region and the skin blended outside it.

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    faces : numpy.ndarray
        (n_faces,) bool: the skin triangles with a vertex that can move.
    vertices : numpy.ndarray
        The vertices of those triangles (sorted skin vertex indices): the points the
        page receives on every change.
    """
    skin = model.skin
    moving = np.zeros(skin.n_vertices, dtype=bool)
    moving[np.asarray(model.region_vertices)] = True
    moving[np.asarray(model_blend(model).free)] = True
    faces = moving[skin.faces].any(axis=1)
    return faces, np.unique(skin.faces[faces])


def _memo(*keys: str) -> str:
    """A Vue ``v-memo`` attribute: the element is drawn again only when one of these state keys changes.

    Examples
    --------
    >>> _memo("dof_anterior"), _memo()
    ('v-memo="[dof_anterior]"', 'v-memo="[]"')
    """
    return f'v-memo="[{", ".join(keys)}]"'


def _skin_element():
    """The page's ``<craniosim-skin>`` (``data/web/planner.js``): draws the face's messages."""
    from trame_client.widgets.core import AbstractElement

    class CraniosimSkin(AbstractElement):
        def __init__(self, **kwargs):
            super().__init__("craniosim-skin", **kwargs)
            self._attr_names += ["topic"]

    return CraniosimSkin


def midline_profile(skin: Mesh, x_mid: float) -> np.ndarray:
    """The mid-sagittal profile of a skin mesh: its cut by the plane ``x = x_mid``.

    Parameters
    ----------
    skin : Mesh
        The skin surface (LPS mm).
    x_mid : float
        The midline's x (mm).

    Returns
    -------
    numpy.ndarray
        (S, 2, 3) line segments (mm).

    Examples
    --------
    >>> m = Mesh([[-1, 0, 0], [1, 0, 0], [1, 0, 1]], [[0, 1, 2]])
    >>> midline_profile(m, 0.0).round(3).tolist()
    [[[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]]
    """
    v = np.asarray(skin.vertices, dtype=np.float64)
    f = np.asarray(skin.faces)
    side = (v[:, 0] - x_mid)[f] > 0
    tri = f[side.any(axis=1) & ~side.all(axis=1)]  # triangles the plane crosses
    st = v[tri, 0] - x_mid
    pts, ok = [], []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        e = (st[:, i] > 0) != (st[:, j] > 0)
        t = np.where(e, st[:, i] / np.where(e, st[:, i] - st[:, j], 1.0), 0.0)
        pts.append(v[tri[:, i]] + t[:, None] * (v[tri[:, j]] - v[tri[:, i]]))
        ok.append(e)
    pts, ok = np.stack(pts, axis=1), np.stack(ok, axis=1)  # (T, 3 edges, 3), (T, 3)
    keep = ok.sum(axis=1) == 2  # two edges cross (a triangle touching the plane at a vertex is left out)
    first = np.argsort(~ok[keep], axis=1, kind="stable")[:, :2]
    return np.take_along_axis(pts[keep], first[:, :, None], axis=1)


class WebPlanner:
    """The trame app over a planner session (see the module docstring).

    Parameters
    ----------
    session : PlannerSession
        The session the page drives.
    server : trame_server.Server, optional
        A trame server (default: a new one).
    workdir : str or Path
        Folder the page's default plan file and export folder are in.
    scale_mm : float
        Top of the displacement colour scale (mm).
    overwrite : bool
        Start with the page's "overwrite" switch on. Off, saving a plan onto an existing
        file is refused unless this page wrote that file, and an export into a folder
        that holds results is refused; on, plan files are replaced and craniosim's
        earlier results in the folder are (the user's own files never are;
        :mod:`craniosim.output`).
    protect : sequence of path
        The inputs no plan file or export may overlap.

    Attributes
    ----------
    frames : list of dict
        Timing (ms) of every update: ``solve`` (boundary conditions and solve), ``blend``,
        ``scene`` (the arrays of the face: normals, float32 points and values), ``send``
        (publishing the face's message, or serialising the scene's changes where the page
        cannot take the message), ``total`` (all that, the server's part of the way to the
        picture), ``tables`` (quality, regions, landmarks; after the face has been sent, and
        only for the updates whose tables were shown, :data:`TABLES_EVERY_S`).
    """

    def __init__(self, session: PlannerSession, *, server=None, workdir: str | Path = ".", scale_mm: float = 4.0,
                 overwrite: bool = False, protect: Sequence = ()) -> None:
        from trame.app import get_server

        self.session = session
        self.server = server or get_server(f"craniosim-{id(self)}", client_type="vue3")
        self.workdir = Path(workdir).resolve()
        self.frames: list[dict] = []
        self._syncing = False
        self._full_scene = None
        self._overwrite0 = bool(overwrite)
        self.protect = tuple(protect)
        self.saved: set[Path] = set()  # plan files this page wrote (saved again without "overwrite")
        self._outline_on = True
        self.view = None
        self._frame = 0  # updates made (the number of the face last made)
        self._scene_up: tuple[int, object] | None = None  # the newest update, for the VTK scene
        self._scene_frame = 0  # the update the VTK scene shows
        self._arrays: tuple | None = None  # (frame, points, normals, values) of the moving skin
        self._tables_next: tuple | None = None  # (update, timing) whose tables are still to be shown
        self._tables_timer = None
        self._tables_at = -np.inf  # perf_counter() when the tables were last made
        moved = [m.segment for m in session.plan().moves if m.segment in session.movable]
        self.segment = moved[0] if moved else "mandible" if "mandible" in session.movable else session.movable[0]
        self._build_scene(scale_mm)
        self._init_state(scale_mm)
        self._build_ui()
        self.refresh(push=False)

    # -- the VTK scene (serialised to the browser, never rendered here) ------------------

    def _build_scene(self, scale_mm: float) -> None:
        from vtkmodules.vtkRenderingCore import vtkActor, vtkColorTransferFunction, vtkPolyDataMapper, vtkRenderer, vtkRenderWindow

        from trame_vtk.modules.vtk.serializers.utils import reference_id

        s = self.session
        model = s.model
        skin = model.skin
        # the skin that can move: the region and the blended skin beyond it
        fmask, _ = moving_part(model)
        self._moving_faces = fmask
        moving_mesh, used = _part(skin, fmask)
        static_mesh, still = _part(skin, ~fmask)
        self._moving_vertices = used
        # the triangles around the moving part's vertices: their normals, as the whole skin's
        self._ring_faces = skin.faces[np.isin(skin.faces, used).any(axis=1)]

        self.lut = vtkColorTransferFunction()
        for t, rgb in COLOURS:
            self.lut.AddRGBPoint(t * scale_mm, *rgb)
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(1.0, 1.0, 1.0)
        self.render_window = vtkRenderWindow()
        self.render_window.AddRenderer(self.renderer)
        # no OpenGL implementation is loaded here: the scene is only serialised, never rendered

        def actor(pd, rgb=None, scalars: str | None = None):
            mapper = vtkPolyDataMapper()
            mapper.SetInputData(pd)
            if scalars:
                mapper.SetLookupTable(self.lut)
                mapper.SetScalarModeToUsePointFieldData()
                mapper.SelectColorArray(scalars)
                mapper.SetScalarRange(0.0, scale_mm)
                mapper.SetUseLookupTableScalarRange(True)
                mapper.ScalarVisibilityOn()
            else:
                mapper.ScalarVisibilityOff()
            a = vtkActor()
            a.SetMapper(mapper)
            if rgb is not None:
                a.GetProperty().SetColor(*rgb)
            a.GetProperty().SetInterpolationToGouraud()
            self.renderer.AddActor(a)
            return a

        nrm = vertex_normals(skin)
        self.skin_moving = _polydata(moving_mesh)
        _set_point_array(self.skin_moving, "Normals", nrm[used], normals=True)
        _set_point_array(self.skin_moving, "displacement_mm", np.zeros(used.size))
        self.skin_static = _polydata(static_mesh)
        _set_point_array(self.skin_static, "Normals", nrm[still], normals=True)  # the whole skin's: no seam
        _set_point_array(self.skin_static, "displacement_mm", np.zeros(static_mesh.n_vertices))
        self.skin_actors = [actor(self.skin_moving, scalars="displacement_mm"), actor(self.skin_static, scalars="displacement_mm")]
        # the opaque skin's far side is never seen from outside a closed surface whose faces
        # turn outward: not drawn at all (a software WebGL spends its time per triangle drawn;
        # the picture is the same, see :func:`craniosim.geometry.closed_outward`)
        self._cull = closed_outward(skin)
        for a in self.skin_actors:
            a.GetProperty().SetSpecular(0.15)
            a.GetProperty().SetBackfaceCulling(self._cull)
        # the ids the page's vtk.js objects have (trame-vtk's scene ids: a mapper's input is "<mapper>-dataset")
        self._skin_id = f"{reference_id(self.skin_actors[0].GetMapper())}-dataset"
        # the bone: one actor per segment, moved by its transform
        self.bone_actors: dict[str, object] = {}
        for i, name in enumerate(s.segment_names):
            mask = s.face_segment == i
            if not mask.any():
                continue
            part = submesh(model.bone, mask)
            a = actor(_polydata(part), BONE_RGB)
            pd = a.GetMapper().GetInput()
            _set_point_array(pd, "Normals", vertex_normals(part), normals=True)
            a.SetVisibility(False)  # drawn with a see-through skin only
            self.bone_actors[name] = a
        self._bone_ids = {name: reference_id(a) for name, a in self.bone_actors.items()}
        # the pre-operative mid-sagittal profile, on the patient's right of the head (seen in profile)
        x_mid = float(s.points.get("pogonion", np.asarray(model.landmarks.lower_centre))[0])
        segs = midline_profile(skin, x_mid)
        self._box = mesh_bounds(skin, model.bone)
        self.outline_actor = None
        if segs.size:
            from vtkmodules.vtkCommonCore import vtkPoints
            from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
            from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

            pts = segs.reshape(-1, 3).copy()
            pts[:, 0] = self._box[0] - 5.0
            pd = vtkPolyData()
            p = vtkPoints()
            p.SetData(numpy_to_vtk(pts.astype(np.float32), deep=True))
            pd.SetPoints(p)
            lines = vtkCellArray()
            n = segs.shape[0]
            lines.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 2 * n + 1, 2, dtype=np.int64), deep=True),
                          numpy_to_vtkIdTypeArray(np.arange(2 * n, dtype=np.int64), deep=True))
            pd.SetLines(lines)
            self.outline_actor = actor(pd, PRE_RGB)
            self.outline_actor.GetProperty().SetLineWidth(2.0)
            self.outline_actor.GetProperty().LightingOff()
        self.set_camera("profile")

    def set_camera(self, view: str) -> None:
        """Point the camera at the head from the front or the patient's right (parallel projection).

        Parameters
        ----------
        view : {"front", "profile"}
        """
        lo, hi = self._box[:3], self._box[3:]
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        direction = np.array([0.0, -1.0, 0.0]) if view == "front" else np.array([-1.0, 0.0, 0.0])
        cam = self.renderer.GetActiveCamera()
        cam.SetFocalPoint(*centre)
        cam.SetPosition(*(centre + 4.0 * radius * direction))
        cam.SetViewUp(0.0, 0.0, 1.0)
        cam.ParallelProjectionOn()
        cam.SetParallelScale(0.55 * float(hi[2] - lo[2]))
        self.renderer.ResetCameraClippingRange()
        self.camera = {"position": list(cam.GetPosition()), "focalPoint": list(cam.GetFocalPoint()),
                       "viewUp": [0.0, 0.0, 1.0], "parallelProjection": 1, "parallelScale": cam.GetParallelScale(),
                       "viewAngle": 30.0, "centerOfRotation": list(cam.GetFocalPoint())}
        if self.outline_actor is not None:
            self.outline_actor.SetVisibility(view == "profile" and self._outline_on)

    # -- state and UI -------------------------------------------------------------------

    def _init_state(self, scale_mm: float) -> None:
        st = self.server.state
        s = self.session
        st.update({
            "trame__title": "craniosim planner",
            "segment": self.segment,
            "segments": list(s.movable),
            "pivot": s.moves[self.segment].pivot if isinstance(s.moves[self.segment].pivot, str) else "custom",
            "pivots": list(s.pivot_names),
            "engine": s.engine,
            "show_bone": True,
            "translucent": False,
            "show_outline": self.outline_actor is not None,
            "view": "profile",
            "camera": self.camera,
            "scale_mm": scale_mm,
            "scales": list(SCALES_MM),
            "plan_path": str(self.workdir / "plan.yaml"),
            "export_dir": str(self.workdir / "planner_result"),
            "export_pictures": True,
            "overwrite": self._overwrite0,
            "message": "",
            "message_kind": "info",
            "message_id": 0,
            "landmarks": [],
            "regions": [],
            "warnings": [],
            "timing": {},
            "frame": 0,
            "skin_fast": False,  # set by the page's craniosim-skin component once it can draw the face's messages
            "can_undo": False,
            "can_redo": False,
            "describe": s.describe(),
            "legend": [f"{scale_mm * t:g}" for t in (1.0, 0.75, 0.5, 0.25, 0.0)],
        })
        for d in DOFS:
            st[f"dof_{d}"] = s.get_move(self.segment)[d]
            st.change(f"dof_{d}")(self._dof_handler(d))
        st.change("segment")(self._on_segment)
        st.change("pivot")(self._on_pivot)
        st.change("engine")(self._on_engine)
        st.change("show_bone", "translucent", "show_outline")(self._on_display)
        st.change("scale_mm")(self._on_scale)
        ctrl = self.server.controller
        ctrl.seal = self.session.seal
        ctrl.undo = self.undo
        ctrl.redo = self.redo
        ctrl.reset_segment = self.reset_segment
        ctrl.save_plan = self.save_plan
        ctrl.load_plan = self.load_plan
        ctrl.export = self.export
        ctrl.front = lambda: self.view_to("front")
        ctrl.profile = lambda: self.view_to("profile")

    def _dof_handler(self, dof: str):
        def handler(**kw):
            if self._syncing:
                return
            raw = kw.get(f"dof_{dof}")
            try:
                value = float(raw)
            except (TypeError, ValueError):
                return  # a half-typed number
            if not np.isfinite(value) or value == self.session.get_move(self.segment)[dof]:
                return
            self.session.set_dof(self.segment, dof, value, group=(self.segment, dof))
            self.refresh()

        return handler

    def _sync_controls(self) -> None:
        """Put the selected segment's move into the controls without triggering solves."""
        st = self.server.state
        self._syncing = True
        try:
            move = self.session.get_move(self.segment)
            for d in DOFS:
                st[f"dof_{d}"] = move[d]
            piv = self.session.moves[self.segment].pivot
            st.pivot = piv if isinstance(piv, str) else "custom"
            st.flush()
        finally:
            self._syncing = False

    def _on_segment(self, segment, **_):
        if self._syncing or segment == self.segment or segment not in self.session.segment_names:
            return
        self.session.seal()
        self.segment = segment
        self._sync_controls()
        self._highlight()
        self._push()

    def _on_pivot(self, pivot, **_):
        if self._syncing or pivot == "custom" or pivot == self.session.moves[self.segment].pivot:
            return
        self.session.set_pivot(self.segment, pivot)
        self.refresh()

    def _on_engine(self, engine, **_):
        if engine == self.session.engine:
            return
        t0 = time.perf_counter()
        self.session.set_engine(engine)
        self.refresh()
        self._message(f"engine: {engine} (ready in {time.perf_counter() - t0:.2f} s)")

    def _on_display(self, show_bone, translucent, show_outline, **_):
        for a in self.bone_actors.values():  # inside an opaque skin the bone is not seen: not drawn either
            a.SetVisibility(bool(show_bone) and bool(translucent))
        for a in self.skin_actors:
            a.GetProperty().SetOpacity(0.45 if translucent else 1.0)
            a.GetProperty().SetBackfaceCulling(self._cull and not translucent)  # see-through: both sides
        self._outline_on = bool(show_outline)
        if self.outline_actor is not None:
            self.outline_actor.SetVisibility(bool(show_outline) and self.server.state.view == "profile")
        self._push()

    def _on_scale(self, scale_mm, **_):
        scale = float(scale_mm)
        self.lut.RemoveAllPoints()
        for t, rgb in COLOURS:
            self.lut.AddRGBPoint(t * scale, *rgb)
        for a in self.skin_actors:
            a.GetMapper().SetScalarRange(0.0, scale)
        self.server.state.legend = [f"{scale * t:g}" for t in (1.0, 0.75, 0.5, 0.25, 0.0)]
        self._push()

    def _message(self, text: str, kind: str = "info") -> None:
        st = self.server.state
        st.message = text
        st.message_kind = kind
        st.message_id = int(st.message_id or 0) + 1

    def _highlight(self) -> None:
        for name, a in self.bone_actors.items():
            a.GetProperty().SetColor(*(SELECTED_RGB if name == self.segment else BONE_RGB))

    def view_to(self, view: str) -> None:
        """Show the head from the front or in profile.

        Parameters
        ----------
        view : str
            The camera view name, as :meth:`set_camera` takes it.
        """
        self.server.state.view = view
        self.set_camera(view)
        self._push()
        self.server.state.camera = self.camera
        if self.view is not None and self.server.protocol:
            self.server.js_call("view", "setCamera", self.camera)

    # -- actions ------------------------------------------------------------------------

    def undo(self) -> None:
        """Undo the last change of the plan, if any, and show the result."""
        if self.session.undo():
            self._sync_controls()
            self.refresh()

    def redo(self) -> None:
        """Redo the last undone change of the plan, if any, and show the result."""
        if self.session.redo():
            self._sync_controls()
            self.refresh()

    def reset_segment(self) -> None:
        """Reset the selected segment's move to zero and show the result."""
        self.session.reset(self.segment)
        self._sync_controls()
        self.refresh()

    def _path(self, text: str) -> Path:
        p = Path(os.path.expanduser(str(text).strip()))
        return p if p.is_absolute() else self.workdir / p

    def save_plan(self) -> None:
        """Write the plan file named in the page."""
        target = self._path(self.server.state.plan_path)
        try:
            overwrite = bool(self.server.state.overwrite) or target.resolve() in self.saved
            p = self.session.save_plan(target, overwrite=overwrite, protect=self.protect)
            self.saved.add(target.resolve())
            self._message(f"plan saved: {p}")
        except CraniosimError as exc:
            self._message(str(exc), "error")

    def load_plan(self) -> None:
        """Read the plan file named in the page (its moves become the current state)."""
        try:
            self.session.load(self._path(self.server.state.plan_path))
        except CraniosimError as exc:
            self._message(str(exc), "error")
            return
        self._sync_controls()
        self.refresh()
        self._message(f"plan loaded: {self._path(self.server.state.plan_path)}")

    async def export(self) -> None:
        """Simulate the current plan and write the full result folder (as ``craniosim simulate``).

        With "pictures" off, neither pictures nor the animation are made (meshes, numbers,
        plan and report only). The page shows "exporting" while it runs (the server is
        busy meanwhile: a few seconds with pictures).
        """
        from .output import output_dir
        from .report import write_result
        from .simulate import simulate

        out = self._path(self.server.state.export_dir)
        pictures = bool(self.server.state.export_pictures)
        with self.server.state:
            self._message(f"exporting to {out} ...")
        await asyncio.sleep(0.05)  # let the page show it
        with self.server.state:
            try:
                t0 = time.perf_counter()
                result = simulate(self.session.model, self.session.plan(), force=self.session.force,
                                  engine=self.session.engine, element=self.session.element)
                # as `craniosim simulate --out DIR [--overwrite]`: one transaction, inputs protected
                with output_dir(out, overwrite=bool(self.server.state.overwrite), protect=self.protect) as tmp:
                    write_result(result, tmp, pictures=pictures, animation=None if pictures else False)
                self._message(f"result written to {out} ({time.perf_counter() - t0:.1f} s)")
            except CraniosimError as exc:
                self._message(str(exc), "error")

    # -- updates ------------------------------------------------------------------------

    def _push(self) -> None:
        """Send the scene's changes to the page now; the whole scene (for pages opened later) when idle.

        The widget's own ``update()`` serialises the scene twice (the changes, then the
        whole scene into the shared state); only the first is on the way to the picture.
        The changes carry the number of the face the scene shows (``craniosimFrame``), so
        the page can tell whether the face it drew since is newer.
        """
        if self.view is None or not self.server.protocol:
            return
        from trame_vtk.modules import vtk as vtk_module

        self._sync_scene()
        _register_serializers()
        delta = vtk_module.get_helper(self.server).scene(self.render_window, new_state=False)
        delta.setdefault("extra", {})["craniosimFrame"] = self._scene_frame
        self.server.protocol.publish("trame.vtk.delta", delta)
        self._schedule_full_scene()

    def _schedule_full_scene(self) -> None:
        loop = asyncio.get_event_loop()
        if self._full_scene is not None:
            self._full_scene.cancel()
        self._full_scene = loop.call_later(FULL_SCENE_IDLE_S, self._push_full_scene)

    def _push_full_scene(self) -> None:
        from trame_vtk.modules import vtk as vtk_module

        self._full_scene = None
        if self.server.protocol:
            self._sync_scene()
            _register_serializers()
            with self.server.state:
                self.server.state[self._scene_key] = vtk_module.get_helper(self.server).scene(self.render_window,
                                                                                               new_state=True)

    def _skin_arrays(self, frame: int, up) -> tuple:
        """The moving skin's float32 points, normals and displacement values of an update (made once)."""
        if self._arrays is None or self._arrays[0] != frame:
            mv = self._moving_vertices
            nrm = vertex_normals(Mesh(up.skin.vertices, self._ring_faces))[mv]
            self._arrays = (frame, np.ascontiguousarray(up.skin.vertices[mv], dtype=np.float32),
                            np.ascontiguousarray(nrm, dtype=np.float32),
                            np.ascontiguousarray(up.displacement[mv], dtype=np.float32))
        return self._arrays[1:]

    def _sync_scene(self) -> None:
        """Put the newest update into the server's VTK scene (before the scene is serialised)."""
        if self._scene_up is None or self._scene_up[0] == self._scene_frame:
            return
        from vtkmodules.vtkCommonMath import vtkMatrix4x4

        frame, up = self._scene_up
        points, normals, values = self._skin_arrays(frame, up)
        _set_points(self.skin_moving, points)
        _set_point_array(self.skin_moving, "Normals", normals, normals=True)
        _set_point_array(self.skin_moving, "displacement_mm", values)
        for name, a in self.bone_actors.items():
            m = up.transforms.get(name)
            if m is None:
                a.SetUserMatrix(None)
            else:
                vm = vtkMatrix4x4()
                vm.DeepCopy(np.asarray(m, dtype=np.float64).ravel())
                a.SetUserMatrix(vm)
        self._scene_frame = frame

    def _skin_message(self, frame: int, up, timing: dict) -> dict:
        """The face's message: the moving skin's arrays and every bone segment's transform."""
        points, normals, values = self._skin_arrays(frame, up)
        eye = np.eye(4)
        return {
            "frame": frame,
            "parts": [{"id": self._skin_id, "name": "displacement_mm", "points": points.tobytes(),
                       "normals": normals.tobytes(), "values": values.tobytes()}],
            # column-major, as trame-vtk's actor serialiser sends a user matrix
            "actors": {self._bone_ids[name]: np.asarray(up.transforms.get(name, eye), dtype=np.float64).T.ravel().tolist()
                       for name in self.bone_actors},
            "timing": timing,
        }

    def refresh(self, push: bool = True) -> None:
        """Solve the current state, send the face to the page, then update the tables.

        Parameters
        ----------
        push : bool, optional
            Send the updated face to the page (default True). A page whose
            ``craniosim-skin`` component is up gets one message (:data:`SKIN_TOPIC`) and
            the tables after it; any other gets the scene's changes.
        """
        s = self.session
        t0 = time.perf_counter()
        try:
            up = s.update()
        except CraniosimError as exc:  # e.g. beyond the sanity bounds: keep the last picture
            self._message(str(exc), "error")
            return
        t1 = time.perf_counter()
        if self.server.state.message_kind == "error":  # this state is solved: the last one's error is gone
            self._message("")
        self._frame += 1
        frame = self._frame
        self._scene_up = (frame, up)
        fast = bool(push and self.view is not None and self.server.protocol and self.server.state.skin_fast)
        timing = {"solve": 1000 * up.timing_s["boundary"] + 1000 * up.timing_s["solve"],
                  "blend": 1000 * up.timing_s["blend"], "engine": s.engine, "frame": frame}
        self.frames.append(timing)
        if fast:
            self._skin_arrays(frame, up)
            t2 = time.perf_counter()
            timing.update(scene=1000 * (t2 - t1), total=1000 * (t2 - t0))  # "send" and "total" finished below
            msg = self._skin_message(frame, up, timing)
            self.server.protocol.publish(SKIN_TOPIC, msg)  # goes out when this handler returns
            t3 = time.perf_counter()
            timing["send"] = 1000 * (t3 - t2)
            timing["total"] = 1000 * (t3 - t0)
            msg["timing"] = dict(timing)  # packed when it is sent, after this handler
            self._schedule_full_scene()
            self._queue_tables(up, timing)
        else:
            if push:
                self._sync_scene()
            t2 = time.perf_counter()
            if push:
                self._push()
            t3 = time.perf_counter()
            timing.update(scene=1000 * (t2 - t1), send=1000 * (t3 - t2), total=1000 * (t3 - t0))
            if not push:
                self._sync_scene()
            self._tables_next = None  # tables queued for an older update are superseded
            self._show_tables(up, timing, False)

    def _queue_tables(self, up, timing: dict) -> None:
        """Show an update's tables after its face has been sent, at most every :data:`TABLES_EVERY_S`.

        The face's message goes out in the event loop's next round (wslink schedules it with
        ``call_later(0)``); the tables are queued behind it. While changes keep coming, only
        the newest update's tables are made, once per :data:`TABLES_EVERY_S`.
        """
        self._tables_next = (up, timing)
        if self._tables_timer is not None:
            return  # the queued tables will show this update
        loop = asyncio.get_event_loop()
        wait = max(0.0, self._tables_at + TABLES_EVERY_S - time.perf_counter())
        self._tables_timer = loop.call_later(wait, loop.call_soon, self._tables_due)

    def _tables_due(self) -> None:
        self._tables_timer = None
        if self._tables_next is not None:
            up, timing = self._tables_next
            self._tables_next = None
            self._show_tables(up, timing, True)

    def _show_tables(self, up, timing: dict, flush: bool) -> None:
        """The quality warnings, the region and landmark tables and the controls' flags of an update."""
        if flush:  # called from the event loop, not from a state change: send the changes when done
            with self.server.state:
                self._show_tables(up, timing, False)
            return
        s = self.session
        st = self.server.state
        t3 = self._tables_at = time.perf_counter()
        q = s.quality(up)
        st.warnings = q["warnings"]
        st.regions = [{"region": r["region"], "max": f"{r['max']:.2f}", "mean": f"{r['mean']:.2f}"} for r in s.region_table(up)]
        st.landmarks = [{
            "name": r["name"], "segment": r["segment"] or "", "dir": r["direction"],
            "hard": f"{r['hard_mm']:.2f}", "soft": "" if r["soft_mm"] is None else f"{r['soft_mm']:.2f}",
            "hard_along": _fmt(r["hard_along"], 2), "soft_along": _fmt(r["soft_along"], 2),
            "ratio": "" if r["ratio"] is None else f"{r['ratio']:.2f}",
            "range": "\u2013" if r["range"] is None else
            f"{r['range'][0]:.2f}\u2013{r['range'][1]:.2f} ({r['operation'].replace('_', ' ')})"
            + (" not measurable here" if r.get("note") else ""),
            "flag": r["in_range"] is False,
        } for r in sorted(s.landmark_table(up), key=lambda r: r["operation"] is None)]  # published ratios first
        st.describe = s.describe()
        st.can_undo, st.can_redo = s.can_undo, s.can_redo
        timing["tables"] = 1000 * (time.perf_counter() - t3)  # the entry of self.frames
        st.timing = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in timing.items()}
        st.frame = timing["frame"]

    def _build_ui(self) -> None:
        # Every part of the page is drawn again only when the state it shows changes (v-memo,
        # :func:`_memo`): trame's page is one Vue component, drawn again as a whole on any change of
        # the state, and its inline handlers are new functions each time, so every control would
        # be updated on every slider change (about 9 ms of the page's script per change, software)
        from trame.ui.vuetify3 import SinglePageWithDrawerLayout
        from trame.widgets import html, vtk as vtk_widgets, vuetify3 as v

        server = self.server
        ctrl = server.controller
        server.enable_module(WEB_MODULE)
        with SinglePageWithDrawerLayout(server, full_height=True) as layout:
            layout.title.set_text("craniosim planner")
            layout.root.density = "compact"
            with layout.toolbar as tb:
                tb.density = "compact"
                v.VSpacer()
                html.Div("{{ describe }}", classes="text-caption mx-2", style="white-space: pre-line; line-height: 1.1;",
                         id="describe", raw_attrs=[_memo("describe")])
                with v.VBtnToggle(v_model=("engine",), density="compact", mandatory=True, classes="mx-2", id="engine",
                                  raw_attrs=[_memo("engine")]):
                    v.VBtn("MSC", value="msc", size="small", id="engine-msc")
                    v.VBtn("elastic", value="elastic", size="small", id="engine-elastic")
                v.VBtn("undo", click=ctrl.undo, disabled=("!can_undo",), size="small", variant="text", id="undo",
                       prepend_icon="mdi-undo", raw_attrs=[_memo("can_undo")])
                v.VBtn("redo", click=ctrl.redo, disabled=("!can_redo",), size="small", variant="text", id="redo",
                       prepend_icon="mdi-redo", raw_attrs=[_memo("can_redo")])
                v.VBtn("front", click=ctrl.front, size="small", variant="text", id="view-front", raw_attrs=[_memo()])
                v.VBtn("profile", click=ctrl.profile, size="small", variant="text", id="view-profile", raw_attrs=[_memo()])
            with layout.drawer as drawer:
                drawer.width = 330
                with v.VContainer(classes="pa-2", fluid=True):
                    with v.VRow(dense=True, raw_attrs=[_memo("segment", "segments", "pivot", "pivots")]):
                        with v.VCol(cols=6):
                            v.VSelect(label="segment", v_model=("segment",), items=("segments",), density="compact",
                                      hide_details=True, id="segment")
                        with v.VCol(cols=6):
                            v.VSelect(label="pivot", v_model=("pivot",), items=("pivots",), density="compact",
                                      hide_details=True, id="pivot")
                    for d in DOFS:
                        lo, hi = DOF_RANGES[d]
                        unit = "mm" if d in TRANSLATIONS else "deg"
                        neg, pos = DOF_WORDS[d]
                        with v.VRow(dense=True, classes="mt-1", align="center", raw_attrs=[_memo(f"dof_{d}")]):
                            with v.VCol(cols=12, classes="py-0"):
                                html.Div(f"{d} ({unit}): + {pos} / \u2212 {neg}", classes="text-caption")
                            with v.VCol(cols=8, classes="py-0"):
                                v.VSlider(v_model=(f"dof_{d}",), min=lo, max=hi, step=0.1, density="compact",
                                          hide_details=True, end=ctrl.seal, id=f"slider-{d}", color="primary")
                            with v.VCol(cols=4, classes="py-0"):
                                v.VTextField(v_model_number=(f"dof_{d}",), type="number", step=0.1,
                                             density="compact", hide_details=True, variant="outlined",
                                             change=ctrl.seal, id=f"field-{d}")
                    with v.VRow(dense=True, classes="mt-2", raw_attrs=[_memo()]):
                        v.VBtn("zero segment", click=ctrl.reset_segment, size="small", variant="tonal", id="reset")
                    with v.VRow(dense=True, classes="mt-1", raw_attrs=[_memo("show_bone", "translucent")]):
                        v.VCheckbox(label="bone", v_model=("show_bone",), disabled=("!translucent",), density="compact",
                                    hide_details=True, id="show-bone")
                        v.VCheckbox(label="see-through skin", v_model=("translucent",), density="compact",
                                    hide_details=True, id="translucent")
                    with v.VRow(dense=True, raw_attrs=[_memo("show_outline")]):
                        v.VCheckbox(label="pre-op profile (blue)", v_model=("show_outline",), density="compact",
                                    hide_details=True, id="show-outline")
                    v.VDivider(classes="my-2")
                    v.VTextField(label="plan file (.yaml / .json)", v_model=("plan_path",), density="compact",
                                 hide_details=True, id="plan-path", raw_attrs=[_memo("plan_path")])
                    with v.VRow(dense=True, classes="mt-1 mb-2", raw_attrs=[_memo()]):
                        v.VBtn("save plan", click=ctrl.save_plan, size="small", variant="tonal", classes="mr-2", id="save-plan")
                        v.VBtn("load plan", click=ctrl.load_plan, size="small", variant="tonal", id="load-plan")
                    v.VTextField(label="export folder", v_model=("export_dir",), density="compact", hide_details=True,
                                 id="export-dir", raw_attrs=[_memo("export_dir")])
                    with v.VRow(dense=True, classes="mt-1", align="center",
                                raw_attrs=[_memo("export_pictures", "overwrite")]):
                        v.VBtn("export result", click=ctrl.export, size="small", variant="tonal", classes="mr-2", id="export")
                        v.VCheckbox(label="pictures", v_model=("export_pictures",), density="compact", hide_details=True,
                                    id="export-pictures")
                        v.VCheckbox(label="overwrite", v_model=("overwrite",), density="compact", hide_details=True,
                                    id="overwrite")
                    html.Div("{{ message }}", id="message", classes="text-caption mt-2",
                             style=("message_kind == 'error' ? 'color: #b00020' : 'color: #1b5e20'",),
                             raw_attrs=[_memo("message", "message_kind")])
            with layout.content:
                with html.Div(style="display: flex; flex-direction: column; height: calc(100vh - 48px);"):
                    with html.Div(style="position: relative; flex: 1 1 auto; min-height: 260px;"):
                        self.view = vtk_widgets.VtkLocalView(
                            self.render_window, ref="view", id="view",
                            # the first scene of a page: the camera of the starting view; every scene: the
                            # newest face again if it is newer than the scene, and the page's hook
                            # (benchmarks and tests time the frames with it; the face's messages call it too)
                            after_scene_loaded=("(window.__csCamera || ((window.__csCamera = 1), "
                                                "trame.refs.view.setCamera(camera))), "
                                                "window.craniosim_planner && window.craniosim_planner.afterScene(), "
                                                "window.__csLoaded && window.__csLoaded($event)"),
                            raw_attrs=[_memo("scene_view", "camera")],
                        )
                        with self.view:
                            _skin_element()(topic=SKIN_TOPIC)
                        self._scene_key = "scene_view"  # the state the widget reads its first scene from
                        if f'viewState="{self._scene_key}"' not in self.view.html:
                            raise CraniosimError("trame-vtk's local view keeps its scene elsewhere than expected")
                        with html.Div(style="position: absolute; top: 8px; right: 8px; background: rgba(255,255,255,0.85); "
                                            "padding: 4px 6px; border-radius: 4px; font-size: 12px;", id="legend",
                                      raw_attrs=[_memo("legend", "scale_mm", "scales")]):
                            html.Div("skin displacement (mm)")
                            with html.Div(style="display: flex; flex-direction: row; height: 120px; margin-top: 2px;"):
                                html.Div(style=f"width: 14px; background: {_css_gradient()}; border: 1px solid #888;")
                                with html.Div(style="display: flex; flex-direction: column; justify-content: space-between; "
                                                    "margin-left: 4px;"):
                                    html.Div("{{ legend[0] }}+")
                                    for i in (1, 2, 3, 4):
                                        html.Div(f"{{{{ legend[{i}] }}}}")
                            v.VSelect(v_model=("scale_mm",), items=("scales",), density="compact", hide_details=True,
                                      label="scale", style="width: 90px; margin-top: 4px;", id="scale")
                        html.Div("solve {{ timing.solve }} ms \u00b7 blend {{ timing.blend }} ms \u00b7 scene "
                                 "{{ timing.scene }} ms \u00b7 send {{ timing.send }} ms ({{ timing.engine }}) \u00b7 "
                                 "frame {{ frame }}",
                                 style="position: absolute; bottom: 4px; left: 8px; font-size: 11px; color: #555;",
                                 id="timing", raw_attrs=[_memo("timing", "frame")])
                        with html.Div(id="warnings", style="position: absolute; top: 8px; left: 8px; max-width: 60%;",
                                      raw_attrs=[_memo("warnings")]):
                            v.VAlert("{{ w }}", v_for="w in warnings", key="w", type="warning", density="compact",
                                     variant="tonal", classes="mb-1 text-caption", style="padding: 2px 8px;")
                            html.Div("quality: no spring outside its limits, no prism turned over",
                                     v_if="warnings.length === 0", classes="text-caption", style="color: #1b5e20;")
                    with html.Div(style="flex: 0 0 190px; overflow-y: auto; border-top: 1px solid #ddd; "
                                        "display: flex; flex-direction: row; font-size: 12px;", id="tables",
                                  raw_attrs=[_memo("regions", "landmarks")]):
                        with html.Div(style="flex: 0 0 260px; padding: 4px 8px;"):
                            html.Div("skin displacement by region (mm)", classes="font-weight-bold")
                            with v.VTable(density="compact", id="region-table", style="--v-table-row-height: 22px;"):
                                with html.Thead():
                                    with html.Tr():
                                        html.Th("region")
                                        html.Th("max")
                                        html.Th("mean")
                                with html.Tbody():
                                    with html.Tr(v_for="r in regions", key="r.region"):
                                        html.Td("{{ r.region }}")
                                        html.Td("{{ r.max }}")
                                        html.Td("{{ r.mean }}")
                        with html.Div(style="flex: 1 1 auto; padding: 4px 8px;"):
                            html.Div("landmarks, change in mm (AP: + anterior, vertical: + superior); "
                                     "red: ratio outside the published range", classes="font-weight-bold",
                                     style="white-space: nowrap;")
                            with v.VTable(density="compact", id="landmark-table", style="--v-table-row-height: 22px; white-space: nowrap;"):
                                with html.Thead():
                                    with html.Tr():
                                        for h in ("landmark", "segment", "|bone|", "|soft|", "along", "bone", "soft",
                                                  "soft/bone", "published"):
                                            html.Th(h, style="padding: 0 6px;")
                                with html.Tbody():
                                    with html.Tr(v_for="r in landmarks", key="r.name",
                                                 style=("r.flag ? 'color: #b00020' : ''",)):
                                        for k in ("name", "segment", "hard", "soft", "dir", "hard_along", "soft_along",
                                                  "ratio", "range"):
                                            html.Td(f"{{{{ r.{k} }}}}", style="padding: 0 6px;")
        self.layout = layout


def serve(model: TissueModel, *, plan: Plan | None = None, segments: Sequence[str | SegmentSpec] = (),
          engine: str = DEFAULT_ENGINE, host: str = "127.0.0.1", port: int = 8080, allow_remote: bool = False,
          open_browser: bool = False, force: bool = False, workdir: str | Path = ".", quiet: bool = False,
          landmarks: dict[str, np.ndarray] | None = None, overwrite: bool = False, protect: Sequence = (),
          element: str | None = None) -> int:
    """Serve the planner page until interrupted (Ctrl-C).

    Parameters
    ----------
    model : TissueModel
        The model.
    plan : Plan, optional
        The starting plan (its segments are offered too).
    segments : sequence of str or SegmentSpec
        Extra segments to offer (preset names or specs). A segment cut off its piece stays
        where it is unless it is moved itself (a chin cut off the mandible stays when the
        mandible moves), so offer only the segments of the operation you plan.
    engine : {"msc", "elastic"}
        The starting engine (default :data:`craniosim.engine.DEFAULT_ENGINE`).
    host : str
        Interface to listen on; a non-loopback one needs ``allow_remote``.
    port : int
        Port (0: any free port).
    allow_remote : bool
        Allow a non-loopback ``host`` (a warning is printed).
    open_browser : bool
        Open the system's browser on the page.
    force : bool
        Allow moves beyond the plan sanity bounds.
    workdir : str or Path
        Folder for the page's default plan file and export folder.
    quiet : bool
        Print nothing but the address.
    landmarks : dict of str to numpy.ndarray, optional
        Cephalometric landmarks of the head (see :class:`~craniosim.planner.PlannerSession`).
    overwrite : bool
        The page's "overwrite" switch at start (see :class:`WebPlanner`).
    protect : sequence of path
        The inputs (model folder, plan file, ...) that no plan file or export may overlap.
    element : str or None
        The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`; None: the default).

    Returns
    -------
    int
        0 once the server has stopped.

    Raises
    ------
    CraniosimError
        For a non-loopback host without ``allow_remote``, or a port that cannot be used.
    """
    if not is_loopback(host) and not allow_remote:
        raise CraniosimError(f"refusing to listen on {host!r}: the planner serves this machine only "
                             "(127.0.0.1) unless --host is given")
    if not is_loopback(host):
        sys.stderr.write(f"craniosim: warning: the planner listens on {host}: anyone who can reach this machine "
                         "can open it, read and write plan and result files as this user\n")
    if not 0 <= int(port) <= 65535:
        raise CraniosimError(f"--port must be 0..65535, got {port}")
    # trame reads its options from here, not from our command line. On the loopback interface the
    # websocket's compression (permessage-deflate, on by default) only costs time: the face's
    # 50 kB message is deflated in a worker thread on the server and inflated in the browser
    os.environ["TRAME_ARGS"] = "--no-ws-compress" if is_loopback(host) else ""
    session = PlannerSession(model, segments=segments, plan=plan, force=force, engine=engine, landmarks=landmarks,
                             element=element)
    app = WebPlanner(session, workdir=workdir, overwrite=overwrite, protect=protect)
    server = app.server

    def ready(**_):
        shown = f"[{host}]" if ":" in host else host
        print(f"craniosim planner: http://{shown}:{server.port}/", flush=True)
        if not quiet:
            print("press Ctrl-C to stop", flush=True)

    server.controller.on_server_ready.add(ready)
    try:
        server.start(port=int(port), host=host, open_browser=open_browser, show_connection_info=False,
                     timeout=0, disable_logging=True)
    except OSError as exc:
        raise CraniosimError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None
    if not quiet:
        print("craniosim planner stopped", flush=True)
    return 0
