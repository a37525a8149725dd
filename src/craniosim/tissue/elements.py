"""Elements of the layered model: prisms (VTK wedges), springs, the mouth and the lip split
(paper section 2).

Node numbering: node ``l * V + r`` lies on the ray of region vertex ``r`` in node layer
``l`` (``V`` region vertices, ``L`` node layers, layer 0 the skin).

The mouth (:func:`find_mouth`) is read from the patient's skin surface at the CT's
resolution (the skin threshold's first crossing along anterior-posterior rays; the
decimated skin mesh, with edges of about 5 mm at the lips, cannot show a lip crease):

* the **crease** between the lips is a groove in each sagittal section, measured by
  :func:`craniosim.landmarks.notch_score` (depth behind the chords 2, 4 and 6 mm above
  and below); at the midline it is the deepest groove within 3 mm of the lip level;
* it is followed outward on each side, 1 mm at a time, the groove's height moving at most
  1 mm per mm; it goes on while the groove is at least half as deep as at the midline
  (and at least 1.5 mm); one column may fall short. The last column on each side is the
  **commissure** (cheilion), the skin point at the groove's height;
* the slit's **back** at each column is the deeper of the skin at the lip level and at
  the groove (the slit's floor on a CT with parted lips, the crease's bottom on closed
  lips) plus :data:`SLIT_MARGIN_MM` for the decimated mesh's departure from the CT surface.

No CT, no groove at the midline, or a crease that runs off the searched width: the fixed
box of :func:`lip_split` (half width 22 mm, depth 15 mm, band 6 mm) with a warning.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..geometry import unique_edges
from ..landmarks import Landmarks, notch_score
from ..segment import SKIN_HU

log = logging.getLogger("craniosim")

#: Depth (mm) added behind the slit's back for the decimated mesh's departure from the CT.
SLIT_MARGIN_MM = 2.0
#: Half width (mm) of the search for the mouth's corners about the midline.
MOUTH_SEARCH_MM = 60.0
#: The fixed mouth box used when the mouth is not found (mm).
BOX_HALF_WIDTH_MM, BOX_DEPTH_MM, BOX_BAND_MM = 22.0, 15.0, 6.0

#: Spring kinds.
SPRING_EDGE = 0  # an edge of one node layer's triangle mesh
SPRING_VERTICAL = 1  # along a ray, between consecutive node layers
SPRING_SHEAR = 2  # diagonal across a prism side face


def prism_volumes(nodes: np.ndarray, prisms: np.ndarray) -> np.ndarray:
    """Signed volumes of VTK_WEDGE cells.

    Quad side faces are split into four triangles about their centroid (independent of a
    diagonal choice).

    Parameters
    ----------
    nodes : numpy.ndarray
        (N, 3) node positions (mm).
    prisms : numpy.ndarray
        (P, 6) wedges: the first triangle, then the second.

    Returns
    -------
    numpy.ndarray
        (P,) volumes in mm³, positive when the first triangle's normal points toward the
        second (VTK's convention).

    Examples
    --------
    >>> x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    >>> prism_volumes(x, np.array([[0, 1, 2, 3, 4, 5]])).round(6).tolist()
    [0.5]
    """
    from .kernels import prism_volumes_kernel  # numba loads with the first use, not with the model

    return prism_volumes_kernel(np.ascontiguousarray(nodes, dtype=np.float64),
                                np.ascontiguousarray(prisms, dtype=np.int64))


def prism_quality(nodes: np.ndarray, prisms: np.ndarray, *, degenerate_rel: float = 1e-3) -> dict[str, np.ndarray]:
    """Per-prism quality flags for VTK_WEDGE cells.

    Parameters
    ----------
    nodes : numpy.ndarray
        (N, 3) node positions (mm).
    prisms : numpy.ndarray
        (P, 6) wedges.
    degenerate_rel : float
        Relative volume below which a prism counts as degenerate.

    Returns
    -------
    dict of str to numpy.ndarray
        ``volume`` (P,) signed volume (:func:`prism_volumes`, mm³); ``inverted`` negative
        volume; ``degenerate`` |volume| below ``degenerate_rel`` times the outer triangle's
        area^(3/2), or an outer triangle of zero area; ``overlapping`` (not inverted) the
        prism folds over its neighbours: a corner's three edges form a left-handed frame, or
        the inner triangle's normal points against the outer one's (adjacent rays crossed).

    Examples
    --------
    >>> x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    >>> q = prism_quality(x, np.array([[0, 1, 2, 3, 4, 5], [3, 4, 5, 0, 1, 2]]))
    >>> q["inverted"].tolist(), q["degenerate"].tolist()
    ([False, True], [False, False])
    """
    x = np.asarray(nodes, dtype=np.float64)[np.asarray(prisms, dtype=np.int64)]
    vol = prism_volumes(nodes, prisms)
    n_out = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])  # points toward the inner triangle
    n_in = np.cross(x[:, 4] - x[:, 3], x[:, 5] - x[:, 3])
    area = 0.5 * np.linalg.norm(n_out, axis=1)
    degenerate = (np.abs(vol) < degenerate_rel * area**1.5) | (area <= 1e-12)

    def det(a, b, c):
        return np.einsum("pi,pi->p", a, np.cross(b, c))

    corner = np.stack(
        [
            det(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]),
            det(x[:, 2] - x[:, 1], x[:, 0] - x[:, 1], x[:, 4] - x[:, 1]),
            det(x[:, 0] - x[:, 2], x[:, 1] - x[:, 2], x[:, 5] - x[:, 2]),
            det(x[:, 5] - x[:, 3], x[:, 4] - x[:, 3], x[:, 0] - x[:, 3]),
            det(x[:, 3] - x[:, 4], x[:, 5] - x[:, 4], x[:, 1] - x[:, 4]),
            det(x[:, 4] - x[:, 5], x[:, 3] - x[:, 5], x[:, 2] - x[:, 5]),
        ],
        axis=1,
    )
    inverted = vol < 0
    folded = (corner.min(axis=1) < 0) | (np.einsum("pi,pi->p", n_out, n_in) < 0)
    return {"volume": vol, "inverted": inverted, "degenerate": degenerate, "overlapping": folded & ~inverted}


def make_prisms(region_faces: np.ndarray, n_region: int, n_node_layers: int) -> tuple[np.ndarray, np.ndarray]:
    """The wedge cells of the layered model.

    Parameters
    ----------
    region_faces : numpy.ndarray
        (T, 3) region triangles (region-local indices, outward).
    n_region : int
        V, the nodes per node layer.
    n_node_layers : int
        L.

    Returns
    -------
    prisms : numpy.ndarray
        (T (L - 1), 6) VTK_WEDGE cells, outer triangle reversed so its normal points inward.
    layer : numpy.ndarray
        (T (L - 1),) tissue layer of each prism.

    Examples
    --------
    >>> make_prisms(np.array([[0, 1, 2]]), 3, 3)[0].tolist()
    [[0, 2, 1, 3, 5, 4], [3, 5, 4, 6, 8, 7]]
    """
    f = np.asarray(region_faces, dtype=np.int64)[:, [0, 2, 1]]
    nl = n_node_layers - 1
    off = (np.arange(nl) * n_region)[:, None, None]
    prisms = np.concatenate([f[None] + off, f[None] + off + n_region], axis=2).reshape(-1, 6)
    layer = np.repeat(np.arange(nl, dtype=np.int32), f.shape[0])
    return prisms, layer


@dataclass(eq=False)
class Mouth:
    """The mouth slit of one patient (LPS mm; see the module notes).

    ``found`` False: the fixed box (``reason`` says why). Otherwise ``right`` / ``left``
    are the commissures (cheilion, the patient's right has the smaller x), ``x`` (n,) the
    crease's columns from right to left, ``z`` (n,) its height there and ``back`` (n,) the
    slit's back (largest y an edge may cross the lip level at and be cut).
    """

    found: bool
    source: str
    right: np.ndarray
    left: np.ndarray
    x: np.ndarray
    z: np.ndarray
    back: np.ndarray
    depth: float = math.nan
    groove: float = math.nan
    reason: str = ""

    @classmethod
    def box(cls, reason: str) -> "Mouth":
        """The fallback: the fixed box of :func:`lip_split`.

        Parameters
        ----------
        reason : str
            Why the mouth was not found.

        Returns
        -------
        Mouth
        """
        nan3 = np.full(3, math.nan)
        e = np.zeros(0)
        return cls(False, "box", nan3, nan3.copy(), e, e.copy(), e.copy(), reason=reason)

    def to_dict(self) -> dict:
        """JSON form (model files, summary).

        Returns
        -------
        dict
            The fields; NaN as None. ``width_mm``: commissure to commissure.
        """
        f = lambda v: None if not math.isfinite(float(v)) else round(float(v), 3)  # noqa: E731
        return {
            "found": bool(self.found),
            "source": self.source,
            "right_commissure": [f(v) for v in self.right],
            "left_commissure": [f(v) for v in self.left],
            "width_mm": f(np.linalg.norm(self.left - self.right)) if self.found else None,
            "depth_mm": f(self.depth),
            "groove_mm": f(self.groove),
            "x": [round(float(v), 3) for v in self.x],
            "z": [round(float(v), 3) for v in self.z],
            "back": [round(float(v), 3) for v in self.back],
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: dict | None) -> "Mouth":
        """Inverse of :meth:`to_dict`; None (a model from before the mouth): the box.

        Parameters
        ----------
        d : dict or None

        Returns
        -------
        Mouth
        """
        if not d or not d.get("found"):
            return cls.box((d or {}).get("reason", "model file without a mouth"))
        a = lambda k: np.asarray([math.nan if v is None else v for v in d[k]], dtype=np.float64)  # noqa: E731
        nan = lambda v: math.nan if v is None else float(v)  # noqa: E731
        return cls(True, d.get("source", "ct"), a("right_commissure"), a("left_commissure"), a("x"), a("z"),
                   a("back"), nan(d.get("depth_mm")), nan(d.get("groove_mm")), d.get("reason", ""))


def _ct_profile(volume, xs: np.ndarray, zs: np.ndarray, y0: float, y1: float, skin_hu: float,
                step: float = 0.5, run_mm: float = 2.0) -> np.ndarray:
    """(len(xs), len(zs)) first y from the front (``y0``) where the CT stays above ``skin_hu``
    for ``run_mm`` (a thin foreign object in front of the face is skipped); NaN: none."""
    from scipy.ndimage import map_coordinates

    ys = np.arange(y0, y1, step)
    # the LPS -> index map is affine: map the origin and the three axes once
    a = volume.lps_to_index(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    ax, ay, az = a[1] - a[0], a[2] - a[0], a[3] - a[0]
    ijk = (a[0] + xs[:, None, None, None] * ax + zs[None, :, None, None] * az
           + ys[None, None, :, None] * ay).reshape(-1, 3)
    shape = (xs.size, zs.size, ys.size)
    hu = map_coordinates(np.asarray(volume.hu, dtype=np.float32), [ijk[:, 2], ijk[:, 1], ijk[:, 0]], order=1,
                         cval=-1000.0).reshape(shape)
    above = hu > skin_hu
    n = max(1, int(round(run_mm / step)))
    c = np.cumsum(np.concatenate([np.zeros(shape[:2] + (1,)), above], axis=2), axis=2)
    run = (c[..., n:] - c[..., :-n]) >= n  # a run of n samples above the threshold starts here
    first = np.argmax(run, axis=2)
    ok = run.any(axis=2)
    k = np.clip(first, 1, ys.size - 1)
    h0 = np.take_along_axis(hu, (k - 1)[..., None], 2)[..., 0]
    h1 = np.take_along_axis(hu, k[..., None], 2)[..., 0]
    frac = np.clip((skin_hu - h0) / np.where(h1 != h0, h1 - h0, 1.0), 0.0, 1.0)
    y = ys[k - 1] + frac * step
    y[first == 0] = ys[0]
    return np.where(ok, y, np.nan)


def find_mouth(landmarks: Landmarks, volume=None, *, skin_hu: float | None = None,
               min_groove: float = 1.5, half_depth: float = 0.5) -> Mouth:
    """The mouth slit from the skin surface of the CT (rule in the module notes).

    Parameters
    ----------
    landmarks : Landmarks
        Midline, lip level and stomion.
    volume : craniosim.volume.Volume, optional
        The CT; None gives the fixed box (the decimated skin mesh shows no crease).
    skin_hu : float, optional
        Skin threshold (HU; default :data:`craniosim.segment.SKIN_HU`).
    min_groove : float
        The smallest groove (mm of :func:`~craniosim.landmarks.notch_score`) that counts
        as the lip crease.
    half_depth : float
        The crease ends where its groove is shallower than this share of the midline's.

    Returns
    -------
    Mouth
        Found, or the box with the reason (also logged as a warning).

    Examples
    --------
    >>> from craniosim.phantom import SLIT_HALF_WIDTH_MM
    >>> from craniosim.pipeline import phantom_model
    >>> mouth = Mouth.from_dict(phantom_model().info["mouth"])  # find_mouth on the phantom's CT
    >>> float(mouth.left[0] - mouth.right[0]), 2 * SLIT_HALF_WIDTH_MM  # 1 mm columns, the slit |x| < 20
    (38.0, 40.0)
    >>> find_mouth(phantom_model().landmarks).reason
    'no CT to read the lip crease from'
    """
    def fallback(reason: str) -> Mouth:
        log.warning("mouth slit: %s; the lips are split along the fixed box (half width %g mm, depth %g mm)",
                    reason, BOX_HALF_WIDTH_MM, BOX_DEPTH_MM)
        return Mouth.box(reason)

    if volume is None:
        return fallback("no CT to read the lip crease from")
    if skin_hu is None:
        skin_hu = SKIN_HU
    lm = landmarks
    mid = lm.midline_x if math.isfinite(lm.midline_x) else float(lm.stomion[0])
    lip, ys = float(lm.lip_z), float(lm.stomion[1])
    xs = mid + np.arange(-MOUTH_SEARCH_MM, MOUTH_SEARCH_MM + 0.5, 1.0)
    zs = lip + np.arange(-14.0, 14.01, 0.5)
    prof = _ct_profile(volume, xs, zs, ys - 25.0, ys + 70.0, float(skin_hu))
    good = np.isfinite(prof).all(axis=1)
    score = np.where(good[:, None], notch_score(zs, np.nan_to_num(prof, nan=0.0)), -np.inf)
    i0 = int(np.argmin(np.abs(xs - mid)))
    win = np.abs(zs - lip) <= 3.0
    k0 = int(np.flatnonzero(win)[np.argmax(score[i0, win])])
    s0 = float(score[i0, k0])
    if not s0 >= min_groove:
        return fallback(f"no lip crease at the stomion (groove {s0:.1f} mm < {min_groove:g} mm)")
    thr = max(min_groove, half_depth * s0)
    cols = {i0: k0}
    ends = []
    for sgn in (-1, 1):
        i, k, miss, last = i0, k0, 0, i0
        while True:
            i += sgn
            if i < 0 or i >= xs.size:
                return fallback(f"the lip crease runs past {MOUTH_SEARCH_MM:g} mm from the midline")
            near = np.flatnonzero((np.abs(zs - zs[k]) <= 1.0) & (np.abs(zs - lip) <= 10.0))
            kk = int(near[np.argmax(score[i, near])])
            if score[i, kk] >= thr:
                cols[i], k, miss, last = kk, kk, 0, i
            else:
                miss += 1
                if miss > 1:
                    break
        ends.append(last)
    idx = np.array(sorted(i for i in cols if ends[0] <= i <= ends[1]))
    kz = np.array([cols[i] for i in idx])
    k_lip = int(np.argmin(np.abs(zs - lip)))
    back = np.fmax(prof[idx, k_lip], prof[idx, kz]) + SLIT_MARGIN_MM
    point = lambda i: np.array([xs[i], prof[i, cols[i]], zs[cols[i]]])  # noqa: E731
    return Mouth(True, "ct", point(ends[0]), point(ends[1]), xs[idx], zs[kz], back,
                 depth=float(back[idx == i0][0] - SLIT_MARGIN_MM - ys), groove=s0)


def lip_split(skin_points: np.ndarray, springs: np.ndarray, kind: np.ndarray, landmarks: Landmarks, n_region: int,
              *, mouth: Mouth | None = None, half_width: float = BOX_HALF_WIDTH_MM, depth: float = BOX_DEPTH_MM,
              band: float = BOX_BAND_MM) -> np.ndarray:
    """Which edge springs cross the mouth slit.

    A closed mouth's skin surface runs straight across the lips, so without a cut the
    lower lip drags the upper one when the jaw opens. Only edge springs (any node layer,
    judged by their rays' skin points) whose two ends lie on opposite sides of the lip
    level are candidates. With a found ``mouth`` (:func:`find_mouth`) such a spring is cut
    where its skin edge crosses the lip level between the two commissures, no further
    back than the slit's back there. Without one, the fixed box: both ends within
    ``half_width`` mm of the midline, ``depth`` mm behind the stomion and ``band`` mm of
    the lip level.

    Parameters
    ----------
    skin_points : numpy.ndarray
        (V, 3) region skin vertices (mm).
    springs : numpy.ndarray
        (M, 2) springs (node indices).
    kind : numpy.ndarray
        (M,) ``SPRING_*`` kind of each spring.
    landmarks : Landmarks
        Lip level, stomion and midline.
    n_region : int
        V.
    mouth : Mouth, optional
        The patient's mouth; None or not found: the box.
    half_width, depth, band : float
        The fallback box (mm).

    Returns
    -------
    numpy.ndarray
        (M,) bool, True for the springs to cut.

    Examples
    --------
    >>> lm = Landmarks(0.0, np.array([0.0, -90.0, 0.0]), np.zeros(3), np.zeros(3), {}, midline_x=0.0)
    >>> p = np.array([[-25, -88, 2], [-25, -88, -2], [0, -90, 2], [0, -90, -2]], float)
    >>> e, k = np.array([[0, 1], [2, 3]]), np.zeros(2, np.int8)
    >>> lip_split(p, e, k, lm, 4).tolist()      # the box stops at 22 mm
    [False, True]
    >>> m = Mouth(True, "ct", np.array([-30.0, -87, 0]), np.array([30.0, -87, 0]), np.array([-30.0, 0, 30]),
    ...           np.zeros(3), np.array([-85.0, -88, -85]))
    >>> lip_split(p, e, k, lm, 4, mouth=m).tolist()
    [True, True]
    """
    p = np.asarray(skin_points, dtype=np.float64)
    above = p[:, 2] > landmarks.lip_z
    a, b = springs[:, 0] % n_region, springs[:, 1] % n_region
    cand = (np.asarray(kind) == SPRING_EDGE) & (above[a] != above[b])
    if mouth is not None and mouth.found:
        pa, pb = p[a], p[b]
        dz = pb[:, 2] - pa[:, 2]
        t = np.where(cand, (landmarks.lip_z - pa[:, 2]) / np.where(dz != 0, dz, 1.0), 0.0)
        c = pa + t[:, None] * (pb - pa)  # where the skin edge crosses the lip level
        inside = (c[:, 0] >= mouth.right[0]) & (c[:, 0] <= mouth.left[0])
        inside &= c[:, 1] <= np.interp(c[:, 0], mouth.x, mouth.back)
        return cand & inside
    mid = landmarks.midline_x if np.isfinite(landmarks.midline_x) else landmarks.stomion[0]
    box = (
        (np.abs(p[:, 0] - mid) <= half_width)
        & (p[:, 1] <= landmarks.stomion[1] + depth)
        & (np.abs(p[:, 2] - landmarks.lip_z) <= band)
    )
    return cand & box[a] & box[b]


def torn_triangles(skin_points: np.ndarray, faces: np.ndarray, landmarks: Landmarks, n_region: int, *,
                   mouth: Mouth | None = None, triangles: np.ndarray | None = None) -> np.ndarray:
    """Which triangles lie across the mouth slit: those with an edge of ``faces`` that
    :func:`lip_split` cuts (the MSC springs the lips part along).

    Parameters
    ----------
    skin_points : numpy.ndarray
        (V, 3) region skin vertices (mm).
    faces : numpy.ndarray
        (T, 3) the region's skin triangles (region vertex indices): their edges are judged.
    landmarks : Landmarks
        Lip level, stomion and midline.
    n_region : int
        V.
    mouth : Mouth, optional
        As for :func:`lip_split`.
    triangles : numpy.ndarray, optional
        (P, 3) region vertex triangles to classify (default ``faces``; e.g. the prisms'
        outer triangles).

    Returns
    -------
    numpy.ndarray
        (P,) bool, True for a triangle with a cut edge.

    Examples
    --------
    >>> lm = Landmarks(0.0, np.array([0.0, -90.0, 0.0]), np.zeros(3), np.zeros(3), {}, midline_x=0.0)
    >>> p = np.array([[-2, -90, 2], [2, -90, 2], [0, -90, -2], [0, -90, 6]], float)
    >>> torn_triangles(p, np.array([[0, 1, 2], [0, 1, 3]]), lm, 4).tolist()
    [True, False]
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = f if triangles is None else np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    torn = np.zeros(tri.shape[0], dtype=bool)
    edges = unique_edges(f)
    cut = lip_split(skin_points, edges, np.full(edges.shape[0], SPRING_EDGE), landmarks, n_region, mouth=mouth)
    if not cut.any():
        return torn
    v = n_region
    cut_keys = np.sort(edges[cut], axis=1) @ np.array([v, 1], dtype=np.int64)
    for i, j in ((0, 1), (1, 2), (0, 2)):
        torn |= np.isin(np.minimum(tri[:, i], tri[:, j]) * v + np.maximum(tri[:, i], tri[:, j]), cut_keys)
    return torn


def make_springs(
    nodes: np.ndarray, region_faces: np.ndarray, n_region: int, n_node_layers: int, *, shear: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The springs of the layered lattice.

    Edge springs on node layers ``0 .. L-2`` (node layer ``l`` belongs to tissue layer
    ``l``; the bone layer has none, bone being rigid), vertical springs between node layers
    ``l`` and ``l + 1`` (tissue layer ``l``), and with ``shear`` one diagonal per side face
    per tissue layer, from the lower-numbered vertex of the edge on the outer node layer to
    the higher-numbered one on the inner layer.

    Parameters
    ----------
    nodes : numpy.ndarray
        (L V, 3) node positions (mm).
    region_faces : numpy.ndarray
        (T, 3) region triangles.
    n_region : int
        V.
    n_node_layers : int
        L.
    shear : bool
        Add the side-face diagonals.

    Returns
    -------
    springs : numpy.ndarray
        (M, 2) node index pairs.
    rest : numpy.ndarray
        (M,) rest lengths (mm).
    kind : numpy.ndarray
        (M,) ``SPRING_*``.
    layer : numpy.ndarray
        (M,) tissue layer.

    Examples
    --------
    >>> x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, -1], [1, 0, -1], [0, 1, -1]], float)
    >>> springs, rest, kind, layer = make_springs(x, np.array([[0, 1, 2]]), 3, 2)
    >>> len(springs), kind.tolist().count(SPRING_VERTICAL)   # paper: E + V for two node layers
    (6, 3)
    """
    e = unique_edges(region_faces)
    v = int(n_region)
    nl = n_node_layers - 1
    parts, kinds, lays = [], [], []
    for l in range(nl):  # loop over a handful of layers
        parts.append(e + l * v)
        kinds.append(np.full(e.shape[0], SPRING_EDGE, np.int8))
        lays.append(np.full(e.shape[0], l, np.int32))
    r = np.arange(v, dtype=np.int64)
    for l in range(nl):
        parts.append(np.stack([r + l * v, r + (l + 1) * v], axis=1))
        kinds.append(np.full(v, SPRING_VERTICAL, np.int8))
        lays.append(np.full(v, l, np.int32))
    if shear:
        for l in range(nl):
            parts.append(np.stack([e[:, 0] + l * v, e[:, 1] + (l + 1) * v], axis=1))
            kinds.append(np.full(e.shape[0], SPRING_SHEAR, np.int8))
            lays.append(np.full(e.shape[0], l, np.int32))
    springs = np.concatenate(parts).astype(np.int64)
    x = np.asarray(nodes, dtype=np.float64)
    rest = np.linalg.norm(x[springs[:, 1]] - x[springs[:, 0]], axis=1)
    return springs, rest, np.concatenate(kinds), np.concatenate(lays)
