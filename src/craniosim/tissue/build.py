"""Building the layered model from skin and bone surfaces (:func:`build_tissue`).

The construction steps are described in :mod:`craniosim.tissue`; here each is one small
function over a :class:`Rays` record (the per-ray arrays of the region vertices).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from ..geometry import Mesh, RayScene, closest_points, face_normals, submesh, largest_component_mask, unique_edges, vertex_normals
from ..landmarks import Landmarks, NasalSkeleton, check_landmarks, find_landmarks, region_masks, select_region
from ..segment import PIECE_NAMES, PIECE_NONE
from ..surface import Surfaces
from .elements import (SPRING_EDGE, SPRING_SHEAR, SPRING_VERTICAL, find_mouth, lip_split, make_prisms, make_springs,
                       prism_quality, prism_volumes)
from .materials import Layer, Material, as_layers, layer_fractions, patient_layer_fractions
from .model import TissueModel


#: How a ray's accepted bone hit was found (``Rays.via``).
VIA_CENTRE, VIA_NORMAL, VIA_NEAREST, VIA_NONE = 0, 1, 2, 255
#: Retries toward the nearest bone vertex must run within this angle of the inward skin normal (degrees).
NEAREST_MAX_ANGLE_DEG = 60.0
#: Retries toward the nearest bone run to the nearest point of the bone surface, searched
#: on the triangles about this many nearest bone vertices (:func:`craniosim.geometry.closest_points`).
NEAREST_K = 4
#: The free margin (mm) kept beyond the skin with real bone beneath (``build_tissue(bone_margin=...)``):
#: about one edge of the default 10 000-triangle skin mesh, so that the region's rim rays
#: without bone are one ring deep.
BONE_MARGIN_MM = 5.0
#: Half width (mm) of the band about the midline where the jaw rule of :func:`_choose_rays`
#: applies, and below the lip level the chin's order of candidates.
MIDLINE_BAND_MM = 30.0
#: The order in which :func:`_choose_rays` prefers a ray's candidate directions (their
#: numbers 0-7, most preferred first): the first pass (toward the centre) first.
CANDIDATE_ORDER = (0, 1, 2, 3, 4, 5, 6, 7)
#: The order below the lip level within :data:`MIDLINE_BAND_MM` of the midline (the lower
#: lip and the chin, over the symphysis and the front of the mandibular body): the inward
#: skin normal smoothed over the region (2), then the inward normal (1), then the centre
#: (0). The soft tissue's column stands on the bone beneath it, perpendicular to the
#: tissue layers, as the chin's soft-tissue thickness is measured (pogonion to soft
#: pogonion, along the normal of the chin's profile). The lower centre sits halfway
#: between menton and the lips, above the bony chin, so a ray toward it climbs some 15
#: degrees: on ``vhf_head_ct.nrrd`` the columns under the soft pogonion (z 30.3 mm,
#: pogonion 30.4 mm) reached the symphysis at z 33.8-37.2 mm, 4 of the 5 nearest above
#: the genioplasty cut (z 34.5 mm), on the still mandible, and the chin followed its
#: advancement by 0.25 (MSC) / 0.59 (elastic); along the normal the 7 nearest stand on
#: the chin segment, 1.5-6.4 mm below the cut (0.69 / 0.75). Tried and not taken: the
#: nearest bone vertex first gathered neighbouring columns on one vertex of the convex
#: chin (549 bottom triangles under 0.5 mm^2 against 178); this order over the whole lower
#: face (the sides of the jaw too) cost 45 skin triangles over the lateral mandible (their
#: columns tangle with the cheeks'), 105 dropped against 68.
CANDIDATE_ORDER_CHIN = (2, 1, 0, 3, 5, 4, 6, 7)
#: The least share of its skin triangle's area (along the skin normal) that every
#: cross-section of a skin-to-bone column keeps (:func:`_columns_bad`): below it the
#: column has collapsed, two of its rays ending on one bone point. Such a column's prism
#: splits into a tetrahedron of near-zero volume (a sliver): on ``vhf_head_ct.nrrd`` the
#: retries toward the nearest bone *vertex* ended 98 pairs of neighbouring rays on one
#: vertex, 144 bone triangles and 176 tetrahedra under 1e-6 of the median volume (phantom
#: 49, 74, 80), all in the bottom tissue layer, and the elastic engine's answer had a
#: tail 3.6 mm (p99) from the quadratic reference on the same mesh.
MIN_SECTION = 1e-3
#: The column rules of :func:`build_tissue` (``columns=``) and the default.
COLUMN_RULES = ("inverted", "sound")
COLUMNS_DEFAULT = "inverted"
#: The cost of a folded column (:func:`_columns_bad`) in :func:`_choose_rays`: below that
#: of a ray without bone (100), so a fold is undone where another candidate on bone
#: undoes it, and no attachment is given up for it. (At 1000, as an inverted column, the
#: phantom's Le Fort I carried its cartilaginous nasal tip: pronasale / A point 0.19 ->
#: 0.28.) On vhf 48 prisms stay folded with ``columns="sound"`` (212 with "inverted").
FOLD_COST = 50.0


def _ranks(order: tuple[int, ...]) -> np.ndarray:
    """(8,) preference rank of each candidate number (0 the most preferred)."""
    r = np.empty(len(order))
    r[list(order)] = np.arange(len(order))
    return r


@dataclass(eq=False)
class Rays:
    """One ray per region skin vertex (every array has V rows, region order).

    Attributes
    ----------
    vertex : numpy.ndarray
        (V,) index of the ray's skin vertex in the skin mesh.
    origin : numpy.ndarray
        (V, 3) the skin vertex (mm).
    direction : numpy.ndarray
        (V, 3) unit direction toward the ray's centre.
    upper : numpy.ndarray
        (V,) bool, the ray goes to the upper centre (skin above the lip level).
    reach : numpy.ndarray
        (V,) distance from the skin vertex to its centre (mm).
    thickness : numpy.ndarray
        (V,) skin-to-attachment distance (mm): the accepted hit, else the second-pass fill.
    hit : numpy.ndarray
        (V,) bool, the first pass found an accepted bone hit.
    attachment : numpy.ndarray
        (V,) uint8 bone piece hit (``PIECE_NONE`` without an accepted hit).
    bone_face : numpy.ndarray
        (V,) int64 bone face hit (-1 without an accepted hit).
    miss, backface, too_thick, too_thin : numpy.ndarray
        (V,) bool, why a first-pass hit was rejected.
    via : numpy.ndarray or None
        (V,) uint8, which cast found the accepted hit: :data:`VIA_CENTRE` (the first
        pass), :data:`VIA_NORMAL`, :data:`VIA_NEAREST` (the retries), :data:`VIA_NONE`.
    fractions : numpy.ndarray or None
        (V, L) depth of each node layer as a fraction of ``thickness``.
    found : numpy.ndarray or None
        (V,) bool, patient layer boundaries found in the CT (``patient_layers`` only).
    """

    vertex: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    upper: np.ndarray
    reach: np.ndarray
    thickness: np.ndarray
    hit: np.ndarray
    attachment: np.ndarray
    bone_face: np.ndarray
    miss: np.ndarray
    backface: np.ndarray
    too_thick: np.ndarray
    too_thin: np.ndarray
    fractions: np.ndarray | None = None
    found: np.ndarray | None = None
    via: np.ndarray | None = None
    centre_direction: np.ndarray | None = None
    nose: np.ndarray | None = None

    @property
    def n(self) -> int:
        """V, the number of rays."""
        return int(self.vertex.shape[0])

    def take(self, index: np.ndarray) -> "Rays":
        """The rays selected by an index array.

        Parameters
        ----------
        index : numpy.ndarray
            Indices (or a mask) into the rays.

        Returns
        -------
        Rays
            Every per-ray array indexed alike.
        """
        return dataclasses.replace(self, **{
            f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[index]
            for f in dataclasses.fields(self)
        })

    def nodes(self) -> np.ndarray:
        """The node positions of the rays.

        Returns
        -------
        numpy.ndarray
            (L V, 3) positions (mm): node layer ``l`` of ray ``r`` is node ``l * V + r``.
        """
        depth = self.fractions * self.thickness[:, None]  # (V, L)
        return (self.origin[None, :, :] + self.direction[None, :, :] * depth.T[:, :, None]).reshape(-1, 3)


def _stats(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"min": 0.0, "median": 0.0, "mean": 0.0, "max": 0.0}
    return {
        "min": float(a.min()),
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "max": float(a.max()),
    }


def _check_options(surfaces: Surfaces, fill: str, max_thickness: float, min_thickness: float) -> None:
    if surfaces.bone.n_faces == 0:
        raise ModelError("no bone surface: the segmentation found no bone")
    if surfaces.skin.n_faces == 0:
        raise ModelError("no skin surface: the segmentation found no skin")
    if fill not in ("average", "local"):
        raise ModelError(f"fill must be 'average' or 'local', got {fill!r}")
    if not (max_thickness > min_thickness >= 0):
        raise ModelError(f"need max_thickness > min_thickness >= 0, got {max_thickness}, {min_thickness}")


def _landmarks(surfaces: Surfaces, piece: np.ndarray, landmarks: Landmarks | None, lip_z, upper_centre,
               lower_centre) -> Landmarks:
    """Step 1: the given landmarks (checked, overrides applied) or the automatic ones."""
    skin, bone = surfaces.skin, surfaces.bone
    if landmarks is None:
        return find_landmarks(skin, bone, piece, lip_z=lip_z, upper_centre=upper_centre, lower_centre=lower_centre)
    check_landmarks(landmarks, skin, bone)
    if lip_z is None and upper_centre is None and lower_centre is None:
        return landmarks
    lm = find_landmarks(
        skin,
        bone,
        piece,
        lip_z=landmarks.lip_z if lip_z is None else lip_z,
        upper_centre=landmarks.upper_centre if upper_centre is None else upper_centre,
        lower_centre=landmarks.lower_centre if lower_centre is None else lower_centre,
    )
    lm.source = {
        "lip_z": "user" if lip_z is not None else landmarks.source.get("lip_z", "user"),
        "upper_centre": "user" if upper_centre is not None else landmarks.source.get("upper_centre", "user"),
        "lower_centre": "user" if lower_centre is not None else landmarks.source.get("lower_centre", "user"),
    }
    return lm


def _reindex(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The vertices ``faces`` uses (sorted) and the faces renumbered over them."""
    used = np.unique(faces)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return used, remap[faces]


def _region(skin: Mesh, bone: Mesh, lm: Landmarks, region: str) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: ``(region_vertices (V,), region_faces (T, 3) region-local)``: the largest
    connected piece of the skin triangles whose vertices are all in the region."""
    vmask = select_region(skin, bone, lm, region)
    faces = skin.faces[vmask[skin.faces].all(axis=1)]
    faces = faces[largest_component_mask(faces, skin.n_vertices)]
    if faces.shape[0] == 0:
        raise ModelError(f"region {region!r} holds no skin triangles (is the face inside the bone's vertical extent?)")
    return _reindex(faces, skin.n_vertices)


def _judge(bone: Mesh, t: np.ndarray, hitf: np.ndarray, d: np.ndarray, max_thickness: float,
           min_thickness: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The acceptance rule of a bone hit: ``(ok, miss, backface, too_thick, too_thin)``."""
    bn = face_normals(Mesh(bone.vertices, bone.faces[np.maximum(hitf, 0)]))
    miss = hitf < 0
    back = ~miss & (np.einsum("ij,ij->i", bn, d) > 0)
    thick = ~miss & ~back & (t > max_thickness)
    thin = ~miss & ~back & (t < min_thickness)
    return ~(miss | back | thick | thin), miss, back, thick, thin


def _cast(skin: Mesh, bone: Mesh, piece: np.ndarray, region_vertices: np.ndarray, lm: Landmarks,
          max_thickness: float, min_thickness: float, region: str, scene: RayScene) -> tuple[Rays, float]:
    """Step 3, the first pass: a ray from each region vertex toward its centre, the first
    bone hit accepted unless it is a miss, a backface, too thick or too thin.

    Returns the rays (thickness 0 where rejected) and the seconds spent casting."""
    p = skin.vertices[region_vertices]
    upper = p[:, 2] > lm.lip_z
    centre = np.where(upper[:, None], lm.upper_centre[None, :], lm.lower_centre[None, :])
    vec = centre - p
    dist = np.linalg.norm(vec, axis=1)
    if np.any(dist < 1e-6):
        raise ModelError("a centre point lies on the skin surface")
    d = vec / dist[:, None]
    t0 = time.perf_counter()
    t, hitf = scene.cast(p, d, max_dist=dist)
    t_ray = time.perf_counter() - t0
    ok, miss, back, thick, thin = _judge(bone, t, hitf, d, max_thickness, min_thickness)
    if not ok.any():
        raise ModelError(f"no ray from the {region} region reached the bone: check the centre points and the bone surface")
    rays = Rays(
        vertex=region_vertices,
        origin=p,
        direction=d,
        upper=upper,
        reach=dist,
        thickness=np.where(ok, t, 0.0),
        hit=ok,
        attachment=np.where(ok, piece[np.maximum(hitf, 0)], PIECE_NONE).astype(np.uint8),
        bone_face=np.where(ok, hitf, -1).astype(np.int64),
        miss=miss,
        backface=back,
        too_thick=thick,
        too_thin=thin,
        via=np.where(ok, VIA_CENTRE, VIA_NONE).astype(np.uint8),
        centre_direction=d.copy(),
    )
    return rays, t_ray


def _columns_bad(origin: np.ndarray, direction: np.ndarray, thickness: np.ndarray,
                 levels: int = 9, *, inverted_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The skin-to-bone columns of triangles that turn inside out, collapse or fold.

    ``origin``, ``direction`` are (T, 3, 3) (triangle, corner, xyz; corners in the
    outward order), ``thickness`` (T, 3); the column is checked at ``levels`` evenly
    spaced depths (rays crossing mid-way count). Returns three (T,) bool arrays:
    ``inverted``, a slab between two depths has negative volume (prism_quality's
    ``inverted``); ``collapsed``, a cross-section keeps less than :data:`MIN_SECTION` of
    the skin triangle's area along the skin normal (two of its rays meeting on one bone
    point, or its bone triangle turned over); ``folded``, a slab that is not inverted
    folds over its neighbours (prism_quality's ``overlapping``: a corner's edges
    left-handed, or its two triangles facing opposite ways), which splits into a
    tetrahedron of negative volume. ``inverted_only``: only the first is found (the
    others all False; ``columns="inverted"``, a tenth of the work)."""
    t = origin.shape[0]
    f = np.linspace(0.0, 1.0, levels)
    pts = origin[None] + direction[None] * (f[:, None, None] * thickness[None])[..., None]  # (levels, T, 3, 3)
    prisms, _ = make_prisms(np.arange(3 * t, dtype=np.int64).reshape(t, 3), 3 * t, levels)
    if inverted_only:
        inverted = (prism_volumes(pts.reshape(-1, 3), prisms) < 0).reshape(levels - 1, t).any(axis=0)
        return inverted, np.zeros(t, dtype=bool), np.zeros(t, dtype=bool)
    q = prism_quality(pts.reshape(-1, 3), prisms)
    inverted = q["inverted"].reshape(levels - 1, t).any(axis=0)
    n = np.cross(pts[:, :, 1] - pts[:, :, 0], pts[:, :, 2] - pts[:, :, 0])  # (levels, T, 3)
    section = np.einsum("ltk,tk->lt", n, n[0])  # twice the area times twice the skin's, along its normal
    collapsed = (section < MIN_SECTION * section[0][None]).any(axis=0)
    return inverted, collapsed, q["overlapping"].reshape(levels - 1, t).any(axis=0)


def _choose_rays(skin: Mesh, bone: Mesh, piece: np.ndarray, rays: Rays, region_faces: np.ndarray, lm: Landmarks,
                 scene: RayScene, max_thickness: float, min_thickness: float, rounds: int = 40,
                 nasal: tuple[np.ndarray, np.ndarray] | None = None, columns: str = "inverted") -> dict[str, int]:
    """Step 3b, the retries: give every ray the direction that reaches real bone without
    turning its neighbours' prisms inside out.

    Each ray has a few candidate directions, each cast once and its hit judged by the
    first pass's rule (:func:`_judge`), by one more (a retry runs within 90° of the
    first-pass direction) and by the jaw rule (within 30 mm of the midline a retry above
    the lip level never lands on the mandible, one below never on the skull: the upper
    lip hangs from the maxilla, the lower lip from the mandible):

    0. toward the centre (the first pass);
    1. along the inward skin normal; 2. along the inward normal smoothed over the region
       (three rounds of one-ring averaging); 3. halfway between 0 and 2;
    4. toward the nearest point of the bone surface within ``max_thickness`` (when that
       runs within :data:`NEAREST_MAX_ANGLE_DEG` of the inward normal; neighbouring rays
       reach distinct points where the nearest bone vertex would be shared); 5. the same
       toward the nearest point of the ray's own jaw (skull above the lip level, mandible
       below);
    6., 7. no bone: the fill depth (the mean first-pass thickness) along 0 or 2.

    A ray's cost is ``1000 × (its triangles whose skin-to-bone column inverts or
    collapses, :func:`_columns_bad`, checked at nine depths, with the neighbours as they
    stand) + 100 × (no bone) + 50 × (its triangles whose column folds,
    :data:`FOLD_COST`) + the
    candidate's rank``: no inverted column first, then real bone, then the preferred
    direction -- the first pass, but over the chin (below the lip level, within
    :data:`MIDLINE_BAND_MM` of the midline) the smoothed inward normal (the orders:
    :data:`CANDIDATE_ORDER`, :data:`CANDIDATE_ORDER_CHIN`).
    Every ray starts on its cheapest candidate with bone (the first pass where it hit);
    rounds of local improvement then move the rays whose best candidate is cheaper than
    their current one, an independent set of them per round (a ray moves when its gain,
    ties broken by index, beats every moving neighbour's), until no ray gains or after
    ``rounds`` rounds. A move never adds an inverted column (one costs more than any
    change of the rest), so every round lowers the total cost and the search ends; the
    result is deterministic. A column still inverted then (a tangle no single ray's move
    undoes) drops its skin triangle in step 6: on ``vhf_head_ct.nrrd`` 69 of about 2 050
    triangles, against 29 for the first pass alone (starting from the first pass instead
    ends with 10, but the 5 mm margin then drops 240 vertices for want of bone, the
    cheeks keeping 134 of their 248).

    More candidates are not better: adding five blends (0 + 1, 2 × 0 + 2, 0 + 2 × 2,
    2 + 4, 0 + 5) lifted vhf to 97.3 % and dropped 10 triangles fewer, but reached the
    maxilla from the phantom's cartilaginous nasal tip, so that a Le Fort I carried the
    tip (pronasale / A point 0.19 → 0.49, published 0.17-0.25).

    The nose rule (``nasal = (nose_ray, skeleton_face)``, from :func:`_nasal_rule`): a
    ray of the external nose accepts only a hit on the nasal skeleton (bone above the
    Le Fort I line); its candidates 4 and 5 run toward the centre of the nearest face
    of the nasal skeleton (within ``max_thickness``, without the angle limit: the nose's
    columns lean up and back to the nasal bones and the piriform rim), 1 and 3 halfway
    between that and 2 or 0; a nose ray without such bone keeps no bone at all.

    Returns the counts of rays on bone found by a retry, by kind (``normal``:
    1-3, ``nearest``: 4-5)."""
    import scipy.sparse as sp

    v = rays.n
    normals = vertex_normals(skin)[rays.vertex]
    inward = -normals if np.einsum("ij,ij->", normals, rays.direction) < 0 else normals
    e = unique_edges(region_faces, v)
    adj = sp.coo_matrix((np.ones(2 * e.shape[0]), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(v, v)).tocsr()

    def unit(x: np.ndarray) -> np.ndarray:
        return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)

    smooth = inward.copy()
    for _ in range(3):
        smooth = unit(smooth + adj @ smooth)
    c = rays.centre_direction
    from scipy.spatial import cKDTree
    from ..segment import PIECE_MANDIBLE, PIECE_SKULL

    def toward_nearest(points: np.ndarray, mesh: Mesh, sel: np.ndarray) -> np.ndarray:
        """(V, 3) unit directions toward the nearest of ``points`` (``columns="inverted"``)
        or the nearest point of ``mesh`` (``"sound"``; NaN: none near or off the normal)."""
        out = np.full((v, 3), np.nan)
        sel = np.flatnonzero(sel)
        if points.shape[0] == 0 or mesh.n_faces == 0 or sel.size == 0:
            return out
        if columns == "sound":
            fc, bc, dist = closest_points(mesh, rays.origin[sel], k=NEAREST_K)
            target = (mesh.vertices[mesh.faces[fc]] * bc[:, :, None]).sum(axis=1)
            found = (dist <= max_thickness) & (dist > 0)
        else:
            dist, near = cKDTree(points).query(rays.origin[sel], distance_upper_bound=max_thickness)
            found = np.isfinite(dist) & (dist > 0)
            target = points[np.minimum(near, points.shape[0] - 1)]
        sel, dist, target = sel[found], dist[found], target[found]
        nd = (target - rays.origin[sel]) / dist[:, None]
        good = np.einsum("ij,ij->i", nd, inward[sel]) >= np.cos(np.radians(NEAREST_MAX_ANGLE_DEG))
        out[sel[good]] = nd[good]
        return out

    vpiece = np.zeros(bone.n_vertices, dtype=np.uint8)
    vpiece[bone.faces.ravel()] = np.repeat(piece, 3)
    own = np.where(rays.upper, PIECE_SKULL, PIECE_MANDIBLE)
    nearest = toward_nearest(bone.vertices, bone, np.ones(v, dtype=bool))
    own_jaw = toward_nearest(bone.vertices[vpiece == PIECE_SKULL], submesh(bone, piece == PIECE_SKULL), own == PIECE_SKULL)
    lower = toward_nearest(bone.vertices[vpiece == PIECE_MANDIBLE], submesh(bone, piece == PIECE_MANDIBLE),
                           own == PIECE_MANDIBLE)
    own_jaw[own == PIECE_MANDIBLE] = lower[own == PIECE_MANDIBLE]
    nose_ray = np.zeros(v, dtype=bool) if nasal is None else nasal[0]
    if nose_ray.any():
        # toward the nearest skeleton face's centre: a ray at a vertex or an edge may
        # graze past the surface
        sk_points = bone.vertices[bone.faces[nasal[1]]].mean(axis=1)
        to_sk = np.full((v, 3), np.nan)
        sel = np.flatnonzero(nose_ray)
        if sk_points.shape[0]:
            dist, near = cKDTree(sk_points).query(rays.origin[sel], distance_upper_bound=max_thickness)
            found = np.isfinite(dist) & (dist > 0)
            to_sk[sel[found]] = (sk_points[near[found]] - rays.origin[sel[found]]) / dist[found, None]
        nearest[nose_ray] = own_jaw[nose_ray] = to_sk[nose_ray]
    dirs = [c, inward, smooth, unit(c + smooth), nearest, own_jaw, c, smooth]
    if nose_ray.any():
        # a nose ray's straight candidates mostly reach the maxilla through the nasal
        # cavity: blends toward its skeleton give its neighbours' columns room to agree
        blend = np.where(np.isfinite(to_sk), to_sk, 0.0)
        for k, base_dir in ((1, smooth), (3, c)):
            mixed = unit(base_dir + blend)
            dirs[k] = np.where(nose_ray[:, None] & np.isfinite(to_sk), mixed, dirs[k])
    k_all = len(dirs)
    dirs = np.stack(dirs, axis=1)  # (V, K, 3)
    valid = np.isfinite(dirs).all(axis=2)
    dirs = np.nan_to_num(dirs)
    ok = np.zeros((v, k_all), dtype=bool)
    t = np.zeros((v, k_all))
    face = np.full((v, k_all), -1, dtype=np.int64)
    ok[:, 0], t[:, 0], face[:, 0] = rays.hit, rays.thickness, rays.bone_face
    mid = lm.midline_x if np.isfinite(lm.midline_x) else float(np.median(rays.origin[:, 0]))
    near_mid = np.abs(rays.origin[:, 0] - mid) < MIDLINE_BAND_MM
    wrong_jaw = np.where(rays.upper, PIECE_MANDIBLE, PIECE_SKULL)
    for k in range(1, 6):
        idx = np.flatnonzero(valid[:, k])
        if idx.size == 0:
            continue
        tk, fk = scene.cast(rays.origin[idx], dirs[idx, k], max_dist=np.full(idx.size, max_thickness))
        okk = _judge(bone, tk, fk, dirs[idx, k], max_thickness, min_thickness)[0]
        okk &= np.einsum("ij,ij->i", dirs[idx, k], c[idx]) > 0
        okk &= ~(near_mid[idx] & (piece[np.maximum(fk, 0)] == wrong_jaw[idx]))
        if nose_ray.any():
            okk &= ~nose_ray[idx] | nasal[1][np.maximum(fk, 0)]
        ok[idx, k], t[idx, k], face[idx, k] = okk, np.where(okk, tk, 0.0), np.where(okk, fk, -1)
    mean_t = float(rays.thickness[rays.hit].mean())
    t[:, 6] = t[:, 7] = np.minimum(mean_t, 0.9 * rays.reach)
    valid &= ok | (np.arange(k_all) >= 6)[None, :]
    valid[:, 7] &= np.einsum("ij,ij->i", smooth, c) > 0  # a fill, too, never runs away from its centre
    chin = ~rays.upper & near_mid
    rank = np.where(chin[:, None], _ranks(CANDIDATE_ORDER_CHIN)[None, :k_all], _ranks(CANDIDATE_ORDER)[None, :k_all])
    base = np.where(valid, 100.0 * ~ok + rank, np.inf)
    choice = np.argmin(base, axis=1)  # start on bone wherever a candidate finds it
    # each triangle corner against the two other corners as they stand
    tri = region_faces
    corner = np.repeat(np.arange(3)[None, :], tri.shape[0], axis=0).ravel()
    owner = tri.ravel()
    tri_of = np.repeat(np.arange(tri.shape[0]), 3)
    ranks = np.arange(v) / max(v, 1)
    # a ray's counts depend only on the choices of its triangles' other corners: after the
    # first round only the rays sharing a triangle with a ray that moved are counted again
    cnt = np.zeros((v, k_all))
    fold = np.zeros((v, k_all))
    dirty = np.ones(v, dtype=bool)
    for _ in range(rounds):
        cur_d = dirs[np.arange(v), choice]
        cur_t = t[np.arange(v), choice]
        sel = np.flatnonzero(dirty[owner])
        cnt[dirty] = 0.0
        fold[dirty] = 0.0
        own, cor, tris = owner[sel], corner[sel], tri[tri_of[sel]]
        j = np.arange(sel.size)
        for k in range(k_all):
            o = rays.origin[tris]
            d = cur_d[tris]
            th = cur_t[tris]
            d[j, cor] = dirs[own, k]
            th[j, cor] = t[own, k]
            inverted, collapsed, folded = _columns_bad(o, d, th, inverted_only=columns != "sound")
            if columns == "sound":
                np.add.at(cnt[:, k], own, inverted | collapsed)
                np.add.at(fold[:, k], own, folded)
            else:
                np.add.at(cnt[:, k], own, inverted)
        cost = 1000.0 * cnt + FOLD_COST * fold + base
        best = np.argmin(cost, axis=1)
        gain = cost[np.arange(v), choice] - cost[np.arange(v), best]
        moving = gain > 0
        if not moving.any():
            break
        prio = np.where(moving, gain + ranks, -1.0)
        beat = np.full(v, -1.0)
        np.maximum.at(beat, e[:, 0], prio[e[:, 1]])
        np.maximum.at(beat, e[:, 1], prio[e[:, 0]])
        go = moving & (prio > beat)
        choice[go] = best[go]
        dirty = np.zeros(v, dtype=bool)
        dirty[tri[go[tri].any(axis=1)].ravel()] = True
    r = np.arange(v)
    rays.direction = dirs[r, choice].copy()
    rays.thickness = np.where(ok[r, choice], t[r, choice], 0.0)
    rays.hit = ok[r, choice].copy()
    rays.bone_face = np.where(rays.hit, face[r, choice], -1).astype(np.int64)
    rays.attachment = np.where(rays.hit, piece[np.maximum(rays.bone_face, 0)], PIECE_NONE).astype(np.uint8)
    via = np.array([VIA_CENTRE, VIA_NORMAL, VIA_NORMAL, VIA_NORMAL, VIA_NEAREST, VIA_NEAREST, VIA_NONE, VIA_NONE], dtype=np.uint8)
    rays.via = np.where(rays.hit, via[choice], VIA_NONE).astype(np.uint8)
    return {"normal": int((rays.via == VIA_NORMAL).sum()), "nearest": int((rays.via == VIA_NEAREST).sum()),
            "rounds": _ + 1}


def _nasal_rule(bone: Mesh, piece: np.ndarray, rays: Rays, nose: NasalSkeleton | None
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Step 3a, the nose rule: ``(nose_ray, skeleton_face)`` -- (V,) the rays from the
    external nose's skin but the columella (:meth:`NasalSkeleton.columella`: it stands on
    the caudal septum, which rests on the anterior nasal spine, and keeps the bone its
    ray reaches), (F,) the bone faces of the nasal skeleton (skull piece, every
    corner above ``nose.floor``) -- and the first pass's hits of nose rays elsewhere
    (the maxilla below the Le Fort I line, through the nasal cavity) undone (the build
    counts them: ``info["nose"]["first_pass_rejected"]``). None without ``nose`` or when
    no ray is the nose's.

    Opt-in, not clean: every midface column runs down toward the upper centre below the
    nose (the default build's nose columns on ``vhf_head_ct.nrrd``: elevation median
    -26 degrees), so a nose column that rises to the skeleton crosses a neighbour's that
    descends (in the tangled triangles with both: +27 against -20 degrees), and more skin
    triangles are dropped (vhf 85 against 69, phantom 103 against 83). Keeping each nose
    candidate's heading and turning it up to the skeleton, letting a nose column keep the
    default's column, or giving tangled nose columns back the default's did not build
    clean with the gained rows kept (``docs/history.md``, *The nose rule, built clean?*)."""
    if nose is None:
        return None
    from ..segment import PIECE_SKULL

    nose_ray = nose.skin(rays.origin) & ~nose.columella(rays.origin)
    if not nose_ray.any():
        return None
    corner_up = nose.above(bone.vertices)[bone.faces].all(axis=1)
    skeleton = corner_up & (piece == PIECE_SKULL)
    wrong = nose_ray & rays.hit & ~skeleton[np.maximum(rays.bone_face, 0)]
    rays.hit = rays.hit & ~wrong
    rays.thickness = np.where(wrong, 0.0, rays.thickness)
    rays.bone_face = np.where(wrong, -1, rays.bone_face).astype(np.int64)
    rays.attachment = np.where(wrong, PIECE_NONE, rays.attachment).astype(np.uint8)
    rays.via = np.where(wrong, VIA_NONE, rays.via).astype(np.uint8)
    return nose_ray, skeleton


def _limit_to_bone(rays: Rays, region_faces: np.ndarray, bone_margin: float | None,
                   region: str) -> tuple[Rays, np.ndarray, int]:
    """Step 3c: keep the skin with real bone beneath plus a free margin: a vertex without
    an accepted hit farther than ``bone_margin`` mm from every vertex with one is
    dropped with its triangles (then the largest connected piece is kept).

    Returns ``(rays, region_faces, vertices dropped)``."""
    if bone_margin is None or rays.hit.all():
        return rays, region_faces, 0
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(rays.origin[rays.hit]).query(rays.origin[~rays.hit], distance_upper_bound=bone_margin)
    keep_v = rays.hit.copy()
    keep_v[~rays.hit] = np.isfinite(dist)
    faces = region_faces[keep_v[region_faces].all(axis=1)]
    faces = faces[largest_component_mask(faces, rays.n)]
    if faces.shape[0] == 0:
        raise ModelError(f"region {region!r}: no skin triangle has bone beneath it")
    used, faces = _reindex(faces, rays.n)
    return rays.take(used), faces, rays.n - int(used.size)


def _fill(rays: Rays, fill: str, fill_radius: float, nose: np.ndarray | None = None) -> float:
    """Step 4, the second pass (after the retries, only the free margin is left): rays
    without an accepted hit get, along their direction, the mean accepted thickness
    (``"average"``, the paper's rule) or the mean of the accepted hits within
    ``fill_radius`` mm on the skin (``"local"``, the default), never more than 90 % of the
    way to the centre. With ``"local"`` the rays of the nose's skin (``nose``, (n,) bool)
    keep the mean: under the nose lies the nasal cavity, no bone by anatomy, so the depth
    of the bone beside it (the maxilla's, the cheeks') is no estimate of theirs. Returns
    the mean."""
    ok = rays.hit
    acc = rays.thickness[ok]
    mean_t = float(acc.mean())
    fill_t = np.full(rays.n, mean_t)
    if fill == "local":
        from scipy.spatial import cKDTree

        need = np.flatnonzero(~ok if nose is None else ~ok & ~np.asarray(nose, dtype=bool))
        if need.size:
            tree = cKDTree(rays.origin[ok])
            k = int(min(64, ok.sum()))
            dd, ii = tree.query(rays.origin[need], k=k, distance_upper_bound=fill_radius)
            dd = dd.reshape(need.size, k)
            ii = ii.reshape(need.size, k)
            good = np.isfinite(dd)
            vals = np.where(good, acc[np.minimum(ii, acc.size - 1)], 0.0)
            cnt = good.sum(axis=1)
            fill_t[need] = np.where(cnt > 0, vals.sum(axis=1) / np.maximum(cnt, 1), mean_t)
    fill_t = np.minimum(fill_t, 0.9 * rays.reach)  # never past the centre
    rays.thickness = np.where(ok, rays.thickness, fill_t)
    return mean_t


def _orient(rays: Rays, region_faces: np.ndarray) -> tuple[np.ndarray, bool]:
    """The region's skin faces facing outward (away from the centres): flipped if not."""
    fn = face_normals(Mesh(rays.origin, region_faces), unit=False)
    flipped = bool(np.einsum("ij,ij->i", fn, rays.direction[region_faces].mean(axis=1)).sum() > 0)
    return (region_faces[:, [0, 2, 1]] if flipped else region_faces), flipped


def _place_layers(rays: Rays, layers: tuple[Layer, ...], patient_layers: bool, volume) -> None:
    """Step 5: the node layers' depths along each ray (default shares or from the CT)."""
    if patient_layers:
        rays.fractions, rays.found = patient_layer_fractions(volume, rays.origin, rays.direction, rays.thickness, layers)
    else:
        rays.fractions = layer_fractions(rays.thickness, layers)


def _prisms(rays: Rays, region_faces: np.ndarray, n_node_layers: int, drop_inverted: bool, region: str):
    """Step 6: prisms, dropping (a few rounds) the skin triangles whose prisms invert.

    Returns ``(rays, region_faces, nodes, prisms, prism_layer, quality, dropped)``."""
    dropped = 0
    for _ in range(4):
        nodes = rays.nodes()
        prisms, prism_layer = make_prisms(region_faces, rays.n, n_node_layers)
        q = prism_quality(nodes, prisms)
        bad = q["inverted"].reshape(n_node_layers - 1, -1).any(axis=0)
        if not drop_inverted or not bad.any():
            break
        keep = ~bad
        keep[keep] = largest_component_mask(region_faces[keep], rays.n)
        dropped += int((~keep).sum())
        if not keep.any():
            raise ModelError(f"region {region!r}: every prism is inverted (check the centre points)")
        used, region_faces = _reindex(region_faces[keep], rays.n)
        rays = rays.take(used)
    else:  # the last round dropped triangles: the elements of what is left
        nodes = rays.nodes()
        prisms, prism_layer = make_prisms(region_faces, rays.n, n_node_layers)
        q = prism_quality(nodes, prisms)
    return rays, region_faces, nodes, prisms, prism_layer, q, dropped


def build_tissue(
    surfaces: Surfaces,
    *,
    landmarks: Landmarks | None = None,
    lip_z: float | None = None,
    upper_centre=None,
    lower_centre=None,
    region: str = "face",
    layers=None,
    fill: str = "local",
    fill_radius: float = 15.0,
    max_thickness: float = 40.0,
    min_thickness: float = 0.5,
    shear: bool = False,
    volume=None,
    patient_layers: bool = False,
    materials: dict[str, Material] | None = None,
    drop_inverted: bool = True,
    split_lips: bool = True,
    retry: bool = True,
    bone_margin: float | None = BONE_MARGIN_MM,
    nose: NasalSkeleton | None = None,
    columns: str = COLUMNS_DEFAULT,
) -> TissueModel:
    """Build the layered prism model from skin and bone surfaces (paper section 2).

    The steps are those of the :mod:`craniosim.tissue` notes: landmarks, region, rays
    (first and second pass), layers, prisms, springs.

    Parameters
    ----------
    surfaces : Surfaces
        Skin and bone surfaces (mm, LPS) with the bone piece of each bone face.
    landmarks : Landmarks, optional
        Used as given (checked; ``lip_z`` / centres override its fields); default: found
        automatically (:func:`craniosim.landmarks.find_landmarks`).
    lip_z : float, optional
        Lip level (stomion height, LPS z in mm).
    upper_centre, lower_centre : array_like, optional
        (3,) ray centres in the upper and lower jaw (mm).
    region : str
        ``"face"``, ``"lower-face"`` or ``"whole-head"``.
    layers : int or sequence of Layer, optional
        Node-layer count or the tissue layers (default: the paper's three node layers).
    fill : str
        Second pass, for rays with no bone hit: ``"local"`` (default: the mean depth of
        the bone found within ``fill_radius`` on the skin; the nose's rays the mean) or
        ``"average"`` (the paper's rule: the mean depth of every ray with a hit).
    fill_radius : float
        Radius of the local average (mm).
    max_thickness, min_thickness : float
        Bone hits deeper / shallower than this are rejected (mm).
    shear : bool
        Add one diagonal spring per prism side face.
    volume : Volume, optional
        The CT, needed with ``patient_layers``.
    patient_layers : bool
        Place the layer boundaries at the fat / muscle transitions along each ray.
    materials : dict of str to Material, optional
        Layer materials replaced by layer name.
    drop_inverted : bool
        Drop the skin triangles whose prisms invert (counted in ``info``).
    split_lips : bool
        Cut the edge springs across the mouth slit (:func:`~craniosim.tissue.lip_split`), found
        on the CT ``volume`` from commissure to commissure (:func:`~craniosim.tissue.find_mouth`;
        without ``volume`` or a crease: the fixed box, with a warning); ``info["mouth"]``
        holds the commissures.
    retry : bool
        Let every ray choose among candidate directions (inward skin normal, smoothed
        normal, nearest bone; :func:`_choose_rays`) before any fill.
    bone_margin : float or None
        Keep only the skin with real bone beneath plus this free margin (mm; default
        :data:`BONE_MARGIN_MM`); None keeps the whole region (the paper: every vertex
        without bone gets the fill).
    nose : NasalSkeleton, optional
        The external nose and its skeleton (:class:`craniosim.landmarks.NasalSkeleton`;
        :func:`craniosim.pipeline.build_model` gives it from the cephalometry): the
        nose's columns end on the nasal skeleton above the Le Fort I line or on no bone
        (:func:`_nasal_rule`); None: every column takes the bone its ray reaches.
    columns : str
        Which skin-to-bone columns the ray choice avoids (:data:`COLUMN_RULES`):
        ``"inverted"`` (default) those that turn inside out, the retries toward the
        nearest bone vertex; ``"sound"`` also those that collapse (two rays on one bone
        point: sliver tetrahedra) and, where a candidate on bone allows, those that fold,
        the retries toward the nearest point of the bone surface (see :data:`MIN_SECTION`).

    Returns
    -------
    TissueModel
        The model; counts, quality numbers and timings in ``info``.

    Raises
    ------
    ModelError
        For empty surfaces, bad options or landmarks, or a region without bone behind it.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> m = phantom_model()  # the phantom's surfaces are m.skin, m.bone, m.bone_piece
    >>> model = build_tissue(Surfaces(m.skin, m.bone, m.bone_piece), layers=4)
    >>> [layer.name for layer in model.layers], model.nodes.shape[0] == 4 * model.n_region
    (['dermis', 'fat', 'muscle'], True)
    """
    t0 = time.perf_counter()
    skin, bone, piece = surfaces.skin, surfaces.bone, np.asarray(surfaces.bone_piece).reshape(-1)
    _check_options(surfaces, fill, max_thickness, min_thickness)
    if columns not in COLUMN_RULES:
        raise ModelError(f"unknown column rule {columns!r}: choose one of {', '.join(COLUMN_RULES)}")
    lay = as_layers(layers, materials)
    if patient_layers and volume is None:
        raise ModelError("patient_layers needs the CT volume")
    lm = _landmarks(surfaces, piece, landmarks, lip_z, upper_centre, lower_centre)
    t_lm = time.perf_counter()
    region_vertices, rfaces = _region(skin, bone, lm, region)
    scene = RayScene(bone)
    rays, t_ray = _cast(skin, bone, piece, region_vertices, lm, max_thickness, min_thickness, region, scene)
    first_hits = int(rays.hit.sum())
    t0r = time.perf_counter()
    hit_before = rays.hit.copy()
    nasal = _nasal_rule(bone, piece, rays, nose)
    n_nasal_rejected = int((hit_before & ~rays.hit).sum())
    rays.nose = np.zeros(rays.n, dtype=bool) if nasal is None else nasal[0].copy()
    rfaces, flipped = _orient(rays, rfaces)
    retries = (_choose_rays(skin, bone, piece, rays, rfaces, lm, scene, max_thickness, min_thickness, nasal=nasal,
                            columns=columns)
               if retry else {"normal": 0, "nearest": 0})
    n_before = rays.n
    rays, rfaces, n_no_bone = _limit_to_bone(rays, rfaces, bone_margin, region)
    t_ray += time.perf_counter() - t0r
    mean_t = _fill(rays, fill, fill_radius, region_masks(rays.origin, lm)["nose"] if fill == "local" else None)
    _place_layers(rays, lay, patient_layers, volume)
    nl = len(lay) + 1
    rays, rfaces, nodes, prisms, prism_layer, q, dropped = _prisms(rays, rfaces, nl, drop_inverted, region)
    v = rays.n
    node_layer = np.repeat(np.arange(nl, dtype=np.int32), v)
    springs, rest, kind, slayer = make_springs(nodes, rfaces, v, nl, shear=shear)
    n_split = 0
    mouth = find_mouth(lm, volume) if split_lips else None
    if split_lips:
        cut = lip_split(rays.origin, springs, kind, lm, v, mouth=mouth)
        n_split = int(cut.sum())
        springs, rest, kind, slayer = springs[~cut], rest[~cut], kind[~cut], slayer[~cut]
    t_end = time.perf_counter()

    ok, thickness = rays.hit, rays.thickness
    first_ok = ~(rays.miss | rays.backface | rays.too_thick | rays.too_thin)
    share = {"overall": float(ok.mean())}
    for name, mask in region_masks(rays.origin, lm).items():
        mask = np.asarray(mask, dtype=bool)
        share[name] = float(ok[mask].mean()) if mask.any() else None
    info = {
        "region": region,
        "region_vertices": v,
        "region_triangles": int(rfaces.shape[0]),
        "region_edges": int(unique_edges(rfaces).shape[0]),
        "lip_split_springs": n_split,
        "mouth": None if mouth is None else mouth.to_dict(),
        "skin_vertices": int(skin.n_vertices),
        "skin_triangles": int(skin.n_faces),
        "bone_vertices": int(bone.n_vertices),
        "bone_triangles": int(bone.n_faces),
        "skin_faces_flipped": flipped,
        "triangles_dropped_inverted": dropped,
        "nodes": int(nodes.shape[0]),
        "node_layers": nl,
        "springs": int(springs.shape[0]),
        "springs_by_kind": {
            "edge": int((kind == SPRING_EDGE).sum()),
            "vertical": int((kind == SPRING_VERTICAL).sum()),
            "shear": int((kind == SPRING_SHEAR).sum()),
        },
        "prisms": int(prisms.shape[0]),
        "prisms_degenerate": int(q["degenerate"].sum()),
        "prisms_inverted": int(q["inverted"].sum()),
        "prisms_overlapping": int(q["overlapping"].sum()),
        "rays_upper": int(rays.upper.sum()),
        "rays_lower": int((~rays.upper).sum()),
        "hits": int(ok.sum()),
        "first_pass_hits": first_hits,
        "retried_hits": {**retries, "kept": {"normal": int((rays.via == VIA_NORMAL).sum()),
                                              "nearest": int((rays.via == VIA_NEAREST).sum())},
                         # first-pass hits that took another direction (to untangle a column) or a fill
                         "from_first_pass_hits": {"retry": int((first_ok & ok & (rays.via != VIA_CENTRE)).sum()),
                                                  "fill": int((first_ok & ~ok).sum())}},
        "retry": bool(retry),
        "columns": columns,
        "bone_margin_mm": None if bone_margin is None else float(bone_margin),
        "dropped_no_bone": n_no_bone,
        "nose": None if nose is None else {
            **nose.to_dict(), "columns": int(rays.nose.sum()), "first_pass_rejected": n_nasal_rejected,
            "on_skeleton": int((rays.nose & ok).sum()), "free": int((rays.nose & ~ok).sum())},
        "region_vertices_cast": n_before,
        "attachment_share": share,
        "rejected": {
            "miss": int(rays.miss.sum()),
            "backface": int(rays.backface.sum()),
            "too_thick": int(rays.too_thick.sum()),
            "too_thin": int(rays.too_thin.sum()),
        },
        "fills": int((~ok).sum()),
        "hit_fraction": float(ok.mean()),
        "fill": fill,
        "fill_radius_mm": float(fill_radius),
        "fill_thickness_mm": mean_t if fill == "average" else _stats(thickness[~ok]),
        "max_thickness_mm": float(max_thickness),
        "min_thickness_mm": float(min_thickness),
        "thickness_hits_mm": _stats(thickness[ok]),
        "thickness_mm": _stats(thickness),
        "attachment": {PIECE_NAMES[k]: int((rays.attachment == k).sum()) for k in PIECE_NAMES},
        "shear": bool(shear),
        "patient_layers": bool(patient_layers),
        "patient_layers_found": None if rays.found is None else int(rays.found.sum()),
        "layers": [l.to_dict() for l in lay],
        "landmarks": lm.to_dict(),
        "timing_s": {"landmarks": t_lm - t0, "rays": t_ray, "tissue": t_end - t0},
    }
    return TissueModel(
        nodes=nodes,
        node_layer=node_layer,
        prisms=prisms,
        prism_layer=prism_layer,
        springs=springs,
        spring_rest=rest,
        spring_kind=kind,
        spring_layer=slayer,
        layers=lay,
        region_vertices=rays.vertex.astype(np.int64),
        region_faces=rfaces.astype(np.int64),
        attachment=rays.attachment,
        bone_face=rays.bone_face,
        thickness=thickness,
        hit=ok,
        skin=skin,
        bone=bone,
        bone_piece=piece,
        landmarks=lm,
        info=info,
        ray_dir=rays.direction,
    )
