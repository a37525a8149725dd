"""Tissue model + surgical plan -> post-operative face (paper section 4).

The boundary conditions (which bone attachment nodes are driven, constrained or free)
come from :func:`craniosim.surgery.surgery_setup`, built once per model and plan.

Only the region's skin is modelled; the skin just outside it (within ``BLEND_MM``) is
carried along smoothly by :class:`SkinBlend` so the face shows no step at the region's
edge, and the skin beyond does not move.

``stats["prisms"]["inverted_across_cut"]`` counts the inverted prisms whose bone
triangle spans two segments that move differently (:func:`craniosim.surgery.across_cut`): the osteotomy
tears their bone face, which no placement of the tissue nodes can undo. The rule for
"inside the osteotomy" is :func:`craniosim.surgery.straddling`: a prism whose column
stands on bone that moves differently (every layer of it), a spring whose two rays do;
``inverted_straddling`` / ``inverted_outside_osteotomy`` and
``outside_limits_straddling`` / ``outside_limits_outside_osteotomy`` split the counts by
it (a good prediction has zero outside).

The solve is stateless: every plan (and every animation frame) is solved from the
rest state with the total bone transform, by the engine named (``engine="elastic"``, the
default, or ``"msc"``; :data:`craniosim.engine.DEFAULT_ENGINE`, :mod:`craniosim.engine`). Results have the same form for
every engine; ``timing_s`` has ``boundary_conditions``, ``prepare`` (the engine's
per-model or per-pattern work done in this call), ``solve`` and ``results``.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .engine import DEFAULT_ENGINE, EngineSolve, engine_element, solve_frames
from .engine import model_lattice  # noqa: F401 - re-exported (planner, reference.compare)
from .engine import solve_setup
from .errors import PlanError
from .geometry import Mesh
from .plan import Plan, move_matrix
from .surgery import OUTER_DEFAULT, SurgerySetup, across_cut, moved_bone, straddling, surgery_setup
from .tissue import TissueModel, face_regions, prism_volumes


@dataclass(eq=False)
class Result:
    """The prediction for one plan: post-operative meshes, displacements and numbers."""

    model: TissueModel
    setup: SurgerySetup
    positions: np.ndarray
    skin_pre: Mesh
    skin_post: Mesh
    displacement: np.ndarray
    bone_post: Mesh
    bone_post_segment: np.ndarray
    solve: EngineSolve
    stats: dict = field(default_factory=dict)
    timing_s: dict = field(default_factory=dict)

    @property
    def plan(self) -> Plan:
        """The plan, resolved on the model."""
        return self.setup.plan

    @property
    def engine(self) -> str:
        """The engine that solved it (:data:`craniosim.engine.ENGINES`)."""
        return self.solve.engine

    @property
    def element(self) -> str | None:
        """The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`), None for MSC."""
        return self.solve.element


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
        """The full skin displacement from the region's.

        Parameters
        ----------
        region_displacement : numpy.ndarray
            (V, 3) displacement of the region vertices (mm).

        Returns
        -------
        numpy.ndarray
            (n, 3) displacement of every skin vertex (mm).
        """
        out = np.zeros((self.n_vertices, 3))
        out[self.region] = region_displacement
        if self.free.size:
            out[self.free] = self.lu.solve(np.asarray(self.coupling @ region_displacement))
        return out


def skin_blend(skin: Mesh, region: np.ndarray, blend_mm: float = BLEND_MM) -> SkinBlend:
    """The :class:`SkinBlend` of a skin mesh and its modelled region.

    Parameters
    ----------
    skin : Mesh
        The whole skin surface.
    region : numpy.ndarray
        (V,) indices of the modelled vertices.
    blend_mm : float
        Reach of the blend outside the region (mm).

    Returns
    -------
    SkinBlend
    """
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
    """The :class:`SkinBlend` of a model's skin (built once per model object, then reused).

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    SkinBlend
    """
    blend = _BLENDS.get(model)
    if blend is None:
        blend = skin_blend(model.skin, model.region_vertices)
        _BLENDS[model] = blend
    return blend


def skin_after(model: TissueModel, positions: np.ndarray) -> Mesh:
    """The full skin mesh after a solve.

    Parameters
    ----------
    model : TissueModel
        The model.
    positions : numpy.ndarray
        (N, 3) solved node positions (mm).

    Returns
    -------
    Mesh
        The region's vertices at the solved skin nodes, the skin just outside the region
        blended (:class:`SkinBlend`), the rest unmoved.
    """
    region_disp = positions[model.skin_nodes] - model.skin.vertices[model.region_vertices]
    return Mesh(model.skin.vertices + model_blend(model).apply(region_disp), model.skin.faces)


def displacement_stats(displacement: np.ndarray, model: TissueModel) -> dict:
    """Skin displacement magnitude statistics, overall and per facial region.

    Parameters
    ----------
    displacement : numpy.ndarray
        (n, 3) displacement of every skin vertex (mm).
    model : TissueModel
        The model (its region and landmarks).

    Returns
    -------
    dict
        Per region (``overall``, then :func:`craniosim.tissue.face_regions`): ``n``, and
        ``max``, ``mean``, ``p95`` in mm.
    """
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


#: The facial regions a fold is located in (:func:`craniosim.tissue.face_regions`), in
#: order; a fold in none of them is placed in the upper or lower face (``FOLD_FALLBACK``).
FOLD_REGIONS = ("chin", "lips", "cheeks", "nose", "forehead")
FOLD_FALLBACK = ("lower_face", "upper_face")


def where_folded(model: TissueModel, positions: np.ndarray, folded: np.ndarray, counted: np.ndarray) -> dict:
    """Where prisms turned inside out lie, and whether the skin over them folds too.

    A prism can turn over beneath a skin that keeps its orientation (the layers below
    pass through one another) or with its skin triangle flipped (the surface itself
    folds, which the pictures show); a surgeon reads the two differently.

    Parameters
    ----------
    model : TissueModel
        The model.
    positions : numpy.ndarray
        (N, 3) solved node positions.
    folded : numpy.ndarray
        (P,) bool, the prisms to locate (e.g. inverted away from the osteotomy).
    counted : numpy.ndarray
        (P,) bool, the prisms whose skin triangle is counted (e.g. away from the osteotomy).

    Returns
    -------
    dict
        ``inverted_by_region``: the ``folded`` prisms per facial region of
        :data:`FOLD_REGIONS` (the region holding most of the prism's three rays; else
        ``lower_face`` or ``upper_face``; ``other`` for none), nonzero counts only; ``skin_flipped``: the skin triangles of
        ``counted`` prisms of the outer layer whose normal turned by more than 90°.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> m = phantom_model()
    >>> none = np.zeros(m.prisms.shape[0], dtype=bool)
    >>> where_folded(m, m.nodes, none, ~none)
    {'inverted_by_region': {}, 'skin_flipped': 0}
    """
    prisms = np.asarray(model.prisms)
    v = model.n_region
    rays = prisms[folded, :3] % v
    regions = face_regions(model)
    where = np.full(rays.shape[0], len(FOLD_REGIONS) + len(FOLD_FALLBACK))  # "other"
    for names, start in ((FOLD_FALLBACK, len(FOLD_REGIONS)), (FOLD_REGIONS, 0)):  # a named region wins
        votes = np.stack([np.asarray(regions[r], dtype=bool)[rays].sum(axis=1) for r in names], axis=1)
        where = np.where(votes.max(axis=1, initial=0) > 0, start + votes.argmax(axis=1), where)
    names = FOLD_REGIONS + FOLD_FALLBACK + ("other",)
    by_region = {names[i]: int(n) for i, n in zip(*np.unique(where, return_counts=True))}
    outer = (np.asarray(model.prism_layer) == 0) & counted
    tri = prisms[outer, :3]

    def normals(x: np.ndarray) -> np.ndarray:
        p = np.asarray(x, dtype=np.float64)[tri]
        return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])

    flipped = np.einsum("ij,ij->i", normals(model.nodes), normals(positions)) < 0
    return {"inverted_by_region": by_region, "skin_flipped": int(np.count_nonzero(flipped))}


def fold_places(by_region: dict) -> str:
    """Where folds lie, in words, from :func:`where_folded`'s ``inverted_by_region``.

    Parameters
    ----------
    by_region : dict
        Counts of folded prisms by region name (``other``: in none).

    Returns
    -------
    str
        "N in the REGION, ..." in the mapping's order.

    Examples
    --------
    >>> fold_places({"chin": 3, "lower_face": 1, "other": 2})
    '3 in the chin, 1 in the lower face, 2 elsewhere'
    """
    return ", ".join(f"{n} in the {r.replace('_', ' ')}" if r != "other" else f"{n} elsewhere"
                     for r, n in by_region.items())


def simulate(model: TissueModel, plan: Plan, *, force: bool = False, engine: str = DEFAULT_ENGINE,
             outer: str = OUTER_DEFAULT, element: str | None = None) -> Result:
    """Predict the post-operative face for ``plan``.

    Parameters
    ----------
    model : TissueModel
        The tissue model.
    plan : Plan
        Segments and moves.
    force : bool
        Allow moves beyond the plan sanity bounds.
    engine : str
        ``"msc"`` (the mass-spring chain) or ``"elastic"`` (linear elasticity), see
        :mod:`craniosim.engine`.
    outer : {"still", "free", "fixed"}
        The tissue block's outer-boundary rule (:func:`craniosim.surgery.outer_nodes`;
        default: rim rays over bone that stays are held at rest).
    element : str or None
        The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`; None: its
        default, :data:`craniosim.elastic.DEFAULT_ELEMENT`); MSC takes none.

    Returns
    -------
    Result
        Post-operative skin and bone, skin displacement (mm) and ``stats``: displacement
        per facial region (mm), prism and spring quality, node counts.

    Raises
    ------
    PlanError
        For an impossible plan or a solve that produced non-finite positions.
    SolverError
        For an unknown engine or element, or an element named with MSC.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> result = simulate(phantom_model(), preset("setback", 6))
    >>> 1.0 < result.stats["chin"]["mean"] < 6.0, result.stats["forehead"]["max"] < 0.5
    (True, True)
    >>> result.engine, simulate(phantom_model(), preset("setback", 6), engine="msc").engine
    ('elastic', 'msc')
    """
    element = engine_element(engine, element)
    t0 = time.perf_counter()
    setup = surgery_setup(model, plan, force=force, outer=outer)
    t1 = time.perf_counter()
    res = solve_setup(model, setup, engine, element=element)
    t3 = time.perf_counter()
    if not np.all(np.isfinite(res.positions)):
        raise PlanError("the solve produced non-finite positions; check the plan's moves")
    skin_post = skin_after(model, res.positions)
    disp = skin_post.vertices - model.skin.vertices
    bone_post, bone_seg = moved_bone(setup)
    vol_pre = prism_volumes(model.nodes, model.prisms)
    vol_post = prism_volumes(res.positions, model.prisms)
    torn = across_cut(setup)
    cut_prisms, cut_springs = straddling(setup)
    inverted = vol_post <= 0
    violated = np.asarray(res.violated, dtype=np.int64)
    stats = displacement_stats(disp, model)
    stats["prisms"] = {
        "total": int(model.prisms.shape[0]),
        "inverted_before": int(np.count_nonzero(vol_pre <= 0)),
        "inverted_after": int(np.count_nonzero(vol_post <= 0)),
        "inverted_across_cut": int(np.count_nonzero((vol_post <= 0) & torn)),
        "across_cut": int(np.count_nonzero(torn)),
        "straddling": int(np.count_nonzero(cut_prisms)),
        "inverted_straddling": int(np.count_nonzero(inverted & cut_prisms)),
        "inverted_outside_osteotomy": int(np.count_nonzero(inverted & ~cut_prisms)),
        "volume_change_percent": float(100.0 * (vol_post.sum() / vol_pre.sum() - 1.0)) if vol_pre.sum() else 0.0,
        **where_folded(model, res.positions, inverted & ~cut_prisms, ~cut_prisms),
    }
    stats["springs"] = {
        "total": int(model.springs.shape[0]),
        "outside_limits": int(violated.size),
        "straddling": int(np.count_nonzero(cut_springs)),
        "outside_limits_straddling": int(np.count_nonzero(cut_springs[violated])),
        "outside_limits_outside_osteotomy": int(np.count_nonzero(~cut_springs[violated])),
        "max_stretch_percent": float(100.0 * max(0.0, float(np.max(res.strain, initial=0.0)))),
        "max_compression_percent": float(100.0 * max(0.0, -float(np.min(res.strain, initial=0.0)))),
    }
    stats["nodes"] = {
        "total": int(model.nodes.shape[0]),
        "driven": int(setup.driven.size),
        "constrained": int(setup.constrained.size),
        "held_rim": int(setup.held.size),
        "reached": int(res.reached),
        "wavefront_steps": int(res.steps),
    }
    t4 = time.perf_counter()
    timing = {"boundary_conditions": t1 - t0, "prepare": res.prepare_s, "solve": res.solve_s, "results": t4 - t3}
    return Result(model, setup, res.positions, model.skin, skin_post, disp, bone_post, bone_seg, res, stats, timing)


def animate(model: TissueModel, plan: Plan, n_frames: int = 12, *, force: bool = False,
            engine: str = DEFAULT_ENGINE, outer: str = OUTER_DEFAULT, element: str | None = None) -> list[Mesh]:
    """Skin meshes for evenly spaced fractions (0..1] of the plan's moves.

    Each frame is one stateless solve with the interpolated total bone transform.

    Parameters
    ----------
    model : TissueModel
        The tissue model.
    plan : Plan
        Segments and moves.
    n_frames : int
        Number of frames (the last is the whole plan).
    force : bool
        Allow moves beyond the plan sanity bounds.
    engine : str
        ``"msc"`` or ``"elastic"`` (:mod:`craniosim.engine`).
    outer : {"still", "free", "fixed"}
        The outer-boundary rule (:func:`craniosim.surgery.outer_nodes`).
    element : str or None
        The elastic engine's element (as for :func:`simulate`).

    Returns
    -------
    list of Mesh
        The full skin mesh of each frame (mm).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> frames = animate(phantom_model(), preset("mouth_opening", 10), 3)
    >>> len(frames), frames[-1].n_vertices == phantom_model().skin.n_vertices
    (3, True)
    """
    if n_frames < 1:
        raise PlanError("an animation needs at least one frame")
    element = engine_element(engine, element)
    fractions = np.linspace(0.0, 1.0, n_frames + 1)[1:]
    setup = surgery_setup(model, plan, force=force, outer=outer)
    bcs = [setup.at_fraction(float(f)) for f in fractions]
    driven, constrained = bcs[0][0], bcs[0][2]
    frames = np.stack([targets for _, targets, _ in bcs])
    turns = np.stack([setup.rotations(driven, {m.segment: move_matrix(m, setup.points, float(f)) for m in setup.plan.moves})
                      for f in fractions])
    pos = solve_frames(model, driven, frames, constrained, engine, rotation_frames=turns, bodies=setup.bodies,
                       element=element)
    return [skin_after(model, p) for p in pos]
