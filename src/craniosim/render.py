"""Pictures of a prediction, rendered off-screen (no display, no GPU needed).

Views: ``front`` looks at the face from anterior; ``profile`` from the patient's right
(the face points to the right of the picture). Pictures are PNG; animations GIF.

Every picture of a set is drawn by one :class:`Scene`: one off-screen VTK render window
(EGL when there is no display), its actors built once and shown, hidden or moved per
picture, so the OpenGL context, the shaders and the uploaded meshes are made once.
Only VTK's rendering modules are imported (no pyvista plotting, no matplotlib).

Adding a picture to the set: write a ``render_<name>(..., scene=None)`` function that
adds its actors to the scene (:meth:`Scene.add_mesh`), places the camera
(:meth:`Scene.look_at`) and calls :meth:`Scene.save`; open a scene of its own when none
is given (:func:`scene_for`); then call it from :func:`craniosim.report.write_result`
with the report's scene.
"""

from __future__ import annotations

import contextlib
import os
import struct
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .geometry import Mesh, closed_outward, submesh, vertex_normals

SKIN_RGB = (0.93, 0.78, 0.68)
PRE_RGB = (0.25, 0.45, 0.85)
BONE_RGB = (0.92, 0.90, 0.82)
SEGMENT_RGB = ((0.92, 0.90, 0.82), (0.55, 0.80, 0.55), (0.85, 0.55, 0.45), (0.55, 0.65, 0.90), (0.85, 0.75, 0.40))
#: One fixed colour per segment name, the same in every plan's pictures (and legend).
SEGMENT_COLOURS = {
    "skull": (0.92, 0.90, 0.82),
    "mandible": (0.80, 0.72, 0.55),
    "proximal_l": (0.62, 0.62, 0.70),
    "proximal_r": (0.62, 0.62, 0.70),
    "distal": (0.45, 0.75, 0.45),
    "maxilla": (0.45, 0.60, 0.90),
    "chin": (0.90, 0.55, 0.30),
}
VIEWS = ("front", "profile")

#: matplotlib's viridis at 33 evenly spaced points (0, 8, ..., 248 of 256, and 255);
#: :func:`viridis` interpolates it linearly (within one 8-bit step of the full table).
VIRIDIS_33 = np.array([
    [0.2667, 0.0039, 0.3294], [0.2745, 0.0471, 0.3725], [0.2784, 0.0941, 0.4157], [0.2824, 0.1333, 0.4510],
    [0.2784, 0.1725, 0.4824], [0.2706, 0.2118, 0.5059], [0.2588, 0.2510, 0.5216], [0.2431, 0.2863, 0.5373],
    [0.2275, 0.3216, 0.5451], [0.2118, 0.3529, 0.5490], [0.1961, 0.3843, 0.5529], [0.1843, 0.4157, 0.5529],
    [0.1725, 0.4471, 0.5569], [0.1569, 0.4784, 0.5569], [0.1490, 0.5059, 0.5569], [0.1373, 0.5373, 0.5529],
    [0.1255, 0.5647, 0.5490], [0.1176, 0.5961, 0.5412], [0.1176, 0.6235, 0.5333], [0.1294, 0.6549, 0.5176],
    [0.1569, 0.6824, 0.4980], [0.1961, 0.7098, 0.4784], [0.2431, 0.7373, 0.4510], [0.3020, 0.7608, 0.4196],
    [0.3686, 0.7882, 0.3804], [0.4392, 0.8078, 0.3373], [0.5137, 0.8275, 0.2941], [0.5922, 0.8471, 0.2431],
    [0.6784, 0.8627, 0.1882], [0.7608, 0.8745, 0.1333], [0.8431, 0.8863, 0.0980], [0.9255, 0.8941, 0.1020],
    [0.9922, 0.9059, 0.1412],
])


def viridis(n: int = 256) -> np.ndarray:
    """The viridis colour map as ``n`` RGB rows in [0, 1].

    Parameters
    ----------
    n : int
        Number of colours.

    Returns
    -------
    numpy.ndarray
        (n, 3) colours, dark blue-violet (low) to yellow (high).

    Examples
    --------
    >>> v = viridis(256)
    >>> v.shape, v[0].round(2).tolist(), v[-1].round(2).tolist()
    ((256, 3), [0.27, 0.0, 0.33], [0.99, 0.91, 0.14])
    """
    at = np.append(np.arange(0, 256, 8), 255) / 255.0
    x = np.linspace(0.0, 1.0, int(n))
    return np.stack([np.interp(x, at, VIRIDIS_33[:, c]) for c in range(3)], axis=1)


def _use_egl_without_display() -> None:
    """Headless: go straight to EGL instead of failing over from X with a warning."""
    if not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ:
        import ctypes.util

        if ctypes.util.find_library("EGL"):
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def segment_colour(name: str) -> tuple[float, float, float]:
    """The fixed colour of a segment (RGB 0-1): :data:`SEGMENT_COLOURS`, or one derived
    from the name (the same in every picture) for a plan's own segments.

    Parameters
    ----------
    name : str
        The segment's name.

    Returns
    -------
    tuple of float
        (r, g, b), each 0-1.

    Examples
    --------
    >>> segment_colour("distal") == segment_colour("distal"), segment_colour("maxilla")
    (True, (0.45, 0.6, 0.9))
    """
    if name in SEGMENT_COLOURS:
        return SEGMENT_COLOURS[name]
    import zlib

    return SEGMENT_RGB[1 + zlib.crc32(name.encode()) % (len(SEGMENT_RGB) - 1)]


def offscreen_pyvista():
    """pyvista set up for off-screen rendering (EGL when there is no display).

    For pyvista plotters (the planner); the pictures use :class:`Scene`.

    Returns
    -------
    module
        The ``pyvista`` module, with ``OFF_SCREEN`` on and multi-sampling off.
    """
    _use_egl_without_display()
    import pyvista as pv

    pv.OFF_SCREEN = True
    pv.global_theme.multi_samples = 0  # translucent meshes vanish with MSAA + depth peeling
    return pv


def _camera_pose(bounds: np.ndarray, view: str) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, focal point) for a box and an anatomical view."""
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r} (known: {', '.join(VIEWS)})")
    b = np.asarray(bounds, dtype=np.float64)
    lo, hi = b[:3], b[3:]
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    direction = np.array([0.0, -1.0, 0.0]) if view == "front" else np.array([-1.0, 0.0, 0.0])
    # frame the box: its extent across the view fills the picture (30 degree view angle)
    # with a 10 % margin
    across = max(half[0], half[2]) if view == "front" else max(half[1], half[2])
    depth = half[1] if view == "front" else half[0]
    distance = depth + 1.1 * max(across, 1.0) / np.tan(np.radians(15.0))
    return centre + distance * direction, centre


def place_camera(p, bounds: np.ndarray, view: str) -> None:
    """Point a pyvista plotter's camera at the centre of a box from an anatomical view.

    Parameters
    ----------
    p : pyvista.Plotter
        The plotter.
    bounds : numpy.ndarray
        (6,) box ``xmin, ymin, zmin, xmax, ymax, zmax`` (mm).
    view : str
        ``"front"`` or ``"profile"``.
    """
    position, centre = _camera_pose(bounds, view)
    p.camera_position = [tuple(position), tuple(centre), (0.0, 0.0, 1.0)]
    p.camera.view_angle = 30.0
    p.reset_camera_clipping_range()


class Scene:
    """One off-screen render window for a set of pictures.

    Parameters
    ----------
    size : tuple of int
        Picture size in pixels (width, height).
    in_memory : bool
        Keep the encoded files in :attr:`files` (path -> bytes) instead of writing them:
        for a scene drawing in a child process, whose parent writes the files.

    Notes
    -----
    White background, VTK's light kit, no multi-sampling. Translucent overlays are blended
    in one order-independent pass (VTK's weighted OIT) instead of eight depth peels: the
    pictures are the same (one translucent sheet over opaque skin or bone) and about 20 %
    cheaper to draw with a software OpenGL. :meth:`save` encodes the PNG in a background
    thread while the next picture renders; :meth:`flush` (and :meth:`close`) wait for the
    files. Use it as a context manager, or call :meth:`close`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tri = Mesh([[0, 0, 0], [10, 0, 0], [0, 0, 10]], [[0, 1, 2]])
    >>> with Scene((64, 64)) as scene:
    ...     actor = scene.add_mesh(tri)
    ...     scene.look_at(mesh_bounds(tri), "front")
    ...     image = scene.snapshot()
    >>> image.shape, bool((image != 255).any())
    ((64, 64, 3), True)
    """

    def __init__(self, size: tuple[int, int] = (800, 800), *, in_memory: bool = False) -> None:
        _use_egl_without_display()
        import vtkmodules.vtkRenderingFreeType  # noqa: F401 - text of the scale bars
        import vtkmodules.vtkRenderingOpenGL2  # noqa: F401 - the OpenGL back end
        from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
        from vtkmodules.vtkRenderingCore import vtkLightKit, vtkRenderer, vtkRenderWindow

        self.window = vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetMultiSamples(0)
        self.window.SetAlphaBitPlanes(1)
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(1.0, 1.0, 1.0)
        self.renderer.SetUseDepthPeeling(0)
        self.renderer.SetUseOIT(1)
        self.renderer.SetAutomaticLightCreation(0)
        vtkLightKit().AddLightsToRenderer(self.renderer)
        self.window.AddRenderer(self.renderer)
        self._pixels = vtkUnsignedCharArray()
        self._bars: dict[int, object] = {}  # id(actor) -> its scale bar
        self._writes: list = []  # (path, PNG encoding in flight)
        self._pool = None
        self.in_memory = bool(in_memory)
        self.files: dict[Path, bytes] = {}  #: with ``in_memory``: the files, complete after :meth:`flush`
        self._pictures: dict[Path, np.ndarray] = {}  # saved path -> pixels
        self.size = (0, 0)
        self.resize(size)

    def __enter__(self) -> "Scene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def resize(self, size: tuple[int, int]) -> None:
        """Set the picture size (pixels, width and height).

        Parameters
        ----------
        size : tuple of int
            (width, height), pixels.
        """
        self.size = (int(size[0]), int(size[1]))
        self.window.SetSize(*self.size)

    def add_mesh(self, mesh: Mesh, *, color=SKIN_RGB, opacity: float = 1.0, specular: float = 0.0,
                 smooth: bool = True, scalars: np.ndarray | None = None, clim: tuple[float, float] | None = None,
                 scalar_bar: str | None = None, visible: bool = True, cull_back: bool = False):
        """Add a mesh as an actor.

        Parameters
        ----------
        mesh : Mesh
            The surface (mm).
        color : tuple of float
            RGB in [0, 1] (ignored with ``scalars``).
        opacity : float
            1 opaque; less is translucent.
        specular : float
            Specular reflection (0 to 1).
        smooth : bool
            Phong shading with vertex normals (else flat faces).
        scalars : numpy.ndarray, optional
            (n,) per-vertex values, coloured with :func:`viridis` over ``clim``.
        clim : tuple of float, optional
            Colour range (default: the values' range).
        scalar_bar : str, optional
            Title of a vertical scale bar for ``scalars`` (shown with the actor).
        visible : bool
            Shown in the next pictures.
        cull_back : bool
            Do not draw the faces turned away from the camera: for a closed, outward-facing
            surface (see :func:`craniosim.geometry.closed_outward`) they lie behind its front and are never
            seen, and skipping them saves a third of the drawing.

        Returns
        -------
        vtkActor
            The actor (shown and hidden with its scale bar, if any).
        """
        from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

        from .surface import vtk_polydata

        poly = vtk_polydata(mesh, normals=smooth)
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(poly)
        actor = vtkActor()
        actor.SetMapper(mapper)
        prop = actor.GetProperty()
        prop.SetAmbient(0.0)
        prop.SetDiffuse(1.0)
        prop.SetSpecular(float(specular))
        prop.SetSpecularPower(100.0)
        prop.SetOpacity(float(opacity))
        prop.SetBackfaceCulling(int(bool(cull_back)))
        if smooth:
            prop.SetInterpolationToPhong()
        else:
            prop.SetInterpolationToFlat()
        if scalars is None:
            mapper.ScalarVisibilityOff()
            prop.SetColor(*color)
        else:
            values = np.ascontiguousarray(scalars, dtype=np.float64)
            lo, hi = clim if clim is not None else (float(values.min()), float(values.max()))
            self._set_scalars(poly, values)
            lut = _lookup_table(lo, hi)
            mapper.SetLookupTable(lut)
            mapper.SetScalarRange(lo, hi)
            mapper.SetScalarModeToUsePointData()
            mapper.InterpolateScalarsBeforeMappingOn()
            mapper.ScalarVisibilityOn()
            if scalar_bar:
                bar = _scale_bar(lut, scalar_bar)
                self._bars[id(actor)] = bar
                self.renderer.AddViewProp(bar)
        self.renderer.AddActor(actor)
        self.set_visible([actor], visible)
        return actor

    @staticmethod
    def _set_scalars(poly, values: np.ndarray) -> None:
        from vtkmodules.util.numpy_support import numpy_to_vtk

        arr = numpy_to_vtk(values, deep=True)
        arr.SetName("scalars")
        poly.GetPointData().SetScalars(arr)

    def move(self, actor, vertices: np.ndarray, faces: np.ndarray | None = None) -> None:
        """Move an actor's vertices (same faces), with new vertex normals.

        Parameters
        ----------
        actor : vtkActor
            From :meth:`add_mesh`.
        vertices : numpy.ndarray
            (n, 3) new positions (mm).
        faces : numpy.ndarray, optional
            (m, 3) the mesh's faces, for the normals (default: the actor's).
        """
        from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy

        poly = actor.GetMapper().GetInput()
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        poly.GetPoints().SetData(numpy_to_vtk(v, deep=True))
        if poly.GetPointData().GetNormals() is not None:
            if faces is None:
                faces = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
            normals = numpy_to_vtk(np.ascontiguousarray(vertex_normals(Mesh(v, faces))), deep=True)
            normals.SetName("Normals")
            poly.GetPointData().SetNormals(normals)
        poly.Modified()

    def set_visible(self, actors, visible: bool = True) -> None:
        """Show or hide actors (and their scale bars).

        Parameters
        ----------
        actors : iterable of vtkActor
            The actors.
        visible : bool, optional
            Show (True) or hide (False).
        """
        for a in actors:
            a.SetVisibility(int(bool(visible)))
            if id(a) in self._bars:
                self._bars[id(a)].SetVisibility(int(bool(visible)))

    def show_only(self, actors) -> None:
        """Show exactly these actors (and their scale bars); hide every other.

        Parameters
        ----------
        actors : iterable of vtkActor
            The actors to show.
        """
        props = self.renderer.GetViewProps()
        props.InitTraversal()
        for _ in range(props.GetNumberOfItems()):
            props.GetNextProp().SetVisibility(0)
        self.set_visible(actors, True)

    def add_legend(self, entries: Sequence[tuple[str, tuple[float, float, float]]]) -> None:
        """Add a legend box (upper left): one coloured square and label per entry.

        Parameters
        ----------
        entries : sequence of (str, tuple of float)
            Label and RGB colour in [0, 1] of each entry.
        """
        from vtkmodules.vtkFiltersSources import vtkPlaneSource
        from vtkmodules.vtkRenderingAnnotation import vtkLegendBoxActor

        square = vtkPlaneSource()
        square.Update()
        legend = vtkLegendBoxActor()
        legend.SetNumberOfEntries(len(entries))
        for k, (label, rgb) in enumerate(entries):
            legend.SetEntry(k, square.GetOutput(), str(label), [float(c) for c in rgb])
        legend.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        legend.GetPositionCoordinate().SetValue(0.02, 0.97 - 0.045 * len(entries))
        legend.GetPosition2Coordinate().SetCoordinateSystemToNormalizedViewport()
        legend.GetPosition2Coordinate().SetValue(0.3, 0.045 * len(entries))
        legend.BorderOn()
        legend.BoxOn()
        legend.GetBoxProperty().SetColor(1.0, 1.0, 1.0)
        text = legend.GetEntryTextProperty()
        text.SetColor(0.0, 0.0, 0.0)
        text.SetFontFamilyToArial()
        text.ShadowOff()
        self.renderer.AddViewProp(legend)

    def clear(self) -> None:
        """Remove every actor (the window, its context and the lights stay)."""
        self.renderer.RemoveAllViewProps()
        self._bars.clear()

    def look_at(self, bounds: np.ndarray, view: str) -> None:
        """Point the camera at the centre of a box from an anatomical view.

        Parameters
        ----------
        bounds : numpy.ndarray
            (6,) box ``xmin, ymin, zmin, xmax, ymax, zmax`` (mm).
        view : str
            ``"front"`` or ``"profile"``.
        """
        position, centre = _camera_pose(bounds, view)
        cam = self.renderer.GetActiveCamera()
        cam.SetPosition(*position)
        cam.SetFocalPoint(*centre)
        cam.SetViewUp(0.0, 0.0, 1.0)
        cam.SetViewAngle(30.0)
        self.renderer.ResetCameraClippingRange()

    def snapshot(self) -> np.ndarray:
        """Render and read the picture.

        Returns
        -------
        numpy.ndarray
            (height, width, 3) uint8 RGB, top row first.
        """
        from vtkmodules.util.numpy_support import vtk_to_numpy

        self.renderer.ResetCameraClippingRange()
        self.window.Render()
        w, h = self.size
        self.window.GetPixelData(0, 0, w - 1, h - 1, 0, self._pixels, 0)
        return np.ascontiguousarray(vtk_to_numpy(self._pixels).reshape(h, w, 3)[::-1])

    def save(self, path: str | Path) -> Path:
        """Render and write the picture as PNG (in the background: see :meth:`write`).

        Parameters
        ----------
        path : str or Path
            The PNG to write.

        Returns
        -------
        Path
            ``path``; :meth:`picture` gives its pixels at once.
        """
        path = Path(path)
        image = self.snapshot()
        self._pictures[path] = image
        return self.write(image, path)

    def picture(self, path: str | Path) -> np.ndarray:
        """The pixels of a picture this scene saved (without reading the file back).

        Parameters
        ----------
        path : str or Path
            As given to :meth:`save`.

        Returns
        -------
        numpy.ndarray
            (height, width, 3) uint8 RGB.
        """
        return self._pictures[Path(path)]

    def write(self, image, path: str | Path, **options) -> Path:
        """Write a picture as PNG in a background thread (:func:`encode_png`; numpy and zlib
        run without the GIL, while the next picture renders or draws).

        Parameters
        ----------
        image : numpy.ndarray or PIL.Image.Image
            (height, width, 3) uint8 RGB, or an RGB image.
        path : str or Path
            The PNG.
        **options
            Passed to :func:`encode_png`.

        Returns
        -------
        Path
            ``path``; the file is complete after :meth:`flush` or :meth:`close` (with
            ``in_memory``, its bytes are in :attr:`files` then).
        """
        path = Path(path)
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="craniosim-png")
        job = encode_png if self.in_memory else write_png
        self._writes.append((path, self._pool.submit(job, image, **({} if self.in_memory else {"path": path}), **options)))
        return path

    def put(self, path: str | Path, data: bytes) -> Path:
        """A file already encoded (an animation): kept in :attr:`files` with ``in_memory``,
        else written now.

        Parameters
        ----------
        path : str or Path
            The file.
        data : bytes
            Its contents.

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        if self.in_memory:
            self.files[path] = bytes(data)
        else:
            path.write_bytes(data)
        return path

    def rebase(self, old: str | Path, new: str | Path) -> None:
        """Move the pictures saved under folder ``old`` to the same places under ``new``
        (pictures drawn before their folder was known; see :meth:`discard`).

        Parameters
        ----------
        old, new : str or Path
            The folders.
        """
        old, new = Path(old), Path(new)

        def moved(path: Path) -> Path:
            return new / path.relative_to(old) if path.is_relative_to(old) else path

        self._pictures = {moved(k): v for k, v in self._pictures.items()}
        self._writes = [(moved(k), w) for k, w in self._writes]
        self.files = {moved(k): v for k, v in self.files.items()}

    def discard(self, folder: str | Path) -> None:
        """Forget the pictures saved under ``folder`` (their encoding finishes unseen).

        Parameters
        ----------
        folder : str or Path
            The folder.
        """
        folder = Path(folder)
        self._pictures = {k: v for k, v in self._pictures.items() if not k.is_relative_to(folder)}
        self._writes = [(k, w) for k, w in self._writes if not k.is_relative_to(folder)]
        self.files = {k: v for k, v in self.files.items() if not k.is_relative_to(folder)}

    def flush(self) -> None:
        """Wait until every picture saved so far is written (re-raising a write error)."""
        writes, self._writes = self._writes, []
        for path, w in writes:
            data = w.result()
            if self.in_memory:
                self.files[path] = data

    def prepare(self) -> None:
        """Draw one small picture of every kind of actor the picture set uses (opaque and
        translucent, smooth and flat, colour-mapped with a scale bar, a legend) and
        discard it: the OpenGL shaders, the order-independent transparency's buffers and
        the fonts are made now (in a child process, while its parent solves), not during
        the first pictures. The scene is empty afterwards; later pictures are the same as
        without it.
        """
        tet = Mesh(np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]]),
                   np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
        skin = self.add_mesh(tet, color=SKIN_RGB, specular=0.2, cull_back=True)
        overlay = self.add_mesh(tet, color=PRE_RGB, opacity=0.45)
        colour = self.add_mesh(tet, scalars=np.arange(4.0), clim=(0.0, 6.0), scalar_bar=DISPLACEMENT_TITLE,
                               cull_back=True)
        bone = self.add_mesh(tet, color=SEGMENT_COLOURS["distal"])
        before = self.add_mesh(tet, color=PRE_RGB, opacity=0.35, smooth=False)
        self.add_legend([("distal", SEGMENT_COLOURS["distal"]), ("moved bone before", PRE_RGB)])
        self.look_at(mesh_bounds(tet), "front")
        for shown in ([skin], [skin, overlay], [colour], [bone, before]):
            self.show_only(shown)
            self.snapshot()
        self.clear()

    def close(self) -> None:
        """Write the pending pictures, then release the window and its OpenGL context."""
        try:
            self.flush()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None
            self._pictures.clear()
            self.files.clear()
            if self.window is not None:
                self.renderer.RemoveAllViewProps()
                self.window.Finalize()
                self.window = None


#: PNG options for rendered pictures: every row filtered with PNG's "Up" filter (the
#: difference to the row above; smooth shading leaves long runs) and deflated with zlib's
#: run-length strategy at level 1. On the vhf picture set (twelve files) it takes 0.18 s of
#: CPU against 0.44 s for Pillow's encoder (adaptive filters, Z_RLE), for files 14 % larger.
PNG_RENDERED = {"level": 1, "strategy": zlib.Z_RLE}
#: For line drawings (the profile tracing): zlib's default strategy at level 4.
PNG_DRAWING = {"level": 4, "strategy": zlib.Z_DEFAULT_STRATEGY}


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(image, *, level: int = 1, strategy: int = zlib.Z_RLE) -> bytes:
    """An RGB picture as the bytes of a PNG file (8-bit RGB, the "Up" filter on every row,
    zlib; lossless: it decodes to the very pixels given).

    Parameters
    ----------
    image : numpy.ndarray or PIL.Image.Image
        (height, width, 3) uint8, or an image (converted to RGB).
    level : int
        zlib's compression level (0-9).
    strategy : int
        zlib's strategy (``zlib.Z_RLE``, ``zlib.Z_DEFAULT_STRATEGY``, ...).

    Returns
    -------
    bytes

    Examples
    --------
    >>> import io
    >>> from PIL import Image
    >>> pixels = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    >>> data = encode_png(pixels)
    >>> data[:8], np.array_equal(np.asarray(Image.open(io.BytesIO(data))), pixels)
    (b'\\x89PNG\\r\\n\\x1a\\n', True)
    """
    if not isinstance(image, np.ndarray):
        image = image if image.mode == "RGB" else image.convert("RGB")
    a = np.ascontiguousarray(np.asarray(image), dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"encode_png takes (height, width, 3) RGB pixels, got shape {a.shape}")
    h, w, _ = a.shape
    rows = np.empty((h, 3 * w + 1), dtype=np.uint8)
    rows[:, 0] = 2  # "Up": each byte less the byte above it (above the first row: zero)
    rows[0, 1:] = a[0].reshape(-1)
    np.subtract(a[1:], a[:-1], out=rows[1:, 1:].reshape(h - 1, w, 3))
    deflate = zlib.compressobj(int(level), zlib.DEFLATED, 15, 9, int(strategy))
    data = deflate.compress(rows) + deflate.flush()
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + _chunk(b"IDAT", data) + _chunk(b"IEND", b""))


def write_png(image, path: str | Path, **options) -> Path:
    """Write an RGB picture as PNG (:func:`encode_png`).

    Parameters
    ----------
    image : numpy.ndarray or PIL.Image.Image
        (height, width, 3) uint8, or an image.
    path : str or Path
        The file.
    **options
        :func:`encode_png`'s options (default :data:`PNG_RENDERED`; :data:`PNG_DRAWING` for drawings).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from PIL import Image
    >>> p = write_png(np.full((4, 6, 3), 200, np.uint8), pathlib.Path(tempfile.mkdtemp()) / "a.png")
    >>> Image.open(p).size, np.asarray(Image.open(p))[0, 0].tolist()
    ((6, 4), [200, 200, 200])
    """
    path = Path(path)
    path.write_bytes(encode_png(image, **(options or PNG_RENDERED)))
    return path


def _lookup_table(lo: float, hi: float):
    from vtkmodules.vtkCommonCore import vtkLookupTable

    colours = viridis(256)
    lut = vtkLookupTable()
    lut.SetNumberOfTableValues(256)
    for i, (r, g, b) in enumerate(colours):
        lut.SetTableValue(i, float(r), float(g), float(b), 1.0)
    lut.SetRange(float(lo), float(hi))
    lut.Build()
    return lut


def _scale_bar(lut, title: str):
    """A vertical scale bar at the right of the picture, black Arial text, five labels."""
    from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor

    bar = vtkScalarBarActor()
    bar.SetLookupTable(lut)
    bar.SetTitle(title)
    bar.SetOrientationToVertical()
    bar.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
    bar.SetPosition(0.84, 0.1)
    bar.SetWidth(0.08)
    bar.SetHeight(0.45)
    bar.SetNumberOfLabels(5)
    bar.SetLabelFormat("%.1f")
    bar.SetMaximumNumberOfColors(256)
    bar.SetBarRatio(0.375)
    bar.UnconstrainedFontSizeOn()
    bar.SetTextPositionToSucceedScalarBar()
    for text in (bar.GetTitleTextProperty(), bar.GetLabelTextProperty()):
        text.SetColor(0.0, 0.0, 0.0)
        text.SetFontFamilyToArial()
        text.SetFontSize(18)
        text.BoldOff()
        text.ItalicOff()
        text.ShadowOff()
    return bar


@contextlib.contextmanager
def scene_for(scene: Scene | None, size: tuple[int, int]) -> Iterator[Scene]:
    """The given scene, cleared and sized (kept open), or a new one closed afterwards.

    With a new scene the pictures are on disk when the block ends; with a given one they
    are written in the background (complete after its :meth:`Scene.flush` or
    :meth:`Scene.close`; :meth:`Scene.picture` gives their pixels at once), so the next
    picture renders while this one is encoded.

    Parameters
    ----------
    scene : Scene or None
        A scene shared by a set of pictures.
    size : tuple of int
        Picture size in pixels.

    Yields
    ------
    Scene
    """
    if scene is None:
        with Scene(size) as own:
            yield own
        return
    scene.clear()
    scene.resize(size)
    yield scene


def mesh_bounds(*meshes: Mesh) -> np.ndarray:
    """The box around meshes.

    Parameters
    ----------
    *meshes : Mesh
        Meshes (empty ones ignored).

    Returns
    -------
    numpy.ndarray
        (6,) ``xmin, ymin, zmin, xmax, ymax, zmax`` (mm).

    Examples
    --------
    >>> mesh_bounds(Mesh([[0, 0, 0], [1, 2, 3], [0, 1, 0]], [[0, 1, 2]])).tolist()
    [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
    """
    v = np.concatenate([m.vertices for m in meshes if m.n_vertices])
    return np.concatenate([v.min(axis=0), v.max(axis=0)])


def render_mesh(mesh: Mesh, path: str | Path, *, view: str = "front", size: tuple[int, int] = (800, 800),
                overlay: Mesh | None = None, bounds: np.ndarray | None = None, scene: Scene | None = None) -> Path:
    """Render a mesh in skin colour (off-screen) to a PNG.

    Parameters
    ----------
    mesh : Mesh
        The surface (mm).
    path : str or Path
        The PNG to write.
    view : str
        ``"front"`` or ``"profile"``.
    size : tuple of int
        Picture size in pixels.
    overlay : Mesh, optional
        Drawn translucent blue on top (e.g. the moved part of the pre-operative skin).
    bounds : numpy.ndarray, optional
        (6,) box framing the camera (mm; default: the mesh).
    scene : Scene, optional
        Draw in this scene (cleared first) instead of a new window.

    Returns
    -------
    Path
        ``path``.
    """
    with scene_for(scene, size) as sc:
        sc.add_mesh(mesh, color=SKIN_RGB, specular=0.2, cull_back=closed_outward(mesh))
        if overlay is not None and overlay.n_faces:
            sc.add_mesh(overlay, color=PRE_RGB, opacity=0.45)
        sc.look_at(mesh_bounds(mesh) if bounds is None else bounds, view)
        return sc.save(path)


def _magnitude(displacement_mm: np.ndarray) -> np.ndarray:
    mag = np.asarray(displacement_mm, dtype=np.float64)
    return np.linalg.norm(mag, axis=1) if mag.ndim == 2 else mag


def _colour_range(mag: np.ndarray, clim: tuple[float, float] | None) -> tuple[float, float]:
    top = float(mag.max()) if mag.size and mag.max() > 0 else 1.0
    return clim or (0.0, top)


DISPLACEMENT_TITLE = "displacement (mm)"


def render_displacement(mesh: Mesh, displacement_mm: np.ndarray, path: str | Path, *, view: str = "front",
                        size: tuple[int, int] = (800, 800), clim: tuple[float, float] | None = None,
                        bounds: np.ndarray | None = None, scene: Scene | None = None) -> Path:
    """Colour map of the per-vertex displacement magnitude on a mesh, with a scale bar in mm.

    Parameters
    ----------
    mesh : Mesh
        The surface (mm).
    displacement_mm : numpy.ndarray
        (n,) magnitudes or (n, 3) displacements (mm).
    path : str or Path
        The PNG to write.
    view : str
        ``"front"`` or ``"profile"``.
    size : tuple of int
        Picture size in pixels.
    clim : tuple of float, optional
        Colour range (mm; default 0 to the maximum).
    bounds : numpy.ndarray, optional
        (6,) box framing the camera (mm).
    scene : Scene, optional
        Draw in this scene (cleared first) instead of a new window.

    Returns
    -------
    Path
        ``path``.
    """
    mag = _magnitude(displacement_mm)
    with scene_for(scene, size) as sc:
        sc.add_mesh(mesh, scalars=mag, clim=_colour_range(mag, clim), scalar_bar=DISPLACEMENT_TITLE,
                    cull_back=closed_outward(mesh))
        sc.look_at(mesh_bounds(mesh) if bounds is None else bounds, view)
        return sc.save(path)


def render_bone(bone_pre: Mesh, bone_post: Mesh, segment: np.ndarray, path: str | Path, *,
                view: str = "profile", size: tuple[int, int] = (800, 800), moved_faces: np.ndarray | None = None,
                segment_names: tuple[str, ...] | None = None, bounds: np.ndarray | None = None,
                scene: Scene | None = None) -> Path:
    """The bone after the plan, coloured per segment (with a legend when the names are
    given: each segment keeps its colour in every plan), with the moved bone's
    pre-operative position translucent blue.

    Parameters
    ----------
    bone_pre : Mesh
        The bone before the plan.
    bone_post : Mesh
        The bone after it (:func:`craniosim.surgery.moved_bone`).
    segment : numpy.ndarray
        (F,) segment of each ``bone_post`` face.
    path : str or Path
        The PNG to write.
    view : str
        ``"front"`` or ``"profile"``.
    size : tuple of int
        Picture size in pixels.
    moved_faces : numpy.ndarray, optional
        (F0,) bool over ``bone_pre``'s faces: the bone that moves.
    segment_names : tuple of str, optional
        The name of each segment index (colours by :func:`segment_colour`, and a legend).
    bounds : numpy.ndarray, optional
        (6,) box framing the camera (mm; default: both meshes).
    scene : Scene, optional
        Draw in this scene (cleared first) instead of a new window.

    Returns
    -------
    Path
        ``path``.
    """
    seg = np.asarray(segment, dtype=np.int64)
    legend = []
    with scene_for(scene, size) as sc:
        for s in np.unique(seg):
            if segment_names is not None:
                name = segment_names[int(s)]
                colour = segment_colour(name)
                if all(name.split("_")[0] != n.split("_")[0] for n, _ in legend):
                    legend.append((name.replace("_l", "").replace("_r", "") if name.startswith("proximal") else name,
                                   colour))
            else:
                colour = SEGMENT_RGB[int(s) % len(SEGMENT_RGB)]
            sc.add_mesh(submesh(bone_post, seg == s), color=colour)
        if moved_faces is not None and np.any(moved_faces):
            pre = Mesh(bone_pre.vertices, bone_pre.faces[np.asarray(moved_faces, dtype=bool)])
            sc.add_mesh(pre, color=PRE_RGB, opacity=0.35, smooth=False)
            if segment_names is not None:
                legend.append(("moved bone before", PRE_RGB))
        if legend:
            sc.add_legend(legend)
        sc.look_at(mesh_bounds(bone_pre, bone_post) if bounds is None else bounds, view)
        return sc.save(path)


def render_animation(frames: Sequence[Mesh], path: str | Path, *, view: str = "profile",
                     size: tuple[int, int] = (480, 480), fps: float = 8.0, frame_dir: str | Path | None = None,
                     scene: Scene | None = None) -> Path:
    """An animated GIF of skin meshes (e.g. a mouth opening).

    Parameters
    ----------
    frames : sequence of Mesh
        One skin mesh per frame (same faces).
    path : str or Path
        The GIF to write.
    view : str
        ``"front"`` or ``"profile"``.
    size : tuple of int
        Picture size in pixels.
    fps : float
        Frames per second.
    frame_dir : str or Path, optional
        Also write each frame there as PNG.
    scene : Scene, optional
        Draw in this scene (cleared and resized first) instead of a new window.

    Returns
    -------
    Path
        ``path``.
    """
    import imageio.v2 as imageio

    keep = scene is not None and scene.in_memory  # the files go to the scene, not to disk
    bounds = mesh_bounds(*frames)
    images = []
    with scene_for(scene, size) as sc:
        actor = sc.add_mesh(frames[0], color=SKIN_RGB, specular=0.2, cull_back=closed_outward(frames[0]))
        sc.look_at(bounds, view)
        for i, fr in enumerate(frames):
            if i:
                sc.move(actor, fr.vertices, fr.faces)
            img = sc.snapshot()
            images.append(img)
            if frame_dir is not None:
                if not keep:
                    Path(frame_dir).mkdir(parents=True, exist_ok=True)
                sc.write(img, Path(frame_dir) / f"frame_{i:03d}.png")
        path = Path(path)
        gif = imageio.mimsave("<bytes>", images + images[-2:0:-1], format="GIF", duration=1.0 / fps, loop=0)
        if keep:
            sc.put(path, gif)
    if not keep:
        path.write_bytes(gif)
    return path


def render_result_views(skin_pre: Mesh, skin_post: Mesh, displacement: np.ndarray, out_dir: str | Path, *,
                        size: tuple[int, int] = (800, 800), bounds: np.ndarray | None = None,
                        moved_mm: float = 0.5, clim: tuple[float, float] | None = None,
                        scene: Scene | None = None, drawn: dict[str, Path] | None = None) -> dict[str, Path]:
    """The paper's Figure 9 pictures, front and profile: pre, post, superimposed, displacement.

    In the superimposed pictures the post-operative skin is opaque and the pre-operative
    skin is drawn translucent blue where it moved more than ``moved_mm`` (elsewhere the two
    coincide). The four meshes are added to one scene once; each picture shows some of
    them from one view.

    Parameters
    ----------
    skin_pre, skin_post : Mesh
        The skin before and after (mm).
    displacement : numpy.ndarray
        (n, 3) or (n,) skin displacement (mm).
    out_dir : str or Path
        Folder for the PNGs (created).
    size : tuple of int
        Picture size in pixels.
    bounds : numpy.ndarray, optional
        (6,) box framing every picture (mm; default: both meshes).
    moved_mm : float
        Displacement above which the pre-operative skin is overlaid (mm).
    clim : tuple of float, optional
        Colour range of the displacement pictures (mm; default 0 to the maximum).
    scene : Scene, optional
        Draw in this scene (cleared first) instead of a new window.
    drawn : dict of str to Path, optional
        Pictures of this set drawn already in ``scene`` (:func:`render_pre_views`, with the
        same ``bounds`` and back-face rule): not drawn again, their paths returned.

    Returns
    -------
    dict of str to Path
        Pictures by name, e.g. ``pre_front``, ``superimposed_profile`` (in the order
        drawn without ``drawn``).
    """
    out = Path(out_dir)
    if scene is None or not scene.in_memory:
        out.mkdir(parents=True, exist_ok=True)
    box = mesh_bounds(skin_pre, skin_post) if bounds is None else np.asarray(bounds, dtype=np.float64)
    mag = _magnitude(displacement)
    moved = Mesh(skin_pre.vertices, skin_pre.faces[(mag[skin_pre.faces] > moved_mm).any(axis=1)])
    pics: dict[str, Path] = {}
    with scene_for(scene, size) as sc:
        # the opaque skin, a closed surface, is drawn without its back faces (never seen);
        # the translucent overlay with them
        cull = closed_outward(skin_pre) and closed_outward(skin_post)
        pre = sc.add_mesh(skin_pre, color=SKIN_RGB, specular=0.2, cull_back=cull)
        post = sc.add_mesh(skin_post, color=SKIN_RGB, specular=0.2, cull_back=cull)
        overlay = [sc.add_mesh(moved, color=PRE_RGB, opacity=0.45)] if moved.n_faces else []
        colour = sc.add_mesh(skin_post, scalars=mag, clim=_colour_range(mag, clim), scalar_bar=DISPLACEMENT_TITLE,
                             cull_back=cull)
        shown = {"pre": [pre], "post": [post], "superimposed": [post] + overlay, "displacement": [colour]}
        for view in VIEWS:
            sc.look_at(box, view)
            for name, actors in shown.items():
                if drawn and f"{name}_{view}" in drawn:
                    pics[f"{name}_{view}"] = drawn[f"{name}_{view}"]
                    continue
                sc.show_only(actors)
                pics[f"{name}_{view}"] = sc.save(out / f"{name}_{view}.png")
    return pics


def render_pre_views(skin_pre: Mesh, out_dir: str | Path, *, bounds: np.ndarray, cull: bool,
                     size: tuple[int, int] = (800, 800), scene: Scene | None = None) -> dict[str, Path]:
    """The pre-operative pictures of :func:`render_result_views` (``pre_front``,
    ``pre_profile``), drawn before the prediction exists (the same pixels: the pre-operative
    skin alone, framed by ``bounds``).

    Parameters
    ----------
    skin_pre : Mesh
        The skin before (mm).
    out_dir : str or Path
        Folder for the PNGs.
    bounds : numpy.ndarray
        (6,) box framing every picture (mm), as :func:`render_result_views` will be given.
    cull : bool
        Draw the skin without its back faces: what :func:`render_result_views` decides
        (both skins closed and outward).
    size : tuple of int
        Picture size in pixels.
    scene : Scene, optional
        Draw in this scene (cleared first) instead of a new window.

    Returns
    -------
    dict of str to Path
        Pictures by name.
    """
    out = Path(out_dir)
    if scene is None or not scene.in_memory:
        out.mkdir(parents=True, exist_ok=True)
    box = np.asarray(bounds, dtype=np.float64)
    pics: dict[str, Path] = {}
    with scene_for(scene, size) as sc:
        pre = sc.add_mesh(skin_pre, color=SKIN_RGB, specular=0.2, cull_back=bool(cull))
        for view in VIEWS:
            sc.look_at(box, view)
            sc.show_only([pre])
            pics[f"pre_{view}"] = sc.save(out / f"pre_{view}.png")
    return pics
