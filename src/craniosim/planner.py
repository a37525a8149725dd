"""Interactive planning: move bone segments in six degrees of freedom, the face follows.

:class:`PlannerSession` is the one planner logic, independent of any user interface (the
browser planner :mod:`craniosim.webplanner` drives it; tests drive it directly):

* the current move of every segment of a tissue model in six degrees of freedom in
  anatomical words: translation (mm) ``anterior``, ``superior``, ``left`` (negative:
  posterior, inferior, right) and rotation (degrees, right-hand rule) ``pitch`` about the
  left-right axis (the condylar axis for the mandible; positive opens the mouth: the chin
  goes down and back), ``roll`` about the anterior axis (positive: the segment's left
  side goes up) and ``yaw`` about the superior axis (positive: its front turns to the
  patient's left), all three about the segment's *pivot*, a named point of the model
  (:data:`DEFAULT_PIVOTS`: the condyles for the mandible, ...). The rotation is
  ``R = R_yaw R_roll R_pitch`` (pitch applied first);
* :meth:`PlannerSession.plan`: the state as a :class:`~craniosim.plan.Plan` (each
  segment's three rotations become its one rotation about an axis through the pivot),
  :meth:`PlannerSession.save_plan` writes it as a plan file that ``simulate`` reads,
  :meth:`PlannerSession.load` takes a plan file's moves back;
* :meth:`PlannerSession.update`: one stateless solve from the rest state with the
  current bone transforms, by the session's engine (:mod:`craniosim.engine`: the
  mass-spring chain ``"msc"`` or the factorised linear-elastic engine ``"elastic"``; an
  elastic drag of one segment keeps the boundary pattern, so each update is one
  back-substitution). Everything that does not change between updates (named points,
  segments, which bone attachment nodes each segment drives, the moved-bone layout, the
  engine's lattice or stiffness, the skin blend) is computed once. The result equals
  ``simulate(model, session.plan(), engine=session.engine)`` (exactly with MSC);
* undo / redo of moves (:meth:`PlannerSession.undo`, :meth:`PlannerSession.redo`; the
  changes of one slider drag form one step, see :meth:`PlannerSession.set_dof`);
* the numbers a planner shows beside the face: per-region displacement, named bony
  points with their soft-tissue counterparts (:meth:`PlannerSession.landmark_table`) and
  quality warnings (springs outside their limits, inverted prisms;
  :meth:`PlannerSession.quality`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .elastic import check_element
from .engine import DEFAULT_ENGINE, check_engine
from .engine import prepare as prepare_engine
from .engine import solve_setup
from .errors import CraniosimError, PlanError
from .geometry import Mesh, apply_transform, rotation_matrix, vertex_labels
from .plan import DIRECTIONS, Move, Plan, SegmentSpec, load_plan, plan_to_dict, preset
from .segment import PIECE_MANDIBLE, PIECE_SKULL
from .simulate import displacement_stats, fold_places, model_blend, where_folded
from .surgery import across_cut, moved_bone, surgery_setup
from .tissue import TissueModel, prism_volumes

#: Degrees of freedom of a segment's move: three translations (mm), three rotations (degrees).
DOFS = ("anterior", "superior", "left", "pitch", "roll", "yaw")
TRANSLATIONS = DOFS[:3]
ROTATIONS = DOFS[3:]
#: Slider ranges (mm, degrees); within the plan sanity bounds (numeric entry may go further).
DOF_RANGES = {"anterior": (-15.0, 15.0), "superior": (-15.0, 15.0), "left": (-10.0, 10.0),
              "pitch": (-20.0, 20.0), "roll": (-10.0, 10.0), "yaw": (-10.0, 10.0)}
#: Words for the negative and positive direction of each degree of freedom.
DOF_WORDS = {"anterior": ("posterior", "anterior"), "superior": ("inferior", "superior"), "left": ("right", "left"),
             "pitch": ("chin up", "chin down"), "roll": ("left side down", "left side up"),
             "yaw": ("front to the right", "front to the left")}
#: Rotation axes of roll and yaw (pitch: :func:`pitch_axis`).
ROLL_AXIS = "anterior"
YAW_AXIS = "superior"
#: Default pivot (a named point of :func:`craniosim.plan.named_points`) per segment, then per piece.
DEFAULT_PIVOTS = {"mandible": "condyles", "maxilla": "upper_centre", "chin": "pogonion", "skull": "upper_centre"}
PIECE_PIVOTS = {"mandible": "pogonion", "skull": "upper_centre"}
#: Hard cephalometric landmarks on the mandible and on the upper face (the rest: nearest bone).
MANDIBLE_LANDMARKS = ("lower_incisor", "b_point", "pogonion", "gnathion", "menton", "gonion_l", "gonion_r",
                      "condylion_l", "condylion_r", "coronoid_l", "coronoid_r", "mental_foramen_l", "mental_foramen_r")
UPPER_LANDMARKS = ("nasion", "ans", "a_point", "upper_incisor")
#: Bony named points shown in the landmark table (those on the bone surface).
BONY_POINTS = ("pogonion", "menton", "condyles")


def pitch_axis(segment: str) -> str:
    """The pitch axis of a segment: ``"condylar"`` for the mandible, else ``"left"``.

    Parameters
    ----------
    segment : str
        A segment name.

    Returns
    -------
    str
        An axis word of :mod:`craniosim.plan`.

    Examples
    --------
    >>> pitch_axis("mandible"), pitch_axis("maxilla")
    ('condylar', 'left')
    """
    return "condylar" if segment == "mandible" else "left"


@dataclass
class SegmentMove:
    """The current move of one segment: translation (mm), rotations (degrees), pivot."""

    anterior: float = 0.0
    superior: float = 0.0
    left: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    yaw: float = 0.0
    pivot: str | np.ndarray = "condyles"
    pitch_axis: str = "condylar"

    @property
    def translation(self) -> np.ndarray:
        """The translation as an LPS vector (mm)."""
        return (float(self.anterior) * DIRECTIONS["anterior"] + float(self.superior) * DIRECTIONS["superior"]
                + float(self.left) * DIRECTIONS["left"])

    @property
    def is_zero(self) -> bool:
        """Whether every degree of freedom of the move is zero."""
        return all(getattr(self, d) == 0 for d in DOFS)

    def values(self) -> dict[str, float]:
        """The move's degrees of freedom by name.

        Returns
        -------
        dict of str to float
            :data:`DOFS` name -> value (mm or degrees).
        """
        return {d: float(getattr(self, d)) for d in DOFS}


def _word_or_list(v: np.ndarray | str) -> str | list[float]:
    return v if isinstance(v, str) else [float(x) for x in np.asarray(v).reshape(-1)]


def _axis_vector(word: str, points: dict[str, np.ndarray]) -> np.ndarray:
    if word == "condylar":
        return np.asarray(points.get("condylar_axis", DIRECTIONS["left"]), dtype=np.float64)
    return DIRECTIONS[word]


def _rotvec(r: np.ndarray) -> tuple[float, np.ndarray]:
    """Angle (degrees) and unit axis of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    v = Rotation.from_matrix(r).as_rotvec()
    a = float(np.linalg.norm(v))
    return float(np.degrees(a)), (v / a if a > 0 else np.array([1.0, 0.0, 0.0]))


@dataclass
class PlannerUpdate:
    """One planner update.

    Attributes
    ----------
    skin : Mesh
        The full post-operative skin (as :func:`craniosim.simulate.skin_after` makes it).
    bone : Mesh
        The moved bone, each segment a separate part (:func:`craniosim.surgery.moved_bone`).
    displacement : numpy.ndarray
        (n_skin,) displacement magnitude of every skin vertex (mm).
    solve_s : float
        Seconds of the solve.
    positions : numpy.ndarray
        (N, 3) solved node positions (mm).
    transforms : dict of str to numpy.ndarray
        (4, 4) transform of every moved segment.
    violated : numpy.ndarray
        Indices of the springs outside their limits.
    timing_s : dict
        ``boundary``, ``solve``, ``blend`` and ``total`` seconds.
    """

    skin: Mesh
    bone: Mesh
    displacement: np.ndarray
    solve_s: float
    positions: np.ndarray
    transforms: dict
    violated: np.ndarray
    timing_s: dict = field(default_factory=dict)


def _segment_specs(segments: Sequence[str | SegmentSpec], plan: Plan | None) -> tuple[SegmentSpec, ...]:
    specs: list[SegmentSpec] = list(plan.segments) if plan is not None else []
    for s in segments:
        extra = preset(s).segments if isinstance(s, str) else (s,)
        if isinstance(s, str) and not extra:
            raise PlanError(f"preset {s!r} cuts no extra segment (segments come from lefort1, genioplasty)")
        specs.extend(extra)
    out: list[SegmentSpec] = []
    for spec in specs:
        if all(spec.name != o.name for o in out):
            out.append(spec)
    return tuple(out)


class PlannerSession:
    """The planner's state over a tissue model, updated by stateless solves.

    Parameters
    ----------
    model : TissueModel
        The tissue model.
    segments : sequence of str or SegmentSpec
        Extra segments to cut, as preset names (``"lefort1"`` gives the maxilla,
        ``"genioplasty"`` the chin) or :class:`~craniosim.plan.SegmentSpec`.
    plan : Plan, optional
        A starting plan: its segments are added and its moves become the starting state
        (:meth:`load_moves`).
    force : bool
        Allow moves beyond the plan sanity bounds.
    name : str, optional
        The plan's name.
    engine : {"msc", "elastic"}
        The solver of :meth:`update` (:mod:`craniosim.engine`; changeable later with
        :meth:`set_engine`).
    element : str or None
        The elastic engine's element whenever the session solves with it
        (:data:`craniosim.elastic.ELEMENTS`; None: the default).
    landmarks : dict of str to numpy.ndarray, optional
        Cephalometric landmarks of this head (LPS mm, names of
        :data:`craniosim.cephalometry.LANDMARKS`: from
        :func:`craniosim.cephalometry.find_cephalometry` or a 3D Slicer markups file,
        :func:`craniosim.cephalometry.read_markups`). With them the landmark table also
        gives the published soft/hard ratios of the operation planned
        (:meth:`landmark_table`).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.simulate import simulate
    >>> session = PlannerSession(phantom_model(), segments=["lefort1"])
    >>> session.set_move("maxilla", anterior=4, pitch=2)
    >>> up = session.update()
    >>> bool(np.array_equal(up.skin.vertices, simulate(phantom_model(), session.plan()).skin_post.vertices))
    True
    """

    def __init__(self, model: TissueModel, *, segments: Sequence[str | SegmentSpec] = (), plan: Plan | None = None,
                 force: bool = False, name: str | None = None, engine: str = DEFAULT_ENGINE,
                 landmarks: dict[str, np.ndarray] | None = None, element: str | None = None) -> None:
        self.model = model
        #: the elastic engine's element (used whenever :attr:`engine` is ``"elastic"``)
        self.elastic_element: str = check_element(element)
        self.force = force
        self.name = name or (plan.name if plan is not None else "planner plan")
        self.specs = _segment_specs(segments, plan)
        #: segments, attachment nodes and named points of the model, resolved once (as simulate does)
        self.setup = surgery_setup(model, Plan(self.name, self.specs), force=force)
        self.points = self.setup.points
        #: every segment of the model, in boundary-condition order (cut segments first)
        self.segment_names: tuple[str, ...] = self.setup.segment_names
        self.face_segment = self.setup.face_segment
        # moved-bone layout (the segments as separate parts, as surgery.moved_bone makes them)
        self._bone_rest, self.bone_face_segment = moved_bone(self.setup, {})
        vseg = vertex_labels(self._bone_rest.faces, self.bone_face_segment, self._bone_rest.n_vertices, fill=-1)
        self._bone_vertex = {n: np.flatnonzero(vseg == i) for i, n in enumerate(self.segment_names)}
        self._blend = model_blend(model)
        self._skin_rest = model.skin.vertices
        self._region = np.asarray(model.region_vertices)
        self._skin_nodes = model.skin_nodes
        self.engine = DEFAULT_ENGINE
        self.set_engine(engine)
        self._vol_rest = prism_volumes(model.nodes, model.prisms)
        self.moves: dict[str, SegmentMove] = {n: self._zero_move(n) for n in self.segment_names}
        self._undo: list[dict] = []
        self._redo: list[dict] = []
        self._group: object = None
        if plan is not None:
            self.load_moves(plan.moves)
        #: (solve seconds, whole update seconds) of every update so far
        self.timings: list[tuple[float, float]] = []
        self._landmarks = self._landmark_points()
        self._ceph = self._ceph_points(landmarks or {})
        self._ratios: list[dict] = []
        #: per ratio id, why this scan cannot measure it (the model's cephalometry:
        #: a landmark at the scan's edge, the incisor of an edentulous arch)
        self._not_measurable: dict[str, str] = {}
        if self._ceph:
            from .cephalometry import load_clinical_ratios

            self._ratios = load_clinical_ratios()["ratios"]
            ceph = getattr(model, "cephalometry", None)
            if ceph is not None:
                from .validate import not_measurable_reason

                self._not_measurable = {r["id"]: why for r in self._ratios if (why := not_measurable_reason(r, ceph))}

    # -- state ------------------------------------------------------------------------

    def default_pivot(self, segment: str) -> str:
        """The default pivot (a named point) of a segment.

        Parameters
        ----------
        segment : str
            A segment name.

        Returns
        -------
        str
            ``DEFAULT_PIVOTS[segment]``, else the pivot of the segment's bone piece.
        """
        if segment in DEFAULT_PIVOTS:
            return DEFAULT_PIVOTS[segment]
        piece = next((s.piece for s in self.specs if s.name == segment), "skull")
        return PIECE_PIVOTS.get(piece, "upper_centre")

    def _zero_move(self, segment: str) -> SegmentMove:
        return SegmentMove(pivot=self.default_pivot(segment), pitch_axis=pitch_axis(segment))

    @property
    def pivot_names(self) -> tuple[str, ...]:
        """Named points a pivot may be (:func:`craniosim.plan.named_points`)."""
        return tuple(k for k in self.points if k != "condylar_axis")

    @property
    def movable(self) -> tuple[str, ...]:
        """Segments offered for moving: every segment but the skull (unless it is moved)."""
        names = tuple(n for n in self.segment_names if n != "skull" or not self.moves[n].is_zero)
        return names or self.segment_names

    def dofs(self, segment: str) -> tuple[str, ...]:
        """The degrees of freedom of a segment (all six for every segment).

        Parameters
        ----------
        segment : str
            A segment name.

        Returns
        -------
        tuple of str
            :data:`DOFS`.
        """
        self._check(segment)
        return DOFS

    def _check(self, segment: str) -> None:
        if segment not in self.moves:
            raise PlanError(f"unknown segment {segment!r} (segments: {', '.join(self.segment_names)})")

    def set_move(self, segment: str, *, group: object = None, **values: float) -> None:
        """Set the whole move of a segment (degrees of freedom not given are zero).

        Parameters
        ----------
        segment : str
            A segment name.
        group : object, optional
            Undo group (see :meth:`set_dof`).
        **values : float
            ``anterior``, ``superior``, ``left`` (mm), ``pitch``, ``roll``, ``yaw`` (degrees).

        Raises
        ------
        PlanError
            For an unknown segment or degree of freedom, or non-finite numbers.
        """
        self._check(segment)
        unknown = set(values) - set(DOFS)
        if unknown:
            raise PlanError(f"unknown degree of freedom {sorted(unknown)[0]!r} (known: {', '.join(DOFS)})")
        vals = {d: float(values.get(d, 0.0)) for d in DOFS}
        if not all(np.isfinite(list(vals.values()))):
            raise PlanError(f"move of {segment!r} must be finite numbers, got {vals}")
        old = self.moves[segment]
        new = SegmentMove(**vals, pivot=old.pivot, pitch_axis=old.pitch_axis)
        if new != old:
            self._record(group)
            self.moves[segment] = new

    def set_dof(self, segment: str, dof: str, value: float, *, group: object = None) -> None:
        """Set one degree of freedom of a segment's move.

        Parameters
        ----------
        segment : str
            A segment name.
        dof : str
            One of :data:`DOFS`.
        value : float
            mm, or degrees for the rotations.
        group : object, optional
            Undo group: consecutive changes with the same (non-None) group form one undo
            step until :meth:`seal` (a slider drag: one step). None: a step of its own.
        """
        self._check(segment)
        if dof not in DOFS:
            raise PlanError(f"unknown degree of freedom {dof!r} (known: {', '.join(DOFS)})")
        cur = self.moves[segment].values()
        cur[dof] = value
        self.set_move(segment, group=group, **cur)

    def set_pivot(self, segment: str, pivot: str | Sequence[float]) -> None:
        """Set the point a segment's rotations turn about.

        Parameters
        ----------
        segment : str
            A segment name.
        pivot : str or sequence of float
            A named point (:attr:`pivot_names`) or an LPS point (mm).
        """
        self._check(segment)
        if isinstance(pivot, str):
            if pivot not in self.pivot_names:
                raise PlanError(f"unknown pivot {pivot!r} (named points: {', '.join(self.pivot_names)})")
        else:
            pivot = np.asarray(pivot, dtype=np.float64).reshape(3)
        self._record(None)
        self.moves[segment] = dataclasses.replace(self.moves[segment], pivot=pivot)

    def get_move(self, segment: str) -> dict[str, float]:
        """The current move of a segment.

        Parameters
        ----------
        segment : str
            A segment name.

        Returns
        -------
        dict of str to float
            ``{dof: value}`` (mm, degrees).
        """
        self._check(segment)
        return self.moves[segment].values()

    def reset(self, segment: str | None = None) -> None:
        """Zero the move of one segment (or of every segment with None).

        Parameters
        ----------
        segment : str, optional
            A segment name.
        """
        names = [segment] if segment is not None else list(self.moves)
        for n in names:
            self._check(n)
        if all(self.moves[n].is_zero for n in names):
            return
        self._record(None)
        for n in names:
            self.moves[n] = dataclasses.replace(self.moves[n], **{d: 0.0 for d in DOFS})

    # -- undo / redo ------------------------------------------------------------------

    def _snapshot(self) -> dict:
        return {n: dataclasses.replace(m) for n, m in self.moves.items()}

    def _record(self, group: object) -> None:
        if group is not None and group == self._group:
            return
        self._undo.append(self._snapshot())
        self._redo.clear()
        self._group = group

    def seal(self) -> None:
        """End the current undo group (the next change starts a new undo step)."""
        self._group = None

    @property
    def can_undo(self) -> bool:
        """Whether there is a change to undo."""
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        """Whether there is an undone change to redo."""
        return bool(self._redo)

    def undo(self) -> bool:
        """Go back one step of moves.

        Returns
        -------
        bool
            False when there was nothing to undo.
        """
        if not self._undo:
            return False
        self._redo.append(self._snapshot())
        self.moves = self._undo.pop()
        self._group = None
        return True

    def redo(self) -> bool:
        """Redo the last undone step.

        Returns
        -------
        bool
            False when there was nothing to redo.
        """
        if not self._redo:
            return False
        self._undo.append(self._snapshot())
        self.moves = self._redo.pop()
        self._group = None
        return True

    # -- plans ------------------------------------------------------------------------

    def _rotation(self, m: SegmentMove) -> np.ndarray:
        r = np.eye(3)
        for dof, axis in (("pitch", m.pitch_axis), ("roll", ROLL_AXIS), ("yaw", YAW_AXIS)):
            if getattr(m, dof):
                r = rotation_matrix(_axis_vector(axis, self.points), float(getattr(m, dof))) @ r
        return r

    def _move(self, name: str, m: SegmentMove) -> Move:
        rots = [(d, a) for d, a in (("pitch", m.pitch_axis), ("roll", ROLL_AXIS), ("yaw", YAW_AXIS)) if getattr(m, d)]
        if not rots:
            return Move(name, m.translation)
        if len(rots) == 1:  # one rotation: keep its axis word (readable plan files)
            d, a = rots[0]
            return Move(name, m.translation, float(getattr(m, d)), a, m.pivot)
        deg, axis = _rotvec(self._rotation(m))
        return Move(name, m.translation, deg, axis, m.pivot)

    def plan(self) -> Plan:
        """The current state as a plan (segments with a zero move are left out of the moves).

        Returns
        -------
        Plan
        """
        moves = tuple(self._move(n, m) for n, m in self.moves.items() if not m.is_zero)
        return Plan(self.name, self.specs, moves)

    def _angles(self, r: np.ndarray, pitch_word: str) -> tuple[float, float, float]:
        """Pitch, roll, yaw (degrees) with ``R_yaw R_roll R_pitch = r`` (axes need not be orthogonal)."""
        from scipy.optimize import least_squares
        from scipy.spatial.transform import Rotation

        # orthogonal axes first: R = Rz(yaw) R_{-y}(roll) Rx(pitch) = Rz(yaw) Ry(-roll) Rx(pitch)
        pitch, minus_roll, yaw = Rotation.from_matrix(r).as_euler("xyz", degrees=True)
        x0 = np.array([pitch, -minus_roll, yaw])
        axes = [_axis_vector(pitch_word, self.points), DIRECTIONS[ROLL_AXIS], DIRECTIONS[YAW_AXIS]]

        def resid(a: np.ndarray) -> np.ndarray:
            q = rotation_matrix(axes[2], a[2]) @ rotation_matrix(axes[1], a[1]) @ rotation_matrix(axes[0], a[0])
            return (q - r).ravel()

        sol = least_squares(resid, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        a = sol.x if np.abs(sol.fun).max() < 1e-9 else x0
        return tuple(round(float(x), 9) + 0.0 for x in a)  # type: ignore[return-value]

    def load_moves(self, moves: Sequence[Move]) -> None:
        """Make a plan's moves the current state (one undo step).

        A move's translation is split into anterior / superior / left; its rotation
        becomes pitch, roll or yaw when its axis is one of theirs, else the three angles
        of the same rotation (``R = R_yaw R_roll R_pitch``); its centre becomes the pivot.

        Parameters
        ----------
        moves : sequence of Move
            Moves of this session's segments.

        Raises
        ------
        PlanError
            For a move of an unknown segment.
        """
        new = {n: self._zero_move(n) for n in self.segment_names}
        for mv in moves:
            if mv.segment not in new:
                raise PlanError(f"move of unknown segment {mv.segment!r} (segments: {', '.join(self.segment_names)})")
            t = np.asarray(mv.translation, dtype=np.float64)
            m = dataclasses.replace(new[mv.segment], anterior=float(-t[1]), superior=float(t[2]), left=float(t[0]))
            deg = float(mv.rotation_deg)
            if deg:
                m.pivot = mv.centre if isinstance(mv.centre, str) else np.asarray(mv.centre, dtype=np.float64)
                ax = mv.axis
                words = {m.pitch_axis: ("pitch", 1), "anterior": ("roll", 1), "posterior": ("roll", -1),
                         "superior": ("yaw", 1), "inferior": ("yaw", -1)}
                if isinstance(ax, str) and ax in ("left", "right") and m.pitch_axis == "condylar":
                    m.pitch_axis = "left"
                    words["left"] = ("pitch", 1)
                if isinstance(ax, str) and ax == "right" and m.pitch_axis == "left":
                    words["right"] = ("pitch", -1)
                if isinstance(ax, str) and ax in words:
                    dof, sign = words[ax]
                    setattr(m, dof, sign * deg)
                else:  # a general axis: the same rotation as pitch, roll, yaw about orthogonal axes
                    if isinstance(ax, str):
                        axv = _axis_vector(ax, self.points) if ax == "condylar" else DIRECTIONS[ax]
                    else:
                        axv = np.asarray(ax, dtype=np.float64)
                    m.pitch, m.roll, m.yaw = self._angles(rotation_matrix(axv, deg), m.pitch_axis)
            new[mv.segment] = m
        self._record(None)
        self.moves = new

    def describe(self) -> str:
        """One line per moved segment, e.g. ``mandible: anterior -6.0 mm``.

        Returns
        -------
        str
        """
        lines = []
        for n, m in self.moves.items():
            if m.is_zero:
                continue
            parts = [f"{d} {getattr(m, d):+.1f} mm" for d in TRANSLATIONS if getattr(m, d)]
            parts += [f"{d} {getattr(m, d):+.1f} deg" for d in ROTATIONS if getattr(m, d)]
            lines.append(f"{n}: " + ", ".join(parts))
        return "\n".join(lines) if lines else "no move"

    # -- solving ----------------------------------------------------------------------

    def set_engine(self, engine: str) -> None:
        """Choose the solver of :meth:`update`.

        Parameters
        ----------
        engine : {"msc", "elastic"}
            The mass-spring chain or the factorised linear-elastic engine (its per-model
            state is built on first use, :func:`craniosim.engine.prepare`).

        Raises
        ------
        SolverError
            For an unknown engine.
        """
        self.engine = check_engine(engine)
        prepare_engine(self.model, engine, self.element)  # the lattice and kernels, or the stiffness

    @property
    def element(self) -> str | None:
        """The element the session solves with: :attr:`elastic_element`, None with MSC."""
        return self.elastic_element if self.engine == "elastic" else None

    def transforms(self) -> dict[str, np.ndarray]:
        """The rigid transform of every moved segment, checked against the sanity bounds.

        Returns
        -------
        dict of str to numpy.ndarray
            (4, 4) transform per moved segment.
        """
        return self.setup.transforms_of(self.plan().moves, force=self.force)

    def boundary(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """The boundary conditions of the current state (:meth:`SurgerySetup.boundary`).

        Returns
        -------
        tuple
            ``(driven, targets, constrained, transforms)``, as :func:`craniosim.simulate.simulate`
            builds them for :meth:`plan`.
        """
        tr = self.transforms()
        return (*self.setup.boundary(tr), tr)

    def update(self) -> PlannerUpdate:
        """Solve the current state with the session's engine.

        Returns
        -------
        PlannerUpdate

        Raises
        ------
        PlanError
            For moves beyond the sanity bounds or a non-finite solve.
        """
        t0 = time.perf_counter()
        tr = self.transforms()
        res = solve_setup(self.model, self.setup, self.engine, tr, element=self.element)
        positions, violated = res.positions, res.violated
        t2 = time.perf_counter()
        t1 = t2 - res.prepare_s - res.solve_s  # the boundary conditions and the transforms before
        if not np.all(np.isfinite(positions)):
            raise PlanError("the solve produced non-finite positions; check the plan's moves")
        disp = self._blend.apply(positions[self._skin_nodes] - self._skin_rest[self._region])
        skin = self._skin_rest + disp
        mag = np.linalg.norm(disp, axis=1)
        t3 = time.perf_counter()
        bone = self._bone_rest.vertices.copy()
        for n, m in tr.items():
            idx = self._bone_vertex[n]
            bone[idx] = apply_transform(m, self._bone_rest.vertices[idx])
        t4 = time.perf_counter()
        timing = {"boundary": t1 - t0, "solve": t2 - t1, "blend": t3 - t2, "bone": t4 - t3, "total": t4 - t0}
        out = PlannerUpdate(Mesh(skin, self.model.skin.faces), Mesh(bone, self._bone_rest.faces), mag, t2 - t1,
                            positions, tr, violated, timing)
        self.timings.append((t2 - t1, t4 - t0))
        return out

    # -- what the planner shows beside the face ---------------------------------------------

    def quality(self, up: PlannerUpdate) -> dict:
        """Quality of a solved state: springs outside their limits, inverted prisms.

        Parameters
        ----------
        up : PlannerUpdate
            An update of this session.

        Returns
        -------
        dict
            ``springs_outside``, ``springs_total``, ``prisms_inverted`` (after, not before),
            ``prisms_inverted_across_cut`` (torn by the osteotomy itself), ``prisms_total``
            and ``warnings`` (sentences, empty when all is well).
        """
        vol = prism_volumes(up.positions, self.model.prisms)
        new_inv = (vol <= 0) & (self._vol_rest > 0)
        torn = across_cut(dataclasses.replace(self.setup, transforms=up.transforms))
        n_inv, n_torn = int(np.count_nonzero(new_inv)), int(np.count_nonzero(new_inv & torn))
        n_spr = int(np.asarray(up.violated).size)
        warnings = []
        if n_spr:
            warnings.append(f"{n_spr} of {self.model.springs.shape[0]} springs outside their stretch/compression limits")
        if n_inv - n_torn:
            w = where_folded(self.model, up.positions, new_inv & ~torn, ~torn)
            at = fold_places(w["inverted_by_region"])
            what = (f"the skin folds: {w['skin_flipped']} skin triangles turned over" if w["skin_flipped"]
                    else "the tissue folds beneath the skin")
            warnings.append(f"{n_inv - n_torn} prisms turned inside out ({at}; {what}: reduce the move)")
        if n_torn:
            warnings.append(f"{n_torn} prisms across the osteotomy turned over (their bone face is torn by the cut)")
        return {"springs_outside": n_spr, "springs_total": int(self.model.springs.shape[0]),
                "prisms_inverted": n_inv, "prisms_inverted_across_cut": n_torn,
                "prisms_total": int(self.model.prisms.shape[0]), "warnings": warnings}

    def region_table(self, up: PlannerUpdate) -> list[dict]:
        """Skin displacement per facial region (as ``simulate`` reports it).

        Parameters
        ----------
        up : PlannerUpdate
            An update of this session.

        Returns
        -------
        list of dict
            ``region``, ``max``, ``mean``, ``p95`` (mm) per region with skin vertices.
        """
        stats = displacement_stats(up.skin.vertices - self._skin_rest, self.model)
        return [{"region": k, **{s: float(v[s]) for s in ("max", "mean", "p95")}} for k, v in stats.items() if v.get("n")]

    def _landmark_points(self) -> list[dict]:
        """Bony named points, their segment and their soft-tissue counterpart."""
        bone = self.model.bone
        on_mandible = np.zeros(bone.n_vertices, dtype=bool)  # the bony named points are mandible points
        on_mandible[np.unique(bone.faces[self.model.bone_piece == PIECE_MANDIBLE])] = True
        cand = np.flatnonzero(on_mandible) if on_mandible.any() else np.arange(bone.n_vertices)
        base = self.model.nodes[self.model.bone_nodes]
        rows = []
        for name in BONY_POINTS:
            if name not in self.points:
                continue
            p = np.asarray(self.points[name], dtype=np.float64)
            seg = self._segment_at(p, cand)
            # soft counterpart: the region skin vertex whose tissue column stands on bone nearest the point
            d = np.linalg.norm(base - p, axis=1)
            k = int(np.argmin(d))
            soft = int(self._region[k]) if d[k] <= 10.0 else None
            rows.append({"name": name, "point": p, "segment": seg, "soft_vertex": soft})
        return rows

    def _segment_at(self, p: np.ndarray, candidates: np.ndarray | None = None) -> str | None:
        """The segment of the bone vertex nearest a point (the majority of that vertex's faces)."""
        bone = self.model.bone
        cand = np.arange(bone.n_vertices) if candidates is None else candidates
        near = int(cand[np.argmin(np.linalg.norm(bone.vertices[cand] - p, axis=1))])
        labels = self.face_segment[(bone.faces == near).any(axis=1)]
        labels = labels[labels >= 0]
        return self.segment_names[int(np.bincount(labels).argmax())] if labels.size else None

    def _ceph_points(self, landmarks: dict[str, np.ndarray]) -> dict[str, dict]:
        """Cephalometric landmarks: hard ones with their segment, soft ones with their skin vertex."""
        if not landmarks:
            return {}
        from .cephalometry import LANDMARKS

        skin = self._skin_rest
        out = {}
        for name, pos in landmarks.items():
            p = np.asarray(pos, dtype=np.float64).reshape(-1)
            if name not in LANDMARKS or p.shape != (3,) or not np.all(np.isfinite(p)):
                continue
            abbrev, kind = LANDMARKS[name]
            row = {"name": name, "abbrev": abbrev, "kind": kind, "point": p}
            if kind == "hard":
                piece = (PIECE_MANDIBLE if name in MANDIBLE_LANDMARKS else PIECE_SKULL if name in UPPER_LANDMARKS
                         else None)
                cand = None if piece is None else np.unique(self.model.bone.faces[self.model.bone_piece == piece])
                row["segment"] = self._segment_at(p, cand if cand is not None and cand.size else None)
            else:
                d = np.linalg.norm(skin - p, axis=1)
                row["vertex"] = int(np.argmin(d)) if d.min() <= 5.0 else None
            out[name] = row
        return out

    def _operations(self, up: PlannerUpdate, hard_change: dict[str, np.ndarray]) -> dict[str, bool]:
        """Which operations of the published ratio table the current moves are (by segment and direction)."""
        piece = {s.name: s.piece for s in self.specs}
        piece.update(skull="skull", mandible="mandible")
        moved = set(up.transforms)
        upper = any(piece.get(n) == "skull" for n in moved)
        mand = bool({"mandible", "distal"} & moved)  # the whole mandible, or a BSSO's distal segment
        chin = any(piece.get(n) == "mandible" and n not in ("mandible", "distal") for n in moved)
        ant, sup = DIRECTIONS["anterior"], DIRECTIONS["superior"]

        def along(name: str, d: np.ndarray) -> float:
            return float(hard_change.get(name, np.zeros(3)) @ d)

        return {
            "bimaxillary": upper and mand,
            "bsso_setback": mand and not upper and along("pogonion", ant) < 0,
            "bsso_advancement": mand and not upper and along("pogonion", ant) > 0,
            "lefort1_advancement": upper and not mand and along("upper_incisor", ant) > 0,
            "lefort1_setback": upper and not mand and along("upper_incisor", ant) < 0,
            "lefort1_impaction": upper and not mand and along("upper_incisor", sup) > 0,
            "genioplasty_advancement": chin and not mand and along("pogonion", ant) > 0,
        }

    def _ceph_rows(self, up: PlannerUpdate) -> list[dict]:
        if not self._ceph:
            return []
        hard_change = {}
        for name, row in self._ceph.items():
            if row["kind"] == "hard":
                m = up.transforms.get(row["segment"])
                hard_change[name] = (apply_transform(m, row["point"][None])[0] - row["point"]) if m is not None else np.zeros(3)
        ops = self._operations(up, hard_change)
        rows = []
        for r in self._ratios:
            hard, soft = self._ceph.get(r["hard"]), self._ceph.get(r["soft"])
            if not ops.get(r["operation"]) or hard is None or soft is None or soft.get("vertex") is None:
                continue
            d = DIRECTIONS["anterior"] if r["direction"] == "anteroposterior" else DIRECTIONS["superior"]
            h = hard_change[r["hard"]]
            v = soft["vertex"]
            sc = up.skin.vertices[v] - self._skin_rest[v]
            h_al, s_al = float(h @ d), float(sc @ d)
            ratio = s_al / h_al if abs(h_al) >= 0.5 else None
            lo, hi = r["range"]
            why = self._not_measurable.get(r["id"], "")
            rows.append({"name": f"{soft['abbrev']} / {hard['abbrev']}", "segment": hard["segment"], "soft_vertex": v,
                         "direction": "AP" if r["direction"] == "anteroposterior" else "vertical",
                         "hard_mm": float(np.linalg.norm(h)), "soft_mm": float(np.linalg.norm(sc)),
                         "hard_along": h_al, "soft_along": s_al, "ratio": ratio, "range": (lo, hi),
                         "operation": r["operation"], "note": why,
                         "in_range": None if ratio is None or why else bool(lo <= ratio <= hi)})
        return rows

    def landmark_table(self, up: PlannerUpdate) -> list[dict]:
        """Bony named points and their soft-tissue counterparts: change (mm) and ratio.

        Two kinds of rows: the named bony points of the model (:data:`BONY_POINTS`) with
        their soft-tissue counterparts (the region skin vertex whose tissue column stands
        on the bone nearest the point, within 10 mm), compared in the anteroposterior
        direction; and, when the session has cephalometric landmarks, every published
        soft/hard ratio of the operation planned (``data/clinical_ratios.yaml``,
        :func:`craniosim.cephalometry.load_clinical_ratios`) whose two landmarks this head
        has, compared in the ratio's direction with its published range. The operation is
        read from the moves: the maxilla (a segment of the skull) and the mandible moved:
        bimaxillary; the mandible alone: BSSO setback or advancement (by the pogonion's
        anteroposterior move); the maxilla alone: Le Fort I advancement, setback, impaction
        (by the upper incisor's move); a chin segment alone moved forward: genioplasty. A
        ratio is given when the bony change along its direction is at least 0.5 mm.

        Parameters
        ----------
        up : PlannerUpdate
            An update of this session.

        Returns
        -------
        list of dict
            ``name``, ``segment`` (of the bony point), ``soft_vertex`` (skin vertex index
            or None), ``direction`` (``"AP"``: + anterior, or ``"vertical"``: + superior),
            ``hard_mm`` and ``soft_mm`` (3-D change magnitude), ``hard_along`` and
            ``soft_along`` (change along the direction, mm), ``ratio`` (soft over hard
            along the direction, or None), ``range`` (published, or None), ``operation``
            (of the published ratio, or None), ``note`` (why this scan cannot measure the
            published ratio, :func:`craniosim.validate.not_measurable_reason`; "" when it
            can) and ``in_range`` (None without a ratio or range, or with a note).
        """
        out = []
        ant = DIRECTIONS["anterior"]
        for row in self._landmarks:
            m = up.transforms.get(row["segment"])
            hard = apply_transform(m, row["point"][None])[0] - row["point"] if m is not None else np.zeros(3)
            soft = None
            if row["soft_vertex"] is not None:
                soft = up.skin.vertices[row["soft_vertex"]] - self._skin_rest[row["soft_vertex"]]
            hard_ap = float(hard @ ant)
            soft_ap = None if soft is None else float(soft @ ant)
            ratio = soft_ap / hard_ap if soft_ap is not None and abs(hard_ap) >= 0.5 else None
            out.append({"name": row["name"], "segment": row["segment"], "soft_vertex": row["soft_vertex"],
                        "direction": "AP", "hard_mm": float(np.linalg.norm(hard)),
                        "soft_mm": None if soft is None else float(np.linalg.norm(soft)), "hard_along": hard_ap,
                        "soft_along": soft_ap, "ratio": ratio, "range": None, "operation": None, "note": "",
                        "in_range": None})
        return out + self._ceph_rows(up)

    # -- files ------------------------------------------------------------------------

    def plan_dict(self) -> dict:
        """The current plan in the plan-file structure (moves in anatomical words, full precision).

        Returns
        -------
        dict
        """
        d = plan_to_dict(self.plan())
        moves = []
        for mv in self.plan().moves:
            m = self.moves[mv.segment]
            entry: dict = {"segment": mv.segment}
            tr = {w: float(getattr(m, w)) for w in TRANSLATIONS if getattr(m, w)}
            if tr:
                entry["translate"] = tr
            if mv.rotation_deg:
                entry["rotate"] = {"degrees": float(mv.rotation_deg), "axis": _word_or_list(mv.axis),
                                   "about": _word_or_list(mv.centre)}
            moves.append(entry)
        d["moves"] = moves
        if not d["segments"]:
            del d["segments"]
        return d

    def save_plan(self, path: str | Path, *, overwrite: bool = False, protect: Sequence = ()) -> Path:
        """Write the current plan as a plan file for :func:`craniosim.plan.load_plan`.

        Written as one transaction (:func:`craniosim.output.output_file`).

        Parameters
        ----------
        path : str or Path
            ``.json``, or ``.yaml`` / ``.yml``.
        overwrite : bool
            Replace an existing file (refused without it).
        protect : sequence of path
            Inputs the file may not be (the model folder, ...).

        Returns
        -------
        Path

        Raises
        ------
        OutputError
            When the file exists (without ``overwrite``) or cannot be written.
        """
        from .output import output_file

        p = Path(path)
        d = self.plan_dict()
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(d, sort_keys=False)
        else:
            text = json.dumps(d, indent=2) + "\n"
        with output_file(p, overwrite=overwrite, protect=protect) as tmp:
            tmp.write_text(text)
        return p

    def load(self, path: str | Path) -> None:
        """Take the moves of a plan file as the current state (one undo step).

        The plan's segments must be among the session's (a plan cutting other segments
        needs a new session: ``PlannerSession(model, plan=load_plan(path))``).

        Parameters
        ----------
        path : str or Path
            A plan file.

        Raises
        ------
        PlanError
            For an unreadable plan, or one with segments this session does not have.
        """
        plan = load_plan(path)
        known = {s.name for s in self.specs}
        extra = [s.name for s in plan.segments if s.name not in known]
        if extra:
            raise PlanError(f"{path}: cuts segments this planner does not have ({', '.join(extra)}); "
                            "start the planner with this plan")
        self.load_moves(plan.moves)
