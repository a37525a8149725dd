"""Geometry shared by every stage: the :class:`Mesh` type and its helpers, rays, rigid transforms.

Each helper is defined here once; the stage modules import it from here.

Meshes are V/F arrays (libigl style): ``vertices`` (n, 3) float64 in LPS millimetres
(the patient frame of the CT) and ``faces`` (m, 3) int64, counter-clockwise seen from
outside (outward normals).

* mesh helpers: :func:`cross3`, :func:`face_normals`, :func:`vertex_normals`, :func:`unique_edges`,
  :func:`face_components`, :func:`largest_component_mask`, :func:`largest_component`,
  :func:`submesh`, :func:`remove_unused_vertices`, :func:`signed_volume`,
  :func:`vertex_labels`;
* rays: :class:`RayScene` and :func:`cast_rays` (Embree first-hit queries);
* rigid transforms: :func:`rotation_matrix`, :func:`rigid_matrix`, :func:`apply_transform`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import PlanError

__all__ = [
    "Mesh",
    "RayScene",
    "apply_transform",
    "cast_rays",
    "closed_outward",
    "cross3",
    "face_components",
    "face_normals",
    "largest_component",
    "largest_component_mask",
    "remove_unused_vertices",
    "rigid_matrix",
    "rotation_matrix",
    "signed_volume",
    "submesh",
    "unique_edges",
    "vertex_labels",
    "vertex_normals",
]


@dataclass(eq=False)
class Mesh:
    """A triangle mesh: (n, 3) vertices in mm (LPS) and (m, 3) vertex indices.

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> m.n_vertices, m.n_faces
    (3, 1)
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return int(self.faces.shape[0])


def empty_mesh() -> Mesh:
    """A mesh without vertices or faces.

    Returns
    -------
    Mesh
        ``vertices`` (0, 3), ``faces`` (0, 3).

    Examples
    --------
    >>> empty_mesh().n_faces
    0
    """
    return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))


# ---------------------------------------------------------------------------------------
# Mesh helpers


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) float64 arrays, bit for bit ``numpy.cross(a, b)``.

    The same products and differences in the same order as numpy's (``a1 b2 - a2 b1``,
    ...), on the columns at once: about 3 times faster than ``numpy.cross`` for large n.

    Parameters
    ----------
    a, b : numpy.ndarray
        (n, 3) arrays.

    Returns
    -------
    numpy.ndarray
        (n, 3) float64, C-contiguous.

    Examples
    --------
    >>> cross3(np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])).tolist()
    [[0.0, 0.0, 1.0]]
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.float64)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def face_normals(mesh: Mesh, *, unit: bool = True) -> np.ndarray:
    """Triangle normals ``(b - a) x (c - a)``.

    Parameters
    ----------
    mesh : Mesh
        The triangles (vertices in mm).
    unit : bool
        Unit length (zero for a degenerate triangle); else length twice the area (mm²).

    Returns
    -------
    numpy.ndarray
        (m, 3) normals, outward for counter-clockwise faces.

    Examples
    --------
    >>> face_normals(Mesh([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]]), unit=False).tolist()
    [[0.0, 0.0, 4.0]]
    """
    v = mesh.vertices
    f = mesh.faces
    n = cross3(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if unit:
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = n / np.where(length > 0, length, 1.0)
    return n


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Unit vertex normals: the area-weighted mean of the adjacent face normals.

    Parameters
    ----------
    mesh : Mesh
        The surface.

    Returns
    -------
    numpy.ndarray
        (n, 3) unit normals (outward for outward faces); zero for unused vertices.

    Examples
    --------
    >>> vertex_normals(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]))[0].tolist()
    [0.0, 0.0, 1.0]
    """
    fn = face_normals(mesh, unit=False)
    vn = np.zeros((mesh.n_vertices, 3))
    idx = mesh.faces.ravel()
    for c in range(3):
        vn[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=mesh.n_vertices)
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(length > 0, length, 1.0)


def unique_edges(faces: np.ndarray, n_vertices: int | None = None, *, return_counts: bool = False):
    """The undirected edges of triangles, each once, sorted.

    Parameters
    ----------
    faces : numpy.ndarray
        (m, 3) vertex indices.
    n_vertices : int, optional
        Number of vertices (default: the largest index + 1).
    return_counts : bool
        Also return how many faces use each edge.

    Returns
    -------
    numpy.ndarray or tuple
        (E, 2) int64 edges ``(a, b)`` with ``a < b``, rows in lexicographic order; with
        ``return_counts`` also the (E,) face counts (1: boundary, > 2: non-manifold).

    Examples
    --------
    >>> unique_edges(np.array([[0, 1, 2], [2, 1, 3]])).tolist()
    [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    if e.shape[0] == 0:
        e = e.reshape(0, 2)
        return (e, np.zeros(0, dtype=np.int64)) if return_counts else e
    n = np.int64(int(e.max()) + 1 if n_vertices is None else n_vertices)
    if return_counts:
        key, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
        return np.stack([key // n, key % n], axis=1), counts
    key = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([key // n, key % n], axis=1)


def face_components(mesh: Mesh) -> tuple[int, np.ndarray]:
    """Connected components of the triangles (sharing a vertex).

    Parameters
    ----------
    mesh : Mesh
        The triangles.

    Returns
    -------
    count : int
        Number of components.
    labels : numpy.ndarray
        (m,) int64 component of each face, 0 .. count - 1 in order of each component's
        lowest vertex.

    Examples
    --------
    >>> face_components(Mesh(np.zeros((6, 3)), [[0, 1, 2], [3, 4, 5]]))[1].tolist()
    [0, 1]
    """
    if mesh.n_faces == 0:
        return 0, np.zeros(0, dtype=np.int64)
    flabel = _vertex_components(mesh.faces, mesh.n_vertices)[mesh.faces[:, 0]]
    uniq, flabel = np.unique(flabel, return_inverse=True)
    return int(uniq.size), flabel.astype(np.int64).reshape(-1)


def _vertex_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Component of each vertex of the graph of the triangles' edges, numbered in order of
    each component's lowest vertex (scipy's ``connected_components``)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = faces
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices)).tocsr()
    return connected_components(graph, directed=False)[1]


def largest_component_mask(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Which triangles belong to the connected component with the most triangles.

    Parameters
    ----------
    faces : numpy.ndarray
        (m, 3) vertex indices below ``n_vertices``.
    n_vertices : int
        Number of vertices.

    Returns
    -------
    numpy.ndarray
        (m,) bool; ties go to the component with the lowest vertex.

    Examples
    --------
    >>> largest_component_mask(np.array([[0, 1, 2], [3, 4, 5], [4, 5, 6]]), 7).tolist()
    [False, True, True]
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    _, labels = face_components(Mesh(np.zeros((int(n_vertices), 3)), f))
    return labels == np.bincount(labels).argmax()


def remove_unused_vertices(mesh: Mesh) -> Mesh:
    """Drop the vertices no face uses (faces renumbered, order kept).

    Parameters
    ----------
    mesh : Mesh
        Any mesh.

    Returns
    -------
    Mesh
        ``mesh`` itself when every vertex is used.

    Examples
    --------
    >>> remove_unused_vertices(Mesh(np.eye(4, 3), [[1, 2, 3]])).faces.tolist()
    [[0, 1, 2]]
    """
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[mesh.faces.ravel()] = True
    if used.all():
        return mesh
    new_index = np.cumsum(used) - 1
    return Mesh(mesh.vertices[used], new_index[mesh.faces])


def submesh(mesh: Mesh, face_mask: np.ndarray) -> Mesh:
    """The faces selected by a mask, with unused vertices dropped.

    Parameters
    ----------
    mesh : Mesh
        The mesh.
    face_mask : numpy.ndarray
        (m,) bool, True for the faces to keep.

    Returns
    -------
    Mesh

    Examples
    --------
    >>> submesh(Mesh(np.zeros((6, 3)), [[0, 1, 2], [3, 4, 5]]), [False, True]).n_vertices
    3
    """
    return remove_unused_vertices(Mesh(mesh.vertices, mesh.faces[np.asarray(face_mask, dtype=bool)]))


def largest_component(mesh: Mesh) -> Mesh:
    """The connected component with the most faces (:func:`face_components`).

    Parameters
    ----------
    mesh : Mesh
        The mesh.

    Returns
    -------
    Mesh
        That component, unused vertices dropped.

    Examples
    --------
    >>> largest_component(Mesh(np.zeros((7, 3)), [[0, 1, 2], [3, 4, 5], [4, 5, 6]])).n_faces
    2
    """
    if mesh.n_faces == 0:
        return remove_unused_vertices(mesh)
    labels = _vertex_components(mesh.faces, mesh.n_vertices)[mesh.faces[:, 0]]
    # vertex components are numbered in order of their lowest vertex, as face_components'
    # (which only drops the numbers of face-less ones): the same largest, ties alike
    count = np.bincount(labels)
    big = int(np.argmax(count))
    if count[big] == mesh.n_faces:
        return remove_unused_vertices(mesh)
    return submesh(mesh, labels == big)


def closed_outward(mesh: Mesh) -> bool:
    """Whether a surface is closed with its triangles turned outward, so its back faces are never seen.

    Every edge is shared by exactly two triangles and every connected part encloses a
    positive volume (its triangles wind counter-clockwise seen from outside, as craniosim's
    skin and bone surfaces do). Seen from outside such a surface only the triangles that
    face the viewer can be seen: the others may be left undrawn (back-face culling)
    without changing the picture.

    Parameters
    ----------
    mesh : Mesh
        A triangle mesh.

    Returns
    -------
    bool

    Examples
    --------
    >>> tet = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> inward = Mesh(tet.vertices, tet.faces[:, ::-1])
    >>> holed = submesh(tet, np.array([True, True, True, False]))
    >>> closed_outward(tet), closed_outward(inward), closed_outward(holed)
    (True, False, False)
    """
    if not mesh.n_faces:
        return False
    _, counts = unique_edges(mesh.faces, mesh.n_vertices, return_counts=True)
    if not np.all(counts == 2):
        return False
    n, label = face_components(mesh)
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    volume = np.bincount(label, weights=np.einsum("ij,ij->i", a, cross3(b, c)), minlength=n) / 6.0
    return bool(np.all(volume > 0))


def signed_volume(mesh: Mesh) -> float:
    """Signed enclosed volume.

    Parameters
    ----------
    mesh : Mesh
        A closed surface.

    Returns
    -------
    float
        mm³; positive when the faces are counter-clockwise seen from outside.

    Examples
    --------
    >>> tet = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> round(signed_volume(tet), 6)
    0.166667
    """
    vertices, faces = mesh.vertices, mesh.faces
    if faces.shape[0] == 0:
        return 0.0
    a, b, c = (vertices[faces[:, n]] for n in range(3))
    return float(np.einsum("ij,ij->i", a, cross3(b, c)).sum() / 6.0)


def vertex_labels(faces: np.ndarray, face_labels: np.ndarray, n_vertices: int, *, fill: int = 0,
                  dtype=np.int64) -> np.ndarray:
    """A label per vertex from the labels of the faces that use it.

    Parameters
    ----------
    faces : numpy.ndarray
        (m, 3) vertex indices.
    face_labels : numpy.ndarray
        (m,) label of each face.
    n_vertices : int
        Number of vertices.
    fill : int
        Label of the vertices no face uses.
    dtype : numpy dtype
        Type of the result.

    Returns
    -------
    numpy.ndarray
        (n_vertices,); a vertex shared by faces with different labels takes the label of
        the last such face.

    Examples
    --------
    >>> vertex_labels(np.array([[0, 1, 2], [2, 3, 4]]), np.array([1, 2]), 6, fill=-1).tolist()
    [1, 1, 2, 2, 2, -1]
    """
    out = np.full(int(n_vertices), fill, dtype=dtype)
    out[np.asarray(faces).ravel()] = np.repeat(np.asarray(face_labels, dtype=dtype), 3)
    return out


# ---------------------------------------------------------------------------------------
# Rays


class RayScene:
    """An Embree scene of one triangle mesh, for repeated first-hit queries.

    Coordinates are shifted to the mesh's centre before the single precision cast, so
    precision is ~1e-5 mm for head-sized scenes. Embree builds its BVH on the first query.

    Parameters
    ----------
    mesh : Mesh
        The triangles to hit (mm).

    Examples
    --------
    >>> scene = RayScene(Mesh([[-1, 5, -1], [1, 5, -1], [0, 5, 2]], [[0, 1, 2]]))
    >>> t, face = scene.cast(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]))
    >>> round(float(t[0]), 4), int(face[0])
    (5.0, 0)
    """

    def __init__(self, mesh: Mesh) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.n_faces = mesh.n_faces
        self.shift = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) if mesh.n_vertices else np.zeros(3)
        self._scene = None
        if mesh.n_faces:
            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(
                self._scene,
                np.ascontiguousarray(mesh.vertices - self.shift, dtype=np.float32),
                np.ascontiguousarray(mesh.faces, dtype=np.int32),
            )

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, max_dist: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """First hit of each ray (see :func:`cast_rays` for the parameters and returns).

        Parameters
        ----------
        origins : numpy.ndarray
            (n, 3) ray origins, mm.
        directions : numpy.ndarray
            (n, 3) ray directions.
        max_dist : numpy.ndarray or float, optional
            Farthest hit distance per ray (or for all), mm.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            (n,) hit distances (inf on a miss) and (n,) hit face indices (-1 on a miss).
        """
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        n = o.shape[0]
        if n == 0 or self._scene is None:
            return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
        dists = None
        if max_dist is not None:
            dists = np.array(np.broadcast_to(np.asarray(max_dist, dtype=np.float32), (n,)), dtype=np.float32, order="C")
        res = self._scene.run(
            np.ascontiguousarray(o - self.shift, dtype=np.float32),
            np.ascontiguousarray(d, dtype=np.float32),
            dists=dists,
            output=1,
        )
        face = np.asarray(res["primID"], dtype=np.int64)
        t = np.where(face >= 0, np.asarray(res["tfar"], dtype=np.float64), np.inf)
        return t, face


def cast_rays(
    mesh: Mesh, origins: np.ndarray, directions: np.ndarray, max_dist: np.ndarray | float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """First intersection of each ray with a triangle mesh (Embree; scene built per call).

    Parameters
    ----------
    mesh : Mesh
        The triangles (mm).
    origins : numpy.ndarray
        (n, 3) ray origins (mm).
    directions : numpy.ndarray
        (n, 3) unit directions.
    max_dist : float or numpy.ndarray, optional
        Rays stop after this distance (mm; scalar or per ray).

    Returns
    -------
    t : numpy.ndarray
        (n,) distance to the hit along the ray (mm), inf on a miss.
    face : numpy.ndarray
        (n,) index of the face hit, -1 on a miss.

    Notes
    -----
    For repeated queries against one mesh use :class:`RayScene`.

    Examples
    --------
    >>> wall = Mesh([[-1, 5, -1], [1, 5, -1], [0, 5, 2]], [[0, 1, 2]])
    >>> cast_rays(wall, np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), max_dist=4.0)[1].tolist()
    [-1]
    """
    return RayScene(mesh).cast(origins, directions, max_dist)


# ---------------------------------------------------------------------------------------
# Rigid transforms


def unit_vector(v, what: str = "vector") -> np.ndarray:
    """``v`` scaled to unit length.

    Parameters
    ----------
    v : array_like
        Three numbers.
    what : str
        Its name in the error message.

    Returns
    -------
    numpy.ndarray
        (3,) float64 unit vector.

    Raises
    ------
    PlanError
        For a non-finite or zero vector.

    Examples
    --------
    >>> unit_vector([0, 3, 4]).tolist()
    [0.0, 0.6, 0.8]
    """
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.all(np.isfinite(v)) or n == 0.0:
        raise PlanError(f"{what} must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def rotation_matrix(axis, degrees: float) -> np.ndarray:
    """Right-handed rotation about an axis (Rodrigues' formula).

    Parameters
    ----------
    axis : array_like
        (3,) axis direction (any non-zero length).
    degrees : float
        Angle in degrees, right-hand rule.

    Returns
    -------
    numpy.ndarray
        (3, 3) rotation matrix.

    Examples
    --------
    >>> np.round(rotation_matrix([0, 0, 1], 90) @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    a = unit_vector(axis, "rotation axis")
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def rigid_matrix(rotation_deg: float = 0.0, axis=(1.0, 0.0, 0.0), centre=(0.0, 0.0, 0.0),
                 translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The 4 x 4 transform ``x' = R (x - c) + c + t``.

    Parameters
    ----------
    rotation_deg : float
        Rotation angle in degrees (right-hand rule about ``axis``).
    axis : array_like
        (3,) rotation axis.
    centre : array_like
        (3,) a point on the rotation axis (mm).
    translation : array_like
        (3,) translation applied after the rotation (mm).

    Returns
    -------
    numpy.ndarray
        (4, 4) homogeneous matrix (use with :func:`apply_transform`).

    Examples
    --------
    >>> m = rigid_matrix(90, [0, 0, 1], centre=[1, 0, 0], translation=[0, 0, 2])
    >>> np.round(apply_transform(m, np.array([[2.0, 0.0, 0.0]])), 12).tolist()
    [[1.0, 1.0, 2.0]]
    """
    r = rotation_matrix(axis, rotation_deg)
    c = np.asarray(centre, dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = c - r @ c + np.asarray(translation, dtype=np.float64)
    return m


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4 x 4 rigid transform to points.

    Parameters
    ----------
    matrix : numpy.ndarray
        (4, 4) homogeneous transform.
    points : numpy.ndarray
        (n, 3) points (mm).

    Returns
    -------
    numpy.ndarray
        (n, 3) transformed points (mm).

    Examples
    --------
    >>> m = np.eye(4); m[:3, 3] = [0, 6, 0]
    >>> apply_transform(m, np.zeros((1, 3))).tolist()
    [[0.0, 6.0, 0.0]]
    """
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric (n, 3) of the point of each triangle (a, b, c) nearest to p (n, 3) each
    (Ericson, Real-Time Collision Detection, 5.1.5), vectorised."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    den = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / den
        w = vc / den
        out = np.stack([1.0 - v - w, v, w], axis=1)

        def put(mask, bary):
            out[mask] = bary[mask] if bary.ndim == 2 else bary

        t_ab = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, 0 * t_ab], 1))
        t_ac = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, 0 * t_ac, t_ac], 1))
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([0 * t_bc, 1 - t_bc, t_bc], 1))
        put((d1 <= 0) & (d2 <= 0), np.array([1.0, 0.0, 0.0]))
        put((d3 >= 0) & (d4 <= d3), np.array([0.0, 1.0, 0.0]))
        put((d6 >= 0) & (d5 <= d6), np.array([0.0, 0.0, 1.0]))
    return np.nan_to_num(out, nan=1.0 / 3.0)


def closest_points(mesh: Mesh, points, *, k: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of a mesh nearest to given points (searched among the triangles around
    the ``k`` nearest vertices: exact for points near a reasonably even surface).

    Parameters
    ----------
    mesh : Mesh
        The surface (mm).
    points : array_like
        (n, 3) query points (mm).
    k : int
        Nearest vertices whose triangles are searched.

    Returns
    -------
    face : numpy.ndarray
        (n,) index of the triangle holding each nearest point.
    barycentric : numpy.ndarray
        (n, 3) its barycentric coordinates in that triangle.
    distance : numpy.ndarray
        (n,) distance to it (mm).

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]])
    >>> f, b, d = closest_points(m, [[0.5, 0.5, 3.0]])
    >>> int(f[0]), b[0].round(2).tolist(), float(d[0])
    (0, [0.5, 0.25, 0.25], 3.0)
    """
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v, f = mesh.vertices, mesh.faces
    used = np.unique(f)  # vertices on a face: every point gets candidate triangles
    k = min(k, used.size)
    _, near = cKDTree(v[used]).query(p, k=k)
    near = used[np.asarray(near).reshape(len(p), k)]
    inc = csr_matrix((np.ones(f.size), (f.reshape(-1), np.repeat(np.arange(len(f)), 3))), shape=(mesh.n_vertices, len(f)))
    inc = inc.tocsr()
    rows = near.reshape(-1)
    start, stop = inc.indptr[rows], inc.indptr[rows + 1]
    count = stop - start
    pt = np.repeat(np.repeat(np.arange(len(p)), k), count)  # (point, incident face) pairs
    cand = inc.indices[np.repeat(stop - np.cumsum(count), count) + np.arange(count.sum())]
    tri = v[f[cand]]
    bc = _closest_on_triangles(p[pt], tri[:, 0], tri[:, 1], tri[:, 2])
    d = np.linalg.norm((tri * bc[:, :, None]).sum(axis=1) - p[pt], axis=1)
    order = np.lexsort((cand, d, pt))  # per point the nearest, ties to the smallest face index
    first = order[np.r_[0, np.flatnonzero(np.diff(pt[order])) + 1]]
    face_out, bary_out, dist_out = cand[first].astype(np.int64), bc[first], d[first]
    return face_out, bary_out, dist_out
