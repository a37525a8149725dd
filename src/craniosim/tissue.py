"""The layered soft-tissue model: rays, prisms, layers, springs (paper section 2).

Node numbering: the model uses ``V`` region skin vertices and ``L`` node layers
(layer 0 is the skin surface, layer ``L - 1`` the bone attachment). Node
``l * V + r`` lies on the ray of region vertex ``r`` in node layer ``l``.

Construction (:func:`build_tissue`)
-----------------------------------
1. Landmarks (:func:`craniosim.landmarks.find_landmarks`): lip level and the two centre
   points, each overridable.
2. Region of interest (:func:`craniosim.landmarks.select_region`): the skin triangles
   whose three vertices are in the region; only the largest connected piece is kept and
   only vertices used by its triangles (V vertices, T triangles).
3. Rays, first pass: from each region vertex toward its centre (z above the lip level:
   upper centre, else lower), cast with Embree, at most as far as the centre. The first
   bone hit is the attachment, unless it is rejected:

   * ``miss``: no bone between the skin vertex and the centre;
   * ``backface``: the first bone triangle hit faces away from the skin vertex (its outward
     normal points along the ray), i.e. the ray met the bone from the inside: it went
     through a hole or cavity of the bone surface (orbit floor, thin sinus walls lost in
     segmentation, an open mesh) or started inside bone;
   * ``too_thick``: thicker than ``max_thickness`` (40 mm; the thickest facial soft tissue,
     at the cheek and the lower lip/chin, is well under that);
   * ``too_thin``: thinner than ``min_thickness`` (0.5 mm; skin lying on bone that thin is
     a segmentation artefact and would give a degenerate prism).

4. Rays, second pass (the paper's rule, ``fill="average"``): every vertex without an
   accepted hit gets the point on its own ray at the mean accepted thickness;
   ``fill="local"`` uses the mean of the accepted hits within ``fill_radius`` mm on the skin
   instead (falling back to the mean). Neighbouring intersection points are never
   interpolated. Such nodes record ``attachment = PIECE_NONE`` and ``bone_face = -1``.
5. Layers: each ray is divided into ``L - 1`` tissue layers (:func:`default_layers`,
   :func:`layer_fractions`), or, with ``patient_layers=True``, at the fat / muscle
   boundaries found in the CT along the ray (:func:`patient_layer_fractions`).
6. Prisms: one VTK_WEDGE per region triangle per tissue layer. VTK's wedge convention:
   the first triangle ``(0, 1, 2)``, by the right-hand rule, has its normal pointing toward
   the second ``(3, 4, 5)`` (verified: VTK's cell volume is positive then). The skin
   triangle ``(a, b, c)`` faces outward, so a prism is
   ``(a_l, c_l, b_l, a_{l+1}, c_{l+1}, b_{l+1})``: outer triangle first, then inner.
   Quality (:func:`prism_quality`): *degenerate* (flat or collapsed), *inverted* (negative
   signed volume) and *overlapping* (a negative corner Jacobian or an inner triangle whose
   normal points against the outer one's: the prism folds over its neighbour, as when
   adjacent rays cross).

   Why prisms invert and what is done about it: rays toward one centre point never cross
   before the centre, so with every attachment between the skin and the centre a prism's
   inner triangle keeps the orientation of its skin triangle *as seen from the centre*;
   the depths cannot invert a prism. A prism is inverted exactly when its skin triangle is
   seen from behind from its centre: where the skin folds relative to the centre (the
   inside of the nostrils and of a parted mouth, the skin under the brow seen from the
   upper jaw, the fold under the jaw line, the rim of a lip-level triangle whose corners
   use different centres). No depth, smoothing or limit fixes those (they invert for any
   depth > 0), so with ``drop_inverted=True`` (default) such skin triangles are removed
   from the region (then the largest connected piece is kept again) and counted in
   ``info["triangles_dropped_inverted"]``; this is what gives zero inverted prisms (2-5 %
   of the region's triangles: under the brow on ``vhf_head_ct``, nostrils and the parted
   lips on ``headsq``, the nose on the phantom). Bending the rays toward the skin normal
   there was tried and rejected: the bent rays cross their neighbours and invert more
   prisms than they save.
7. Springs (:func:`make_springs`): the edges of the region mesh on every node layer except
   the bone layer (bone is rigid, so springs between attachment nodes would never
   deform), ``L - 1`` vertical springs per ray and, with ``shear=True``, one diagonal per
   prism side face (deduplicated: a side face is shared by the two prisms of an edge).
   With the paper's three node layers: ``nodes = 3 V`` and ``springs = 2 E + 2 V``
   (the paper: V = 2628, E = 7234 → 7884 nodes and 19724 springs).

A bottom node whose attachment is ``PIECE_NONE`` (a second-pass node with no bone under
it) has no bone of its own. When bone moves (:func:`craniosim.simulate.boundary_conditions`)
it joins the segment of the nearest attached bottom node within 15 mm (the tissue just
past a bone's edge is carried by that bone) and is otherwise free: neither driven nor
constrained, moved by the chain like any tissue node.

``split_lips`` (default on) cuts the edge springs that cross the mouth slit
(:func:`lip_split`), so that the lips can part when the jaw opens; the spring count is
then ``2 E + 2 V`` less ``info["lip_split_springs"]``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ModelError
from ._output import jsonable
from .landmarks import Landmarks, check_landmarks, find_landmarks, region_masks, select_region
from .segment import PIECE_NAMES, PIECE_NONE
from .surface import Mesh, Surfaces

#: Spring kinds.
SPRING_EDGE = 0  # an edge of one node layer's triangle mesh
SPRING_VERTICAL = 1  # along a ray, between consecutive node layers
SPRING_SHEAR = 2  # diagonal across a prism side face

#: Version of the model.npz layout.
MODEL_FORMAT = 1



@dataclass(frozen=True)
class Material:
    """MSC material of a tissue layer, and its elastic constants for the FEM reference.

    ``alpha`` in [0, 1] (0 super-elastic, 1 rigid); ``beta`` > 0 the deformation rate;
    ``d_max`` the maximum deformation as a fraction of the rest length; ``s_max`` and
    ``c_max`` the hard stretch and compression limits as fractions of the rest length
    (length always in [rest (1 - c_max), rest (1 + s_max)]). ``youngs_kpa`` and
    ``poisson`` are used only by the physically based reference solvers.
    """

    alpha: float = 0.5
    beta: float = 3.0
    d_max: float = 0.3
    s_max: float = 0.3
    c_max: float = 0.3
    youngs_kpa: float = 15.0
    poisson: float = 0.45

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


# Default materials. The MSC parameters are engineering choices, tuned as described
# below the layer constants: the layer on the bone (muscle/SMAS) follows it nearly
# rigidly, the loose layers above it (fat) are elastic, the skin in between. The
# hard limits s_max/c_max are most generous in fat, tightest in the dermis. The elastic constants
# are order-of-magnitude values: the ArtiSynth face model uses E ~ 15 kPa, nu ~ 0.49 for
# the bulk facial tissue; dermis is an order of magnitude stiffer than subcutaneous fat;
# all soft tissue is nearly incompressible (nu -> 0.5); we use nu = 0.45 because linear
# tetrahedra lock as nu approaches 0.5 (and CG needs 2-6x more iterations at 0.49).
DERMIS = Material(alpha=0.5, beta=5.0, d_max=0.15, s_max=0.25, c_max=0.2, youngs_kpa=100.0, poisson=0.45)
FAT = Material(alpha=0.2, beta=5.0, d_max=0.4, s_max=0.5, c_max=0.4, youngs_kpa=5.0, poisson=0.45)
MUSCLE = Material(alpha=0.9, beta=5.0, d_max=0.3, s_max=0.4, c_max=0.3, youngs_kpa=15.0, poisson=0.45)
#: The paper's outer tissue layer (dermis and subcutaneous fat together): elastic.
SUPERFICIAL = Material(alpha=0.2, beta=5.0, d_max=0.3, s_max=0.4, c_max=0.3, youngs_kpa=15.0, poisson=0.45)
#: The paper's inner tissue layer (SMAS and muscle down to the periosteum): attached to
#: the bone, it follows it nearly rigidly.
DEEP = Material(alpha=0.9, beta=5.0, d_max=0.3, s_max=0.3, c_max=0.3, youngs_kpa=15.0, poisson=0.45)
# The three-layer defaults (alpha 0.2 / 0.9, beta 5) were chosen on the phantom and on
# vhf_head_ct.nrrd under a 6 mm mandibular setback, from a grid over alpha (0.2-0.7 per
# layer) and beta (1-5): the chin follows the bone by about half the move, the forehead
# and nose move at most 0.1-0.2 mm, and the fewest prisms invert (5 of ~4700 on vhf,
# against 18 with alpha 0.5, beta 3 in both layers). Fitting them to the FEM reference
# (``craniosim calibrate``; examples/materials/fem_calibrated.json) lowers the mean skin
# error against linear FEM by about half on the phantom and on vhf, but it makes the deep
# layer rigid and the superficial one nearly so, and under a 6 mm setback on vhf moves
# the nose by 2.9 mm and the forehead by 1.0 mm: the bonded FEM block drags the whole
# face, which a mandibular setback does not do clinically. So the fitted values ship as
# a parameter file for ``--materials``, not as the defaults. The same rule sets the
# layers of 4+ node-layer models (dermis alpha 0.5, fat 0.2, muscle 0.9, beta 5): on vhf
# the 6 mm setback then moves the nose by 0.09 mm (0.37 mm with the earlier alpha 0.7 /
# 0.3 / 0.5, beta 4 / 2 / 3) and inverts 4 prisms, all across the cut (14 before).


@dataclass(frozen=True)
class Layer:
    """One tissue layer between two node layers: its name and material.

    Thickness along each ray: ``thickness_mm`` (a fixed depth in mm), else ``fraction``
    (a share of that ray's tissue thickness), else (both None) an equal share of what the
    other layers leave. Fixed layers are scaled down on thin rays so that every remainder
    layer keeps at least 10 % of the ray (:func:`layer_fractions`).
    """

    name: str
    material: Material
    thickness_mm: float | None = None
    fraction: float | None = None

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "material": self.material.to_dict(),
            "thickness_mm": self.thickness_mm,
            "fraction": self.fraction,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Layer":
        return cls(
            name=str(d["name"]),
            material=Material(**{k: float(v) for k, v in d["material"].items()}),
            thickness_mm=None if d.get("thickness_mm") is None else float(d["thickness_mm"]),
            fraction=None if d.get("fraction") is None else float(d["fraction"]),
        )


def default_layers(n_node_layers: int = 3) -> tuple[Layer, ...]:
    """Default tissue layers for ``n_node_layers`` node layers (outermost first).

    * 3 node layers (the paper): ``superficial`` (dermis and subcutaneous fat, the outer
      half of each ray) and ``deep`` (SMAS and muscle down to bone).
    * 4 node layers: ``dermis`` 1.5 mm (facial dermis measures 0.76-1.97 mm depending on
      the region in a cadaver study of facial skin thickness, Ha et al., Plast. Reconstr.
      Surg. 2005), ``fat`` (subcutaneous fat, 40 % of the ray) and ``muscle`` (SMAS and
      muscle, the rest).
    * more: as for 4, with the muscle split into equal sub-layers ``muscle1``, ``muscle2``...
    """
    n = int(n_node_layers)
    if n < 2:
        raise ModelError(f"a tissue model needs at least 2 node layers, got {n}")
    if n == 2:
        return (Layer("tissue", DEEP),)
    if n == 3:
        return (Layer("superficial", SUPERFICIAL, fraction=0.5), Layer("deep", DEEP))
    if n == 4:
        return (Layer("dermis", DERMIS, thickness_mm=1.5), Layer("fat", FAT, fraction=0.4), Layer("muscle", MUSCLE))
    k = n - 3
    return (Layer("dermis", DERMIS, thickness_mm=1.5), Layer("fat", FAT, fraction=0.4)) + tuple(
        Layer(f"muscle{i + 1}", MUSCLE) for i in range(k)
    )


def _as_layers(layers, materials: dict[str, Material] | None) -> tuple[Layer, ...]:
    if layers is None:
        out = default_layers(3)
    elif isinstance(layers, (int, np.integer)):
        out = default_layers(int(layers))
    else:
        out = tuple(layers)
        if not out or not all(isinstance(l, Layer) for l in out):
            raise ModelError("layers must be a node-layer count or a non-empty sequence of Layer")
    names = [l.name for l in out]
    if len(set(names)) != len(names):
        raise ModelError(f"layer names must be unique, got {names}")
    for l in out:
        if l.thickness_mm is not None and not l.thickness_mm > 0:
            raise ModelError(f"layer {l.name!r}: thickness_mm must be > 0, got {l.thickness_mm}")
        if l.fraction is not None and not 0 < l.fraction < 1:
            raise ModelError(f"layer {l.name!r}: fraction must be in (0, 1), got {l.fraction}")
    if materials:
        unknown = set(materials) - set(names)
        if unknown:
            raise ModelError(f"materials for unknown layers {sorted(unknown)}; layers are {names}")
        out = tuple(dataclasses.replace(l, material=materials.get(l.name, l.material)) for l in out)
    return out


def layer_fractions(thickness: np.ndarray, layers: tuple[Layer, ...], *, min_share: float = 0.1) -> np.ndarray:
    """(V, L) depth fractions of the node layers along each ray (0 = skin, 1 = bone).

    Layers take ``thickness_mm`` or ``fraction * thickness``; layers with neither share the
    rest equally. If the fixed layers would leave a remainder layer less than
    ``min_share`` of the ray, they are scaled down; if there is no remainder layer, all
    shares are scaled to fill the ray.
    """
    t = np.asarray(thickness, dtype=np.float64).reshape(-1)
    nl = len(layers)
    share = np.zeros((t.size, nl))
    rest = np.array([l.thickness_mm is None and l.fraction is None for l in layers])
    for i, l in enumerate(layers):  # loop over layers (a handful), not nodes
        if l.thickness_mm is not None:
            share[:, i] = l.thickness_mm / np.maximum(t, 1e-9)
        elif l.fraction is not None:
            share[:, i] = l.fraction
    fixed = share.sum(axis=1)
    r = int(rest.sum())
    if r:
        cap = 1.0 - min_share * r
        scale = np.where(fixed > cap, cap / np.maximum(fixed, 1e-12), 1.0)
        share *= scale[:, None]
        share[:, rest] = ((1.0 - share.sum(axis=1)) / r)[:, None]
    else:
        share /= share.sum(axis=1, keepdims=True)
    out = np.zeros((t.size, nl + 1))
    out[:, 1:] = np.cumsum(share, axis=1)
    out[:, -1] = 1.0
    return out


def patient_layer_fractions(
    volume,
    skin_points: np.ndarray,
    directions: np.ndarray,
    thickness: np.ndarray,
    layers: tuple[Layer, ...],
    *,
    fat_hu: float = -100.0,
    muscle_hu: float = 40.0,
    step: float = 0.25,
    min_layer_mm: float = 0.3,
    min_run_mm: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Node-layer depth fractions from the CT intensity along each ray.

    The CT is sampled (trilinear, ``scipy.ndimage.map_coordinates``) every ``step`` mm from
    the skin vertex to its attachment and lightly smoothed; the threshold is halfway
    between ``fat_hu`` and ``muscle_hu`` (-30 HU by default). Along the ray, from the first
    sample inside the head (> -300 HU): fat begins with the first run of at least
    ``min_run_mm`` below the threshold (and above ``fat_hu - 100``, so air is not fat), muscle
    with the next run of at least ``min_run_mm`` above it (runs shorter than that, from
    partial volume at the skin or noise, are ignored); the dermis is the dense tissue
    before the fat (possibly unresolved). With 2 tissue layers the boundary is fat/muscle; with 3, dermis/fat and
    fat/muscle. A ray without a fat run, or whose boundaries leave a layer thinner than
    ``min_layer_mm``, keeps the default fractions. Returns ``(fractions (V, L), found (V,))``.
    """
    from scipy import ndimage

    nt = len(layers)
    if nt not in (2, 3):
        raise ModelError(
            f"patient_layers needs 2 tissue layers (skin+fat | muscle) or 3 (dermis | fat | muscle), got {nt}"
        )
    p = np.asarray(skin_points, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    t = np.asarray(thickness, dtype=np.float64)
    v = p.shape[0]
    default = layer_fractions(t, layers)
    if v == 0:
        return default, np.zeros(0, dtype=bool)
    ns = int(math.ceil(float(t.max()) / step)) + 2
    s = np.arange(ns) * step  # (S,)
    pts = p[:, None, :] + d[:, None, :] * s[None, :, None]  # (V, S, 3)
    ijk = volume.lps_to_index(pts.reshape(-1, 3))
    hu = ndimage.map_coordinates(volume.hu, ijk[:, ::-1].T, order=1, mode="nearest").reshape(v, ns)
    hu = ndimage.gaussian_filter1d(hu, 0.5 / step, axis=1, mode="nearest")
    thr = 0.5 * (fat_hu + muscle_hu)
    valid = s[None, :] <= t[:, None]
    idx = np.arange(ns)[None, :]
    n_run = max(1, int(round(min_run_mm / step)))

    def run_start(mask: np.ndarray) -> np.ndarray:
        """True where a run of at least ``n_run`` True samples starts."""
        c = np.concatenate([np.zeros((v, 1), np.int32), np.cumsum(mask, axis=1, dtype=np.int32)], axis=1)
        out = np.zeros_like(mask)
        out[:, : ns - n_run + 1] = (c[:, n_run:] - c[:, : ns - n_run + 1]) == n_run
        return out

    fat = (hu < thr) & (hu > fat_hu - 100.0)
    dense = hu >= thr
    first_in = np.argmax(hu > -300.0, axis=1)  # first sample inside the head
    fat_mask = run_start(fat) & valid & (idx >= first_in[:, None])
    has_fat = fat_mask.any(axis=1)
    b = np.argmax(fat_mask, axis=1)
    mus_mask = run_start(dense) & valid & (idx > b[:, None])
    has_mus = mus_mask.any(axis=1)
    c = np.argmax(mus_mask, axis=1)

    def crossing(i: np.ndarray) -> np.ndarray:
        i = np.clip(i, 1, ns - 1)
        h0 = hu[np.arange(v), i - 1]
        h1 = hu[np.arange(v), i]
        w = np.clip((thr - h0) / np.where(np.abs(h1 - h0) > 1e-6, h1 - h0, 1e-6), 0.0, 1.0)
        return s[i - 1] + w * step

    # dermis/fat: the threshold crossing into the fat run if dense skin precedes it, else
    # (dermis not resolved) the start of the fat run
    prev_dense = hu[np.arange(v), np.maximum(b - 1, 0)] >= thr
    fat_depth = np.where(prev_dense & (b > 0), crossing(b), s[b])
    mus_depth = crossing(c)
    found = has_fat & has_mus
    out = default.copy()
    tt = np.maximum(t, 1e-9)
    if nt == 2:
        ok = found & (mus_depth >= min_layer_mm) & (mus_depth <= t - min_layer_mm)
        out[ok, 1] = mus_depth[ok] / tt[ok]
    else:
        fd = np.maximum(fat_depth, min_layer_mm)
        ok = found & (fd + min_layer_mm <= mus_depth) & (mus_depth <= t - min_layer_mm)
        out[ok, 1] = fd[ok] / tt[ok]
        out[ok, 2] = mus_depth[ok] / tt[ok]
    return out, ok


# ---------------------------------------------------------------------------------------
# Rays


class RayScene:
    """An Embree scene of one triangle mesh, for repeated first-hit queries.

    Coordinates are shifted to the mesh's centre before the single precision cast, so
    precision is ~1e-5 mm for head-sized scenes. Embree builds its BVH on the first query.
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
        """``(t, face)`` of the first hit of each ray (see :func:`cast_rays`)."""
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
    """First intersection of each ray with a triangle mesh (Embree, scene built per call).

    ``directions`` must be unit vectors. Returns ``(t, face)``: distance along the ray (inf
    on a miss) and the index of the face hit (-1 on a miss). Rays stop at ``max_dist``
    (scalar or per ray). For repeated queries against one mesh use :class:`RayScene`.
    """
    return RayScene(mesh).cast(origins, directions, max_dist)


def face_normals(vertices: np.ndarray, faces: np.ndarray, *, unit: bool = True) -> np.ndarray:
    """(m, 3) triangle normals ``(b - a) x (c - a)`` (unit length unless ``unit=False``)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if unit:
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) sorted unique edges of a triangle mesh."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    if e.shape[0] == 0:
        return e.reshape(0, 2)
    n = int(e.max()) + 1
    key = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([key // n, key % n], axis=1)


# ---------------------------------------------------------------------------------------
# Prisms


def prism_volumes(nodes: np.ndarray, prisms: np.ndarray) -> np.ndarray:
    """Signed volumes (mm^3) of VTK_WEDGE cells (positive when the first triangle's normal
    points toward the second, VTK's convention). Quad side faces are split into four
    triangles about their centroid (independent of a diagonal choice)."""
    x = np.asarray(nodes, dtype=np.float64)[np.asarray(prisms, dtype=np.int64)]  # (P, 6, 3)
    tris = [x[:, [0, 2, 1]], x[:, [3, 4, 5]]]
    for q in ([0, 1, 4, 3], [1, 2, 5, 4], [2, 0, 3, 5]):
        qq = x[:, q]
        c = qq.mean(axis=1)
        for k in range(4):
            tris.append(np.stack([qq[:, k], qq[:, (k + 1) % 4], c], axis=1))
    tr = np.stack(tris, axis=1)  # (P, 14, 3, 3)
    return np.einsum("pfi,pfi->pf", tr[:, :, 0], np.cross(tr[:, :, 1], tr[:, :, 2])).sum(axis=1) / 6.0


def prism_quality(nodes: np.ndarray, prisms: np.ndarray, *, degenerate_rel: float = 1e-3) -> dict[str, np.ndarray]:
    """Per-prism quality flags for VTK_WEDGE cells.

    * ``volume``: signed volume (:func:`prism_volumes`);
    * ``inverted``: negative volume;
    * ``degenerate``: |volume| below ``degenerate_rel`` times the outer triangle's
      area^(3/2) (a flat or collapsed prism), or an outer triangle of zero area;
    * ``overlapping`` (not inverted): the prism folds over its neighbours: a corner's
      three edges form a left-handed frame (negative corner Jacobian), or the inner
      triangle's normal points against the outer triangle's (the inner triangle flipped,
      as when adjacent rays cross).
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
    """VTK_WEDGE cells ``(P, 6)`` and their tissue layer ``(P,)`` for every region triangle
    and tissue layer (outer triangle reversed so that its normal points inward)."""
    f = np.asarray(region_faces, dtype=np.int64)[:, [0, 2, 1]]
    nl = n_node_layers - 1
    off = (np.arange(nl) * n_region)[:, None, None]
    prisms = np.concatenate([f[None] + off, f[None] + off + n_region], axis=2).reshape(-1, 6)
    layer = np.repeat(np.arange(nl, dtype=np.int32), f.shape[0])
    return prisms, layer


def lip_split(skin_points: np.ndarray, springs: np.ndarray, kind: np.ndarray, landmarks: Landmarks, n_region: int,
              *, half_width: float = 22.0, depth: float = 15.0, band: float = 6.0) -> np.ndarray:
    """Boolean (M,) mask of the edge springs that cross the mouth slit.

    A closed mouth's skin surface runs straight across the lips, so without a cut the
    lower lip drags the upper one when the jaw opens. The mouth is the box of region
    vertices within ``half_width`` mm of the midline, within ``depth`` mm behind the
    stomion and ``band`` mm of the lip level; an edge spring (any node layer) whose two
    ends lie in the box on opposite sides of the lip level is cut.
    """
    p = np.asarray(skin_points, dtype=np.float64)
    mid = landmarks.midline_x if np.isfinite(landmarks.midline_x) else landmarks.stomion[0]
    inside = (
        (np.abs(p[:, 0] - mid) <= half_width)
        & (p[:, 1] <= landmarks.stomion[1] + depth)
        & (np.abs(p[:, 2] - landmarks.lip_z) <= band)
    )
    above = p[:, 2] > landmarks.lip_z
    a, b = springs[:, 0] % n_region, springs[:, 1] % n_region
    return (np.asarray(kind) == SPRING_EDGE) & inside[a] & inside[b] & (above[a] != above[b])


def make_springs(
    nodes: np.ndarray, region_faces: np.ndarray, n_region: int, n_node_layers: int, *, shear: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Springs of the layered lattice: ``(springs (M, 2), rest (M,), kind (M,), layer (M,))``.

    Edge springs on node layers ``0 .. L-2`` (node layer ``l`` belongs to tissue layer
    ``l``; the bone layer has none, bone being rigid), vertical springs between node
    layers ``l`` and ``l + 1`` (tissue layer ``l``), and with ``shear`` one diagonal per
    side face per tissue layer, from the lower-numbered vertex of the edge on the outer
    node layer to the higher-numbered one on the inner layer.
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


# ---------------------------------------------------------------------------------------
# The model


@dataclass(eq=False)
class TissueModel:
    """A layered prism model of the facial soft tissue (all arrays numpy, mm, LPS).

    nodes:          (N, 3) rest positions, N = L * V.
    node_layer:     (N,) node layer, 0 = skin ... L - 1 = bone attachment.
    prisms:         (P, 6) wedge cells, VTK_WEDGE order: outer triangle then inner.
    prism_layer:    (P,) tissue layer index into ``layers``.
    springs:        (M, 2) node index pairs; ``spring_rest`` (M,) rest lengths;
                    ``spring_kind`` (M,) SPRING_*; ``spring_layer`` (M,) tissue layer.
    layers:         the L - 1 tissue layers, outermost first.
    region_vertices:(V,) indices of the region's vertices in ``skin``.
    region_faces:   (T, 3) the region's skin triangles in region-local indices.
    attachment:     (V,) bone piece under each bottom node (segment.PIECE_*), PIECE_NONE
                    for a second-pass node with no bone under it (see the module notes
                    for what it does when bone moves).
    bone_face:      (V,) index of the bone face hit, -1 for a second-pass node.
    thickness:      (V,) skin-to-attachment distance in mm.
    hit:            (V,) True where the first pass found an accepted bone hit.
    skin, bone, bone_piece: the surfaces the model was built from.
    landmarks:      lip level and centres used.
    info:           counts and quality numbers (JSON-serialisable).
    ray_dir:        (V, 3) unit ray direction of each region vertex (toward its centre).
    """

    nodes: np.ndarray
    node_layer: np.ndarray
    prisms: np.ndarray
    prism_layer: np.ndarray
    springs: np.ndarray
    spring_rest: np.ndarray
    spring_kind: np.ndarray
    spring_layer: np.ndarray
    layers: tuple[Layer, ...]
    region_vertices: np.ndarray
    region_faces: np.ndarray
    attachment: np.ndarray
    bone_face: np.ndarray
    thickness: np.ndarray
    hit: np.ndarray
    skin: Mesh
    bone: Mesh
    bone_piece: np.ndarray
    landmarks: Landmarks
    info: dict = field(default_factory=dict)
    ray_dir: np.ndarray | None = None

    @property
    def n_region(self) -> int:
        """V, the number of region skin vertices (nodes per node layer)."""
        return int(self.region_vertices.shape[0])

    @property
    def n_node_layers(self) -> int:
        """L, the number of node layers."""
        return len(self.layers) + 1

    @property
    def skin_nodes(self) -> np.ndarray:
        """Node indices of the skin surface layer (region order)."""
        return np.arange(self.n_region)

    @property
    def bone_nodes(self) -> np.ndarray:
        """Node indices of the bone attachment layer (region order)."""
        v = self.n_region
        return np.arange((self.n_node_layers - 1) * v, self.n_node_layers * v)

    @property
    def materials(self) -> dict[str, Material]:
        """Material of each tissue layer by name."""
        return {l.name: l.material for l in self.layers}

    def spring_material_arrays(self) -> dict[str, np.ndarray]:
        """Per-spring MSC parameters ``alpha, beta, d_max, s_max, c_max`` as (M,) arrays."""
        names = ("alpha", "beta", "d_max", "s_max", "c_max")
        table = np.array([[getattr(l.material, n) for n in names] for l in self.layers])
        per = table[self.spring_layer]
        return {n: np.ascontiguousarray(per[:, c]) for c, n in enumerate(names)}

    def with_materials(self, materials: dict[str, Material]) -> "TissueModel":
        """A copy (arrays shared) with the named layers' materials replaced."""
        names = [l.name for l in self.layers]
        unknown = set(materials) - set(names)
        if unknown:
            raise ModelError(f"materials for unknown layers {sorted(unknown)}; layers are {names}")
        layers = tuple(dataclasses.replace(l, material=materials.get(l.name, l.material)) for l in self.layers)
        info = dict(self.info)
        info["layers"] = [l.to_dict() for l in layers]
        return dataclasses.replace(self, layers=layers, info=info)

    @property
    def region_skin(self) -> Mesh:
        """The region's skin triangles as a mesh over the skin-layer nodes."""
        return Mesh(self.nodes[: self.n_region], self.region_faces)


def face_regions(model: TissueModel) -> dict[str, np.ndarray]:
    """Boolean (V,) masks over the region vertices: ``lips``, ``chin``, ``cheeks``,
    ``nose``, ``forehead`` (the upper face that stays still in a mandible move),
    ``upper_face`` and ``lower_face`` (see :func:`craniosim.landmarks.region_masks`)."""
    return region_masks(model.nodes[: model.n_region], model.landmarks)


def model_summary(model: TissueModel) -> dict:
    """The model's numbers for ``summary.json`` (JSON-serialisable): counts, prism quality,
    rays (hits, rejections by reason, fills, thickness), attachments, landmarks (with
    their source, auto or user), layers and materials, timings."""
    i = model.info
    keys = (
        "region", "region_vertices", "region_triangles", "region_edges", "skin_vertices", "skin_triangles",
        "bone_vertices", "bone_triangles", "nodes", "node_layers", "springs", "springs_by_kind", "prisms",
        "prisms_degenerate", "prisms_inverted", "prisms_overlapping", "triangles_dropped_inverted",
        "rays_upper", "rays_lower", "hits", "hit_fraction", "rejected", "fills", "fill", "fill_thickness_mm",
        "max_thickness_mm", "thickness_hits_mm", "thickness_mm", "attachment", "shear", "patient_layers",
        "patient_layers_found", "timing_s", "input", "segmentation",
    )  # fmt: skip
    out = {k: i[k] for k in keys if k in i}
    out["landmarks"] = model.landmarks.to_dict()
    out["layers"] = [l.to_dict() for l in model.layers]
    return jsonable(out)


def _largest_component(faces: np.ndarray, n: int) -> np.ndarray:
    """Boolean mask of the faces in the largest edge-connected component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if faces.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    g = coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    fl = lab[faces[:, 0]]
    return fl == np.bincount(fl).argmax()


def _stats(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"min": 0.0, "median": 0.0, "mean": 0.0, "max": 0.0}
    return {
        "min": float(a.min()),
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "max": float(a.max()),
    }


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
) -> TissueModel:
    """Build the layered prism model from skin and bone surfaces (see the module notes).

    ``landmarks`` given: used as is (then ``lip_z`` / centres override its fields);
    else found with :func:`find_landmarks` and the overrides. ``layers``: None (the paper's
    three node layers), a node-layer count, or a sequence of :class:`Layer`.
    ``patient_layers=True`` needs ``volume`` (the CT) and places the layer boundaries at
    the fat/muscle transitions along each ray. ``materials`` replaces layer materials by
    name. ``split_lips`` removes the edge springs that cross the mouth slit
    (:func:`lip_split`), so the lips can part when the jaw opens.
    """
    t0 = time.perf_counter()
    skin, bone, piece = surfaces.skin, surfaces.bone, np.asarray(surfaces.bone_piece).reshape(-1)
    if bone.n_faces == 0:
        raise ModelError("no bone surface: the segmentation found no bone")
    if skin.n_faces == 0:
        raise ModelError("no skin surface: the segmentation found no skin")
    if fill not in ("average", "local"):
        raise ModelError(f"fill must be 'average' or 'local', got {fill!r}")
    if not (max_thickness > min_thickness >= 0):
        raise ModelError(f"need max_thickness > min_thickness >= 0, got {max_thickness}, {min_thickness}")
    lay = _as_layers(layers, materials)
    if patient_layers and volume is None:
        raise ModelError("patient_layers needs the CT volume")
    if landmarks is None:
        lm = find_landmarks(skin, bone, piece, lip_z=lip_z, upper_centre=upper_centre, lower_centre=lower_centre)
    else:
        lm = landmarks
        check_landmarks(lm, skin, bone)
        if lip_z is not None or upper_centre is not None or lower_centre is not None:
            lm = find_landmarks(
                skin,
                bone,
                piece,
                lip_z=lm.lip_z if lip_z is None else lip_z,
                upper_centre=lm.upper_centre if upper_centre is None else upper_centre,
                lower_centre=lm.lower_centre if lower_centre is None else lower_centre,
            )
            lm.source = {
                "lip_z": "user" if lip_z is not None else landmarks.source.get("lip_z", "user"),
                "upper_centre": "user" if upper_centre is not None else landmarks.source.get("upper_centre", "user"),
                "lower_centre": "user" if lower_centre is not None else landmarks.source.get("lower_centre", "user"),
            }
    t_lm = time.perf_counter()

    # region of interest
    vmask = select_region(skin, bone, lm, region)
    fmask = vmask[skin.faces].all(axis=1)
    faces = skin.faces[fmask]
    keep = _largest_component(faces, skin.n_vertices)
    faces = faces[keep]
    if faces.shape[0] == 0:
        raise ModelError(f"region {region!r} holds no skin triangles (is the face inside the bone's vertical extent?)")
    region_vertices = np.unique(faces)
    remap = np.full(skin.n_vertices, -1, dtype=np.int64)
    remap[region_vertices] = np.arange(region_vertices.size)
    rfaces = remap[faces]
    v = int(region_vertices.size)
    p = skin.vertices[region_vertices]

    # rays toward the centres
    upper = p[:, 2] > lm.lip_z
    centre = np.where(upper[:, None], lm.upper_centre[None, :], lm.lower_centre[None, :])
    vec = centre - p
    dist = np.linalg.norm(vec, axis=1)
    if np.any(dist < 1e-6):
        raise ModelError("a centre point lies on the skin surface")
    d0 = vec / dist[:, None]
    # the skin faces must face outward (away from the centres); flip the region if not
    fn = face_normals(p, rfaces, unit=False)
    flipped = bool(np.einsum("ij,ij->i", fn, d0[rfaces].mean(axis=1)).sum() > 0)
    if flipped:
        rfaces = rfaces[:, [0, 2, 1]]
    d = d0
    t_ray0 = time.perf_counter()
    t, hitf = cast_rays(bone, p, d, max_dist=dist)
    t_ray = time.perf_counter() - t_ray0
    bn = face_normals(bone.vertices, bone.faces[np.maximum(hitf, 0)])
    miss = hitf < 0
    back = ~miss & (np.einsum("ij,ij->i", bn, d) > 0)
    thick = ~miss & ~back & (t > max_thickness)
    thin = ~miss & ~back & (t < min_thickness)
    ok = ~(miss | back | thick | thin)
    if not ok.any():
        raise ModelError(f"no ray from the {region} region reached the bone: check the centre points and the bone surface")
    acc = t[ok]
    mean_t = float(acc.mean())
    thickness = np.where(ok, t, 0.0)
    fill_t = np.full(v, mean_t)
    if fill == "local":
        from scipy.spatial import cKDTree

        need = np.flatnonzero(~ok)
        if need.size:
            tree = cKDTree(p[ok])
            k = int(min(64, ok.sum()))
            dd, ii = tree.query(p[need], k=k, distance_upper_bound=fill_radius)
            dd = dd.reshape(need.size, k)
            ii = ii.reshape(need.size, k)
            good = np.isfinite(dd)
            vals = np.where(good, acc[np.minimum(ii, acc.size - 1)], 0.0)
            cnt = good.sum(axis=1)
            fill_t[need] = np.where(cnt > 0, vals.sum(axis=1) / np.maximum(cnt, 1), mean_t)
    fill_t = np.minimum(fill_t, 0.9 * dist)  # never past the centre
    thickness = np.where(ok, thickness, fill_t)
    attachment = np.where(ok, piece[np.maximum(hitf, 0)], PIECE_NONE).astype(np.uint8)
    bone_face = np.where(ok, hitf, -1).astype(np.int64)

    # layers (per ray; independent of the triangles)
    if patient_layers:
        frac, found = patient_layer_fractions(volume, p, d, thickness, lay)
    else:
        frac, found = layer_fractions(thickness, lay), None
    nl = len(lay) + 1

    # prisms; triangles whose prisms still invert are dropped (counted), see the module notes
    per_vertex = [region_vertices, p, d, thickness, ok, attachment, bone_face, frac, upper, miss, back, thick, thin]
    if found is not None:
        per_vertex.append(found)
    dropped = 0
    for _ in range(4):
        v = int(per_vertex[0].size)
        p, d, thickness, frac = per_vertex[1], per_vertex[2], per_vertex[3], per_vertex[7]
        depth = frac * thickness[:, None]  # (V, L)
        nodes = (p[None, :, :] + d[None, :, :] * depth.T[:, :, None]).reshape(-1, 3)
        prisms, prism_layer = make_prisms(rfaces, v, nl)
        q = prism_quality(nodes, prisms)
        bad = q["inverted"].reshape(nl - 1, -1).any(axis=0)
        if not drop_inverted or not bad.any():
            break
        keepf = ~bad
        keepf[keepf] = _largest_component(rfaces[keepf], v)
        dropped += int((~keepf).sum())
        rfaces = rfaces[keepf]
        if rfaces.shape[0] == 0:
            raise ModelError(f"region {region!r}: every prism is inverted (check the centre points)")
        used = np.unique(rfaces)
        remap = np.full(v, -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        rfaces = remap[rfaces]
        per_vertex = [a[used] for a in per_vertex]
    (region_vertices, p, d, thickness, ok, attachment, bone_face, frac, upper, miss, back, thick, thin) = per_vertex[:13]
    found = per_vertex[13] if found is not None else None
    acc = thickness[ok]
    node_layer = np.repeat(np.arange(nl, dtype=np.int32), v)
    springs, rest, kind, slayer = make_springs(nodes, rfaces, v, nl, shear=shear)
    e = int(unique_edges(rfaces).shape[0])
    n_split = 0
    if split_lips:
        cut = lip_split(p, springs, kind, lm, v)
        n_split = int(cut.sum())
        springs, rest, kind, slayer = springs[~cut], rest[~cut], kind[~cut], slayer[~cut]
    t_end = time.perf_counter()

    info = {
        "region": region,
        "region_vertices": v,
        "region_triangles": int(rfaces.shape[0]),
        "region_edges": e,
        "lip_split_springs": n_split,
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
        "rays_upper": int(upper.sum()),
        "rays_lower": int((~upper).sum()),
        "hits": int(ok.sum()),
        "rejected": {
            "miss": int(miss.sum()),
            "backface": int(back.sum()),
            "too_thick": int(thick.sum()),
            "too_thin": int(thin.sum()),
        },
        "fills": int((~ok).sum()),
        "hit_fraction": float(ok.mean()),
        "fill": fill,
        "fill_radius_mm": float(fill_radius),
        "fill_thickness_mm": mean_t if fill == "average" else _stats(thickness[~ok]),
        "max_thickness_mm": float(max_thickness),
        "min_thickness_mm": float(min_thickness),
        "thickness_hits_mm": _stats(acc),
        "thickness_mm": _stats(thickness),
        "attachment": {PIECE_NAMES[k]: int((attachment == k).sum()) for k in PIECE_NAMES},
        "shear": bool(shear),
        "patient_layers": bool(patient_layers),
        "patient_layers_found": None if found is None else int(found.sum()),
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
        region_vertices=region_vertices.astype(np.int64),
        region_faces=rfaces.astype(np.int64),
        attachment=attachment,
        bone_face=bone_face,
        thickness=thickness,
        hit=ok,
        skin=skin,
        bone=bone,
        bone_piece=piece,
        landmarks=lm,
        info=info,
        ray_dir=d,
    )


_SEGMENT_KEYS = ("skin_hu", "bone_hu", "shoulder_cut_z", "mandible_planes", "min_bone_mm3", "find_mandible")
_SURFACE_KEYS = ("skin_faces", "bone_faces", "smooth_iterations")


def build_model(volume, **options) -> TissueModel:
    """The whole pipeline CT volume -> :class:`TissueModel`.

    Runs ``segment.segment`` (options ``skin_hu``, ``bone_hu``, ``shoulder_cut_z``,
    ``mandible_planes``, ``min_bone_mm3``, ``find_mandible``), ``surface.extract_surfaces`` (``skin_faces``, ``bone_faces``,
    ``smooth_iterations``) and :func:`build_tissue` (every other option; ``volume`` is
    passed on for ``patient_layers``). Stage timings in ``info["timing_s"]``.
    """
    from .segment import segment
    from .surface import extract_surfaces

    seg_opts = {k: options.pop(k) for k in _SEGMENT_KEYS if k in options}
    surf_opts = {k: options.pop(k) for k in _SURFACE_KEYS if k in options}
    t0 = time.perf_counter()
    seg = segment(volume, **seg_opts)
    t1 = time.perf_counter()
    surfaces = extract_surfaces(volume, seg, **surf_opts)
    t2 = time.perf_counter()
    if surfaces.bone.n_faces == 0:
        raise ModelError("no bone surface: the segmentation found no bone (check bone_hu)")
    options.setdefault("volume", volume)
    model = build_tissue(surfaces, **options)
    t3 = time.perf_counter()
    timing = dict(model.info.get("timing_s", {}))
    timing.update({"segment": t1 - t0, "surfaces": t2 - t1, "tissue": t3 - t2, "total": t3 - t0})
    model.info["timing_s"] = timing
    model.info["segmentation"] = jsonable(getattr(seg, "info", {}))
    return model


# ---------------------------------------------------------------------------------------
# Files

_ARRAYS = (
    "nodes",
    "node_layer",
    "prisms",
    "prism_layer",
    "springs",
    "spring_rest",
    "spring_kind",
    "spring_layer",
    "region_vertices",
    "region_faces",
    "attachment",
    "bone_face",
    "thickness",
    "hit",
    "bone_piece",
)


def prism_piece(model: TissueModel) -> np.ndarray:
    """(P,) bone piece under each prism: the most frequent attachment of its three rays
    (ties to the larger label, PIECE_NONE only if all three are second-pass nodes)."""
    f = model.region_faces
    a = model.attachment[f]  # (T, 3)
    best = np.zeros(f.shape[0], dtype=np.uint8)
    bestc = np.zeros(f.shape[0], dtype=np.int64)
    for k in sorted(PIECE_NAMES):
        if k == PIECE_NONE:
            continue
        c = (a == k).sum(axis=1)
        better = c >= bestc
        better &= c > 0
        best = np.where(better, k, best).astype(np.uint8)
        bestc = np.where(better, c, bestc)
    return np.tile(best, model.n_node_layers - 1)


def to_pyvista(model: TissueModel):
    """The model as a ``pyvista.UnstructuredGrid`` of VTK_WEDGE cells with cell data
    ``layer`` / ``piece`` and point data ``node_layer``, ``attachment_piece`` (piece under
    each node's ray), ``thickness`` and ``hit``."""
    import pyvista as pv
    import vtk

    grid = pv.UnstructuredGrid({vtk.VTK_WEDGE: model.prisms.astype(np.int64)}, model.nodes)
    grid.cell_data["layer"] = model.prism_layer.astype(np.int32)
    grid.cell_data["piece"] = prism_piece(model).astype(np.int32)
    l = model.n_node_layers
    grid.point_data["node_layer"] = model.node_layer.astype(np.int32)
    grid.point_data["attachment_piece"] = np.tile(model.attachment, l).astype(np.int32)
    grid.point_data["thickness"] = np.tile(model.thickness, l)
    grid.point_data["hit"] = np.tile(model.hit, l).astype(np.uint8)
    return grid


def save_model(model: TissueModel, directory) -> Path:
    """Write ``model.vtu`` (ParaView / 3D Slicer), ``model.npz`` (exact, fast reload
    with :func:`load_model`) and ``summary.json`` (:func:`model_summary`) into
    ``directory``, atomically. Returns the directory."""
    from ._output import atomic_dir

    with atomic_dir(directory) as tmp:
        to_pyvista(model).save(str(tmp / "model.vtu"), binary=True)
        arrays = {k: getattr(model, k) for k in _ARRAYS}
        arrays["skin_vertices"] = model.skin.vertices
        arrays["skin_faces"] = model.skin.faces
        arrays["bone_vertices"] = model.bone.vertices
        arrays["bone_faces"] = model.bone.faces
        if model.ray_dir is not None:
            arrays["ray_dir"] = model.ray_dir
        meta = {
            "format": MODEL_FORMAT,
            "layers": [l.to_dict() for l in model.layers],
            "landmarks": model.landmarks.to_dict(),
            "info": jsonable(model.info),
        }
        arrays["meta"] = np.array(json.dumps(meta))
        with open(tmp / "model.npz", "wb") as fh:
            np.savez(fh, **arrays)
        (tmp / "summary.json").write_text(json.dumps(model_summary(model), indent=2))
    return Path(directory)


def load_model(directory) -> TissueModel:
    """Read a model written by :func:`save_model` (``directory`` or its ``model.npz``)."""
    path = Path(directory)
    if path.is_dir():
        path = path / "model.npz"
    if not path.exists():
        raise ModelError(f"{path}: no such model file (expected a directory written by 'craniosim build')")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")))
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a user error
        raise ModelError(f"{path}: not a craniosim model file ({type(exc).__name__})") from None
    if meta.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: model format {meta.get('format')} is not {MODEL_FORMAT}")
    return TissueModel(
        **{k: data[k] for k in _ARRAYS},
        layers=tuple(Layer.from_dict(l) for l in meta["layers"]),
        skin=Mesh(data["skin_vertices"], data["skin_faces"]),
        bone=Mesh(data["bone_vertices"], data["bone_faces"]),
        landmarks=Landmarks.from_dict(meta["landmarks"]),
        info=meta["info"],
        ray_dir=data.get("ray_dir"),
    )


def read_materials(path) -> dict[str, Material]:
    """Read ``{"layers": {name: {"alpha":..., "beta":..., ...}}}`` (JSON) into Materials.

    Missing keys take the :class:`Material` defaults; unknown keys or non-numbers are an
    error.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(f"{path}: no such materials file") from None
    except (OSError, ValueError) as exc:
        raise ModelError(f"{path}: not a JSON materials file ({exc.__class__.__name__})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("layers"), dict):
        raise ModelError(f'{path}: expected {{"layers": {{name: {{"alpha": ..., ...}}}}}}')
    known = {f.name for f in dataclasses.fields(Material)}
    out = {}
    for name, params in doc["layers"].items():
        if not isinstance(params, dict):
            raise ModelError(f"{path}: layer {name!r} must map parameter names to numbers")
        bad = set(params) - known
        if bad:
            raise ModelError(f"{path}: layer {name!r} has unknown parameters {sorted(bad)} (known: {sorted(known)})")
        try:
            out[str(name)] = Material(**{k: float(v) for k, v in params.items()})
        except (TypeError, ValueError):
            raise ModelError(f"{path}: layer {name!r} parameters must be numbers") from None
    return out


def write_materials(materials: dict[str, Material], path) -> Path:
    """Write materials as ``{"layers": {name: {...}}}`` JSON (atomically)."""
    from ._output import atomic_file

    doc = {"layers": {name: m.to_dict() for name, m in materials.items()}}
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return Path(path)
