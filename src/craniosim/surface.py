"""Triangle surfaces: the :class:`Mesh` type, contouring, decimation, smoothing, quality.

Meshes are V/F arrays (libigl style): ``vertices`` (n, 3) float64 in LPS millimetres
(the patient frame of the CT, as ITK/DICOM and 3D Slicer's LPS files) and ``faces``
(m, 3) int64, counter-clockwise seen from outside (outward normals).

Pipeline (:func:`extract_surfaces`): :func:`contour_index` (VTK flying edges on the mask
cropped to its bounding box) -> :func:`largest_component` -> :func:`decimate`
(fast-simplification quadric decimation) -> :func:`repair` (closed manifold) ->
:func:`smooth` (VTK windowed sinc, non-shrinking); :func:`mesh_quality` reports
the result. All of it runs in the volume's :class:`IndexFrame` (the voxel grid in mm,
axes toward +x, +y, +z), which rounding-level changes of the CT's direction, spacing or
origin cannot change; the result is mapped to LPS last. :func:`save_mesh` writes
.stl/.ply/.obj/.vtp/.vtk. VTK is used directly (no pyvista) on these paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import (  # noqa: F401 - Mesh and the mesh helpers are re-exported for API compatibility
    Mesh,
    empty_mesh,
    face_components,
    face_normals,
    largest_component,
    remove_unused_vertices,
    signed_volume,
    submesh,
    unique_edges,
    vertex_labels,
    vertex_normals,
)
from .segment import PIECE_MANDIBLE, PIECE_NAMES, PIECE_SKULL, bounding_box, fill_holes_slices, z_axis


@dataclass(eq=False)
class Surfaces:
    """The skin surface and the bone surface of one head, with bone pieces.

    ``bone`` holds every bone piece; ``bone_piece`` labels each bone face with
    ``segment.PIECE_SKULL`` or ``segment.PIECE_MANDIBLE``.
    """

    skin: Mesh
    bone: Mesh
    bone_piece: np.ndarray
    info: dict = field(default_factory=dict)

    def piece(self, piece: int) -> Mesh:
        """The bone faces of one piece as a mesh.

        Parameters
        ----------
        piece : int
            ``PIECE_SKULL`` or ``PIECE_MANDIBLE``.

        Returns
        -------
        Mesh
        """
        return submesh(self.bone, np.asarray(self.bone_piece) == piece)


# ---------------------------------------------------------------------------
# Contouring
# ---------------------------------------------------------------------------


def contour(mask: np.ndarray, volume, level: float = 0.5) -> Mesh:
    """Iso-surface of a [k, j, i] mask (bool or float) at ``level``, in LPS mm.

    The mask is cropped to its bounding box and padded with one empty voxel, so
    the surface is closed even where the mask touches the volume border. VTK's
    flying edges contours the crop; vertices are mapped with the
    volume's spacing, direction and origin, and faces are ordered so normals
    point out of the mask (also for direction matrices with a negative
    determinant). Returns an empty mesh for an empty mask.

    Parameters
    ----------
    mask : numpy.ndarray
        [k, j, i] mask of the volume's shape.
    volume : Volume
        The volume giving the voxel-to-LPS mapping.
    level : float, optional
        Iso-value.

    Returns
    -------
    Mesh
        The surface, LPS mm.
    """
    mask = np.asarray(mask)
    if mask.shape != tuple(volume.hu.shape):
        from .errors import InputError

        raise InputError(f"contour: mask shape {mask.shape} differs from volume shape {volume.hu.shape}")
    inside = mask if mask.dtype == bool else mask > level
    box = bounding_box(inside, pad=1)
    if box is None:
        return empty_mesh()
    return contour_box(mask[box], tuple(s.start for s in box), volume, level)


def contour_box(sub: np.ndarray, start_kji, volume, level: float = 0.5, step: int = 1) -> Mesh:
    """Iso-surface of a cropped mask (see :func:`contour`).

    Parameters
    ----------
    sub : numpy.ndarray
        The crop of a [k, j, i] mask (bool or float).
    start_kji : sequence of int
        Voxel (k, j, i) of ``volume`` that is ``sub[0, 0, 0]``.
    volume : Volume
        The CT the mask belongs to (spacing, origin, direction).
    level : float
        Iso-value for a float mask.
    step : int
        With ``step > 1`` the mask is first averaged over step³ blocks (a partial-volume
        image on a coarser grid, about step² times fewer triangles; fast-simplification
        decimates such smooth contours less reliably than full-resolution binary ones).

    Returns
    -------
    Mesh
        The surface in LPS mm, outward faces; empty for an empty mask.

    Examples
    --------
    >>> from craniosim.volume import Volume
    >>> vol = Volume(np.zeros((8, 8, 8)), [1, 1, 1], [0, 0, 0], np.eye(3))
    >>> box = np.zeros((4, 4, 4), dtype=bool); box[1:3, 1:3, 1:3] = True
    >>> contour_box(box, (2, 2, 2), vol).n_faces > 0
    True
    """
    ijk, faces = contour_index(sub, start_kji, level, step)
    if faces.shape[0] == 0:
        return empty_mesh()
    m = volume.direction * volume.spacing[None, :]  # index (i, j, k) -> LPS, as Volume.index_to_lps
    vertices = np.dot(ijk, m.T) + volume.origin
    # flying edges orients triangles outward (towards decreasing values) in index
    # space; a left-handed index-to-LPS map mirrors the mesh and reverses winding
    if np.linalg.det(volume.direction) < 0:
        faces = faces[:, ::-1].copy()
    return Mesh(vertices, faces)


def contour_index(sub: np.ndarray, start_kji, level: float = 0.5, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Iso-surface of a cropped [k, j, i] array in voxel index coordinates (VTK flying edges).

    Parameters
    ----------
    sub : numpy.ndarray
        The crop (bool or float); padded here with one outside voxel, so the surface closes.
    start_kji : sequence of int
        Index (k, j, i) of ``sub[0, 0, 0]`` in the whole array.
    level : float
        Iso-value (0.5 for a bool mask).
    step : int
        Block-average over step³ voxels first (see :func:`contour_box`).

    Returns
    -------
    tuple of numpy.ndarray
        (n, 3) float64 vertices as continuous (i, j, k) indices of the whole array, and
        (m, 3) int64 faces, outward (toward lower values) in index space.

    Examples
    --------
    >>> cube = np.zeros((3, 3, 3), dtype=bool); cube[1, 1, 1] = True
    >>> ijk, faces = contour_index(cube, (10, 0, 0))
    >>> faces.shape[1], float(ijk[:, 2].min()), float(ijk[:, 2].max())
    (3, 10.5, 11.5)
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

    step = max(int(step), 1)
    if step > 1:
        m = sub.astype(np.float32) if sub.dtype != bool else sub.view(np.uint8)
        pad = [(0, (-n) % step) for n in m.shape]
        m = np.pad(m, pad, mode="constant", constant_values=0)
        nk, nj, ni = (n // step for n in m.shape)
        sub = m.reshape(nk, step, nj, step, ni, step).mean(axis=(1, 3, 5), dtype=np.float32)
        # block means are multiples of 1/step³: a level exactly on one of them puts
        # vertices on grid points (zero-area triangles, which stall decimation)
        level = float(level) - 0.01 / step**3
    if sub.dtype == bool:
        sub, outside = sub.view(np.uint8), 0
    else:
        if sub.dtype not in (np.float32, np.float64):
            sub = sub.astype(np.float32)
        outside = min(float(level) - 1.0, float(np.min(sub)))  # pad below the level
    sub = np.ascontiguousarray(np.pad(sub, 1, mode="constant", constant_values=outside))
    nk, nj, ni = sub.shape
    image = vtkImageData()
    image.SetDimensions(ni, nj, nk)  # unit spacing: points are indices
    values = numpy_to_vtk(sub.ravel(), deep=False)  # ``sub`` outlives the filter
    values.SetName("m")
    image.GetPointData().SetScalars(values)
    edges = vtkFlyingEdges3D()
    edges.SetInputData(image)
    edges.SetValue(0, float(level))
    edges.ComputeNormalsOff()
    edges.ComputeGradientsOff()
    edges.ComputeScalarsOff()
    edges.Update()
    surf = edges.GetOutput()
    if surf.GetNumberOfPoints() == 0 or surf.GetNumberOfPolys() == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    polys = surf.GetPolys()
    faces = vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64).reshape(-1, 3)  # flying edges: triangles
    # grid point p (i, j, k order) -> voxel index: step * (p - 1) + (step - 1) / 2 + start
    start_ijk = np.asarray(start_kji, dtype=np.float64)[::-1]
    ijk = (vtk_to_numpy(surf.GetPoints().GetData()).astype(np.float64) - 1.0) * step + (step - 1) / 2.0 + start_ijk
    return ijk, faces


@dataclass(frozen=True)
class IndexFrame:
    """A volume's voxel grid as a frame for building surfaces that rounding cannot change.

    Decimation and smoothing amplify the last bits of their input into a different choice
    of edges, so two readings of one CT whose direction cosines, spacing or origin differ
    by rounding (1.0 against 0.9999999999999999, as DICOM and NRRD readers give) would get
    surfaces millimetres apart. The surfaces are therefore built in this frame and mapped
    to LPS only at the end: the voxel grid with its axes reordered and flipped to point
    along +x, +y, +z of LPS (each index axis goes to the patient axis it is most aligned
    with), scaled by the spacing rounded to 6 significant digits (NIfTI stores spacing as
    float32: 0.8 reads as 0.800000012 there, 0.8 from DICOM). Its coordinates do not
    depend on the origin or the direction cosines, nor on rounding-level changes of the
    spacing; a head stored head-first or feet-first, or with rows and columns flipped,
    gives the same frame and the same surface.

    The frame's origin is the LPS position of its first voxel rounded to 0.1 µm, so that
    for a volume whose direction is exactly the identity, whose spacing has at most 6
    significant digits and whose origin sits on that grid (the phantom, most NIfTI and
    NRRD files) the frame is the LPS frame itself, to the last bit.

    Attributes
    ----------
    axes : tuple of int
        The index axis (0 i, 1 j, 2 k) along frame x, y, z.
    flip : tuple of bool
        Whether that index axis runs against the frame axis.
    counts : tuple of int
        Voxels along frame x, y, z.
    spacing : numpy.ndarray
        (3,) rounded voxel size along frame x, y, z (mm).
    corner : numpy.ndarray
        (3,) frame coordinates of the first voxel (mm, its rounded LPS position).
    matrix, offset : numpy.ndarray
        (3, 3) and (3,): frame point ``q`` (mm) -> LPS ``matrix @ q + offset``.
    """

    axes: tuple[int, int, int]
    flip: tuple[bool, bool, bool]
    counts: tuple[int, int, int]
    spacing: np.ndarray
    corner: np.ndarray
    matrix: np.ndarray
    offset: np.ndarray

    def points(self, u: np.ndarray) -> np.ndarray:
        """Frame coordinates (mm) of continuous frame indices (x, y, z order).

        Parameters
        ----------
        u : numpy.ndarray
            (..., 3) frame indices.

        Returns
        -------
        numpy.ndarray
            (..., 3) frame coordinates, mm.
        """
        return u * self.spacing + self.corner

    def crop(self, sub: np.ndarray, start_kji) -> tuple[np.ndarray, tuple[int, int, int]]:
        """A crop of a [k, j, i] volume array as a crop of the frame's [z, y, x] array.

        Parameters
        ----------
        sub : numpy.ndarray
            The crop of an array indexed like ``Volume.hu``.
        start_kji : sequence of int
            Index (k, j, i) of ``sub[0, 0, 0]``.

        Returns
        -------
        tuple
            The crop reordered (a view) and the frame index (z, y, x) of its first voxel.
        """
        # frame array axis 0 is frame z; the volume array axis of index axis c is 2 - c
        out = np.transpose(sub, tuple(2 - self.axes[a] for a in (2, 1, 0)))
        start = []
        for a in (2, 1, 0):
            c = self.axes[a]
            lo, n = int(start_kji[2 - c]), sub.shape[2 - c]
            if self.flip[a]:
                out = np.flip(out, axis=2 - a)
                lo = self.counts[a] - (lo + n)
            start.append(lo)
        return out, tuple(start)  # type: ignore[return-value]

    def to_lps(self, mesh: Mesh) -> Mesh:
        """A frame mesh in LPS mm (faces reversed where the map mirrors).

        Parameters
        ----------
        mesh : Mesh
            Vertices in frame mm.

        Returns
        -------
        Mesh
        """
        faces = mesh.faces if np.linalg.det(self.matrix) > 0 else mesh.faces[:, ::-1].copy()
        return Mesh(np.dot(mesh.vertices, self.matrix.T) + self.offset, faces)


def _round_sig(x: float, digits: int = 6) -> float:
    return float(f"{float(x):.{digits}g}")


def index_frame(volume) -> IndexFrame:
    """The rounding-proof surface frame of a volume (see :class:`IndexFrame`).

    Parameters
    ----------
    volume : Volume
        The CT.

    Returns
    -------
    IndexFrame

    Examples
    --------
    >>> from craniosim.volume import Volume
    >>> v = Volume(np.zeros((4, 5, 6)), [0.5, 0.5, 2.0], [10, 20, 30], np.diag([1.0, 1.0, -1.0]))
    >>> f = index_frame(v)
    >>> f.axes, f.flip, f.counts
    ((0, 1, 2), (False, False, True), (6, 5, 4))
    >>> q = f.points(np.zeros((1, 3)))
    >>> (f.to_lps(Mesh(q, np.zeros((0, 3), int))).vertices - v.index_to_lps([[0, 0, 3]])).tolist()
    [[0.0, 0.0, 0.0]]
    """
    d = np.asarray(volume.direction, dtype=np.float64)
    spacing = np.asarray(volume.spacing, dtype=np.float64)
    n_ijk = volume.shape_ijk
    dominant = np.argmax(np.abs(d), axis=0)  # the LPS axis of each index axis
    if sorted(dominant.tolist()) != [0, 1, 2]:  # not a permutation (a degenerate matrix)
        dominant = np.arange(3)
    axes = tuple(int(np.flatnonzero(dominant == a)[0]) for a in range(3))
    flip = tuple(bool(d[a, c] < 0) for a, c in enumerate(axes))
    counts = tuple(int(n_ijk[c]) for c in axes)
    step = np.array([_round_sig(spacing[c]) for c in axes])
    # frame index u (x, y, z) -> volume index: ijk = p @ u + b
    p = np.zeros((3, 3))
    b = np.zeros(3)
    for a, c in enumerate(axes):
        p[c, a] = -1.0 if flip[a] else 1.0
        b[c] = counts[a] - 1 if flip[a] else 0.0
    m = d * spacing[None, :]
    first = np.asarray(volume.origin, dtype=np.float64) + m @ b  # LPS of frame voxel (0, 0, 0)
    corner = np.round(first, 4)
    matrix = m @ p @ np.diag(1.0 / step)
    # LPS = first + matrix @ (q - corner)
    return IndexFrame(axes, flip, counts, step, corner, matrix, first - matrix @ corner)


# ---------------------------------------------------------------------------
# Conversion and I/O
# ---------------------------------------------------------------------------


def vtk_polydata(mesh: Mesh, point_data: dict[str, np.ndarray] | None = None, *, normals: bool = False):
    """A ``vtkPolyData`` of a mesh, built with VTK alone (no pyvista).

    Parameters
    ----------
    mesh : Mesh
        The mesh.
    point_data : dict of str to numpy.ndarray, optional
        Per-vertex arrays to attach (copied).
    normals : bool
        Attach unit vertex normals (:func:`craniosim.geometry.vertex_normals`) as the
        point normals, for smooth shading.

    Returns
    -------
    vtkPolyData
        Points (float64) and triangles (one cell per face).

    Raises
    ------
    InputError
        For point data of the wrong length.

    Examples
    --------
    >>> vtk_polydata(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])).GetNumberOfCells()
    1
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    poly = vtkPolyData()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(mesh.vertices, dtype=np.float64), deep=True))
    poly.SetPoints(points)
    n = mesh.n_faces
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * n + 1, 3, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(mesh.faces, dtype=np.int64).ravel(), deep=True))
    poly.SetPolys(cells)
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if values.shape[0] != mesh.n_vertices:
            from .errors import InputError

            raise InputError(f"point data '{name}' has {values.shape[0]} values for {mesh.n_vertices} vertices")
        arr = numpy_to_vtk(np.ascontiguousarray(values), deep=True)
        arr.SetName(name)
        poly.GetPointData().AddArray(arr)
    if normals:
        arr = numpy_to_vtk(np.ascontiguousarray(vertex_normals(mesh)), deep=True)
        arr.SetName("Normals")
        poly.GetPointData().SetNormals(arr)
    return poly


def distance_to_surface(points: np.ndarray, mesh: Mesh) -> np.ndarray:
    """Distance from points to the nearest point of a triangle surface (VTK's implicit distance).

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) points (mm).
    mesh : Mesh
        The surface (mm).

    Returns
    -------
    numpy.ndarray
        (n,) unsigned distances (mm).

    Examples
    --------
    >>> tri = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> distance_to_surface(np.array([[0.2, 0.2, 1.0], [2.0, 0.0, 0.0]]), tri).tolist()
    [1.0, 1.0]
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkDoubleArray
    from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance

    implicit = vtkImplicitPolyDataDistance()
    implicit.SetInput(vtk_polydata(mesh))
    out = vtkDoubleArray()
    implicit.FunctionValue(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3), deep=True), out)
    return np.abs(vtk_to_numpy(out).astype(np.float64))


def to_pyvista(mesh: Mesh, point_data: dict[str, np.ndarray] | None = None):
    """A ``pyvista.PolyData`` of a mesh.

    Parameters
    ----------
    mesh : Mesh
        The mesh.
    point_data : dict of str to numpy.ndarray, optional
        Per-vertex arrays to attach.

    Returns
    -------
    pyvista.PolyData

    Raises
    ------
    InputError
        For point data of the wrong length.

    Examples
    --------
    >>> to_pyvista(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])).n_cells
    1
    """
    import pyvista as pv

    poly = pv.wrap(vtk_polydata(mesh))
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if values.shape[0] != mesh.n_vertices:
            from .errors import InputError

            raise InputError(f"point data '{name}' has {values.shape[0]} values for {mesh.n_vertices} vertices")
        poly.point_data[name] = values
    return poly


def from_pyvista(poly) -> Mesh:
    """A :class:`Mesh` from a ``pyvista.PolyData`` (polygons are triangulated).

    Parameters
    ----------
    poly : pyvista.PolyData
        The surface.

    Returns
    -------
    Mesh

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> from_pyvista(to_pyvista(m)).faces.tolist()
    [[0, 1, 2]]
    """
    if poly.n_cells and not poly.is_all_triangles:
        poly = poly.triangulate()
    faces = np.asarray(poly.faces).reshape(-1, 4)[:, 1:] if poly.n_cells else np.zeros((0, 3))
    return Mesh(np.asarray(poly.points, dtype=np.float64), faces)


MESH_SUFFIXES = (".stl", ".ply", ".obj", ".vtp", ".vtk")


def save_mesh(mesh: Mesh, path, point_data: dict[str, np.ndarray] | None = None) -> None:
    """Write a mesh; the format follows the suffix (.stl, .ply, .obj, .vtp, .vtk).

    Coordinates are LPS millimetres (as in the CT). STL is binary float32; the others keep
    float64 where the format allows.

    Parameters
    ----------
    mesh : Mesh
        The mesh (mm).
    path : str or Path
        The file; its suffix picks the format.
    point_data : dict of str to numpy.ndarray, optional
        Per-vertex arrays, kept in .vtp and .vtk and written as extra vertex properties in
        .ply (an entry named ``rgb`` as uint8 colours); .stl and .obj store geometry only.

    Raises
    ------
    InputError
        For an unknown suffix or a file that cannot be written.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tri.ply"
    >>> save_mesh(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]), path)
    >>> read_mesh(path).n_faces
    1
    """
    from pathlib import Path

    from .errors import InputError

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unknown mesh format '{suffix}' (use one of {', '.join(MESH_SUFFIXES)})")
    if suffix == ".ply":
        _write_ply(mesh, path, point_data)
        return
    data = point_data if suffix in (".vtp", ".vtk") else None
    poly = vtk_polydata(mesh, data)
    if data:
        poly.GetPointData().SetActiveScalars(next(iter(data)))
    write_vtk(poly, path)


def write_vtk(data, path) -> None:
    """Write a VTK data set with VTK's own writer for the suffix.

    Parameters
    ----------
    data : vtkPolyData or vtkUnstructuredGrid
        The data set (.vtu: an unstructured grid; else poly data).
    path : str or Path
        The file: XML ``.vtp`` / ``.vtu`` (binary, zlib-compressed, as pyvista writes them),
        legacy ``.vtk`` and ``.stl`` (binary), ``.obj`` (text).

    Raises
    ------
    InputError
        When the file cannot be written.
    """
    from pathlib import Path

    from .errors import InputError

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".vtp", ".vtu"):
        if suffix == ".vtp":
            from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter as writer_type
        else:
            from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter as writer_type
        writer = writer_type()
        writer.SetDataModeToBinary()
        writer.SetCompressorTypeToZLib()
    elif suffix == ".stl":
        from vtkmodules.vtkIOGeometry import vtkSTLWriter

        writer = vtkSTLWriter()
        writer.SetFileTypeToBinary()
    elif suffix == ".obj":
        from vtkmodules.vtkIOGeometry import vtkOBJWriter

        writer = vtkOBJWriter()
    else:
        from vtkmodules.vtkIOLegacy import vtkDataSetWriter

        writer = vtkDataSetWriter()
        writer.SetFileTypeToBinary()
    writer.SetInputData(data)
    writer.SetFileName(str(path))
    if writer.Write() != 1 or not path.is_file():
        raise InputError(f"{path}: cannot write the file")


def _write_ply(mesh: Mesh, path, point_data: dict[str, np.ndarray] | None) -> None:
    """Binary little-endian PLY with float64 vertices, optional per-vertex scalar
    properties (float32) and uint8 colours (a point_data entry named ``rgb``)."""
    from .errors import InputError

    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    columns: list[tuple[str, np.ndarray]] = []
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if values.shape[0] != mesh.n_vertices:
            raise InputError(f"point data '{name}' has {values.shape[0]} values for {mesh.n_vertices} vertices")
        if name == "rgb":
            for c, channel in enumerate(("red", "green", "blue")):
                fields.append((channel, "u1"))
                columns.append((channel, values[:, c].astype(np.uint8)))
        elif values.ndim == 1:
            fields.append((name, "<f4"))
            columns.append((name, values.astype(np.float32)))
        else:
            for c in range(values.shape[1]):
                key = f"{name}_{c}"
                fields.append((key, "<f4"))
                columns.append((key, values[:, c].astype(np.float32)))
    vert = np.empty(mesh.n_vertices, dtype=fields)
    vert["x"], vert["y"], vert["z"] = mesh.vertices.T
    for key, col in columns:
        vert[key] = col
    face = np.empty(mesh.n_faces, dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face["n"] = 3
    face["v"] = mesh.faces
    ply_type = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment craniosim mesh, LPS millimetres",
              f"element vertex {mesh.n_vertices}"]
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header"]
    try:
        with open(path, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vert.tobytes())
            fh.write(face.tobytes())
    except OSError as exc:  # pragma: no cover
        raise InputError(f"{path}: cannot write mesh ({exc})") from None


def read_mesh(path) -> Mesh:
    """Read a mesh file (any format VTK reads, as written by :func:`save_mesh`).

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    Mesh

    Raises
    ------
    InputError
        For a missing or unreadable file.

    Examples
    --------
    >>> read_mesh("no_such_mesh.stl")
    Traceback (most recent call last):
    ...
    craniosim.errors.InputError: no_such_mesh.stl: mesh file not found
    """
    from pathlib import Path

    import pyvista as pv

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    try:
        poly = pv.read(str(path))
    except Exception as exc:  # VTK readers raise various types
        raise InputError(f"{path}: cannot read mesh ({exc})") from None
    if not isinstance(poly, pv.PolyData):
        poly = poly.extract_surface()
    return from_pyvista(poly)


# ---------------------------------------------------------------------------
# Mesh operations
# ---------------------------------------------------------------------------


def decimate(mesh: Mesh, target_faces: int | None) -> Mesh:
    """Quadric-error decimation (fast-simplification) to about ``target_faces`` triangles.

    Parameters
    ----------
    mesh : Mesh
        The surface.
    target_faces : int or None
        Triangles wanted; 0, None or a target at least the current count return the mesh.

    Returns
    -------
    Mesh
        Faces that collapsed to a line dropped, unused vertices removed.

    Examples
    --------
    >>> import pyvista as pv
    >>> sphere = from_pyvista(pv.Sphere(theta_resolution=40, phi_resolution=40))
    >>> decimate(sphere, 500).n_faces <= 520
    True
    """
    import fast_simplification

    if not target_faces or target_faces >= mesh.n_faces or mesh.n_faces == 0:
        return mesh
    v, f = fast_simplification.simplify(mesh.vertices, mesh.faces.astype(np.int32),
                                        target_count=int(target_faces), agg=7.0)
    out = Mesh(v, f)
    # drop faces that collapsed to a line or repeat a vertex
    bad = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if bad.any():
        out = submesh(out, ~bad)
    return remove_unused_vertices(out)


def smooth(mesh: Mesh, iterations: int = 20, pass_band: float = 0.1) -> Mesh:
    """Non-shrinking smoothing: VTK's windowed-sinc filter (Taubin's, as pyvista's ``smooth_taubin``).

    Parameters
    ----------
    mesh : Mesh
        The surface.
    iterations : int
        Filter iterations (0 returns the mesh).
    pass_band : float
        Pass band; smaller smooths more.

    Returns
    -------
    Mesh
        Same faces, moved vertices (mm).

    Examples
    --------
    >>> import pyvista as pv
    >>> sphere = from_pyvista(pv.Sphere())
    >>> smooth(sphere, 10).faces.shape == sphere.faces.shape
    True
    """
    if not iterations or mesh.n_faces == 0:
        return mesh
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkFiltersCore import vtkWindowedSincPolyDataFilter

    sinc = vtkWindowedSincPolyDataFilter()
    sinc.SetInputData(vtk_polydata(mesh))
    sinc.SetNumberOfIterations(int(iterations))
    sinc.SetPassBand(float(pass_band))
    sinc.SetFeatureAngle(45.0)
    sinc.SetEdgeAngle(15.0)
    sinc.BoundarySmoothingOff()
    sinc.FeatureEdgeSmoothingOff()
    sinc.NonManifoldSmoothingOn()
    sinc.NormalizeCoordinatesOn()
    sinc.Update()
    return Mesh(vtk_to_numpy(sinc.GetOutput().GetPoints().GetData()).astype(np.float64), mesh.faces)


def mesh_quality(mesh: Mesh) -> dict:
    """Mesh statistics.

    Parameters
    ----------
    mesh : Mesh
        The surface.

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``components``, ``boundary_edges`` (used by one face),
        ``non_manifold_edges`` (used by more than two), ``closed`` (neither, and not empty),
        ``euler`` characteristic, ``area_mm2``, ``volume_mm3`` (signed, > 0 when normals
        point outward), ``degenerate_faces`` (zero area), ``min_angle_deg`` and
        ``angle_p01_deg`` (1st percentile of the triangle angles).

    Examples
    --------
    >>> import pyvista as pv
    >>> q = mesh_quality(from_pyvista(pv.Sphere()))
    >>> q["closed"], q["euler"]
    (True, 2)
    """
    out = {"vertices": mesh.n_vertices, "faces": mesh.n_faces}
    if mesh.n_faces == 0:
        out.update(components=0, boundary_edges=0, non_manifold_edges=0, closed=False, euler=0,
                   area_mm2=0.0, volume_mm3=0.0, degenerate_faces=0, min_angle_deg=0.0,
                   angle_p01_deg=0.0)
        return out
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[mesh.faces.ravel()] = True
    edges, counts = unique_edges(mesh.faces, mesh.n_vertices, return_counts=True)
    n_comp, _ = face_components(mesh)
    fn = face_normals(mesh, unit=False)
    area = 0.5 * np.linalg.norm(fn, axis=1)
    v = mesh.vertices[mesh.faces]
    angles = []
    for c in range(3):
        a = v[:, (c + 1) % 3] - v[:, c]
        b = v[:, (c + 2) % 3] - v[:, c]
        cosang = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        angles.append(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
    angles = np.concatenate(angles)
    boundary = int(np.count_nonzero(counts == 1))
    non_manifold = int(np.count_nonzero(counts > 2))
    out.update(
        components=n_comp,
        boundary_edges=boundary,
        non_manifold_edges=non_manifold,
        closed=bool(boundary == 0 and non_manifold == 0),
        euler=int(used.sum() - edges.shape[0] + mesh.n_faces),
        area_mm2=float(area.sum()),
        volume_mm3=signed_volume(mesh),
        degenerate_faces=int(np.count_nonzero(area <= 1e-12)),
        min_angle_deg=float(angles.min()),
        angle_p01_deg=float(np.percentile(angles, 1)),
    )
    return out


def remove_duplicate_faces(mesh: Mesh) -> Mesh:
    """Drop degenerate faces and every copy of faces that occur more than once.

    Parameters
    ----------
    mesh : Mesh
        The surface.

    Returns
    -------
    Mesh
        Without faces that repeat a vertex or share all three vertices with another face
        (zero-thickness double sheets).

    Examples
    --------
    >>> remove_duplicate_faces(Mesh(np.eye(3), [[0, 1, 2], [2, 1, 0], [0, 0, 1]])).n_faces
    0
    """
    f = mesh.faces
    if f.shape[0] == 0:
        return mesh
    good = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    fs = np.sort(f, axis=1)
    _, inverse, counts = np.unique(fs, axis=0, return_inverse=True, return_counts=True)
    good &= counts[inverse.ravel()] == 1
    return submesh(mesh, good) if not good.all() else mesh


def fill_holes(mesh: Mesh) -> Mesh:
    """Close every boundary loop with a fan of triangles around its centroid.

    Parameters
    ----------
    mesh : Mesh
        The surface.

    Returns
    -------
    Mesh
        The fans oriented like the surrounding faces; one new vertex per hole.

    Examples
    --------
    >>> fill_holes(Mesh(np.eye(3), [[0, 1, 2]])).n_faces
    4
    """
    f = mesh.faces
    if f.shape[0] == 0:
        return mesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    boundary = _boundary_half_edges(mesh)
    if boundary.shape[0] == 0:
        return mesh
    verts_b = np.unique(boundary)
    local = np.searchsorted(verts_b, boundary)
    g = coo_matrix((np.ones(local.shape[0]), (local[:, 0], local[:, 1])),
                   shape=(verts_b.size, verts_b.size))
    n_loops, loop_of = connected_components(g, directed=False)
    centre = np.zeros((n_loops, 3))
    counts = np.bincount(loop_of, minlength=n_loops).astype(np.float64)
    for c in range(3):
        centre[:, c] = np.bincount(loop_of, weights=mesh.vertices[verts_b, c], minlength=n_loops) / counts
    centre_index = mesh.n_vertices + loop_of[local[:, 0]]
    new_faces = np.stack([boundary[:, 1], boundary[:, 0], centre_index], axis=1)
    return Mesh(np.vstack([mesh.vertices, centre]), np.vstack([f, new_faces]))


def repair(mesh: Mesh) -> Mesh:
    """Make a decimated surface a closed manifold.

    Drops degenerate and duplicated faces and the faces around non-manifold edges (a few
    passes), keeps the largest component, opens pinched boundary vertices and closes the
    remaining holes (:func:`fill_holes`).

    Parameters
    ----------
    mesh : Mesh
        The surface.

    Returns
    -------
    Mesh

    Examples
    --------
    >>> import pyvista as pv
    >>> mesh_quality(repair(from_pyvista(pv.Sphere())))["closed"]
    True
    """
    for _ in range(4):
        mesh = remove_duplicate_faces(mesh)
        if mesh.n_faces == 0:
            return mesh
        f = mesh.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        e.sort(axis=1)
        key = e[:, 0] * np.int64(mesh.n_vertices) + e[:, 1]
        uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        bad_edge = counts[inverse.ravel()] > 2
        if not bad_edge.any():
            break
        bad_face = bad_edge.reshape(3, -1).any(axis=0)
        mesh = submesh(mesh, ~bad_face)
    mesh = largest_component(mesh)
    # open up pinched boundary vertices (two holes touching at a vertex) so every
    # hole is a simple loop that a fan closes without new non-manifold edges
    for _ in range(10):
        boundary = _boundary_half_edges(mesh)
        if boundary.shape[0] == 0:
            return mesh
        pinch = np.bincount(boundary[:, 0], minlength=mesh.n_vertices) > 1
        if not pinch.any():
            break
        mesh = largest_component(submesh(mesh, ~pinch[mesh.faces].any(axis=1)))
    return fill_holes(mesh)


def decimate_clean(mesh: Mesh, target_faces: int | None) -> Mesh:
    """:func:`decimate` then :func:`repair`, landing within a few % of the target.

    Decimates to 10 % above the target, repairs (which drops some faces), then decimates
    the repaired mesh to the target and repairs again.

    Parameters
    ----------
    mesh : Mesh
        The surface.
    target_faces : int or None
        Triangles wanted (0 or None: repair only).

    Returns
    -------
    Mesh
        A closed manifold.

    Examples
    --------
    >>> import pyvista as pv
    >>> out = decimate_clean(from_pyvista(pv.Sphere(theta_resolution=60, phi_resolution=60)), 1000)
    >>> mesh_quality(out)["closed"], abs(out.n_faces - 1000) < 100
    (True, True)
    """
    if not target_faces or target_faces >= mesh.n_faces:
        return repair(mesh)
    out = repair(decimate(mesh, int(round(1.1 * target_faces))))
    if out.n_faces > 1.01 * target_faces:
        out = repair(decimate(out, int(target_faces)))
    return out


def _boundary_half_edges(mesh: Mesh) -> np.ndarray:
    """Directed edges (a, b) of faces whose reverse (b, a) is in no face."""
    f = mesh.faces
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = np.int64(mesh.n_vertices)
    return he[~np.isin(he[:, 0] * n + he[:, 1], he[:, 1] * n + he[:, 0])]


# ---------------------------------------------------------------------------
# The skin and bone surfaces of a segmentation
# ---------------------------------------------------------------------------


#: The libraries that contouring, decimation, repair and smoothing use: imported before
#: a child is forked, so that it imports nothing.
SURFACE_LIBRARIES = ("fast_simplification", "scipy.sparse.csgraph", "vtkmodules.vtkCommonDataModel",
                     "vtkmodules.vtkFiltersCore", "vtkmodules.util.numpy_support")

#: Seconds :func:`extract_surfaces` waits at most, once the skull's child is started (the skin's
#: child was still at work), for the skin's child to end before it finishes the mandible.
SKIN_WAIT_S = 1.0

#: Contours with at most this many triangles are also smoothed before decimation:
#: cheap, and it removes the voxel staircase of coarse scans.
PRESMOOTH_MAX_FACES = 200_000


def _presmooth(mesh: Mesh, iterations: int) -> Mesh:
    return smooth(mesh, iterations) if mesh.n_faces <= PRESMOOTH_MAX_FACES else mesh


def _frame_contour(mask_sub: np.ndarray, start_kji, frame: IndexFrame, step: int = 1) -> Mesh:
    """The largest component of a cropped mask's iso-surface, in frame mm (``step``: see
    :func:`contour_index`)."""
    sub, start = frame.crop(mask_sub, start_kji)
    u, faces = contour_index(sub, start, step=step)
    return largest_component(Mesh(frame.points(u), faces))


def _finish(mesh: Mesh, frame: IndexFrame, target_faces: int | None, smooth_iterations: int) -> tuple[Mesh, float, float]:
    """Pre-smooth, decimate, repair and smooth a frame mesh; map it to LPS, faces outward.
    Returns the mesh and the decimation and smoothing seconds."""
    import time

    t0 = time.perf_counter()
    mesh = decimate_clean(_presmooth(mesh, smooth_iterations), target_faces)
    t1 = time.perf_counter()
    mesh = frame.to_lps(smooth(mesh, smooth_iterations))
    if signed_volume(mesh) < 0:
        mesh = Mesh(mesh.vertices, mesh.faces[:, ::-1].copy())
    return mesh, t1 - t0, time.perf_counter() - t1


def _finish_rated(mesh: Mesh, frame: IndexFrame, target_faces: int | None, smooth_iterations: int
                  ) -> tuple[Mesh, float, float, dict]:
    """:func:`_finish`, and the finished mesh's :func:`mesh_quality` (where it was made: in
    the skull's child, while the caller does other work)."""
    mesh, dec_s, smooth_s = _finish(mesh, frame, target_faces, smooth_iterations)
    return mesh, dec_s, smooth_s, mesh_quality(mesh)


def check_contour_step(name: str, step) -> int:
    """A contouring block size (``skin_step``, ``bone_step``) as an int.

    Parameters
    ----------
    name : str
        The option's name, for the message.
    step : int
        Voxels a side of the blocks (:func:`contour_index`).

    Returns
    -------
    int
        ``step``.

    Raises
    ------
    ModelError
        One line naming ``name``, unless ``step`` is a whole number >= 1 (not a bool).

    Examples
    --------
    >>> check_contour_step("skin_step", np.int64(2))
    2
    """
    import numbers

    from .errors import ModelError

    if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 1:
        raise ModelError(f"{name} must be a whole number of voxels >= 1, got {step!r}")
    return int(step)


def _surface(sub: np.ndarray, start, volume, target_faces: int | None, smooth_iterations: int,
             step: int = 1) -> tuple[Mesh, dict]:
    """Contour a cropped mask (on ``step``³-voxel blocks), keep its largest component,
    decimate, repair and smooth it, all in the volume's :class:`IndexFrame`; returns the
    LPS mesh and timings."""
    import time

    t0 = time.perf_counter()
    frame = index_frame(volume)
    mesh = _frame_contour(sub, start, frame, step)
    raw_faces = mesh.n_faces
    t1 = time.perf_counter()
    mesh, dec_s, smooth_s = _finish(mesh, frame, target_faces, smooth_iterations)
    return mesh, {"contour_faces": raw_faces, "contour_s": t1 - t0, "decimate_s": dec_s, "smooth_s": smooth_s}


def skin_surface(volume, head: np.ndarray, start_kji, *, skin_faces: int | None = 10000,
                 smooth_iterations: int = 20, skin_step: int = 1) -> tuple[Mesh, dict]:
    """The skin surface of a head mask (the skin half of :func:`extract_surfaces`).

    Parameters
    ----------
    volume : Volume
        The CT the mask was made from.
    head : numpy.ndarray
        A crop of the [k, j, i] head mask holding all of it.
    start_kji : sequence of int
        Voxel (k, j, i) of ``volume`` that is ``head[0, 0, 0]``.
    skin_faces : int or None
        Triangle target after decimation (0 or None: full resolution).
    smooth_iterations : int
        Non-shrinking smoothing iterations.
    skin_step : int
        Contour the head mask on ``skin_step``³-voxel blocks (``step`` of
        :func:`contour_index`; default 1, the voxels themselves): about ``skin_step``²
        times fewer triangles to decimate. ``benchmarks/contour_step.py`` measures what 2
        costs and gains (README, "Benchmarks": the skin on coarser blocks).

    Returns
    -------
    tuple of (Mesh, dict)
        The closed skin surface (LPS mm, outward faces) and its timings.

    Raises
    ------
    ModelError
        For an empty head mask, or a ``skin_step`` that is not a whole number >= 1.

    Examples
    --------
    >>> from craniosim import make_phantom, segment
    >>> vol = make_phantom(spacing=4.0).volume
    >>> skin, timing = skin_surface(vol, segment(vol).head, (0, 0, 0), skin_faces=1000)
    >>> mesh_quality(skin)["closed"], timing["contour_faces"] > skin.n_faces
    (True, True)
    """
    from .errors import ModelError

    skin_step = check_contour_step("skin_step", skin_step)
    box = bounding_box(head, pad=1)
    if box is None:
        raise ModelError("segmentation has an empty head mask: no skin surface")
    start = [int(o) + s.start for o, s in zip(start_kji, box)]
    return _surface(head[box], start, volume, skin_faces, smooth_iterations, skin_step)


def start_skin_surface(volume, head: np.ndarray, start_kji, *, skin_faces: int | None = 10000,
                       smooth_iterations: int = 20, skin_step: int = 1):
    """:func:`skin_surface` in a forked child (:mod:`craniosim.forked`), so that the bone
    can be segmented and contoured meanwhile; pass the job to :func:`extract_surfaces`.

    The child stays when the skin is done (``keep``): where the skin is done by the time
    the skull's contour is, :func:`extract_surfaces` sends it the skull's decimation,
    which then reuses the memory the skin's decimation faulted in (on
    ``vhf_head_ct.nrrd`` 3 200-3 700 page faults against 74 000 in a child of its own). It ends by
    itself after its last work (or when the job is cancelled or dropped).

    Parameters
    ----------
    volume, head, start_kji, skin_faces, smooth_iterations, skin_step
        As :func:`skin_surface` (the child sees ``head`` as it is now; a bad ``skin_step``
        is refused here, before the fork).

    Returns
    -------
    craniosim.forked.Job
        Its ``result()`` is what :func:`skin_surface` returns (bit-identical).

    Examples
    --------
    >>> from craniosim import make_phantom, segment
    >>> vol = make_phantom(spacing=4.0).volume
    >>> head = segment(vol).head
    >>> job = start_skin_surface(vol, head, (0, 0, 0), skin_faces=1000)
    >>> bool((job.result()[0].vertices == skin_surface(vol, head, (0, 0, 0), skin_faces=1000)[0].vertices).all())
    True
    >>> job.cancel()
    """
    import functools
    import importlib

    from . import forked

    skin_step = check_contour_step("skin_step", skin_step)
    for name in SURFACE_LIBRARIES:  # the child's libraries, imported here once for both
        importlib.import_module(name)
    return forked.start(functools.partial(skin_surface, volume, head, tuple(int(v) for v in start_kji),
                                          skin_faces=skin_faces, smooth_iterations=smooth_iterations,
                                          skin_step=skin_step), keep=True)


def extract_surfaces(volume, segmentation, *, skin_faces: int | None = 10000, bone_faces: int | None = 20000,
                     smooth_iterations: int = 20, fill_bone: bool = True,
                     min_mandible_share: float = 0.15, bone_step: int = 1, skin_step: int = 1, skin=None,
                     meanwhile=None) -> Surfaces:
    """Skin and bone surfaces of a :class:`~craniosim.segment.Segmentation`.

    Each mask is contoured (:func:`contour`) and reduced to its largest component;
    contours of up to :data:`PRESMOOTH_MAX_FACES` triangles are smoothed once here.
    Then each is decimated to its target and repaired to a closed manifold
    (:func:`decimate_clean`): ``skin_faces`` for the skin, ``bone_faces`` shared
    between the skull and the mandible in proportion to their areas with at least
    ``min_mandible_share`` for the mandible (0 or None: full resolution). Last, a
    non-shrinking smoothing (:func:`smooth`, ``smooth_iterations``). With
    ``fill_bone`` the bone surfaces are outer surfaces: cavities enclosed within an
    axial slice (cranial cavity, sinuses, marrow) are filled before contouring.
    ``Surfaces.bone`` holds the skull, then the mandible; ``bone_piece`` labels each
    bone face (``PIECE_SKULL``, ``PIECE_MANDIBLE``). ``Surfaces.info`` has the mesh
    quality of each surface, the timings and where the skull was decimated
    (``skull_decimated_in``: ``"skin's child"``, ``"child"`` or ``"caller"``).

    Parameters
    ----------
    volume : Volume
        The CT the segmentation was made from.
    segmentation : Segmentation
        Its masks.
    skin_faces, bone_faces : int or None
        Triangle targets after decimation (0 or None: full resolution).
    smooth_iterations : int
        Non-shrinking smoothing iterations.
    fill_bone : bool
        Fill the cavities of the bone in axial slices (outer bone surfaces).
    min_mandible_share : float
        Smallest share of ``bone_faces`` given to the mandible.
    bone_step : int
        Contour the bone pieces on ``bone_step``³-voxel blocks (``step`` of
        :func:`contour_index`): about ``bone_step``² times fewer triangles to decimate, so
        faster, but thin walls of one or two voxels can thin out or open. Default 1 (the
        voxels themselves). ``benchmarks/contour_step.py`` measures what 2 costs:
        on ``vhf_head_ct.nrrd`` the tissue rays' first bone hits were less exact (README,
        "Benchmarks": the bone on coarser blocks).
    skin_step : int
        The same for the skin (:func:`skin_surface`); default 1.
    skin : Job or tuple, optional
        The skin surface of this segmentation's head mask, made or being made with the
        same ``skin_faces``, ``smooth_iterations`` and ``skin_step``: a :func:`start_skin_surface` job
        (collected after the bone surfaces, which are contoured meanwhile; where the skin
        is done when the skull's contour is, its child decimates the skull too,
        :meth:`craniosim.forked.Job.then`; it ends by itself) or what
        :func:`skin_surface` returned. Default: made here.
    meanwhile : callable, optional
        Called with no arguments while a forked child decimates the skull (work for the
        later stages, such as loading their libraries, can use the wait).

    Returns
    -------
    Surfaces
        Closed skin and bone surfaces (mm, LPS, outward faces) with bone pieces.

    Raises
    ------
    ModelError
        For an empty head mask, or a ``bone_step`` or ``skin_step`` that is not a whole
        number >= 1.

    Examples
    --------
    >>> from craniosim import make_phantom, segment
    >>> vol = make_phantom(spacing=2.0).volume
    >>> surf = extract_surfaces(vol, segment(vol), skin_faces=2000, bone_faces=4000)
    >>> surf.info["skin"]["closed"], sorted(set(surf.bone_piece.tolist()))
    (True, [1, 2])
    """
    import time

    bone_step = check_contour_step("bone_step", bone_step)
    skin_step = check_contour_step("skin_step", skin_step)
    t0 = time.perf_counter()
    outer = segmentation.info.get("bbox_kji")  # everything lies in this box
    outer = tuple(slice(a, b) for a, b in outer) if outer else tuple(slice(0, n) for n in segmentation.head.shape)
    if skin is None:
        skin = skin_surface(volume, segmentation.head[outer], [o.start for o in outer], skin_faces=skin_faces,
                            smooth_iterations=smooth_iterations, skin_step=skin_step)
    t1 = time.perf_counter()
    raw: list[tuple[int, Mesh, tuple]] = []  # bone piece contours in frame mm
    frame = index_frame(volume)
    pieces = segmentation.pieces[outer]
    for piece in (PIECE_SKULL, PIECE_MANDIBLE):
        pmask = pieces == piece
        pbox = bounding_box(pmask, pad=1)
        if pbox is None:
            continue
        sub = pmask[pbox]
        if fill_bone:
            sub = fill_holes_slices(sub, z_axis(volume))
        start = [o.start + s.start for o, s in zip(outer, pbox)]
        raw.append((piece, _frame_contour(sub, start, frame, bone_step), pbox))
    areas = np.array([mesh_quality_area(m) for _, m, _ in raw])
    share = areas / max(areas.sum(), 1e-12)
    pieces_present = [p for p, _, _ in raw]
    if PIECE_MANDIBLE in pieces_present and len(raw) > 1:
        im = pieces_present.index(PIECE_MANDIBLE)
        if share[im] < min_mandible_share:
            share = share * (1.0 - min_mandible_share) / (1.0 - share[im])
            share[im] = min_mandible_share
    from . import forked

    finished = []
    skin_pid = skin.pid if isinstance(skin, forked.Job) else None
    for n, ((piece, mesh, _), frac) in enumerate(zip(raw, share)):
        target = None
        if bone_faces:
            target = max(int(round(bone_faces * frac)), 200)
        if n == 0 and len(raw) > 1 and skin_pid is not None and skin.ready(0.0):
            # the skin is done: the skull in the skin's child (its heap, faulted in by the
            # skin's decimation, serves the skull's; no fork), the mandible here meanwhile
            # (then() starts a child anew where the skin's takes no more work)
            finished.append(skin.then(_finish_rated, mesh, frame, target, smooth_iterations))
        elif n == 0 and len(raw) > 1 and forked.fork_enabled():  # the skull in a child of its own
            finished.append(forked.start(_finish_rated, mesh, frame, target, smooth_iterations))
            if isinstance(skin, forked.Job):  # the skin's child is still at work: it ends with the skin,
                skin.close()  # and it ends first: on two cores a third busy process would slow the
                skin.ready(SKIN_WAIT_S)  # skull's child, the one the build waits for
        else:
            finished.append(_finish_rated(mesh, frame, target, smooth_iterations))
    skull = finished[0] if finished else None  # where the first piece (the skull) is decimated
    skull_in = ("caller" if not isinstance(skull, forked.Job) or not skull.forked
                else "skin's child" if skin_pid is not None and skull.pid == skin_pid else "child")
    if isinstance(skin, forked.Job):
        skin.close()  # no more work for the skin's child: it ends by itself once its work is sent back
    if meanwhile is not None:
        meanwhile()
    # the skin (whose child has ended by now, as a rule) and its quality while the skull's
    # child may still work; the bone meshes come with theirs
    t2 = time.perf_counter()
    skin, skin_t = skin.result() if hasattr(skin, "result") else skin  # a job made it meanwhile
    skin_t = dict(skin_t, wait_s=time.perf_counter() - t2)
    skin_quality = mesh_quality(skin)
    meshes, labels, bone_t, bone_quality = [], [], {}, {}
    for (piece, _, _), done in zip(raw, finished):
        mesh, dec_s, smooth_s, quality = done.result() if isinstance(done, forked.Job) else done
        bone_t[PIECE_NAMES[piece]] = dec_s + smooth_s
        bone_quality[PIECE_NAMES[piece]] = quality
        meshes.append(mesh)
        labels.append(np.full(mesh.n_faces, piece, dtype=np.uint8))
    t2 = time.perf_counter()
    if meshes:
        offsets = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
        bone = Mesh(np.vstack([m.vertices for m in meshes]),
                    np.vstack([m.faces + o for m, o in zip(meshes, offsets)]))
        bone_piece = np.concatenate(labels)
    else:
        bone = empty_mesh()
        bone_piece = np.zeros(0, dtype=np.uint8)
    surfaces = Surfaces(skin=skin, bone=bone, bone_piece=bone_piece)
    surfaces.info = {
        "skin_faces_target": skin_faces, "bone_faces_target": bone_faces, "smooth_iterations": smooth_iterations,
        "skin_step": skin_step, "bone_step": bone_step, "skull_decimated_in": skull_in,
        "skin": skin_quality,
        "bone": bone_quality,
        "timing_s": {"skin": t1 - t0, "bone": t2 - t1, "skin_detail": skin_t, "bone_detail": bone_t},
    }
    return surfaces


def mesh_quality_area(mesh: Mesh) -> float:
    """Total area of a mesh.

    Parameters
    ----------
    mesh : Mesh
        The surface (mm).

    Returns
    -------
    float
        Area in mm².

    Examples
    --------
    >>> mesh_quality_area(Mesh([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]]))
    2.0
    """
    if mesh.n_faces == 0:
        return 0.0
    # half the sum of face_normals' lengths, its products coordinate by coordinate on
    # contiguous columns (a1 b2 - a2 b1, ... with a = v1 - v0, b = v2 - v0) and the norm as
    # np.linalg.norm sums a row, (x² + y²) + z²: the same bits, without (m, 3) gathers
    # (3x faster on a raw skull contour, ~10^6 faces, which the skull's decimation waits for)
    v = [np.ascontiguousarray(mesh.vertices[:, c], dtype=np.float64) for c in range(3)]
    f = [np.ascontiguousarray(mesh.faces[:, c]) for c in range(3)]
    a = [vc[f[1]] - vc[f[0]] for vc in v]
    b = [vc[f[2]] - vc[f[0]] for vc in v]
    del f
    n0 = a[1] * b[2] - a[2] * b[1]
    n1 = a[2] * b[0] - a[0] * b[2]
    n2 = a[0] * b[1] - a[1] * b[0]
    del a, b
    n0 *= n0
    n1 *= n1
    n0 += n1
    n2 *= n2
    n0 += n2
    return float(0.5 * np.sqrt(n0, out=n0).sum())



def vertex_piece(surfaces: Surfaces) -> np.ndarray:
    """The bone piece of every bone vertex (from the labels of its faces).

    Parameters
    ----------
    surfaces : Surfaces
        Skin and bone surfaces.

    Returns
    -------
    numpy.ndarray
        (n,) uint8 ``PIECE_*`` label of each bone vertex.

    Examples
    --------
    >>> s = Surfaces(Mesh(np.eye(3), [[0, 1, 2]]), Mesh(np.eye(3), [[0, 1, 2]]), np.array([2]))
    >>> vertex_piece(s).tolist()
    [2, 2, 2]
    """
    return vertex_labels(surfaces.bone.faces, surfaces.bone_piece, surfaces.bone.n_vertices, dtype=np.uint8)


def save_surfaces(surfaces: Surfaces, out_dir, formats=(".ply", ".stl")) -> list:
    """Write the skin, bone, skull and mandible meshes, once per format.

    Parameters
    ----------
    surfaces : Surfaces
        The surfaces.
    out_dir : str or Path
        Output folder (created).
    formats : sequence of str
        Suffixes as in :func:`save_mesh`.

    Returns
    -------
    list of Path
        The files written (PLY / VTK keep a per-vertex ``piece`` label on ``bone``).

    Examples
    --------
    >>> import tempfile
    >>> s = Surfaces(Mesh(np.eye(3), [[0, 1, 2]]), Mesh(np.eye(3), [[0, 1, 2]]), np.array([1]))
    >>> sorted(p.name for p in save_surfaces(s, tempfile.mkdtemp(), formats=(".stl",)))
    ['bone.stl', 'skin.stl', 'skull.stl']
    """
    from pathlib import Path

    from .output import output_dir

    out_dir = Path(out_dir)
    meshes = {"skin": (surfaces.skin, None),
              "bone": (surfaces.bone, {"piece": vertex_piece(surfaces).astype(np.float32)}),
              "skull": (surfaces.piece(PIECE_SKULL), None),
              "mandible": (surfaces.piece(PIECE_MANDIBLE), None)}
    written = []
    with output_dir(out_dir) as tmp:  # the output rule: complete or nothing
        for name, (mesh, data) in meshes.items():
            if mesh.n_faces == 0:
                continue
            for suffix in formats:
                suffix = suffix if suffix.startswith(".") else "." + suffix
                save_mesh(mesh, tmp / f"{name}{suffix}", point_data=data)
                written.append(out_dir / f"{name}{suffix}")
    return written
