"""The solvers that turn boundary conditions into node positions: one registry.

Every consumer (:func:`craniosim.simulate.simulate`, :func:`craniosim.simulate.animate`,
the planner, ``compare`` and ``bench``) picks its engine by name here:

* ``"msc"``: the mass-spring chain (:mod:`craniosim.msc`, paper section 3) on the
  model's springs (:func:`model_lattice`), then its rule 8 on the model's prisms
  (:func:`volume_limit`: no prism is left under its least volume);
* ``"elastic"``: linear elasticity on the model's prisms, factorised once per boundary
  pattern (:class:`craniosim.elastic.ElasticEngine`, :func:`model_elastic`); it equals
  the FEM reference :func:`craniosim.reference.fem.solve_fem_model`.

The default (:data:`DEFAULT_ENGINE`) is ``"elastic"``: it is the verified finite-element
solution on the model, which MSC does not reach at the osteotomies (README, *Default
engine*), and it is interactive (one factorisation per model and boundary pattern, 0.17-0.38
s on vhf and the phantom with the default element, then milliseconds a plan). MSC is selectable everywhere (``engine="msc"``, ``--engine msc``).
The elastic engine's element (:data:`craniosim.elastic.ELEMENTS`, default
:data:`craniosim.elastic.DEFAULT_ELEMENT`) is chosen with ``element=`` (``--element``) in
the same places; each element's state is built once per model. MSC has no element:
naming one with it is an error.

Both see the same tissue: the same nodes, the same boundary conditions from
:func:`craniosim.surgery.surgery_setup` (driven bone, constrained bone, the rim nodes
held by the outer-boundary rule), the lips parted along the same slit
(:func:`craniosim.tissue.lip_split`: MSC cuts the springs across it, the elastic engine
cracks the prisms). Each engine's per-model state is built once per model object and
reused. :func:`solve` returns an :class:`EngineSolve` of the same form for both.

Bodies (MSC): the boundary conditions say which nodes move and which stay, not which
bone each belongs to, and MSC needs that to be continuous in every segment's move
(:mod:`craniosim.msc`, rule 5). ``bodies`` ((N,) over the model's nodes: the operated
bone segment of each bone attachment node, -1 elsewhere;
:attr:`craniosim.surgery.SurgerySetup.bodies`) gives it: every node of a body is then a
wavefront source (the constrained ones at rest) and holds the tissue over the other
bodies by as much as it moves less than that tissue (rule 5). Every caller passes them
with the boundary conditions of the same setup (``simulate``, the planner, ``compare``,
``calibrate``: :func:`msc_solve`); boundary conditions given without them are solved as
given (the paper's treatment: still bone constrained). The elastic engine needs none: a
node driven to its rest position is a node held at rest.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import numpy as np

from .errors import SolverError

__all__ = ["DEFAULT_ENGINE", "ENGINES", "EngineSolve", "check_engine", "engine_element", "model_elastic", "model_lattice", "msc_boundary",
           "msc_solve", "msc_solve_setup", "prepare", "solve", "solve_frames", "solve_setup", "volume_limit",
           "warm_volume_limit"]

#: The engines by name.
ENGINES = ("msc", "elastic")
#: The engine used when none is named (module notes: why the elastic one).
DEFAULT_ENGINE = "elastic"
#: Human-readable names.
ENGINE_LABELS = {"msc": "mass-spring chain", "elastic": "linear elasticity (factorised)"}
#: Short names (tables, the planner's status line).
ENGINE_SHORT = {"msc": "MSC", "elastic": "elastic"}


def check_engine(engine: str) -> str:
    """The engine name, checked.

    Parameters
    ----------
    engine : str
        ``"msc"`` or ``"elastic"``.

    Returns
    -------
    str
        ``engine``.

    Raises
    ------
    SolverError
        For an unknown name.

    Examples
    --------
    >>> check_engine("elastic")
    'elastic'
    """
    if engine not in ENGINES:
        raise SolverError(f"unknown engine {engine!r} (known: {', '.join(ENGINES)})")
    return engine


def engine_element(engine: str, element: str | None = None) -> str | None:
    """The element an engine solves with, checked: None for MSC, the elastic engine's otherwise.

    Parameters
    ----------
    engine : str
        ``"msc"`` or ``"elastic"``.
    element : str or None
        One of :data:`craniosim.elastic.ELEMENTS`; None: the elastic engine's default.

    Returns
    -------
    str or None
        The element's name (None for MSC).

    Raises
    ------
    SolverError
        For an unknown engine or element, or an element named with MSC.

    Examples
    --------
    >>> engine_element("elastic"), engine_element("elastic", "p1"), engine_element("msc")
    ('esbbar', 'p1', None)
    """
    if check_engine(engine) == "msc":
        if element is not None:
            raise SolverError(f"the element ({element!r}) is the elastic engine's; the msc engine has none")
        return None
    from .elastic import check_element

    return check_element(element)


_LATTICES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_ELASTIC: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def msc_boundary(driven, targets, constrained, bodies, rest, rotations=None):
    """The boundary conditions MSC solves with ``bodies`` (rule 5 of :mod:`craniosim.msc`).

    Every constrained node of a body (``bodies >= 0``) becomes a driven node at its rest
    position, so the wavefront starts from every body whether it moves or not, and the
    constrained nodes left (the skull, the rim nodes the outer rule holds) are the same
    for every move of the bodies. Each driven node gets its body (``groups``; driven nodes
    of no body, e.g. rim nodes the outer rule moves with a moved skull, share one more).

    Parameters
    ----------
    driven : (K,) int array_like
        Driven nodes.
    targets : (K, 3) array_like
        Their targets (mm).
    constrained : (C,) int array_like
        Constrained nodes.
    bodies : (N,) int array
        Body of every node (-1: none).
    rest : (N, 3) array
        Rest positions (mm).
    rotations : (K, 3) array_like, optional
        Rotation vectors of the driven nodes (zero for the promoted ones).

    Returns
    -------
    driven, targets, constrained, groups, rotations
        For :func:`craniosim.msc.solve`: ``driven`` sorted (the promoted nodes with the
        others, so the array does not change as a body starts to move and the kernel's
        holds are kept); ``rotations`` None if none was given.

    Examples
    --------
    Node 0 is driven (body 0); node 1 is constrained but of body 1, node 2 of none:

    >>> d, t, c, g, r = msc_boundary([0], [[1.0, 0, 0]], [1, 2], np.array([0, 1, -1]), np.zeros((3, 3)))
    >>> d.tolist(), t.tolist(), c.tolist(), g.tolist(), r
    ([0, 1], [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [2], [0, 1], None)
    """
    d = np.asarray(driven, dtype=np.int64).reshape(-1)
    c = np.asarray(constrained, dtype=np.int64).reshape(-1)
    t = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(bodies, dtype=np.int64)
    promote = b[c] >= 0
    pc = c[promote]
    d2 = np.concatenate([d, pc])
    order = np.argsort(d2, kind="stable")  # sorted: the same array whichever bodies move
    d2 = d2[order]
    # rows gathered with np.take: the same values, a quarter of fancy indexing's time
    t2 = np.take(np.concatenate([t, np.take(np.asarray(rest, dtype=np.float64), pc, axis=0)]), order, axis=0)
    g = b[d2]
    g = np.where(g >= 0, g, int(b.max(initial=-1)) + 1)
    rot = None
    if rotations is not None:
        rot = np.take(np.concatenate([np.asarray(rotations, dtype=np.float64).reshape(-1, 3), np.zeros((pc.size, 3))]),
                      order, axis=0)
    return d2, t2, c[~promote], g, rot


def model_lattice(model):
    """The MSC lattice of a model: the one model -> lattice builder.

    Built once per model object (nodes, springs, rest lengths and per-layer materials),
    then reused; the first call also loads the compiled kernels, so solve timings are warm.

    Parameters
    ----------
    model : TissueModel
        The model (any object with ``nodes``, ``springs``, ``spring_rest`` and
        ``spring_material_arrays()``).

    Returns
    -------
    craniosim.msc.Lattice

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> lat = model_lattice(phantom_model())
    >>> lat is model_lattice(phantom_model()), lat.n_springs == phantom_model().springs.shape[0]
    (True, True)
    """
    from . import msc

    lat = _LATTICES.get(model)
    if lat is None:
        msc.warmup()  # compile or load the kernels here, so solve timings are warm solves
        warm_volume_limit()  # and rule 8's
        lat = msc.make_lattice(model.nodes, model.springs, rest=model.spring_rest, **model.spring_material_arrays())
        _LATTICES[model] = lat
    return lat


def model_elastic(model, element: str | None = None):
    """The elastic engine of a model (stiffness assembled once per model object and element, then reused).

    Parameters
    ----------
    model : TissueModel
        The model.
    element : str or None
        One of :data:`craniosim.elastic.ELEMENTS`; None: :data:`craniosim.elastic.DEFAULT_ELEMENT`.

    Returns
    -------
    craniosim.elastic.ElasticEngine
        Its factorisations are cached per boundary pattern.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> model_elastic(phantom_model()) is model_elastic(phantom_model(), "esbbar")
    True
    """
    from .elastic import ElasticEngine, check_element

    name = check_element(element)
    per_element = _ELASTIC.setdefault(model, {})
    eng = per_element.get(name)
    if eng is None:
        eng = ElasticEngine(model, element=name)
        per_element[name] = eng
    return eng


def prepare(model, engine: str = DEFAULT_ENGINE, element: str | None = None) -> float:
    """Build an engine's per-model state now (lattice and kernels, or the stiffness).

    Parameters
    ----------
    model : TissueModel
        The model.
    engine : str
        The engine.
    element : str or None
        The elastic engine's element (:func:`engine_element`).

    Returns
    -------
    float
        Seconds it took (0 when it was built already).
    """
    t0 = time.perf_counter()
    element = engine_element(engine, element)
    if engine == "msc":
        model_lattice(model)
    else:
        model_elastic(model, element)
    return time.perf_counter() - t0


@dataclass(eq=False)
class EngineSolve:
    """One engine's answer, the same form for every engine.

    Attributes
    ----------
    engine : str
        The engine's name.
    positions : numpy.ndarray
        (N, 3) solved node positions (mm).
    strain : numpy.ndarray
        (M,) ``length / rest - 1`` of each of the model's springs after the solve.
    violated : numpy.ndarray
        (V,) indices of the springs outside their material limits (``s_max``, ``c_max``).
    reached : int
        Nodes whose position the solve decided (MSC: reached by the wavefront; elastic:
        the free nodes) plus the driven ones.
    steps : int
        MSC wavefront steps (0 for the elastic engine).
    prepare_s : float
        Seconds spent on per-model or per-pattern preparation in this call (MSC: the
        lattice when first built; elastic: the stiffness when first assembled and the
        factorisation of a new boundary pattern).
    solve_s : float
        Seconds of the solve itself.
    native : object
        The engine's own result (:class:`craniosim.msc.MSCResult` or
        :class:`craniosim.elastic.ElasticResult`).
    boundary_s : float
        Seconds spent building the boundary conditions (:func:`solve_setup`; 0 when
        they were given).
    element : str or None
        The elastic engine's element (None for MSC).
    """

    engine: str
    positions: np.ndarray
    strain: np.ndarray
    violated: np.ndarray
    reached: int
    steps: int
    prepare_s: float
    solve_s: float
    native: object
    boundary_s: float = 0.0
    element: str | None = None


def _spring_state(model, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strain of every spring and the springs outside their limits (MSC's limit rule)."""
    from .msc import spring_lengths

    springs = np.asarray(model.springs, dtype=np.int64).reshape(-1, 2)
    if springs.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    rest = np.asarray(model.spring_rest, dtype=np.float64)
    strain = spring_lengths(positions, springs) / rest - 1.0
    mats = model.spring_material_arrays()
    s_max = np.asarray(mats.get("s_max", np.inf), dtype=np.float64)
    c_max = np.asarray(mats.get("c_max", 1.0), dtype=np.float64)
    tol = 1e-9
    bad = (strain > s_max + tol) | (strain < -c_max - tol)
    return strain, np.flatnonzero(bad).astype(np.int64)


def _checked_bodies(n: int, driven, constrained, bodies):
    """``bodies`` as an array, if given, fitting ``n`` nodes, and the indices are valid."""
    if bodies is None:
        return None
    b = np.asarray(bodies)
    if b.shape != (n,) or b.dtype.kind not in "iu":
        raise SolverError(f"bodies must be an integer array of shape ({n},), got {b.dtype} {b.shape}")
    for arr in (driven, constrained):
        a = np.asarray(arr)
        if a.size and (a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= n):
            return None  # msc.solve reports the bad index
    return b


#: Rule 8's sweeps at most (:func:`volume_limit`).
VOLUME_SWEEPS = 100


#: :func:`_volume_graph`'s tables that do not depend on the materials, by the lattice's
#: springs array (valid while its springs, rest positions and rest lengths are the very
#: arrays they were built from: the copies :meth:`craniosim.msc.Lattice.with_materials`
#: makes share them, so a calibration's many materials build them once per pattern).
_VOLUME_TABLES: dict[int, tuple] = {}
#: Boundary patterns whose tables :data:`_VOLUME_TABLES` keeps per springs array (the
#: calibration's training and held-out plans, the validation's plans).
VOLUME_PATTERNS = 16


def _volume_graph(lattice, cells: np.ndarray, least: float, fixed: np.ndarray, groups: np.ndarray) -> tuple:
    """What :func:`volume_limit` reads besides the positions: the pattern's tables, which
    depend only on the cells, the least volume ratio and the fixed nodes with their bodies
    (each cell's least volume, mm³, -inf for a cell not positive at rest or on two bodies;
    each node's cells, CSR; the springs as a CSR adjacency in the lattice's node
    numbering; kept by the springs array, :data:`_VOLUME_TABLES`), then, kept on the
    lattice, each spring's length limits (mm) and the slack within which a length counts
    as at its limit (``msc.LIMIT_TOL`` of the rest length, as MSC counts it)."""
    springs = lattice.springs
    same = (springs, lattice.positions, lattice.rest)  # the arrays with_materials' copies share
    entry = _VOLUME_TABLES.get(id(springs))
    if entry is None or any(r() is not a for r, a in zip(entry[0], same)):
        if id(springs) not in _VOLUME_TABLES:
            weakref.finalize(springs, _VOLUME_TABLES.pop, id(springs), None)
        entry = (tuple(weakref.ref(a) for a in same), {})
        _VOLUME_TABLES[id(springs)] = entry
    patterns = entry[1]
    key = (least, fixed.tobytes(), groups.tobytes())
    found = patterns.get(key)
    if found is None or not (found[0] is cells or np.array_equal(found[0], cells)):
        found = (cells, _pattern_tables(lattice, cells, least, fixed, groups))
        patterns.pop(key, None)
        while len(patterns) >= VOLUME_PATTERNS:  # the oldest pattern goes
            patterns.pop(next(iter(patterns)))
        patterns[key] = found
    limits = lattice._scratch.get("length_limits")
    if limits is None:
        from .msc import LIMIT_TOL

        rest = lattice.rest
        limits = (rest * (1.0 - lattice.c_max), rest * (1.0 + lattice.s_max), rest * LIMIT_TOL)
        lattice._scratch["length_limits"] = limits
    return found[1] + limits


def _pattern_tables(lattice, cells: np.ndarray, least: float, fixed: np.ndarray, groups: np.ndarray) -> tuple:
    """:func:`_volume_graph`'s tables that do not depend on the materials."""
    from .tissue import prism_volumes

    n, m = lattice.n_nodes, lattice.n_springs
    v0 = prism_volumes(lattice.positions, cells)
    body = np.full(n, np.iinfo(np.int64).min, dtype=np.int64)  # free nodes: no body
    body[fixed] = groups
    corner = body[cells]
    free_corner = corner == np.iinfo(np.int64).min
    least_body = np.where(free_corner, np.iinfo(np.int64).max, corner).min(axis=1)
    most_body = np.where(free_corner, np.iinfo(np.int64).min, corner).max(axis=1)
    torn = least_body < most_body  # fixed corners on two bodies: the osteotomy may tear the bone face
    vmin = np.where((v0 > 0.0) & ~torn, least * v0, -np.inf)
    flat = cells.reshape(-1)
    order = np.argsort(flat, kind="stable")
    cptr = np.searchsorted(flat[order], np.arange(n + 1)).astype(np.int64)
    cidx = (order // cells.shape[1]).astype(np.int64)
    ends = np.concatenate([lattice.springs[:, 0], lattice.springs[:, 1]])
    far = np.concatenate([lattice.springs[:, 1], lattice.springs[:, 0]])
    order = np.argsort(ends, kind="stable")
    indptr = np.searchsorted(ends[order], np.arange(n + 1)).astype(np.int64)
    spring = (order % m).astype(np.int64) if m else np.zeros(0, dtype=np.int64)
    return vmin, cptr, cidx, indptr, np.ascontiguousarray(far[order], dtype=np.int64), spring


def volume_limit(lattice, positions: np.ndarray, cells: np.ndarray, fixed, groups=None, *,
                 least: float | None = None, sweeps: int = VOLUME_SWEEPS) -> tuple[np.ndarray, int]:
    """MSC rule 8: a prism keeps at least ``least`` of its rest volume.

    Paper section 3.3 limits each spring's length; a prism can still turn inside out with
    every edge within its limits (where neighbouring columns of a wavefront lag
    differently), which tissue cannot do. Rule 8 limits the prisms' volumes as section
    3.3 limits the lengths: each correction sweep moves the free corners of every prism
    under its least volume (``least`` times its rest volume) by the least move that
    restores it to first order (along the volume's gradient), and every spring of a node
    the rule has moved back within its length limits (half to each end when both are
    free, the free end then moved by the rule too; the whole to the moved node when the
    other is fixed); each node takes the mean of its
    corrections (Jacobi, as the sweeps of section 3.3). The sweeps end when nothing is
    corrected; where the two limits do not agree within ``sweeps``, the length limits
    alone (the hard ones) are swept for up to ``sweeps`` more. Every correction is zero at its limit and grows with
    the excess, so the answer stays continuous in the moves; a solve that leaves every
    prism above its least volume is returned unchanged. A prism whose fixed corners lie
    on two bodies (``groups``: bone on both sides of an osteotomy) has no limit: the cut
    may tear its bone face, which no placement of its tissue corners undoes.

    Parameters
    ----------
    lattice : craniosim.msc.Lattice
        The springs (rest positions, lengths and limits) on the nodes of ``positions``.
    positions : numpy.ndarray
        (N, 3) positions after the solve (mm).
    cells : numpy.ndarray
        (P, 6) wedges (first triangle, then the second; :func:`craniosim.tissue.prism_volumes`);
        a wedge whose rest volume is not positive has no limit.
    fixed : array_like of int
        Nodes that keep their positions (the driven and constrained ones).
    groups : array_like of int, optional
        The body of each fixed node (the same length as ``fixed``; default: one body).
    least : float, optional
        The least volume as a fraction of the rest volume (default
        :data:`craniosim.tissue.materials.HARD_VOLUME`).
    sweeps : int
        The most correction sweeps.

    Returns
    -------
    positions : numpy.ndarray
        (N, 3) positions (``positions`` itself when no prism was under its least volume).
    sweeps_run : int
        Sweeps that corrected something.

    Examples
    --------
    >>> from craniosim import msc
    >>> x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1.0]])
    >>> springs = np.array([[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 3], [0, 3], [1, 4], [2, 5]])
    >>> lat = msc.make_lattice(x, springs, s_max=10.0, c_max=0.99)
    >>> folded = x.copy(); folded[3:, 2] = -0.2          # the top pushed through the base
    >>> out, run = volume_limit(lat, folded, np.array([[0, 1, 2, 3, 4, 5]]), fixed=[0, 1, 2], least=0.25)
    >>> from craniosim.tissue import prism_volumes
    >>> run, bool(prism_volumes(out, np.array([[0, 1, 2, 3, 4, 5]]))[0] >= 0.25 * 0.5)   # rest volume 0.5
    (2, True)
    """
    from .tissue.kernels import volume_limit_kernel
    from .tissue.materials import HARD_VOLUME

    least = HARD_VOLUME if least is None else float(least)
    if not np.isfinite(least) or not 0.0 <= least < 1.0:
        raise SolverError(f"the least volume must be a fraction in [0, 1), got {least}")
    cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 6)
    pos = np.asarray(positions, dtype=np.float64)
    if cells.shape[0] == 0 or sweeps <= 0:
        return pos, 0
    fixed = np.asarray(fixed, dtype=np.int64).reshape(-1)
    groups = np.zeros(fixed.size, dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64).reshape(-1)
    if groups.size != fixed.size:
        raise SolverError(f"groups must give a body for each of the {fixed.size} fixed nodes, got {groups.size}")
    vmin, cptr, cidx, indptr, nbr, spring, lo, hi, slack = _volume_graph(lattice, cells, least, fixed, groups)
    free = np.ones(lattice.n_nodes, dtype=bool)
    free[fixed] = False
    out = np.array(pos, dtype=np.float64, order="C")
    run = volume_limit_kernel(out, cells, vmin, free, cptr, cidx, indptr, nbr, spring, lo, hi, slack, int(sweeps))
    return (out, run) if run else (pos, 0)


def _fixed_bodies(driven, constrained, groups) -> tuple[np.ndarray, np.ndarray]:
    """The fixed nodes of a solve (driven, then constrained) and the body of each: the
    driven nodes' ``groups`` (MSC's bodies; None: one body), the constrained nodes one
    body more."""
    d = np.asarray(driven, dtype=np.int64).reshape(-1)
    c = np.asarray(constrained, dtype=np.int64).reshape(-1)
    g = np.zeros(d.size, dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64).reshape(-1)
    top = int(g.max()) + 1 if g.size else 0
    return np.concatenate([d, c]), np.concatenate([g, np.full(c.size, top, dtype=np.int64)])


def warm_volume_limit() -> None:
    """Compile or load :func:`volume_limit`'s kernel (a wedge turned over, given back its
    volume): :func:`model_lattice` and ``craniosim warmup`` call it.

    Examples
    --------
    >>> warm_volume_limit()
    """
    from . import msc

    wedge = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]])
    edges = np.array([[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 3], [0, 3], [1, 4], [2, 5]])
    folded = wedge.copy()
    folded[3:, 2] = -0.2
    volume_limit(msc.make_lattice(wedge, edges, s_max=10.0, c_max=0.99), folded, np.arange(6).reshape(1, 6),
                 [0, 1, 2])


def _volume_limited(lattice, res, cells, driven, constrained, groups):
    """``res`` (an MSC result) after :func:`volume_limit` over ``cells``: the same result
    when no prism was under its least volume, else a new one at the corrected positions."""
    from . import msc

    fixed, bodies = _fixed_bodies(driven, constrained, groups)
    pos, run = volume_limit(lattice, res.positions, cells, fixed, bodies)
    if not run:
        return res
    disp = np.empty_like(pos)
    disp[lattice._node_rank] = pos - lattice.positions
    return msc.MSCResult(lattice, pos, res.level, disp, res.steps, res.sweeps)


def msc_solve(lattice, driven, targets, constrained=(), *, rotations=None, bodies=None, cells=None, **kwargs):
    """:func:`craniosim.msc.solve` with the bodies of the boundary conditions (rule 5).

    The one place where ``bodies`` become MSC's boundary (:func:`msc_boundary`): the engine,
    ``craniosim compare`` and ``craniosim calibrate`` solve MSC through it, so all of them
    solve the same problem.

    Parameters
    ----------
    lattice : craniosim.msc.Lattice
        The springs (:func:`model_lattice`, or another material's lattice on the same nodes).
    driven, targets, constrained, rotations
        As for :func:`solve`.
    bodies : (N,) int array_like, optional
        As for :func:`solve`; None solves the boundary conditions as given.
    cells : (P, 6) int array_like, optional
        The tissue's prisms on the lattice's nodes: with the consistent law, rule 8
        (:func:`volume_limit`) keeps each at least its least volume. None: not applied.
    **kwargs
        Passed to :func:`craniosim.msc.solve` (``law``, ``anchor``, ...).

    Returns
    -------
    craniosim.msc.MSCResult

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> from craniosim.surgery import surgery_setup
    >>> m = phantom_model()
    >>> s = surgery_setup(m, preset("setback", 6))
    >>> res = msc_solve(model_lattice(m), s.driven, s.targets, s.constrained, bodies=s.bodies, cells=m.prisms)
    >>> bool(np.allclose(res.positions, solve(m, s.driven, s.targets, s.constrained, "msc", bodies=s.bodies).positions))
    True
    """
    from . import msc

    b = _checked_bodies(int(np.asarray(lattice.positions).shape[0]), driven, constrained, bodies)
    groups = None
    if b is not None:
        driven, targets, constrained, groups, rotations = msc_boundary(driven, targets, constrained, b,
                                                                       lattice.positions, rotations)
    res = msc.solve(lattice, driven, targets, constrained, rotations=rotations, groups=groups, **kwargs)
    if cells is None or kwargs.get("law", msc.DEFAULT_LAW) != "consistent":
        return res
    return _volume_limited(lattice, res, cells, driven, constrained, groups)


def msc_solve_setup(lattice, setup, **kwargs):
    """:func:`msc_solve` of a surgery setup's boundary conditions, as ``simulate`` solves them.

    Parameters
    ----------
    lattice : craniosim.msc.Lattice
        The springs on the setup's model nodes.
    setup : SurgerySetup
        The boundary conditions (:func:`craniosim.surgery.surgery_setup`): its ``driven``,
        ``targets``, ``constrained``, the rotations of the driven nodes and ``bodies``
        (an object with only the first three is solved as given).
    **kwargs
        Passed to :func:`craniosim.msc.solve`.

    Returns
    -------
    craniosim.msc.MSCResult
    """
    turns = getattr(setup, "rotations", None)
    rotations = turns(setup.driven) if callable(turns) else None
    return msc_solve(lattice, setup.driven, setup.targets, setup.constrained, rotations=rotations,
                     bodies=getattr(setup, "bodies", None), cells=getattr(getattr(setup, "model", None), "prisms", None),
                     **kwargs)


def solve(model, driven, targets, constrained=(), engine: str = DEFAULT_ENGINE, *,
          rotations=None, bodies=None, element: str | None = None) -> EngineSolve:
    """Solve the model with ``driven`` nodes at ``targets`` and ``constrained`` nodes at rest.

    Parameters
    ----------
    model : TissueModel
        The model.
    driven : (K,) int array_like
        Nodes moved to ``targets``.
    targets : (K, 3) array_like
        Their positions (mm).
    constrained : (C,) int array_like
        Nodes held at rest.
    engine : str
        ``"msc"`` or ``"elastic"``.
    rotations : (K, 3) array_like, optional
        Rotation vector of the bone each driven node moves with
        (:meth:`craniosim.surgery.SurgerySetup.rotations`): MSC turns the tissue's rigid
        vectors with it; the elastic engine needs only the targets.
    bodies : (N,) int array_like, optional
        The body (bone segment) of every node, -1 for none (module notes): MSC starts
        its wavefront from every body, and each body holds the tissue over the others by
        as much as it moves less than that tissue (:func:`msc_boundary`;
        :mod:`craniosim.msc`, rule 5). None solves the boundary conditions as given. The
        elastic engine ignores them.

    Returns
    -------
    EngineSolve

    Raises
    ------
    SolverError
        For an unknown engine or bad boundary conditions.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> from craniosim.surgery import surgery_setup
    >>> setup = surgery_setup(phantom_model(), preset("setback", 6))
    >>> a = solve(phantom_model(), setup.driven, setup.targets, setup.constrained, "msc")
    >>> b = solve(phantom_model(), setup.driven, setup.targets, setup.constrained, "elastic")
    >>> a.positions.shape == b.positions.shape, b.engine
    (True, 'elastic')
    """
    name = check_engine(engine)
    element = engine_element(name, element)
    t0 = time.perf_counter()
    if name == "msc":
        lat = model_lattice(model)
        t1 = time.perf_counter()
        res = msc_solve(lat, driven, targets, constrained, rotations=rotations, bodies=bodies, cells=model.prisms)
        t2 = time.perf_counter()
        reached = int(np.count_nonzero(np.asarray(res.level) >= 0))  # driven at rest included
        return EngineSolve(name, res.positions, res.strain, np.asarray(res.violated, dtype=np.int64), reached,
                           int(res.steps), t1 - t0, t2 - t1, res)
    el = model_elastic(model, element)
    t1 = time.perf_counter()
    res = el.solve(driven, targets, constrained)
    strain, violated = _spring_state(model, res.positions)
    n_driven = int(np.asarray(driven).size)
    prep = (t1 - t0) + float(res.info["factorise_s"])
    return EngineSolve(name, res.positions, strain, violated, int(res.info["n_free_nodes"]) + n_driven, 0, prep,
                       float(res.info["solve_s"]), res, element=element)


def solve_setup(model, setup, engine: str = DEFAULT_ENGINE, transforms=None, *,
                element: str | None = None) -> EngineSolve:
    """Solve a surgery setup's boundary conditions with every part of them.

    The one call for a :class:`craniosim.surgery.SurgerySetup`: the driven nodes, their
    targets, the constrained nodes, the rotations the driven nodes turn with (MSC rule 4)
    and the bodies (MSC rule 5) all come from ``setup``, so no caller can forget one.
    ``simulate``, the planner and the continuity checks solve through it.

    Parameters
    ----------
    model : TissueModel
        The model the setup was made for.
    setup : SurgerySetup
        The boundary conditions (:func:`craniosim.surgery.surgery_setup`).
    engine : str
        ``"msc"`` or ``"elastic"``.
    transforms : dict of str to numpy.ndarray, optional
        (4, 4) rigid transform per moved segment, for other moves of the same segments
        (:meth:`craniosim.surgery.SurgerySetup.boundary`); default: the setup's own plan.
    element : str or None
        The elastic engine's element (:func:`engine_element`).

    Returns
    -------
    EngineSolve
        With ``boundary_s`` set.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> from craniosim.plan import preset
    >>> from craniosim.surgery import surgery_setup
    >>> m = phantom_model()
    >>> s = surgery_setup(m, preset("setback", 6))
    >>> a = solve_setup(m, s)
    >>> b = solve(m, s.driven, s.targets, s.constrained, rotations=s.rotations(s.driven), bodies=s.bodies)
    >>> bool(np.array_equal(a.positions, b.positions))
    True
    """
    t0 = time.perf_counter()
    if transforms is None:
        driven, targets, constrained = setup.driven, setup.targets, setup.constrained
    else:
        driven, targets, constrained = setup.boundary(transforms)
    rotations = setup.rotations(driven, transforms)
    t1 = time.perf_counter()
    res = solve(model, driven, targets, constrained, engine, rotations=rotations, bodies=setup.bodies,
                element=element)
    res.boundary_s = t1 - t0
    return res


def solve_frames(model, driven, target_frames, constrained=(), engine: str = DEFAULT_ENGINE, *,
                 rotation_frames=None, bodies=None, element: str | None = None) -> np.ndarray:
    """One stateless solve per frame of targets (animations).

    Parameters
    ----------
    model : TissueModel
        The model.
    driven : (K,) int array_like
        The driven nodes (the same in every frame).
    target_frames : (F, K, 3) array_like
        Their targets per frame (mm).
    constrained : (C,) int array_like
        Nodes held at rest.
    engine : str
        ``"msc"`` or ``"elastic"``.
    rotation_frames : (F, K, 3) array_like, optional
        The driven nodes' rotation vectors per frame.
    bodies : (N,) int array_like, optional
        As for :func:`solve`.
    element : str or None
        The elastic engine's element (:func:`engine_element`).

    Returns
    -------
    numpy.ndarray
        (F, N, 3) positions; frame ``i`` equals :func:`solve` with ``target_frames[i]``.
    """
    name = check_engine(engine)
    element = engine_element(name, element)
    if name == "msc":
        from . import msc

        b = _checked_bodies(int(np.asarray(model.nodes).shape[0]), driven, constrained, bodies)
        groups = None
        tf = np.asarray(target_frames, dtype=np.float64)
        if b is not None and tf.ndim == 3 and tf.shape[0]:
            d0 = np.asarray(driven, dtype=np.int64).reshape(-1)
            frames, rots = [], []
            for f in range(tf.shape[0]):  # a loop over frames, not nodes
                rf = None if rotation_frames is None else np.asarray(rotation_frames)[f]
                d2, t2, c2, groups, r2 = msc_boundary(d0, tf[f], constrained, b, model.nodes, rf)
                frames.append(t2)
                rots.append(r2)
            driven, constrained, tf = d2, c2, np.stack(frames)
            rotation_frames = None if rotation_frames is None else np.stack(rots)
        lat = model_lattice(model)
        frames = msc.animate(lat, driven, tf, constrained, rotation_frames=rotation_frames, groups=groups)
        fixed, fixed_bodies = _fixed_bodies(driven, constrained, groups)
        return np.stack([volume_limit(lat, f, model.prisms, fixed, fixed_bodies)[0] for f in frames])  # rule 8
    el = model_elastic(model, element)  # one boundary pattern: one factorisation, then a back-substitution per frame
    return np.stack([el.solve(driven, t, constrained).positions for t in np.asarray(target_frames)])
