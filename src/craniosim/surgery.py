"""Tissue model + plan -> boundary conditions: the one :class:`SurgerySetup` every solver uses.

:func:`surgery_setup` resolves a plan against a model once: the named points, the
segments' bone faces, which bone attachment node belongs to which segment, each moved
segment's rigid transform, and from those the boundary conditions (paper section 4):

* a bone attachment node whose bone triangle belongs to a *moved* segment is driven:
  its target is the segment's rigid transform applied to its rest position;
* a bone attachment node on bone that stays is constrained (never repositioned);
* a second-pass node with no bone under it (``attachment == PIECE_NONE``: the thin free
  margin the tissue model keeps beyond the skin with bone beneath,
  :data:`craniosim.tissue.BONE_MARGIN_MM`) within ``follow_mm`` (default
  :data:`FOLLOW_MM`, 15 mm) of an attached bottom node of its own jaw (the rays above
  the lip level run to the upper centre, those below it to the lower one) belongs to
  that node's segment (driven or constrained with it): the tissue just beyond a bone's
  edge is carried by that bone. (Measured from any jaw, the phantom's lower lip column
  at the stomion, without bone, took the skull's segment or the mandible's by where its
  estimated bottom lay.) ``follow_mm = 0`` leaves every such node free, for comparison: free margin
  nodes beside driven ones lag behind them and turn the prisms between them inside out
  (phantom, 15 degree mouth opening: 140 prisms outside the osteotomy against 21 with
  15 mm; the standard plans' ratios move by at most 0.1, the vhf chin's most). A margin
  ray on the region's rim is judged by the nearest column on found bone, on the skin
  (:func:`margin_columns`): its side wall is that column's, and its bottom node, when
  the follow rule leaves it free, that column's segment.
* the tissue block's outer boundary (``outer``, default :data:`OUTER_DEFAULT`
  ``"still"``): the block is cut out of the face along the region's rim, and its side
  walls are the rays of the rim vertices (:func:`model_rim`: the region's outer rim and
  the holes in the nose; the other holes inside the region, skin triangles dropped where
  a column tangled, have tissue on every side and are no walls). Beside the operated bone -- a rim ray whose
  bone node lies within :data:`OUTER_MARGIN_MM` (10 mm) of any segment but the skull
  (:func:`operated_rim`) -- the wall is free: the tissue there goes where the tissue
  beside it goes, and a wall held there would pin tissue the bone drags along. Every
  other wall **follows its bone** (:func:`outer_targets`, taper width 10 mm): its nodes
  are prescribed, at rest over still bone, moved with the segment's transform over a
  moved one (the skull, if a plan moves it). Which walls are free depends on the
  osteotomies only, not on the moves, and every prescription is a continuous function
  of the transforms (a segment with no transform moves like one with the identity): a
  move of size ``eps`` changes the boundary conditions by at most ``eps`` and the
  elastic prediction by O(``eps``), in ``simulate`` and in the planner alike, and the
  driven nodes do not change with the size of a move. ``"free"`` (traction-free side walls) and
  ``"fixed"`` (every rim ray held at rest) are there for comparison. The rule is
  applied here, so every engine (MSC, the elastic engine, the FEM and MSS references)
  gets the same boundary conditions.

* the *bodies* (:attr:`SurgerySetup.bodies`): every operated segment (all but the skull)
  is a rigid body whether or not the plan moves it. The boundary conditions above do not
  say which bone a node belongs to; MSC needs it to be continuous where a segment starts
  to move (a still segment's nodes are constrained, a moved one's driven): it starts its
  wavefront from every body, the still ones at rest, and holds the tissue over each body
  by the others, each by as much as it moves less than that tissue (:mod:`craniosim.msc`,
  rule 5). Every solver call passes them with the boundary conditions: a setup is
  solved whole by :func:`craniosim.engine.solve_setup` (``simulate``, the planner) or
  :func:`craniosim.engine.msc_solve_setup` (``compare``, ``calibrate``), which take the
  rotations and the bodies from it, so every MSC caller solves the same way.

:func:`craniosim.simulate.simulate`, the planner (:mod:`craniosim.planner`, which
re-solves for new transforms with :meth:`SurgerySetup.boundary`) and the reference
solvers (:mod:`craniosim.reference`) all take their boundary conditions from here.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .errors import PlanError
from .geometry import Mesh, apply_transform, empty_mesh, submesh
from .plan import Move, Plan, check_condyles, move_matrix, named_points, resolve, segment_faces, validate
from .segment import PIECE_NONE
from .tissue import TissueModel

__all__ = ["FOLLOW_MM", "OUTER_DEFAULT", "OUTER_MARGIN_MM", "OUTER_RULES", "SurgerySetup", "across_cut", "held_nodes", "moved_bone",
           "model_rim", "motion_groups", "OUTER_STRAIN", "outer_nodes", "outer_reach", "outer_targets", "operated_rim",
           "rim_segment_distance", "rim_vertices", "shortfall_pairs", "straddling", "stretch_shortfall",
           "surgery_setup", "degloved_contact", "FORNIX_MAX_MM", "margin_columns", "nasal_columns", "nose_rule_columns", "released_boundary",
           "vestibule_columns"]

#: A segment transform whose rotation part is exactly this turns nothing (rotation vector 0).
_IDENTITY3 = np.eye(3)

#: Second-pass nodes this close (mm) to an attached bottom node follow its segment
#: (0: none does, they are free; see the module notes).
FOLLOW_MM = 15.0


#: Outer-boundary rules of the tissue block (see :func:`outer_nodes`).
OUTER_RULES = ("still", "free", "fixed")
#: The default outer-boundary rule: the side walls follow their bone (see :func:`outer_targets`).
OUTER_DEFAULT = "still"
#: ``"still"`` leaves the side walls within this distance (mm) of an operated segment's bone
#: free, and its taper (a prescribed share of a moved segment's motion, weight
#: ``(1 - d / h)^2``) is at least this wide. Holding
#: the rim at rest right beside moved bone pins tissue the moving bone drags along and turns
#: prisms over (6 mm setback, paper law, rim held wherever the bone is still: 19 prisms
#: inverted on the phantom, 13 on vhf_head_ct.nrrd, against 5 and 4 with free side walls);
#: beyond about 10 mm the tissue barely moves (see benchmarks/choose_materials.py).
OUTER_MARGIN_MM = 10.0
#: Used by :func:`held_nodes` / :func:`outer_nodes` (the rule without a plan, from driven
#: nodes only): the walls not held reach ``move / OUTER_STRAIN`` from a driven node where
#: that is more than the margin. :class:`SurgerySetup` keeps the walls free within the
#: margin of the operated bone whatever the move: a margin that grows with the move
#: switches walls between free and held as the move changes (a jump in the prediction),
#: and changes the driven set between the frames of an animation. (b11mouth measured the
#: growing margin at 20 degrees of mouth opening: springs beyond their limits outside the
#: osteotomy 359 -> 185 on the phantom, 115 -> 88 on vhf_head_ct.nrrd; MSC.)
OUTER_STRAIN = 1.0


def outer_reach(moves, margin_mm: float = OUTER_MARGIN_MM, strain: float = OUTER_STRAIN) -> float:
    """The taper width ``h`` of the ``"still"`` rule (mm).

    Parameters
    ----------
    moves : array_like
        How far the driven bone nodes move (mm).
    margin_mm : float
        The width for small moves (mm; :data:`OUTER_MARGIN_MM`).
    strain : float
        The strain a side wall may take over the taper (:data:`OUTER_STRAIN`).

    Returns
    -------
    float
        ``max(margin_mm, max(moves) / strain)``: continuous in the moves.

    Examples
    --------
    >>> outer_reach([6.0]), outer_reach([30.0])
    (10.0, 30.0)
    """
    m = np.asarray(moves, dtype=np.float64).reshape(-1)
    big = float(m.max()) / strain if m.size and strain > 0 else 0.0
    return max(float(margin_mm), big)


def rim_vertices(region_faces: np.ndarray, n_region: int, *, walls: np.ndarray | None = None) -> np.ndarray:
    """Region vertices on the tissue block's side walls (the region's rim).

    The region's boundary (the ends of edges used by one triangle) is a set of loops.
    Without ``walls`` every loop is a side wall. With it, a loop is a wall when it is the
    loop with the most edges in its connected part of the region (the outer rim) or when
    one of its vertices is marked in ``walls``; any other loop is a *hole* inside the
    region, with modelled tissue on every side, and its vertices are not returned: the
    outer-boundary rule leaves their rays alone (:func:`model_rim`).

    Parameters
    ----------
    region_faces : (T, 3) int array
        The region's skin triangles (region-local indices).
    n_region : int
        V, the number of region vertices.
    walls : (V,) bool array_like, optional
        Region vertices whose loop is a wall whatever its size.

    Returns
    -------
    (R,) int64 array
        Sorted region vertex indices.

    Examples
    --------
    >>> rim_vertices(np.array([[0, 1, 2], [0, 2, 3]]), 4).tolist()
    [0, 1, 2, 3]

    A square of 3 x 3 quads (16 vertices) with its centre quad (vertices 5, 6, 9, 10)
    dropped: a hole, unless one of its vertices is marked a wall.

    >>> q = [(i + 4 * j, i + 1 + 4 * j, i + 5 + 4 * j, i + 4 + 4 * j) for j in range(3) for i in range(3)]
    >>> f = np.array([t for k, (a, b, c, d) in enumerate(q) if k != 4 for t in ((a, b, c), (a, c, d))])
    >>> rim_vertices(f, 16, walls=np.zeros(16, bool)).tolist()
    [0, 1, 2, 3, 4, 7, 8, 11, 12, 13, 14, 15]
    >>> rim_vertices(f, 16).size, rim_vertices(f, 16, walls=np.arange(16) == 5).size
    (16, 16)
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .geometry import face_components, unique_edges

    faces = np.asarray(region_faces, dtype=np.int64).reshape(-1, 3)
    v = int(n_region)
    edges, count = unique_edges(faces, v, return_counts=True)
    b = edges[count == 1]
    if walls is None or b.shape[0] == 0:
        return np.unique(b.ravel())
    graph = coo_matrix((np.ones(b.shape[0], dtype=np.int8), (b[:, 0], b[:, 1])), shape=(v, v))
    loop = connected_components(graph, directed=False)[1][b[:, 0]]  # the loop of each boundary edge
    n_edges = np.bincount(loop)
    _, face_part = face_components(Mesh(np.zeros((v, 3)), faces))
    vertex_part = np.zeros(v, dtype=np.int64)
    vertex_part[faces.ravel()] = np.repeat(face_part, 3)
    part = vertex_part[b[:, 0]]
    # per part of the region, its loop with the most edges (ties: the lowest loop label)
    order = np.lexsort((loop, -n_edges[loop], part))
    first = np.r_[True, part[order][1:] != part[order][:-1]]
    wall = np.zeros(n_edges.size, dtype=bool)
    wall[loop[order][first]] = True
    marked = np.asarray(walls, dtype=bool).reshape(-1)
    wall[loop[marked[b[:, 0]] | marked[b[:, 1]]]] = True
    return np.unique(b[wall[loop]].ravel())


def model_rim(model: TissueModel) -> np.ndarray:
    """The model's side walls: :func:`rim_vertices` with the region's holes told apart.

    The rule: the outer rim of each connected part of the region is a wall, and so is a
    hole with a vertex in the nose (``face_regions(model)["nose"]``): a hole there is the
    nasal tip, whose cartilage the tissue layers do not model and which holds the tip to
    the nasal bones (freeing the phantom's two nose holes lifts the Le Fort I
    pronasale / A point ratio from 0.19-0.22 to 0.48-0.50, published 0.17-0.25). Every
    other hole -- skin the build dropped inside the region (:mod:`craniosim.tissue.build`:
    triangles whose tissue column tangled, step 6, or skin without bone beneath, step 3c),
    3-14 vertices in the cheeks, about the jaw and on the forehead -- has modelled soft
    tissue on every side and is solved like the region inside: the bone node by its
    bone, the others free. Held as walls, those holes pinned
    the tissue at rest beside the moving jaw: in a 20 degree mouth opening on
    vhf_head_ct.nrrd 178 pairs of a driven and a held node end farther apart than a path
    of springs at their stretch limits reaches (up to 11.4 mm short), so no placement of
    the tissue could keep the springs within their limits; with the holes inside, none
    (README, "Convergence, move size and the mouth opening";
    ``benchmarks/mouth_opening_diagnosis.py``).

    Parameters
    ----------
    model : TissueModel
        The model (its region triangles and landmarks).

    Returns
    -------
    (R,) int64 array
        Sorted region vertex indices.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> m = phantom_model()
    >>> model_rim(m).size < rim_vertices(m.region_faces, m.n_region).size
    True
    """
    from .tissue import face_regions

    walls = np.asarray(face_regions(model)["nose"], dtype=bool)
    return rim_vertices(model.region_faces, model.n_region, walls=walls)


def held_nodes(rim: np.ndarray, n_region: int, n_node_layers: int, outer: str, driven=(), *,
               nodes: np.ndarray | None = None, margin_mm: float = OUTER_MARGIN_MM, moves=None,
               stretch: float | None = None) -> np.ndarray:
    """Nodes held at rest by an outer-boundary rule (see :func:`outer_nodes`).

    Parameters
    ----------
    rim : (R,) int array
        Rim region vertices (:func:`rim_vertices`).
    n_region, n_node_layers : int
        V and L of the model (node ``l V + r`` on the ray of region vertex ``r``).
    outer : {"still", "free", "fixed"}
        The rule.
    driven : (K,) int array_like
        Driven bone nodes (the bone nodes of the moved segments).
    nodes : (N, 3) array_like, optional
        Rest positions of the model's nodes (mm); with them ``"still"`` holds the rim rays
        whose bone node lies farther than the taper width :func:`outer_reach` from every
        driven node (their prescribed motion is zero); without them only the rays over
        driven bone are not held.
    margin_mm : float
        The taper width for small moves (mm; default :data:`OUTER_MARGIN_MM`).
    moves : (K,) array_like, optional
        How far each driven node moves (mm): the taper widens to ``max(moves) / stretch``.
    stretch : float, optional
        The strain a side wall may take (:data:`OUTER_STRAIN`; default: that).

    Returns
    -------
    (H,) int64 array
        Sorted node indices, none of them driven.

    Examples
    --------
    >>> held_nodes(np.array([0, 1]), 2, 2, "fixed").tolist()
    [0, 1, 2, 3]
    """
    if outer not in OUTER_RULES:
        raise PlanError(f"unknown outer-boundary rule {outer!r} (known: {', '.join(OUTER_RULES)})")
    rim = np.asarray(rim, dtype=np.int64)
    v, nl = int(n_region), int(n_node_layers)
    driven = np.asarray(driven, dtype=np.int64).reshape(-1)
    if outer == "free" or rim.size == 0:
        return np.zeros(0, dtype=np.int64)
    if outer == "still":
        bone = (nl - 1) * v + rim
        free = np.isin(bone, driven)
        if nodes is not None and driven.size:
            from scipy.spatial import cKDTree

            pos = np.asarray(nodes, dtype=np.float64)
            reach = outer_reach(() if moves is None else moves, margin_mm,
                                OUTER_STRAIN if stretch is None else stretch)
            dist, _ = cKDTree(pos[driven]).query(pos[bone])
            free |= dist <= reach
        rim = rim[~free]
    nodes = (np.arange(nl)[:, None] * v + rim[None, :]).reshape(-1)
    return np.setdiff1d(nodes, driven)


def outer_targets(nodes: np.ndarray, rim: np.ndarray, n_region: int, n_node_layers: int, distance: np.ndarray,
                  transforms, owned: np.ndarray, reach_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``"still"`` rule: where each rim ray's nodes go (the side walls follow their bone).

    A rim ray whose bone node lies ``d_s`` from the nearest bone node of segment ``s``
    moves every node ``x`` of its ray to ``x + sum_s w_s (T_s x - x) / max(1, sum_s w_s)``
    with ``w_s = (1 - d_s / h)^2`` for ``d_s < h`` (else 0) and ``T_s`` the segment's
    rigid transform (the identity for a segment that stays). Over bone of one segment,
    farther than ``h`` from the others, the ray moves rigidly with its bone; near an
    osteotomy the move is shared, about half each side of the cut, fading to the bone's
    own over ``h``. Linear in the segments' displacements with weights fixed by the
    geometry and by ``h`` (continuous in the moves), so the side walls are a continuous
    function of the transforms.

    Parameters
    ----------
    nodes : (N, 3) array_like
        Rest positions of the model's nodes (mm).
    rim : (R,) int array
        Rim region vertices (:func:`rim_vertices`).
    n_region, n_node_layers : int
        V and L of the model (node ``l V + r`` on the ray of region vertex ``r``).
    distance : (R, S) array_like
        Distance (mm) from each rim ray's bone node to the nearest bone node of each segment
        (``inf`` for a segment with none).
    transforms : sequence of S (4, 4) arrays or None
        Each segment's rigid transform (None: it stays).
    owned : (R,) bool array_like
        Rays whose bone node belongs to a segment: that node follows its segment as a bone
        node, so only the ray's other nodes are returned; a ray with no bone (a free
        second-pass node) returns all its nodes.
    reach_mm : float
        The taper width ``h`` (mm; :func:`outer_reach`), > 0.

    Returns
    -------
    index : (P,) int64 array
        The rim rays' nodes, sorted.
    targets : (P, 3) float array
        Where they go (mm); exactly their rest positions where no moved segment lies
        within ``h`` (or every moved segment's transform is the identity).

    Examples
    --------
    A two-ray rim over one segment moved 1 mm: the upper node of the ray over it moves
    1 mm, the other ray, 5 mm from it with a still segment of its own, by a share.

    >>> x = np.array([[0., 0, 1], [5, 0, 1], [0, 0, 0], [5, 0, 0]])
    >>> t = np.eye(4); t[0, 3] = 1.0
    >>> d = np.array([[0.0, 5.0], [5.0, 0.0]])
    >>> i, tg = outer_targets(x, np.array([0, 1]), 2, 2, d, [t, None], np.array([True, True]), 10.0)
    >>> i.tolist(), np.round(tg[:, 0] - x[i, 0], 3).tolist()
    ([0, 1], [0.8, 0.2])
    """
    pos = np.asarray(nodes, dtype=np.float64)
    rim = np.asarray(rim, dtype=np.int64).reshape(-1)
    v, nl = int(n_region), int(n_node_layers)
    layers = np.arange(nl)[:, None] * v + rim[None, :]  # (L, R)
    keep = np.ones(layers.shape, dtype=bool)
    keep[nl - 1] = ~np.asarray(owned, dtype=bool).reshape(-1)
    if rim.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    t = np.asarray(distance, dtype=np.float64).reshape(rim.size, -1) / float(reach_mm)
    w = np.where(t < 1.0, (1.0 - np.minimum(t, 1.0)) ** 2, 0.0)  # (R, S)
    share = w / np.maximum(1.0, w.sum(axis=1))[:, None]
    x = pos[layers]  # (L, R, 3)
    disp = np.zeros_like(x)
    for s, tr in enumerate(transforms):
        if tr is None or not share[:, s].any():
            continue
        moved = apply_transform(np.asarray(tr, dtype=np.float64), x.reshape(-1, 3)).reshape(x.shape)
        disp += share[None, :, s, None] * (moved - x)
    index = layers[keep]
    order = np.argsort(index, kind="stable")
    return index[order], (x + disp)[keep][order]


def outer_nodes(model, outer: str = OUTER_DEFAULT, driven=(), *, margin_mm: float = OUTER_MARGIN_MM,
                targets=None) -> np.ndarray:
    """Model nodes held at rest by the outer-boundary rule of the tissue block.

    The tissue block is cut out of the face along the region's rim; its side walls
    are the rays (all node layers) of the rim vertices. The rules:

    * ``"still"`` (default): walls beside the operated bone free, the others follow
      their bone (module notes; :meth:`SurgerySetup.boundary` applies it with the plan's
      segments). Without a plan the driven nodes stand for the operated bone: the walls
      within the taper width (:func:`outer_reach`: ``margin_mm``, or with ``targets``
      the largest move divided by :data:`OUTER_STRAIN` where that is larger) of a
      driven node are not held, the others are held at rest -- the nodes this function
      returns. The tissue beyond the region lies on bone that does not move and does
      not move either, which is what the skin outside the region does (``simulate``
      keeps it still beyond the skin blend).
    * ``"free"``: traction-free side walls (the block floats at its rim; over still
      bone the rim then moves up to the full bone move).
    * ``"fixed"``: every rim ray held, over moved bone too (for comparison: it pins
      tissue whose bone moves).

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model.
    outer : {"still", "free", "fixed"}
        The rule.
    driven : (K,) int array_like
        The plan's driven bone nodes (only ``"still"`` uses them).
    margin_mm : float
        ``"still"``'s taper width for small moves (mm).
    targets : (K, 3) array_like, optional
        The driven nodes' targets (mm): the taper widens to the largest move divided by
        :data:`OUTER_STRAIN` where that is larger.

    Returns
    -------
    (H,) int64 array
        Sorted node indices, none of them driven.

    Raises
    ------
    PlanError
        For an unknown rule.
    """
    rim = model_rim(model)
    moves = None
    if targets is not None:
        d = np.asarray(driven, dtype=np.int64).reshape(-1)
        moves = np.linalg.norm(np.asarray(targets, dtype=np.float64).reshape(-1, 3) - model.nodes[d], axis=1)
    return held_nodes(rim, model.n_region, model.n_node_layers, outer, driven, nodes=model.nodes, margin_mm=margin_mm,
                      moves=moves, stretch=OUTER_STRAIN)


@dataclass(eq=False)
class SurgerySetup:
    """A plan resolved on a model: segments, transforms and boundary conditions.

    Attributes
    ----------
    model : TissueModel
        The model.
    plan : Plan
        The plan with every named point, axis and seed resolved to LPS coordinates.
    points : dict of str to numpy.ndarray
        The model's named points (:func:`craniosim.plan.named_points`, mm).
    segment_names : tuple of str
        Every segment (cut segments first, then the pieces ``skull`` and ``mandible``).
    face_segment : numpy.ndarray
        (F,) segment index of every bone face (-1: none).
    node_segment : numpy.ndarray
        (V,) segment index of every bone attachment node (-1: free).
    segment_nodes : dict of str to numpy.ndarray
        The bone attachment nodes (model node indices, sorted) of each segment.
    transforms : dict of str to numpy.ndarray
        (4, 4) rigid transform of every moved segment.
    driven : numpy.ndarray
        (K,) sorted node indices moved to ``targets``: the bone attachment nodes of the
        moved segments and (rule ``"still"``) the rim nodes the side walls move
        (:func:`outer_targets`).
    targets : numpy.ndarray
        (K, 3) their target positions (mm).
    constrained : numpy.ndarray
        (C,) sorted node indices that stay at rest: the bone attachment nodes of the
        segments that stay and the rim nodes the outer-boundary rule holds.
    force : bool
        Whether moves beyond the plan sanity bounds were allowed.
    condyle_shift_mm : dict of str to float
        How far the plan moves each condyle's centre (``condyle_l``, ``condyle_r``; mm):
        0 for a BSSO or a rotation about the condylar axis.
    outer : str
        The outer-boundary rule (:func:`outer_nodes`).
    rim : numpy.ndarray
        (R,) region vertices on the region's rim (:func:`rim_vertices`).
    held : numpy.ndarray
        (H,) sorted rim nodes the outer-boundary rule holds at rest for the plan (part of
        ``constrained``).
    outer_margin_mm : float
        ``"still"``'s taper width for small moves (mm; :func:`outer_reach`).
    rim_distance : numpy.ndarray
        (R, S) distance (mm) from each rim ray's bone node to the nearest bone attachment
        node of each segment (``inf`` where a segment has none): the ``"still"`` rule's
        geometry, fixed for the setup (:func:`outer_targets`).
    rim_free : numpy.ndarray
        (R,) bool: rim rays whose side wall is free under ``"still"`` (bone node within
        ``outer_margin_mm`` of bone of any segment but the skull: :func:`operated_rim`);
        fixed for the setup, whatever the transforms.
    bodies : numpy.ndarray
        (N,) int64 over the model's nodes: the segment index of every bone attachment
        node of an operated segment (every segment but the skull, moved or not), -1
        elsewhere (the skull, the tissue, free nodes). Fixed by the osteotomies, not by
        the moves; MSC's rule 5 (:func:`craniosim.engine.msc_boundary`).
    margin_anchor : numpy.ndarray
        (V,) int64 over the region's columns: the column whose bone node judges each
        column's side wall (:func:`margin_columns`; itself where bone was found beneath).
    """

    model: TissueModel
    plan: Plan
    points: dict
    segment_names: tuple[str, ...]
    face_segment: np.ndarray
    node_segment: np.ndarray
    segment_nodes: dict
    transforms: dict
    driven: np.ndarray
    targets: np.ndarray
    constrained: np.ndarray
    force: bool = False
    condyle_shift_mm: dict | None = None
    outer: str = OUTER_DEFAULT
    rim: np.ndarray | None = None
    held: np.ndarray | None = None
    outer_margin_mm: float = OUTER_MARGIN_MM
    rim_distance: np.ndarray | None = None
    rim_free: np.ndarray | None = None
    bodies: np.ndarray | None = None
    margin_anchor: np.ndarray | None = None

    def transforms_of(self, moves: Iterable[Move], *, fraction: float = 1.0,
                      force: bool | None = None) -> dict[str, np.ndarray]:
        """The rigid transforms of ``moves`` on this model's segments.

        Parameters
        ----------
        moves : iterable of Move
            Moves of segments of this setup (named points allowed).
        fraction : float
            Share of each move (0 rest, 1 the whole move).
        force : bool, optional
            Allow moves beyond the sanity bounds (default: the setup's ``force``).

        Returns
        -------
        dict of str to numpy.ndarray
            (4, 4) transform per moved segment.

        Raises
        ------
        PlanError
            For a move of an unknown segment or beyond the sanity bounds (unless ``force``).
        """
        resolved = resolve(Plan(self.plan.name, (), tuple(moves)), self.points)
        validate(resolved, set(self.segment_names), force=self.force if force is None else force)
        return {m.segment: move_matrix(m, self.points, fraction) for m in resolved.moves}

    def boundary(self, transforms: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boundary conditions for other transforms of the same segments.

        Continuous in ``transforms``: a segment with no transform gives the same targets
        as one with the identity, and the side walls (:meth:`outer_boundary`) move by
        about as much as the transforms change.

        Parameters
        ----------
        transforms : dict of str to numpy.ndarray
            (4, 4) rigid transform per moved segment.

        Returns
        -------
        driven : numpy.ndarray
            (K,) sorted node indices (int64): the moved segments' bone attachment nodes and
            the rim nodes the side walls move.
        targets : numpy.ndarray
            (K, 3) their targets (mm).
        constrained : numpy.ndarray
            (C,) sorted node indices of the segments that stay, with the rim nodes the
            outer-boundary rule holds at rest.
        """
        driven, targets, constrained, _ = self.outer_boundary(transforms)
        return driven, targets, constrained

    def outer_boundary(self, transforms: dict[str, np.ndarray]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`boundary` with the rim nodes held at rest (``held``) as well.

        Parameters
        ----------
        transforms : dict of str to numpy.ndarray
            (4, 4) rigid transform per moved segment.

        Returns
        -------
        driven, targets, constrained : numpy.ndarray
            As :meth:`boundary`.
        held : numpy.ndarray
            (H,) sorted rim nodes held at rest (part of ``constrained``): with ``"still"``
            those whose prescribed motion is zero, with ``"fixed"`` every rim node not
            driven, with ``"free"`` none.
        """
        model = self.model
        rest = model.nodes
        drv, tgt, con = [], [], []
        for name in self.segment_names:
            nodes = self.segment_nodes[name]
            if name in transforms and nodes.size:
                drv.append(nodes)
                tgt.append(apply_transform(transforms[name], rest[nodes]))
            elif name not in transforms:
                con.append(nodes)
        driven = np.concatenate(drv).astype(np.int64) if drv else np.zeros(0, dtype=np.int64)
        targets = np.concatenate(tgt) if tgt else np.zeros((0, 3))
        constrained = np.concatenate(con).astype(np.int64) if con else np.zeros(0, dtype=np.int64)
        rim = model_rim(model) if self.rim is None else self.rim
        v, nl = model.n_region, model.n_node_layers
        if self.outer == "still" and rim.size:
            if self.rim_distance is None:
                self.rim_distance = rim_segment_distance(self)
            # the taper is as wide as the free walls: fixed, so the driven set does not
            # change with the size of a move (animations keep one set of driven nodes)
            reach = float(self.outer_margin_mm)
            if self.rim_free is None:
                self.rim_free = operated_rim(self)
            walls = ~self.rim_free
            owned = self.node_segment[rim[walls]] >= 0
            mats = [np.asarray(transforms[n], dtype=np.float64) if n in transforms else None for n in self.segment_names]
            idx, at = outer_targets(rest, rim[walls], v, nl, self.rim_distance[walls], mats, owned, reach)
            still = np.all(at == rest[idx], axis=1)
            ray_moves = np.zeros(v, dtype=bool)
            ray_moves[idx[~still] % v] = True
            bone = (nl - 1) * v + rim[walls & ~ray_moves[rim]]  # a ray held whole: its bone node with it
            held = np.setdiff1d(np.union1d(idx[still], bone), driven)
            driven = np.concatenate([driven, idx[~still]])
            targets = np.concatenate([targets, at[~still]])
            constrained = np.concatenate([constrained, held])
        else:
            held = held_nodes(rim, v, nl, self.outer, driven)
            constrained = np.concatenate([constrained, held])
        order = np.argsort(driven, kind="stable")
        driven, targets = driven[order], targets[order]
        constrained = np.unique(constrained).astype(np.int64)
        return driven, targets, constrained, np.unique(held).astype(np.int64)

    def rotations(self, driven: np.ndarray, transforms: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """The rotation each driven node turns with: its segment's, as a rotation vector.

        The mass-spring chain's consistent law turns the tissue's rigid vectors with the
        bone under them (:func:`craniosim.msc.solve`, ``rotations``), so tissue over a
        rotated segment (a mouth opening) rotates with it instead of only translating.

        Parameters
        ----------
        driven : numpy.ndarray
            (K,) driven node indices (bone attachment nodes of moved segments).
        transforms : dict of str to numpy.ndarray, optional
            (4, 4) rigid transform per moved segment (default: the plan's).

        Returns
        -------
        numpy.ndarray
            (K, 3) rotation vectors (unit axis times angle, radians); zero for a
            translation.

        Examples
        --------
        >>> from craniosim.pipeline import phantom_model
        >>> from craniosim.plan import preset
        >>> setup = surgery_setup(phantom_model(), preset("mouth_opening", 10))
        >>> r = setup.rotations(setup.driven)
        >>> jaw = np.isin(setup.driven, setup.segment_nodes["mandible"])
        >>> r.shape == (setup.driven.size, 3), np.round(np.degrees(np.linalg.norm(r[jaw], axis=1)), 6).tolist()[:2]
        (True, [10.0, 10.0])
        """
        from scipy.spatial.transform import Rotation

        transforms = self.transforms if transforms is None else transforms
        driven = np.asarray(driven, dtype=np.int64).reshape(-1)
        seg = self.node_segment[driven % self.model.n_region]
        out = np.zeros((driven.size, 3))
        for i, name in enumerate(self.segment_names):
            if name in transforms:
                sel = seg == i
                turn = np.asarray(transforms[name])[:3, :3]
                if sel.any() and not np.array_equal(turn, _IDENTITY3):  # a translation: zero
                    out[sel] = Rotation.from_matrix(turn).as_rotvec()
        return out

    def held_for(self, driven: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
        """The rim nodes the outer-boundary rule holds at rest when ``driven`` are driven.

        With ``"still"``: the rim rays outside the free walls (:func:`operated_rim`)
        whose bone node lies farther than ``outer_margin_mm`` from every driven node, so
        their prescribed motion is zero (:func:`outer_targets`); :meth:`outer_boundary`
        also holds the rays over a segment whose transform is the identity.

        Parameters
        ----------
        driven : numpy.ndarray
            (K,) driven bone node indices.
        targets : numpy.ndarray, optional
            (K, 3) their targets (mm); not used (the free walls and the taper do not
            depend on the move's size).

        Returns
        -------
        numpy.ndarray
            (H,) sorted node indices (:func:`held_nodes`).
        """
        rim = model_rim(self.model) if self.rim is None else self.rim
        if self.outer == "still":
            if self.rim_free is None:
                self.rim_free = operated_rim(self)
            rim = rim[~self.rim_free]
        return held_nodes(rim, self.model.n_region, self.model.n_node_layers, self.outer, driven,
                          nodes=self.model.nodes, margin_mm=self.outer_margin_mm)

    def at_fraction(self, fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boundary conditions with every move scaled (for animations).

        Parameters
        ----------
        fraction : float
            Share of each move (0 rest, 1 the whole plan).

        Returns
        -------
        tuple of numpy.ndarray
            ``(driven, targets, constrained)`` as :meth:`boundary` returns them.
        """
        return self.boundary({m.segment: move_matrix(m, self.points, fraction) for m in self.plan.moves})


def surgery_setup(model: TissueModel, plan: Plan, *, force: bool = False, fraction: float = 1.0,
                  follow_mm: float = FOLLOW_MM, outer: str = OUTER_DEFAULT,
                  outer_margin_mm: float = OUTER_MARGIN_MM) -> SurgerySetup:
    """Resolve ``plan`` on ``model``: segments, transforms and boundary conditions.

    Parameters
    ----------
    model : TissueModel
        The tissue model.
    plan : Plan
        Segments and moves (named points allowed).
    force : bool
        Allow moves beyond the plan sanity bounds (20 mm, 40 degrees) and moves that take
        the condyles out of their fossae (:func:`craniosim.plan.check_condyles`).
    fraction : float
        Share of every move (0 rest, 1 the whole plan), for animations.
    follow_mm : float
        Reach of the second-pass rule (mm; default :data:`FOLLOW_MM`; 0 leaves
        second-pass nodes free; see the module notes).
    outer : {"still", "free", "fixed"}
        The tissue block's outer-boundary rule (:func:`outer_nodes`).
    outer_margin_mm : float
        ``"still"``'s free margin beside driven bone (mm; :data:`OUTER_MARGIN_MM`).

    Returns
    -------
    SurgerySetup

    Raises
    ------
    PlanError
        For an impossible plan (unknown or empty segment, moves beyond the bounds, condyles
        moved out of the fossae) or an unknown outer-boundary rule.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> setup = surgery_setup(phantom_model(), preset("setback", 6))
    >>> setup.segment_names, sorted(setup.transforms)
    (('proximal_l', 'proximal_r', 'distal', 'skull', 'mandible'), ['distal'])
    >>> float(np.abs(setup.targets - setup.model.nodes[setup.driven]).max())
    6.0
    """
    held_nodes(np.zeros(0, dtype=np.int64), 1, 1, outer)  # an unknown rule fails before any work
    points = named_points(model.bone, model.bone_piece, model.landmarks, getattr(model, "cephalometry", None))
    resolved = resolve(plan, points)
    masks = segment_faces(model.bone, model.bone_piece, resolved, points)
    validate(resolved, set(masks), force=force)
    names = tuple(masks)
    face_seg = np.full(model.bone.n_faces, -1, dtype=np.int64)
    for i, name in enumerate(names):
        face_seg[masks[name]] = i
    for mv in resolved.moves:
        if not masks[mv.segment].any():
            split = [s.name for s in resolved.segments if s.piece == mv.segment]
            if split:
                raise PlanError(f"segment {mv.segment!r} is cut into {', '.join(split)} by this plan: move those")
            raise PlanError(f"segment {mv.segment!r} has no bone in this model (was the mandible found?)")
    shifts = check_condyles(resolved.moves, masks, model.bone, points, force=force, fraction=fraction)
    transforms = {m.segment: move_matrix(m, points, fraction) for m in resolved.moves}
    bone_nodes = model.bone_nodes
    bf = np.asarray(model.bone_face)
    node_seg = np.where((bf >= 0) & (np.asarray(model.attachment) != PIECE_NONE), face_seg[np.maximum(bf, 0)], -1)
    # a model built with a nose rule (``TissueOptions(nose_rule=...)``): a nose column
    # without bone stays free -- the build found no nasal skeleton for it, and the bone
    # beside it is the lip's maxilla, not the nose's
    loose = np.setdiff1d(np.flatnonzero(node_seg < 0), nose_rule_columns(model))
    held = np.flatnonzero(node_seg >= 0)
    if loose.size and held.size and follow_mm > 0:
        from scipy.spatial import cKDTree  # here: plan errors come before SciPy loads

        # within its own jaw: the build sends the rays above the lip level to the upper
        # centre and those below to the lower one, and a column by the mouth must not take
        # the other jaw's segment because its estimated bottom lies nearer that jaw's bone
        upper = model.nodes[: model.n_region, 2] > model.landmarks.lip_z
        for side in (True, False):
            lo, near_of = loose[upper[loose] == side], held[upper[held] == side]
            if lo.size and near_of.size:
                dist, near = cKDTree(model.nodes[bone_nodes[near_of]]).query(model.nodes[bone_nodes[lo]])
                close = dist <= follow_mm
                node_seg[lo[close]] = node_seg[near_of[near[close]]]
    # a margin ray on the rim is judged by the column beside it on found bone, its bottom
    # node as its wall (``margin_columns``): a freed wall must not leave it held by nothing
    anchor, rim = margin_columns(model), model_rim(model)
    if follow_mm > 0:
        rim_loose = rim[(anchor[rim] != rim) & (node_seg[rim] < 0)]
        node_seg[rim_loose] = node_seg[anchor[rim_loose]]
    seg_nodes = {name: bone_nodes[node_seg == i] for i, name in enumerate(names)}
    bodies = np.full(model.nodes.shape[0], -1, dtype=np.int64)
    for i, name in enumerate(names):
        if name != "skull":  # every operated segment is a body, moved or not
            bodies[seg_nodes[name]] = i
    setup = SurgerySetup(model, resolved, points, names, face_seg, node_seg, seg_nodes, transforms,
                         np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), force=force,
                         condyle_shift_mm=shifts, outer=outer, rim=rim,
                         outer_margin_mm=float(outer_margin_mm), bodies=bodies, margin_anchor=anchor)
    setup.rim_distance = rim_segment_distance(setup)
    setup.rim_free = operated_rim(setup)
    setup.driven, setup.targets, setup.constrained, setup.held = setup.outer_boundary(transforms)
    return setup


def operated_rim(setup: SurgerySetup) -> np.ndarray:
    """The rim rays whose side wall ``"still"`` leaves free: beside the operated bone.

    Every segment but the skull (the cranium, the fixed frame) is *operated*: one the
    plan cuts (``distal``, ``proximal_l``, ``maxilla``, ...) or a piece that may move
    (``mandible``; :attr:`craniosim.planner.PlannerSession.movable` offers the same). A rim
    ray whose bone node lies within ``setup.outer_margin_mm`` of an operated segment's
    bone node has a traction-free side wall, whether or not that segment moves in the
    transforms solved for: the choice belongs to the osteotomies, not to the moves, so a
    segment that starts to move does not switch its walls, and a planner session
    (one setup for every slider position) predicts what ``simulate`` predicts.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan (its ``rim_distance`` and ``outer_margin_mm``).

    Returns
    -------
    numpy.ndarray
        (R,) bool over ``setup.rim``.
    """
    dist = rim_segment_distance(setup) if setup.rim_distance is None else setup.rim_distance
    cols = [i for i, n in enumerate(setup.segment_names) if n != "skull"]
    if not cols:
        return np.zeros(dist.shape[0], dtype=bool)
    return (dist[:, cols] <= setup.outer_margin_mm).any(axis=1)


def margin_columns(model: TissueModel) -> np.ndarray:
    """The column whose bone judges each column's side wall and, on the rim, its bottom node.

    A column with bone found beneath it (``attachment != PIECE_NONE``) is its own judge.
    A column of the free margin (no bone found: its bottom node is a fill point at an
    estimated depth, :mod:`craniosim.tissue` step 4, not bone) is judged by the nearest column on found bone, measured
    on the skin, where the margin is defined (:data:`craniosim.tissue.BONE_MARGIN_MM`:
    skin within 5 mm of skin with bone beneath). A margin ray on the rim then has the
    side wall the bone beside it would have (:func:`rim_segment_distance` reads the
    judge's bone node) and, when the follow rule leaves its bottom node without a
    segment, that node takes the judge's segment (:func:`surgery_setup`): a wall freed
    beside operated bone does not leave a column held by nothing.

    Measured from the fill point instead (the rule before 2026-12-17), a margin ray by
    vhf_head_ct.nrrd's gonial angle, its skin 4.4 mm from skin over the mandible, lay
    17.3 mm from the mandible's bone nodes and 66 mm from the skull's: its wall, alone in
    that stretch of rim, was held at rest as if over still bone and pinned the tissue a
    20 degree mouth opening swings past it (the hyperelastic reference still moves the
    skin 10 mm from it by 22 mm; MSC moved it 1.3 mm and turned 18 prisms inside out
    beside it, the elastic engine 6, the reference 2; now MSC 7 and the elastic engine 1).
    Its wall freed but its bottom left free, the elastic engine's skin beside it in a 6 mm
    BSSO setback, over the still proximal segment, went up to 3.4 mm farther back through
    the freed wall (MSC 0.4 mm; MSC against the elastic engine 0.578 -> 0.655 mm mean);
    with the bottom on the judge's segment 1.6 mm (0.582 mm). Measured on the skin for
    every margin column (the follow rule too, inside the region), more margin columns
    were tied to a segment and more prisms turned over (the phantom's 6 mm Le Fort I
    advancement: MSC 1 -> 14 outside the osteotomy), so inside the region the follow
    rule (:data:`FOLLOW_MM`) still measures from the bottom node: a column there has
    tissue on every side.

    Two kinds of column keep their own judgement: the nose's (``face_regions(model)["nose"]``:
    its holes are walls for the cartilage that holds the tip, :func:`model_rim`), and
    the external nose's columns of a model built with a nose rule
    (:func:`nose_rule_columns`: the build ended them on the nasal skeleton or on no bone,
    and the bone beside them is the lip's maxilla, not the nose's).

    Parameters
    ----------
    model : TissueModel
        The model (``attachment``, ``bone_face``, its skin nodes and regions).

    Returns
    -------
    (V,) int64 array
        The judging column of every region column (itself for most).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> m = phantom_model()
    >>> anchor = margin_columns(m)
    >>> moved = np.flatnonzero(anchor != np.arange(m.n_region))
    >>> gap = np.linalg.norm(m.nodes[moved] - m.nodes[anchor[moved]], axis=1)
    >>> moved.size > 0, bool(gap.max() <= 5.0), bool((m.attachment[anchor[moved]] != 0).all())
    (True, True, True)
    """
    from .tissue import face_regions

    v = model.n_region
    anchor = np.arange(v, dtype=np.int64)
    found = (np.asarray(model.bone_face) >= 0) & (np.asarray(model.attachment) != PIECE_NONE)
    keep = found | np.asarray(face_regions(model)["nose"], dtype=bool)
    keep[nose_rule_columns(model)] = True
    loose, judges = np.flatnonzero(~keep), np.flatnonzero(found)
    if loose.size and judges.size:
        from scipy.spatial import cKDTree  # here: plan errors come before SciPy loads

        anchor[loose] = judges[cKDTree(model.nodes[judges]).query(model.nodes[loose])[1]]
    return anchor


def rim_segment_distance(setup: SurgerySetup) -> np.ndarray:
    """Distance from each rim ray's bone node to the nearest bone node of each segment.

    A rim ray of the free margin reads the bone node of the column that judges it
    (:func:`margin_columns`): a fill point is not bone.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan (its ``rim``, ``segment_names`` and ``segment_nodes``).

    Returns
    -------
    numpy.ndarray
        (R, S) distances (mm; ``inf`` for a segment with no bone attachment node).
    """
    from scipy.spatial import cKDTree

    model = setup.model
    rim = model_rim(model) if setup.rim is None else setup.rim
    anchor = margin_columns(model) if setup.margin_anchor is None else setup.margin_anchor
    at = model.nodes[(model.n_node_layers - 1) * model.n_region + anchor[rim]]
    out = np.full((rim.size, len(setup.segment_names)), np.inf)
    for s, name in enumerate(setup.segment_names):
        nodes = setup.segment_nodes[name]
        if nodes.size and rim.size:
            out[:, s] = cKDTree(model.nodes[nodes]).query(at)[0]
    return out


def across_cut(setup: SurgerySetup) -> np.ndarray:
    """The prisms the osteotomy itself tears.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.

    Returns
    -------
    numpy.ndarray
        (P,) bool: prisms of the deepest tissue layer whose bone triangle spans two
        segments that move differently (a moved one and a fixed one, or two moved ones).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> int(across_cut(surgery_setup(phantom_model(), preset("none"))).sum())
    0
    """
    model = setup.model
    v = model.n_region
    seg = setup.node_segment
    moved = np.array([n in setup.transforms for n in setup.segment_names] + [False])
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


def motion_groups(setup: SurgerySetup) -> np.ndarray:
    """Which rigid motion the bone under each ray follows.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.

    Returns
    -------
    numpy.ndarray
        (V,) int64 per region vertex (ray): 0 for bone that stays, ``1 + i`` for the
        ``i``-th distinct transform of the moved segments (segments moved alike share
        one), -1 for a ray with no segment (a free second-pass node).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> sorted(set(motion_groups(surgery_setup(phantom_model(), preset("mouth_opening", 10))).tolist()))
    [-1, 0, 1]
    """
    key = np.zeros(len(setup.segment_names) + 1, dtype=np.int64)
    key[-1] = -1  # node_segment -1 (free) indexes the trailing entry
    distinct: list[np.ndarray] = []
    for i, name in enumerate(setup.segment_names):
        if name not in setup.transforms:
            continue
        t = np.asarray(setup.transforms[name], dtype=np.float64)
        same = [j for j, u in enumerate(distinct) if np.allclose(u, t, rtol=0.0, atol=1e-9)]
        if not same:
            distinct.append(t)
            same = [len(distinct) - 1]
        key[i] = 1 + same[0]
    return key[setup.node_segment]


def stretch_shortfall(setup: SurgerySetup, *, chunk: int = 256) -> tuple[int, float]:
    """Whether the boundary conditions let every spring stay within its stretch limit.

    A driven node ends at its target and a constrained (bone or held) node at rest; a path
    of springs between them reaches at most the sum of ``rest (1 + s_max)`` along it. A
    pair that ends farther apart than the longest such path (the shortest path with those
    weights, Dijkstra) proves that *every* placement of the free nodes leaves a spring
    beyond its limit on every path between them: no solver can clean it.
    :func:`shortfall_pairs` lists the pairs.

    Parameters
    ----------
    setup : SurgerySetup
        The boundary conditions (the model's springs and materials are read from it).
    chunk : int
        Driven nodes per Dijkstra batch (memory: ``chunk`` x nodes floats).

    Returns
    -------
    pairs : int
        Driven/constrained pairs farther apart than their longest stretched path.
    worst_mm : float
        The largest shortfall (mm; 0 when no pair falls short).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> stretch_shortfall(surgery_setup(phantom_model(), preset("setback", 6)))
    (0, 0.0)
    """
    _, _, short, _ = shortfall_pairs(setup, chunk=chunk)
    return int(short.size), float(short.max(initial=0.0))


def shortfall_pairs(setup: SurgerySetup, *, chunk: int = 256
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The driven/constrained pairs that no placement can keep within the stretch limits.

    The pairs :func:`stretch_shortfall` counts, and for each the stretch its best path
    would need: the pair's end distance over the path's rest length (the shortest path
    with rest-length weights), minus 1.

    Parameters
    ----------
    setup : SurgerySetup
        The boundary conditions.
    chunk : int
        Driven nodes per Dijkstra batch.

    Returns
    -------
    driven : (P,) int64 array
        The pairs' driven nodes (model node indices).
    constrained : (P,) int64 array
        Their constrained (bone or held) nodes.
    short_mm : (P,) float array
        How far (mm) each pair ends beyond the longest path of springs at their limits.
    needed : (P,) float array
        The mean strain the shortest rest path between them would need (0.65: every
        spring on it 65 % longer than at rest).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> [a.size for a in shortfall_pairs(surgery_setup(phantom_model(), preset("setback", 6)))]
    [0, 0, 0, 0]
    """
    import scipy.sparse as sps
    from scipy.sparse.csgraph import dijkstra

    model = setup.model
    springs = np.asarray(model.springs, dtype=np.int64).reshape(-1, 2)
    n = int(model.nodes.shape[0])
    empty = np.zeros(0, dtype=np.int64)
    if springs.shape[0] == 0 or setup.driven.size == 0 or setup.constrained.size == 0:
        return empty, empty, np.zeros(0), np.zeros(0)
    rest_len = np.asarray(model.spring_rest, dtype=np.float64)
    ends = (np.r_[springs[:, 0], springs[:, 1]], np.r_[springs[:, 1], springs[:, 0]])

    def graph(w: np.ndarray):
        return sps.coo_matrix((np.r_[w, w], ends), shape=(n, n)).tocsr()

    limit = graph(rest_len * (1.0 + model.spring_material_arrays()["s_max"]))
    rest = np.asarray(model.nodes, dtype=np.float64)[setup.constrained]
    di, ci, sh = [], [], []
    for a in range(0, setup.driven.size, chunk):
        reach = dijkstra(limit, indices=setup.driven[a:a + chunk])[:, setup.constrained]
        end = np.linalg.norm(setup.targets[a:a + chunk, None, :] - rest[None, :, :], axis=2)
        i, j = np.nonzero(end - reach > 1e-9)
        di.append(a + i)
        ci.append(j)
        sh.append((end - reach)[i, j])
    i, j, short = np.concatenate(di), np.concatenate(ci), np.concatenate(sh)
    needed = np.zeros(i.size)
    if i.size:
        rows, inv = np.unique(i, return_inverse=True)
        path = dijkstra(graph(rest_len), indices=setup.driven[rows])[inv, setup.constrained[j]]
        end = np.linalg.norm(setup.targets[i] - rest[j], axis=1)
        needed = end / path - 1.0
    return setup.driven[i], setup.constrained[j], short, needed


def straddling(setup: SurgerySetup) -> tuple[np.ndarray, np.ndarray]:
    """The prisms and springs that straddle the osteotomy (the rule for "inside the cut").

    A prism *straddles* the osteotomy when the bone under its column (the three rays of
    its region triangle) belongs to segments that move differently
    (:func:`motion_groups`: a moved and a still one, or two moved ones); every layer of
    the column straddles, since the torn bone face below it prescribes its shear. A
    spring straddles when its two ends lie on rays over bone that moves differently.
    Rays with no bone (free second-pass nodes) take part in no straddle: they are tissue
    that must follow smoothly. Quality counts report inverted prisms and springs beyond
    their limits inside (straddling) and outside the osteotomy separately.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.

    Returns
    -------
    prisms : numpy.ndarray
        (P,) bool over ``model.prisms``.
    springs : numpy.ndarray
        (M,) bool over ``model.springs``.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> p, s = straddling(surgery_setup(phantom_model(), preset("none")))
    >>> int(p.sum()), int(s.sum())
    (0, 0)
    """
    model = setup.model
    v = model.n_region
    g = motion_groups(setup)
    tri = g[np.asarray(model.prisms, dtype=np.int64)[:, :3] % v]  # (P, 3): the column's rays
    hi = tri.max(axis=1)
    lo = np.where(tri >= 0, tri, np.iinfo(np.int64).max).min(axis=1)
    prisms = (hi >= 0) & (lo != hi)
    sp = np.asarray(model.springs, dtype=np.int64).reshape(-1, 2) % v
    a, b = g[sp[:, 0]], g[sp[:, 1]]
    return prisms, (a >= 0) & (b >= 0) & (a != b)


def moved_bone(setup: SurgerySetup, transforms: dict[str, np.ndarray] | None = None) -> tuple[Mesh, np.ndarray]:
    """The bone mesh after the plan, each segment a separate part moved rigidly.

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.
    transforms : dict of str to numpy.ndarray, optional
        Other transforms of the segments (default: the plan's).

    Returns
    -------
    mesh : Mesh
        The moved bone (mm).
    segment : numpy.ndarray
        (F,) segment index of each of its faces.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> bone, seg = moved_bone(surgery_setup(phantom_model(), preset("setback", 6)))
    >>> bone.n_faces == phantom_model().bone.n_faces
    True
    """
    model = setup.model
    transforms = setup.transforms if transforms is None else transforms
    parts, seg = [], []
    for i, name in enumerate(setup.segment_names):
        mask = setup.face_segment == i
        if not mask.any():
            continue
        part = submesh(model.bone, mask)
        if name in transforms:
            part = Mesh(apply_transform(transforms[name], part.vertices), part.faces)
        parts.append(part)
        seg.append(np.full(part.n_faces, i, dtype=np.int64))
    if not parts:
        return empty_mesh(), np.zeros(0, dtype=np.int64)
    offsets = np.cumsum([0] + [p.n_vertices for p in parts[:-1]])
    mesh = Mesh(np.concatenate([p.vertices for p in parts]), np.concatenate([p.faces + o for p, o in zip(parts, offsets)]))
    return mesh, np.concatenate(seg)


def degloved_contact(setup: SurgerySetup, transforms: dict[str, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The tissue a Le Fort I lifts off its bone: contact data for the segment's bone nodes.

    The Le Fort I is done through a vestibular incision with subperiosteal degloving of
    the anterior maxilla: the tissue over the segment (``OSTEOTOMIES["lefort1"]``) is no
    longer bonded to the bone it lay on, and the upper lip rests on the teeth and the
    alveolus without being attached to them. Each bone attachment node of such a segment
    that lies on bone found in the CT is a *contact* node: the bone under it moves it
    along the bone face's normal (toward the skin) by the bone's own move along that
    normal; tangentially it is free (:meth:`craniosim.elastic.ElasticEngine.solve_sliding`,
    bilateral, or :meth:`~craniosim.elastic.ElasticEngine.solve_contact`, unilateral). The
    segment's bottom nodes without bone beneath (the free margin the second-pass rule
    gives the segment, ``follow_mm``) are *loose*: degloved tissue beyond the bone's edge
    is carried by the tissue only, not by a bone it never lay on (on vhf_head_ct.nrrd 11,
    most of them in the lateral upper lip below the edentulous crest; on the phantom 1). A
    plan without a Le Fort I has no contact node. Not (yet) part of the setup's default
    boundary conditions (README, "The Le Fort I rows, diagnosed").

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.
    transforms : dict of str to numpy.ndarray, optional
        (4, 4) rigid transform per moved segment (default: the plan's).

    Returns
    -------
    nodes : numpy.ndarray
        (S,) sorted model node indices (bone layer).
    normals : numpy.ndarray
        (S, 3) unit normals of their bone faces, turned toward the skin.
    normal_mm : numpy.ndarray
        (S,) the bone's move along each normal (mm; 0 for a segment that stays).
    loose : numpy.ndarray
        (F,) sorted model node indices (bone layer) of the segment without bone beneath:
        neither driven nor in contact.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> m = phantom_model()
    >>> n, nrm, g, loose = degloved_contact(surgery_setup(m, preset("lefort1_advancement", 6)))
    >>> bool(n.size > 100 and np.allclose(np.linalg.norm(nrm, axis=1), 1.0) and g.max() <= 6.0 + 1e-9)
    True
    >>> degloved_contact(surgery_setup(m, preset("setback", 6)))[0].size
    0
    """
    from .geometry import face_normals
    from .plan import OSTEOTOMIES

    model = setup.model
    transforms = setup.transforms if transforms is None else transforms
    v, nl = model.n_region, model.n_node_layers
    names = [n for n in OSTEOTOMIES["lefort1"] if n in setup.segment_names]
    bf = np.asarray(model.bone_face)
    on_bone = (bf >= 0) & (np.asarray(model.attachment) != PIECE_NONE)
    seg = np.asarray(setup.node_segment)
    idx = [setup.segment_names.index(n) for n in names]
    ours = np.isin(seg, idx) if idx else np.zeros(v, dtype=bool)
    cols = np.flatnonzero(on_bone & ours)
    loose = ((nl - 1) * v + np.flatnonzero(~on_bone & ours)).astype(np.int64)
    if cols.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0), loose
    nodes = (nl - 1) * v + cols
    skin, bone = model.nodes[cols], model.nodes[nodes]
    ray = skin - bone
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    nrm = face_normals(model.bone)[bf[cols]]
    nrm = np.where((np.einsum("ij,ij->i", nrm, ray) < 0)[:, None], -nrm, nrm)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    move = np.zeros_like(bone)
    for name, i in zip(names, idx):
        if name in transforms:
            sel = seg[cols] == i
            move[sel] = apply_transform(np.asarray(transforms[name], dtype=np.float64), bone[sel]) - bone[sel]
    return nodes.astype(np.int64), nrm, np.einsum("ij,ij->i", move, nrm), loose


#: The vestibular fold's height above the upper incisal edge is at most this (mm): the
#: fold (where the Le Fort I's vestibular incision lies) runs at about the A point's
#: height, 15-20 mm above the incisal edge in adults.
FORNIX_MAX_MM = 20.0


def _lefort_columns(setup: SurgerySetup) -> np.ndarray:
    """(V,) bool: the columns whose bone node lies on a moved Le Fort I segment."""
    from .plan import OSTEOTOMIES

    idx = [setup.segment_names.index(n) for n in OSTEOTOMIES["lefort1"]
           if n in setup.segment_names and n in setup.transforms]
    return np.isin(np.asarray(setup.node_segment), idx) if idx else np.zeros(setup.model.n_region, dtype=bool)


def vestibule_columns(setup: SurgerySetup) -> np.ndarray:
    """The upper lip's columns below the vestibular fold, on a moved Le Fort I segment.

    Anatomy: the upper lip is attached to the maxilla only at the vestibular fold (the
    fornix; the Le Fort I's incision lies there and is sutured back), its inner mucosa
    lies on the incisor crowns and the alveolus without being bonded to them. The lip's
    skin is the skin above the mouth slit, between the commissures and below the
    subnasale (``model.info["mouth"]``); the fold's height is
    ``min(A point, upper incisor + FORNIX_MAX_MM)`` in the head frame; a column is the
    lip's below the fold when its skin is the lip's and its bone node lies below the fold
    on a Le Fort I segment the plan moves. A candidate boundary condition (measured in
    ``docs/history.md``, *The midface candidates*): not part of the setup's default.

    Parameters
    ----------
    setup : SurgerySetup
        Model (with cephalometry and the mouth slit) and plan.

    Returns
    -------
    numpy.ndarray
        (V,) bool over the region's columns; all False for a plan without a moved Le Fort
        I segment or a model without cephalometry or mouth slit.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> m = phantom_model()
    >>> int(vestibule_columns(surgery_setup(m, preset("lefort1_advancement", 6))).sum()) > 5
    True
    >>> int(vestibule_columns(surgery_setup(m, preset("setback", 6))).sum())
    0
    """
    model = setup.model
    v, nl = model.n_region, model.n_node_layers
    ceph, mouth = model.cephalometry, model.info.get("mouth")
    on_seg = _lefort_columns(setup)
    if ceph is None or not mouth or not on_seg.any():
        return np.zeros(v, dtype=bool)
    pos = ceph.positions()
    if not all(k in pos for k in ("a_point", "upper_incisor", "subnasale")):
        return np.zeros(v, dtype=bool)
    up = lambda p: ceph.frame.to_frame(np.asarray(p, dtype=np.float64).reshape(-1, 3))[:, 2]  # noqa: E731
    mx, mz = np.asarray(mouth["x"], dtype=np.float64), np.asarray(mouth["z"], dtype=np.float64)
    o = np.argsort(mx)
    mx, mz = mx[o], mz[o]
    skin, bone = model.nodes[:v], model.nodes[(nl - 1) * v:]
    lip = (skin[:, 0] >= mx[0]) & (skin[:, 0] <= mx[-1]) & (skin[:, 2] > np.interp(skin[:, 0], mx, mz)) \
        & (up(skin) < up(pos["subnasale"])[0])
    fornix = min(up(pos["a_point"])[0], up(pos["upper_incisor"])[0] + FORNIX_MAX_MM)
    return lip & on_seg & (up(bone) < fornix)


def nasal_columns(setup: SurgerySetup) -> np.ndarray:
    """The external nose's columns but the columella's, on a moved Le Fort I segment.

    Anatomy: the nasal tip and the alae hang from the nasal pyramid by their cartilages
    (alar, lateral, septal); no tissue runs from the nose's skin through the nasal
    cavity to the maxilla below the Le Fort I cut, which is where the rays of most of the
    nose's columns end (phantom 73 of 91, vhf_head_ct.nrrd 43 of 49). The columella stands
    on the caudal septum, whose foot rests on the anterior nasal spine, and keeps its
    bone. Nose: :func:`craniosim.landmarks.nose_mask`; columella:
    :func:`craniosim.landmarks.columella_mask`. A candidate boundary condition (measured in
    ``docs/history.md``, *The midface candidates*): not part of the setup's default.

    Parameters
    ----------
    setup : SurgerySetup
        Model (with cephalometry) and plan.

    Returns
    -------
    numpy.ndarray
        (V,) bool over the region's columns; all False for a plan without a moved Le Fort
        I segment or a model without the nose's landmarks.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> m = phantom_model()
    >>> int(nasal_columns(surgery_setup(m, preset("lefort1_advancement", 6))).sum()) > 20
    True
    """
    from .landmarks import columella_mask, nose_mask

    model = setup.model
    v, ceph = model.n_region, model.cephalometry
    on_seg = _lefort_columns(setup)
    if ceph is None or not on_seg.any():
        return np.zeros(v, dtype=bool)
    pos = ceph.positions()
    if not all(k in pos for k in ("soft_nasion", "subnasale", "pronasale")):
        return np.zeros(v, dtype=bool)
    skin = model.nodes[:v]
    nose = nose_mask(skin, ceph.frame, pos["soft_nasion"], pos["subnasale"])
    col = columella_mask(skin, ceph.frame, pos["pronasale"], pos["subnasale"])
    return nose & ~col & on_seg


def released_boundary(setup: SurgerySetup, columns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The setup's boundary conditions with some columns' bone nodes released (free).

    Parameters
    ----------
    setup : SurgerySetup
        Model and plan.
    columns : numpy.ndarray
        (V,) bool: the columns whose bone node is neither driven nor constrained.

    Returns
    -------
    driven, targets, constrained : numpy.ndarray
        As :attr:`SurgerySetup.driven`, ``targets``, ``constrained``, less the released nodes.
    released : numpy.ndarray
        (R,) sorted model node indices (bone layer) released.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> m = phantom_model()
    >>> s = surgery_setup(m, preset("lefort1_advancement", 6))
    >>> d, t, c, r = released_boundary(s, vestibule_columns(s))
    >>> bool(r.size > 5 and not np.isin(r, d).any() and d.size == s.driven.size - r.size)
    True
    """
    model = setup.model
    v, nl = model.n_region, model.n_node_layers
    cols = np.asarray(columns, dtype=bool).reshape(-1)
    if cols.size != v:
        raise PlanError(f"released_boundary: {cols.size} columns given, the model has {v}")
    released = ((nl - 1) * v + np.flatnonzero(cols)).astype(np.int64)
    keep = ~np.isin(setup.driven, released)
    return setup.driven[keep], setup.targets[keep], np.setdiff1d(setup.constrained, released), released


def nose_rule_columns(model: TissueModel) -> np.ndarray:
    """The external nose's columns of a model built with the nose rule.

    The tissue build's nose rule (``build_tissue(nose=)``,
    :class:`craniosim.landmarks.NasalSkeleton`; ``TissueOptions(nose_rule=...)``) ends
    these columns on the nasal skeleton above the Le Fort I line or on no bone; the
    setup leaves the ones without bone free (the follow rule does not tie them to the
    lip's maxilla beside them).

    Parameters
    ----------
    model : TissueModel
        The model (``info["nose"]`` set by the build, its cephalometry).

    Returns
    -------
    numpy.ndarray
        (n,) sorted region vertex indices (int64) of :func:`craniosim.landmarks.nose_mask`;
        empty for a model built without the nose rule or without the nose's landmarks.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> nose_rule_columns(phantom_model()).size  # the default build: no nose rule
    0
    """
    from .landmarks import nose_mask

    ceph = getattr(model, "cephalometry", None)
    rule = model.info.get("nose")
    if not rule or ceph is None:
        return np.zeros(0, dtype=np.int64)
    # the nose the build used (its landmarks and width, as recorded), not one found again
    skin = model.nodes[: model.n_region]
    mask = nose_mask(skin, ceph.frame, np.asarray(rule["soft_nasion"]), np.asarray(rule["subnasale"]),
                     half_width_mm=float(rule["half_width_mm"]))
    return np.flatnonzero(mask).astype(np.int64)
