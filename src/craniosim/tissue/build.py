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
from ..geometry import Mesh, RayScene, face_normals, largest_component_mask, unique_edges, vertex_normals
from ..landmarks import Landmarks, check_landmarks, find_landmarks, region_masks, select_region
from ..segment import PIECE_NAMES, PIECE_NONE
from ..surface import Surfaces
from .elements import (SPRING_EDGE, SPRING_SHEAR, SPRING_VERTICAL, find_mouth, lip_split, make_prisms, make_springs,
                       prism_quality)
from .materials import Layer, Material, as_layers, layer_fractions, patient_layer_fractions
from .model import TissueModel


#: How a ray's accepted bone hit was found (``Rays.via``).
VIA_CENTRE, VIA_NORMAL, VIA_NEAREST, VIA_NONE = 0, 1, 2, 255
#: Retries toward the nearest bone vertex must run within this angle of the inward skin normal (degrees).
NEAREST_MAX_ANGLE_DEG = 60.0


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


def _retry(skin: Mesh, bone: Mesh, piece: np.ndarray, rays: Rays, scene: RayScene, max_thickness: float,
           min_thickness: float) -> dict[str, int]:
    """Step 3b, the retries: every ray without an accepted hit is cast again, first along
    the inward skin normal, then toward the nearest bone vertex (only if that direction
    is within :data:`NEAREST_MAX_ANGLE_DEG` of the inward normal), each hit judged by the
    first pass's rule (:func:`_judge`) and by one more: the retried ray runs within 90°
    of its first-pass direction. Accepted retries replace the ray's direction.

    Returns the counts of accepted retries by kind."""
    counts = {"normal": 0, "nearest": 0}
    need = np.flatnonzero(~rays.hit)
    if need.size == 0:
        return counts
    normals = vertex_normals(skin)[rays.vertex]
    inward = -normals if np.einsum("ij,ij->", normals, rays.direction) < 0 else normals
    p = rays.origin

    def accept(idx: np.ndarray, d: np.ndarray, limit: np.ndarray, via: int) -> np.ndarray:
        t, hitf = scene.cast(p[idx], d, max_dist=limit)
        ok = _judge(bone, t, hitf, d, max_thickness, min_thickness)[0]
        ok &= np.einsum("ij,ij->i", d, rays.centre_direction[idx]) > 0  # never away from the centre
        k = idx[ok]
        rays.direction[k] = d[ok]
        rays.thickness[k] = t[ok]
        rays.hit[k] = True
        rays.attachment[k] = piece[hitf[ok]]
        rays.bone_face[k] = hitf[ok]
        rays.via[k] = via
        return ok

    # 1. along the inward skin normal, as deep as max_thickness
    d = inward[need]
    counts["normal"] = int(accept(need, d, np.full(need.size, max_thickness), VIA_NORMAL).sum())
    # 2. toward the nearest bone vertex within max_thickness, if that runs into the tissue
    need = np.flatnonzero(~rays.hit)
    if need.size and bone.n_vertices:
        from scipy.spatial import cKDTree

        dist, near = cKDTree(bone.vertices).query(p[need], distance_upper_bound=max_thickness)
        found = np.isfinite(dist) & (dist > 0)
        need, dist, near = need[found], dist[found], near[found]
        d = (bone.vertices[near] - p[need]) / dist[:, None]
        inside = np.einsum("ij,ij->i", d, inward[need]) >= np.cos(np.radians(NEAREST_MAX_ANGLE_DEG))
        need, dist, d = need[inside], dist[inside], d[inside]
        if need.size:
            counts["nearest"] = int(accept(need, d, dist + 1.0, VIA_NEAREST).sum())
    return counts


def _inverted_triangles(rays: Rays, region_faces: np.ndarray, thickness: np.ndarray) -> np.ndarray:
    """(T,) bool: skin triangles whose skin-to-bone prism inverts with these depths
    (checked between eight evenly spaced depths, so rays crossing mid-way count)."""
    levels = np.linspace(0.0, 1.0, 9)
    nodes = np.concatenate([rays.origin + rays.direction * (f * thickness)[:, None] for f in levels])
    prisms, _ = make_prisms(region_faces, rays.n, levels.size)
    return prism_quality(nodes, prisms)["inverted"].reshape(levels.size - 1, -1).any(axis=0)


def _keep_valid_retries(rays: Rays, region_faces: np.ndarray, bone: Mesh, piece: np.ndarray, scene: RayScene,
                        max_thickness: float, min_thickness: float, rounds: int = 6) -> int:
    """Step 3d: a retried ray bends away from its neighbours' direction and can turn the
    prisms between them inside out. A retry with an inverted triangle (skin to bone) is
    bent halfway back toward its first-pass direction
    and cast again (the hit judged by the first pass's rule); after ``rounds`` rounds, or
    when the bent ray finds no acceptable bone, the retry is undone (the ray is then
    filled like any ray without bone). Returns the retries undone."""
    undone = 0
    for k in range(rounds + 1):
        retried = (rays.via == VIA_NORMAL) | (rays.via == VIA_NEAREST)
        if not retried.any():
            break
        mean_t = float(rays.thickness[rays.hit].mean())
        bad = _inverted_triangles(rays, region_faces, np.where(rays.hit, rays.thickness, mean_t))
        culprit = np.zeros(rays.n, dtype=bool)
        culprit[region_faces[bad].ravel()] = True
        culprit &= retried
        if not culprit.any():
            break
        idx = np.flatnonzero(culprit)
        ok = np.zeros(idx.size, dtype=bool)
        if k < rounds:  # bend halfway back and cast again
            d = rays.direction[idx] + rays.centre_direction[idx]
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
            t, hitf = scene.cast(rays.origin[idx], d, max_dist=max_thickness)
            ok = _judge(bone, t, hitf, d, max_thickness, min_thickness)[0]
            j = idx[ok]
            rays.direction[j], rays.thickness[j] = d[ok], t[ok]
            rays.attachment[j], rays.bone_face[j] = piece[hitf[ok]], hitf[ok]
        j = idx[~ok]
        rays.direction[j] = rays.centre_direction[j]
        rays.hit[j] = False
        rays.thickness[j] = 0.0
        rays.attachment[j] = PIECE_NONE
        rays.bone_face[j] = -1
        rays.via[j] = VIA_NONE
        undone += int(j.size)
    return undone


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


def _fill(rays: Rays, fill: str, fill_radius: float) -> float:
    """Step 4, the second pass (after the retries, only the free margin is left): rays without an accepted hit get the mean accepted
    thickness (``"average"``) or the mean of the accepted hits within ``fill_radius`` mm
    (``"local"``), never more than 90 % of the way to the centre. Returns the mean."""
    ok = rays.hit
    acc = rays.thickness[ok]
    mean_t = float(acc.mean())
    fill_t = np.full(rays.n, mean_t)
    if fill == "local":
        from scipy.spatial import cKDTree

        need = np.flatnonzero(~ok)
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
    fill: str = "average",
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
    bone_margin: float | None = 10.0,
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
        Second pass: ``"average"`` (the paper's rule) or ``"local"``.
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
        Cast the rays without an accepted hit again (along the inward skin normal, then
        toward the nearest bone vertex) before any fill.
    bone_margin : float or None
        Keep only the skin with real bone beneath plus this free margin (mm); None keeps
        the whole region (the paper: every vertex without bone gets the fill).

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
    retries = _retry(skin, bone, piece, rays, scene, max_thickness, min_thickness) if retry else {"normal": 0, "nearest": 0}
    n_before = rays.n
    rays, rfaces, n_no_bone = _limit_to_bone(rays, rfaces, bone_margin, region)
    t_ray += time.perf_counter() - t0r
    rfaces, flipped = _orient(rays, rfaces)
    n_undone = _keep_valid_retries(rays, rfaces, bone, piece, scene, max_thickness, min_thickness) if retry else 0
    mean_t = _fill(rays, fill, fill_radius)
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
                                              "nearest": int((rays.via == VIA_NEAREST).sum())}},
        "retry": bool(retry),
        "retries_undone": n_undone,
        "bone_margin_mm": None if bone_margin is None else float(bone_margin),
        "dropped_no_bone": n_no_bone,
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
