"""Tissue model + surgical plan -> post-operative face (paper section 4).

Boundary conditions (the contract between the tissue model and the solver):

* a bone attachment node whose bone triangle belongs to a *moved* segment is driven:
  its target is the segment's rigid transform applied to its rest position;
* a bone attachment node on bone that stays is constrained (never repositioned);
* a second-pass node with no bone under it (``attachment == PIECE_NONE``) within
  ``follow_mm`` (default 15 mm) of an attached bottom node belongs to that node's
  segment (driven or constrained with it): its depth was only estimated, and the tissue
  just beyond a bone's edge (under the chin, at the mandibular border) is carried by
  that bone. Farther second-pass nodes are free and follow the tissue like any inner
  node. (Free second-pass nodes next to driven ones lag behind them and turn the
  prisms between them inside out; on vhf_head_ct.nrrd 15 mm leaves none such.)

Only the region's skin is modelled; the skin just outside it (within ``BLEND_MM``) is
carried along smoothly by :class:`SkinBlend` so the face shows no step at the region's
edge, and the skin beyond does not move.

``stats["prisms"]["inverted_across_cut"]`` counts the inverted prisms whose bone
triangle spans two segments that move differently (:func:`across_cut`): the osteotomy
tears their bone face, which no placement of the tissue nodes can undo.

The solve is stateless: every plan (and every animation frame) is solved from the
rest state with the total bone transform.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import msc
from .errors import PlanError
from .plan import Plan, apply_transform, move_matrix, named_points, resolve, segment_faces, validate
from .segment import PIECE_NONE
from .surface import Mesh, submesh
from .tissue import TissueModel, face_regions, prism_volumes


@dataclass(eq=False)
class BoundaryConditions:
    """Driven node indices with their targets, and constrained node indices."""

    driven: np.ndarray
    targets: np.ndarray
    constrained: np.ndarray
    plan: Plan
    segment_names: tuple[str, ...]
    face_segment: np.ndarray
    transforms: dict[str, np.ndarray]
    node_segment: np.ndarray  # (V,) segment index of each bone attachment node, -1 free


@dataclass(eq=False)
class Result:
    """The prediction for one plan: post-operative meshes, displacements and numbers."""

    model: TissueModel
    bc: BoundaryConditions
    positions: np.ndarray
    skin_pre: Mesh
    skin_post: Mesh
    displacement: np.ndarray
    bone_post: Mesh
    bone_post_segment: np.ndarray
    solve: msc.MSCResult
    stats: dict = field(default_factory=dict)
    timing_s: dict = field(default_factory=dict)

    @property
    def plan(self) -> Plan:
        return self.bc.plan


_LATTICES: "weakref.WeakKeyDictionary[TissueModel, msc.Lattice]" = weakref.WeakKeyDictionary()


def model_lattice(model: TissueModel) -> msc.Lattice:
    """The MSC lattice of a model (built once per model object, then reused; the first
    call also loads the compiled kernels)."""
    lat = _LATTICES.get(model)
    if lat is None:
        msc.warmup()  # compile or load the kernels here, so solve timings are warm solves
        lat = msc.make_lattice(model.nodes, model.springs, rest=model.spring_rest, **model.spring_material_arrays())
        _LATTICES[model] = lat
    return lat


#: Second-pass nodes this close (mm) to an attached bottom node follow its segment.
FOLLOW_MM = 15.0


def boundary_conditions(model: TissueModel, plan: Plan, *, force: bool = False, fraction: float = 1.0,
                        follow_mm: float = FOLLOW_MM) -> BoundaryConditions:
    """The driven, constrained and free bone nodes of ``model`` under ``plan``.

    ``fraction`` scales every move (0 = rest, 1 = the full plan), for animations;
    ``follow_mm`` is the reach of the second-pass rule in the module docstring.
    """
    points = named_points(model.bone, model.bone_piece, model.landmarks)
    resolved = resolve(plan, points)
    masks = segment_faces(model.bone, model.bone_piece, resolved, points)
    validate(resolved, set(masks), force=force)
    names = tuple(masks)
    face_seg = np.full(model.bone.n_faces, -1, dtype=np.int64)
    for i, name in enumerate(names):
        face_seg[masks[name]] = i
    for mv in resolved.moves:
        if not masks[mv.segment].any():
            raise PlanError(f"segment {mv.segment!r} has no bone in this model (was the mandible found?)")
    transforms = {m.segment: move_matrix(m, points, fraction) for m in resolved.moves}
    bone_nodes = model.bone_nodes
    bf = np.asarray(model.bone_face)
    node_seg = np.where((bf >= 0) & (np.asarray(model.attachment) != PIECE_NONE), face_seg[np.maximum(bf, 0)], -1)
    loose = np.flatnonzero(node_seg < 0)
    held = np.flatnonzero(node_seg >= 0)
    if loose.size and held.size and follow_mm > 0:
        dist, near = cKDTree(model.nodes[bone_nodes[held]]).query(model.nodes[bone_nodes[loose]])
        close = dist <= follow_mm
        node_seg[loose[close]] = node_seg[held[near[close]]]
    driven_parts, target_parts = [], []
    moved = np.zeros(node_seg.shape, dtype=bool)
    for i, name in enumerate(names):
        sel = node_seg == i
        if name in transforms and sel.any():
            nodes = bone_nodes[sel]
            driven_parts.append(nodes)
            target_parts.append(apply_transform(transforms[name], model.nodes[nodes]))
            moved |= sel
    constrained = bone_nodes[(node_seg >= 0) & ~moved]
    driven = np.concatenate(driven_parts) if driven_parts else np.zeros(0, dtype=np.int64)
    targets = np.concatenate(target_parts) if target_parts else np.zeros((0, 3))
    order = np.argsort(driven, kind="stable")
    return BoundaryConditions(
        driven[order].astype(np.int64), targets[order], np.sort(constrained).astype(np.int64), resolved, names, face_seg,
        transforms, node_seg,
    )


def across_cut(model: TissueModel, bc: BoundaryConditions) -> np.ndarray:
    """(P,) True for the prisms of the deepest tissue layer whose bone triangle spans two
    segments that move differently (a moved one and a fixed one, or two moved ones): the
    osteotomy itself tears such a prism's bone face."""
    v = model.n_region
    seg = bc.node_segment
    moved = np.array([n in bc.transforms for n in bc.segment_names] + [False])
    tri = model.prisms[:, 3:] - (model.n_node_layers - 1) * v
    deep = model.prism_layer == model.n_node_layers - 2
    tri = np.where(deep[:, None], tri, 0)
    s = seg[tri]
    is_moved = moved[s]  # a free node (-1) indexes the trailing False
    fixed = (s >= 0) & ~is_moved
    any_moved = is_moved.any(axis=1)
    first = np.where(is_moved, s, np.iinfo(np.int64).max).min(axis=1)
    last = np.where(is_moved, s, -1).max(axis=1)
    two_moved = any_moved & (first != last)
    return deep & ((any_moved & fixed.any(axis=1)) | two_moved)


def moved_bone(model: TissueModel, bc: BoundaryConditions) -> tuple[Mesh, np.ndarray]:
    """The bone mesh after the plan: each segment a separate part, moved rigidly.

    Returns the mesh and the segment index of each of its faces.
    """
    parts, seg = [], []
    for i, name in enumerate(bc.segment_names):
        mask = bc.face_segment == i
        if not mask.any():
            continue
        part = submesh(model.bone, mask)
        if name in bc.transforms:
            part = Mesh(apply_transform(bc.transforms[name], part.vertices), part.faces)
        parts.append(part)
        seg.append(np.full(part.n_faces, i, dtype=np.int64))
    if not parts:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)), np.zeros(0, dtype=np.int64)
    offsets = np.cumsum([0] + [p.n_vertices for p in parts[:-1]])
    mesh = Mesh(np.concatenate([p.vertices for p in parts]), np.concatenate([p.faces + o for p, o in zip(parts, offsets)]))
    return mesh, np.concatenate(seg)


#: Skin outside the modelled region within this distance (mm) is blended (see SkinBlend).
BLEND_MM = 20.0


@dataclass(eq=False)
class SkinBlend:
    """Carry the region's skin displacement smoothly onto the skin just outside it.

    Only the region's skin is modelled; the rest of the skin does not move. Left alone,
    the skin would step at the region's edge (under the chin after a mouth opening, for
    instance). The skin vertices outside the region but within ``blend_mm`` of it get
    the harmonic extension of the displacement (the graph Laplacian of the skin mesh is
    zero there), with the region's displacement on one side and zero beyond
    ``blend_mm`` on the other. The factorisation is done once per model; each
    application is two triangular solves. Displacement statistics use the region only.
    """

    n_vertices: int
    region: np.ndarray
    free: np.ndarray
    coupling: object  # (F, V) sparse: adjacency from the free vertices to the region
    lu: object  # splu of the Laplacian restricted to the free vertices

    def apply(self, region_displacement: np.ndarray) -> np.ndarray:
        """(n, 3) skin displacement from the (V, 3) displacement of the region vertices."""
        out = np.zeros((self.n_vertices, 3))
        out[self.region] = region_displacement
        if self.free.size:
            out[self.free] = self.lu.solve(np.asarray(self.coupling @ region_displacement))
        return out


def skin_blend(skin: Mesh, region: np.ndarray, blend_mm: float = BLEND_MM) -> SkinBlend:
    """The :class:`SkinBlend` of a skin mesh and its modelled region (vertex indices)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    n = skin.n_vertices
    region = np.asarray(region, dtype=np.int64)
    outside = np.ones(n, dtype=bool)
    outside[region] = False
    free = np.zeros(0, dtype=np.int64)
    if blend_mm > 0 and region.size and outside.any():
        dist, _ = cKDTree(skin.vertices[region]).query(skin.vertices[outside], distance_upper_bound=blend_mm)
        free = np.flatnonzero(outside)[np.isfinite(dist)]
    if free.size == 0:
        return SkinBlend(n, region, free, None, None)
    f = skin.faces
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    adj = sp.csr_matrix((np.ones(i.size), (i, j)), shape=(n, n))
    adj.data[:] = 1.0  # an edge shared by two faces counts once
    lap = (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()
    lff = lap[free][:, free] + sp.identity(free.size) * 1e-9
    return SkinBlend(n, region, free, adj[free][:, region].tocsr(), splu(lff.tocsc()))


_BLENDS: "weakref.WeakKeyDictionary[TissueModel, SkinBlend]" = weakref.WeakKeyDictionary()


def model_blend(model: TissueModel) -> SkinBlend:
    """The :class:`SkinBlend` of a model's skin (built once per model object, then reused)."""
    blend = _BLENDS.get(model)
    if blend is None:
        blend = skin_blend(model.skin, model.region_vertices)
        _BLENDS[model] = blend
    return blend


def skin_after(model: TissueModel, positions: np.ndarray) -> Mesh:
    """The full skin mesh after a solve: the region's vertices at the solved skin nodes,
    the skin just outside the region blended (:class:`SkinBlend`), the rest unmoved."""
    region_disp = positions[model.skin_nodes] - model.skin.vertices[model.region_vertices]
    return Mesh(model.skin.vertices + model_blend(model).apply(region_disp), model.skin.faces)


def displacement_stats(displacement: np.ndarray, model: TissueModel) -> dict:
    """Skin displacement magnitude statistics (mm): overall and per facial region."""
    mag = np.linalg.norm(displacement[model.region_vertices], axis=1)

    def stats(x: np.ndarray) -> dict:
        if x.size == 0:
            return {"n": 0}
        return {
            "n": int(x.size),
            "max": float(x.max()),
            "mean": float(x.mean()),
            "p95": float(np.percentile(x, 95)),
        }

    out = {"overall": stats(mag)}
    for name, mask in face_regions(model).items():
        out[name] = stats(mag[np.asarray(mask, dtype=bool)])
    return out


def simulate(model: TissueModel, plan: Plan, *, force: bool = False) -> Result:
    """Predict the post-operative face for ``plan`` with the mass-spring chain.

    Example: ``simulate(build_model(make_phantom().volume), preset("setback", 6))``;
    ``result.stats["chin"]["mean"]`` is then the chin's mean skin displacement in mm.
    """
    t0 = time.perf_counter()
    bc = boundary_conditions(model, plan, force=force)
    t1 = time.perf_counter()
    lat = model_lattice(model)
    t2 = time.perf_counter()
    res = msc.solve(lat, bc.driven, bc.targets, bc.constrained)
    t3 = time.perf_counter()
    if not np.all(np.isfinite(res.positions)):
        raise PlanError("the solve produced non-finite positions; check the plan's moves")
    skin_post = skin_after(model, res.positions)
    disp = skin_post.vertices - model.skin.vertices
    bone_post, bone_seg = moved_bone(model, bc)
    vol_pre = prism_volumes(model.nodes, model.prisms)
    vol_post = prism_volumes(res.positions, model.prisms)
    torn = across_cut(model, bc)
    stats = displacement_stats(disp, model)
    stats["prisms"] = {
        "total": int(model.prisms.shape[0]),
        "inverted_before": int(np.count_nonzero(vol_pre <= 0)),
        "inverted_after": int(np.count_nonzero(vol_post <= 0)),
        "inverted_across_cut": int(np.count_nonzero((vol_post <= 0) & torn)),
        "across_cut": int(np.count_nonzero(torn)),
        "volume_change_percent": float(100.0 * (vol_post.sum() / vol_pre.sum() - 1.0)) if vol_pre.sum() else 0.0,
    }
    stats["springs"] = {
        "total": int(model.springs.shape[0]),
        "outside_limits": int(np.asarray(res.violated).size),
        "max_stretch_percent": float(100.0 * max(0.0, float(np.max(res.strain, initial=0.0)))),
        "max_compression_percent": float(100.0 * max(0.0, -float(np.min(res.strain, initial=0.0)))),
    }
    stats["nodes"] = {
        "total": int(model.nodes.shape[0]),
        "driven": int(bc.driven.size),
        "constrained": int(bc.constrained.size),
        "reached": int(np.count_nonzero(np.asarray(res.level) >= 0)),
        "wavefront_steps": int(res.steps),
    }
    t4 = time.perf_counter()
    timing = {"boundary_conditions": t1 - t0, "lattice": t2 - t1, "msc_solve": t3 - t2, "results": t4 - t3}
    return Result(model, bc, res.positions, model.skin, skin_post, disp, bone_post, bone_seg, res, stats, timing)


def animate(model: TissueModel, plan: Plan, n_frames: int = 12, *, force: bool = False) -> list[Mesh]:
    """Skin meshes for ``n_frames`` evenly spaced fractions (0..1] of the plan's moves.

    Each frame is one stateless solve with the interpolated total bone transform.
    """
    if n_frames < 1:
        raise PlanError("an animation needs at least one frame")
    lat = model_lattice(model)
    fractions = np.linspace(0.0, 1.0, n_frames + 1)[1:]
    bcs = [boundary_conditions(model, plan, force=force, fraction=float(f)) for f in fractions]
    driven = bcs[0].driven
    frames = np.stack([bc.targets for bc in bcs])
    pos = msc.animate(lat, driven, frames, bcs[0].constrained)
    return [skin_after(model, p) for p in pos]
