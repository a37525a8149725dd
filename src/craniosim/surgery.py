"""Tissue model + plan -> boundary conditions: the one :class:`SurgerySetup` every solver uses.

:func:`surgery_setup` resolves a plan against a model once: the named points, the
segments' bone faces, which bone attachment node belongs to which segment, each moved
segment's rigid transform, and from those the boundary conditions (paper section 4):

* a bone attachment node whose bone triangle belongs to a *moved* segment is driven:
  its target is the segment's rigid transform applied to its rest position;
* a bone attachment node on bone that stays is constrained (never repositioned);
* a second-pass node with no bone under it (``attachment == PIECE_NONE``: the thin free
  margin the tissue model keeps beyond the skin with bone beneath,
  :data:`craniosim.tissue.BONE_MARGIN_MM`) is free by default (``follow_mm`` =
  :data:`FOLLOW_MM` = 0): its point was only estimated, so nothing is tied to it and it
  follows the tissue like any inner node; where it lies on the region's rim the
  outer-boundary rule below holds it or leaves it free. ``follow_mm > 0`` restores the
  earlier rule (such a node within ``follow_mm`` of an attached bottom node is driven or
  constrained with that node's segment), for comparison.
* the tissue block's outer boundary (``outer``, default :data:`OUTER_DEFAULT`
  ``"still"``): the block is cut out of the face along the region's rim, and its side
  walls are the rays of the rim vertices. A rim ray whose bone node is not driven and
  lies farther than :data:`OUTER_MARGIN_MM` (10 mm), and farther than that node's move
  (:data:`OUTER_STRAIN`), from every driven bone node is held at rest (all its nodes are
  constrained); rim rays over driven bone, or over still bone next to it, are free
  (:func:`outer_nodes`). ``"free"`` (traction-free side walls) and ``"fixed"`` (every
  rim ray held) are there for comparison. The rule is applied here, so every engine
  (MSC, the elastic engine, the FEM and MSS references) gets the same held nodes.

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
           "motion_groups", "OUTER_STRAIN", "outer_nodes", "rim_vertices", "straddling", "surgery_setup"]

#: Second-pass nodes this close (mm) to an attached bottom node follow its segment
#: (0: none does; they are free, see the module notes).
FOLLOW_MM = 0.0


#: Outer-boundary rules of the tissue block (see :func:`outer_nodes`).
OUTER_RULES = ("still", "free", "fixed")
#: The default outer-boundary rule: tissue beyond the operated region does not move.
OUTER_DEFAULT = "still"
#: ``"still"`` frees the rim rays whose bone node lies within this distance (mm) of a
#: driven bone node. Holding the rim right beside moved bone pins tissue the moving bone
#: drags along and turns prisms there over (6 mm setback, paper law, rim held wherever
#: the bone is still: 19 prisms inverted on the phantom, 13 on vhf_head_ct.nrrd, against
#: 5 and 4 with free side walls); beyond about 10 mm the tissue barely moves, so holding
#: it there costs nothing (see benchmarks/choose_materials.py).
OUTER_MARGIN_MM = 10.0
#: ... and, for a larger move, within ``move / OUTER_STRAIN`` of the driven node: the tissue
#: between a held rim and bone that moves by ``D`` must take the move up by stretching, and
#: a path shorter than ``D / strain`` cannot without exceeding that strain. With 1 (a path
#: shorter than the move would have to more than double its length, beyond every
#: material's limit) the rule changes only moves beyond 10 mm: in a 20 degree mouth opening
#: (chin moved about 30 mm) the rim held beside the jaw left 359 springs beyond their limits
#: outside the osteotomy on the phantom and 115 on vhf_head_ct.nrrd (MSC), 185 and 88 with
#: it, and 91 -> 52 inverted prisms on vhf. The tissue's own largest ``s_max`` (0.4) would
#: be the stricter bound; it also changes 6 and 10 mm plans (the phantom's elastic Le Fort I
#: pronasale ratio 0.171 -> 0.164, out of its range, with materials chosen under the 10 mm
#: rule), so it is not the default.
OUTER_STRAIN = 1.0


def rim_vertices(region_faces: np.ndarray, n_region: int) -> np.ndarray:
    """Region vertices on the region's outer rim (ends of edges used by one triangle).

    Parameters
    ----------
    region_faces : (T, 3) int array
        The region's skin triangles (region-local indices).
    n_region : int
        V, the number of region vertices.

    Returns
    -------
    (R,) int64 array
        Sorted region vertex indices.

    Examples
    --------
    >>> rim_vertices(np.array([[0, 1, 2], [0, 2, 3]]), 4).tolist()
    [0, 1, 2, 3]
    """
    faces = np.asarray(region_faces, dtype=np.int64)
    v = int(n_region)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key, count = np.unique(e @ np.array([v, 1], dtype=np.int64), return_counts=True)
    once = key[count == 1]
    return np.unique(np.concatenate([once // v, once % v]))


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
        Driven nodes (``"still"`` frees the rays whose bone node is driven).
    nodes : (N, 3) array_like, optional
        Rest positions of the model's nodes (mm); with them ``"still"`` also frees the rim
        rays whose bone node lies within ``margin_mm`` of a driven node.
    margin_mm : float
        That distance (mm; default :data:`OUTER_MARGIN_MM`).
    moves : (K,) array_like, optional
        How far each driven node moves (mm). With ``stretch``, the free margin around
        driven node ``i`` is ``max(margin_mm, moves[i] / stretch)``: the tissue between a
        held rim and a bone that moves by ``D`` must take the move up by stretching, and
        a tissue path shorter than ``D / stretch`` cannot without exceeding that strain.
    stretch : float, optional
        The strain the tissue path may take (a fraction; :data:`OUTER_STRAIN`).

    Returns
    -------
    (H,) int64 array
        Sorted node indices, none of them driven.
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
        if nodes is not None and margin_mm > 0 and driven.size:
            from scipy.spatial import cKDTree

            pos = np.asarray(nodes, dtype=np.float64)
            dist, _ = cKDTree(pos[driven]).query(pos[bone])
            free |= dist <= margin_mm
            if moves is not None and stretch is not None and stretch > 0:
                reach = np.maximum(margin_mm, np.asarray(moves, dtype=np.float64).reshape(-1) / stretch)
                far = reach.max()
                rest_rim = np.flatnonzero(~free)
                if far > margin_mm and rest_rim.size:
                    pairs = cKDTree(pos[bone[rest_rim]]).sparse_distance_matrix(
                        cKDTree(pos[driven]), far, output_type="ndarray")
                    hit = pairs["v"] <= reach[pairs["j"]]
                    free[rest_rim[np.unique(pairs["i"][hit])]] = True
        rim = rim[~free]
    nodes = (np.arange(nl)[:, None] * v + rim[None, :]).reshape(-1)
    return np.setdiff1d(nodes, driven)


def outer_nodes(model, outer: str = OUTER_DEFAULT, driven=(), *, margin_mm: float = OUTER_MARGIN_MM,
                targets=None) -> np.ndarray:
    """Model nodes held at rest by the outer-boundary rule of the tissue block.

    The tissue block is cut out of the face along the region's rim; its side walls
    are the rays (all node layers) of the rim vertices. The rules:

    * ``"still"`` (default): a rim ray whose bone node is not driven and lies farther
      than ``margin_mm`` (:data:`OUTER_MARGIN_MM`), and, with ``targets``, farther than
      the move of the driven node divided by :data:`OUTER_STRAIN`, from every driven
      node is held at rest (all its nodes); rim rays over driven bone and over still bone next to it
      are free. The tissue beyond the region lies on bone that does not move and does
      not move either, which is what the skin outside the region does (``simulate``
      keeps it still beyond the skin blend); where the rim crosses moved bone (under
      the chin, along the jaw line in a mandible move) the side wall goes with the
      tissue, and so does it for the first centimetre beyond (a wall held right beside
      the moving bone would pin tissue the bone drags along and turn prisms over). A
      rim ray with no bone under it (a second-pass node left free) is held unless it is
      that close to driven bone: nothing beyond it is moved.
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
        The plan's driven nodes (only ``"still"`` uses them).
    margin_mm : float
        Reach of ``"still"``'s free margin beside driven bone (mm).
    targets : (K, 3) array_like, optional
        The driven nodes' targets (mm): the margin beside each then grows to its move
        divided by :data:`OUTER_STRAIN` where that is larger.

    Returns
    -------
    (H,) int64 array
        Sorted node indices, none of them driven.

    Raises
    ------
    PlanError
        For an unknown rule.
    """
    rim = rim_vertices(model.region_faces, model.n_region)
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
        (K,) sorted node indices moved to ``targets``.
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
        (H,) sorted nodes the outer-boundary rule holds for ``driven`` (part of
        ``constrained``).
    outer_margin_mm : float
        ``"still"``'s free margin beside driven bone (mm; :func:`outer_nodes`).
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

        Parameters
        ----------
        transforms : dict of str to numpy.ndarray
            (4, 4) rigid transform per moved segment.

        Returns
        -------
        driven : numpy.ndarray
            (K,) sorted node indices (int64).
        targets : numpy.ndarray
            (K, 3) their targets (mm).
        constrained : numpy.ndarray
            (C,) sorted node indices of the segments that stay, with the rim nodes the
            outer-boundary rule holds (:func:`held_nodes`).
        """
        rest = self.model.nodes
        drv, tgt, con = [], [], []
        for name in self.segment_names:
            nodes = self.segment_nodes[name]
            if name in transforms and nodes.size:
                drv.append(nodes)
                tgt.append(apply_transform(transforms[name], rest[nodes]))
            elif name not in transforms:
                con.append(nodes)
        driven = np.concatenate(drv) if drv else np.zeros(0, dtype=np.int64)
        targets = np.concatenate(tgt) if tgt else np.zeros((0, 3))
        order = np.argsort(driven, kind="stable")
        driven = driven[order].astype(np.int64)
        constrained = np.sort(np.concatenate(con)) if con else np.zeros(0, dtype=np.int64)
        targets = targets[order]
        held = self.held_for(driven, targets)
        constrained = np.union1d(constrained, held) if held.size else constrained
        return driven, targets, constrained.astype(np.int64)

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
        >>> r.shape == (setup.driven.size, 3), round(float(np.degrees(np.linalg.norm(r[0]))), 6)
        (True, 10.0)
        """
        from scipy.spatial.transform import Rotation

        transforms = self.transforms if transforms is None else transforms
        driven = np.asarray(driven, dtype=np.int64).reshape(-1)
        seg = self.node_segment[driven % self.model.n_region]
        out = np.zeros((driven.size, 3))
        for i, name in enumerate(self.segment_names):
            if name in transforms:
                sel = seg == i
                if sel.any():
                    out[sel] = Rotation.from_matrix(np.asarray(transforms[name])[:3, :3]).as_rotvec()
        return out

    def held_for(self, driven: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
        """The rim nodes the outer-boundary rule holds when ``driven`` are driven.

        Parameters
        ----------
        driven : numpy.ndarray
            (K,) driven node indices.
        targets : numpy.ndarray, optional
            (K, 3) their targets (mm): the free margin beside each driven node grows with
            its move (:func:`held_nodes`, ``moves`` and ``stretch``:
            :data:`OUTER_STRAIN`).

        Returns
        -------
        numpy.ndarray
            (H,) sorted node indices (:func:`held_nodes`).
        """
        rim = rim_vertices(self.model.region_faces, self.model.n_region) if self.rim is None else self.rim
        moves = None
        if targets is not None:
            driven = np.asarray(driven, dtype=np.int64).reshape(-1)
            moves = np.linalg.norm(np.asarray(targets, dtype=np.float64).reshape(-1, 3) - self.model.nodes[driven], axis=1)
        return held_nodes(rim, self.model.n_region, self.model.n_node_layers, self.outer, driven,
                          nodes=self.model.nodes, margin_mm=self.outer_margin_mm, moves=moves,
                          stretch=OUTER_STRAIN)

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
        Reach of the second-pass rule (mm; 0, the default: second-pass nodes are free;
        see the module notes).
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
    loose = np.flatnonzero(node_seg < 0)
    held = np.flatnonzero(node_seg >= 0)
    if loose.size and held.size and follow_mm > 0:
        from scipy.spatial import cKDTree  # here: plan errors come before SciPy loads

        dist, near = cKDTree(model.nodes[bone_nodes[held]]).query(model.nodes[bone_nodes[loose]])
        close = dist <= follow_mm
        node_seg[loose[close]] = node_seg[held[near[close]]]
    seg_nodes = {name: bone_nodes[node_seg == i] for i, name in enumerate(names)}
    setup = SurgerySetup(model, resolved, points, names, face_seg, node_seg, seg_nodes, transforms,
                         np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), force=force,
                         condyle_shift_mm=shifts, outer=outer, rim=rim_vertices(model.region_faces, model.n_region),
                         outer_margin_mm=float(outer_margin_mm))
    setup.driven, setup.targets, setup.constrained = setup.boundary(transforms)
    setup.held = setup.held_for(setup.driven, setup.targets)
    return setup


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
