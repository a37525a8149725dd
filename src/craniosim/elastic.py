"""Real-time linear elasticity on the tissue model: one factorisation, then one solve per plan.

The idea is Cotin, Delingette and Ayache's (1999, "Real-time elastic deformations of
soft tissues for surgery simulation"), used for maxillofacial prediction by Mollemans
et al. (2007, "Predicting soft tissue deformations for a maxillofacial surgery
planning system", 0.60 mm median error on patients): linear elasticity is linear in
the prescribed displacements, so the stiffness matrix is factorised once and every
new bone position costs one back-substitution.

Discretisation (shared with the reference solver :mod:`craniosim.reference.fem`,
which uses the same helpers):

* Each wedge of the tissue model is split into three linear tetrahedra by the rule
  of Dompierre et al. (1999, "How to subdivide pyramids, prisms and hexahedra into
  tetrahedra"): every quadrilateral side face is cut along the diagonal through its
  vertex of smallest *global* node index, so two prisms sharing a side face always
  cut it the same way and the mesh is conforming (:func:`prisms_to_tets`).
  Tetrahedra are oriented to positive volume (those against the majority
  orientation, from inverted prisms, are counted); (near-)degenerate ones (volume
  below ``1e-9`` of the median) are dropped and counted (:func:`tetrahedra`).
* Small-strain isotropic elasticity per tissue layer (``Material.youngs_kpa``,
  ``Material.poisson``) on these tetrahedra, with the element named by ``element=``
  (``ElasticEngine(element=)``, ``reference.fem.solve_fem(element=)``; default
  :data:`DEFAULT_ELEMENT`, below), every element on the same 3N degrees of freedom.

Elements (:func:`element_stiffness`). The energy density is split into a deviatoric and a
volumetric part, ``2 mu eps:eps + lam (tr eps)^2 = 2 mu dev eps : dev eps + kappa (tr eps)^2``
with ``kappa = lam + 2 mu / 3`` and ``dev eps = eps - (tr eps) I / 3`` (exact: ``eps:eps =
dev eps : dev eps + (tr eps)^2 / 3``). Each part's strain is averaged over *smoothing
domains* (:func:`smoothing_groups`): a domain ``D`` takes a share ``w_Dt`` of tetrahedra
(each tetrahedron's shares sum to 1), its volume is ``V_D = sum_t w_Dt V_t``, its strain
``eps_D = sum_t w_Dt V_t eps_t / V_D`` (each P1 tetrahedron's strain ``eps_t`` is constant:
:func:`strain_operators`, :func:`divergence_operator`), its moduli the volume-weighted
means, and the energy ``sum_D V_D 2 mu_D dev eps_D : dev eps_D`` over the deviatoric
domains plus ``sum_D V_D kappa_D (tr eps_D)^2`` over the volumetric ones, so
``K = sum_D (1 / V_D) H_Dᵀ C_D H_D`` with ``H_D`` the domain's integrated strain. Averages
of constant strains keep what the P1 element has exactly: rigid motions cost nothing,
a linear displacement field is reproduced (patch test), ``K`` is symmetric positive
semi-definite, and with every tetrahedron its own domain this is the P1 element.

* ``"p1"``: nothing averaged, linear tetrahedra assembled with scikit-fem
  (:func:`linear_stiffness`, one quadrature point, exact for constant strain). They lock
  volumetrically as Poisson's ratio nears 0.5 (three volume constraints per prism, on
  about one free node per prism: ``lam / mu`` is 9 at 0.45, 49 at 0.49), and they are
  stiff in shear on thin layers.
* ``"bbar"``: the volumetric strain averaged over each prism's three tetrahedra (mean
  dilatation: Nagtegaal, Parks & Rice 1974; Hughes 1980's B-bar), the deviatoric part
  per tetrahedron: one volume constraint per prism; P1's sparsity (the prism's six nodes
  coupled).
* ``"anp"``: the volumetric strain averaged per node over a quarter of each of its
  tetrahedra (average nodal pressure: Bonet & Burton 1998), deviatoric per tetrahedron:
  one volume constraint per node, nodes two rings apart coupled (a wider ``K``).
* ``"esbbar"``: the deviatoric strain averaged per edge over a sixth of each tetrahedron
  on the edge (the edge-based smoothed FEM of G. R. Liu's S-FEM family, ES-FEM-T4:
  softer in shear than P1), the volumetric strain per prism as ``"bbar"``.
* ``"esnp"``: edge-smoothed deviatoric, node-smoothed volumetric (as ``"anp"``): the
  selective ES/NS-FEM.
* ``"fsbbar"``: the deviatoric strain averaged per triangle over a quarter of each of its
  two tetrahedra (face-based smoothing, FS-FEM-T4), the volumetric per prism.

Measured (``benchmarks/elastic_elements.py``, which has the tables): on Lamé's thick
sphere at nu 0.499 the field's RMS error is 13 % with P1, 7 % with the nodal averages
(``anp``, ``esnp``), 0.3-0.5 % with the per-prism ones; against quadratic (P2) tetrahedra
on the same mesh, the Le Fort I and bimaxillary lip ratios differ by up to 0.17 (phantom)
/ 0.21 (vhf) with P1, 0.12 / 0.13 with ``bbar``, 0.05 / 0.09 with ``esbbar``, 0.04 / 0.07
with ``esnp`` (which moves one vhf node 14 mm in a 6 mm setback: the nodal average's
spurious modes); on vhf (11 862 tetrahedra) ``esbbar``'s set-up, the stiffness and the
setback's factorisation, costs about as much CPU as P1's (0.17 / 0.16 s: its stiffness is
assembled by a compiled kernel, 0.06 s against scikit-fem's 0.12 s for P1, but its factor
has 2.6x the non-zeros) and its solve 1.7x as much. The neo-Hookean reference model (:mod:`craniosim.reference.fem`) has P1 elements only.

The default element is ``"esbbar"`` (since 2026-12-17; before, ``"p1"``): it is the
clean element nearest the converged answer. Against P2 on the same mesh it is 0.05 /
0.09 (phantom / vhf) from it on the Le Fort I, impaction, genioplasty and bimaxillary
rows where P1 is 0.17 / 0.21; refined through the depth it moves less than P1 (vhf upper
lip 1.16 / 1.19 / 1.20 at 3 / 5 / 9 node layers, P1 1.08 / 1.11 / 1.15, P2 1.235 at 3
and 5); it reproduces Lamé's sphere at nu 0.499 to 0.5 % (P1 13 %); and the phantom's
two kept slivers that let P1 move a node 116 mm in the 5 mm genioplasty move the
largest node 1.5 times the bone move with it (P1 23 times). Validation with it: 20 / 25
ratios inside on the phantom (P1 21: the genioplasty chin 0.80 -> 0.75, below 0.77; P2
0.78), 17 / 25 on vhf (as P1), the impaction's stomion 0.33 / 0.30 (P1 0.42 / 0.50).
* Pure Dirichlet conditions: driven nodes go to their targets, constrained nodes
  (bone that stays and the rim nodes held by the outer-boundary rule, both from
  :func:`craniosim.surgery.surgery_setup`) stay, nodes in no tetrahedron stay, every
  other node is free (no body forces: the
  answer depends on the ratios of the layers' moduli and on the Poisson ratios).

The tissue, the same for every engine (:func:`tissue_mesh`):

* **Lips split.** The mass-spring chain cuts the edge springs across the mouth slit
  (:func:`craniosim.tissue.lip_split`, along the model's ``info["mouth"]``, commissure to
  commissure) so that the lips can part. Here the same edges
  define a crack: a prism whose region triangle has such an edge *spans* the slit;
  it is given to the side (above / below the lip level) of the majority of its three
  vertices, and its minority vertex, on every node layer, is replaced by a *ghost*
  copy of that node. All spanning prisms of one side share the ghosts, so each side
  stays conforming, and the two sides share no node across the slit: the crack runs
  along the side faces between spanning prisms given to different sides, from the
  skin down to the bone, and no tissue is removed. A vertex whose every prism is
  given to the other side gets no ghost (it simply belongs to that side). A ghost of
  a driven or constrained node above the bone layer (a held side wall) is prescribed
  like its original; a ghost on the bone layer is free: its original sits on the other
  lip's jaw, and a prism given to this lip has no bone of its own jaw there, so each
  lip stays attached to its own jaw only, as with MSC's cut springs (holding it tied
  every spanning prism of the upper lip to the mandible). Ghosts' positions
  are returned separately. ``split_lips=None`` follows the model (split when its
  MSC springs were split, ``info["lip_split_springs"] > 0``).
* **Outer boundary**: the boundary conditions come with the rim nodes the
  outer-boundary rule holds (:func:`craniosim.surgery.outer_nodes`, the same for
  every engine); the engine itself applies exactly the Dirichlet data it is given.

Sliding contact (``sliding=`` of :meth:`ElasticEngine.solve`): a node that lies on a
bone surface without being bonded to it (tissue lifted off its bone and laid back, or
tissue resting on a surface it is not attached to) has its displacement along the
surface's normal prescribed and its two tangential components free. The degrees of
freedom of such a node are turned into its frame ``(n, t1, t2)``
(:func:`sliding_frames`), ``K' = Tᵀ K T`` with ``T`` the block-diagonal turn, and the
normal component is prescribed like a Dirichlet value: the tangential reaction at the
node is zero (frictionless, bilateral contact: the node stays on the surface).
:meth:`ElasticEngine.solve_contact` makes the contact unilateral (tissue that lies on a
surface without being attached to it can lift off but not pass into it): an active set
(a node whose contact force pulls is released, a released node that would pass into the
surface is put back), one sliding solve per set, until the set repeats.

Solve (:class:`ElasticEngine`): the stiffness ``K`` is assembled once per model (the
smoothed elements by :func:`craniosim.elastic_kernels.smoothed_stiffness_kernel`, straight
into CSR form: 0.07 s for the phantom's esbbar stiffness, where scipy's sparse products
``Hᵀ W H`` took 0.3-0.6 s). For
a set of prescribed nodes (the *boundary pattern*: driven and constrained) the
free block ``K_ff`` is factorised once with SuperLU (``scipy.sparse.linalg.splu``,
minimum-degree ordering on ``K + Kᵀ``, symmetric mode: ``K_ff`` is symmetric positive
definite) and cached; a plan then costs ``u_f = -K_ff⁻¹ K_fc u_c``, one sparse
product and one back-substitution. An interactive drag of a fixed segment set keeps
the pattern, so every frame is one back-substitution.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .errors import ModelError, SolverError

__all__ = [
    "DEFAULT_ELEMENT",
    "ELEMENTS",
    "ElasticEngine",
    "ElasticResult",
    "Factorisation",
    "Tetrahedra",
    "TissueMesh",
    "check_boundary",
    "check_element",
    "check_materials",
    "divergence_operator",
    "element_stiffness",
    "lame",
    "linear_stiffness",
    "lip_crack",
    "model_materials",
    "prisms_to_tets",
    "sliding_frames",
    "solve_elastic",
    "smoothing_groups",
    "stiffness_by_products",
    "strain_operators",
    "tet_gradients",
    "tet_volumes",
    "tetrahedra",
    "tissue_mesh",
    "vector_basis",
]

#: The elements (module notes, "Elements"): linear tetrahedra, mean dilatation per prism,
#: average nodal pressure, and the edge / face-smoothed ones.
ELEMENTS = ("p1", "bbar", "anp", "esnp", "esbbar", "fsbbar")
#: The element of :class:`ElasticEngine` and :func:`craniosim.reference.fem.solve_fem` when
#: none is named (so of ``simulate``, ``validate``, ``compare`` and ``calibrate``).
DEFAULT_ELEMENT = "esbbar"

# Rotations of a wedge (vertices 0,1,2 one triangle, 3,4,5 the other, i joined to i+3)
# that bring each vertex to position 0 while keeping the orientation (Dompierre et al.).
_WEDGE_ROT = np.array(
    [
        [0, 1, 2, 3, 4, 5],
        [1, 2, 0, 4, 5, 3],
        [2, 0, 1, 5, 3, 4],
        [3, 5, 4, 0, 2, 1],
        [4, 3, 5, 1, 0, 2],
        [5, 4, 3, 2, 1, 0],
    ],
    dtype=np.int64,
)
# After the rotation: tetrahedra for the two ways of cutting the face (1, 2, 5, 4).
_TETS_15 = np.array([[0, 1, 2, 5], [0, 1, 5, 4], [0, 4, 5, 3]], dtype=np.int64)
_TETS_24 = np.array([[0, 1, 2, 4], [0, 4, 2, 5], [0, 4, 5, 3]], dtype=np.int64)


# ---------------------------------------------------------------------------------------
# Elements and assembly


def lame(youngs: np.ndarray | float, poisson: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Lamé parameters from Young's modulus and Poisson ratio.

    Parameters
    ----------
    youngs : array_like
        Young's modulus E (any unit, e.g. kPa).
    poisson : array_like
        Poisson ratio ν, -1 < ν < 0.5.

    Returns
    -------
    lam, mu : numpy.ndarray
        λ = E ν / ((1 + ν)(1 - 2ν)) and μ = E / (2 (1 + ν)), in the unit of ``youngs``.

    Examples
    --------
    >>> lam, mu = lame(15.0, 0.25)
    >>> float(lam), float(mu)
    (6.0, 6.0)
    """
    e = np.asarray(youngs, dtype=np.float64)
    nu = np.asarray(poisson, dtype=np.float64)
    lam = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = e / (2.0 * (1.0 + nu))
    return lam, mu


def tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes of tetrahedra.

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tets : (T, 4) int array
        Node indices of each tetrahedron.

    Returns
    -------
    (T,) numpy.ndarray
        Signed volumes (mm³), positive when ``(b - a, c - a, d - a)`` is right-handed.

    Examples
    --------
    >>> tet_volumes(np.eye(4, 3)[[3, 0, 1, 2]], np.array([[0, 1, 2, 3]])).tolist()
    [0.16666666666666666]
    """
    p = np.asarray(nodes, dtype=np.float64)
    a, b, c, d = (p[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0


def prisms_to_tets(prisms: np.ndarray, nodes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Split wedges into three tetrahedra each, conformingly (Dompierre's rule).

    Each quadrilateral side face is cut along the diagonal through its smallest global
    node index, so neighbouring wedges agree.

    Parameters
    ----------
    prisms : (P, 6) int array
        Wedges, vertices 0, 1, 2 one triangle and 3, 4, 5 the other (i joined to i + 3).
    nodes : (N, 3) array, optional
        Node positions; when given, tetrahedra are oriented to non-negative volume.

    Returns
    -------
    tets : (3P, 4) int64 array
        The tetrahedra.
    tet_prism : (3P,) int64 array
        The wedge each tetrahedron came from.

    Examples
    --------
    >>> tets, owner = prisms_to_tets(np.array([[0, 1, 2, 3, 4, 5]]))
    >>> tets.shape, owner.tolist()
    ((3, 4), [0, 0, 0])
    """
    w = np.asarray(prisms, dtype=np.int64).reshape(-1, 6)
    n = w.shape[0]
    if n == 0:
        return np.zeros((0, 4), np.int64), np.zeros(0, np.int64)
    rot = _WEDGE_ROT[np.argmin(w, axis=1)]  # (P, 6)
    r = np.take_along_axis(w, rot, axis=1)  # rotated wedge, r[:, 0] the smallest index
    cut15 = np.minimum(r[:, 1], r[:, 5]) < np.minimum(r[:, 2], r[:, 4])
    local = np.where(cut15[:, None, None], _TETS_15[None], _TETS_24[None])  # (P, 3, 4)
    tets = np.take_along_axis(r[:, None, :].repeat(3, axis=1), local, axis=2).reshape(-1, 4)
    tet_prism = np.repeat(np.arange(n), 3)
    if nodes is not None:
        neg = tet_volumes(nodes, tets) < 0
        tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    return tets, tet_prism


@dataclass(eq=False)
class Tetrahedra:
    """The tetrahedral mesh of a set of prisms, oriented and without degenerate elements.

    tets:        (T, 4) node indices, positive volume.
    tet_prism:   (T,) the prism each tetrahedron came from.
    volume:      (T,) volumes (mm³).
    n_inverted:  tetrahedra that were against the majority orientation (inverted prisms).
    n_dropped:   (near-)degenerate tetrahedra dropped (volume below 1e-9 of the median).
    """

    tets: np.ndarray
    tet_prism: np.ndarray
    volume: np.ndarray
    n_inverted: int
    n_dropped: int


def tetrahedra(nodes: np.ndarray, prisms: np.ndarray) -> Tetrahedra:
    """The conforming tetrahedral mesh of ``prisms`` used by every elastic solver.

    Parameters
    ----------
    nodes : (N, 3) array
        Rest positions (mm).
    prisms : (P, 6) int array
        Wedges (see :func:`prisms_to_tets`).

    Returns
    -------
    Tetrahedra
        Tetrahedra oriented to positive volume, degenerate ones dropped, with counts.

    Raises
    ------
    SolverError
        If no non-degenerate tetrahedron is left.
    """
    tets, tet_prism = prisms_to_tets(prisms)
    vol = tet_volumes(nodes, tets)
    n_neg = int(np.count_nonzero(vol < 0))
    n_inverted = min(n_neg, vol.size - n_neg)  # against the majority: from inverted prisms
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    vol = np.abs(vol)
    med = float(np.median(vol)) if vol.size else 0.0
    keep = vol > 1e-9 * med
    if not keep.any():
        raise SolverError("elastic: the model has no non-degenerate tetrahedra")
    return Tetrahedra(tets[keep], tet_prism[keep], vol[keep], n_inverted, int((~keep).sum()))


def _stiffness_form():
    from skfem import BilinearForm
    from skfem.helpers import ddot, sym_grad, trace

    @BilinearForm
    def stiffness(u, v, w):
        eu, ev = sym_grad(u), sym_grad(v)
        return 2.0 * w["mu"] * ddot(eu, ev) + w["lam"] * trace(eu) * trace(ev)

    return stiffness


def vector_basis(nodes: np.ndarray, tets: np.ndarray):
    """The scikit-fem P1 vector basis on a tetrahedral mesh (one quadrature point).

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tets : (T, 4) int array
        Positively oriented tetrahedra.

    Returns
    -------
    skfem.Basis
        Degrees of freedom interleaved per node: node ``i`` has dofs ``3i, 3i+1, 3i+2``.
    """
    from skfem import Basis, ElementTetP1, ElementVector, MeshTet

    mesh = MeshTet(np.asarray(nodes, dtype=np.float64).T.copy(), np.asarray(tets).T.copy())
    return Basis(mesh, ElementVector(ElementTetP1()), intorder=1)


def linear_stiffness(basis, lam: np.ndarray, mu: np.ndarray):
    """Small-strain stiffness matrix ``K`` (3N, 3N) of isotropic linear elasticity.

    Parameters
    ----------
    basis : skfem.Basis
        From :func:`vector_basis`.
    lam, mu : (T,) or (T, Q) arrays
        Lamé parameters per element (or per element and quadrature point), e.g. kPa.

    Returns
    -------
    scipy.sparse.csr_matrix
        Symmetric positive semi-definite stiffness (``u · K u`` is twice the strain
        energy; unit of ``lam`` times mm).
    """
    nqp = basis.X.shape[1]
    lam = np.asarray(lam, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    if lam.ndim == 1:
        lam = np.repeat(lam[:, None], nqp, axis=1)
        mu = np.repeat(mu[:, None], nqp, axis=1)
    coo = _stiffness_form().coo_data(basis, lam=lam, mu=mu)
    fast = _node_block_csr(coo.tolocal(), basis.element_dofs, basis.N)
    return fast if fast is not None else coo.tocsr()


def _node_block_csr(local: np.ndarray, element_dofs: np.ndarray, ndofs: int):
    """The global CSR matrix of element matrices ``local`` (T, 3k, 3k) whose dofs are
    interleaved per node (``element_dofs[3 a + c] == 3 node_a + c``), summed by 3 x 3
    node blocks: the node pairs (``k^2`` per element, not ``9 k^2`` dof pairs) are
    numbered once (one sort) and each block entry is a weighted count, so the duplicates
    are summed without scipy's COO conversion of every entry (0.38 s of the phantom's
    0.64 s elastic set-up). None when the dofs are not interleaved that way (the caller
    then sums the COO data)."""
    from scipy.sparse import bsr_matrix

    nl = element_dofs.shape[0]
    if nl % 3 or ndofs % 3 or local.shape[1:] != (nl, nl):
        return None
    k = nl // 3
    nodes = element_dofs[0::3] // 3  # (k, T)
    if not np.array_equal(element_dofs, 3 * np.repeat(nodes, 3, axis=0) + np.tile(np.arange(3), k)[:, None]):
        return None
    n = ndofs // 3
    nt = local.shape[0]
    key = (np.repeat(nodes, k, axis=0).astype(np.int64) * n + np.tile(nodes, (k, 1))).ravel()  # (k * k * T,)
    pairs, where = np.unique(key, return_inverse=True)
    blk = local.reshape(nt, k, 3, k, 3).transpose(1, 3, 0, 2, 4).reshape(k * k * nt, 3, 3)
    vals = np.empty((pairs.size, 3, 3))
    for ci in range(3):
        for cj in range(3):
            vals[:, ci, cj] = np.bincount(where.ravel(), weights=blk[:, ci, cj], minlength=pairs.size)
    rows = pairs // n
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return bsr_matrix((vals, pairs % n, indptr), shape=(ndofs, ndofs)).tocsr()


def check_element(element: str | None) -> str:
    """The element's name, ``DEFAULT_ELEMENT`` for None.

    Parameters
    ----------
    element : str or None
        One of :data:`ELEMENTS` (module notes, "Elements"), or None.

    Returns
    -------
    str

    Raises
    ------
    SolverError
        For an unknown name.

    Examples
    --------
    >>> check_element(None) == DEFAULT_ELEMENT, check_element("bbar")
    (True, 'bbar')
    """
    name = DEFAULT_ELEMENT if element is None else str(element)
    if name not in ELEMENTS:
        raise SolverError(f"elastic: unknown element {name!r} (one of {', '.join(ELEMENTS)})")
    return name


def tet_gradients(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Gradients of the four linear (barycentric) shape functions of each tetrahedron.

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tets : (T, 4) int array
        Non-degenerate tetrahedra.

    Returns
    -------
    (T, 4, 3) numpy.ndarray
        ``g[t, a]`` the gradient (1/mm) of the shape function of vertex ``a`` in ``t``;
        the four sum to zero.

    Examples
    --------
    >>> g = tet_gradients(np.eye(4, 3)[[3, 0, 1, 2]], np.array([[0, 1, 2, 3]]))
    >>> g[0].tolist()
    [[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    x = np.asarray(nodes, dtype=np.float64)[np.asarray(tets)]  # (T, 4, 3)
    inv = np.linalg.inv(x[:, 1:] - x[:, :1])  # rows: edge vectors; column i: grad of vertex i + 1
    g = np.empty_like(x)
    g[:, 1:] = inv.transpose(0, 2, 1)
    g[:, 0] = -g[:, 1:].sum(axis=1)
    return g


def _volume_gradients(nodes: np.ndarray, tets: np.ndarray, volume: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(tets as int64, (T, 4, 3) ``V_t grad N_ta``): the integrated shape-function gradients."""
    tets = np.asarray(tets, dtype=np.int64)
    vol = tet_volumes(nodes, tets) if volume is None else np.asarray(volume, dtype=np.float64)
    return tets, tet_gradients(nodes, tets) * vol[:, None, None]


def strain_operators(nodes: np.ndarray, tets: np.ndarray, volume: np.ndarray | None = None) -> list:
    """The integrated small strain of each tetrahedron as six sparse operators on the dofs.

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tets : (T, 4) int array
        Positively oriented, non-degenerate tetrahedra.
    volume : (T,) array, optional
        Their volumes (mm³); computed when None.

    Returns
    -------
    list of scipy.sparse.csr_matrix
        Six (T, 3N) operators, ``V_t ε_xx, V_t ε_yy, V_t ε_zz, V_t ε_xy, V_t ε_yz, V_t ε_zx``
        over each tetrahedron (tensor shear components, ``ε_xy = (∂_x u_y + ∂_y u_x) / 2``).

    Examples
    --------
    >>> p = np.eye(4, 3)[[3, 0, 1, 2]]
    >>> ops = strain_operators(p, np.array([[0, 1, 2, 3]]))
    >>> u = (p @ np.array([[0.0, 0.02, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.01]]).T).ravel()  # u_x = 0.02 y, u_z = 0.01 z
    >>> [round(float((e @ u)[0] * 6), 12) for e in ops]
    [0.0, 0.0, 0.01, 0.01, 0.0, 0.0]
    """
    from scipy.sparse import csr_matrix

    tets, g = _volume_gradients(nodes, tets, volume)
    nt = tets.shape[0]
    n = 3 * np.asarray(nodes).shape[0]
    ops = []
    for i in range(3):  # normal strains: d_i u_i
        ops.append(csr_matrix((g[:, :, i].ravel(), (3 * tets + i).ravel(), np.arange(0, 4 * nt + 1, 4)), shape=(nt, n)))
    for i, j in ((0, 1), (1, 2), (2, 0)):  # (d_i u_j + d_j u_i) / 2
        cols = np.stack([3 * tets + j, 3 * tets + i], axis=2).reshape(nt, 8)
        vals = 0.5 * np.stack([g[:, :, i], g[:, :, j]], axis=2).reshape(nt, 8)
        ops.append(csr_matrix((vals.ravel(), cols.ravel(), np.arange(0, 8 * nt + 1, 8)), shape=(nt, n)))
    return ops


def divergence_operator(nodes: np.ndarray, tets: np.ndarray, volume: np.ndarray | None = None):
    """The integrated divergence of each tetrahedron as a sparse operator on the dofs.

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tets : (T, 4) int array
        Positively oriented, non-degenerate tetrahedra.
    volume : (T,) array, optional
        Their volumes (mm³); computed when None.

    Returns
    -------
    scipy.sparse.csr_matrix
        (T, 3N): row ``t`` times the interleaved displacement vector is
        ``V_t div u`` over tetrahedron ``t`` (mm³, displacements in mm).

    Examples
    --------
    A uniform dilatation ``u = 0.01 x`` has ``div u = 0.03`` everywhere:

    >>> p = np.eye(4, 3)[[3, 0, 1, 2]]
    >>> d = divergence_operator(p, np.array([[0, 1, 2, 3]]))
    >>> round(float((d @ (0.01 * p).ravel())[0]), 12)
    0.005
    """
    from scipy.sparse import csr_matrix

    tets, g = _volume_gradients(nodes, tets, volume)
    nt = tets.shape[0]
    cols = (3 * tets[:, :, None] + np.arange(3)).reshape(nt, 12)
    indptr = np.arange(0, 12 * nt + 1, 12)
    n = 3 * np.asarray(nodes).shape[0]
    return csr_matrix((g.reshape(nt, 12).ravel(), cols.ravel(), indptr), shape=(nt, n))


#: Smoothing domains: how many a tetrahedron belongs to, and its local vertex sets.
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
_TET_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])


def smoothing_groups(tets: np.ndarray, tet_prism: np.ndarray, n_nodes: int, kind: str):
    """Tetrahedra into the domains over which an element averages a strain, with weights.

    Parameters
    ----------
    tets : (T, 4) int array
        The tetrahedra.
    tet_prism : (T,) int array
        The prism each came from.
    n_nodes : int
        N, the mesh's node count.
    kind : str
        ``"tet"``: each tetrahedron its own domain (nothing averaged); ``"prism"``: one
        domain per prism, each of its tetrahedra weight 1; ``"node"``: one per node, each
        tetrahedron a quarter in the domain of each of its vertices; ``"edge"``: one per
        edge, each tetrahedron a sixth in the domain of each of its edges; ``"face"``: one
        per triangle, each tetrahedron a quarter in the domain of each of its faces.

    Returns
    -------
    scipy.sparse.csr_matrix
        (G, T) weights, domains without a tetrahedron left out; every column sums to 1.
        The domain's volume is the weights times the tetrahedra's volumes.
    """
    from scipy.sparse import csr_matrix

    tets = np.asarray(tets, dtype=np.int64)
    nt = tets.shape[0]
    ids = np.arange(nt)
    if kind == "tet":
        rows, cols, w = ids, ids, np.ones(nt)
    elif kind == "prism":
        rows, cols, w = np.asarray(tet_prism, dtype=np.int64), ids, np.ones(nt)
    elif kind == "node":
        rows, cols, w = tets.ravel(), np.repeat(ids, 4), np.full(4 * nt, 0.25)
    elif kind in ("edge", "face"):
        local = _TET_EDGES if kind == "edge" else _TET_FACES
        parts = np.sort(tets[:, local], axis=2).reshape(nt * local.shape[0], -1)
        # one integer key per edge / triangle, in the lexicographic order of its sorted nodes
        # (np.unique over rows, axis=0, sorts the rows as structured values: 5-10x slower)
        if float(max(n_nodes, 1)) ** parts.shape[1] < 2.0**62:
            key = parts[:, 0]
            for c in range(1, parts.shape[1]):
                key = key * np.int64(max(n_nodes, 1)) + parts[:, c]
            _, rows = np.unique(key, return_inverse=True)
        else:  # a key would overflow int64 (over 2 million nodes for faces): the rows themselves
            _, rows = np.unique(parts, axis=0, return_inverse=True)
        cols, w = np.repeat(ids, local.shape[0]), np.full(parts.shape[0], 1.0 / local.shape[0])
    else:
        raise SolverError(f"elastic: unknown smoothing domain {kind!r}")
    rows = np.asarray(rows).reshape(-1)
    a = csr_matrix((w, (rows, cols)), shape=(int(rows.max(initial=-1)) + 1, nt))
    return a[np.flatnonzero(np.diff(a.indptr) > 0)]


#: Per element: the domains its deviatoric and its volumetric strain are averaged over.
_ELEMENT_DOMAINS = {"p1": ("tet", "tet"), "bbar": ("tet", "prism"), "anp": ("tet", "node"),
                    "esnp": ("edge", "node"), "esbbar": ("edge", "prism"), "fsbbar": ("face", "prism")}


def element_stiffness(nodes: np.ndarray, tetra: Tetrahedra, lam: np.ndarray, mu: np.ndarray,
                      element: str | None = None):
    """The stiffness ``K`` (3N, 3N) of an element on the tetrahedra (module notes, "Elements").

    Parameters
    ----------
    nodes : (N, 3) array
        Node positions (mm).
    tetra : Tetrahedra
        From :func:`tetrahedra` (their prisms are the per-prism domains).
    lam, mu : (T,) arrays
        Lamé parameters per tetrahedron (e.g. kPa).
    element : str or None
        One of :data:`ELEMENTS`; None: :data:`DEFAULT_ELEMENT`.

    Returns
    -------
    scipy.sparse.csr_matrix
        Symmetric positive semi-definite; ``u · K u`` is twice the strain energy. For
        ``"p1"`` exactly :func:`linear_stiffness`'s matrix.

    Examples
    --------
    Rigid motions cost nothing (one prism, each element):

    >>> p = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [2, 0, 1]])
    >>> t = tetrahedra(p, np.array([[0, 1, 2, 3, 4, 5]]))
    >>> rot = (p @ np.array([[0., -1, 0], [1, 0, 0], [0, 0, 0]]).T).ravel()  # infinitesimal rotation
    >>> all(abs(element_stiffness(p, t, np.full(3, 9.), np.ones(3), e) @ rot).max() < 1e-12 for e in ELEMENTS)
    True
    """
    from scipy.sparse import csr_matrix

    from .elastic_kernels import smoothed_stiffness

    name = check_element(element)
    lam = np.asarray(lam, dtype=np.float64).reshape(-1)
    mu = np.asarray(mu, dtype=np.float64).reshape(-1)
    dev_kind, vol_kind = _ELEMENT_DOMAINS[name]
    if name == "p1":
        return linear_stiffness(vector_basis(nodes, tetra.tets), lam, mu)
    n = np.asarray(nodes).shape[0]
    vol = np.asarray(tetra.volume, dtype=np.float64)
    tets, grads = _volume_gradients(nodes, tetra.tets, vol)  # (T, 4, 3) V_t grad N_ta
    # c_D of each domain (module notes, and craniosim.elastic_kernels): 2 mu_D / V_D for the
    # deviatoric ones, kappa_D / V_D for the volumetric (kappa = lam + 2 mu / 3), with the
    # volume-weighted moduli of the domain; the kernel sums c_D Q_D straight into CSR arrays
    dev = smoothing_groups(tets, tetra.tet_prism, n, dev_kind)
    v_dev = dev @ vol
    c_dev = 2.0 * (dev @ (mu * vol)) / v_dev / v_dev
    volu = smoothing_groups(tets, tetra.tet_prism, n, vol_kind)
    v_vol = volu @ vol
    c_vol = (volu @ ((lam + 2.0 * mu / 3.0) * vol)) / v_vol / v_vol
    indptr, indices, data = smoothed_stiffness(
        tets, grads, np.concatenate([dev.indptr[:-1], dev.indptr[-1] + volu.indptr]),
        np.concatenate([dev.indices, volu.indices]), np.concatenate([dev.data, volu.data]),
        np.concatenate([c_dev, c_vol]), np.repeat([0, 1], [c_dev.size, c_vol.size]), n)
    k = csr_matrix((data, indices, indptr), shape=(3 * n, 3 * n))
    k.eliminate_zeros()  # entries that cancel exactly (axis-aligned tetrahedra), as the sparse products drop them
    k.has_sorted_indices = True
    return k


def stiffness_by_products(nodes: np.ndarray, tetra: Tetrahedra, lam: np.ndarray, mu: np.ndarray,
                          element: str | None = None):
    """:func:`element_stiffness` of a smoothed element by scipy's sparse products, the reference
    for its compiled kernel (and the assembly before it, 5-10x slower).

    The six integrated strains and the divergence of every deviatoric domain are stacked into
    ``H``, ``K_dev = Hᵀ W H`` with the weights ``2 mu_D / V_D`` (twice that on the shear rows,
    ``-1/3`` of it on the divergence row: ``eps : eps - tr(eps)^2 / 3``), and the volumetric
    part ``Gᵀ diag(kappa_D / V_D) G`` with ``G`` the domains' integrated divergence.

    Parameters
    ----------
    nodes, tetra, lam, mu, element :
        As in :func:`element_stiffness` (``"p1"`` is P1 by the same products, every
        tetrahedron its own domain).

    Returns
    -------
    scipy.sparse.csr_matrix

    Examples
    --------
    >>> p = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [2, 0, 1]])
    >>> t = tetrahedra(p, np.array([[0, 1, 2, 3, 4, 5]]))
    >>> k, ref = element_stiffness(p, t, np.full(3, 9.), np.ones(3)), stiffness_by_products(p, t, np.full(3, 9.), np.ones(3))
    >>> bool(abs(k - ref).max() <= 1e-12 * abs(ref).max())
    True
    """
    from scipy.sparse import diags, vstack

    dev_kind, vol_kind = _ELEMENT_DOMAINS[check_element(element)]
    lam = np.asarray(lam, dtype=np.float64).reshape(-1)
    mu = np.asarray(mu, dtype=np.float64).reshape(-1)
    n, vol = np.asarray(nodes).shape[0], tetra.volume
    div = divergence_operator(nodes, tetra.tets, vol)
    a = smoothing_groups(tetra.tets, tetra.tet_prism, n, dev_kind)
    v_g = a @ vol
    w = (a @ (mu * vol)) / v_g / v_g * 2.0
    h = vstack([(a @ op) for op in strain_operators(nodes, tetra.tets, vol) + [div]], format="csr")
    k_dev = h.T @ diags(np.concatenate([w, w, w, 2.0 * w, 2.0 * w, 2.0 * w, -w / 3.0])) @ h
    a = smoothing_groups(tetra.tets, tetra.tet_prism, n, vol_kind)
    v_g = a @ vol
    g = (a @ div).tocsr()
    k = (k_dev + g.T @ diags((a @ ((lam + 2.0 * mu / 3.0) * vol)) / v_g / v_g) @ g).tocsr()
    k.sort_indices()
    return k


def sliding_frames(normals) -> np.ndarray:
    """Orthonormal frames ``(n, t1, t2)`` (rows) for nodes sliding on surfaces with ``normals``.

    Parameters
    ----------
    normals : (S, 3) array_like
        Surface normals (any length > 0).

    Returns
    -------
    numpy.ndarray
        (S, 3, 3): row 0 the unit normal, rows 1 and 2 two unit tangents; each frame is a
        rotation (determinant +1).

    Raises
    ------
    SolverError
        For a normal of zero length or not finite.

    Examples
    --------
    >>> f = sliding_frames([[0.0, 0.0, 2.0]])
    >>> f[0, 0].tolist(), bool(np.allclose(f[0] @ f[0].T, np.eye(3))), round(float(np.linalg.det(f[0])), 6)
    ([0.0, 0.0, 1.0], True, 1.0)
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    length = np.linalg.norm(n, axis=1)
    if not np.all(np.isfinite(length)) or np.any(length <= 1e-12):
        raise SolverError("elastic: a sliding node's normal has zero length or is not finite")
    n = n / length[:, None]
    axis = np.where((np.abs(n[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    t1 = np.cross(n, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([n, t1, t2], axis=1)


def _factorise_free(k_ff):
    """SuperLU factors of the free block ``K_ff`` (symmetric mode, minimum-degree order on
    ``K + K^T``); a singular block (a free part attached to nothing) is a SolverError."""
    from scipy.sparse.linalg import splu

    try:
        return splu(k_ff.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True})
    except RuntimeError as exc:
        raise SolverError(f"elastic: the stiffness is singular for this boundary ({exc}); "
                          "is a piece of tissue attached to no prescribed node?") from None


def check_boundary(n_nodes: int, driven, targets, constrained, solver: str = "FEM") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated Dirichlet data for a solve on ``n_nodes`` nodes.

    Parameters
    ----------
    n_nodes : int
        Number of nodes.
    driven : (K,) int array_like
        Nodes moved to ``targets``.
    targets : (K, 3) array_like
        Target positions (mm).
    constrained : (C,) int array_like
        Nodes held at rest.
    solver : str
        Name used in error messages.

    Returns
    -------
    driven, targets, constrained : numpy.ndarray
        As int64 / float64 arrays.

    Raises
    ------
    SolverError
        On a count mismatch, an index out of range or a non-finite target.
    """
    driven = np.asarray(driven, dtype=np.int64).reshape(-1)
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    constrained = np.asarray(constrained, dtype=np.int64).reshape(-1)
    if targets.shape[0] != driven.shape[0]:
        raise SolverError(f"{solver}: {driven.shape[0]} driven nodes but {targets.shape[0]} targets")
    for name, idx in (("driven", driven), ("constrained", constrained)):
        if idx.size and (idx.min() < 0 or idx.max() >= n_nodes):
            raise SolverError(f"{solver}: {name} node index out of range 0..{n_nodes - 1}")
    if not np.all(np.isfinite(targets)):
        raise SolverError(f"{solver}: targets contain NaN or infinity")
    return driven, targets, constrained


def model_materials(model) -> tuple[np.ndarray, np.ndarray]:
    """Per-layer elastic constants of a tissue model.

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model.

    Returns
    -------
    youngs_kpa, poisson : (L - 1,) numpy.ndarray
        Young's modulus (kPa) and Poisson ratio of each tissue layer, outermost first.
    """
    e = np.array([l.material.youngs_kpa for l in model.layers], dtype=np.float64)
    nu = np.array([l.material.poisson for l in model.layers], dtype=np.float64)
    return e, nu


def check_materials(e_layer, nu_layer, prism_layer: np.ndarray, solver: str = "FEM") -> tuple[np.ndarray, np.ndarray]:
    """Validated per-layer ``(E, ν)`` arrays covering every layer used by ``prism_layer``.

    Raises
    ------
    SolverError
        If a layer has no constants, or E <= 0, or ν outside (-1, 0.5).

    Parameters
    ----------
    e_layer : array_like
        Young's modulus per layer (the model's unit, e.g. kPa).
    nu_layer : array_like
        Poisson ratio per layer.
    prism_layer : numpy.ndarray
        (P,) layer index of each prism.
    solver : str, optional
        Name of the solver, for the message.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The E and ν arrays (float64, at least 1-D).
    """
    e = np.atleast_1d(np.asarray(e_layer, dtype=np.float64))
    nu = np.atleast_1d(np.asarray(nu_layer, dtype=np.float64))
    if prism_layer.size and prism_layer.max() >= min(e.size, nu.size):
        raise SolverError(f"{solver}: a prism's layer has no Young's modulus / Poisson ratio")
    if np.any(e <= 0) or np.any(nu <= -1.0) or np.any(nu >= 0.5):
        raise SolverError(f"{solver}: need E > 0 and -1 < Poisson ratio < 0.5 for every layer")
    return e, nu


# ---------------------------------------------------------------------------------------
# The tissue: lips and outer boundary


def lip_crack(model, *, split_lips: bool | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Prisms with the mouth slit cracked open by ghost nodes (rule in the module notes).

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model (its ``prisms`` over ``N = L V`` nodes).
    split_lips : bool or None
        True: crack the slit; False: keep the lips welded; None: as the model's springs
        (split when ``model.info["lip_split_springs"] > 0``).

    Returns
    -------
    prisms : (P, 6) int64 array
        The model's prisms, minority vertices of spanning prisms replaced by ghosts.
    ghost_of : (G,) int64 array
        Node ``N + i`` is a ghost copy of model node ``ghost_of[i]``.
    info : dict
        ``lip_crack_prisms`` (spanning prisms, all layers), ``lip_ghost_vertices``
        (region vertices with a ghost).
    """
    prisms = np.asarray(model.prisms, dtype=np.int64)
    none = (prisms.copy(), np.zeros(0, dtype=np.int64), {"lip_crack_prisms": 0, "lip_ghost_vertices": 0})
    if split_lips is None:
        split_lips = int(model.info.get("lip_split_springs", 0)) > 0
    if not split_lips or prisms.size == 0:
        return none
    from .tissue import Mouth, torn_triangles  # here: the CLI names the elements without the tissue module

    v = model.n_region
    n = model.nodes.shape[0]
    skin = np.asarray(model.nodes[:v], dtype=np.float64)
    mouth = Mouth.from_dict(model.info.get("mouth"))  # the slit the MSC springs were cut along
    rv = prisms[:, :3] % v  # region vertices of each prism's outer triangle
    span = torn_triangles(skin, model.region_faces, model.landmarks, v, mouth=mouth, triangles=rv)
    if not span.any():
        return none
    above = skin[:, 2] > model.landmarks.lip_z
    up = above[rv]  # (P, 3)
    side = up.sum(axis=1) >= 2  # the majority side of each prism
    foreign = span[:, None] & (up != side[:, None])  # (P, 3) minority vertex of a spanning prism
    home = np.bincount(rv[~foreign], minlength=v)  # prisms where a vertex is on its own side
    ghosted = np.zeros(v, dtype=bool)
    ghosted[rv[foreign]] = True
    ghosted &= home > 0
    foreign &= ghosted[rv]
    gv = np.flatnonzero(ghosted)
    slot = np.full(v, -1, dtype=np.int64)
    slot[gv] = np.arange(gv.size)
    nl = model.n_node_layers
    out = prisms.copy()
    for k in range(3):  # the outer (k) and inner (k + 3) corner of each ray of the triangle
        rows = np.flatnonzero(foreign[:, k])
        for c in (k, k + 3):
            node = out[rows, c]
            out[rows, c] = n + (node // v) * gv.size + slot[node % v]
    ghost_of = (np.arange(nl)[:, None] * v + gv[None, :]).reshape(-1)
    info = {"lip_crack_prisms": int(span.sum()), "lip_ghost_vertices": int(gv.size)}
    return out, ghost_of, info


@dataclass(eq=False)
class TissueMesh:
    """The elastic solvers' view of a tissue model: the same nodes plus the lip ghosts.

    nodes:        (N + G, 3) rest positions: the model's N nodes, then the G ghosts.
    prisms:       (P, 6) the model's prisms over these nodes (see :func:`lip_crack`).
    prism_layer:  (P,) tissue layer of each prism.
    n_model:      N, the model's node count.
    ghost_of:     (G,) model node each ghost copies.
    n_region, n_node_layers: V and L of the model.
    youngs_kpa, poisson: (L - 1,) per-layer elastic constants.
    info:         counts (lip crack).
    """

    nodes: np.ndarray
    prisms: np.ndarray
    prism_layer: np.ndarray
    n_model: int
    ghost_of: np.ndarray
    n_region: int
    n_node_layers: int
    youngs_kpa: np.ndarray
    poisson: np.ndarray
    info: dict = field(default_factory=dict)

    def boundary(self, driven, targets, constrained, solver: str = "elastic") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dirichlet data on the mesh's nodes from the model's.

        Parameters
        ----------
        driven, targets, constrained :
            As in :func:`check_boundary`, over the model's N nodes.
        solver : str
            Name used in error messages.

        Returns
        -------
        driven, targets, constrained : numpy.ndarray
            Ghosts above the bone layer are prescribed like their originals (a held
            side wall holds both sides); a ghost on the bone layer is free: it is the
            bone corner of a prism given to the *other* lip, which has no bone of its own
            jaw there (the original sits on the opposite jaw), so the crack leaves each
            lip attached to its own jaw only, as the cut springs do in MSC.
        """
        driven, targets, constrained = check_boundary(self.n_model, driven, targets, constrained, solver)
        n = self.n_model
        if self.ghost_of.size:
            ghost = n + np.arange(self.ghost_of.size)
            above_bone = self.ghost_of < (self.n_node_layers - 1) * self.n_region
            where = np.full(n, -1, dtype=np.int64)
            where[driven] = np.arange(driven.size)
            gd = where[self.ghost_of]
            dm = (gd >= 0) & above_bone
            driven = np.concatenate([driven, ghost[dm]])
            targets = np.concatenate([targets, targets[gd[dm]]])
            is_c = np.zeros(n, dtype=bool)
            is_c[constrained] = True
            constrained = np.concatenate([constrained, ghost[(gd < 0) & above_bone & is_c[self.ghost_of]]])
        return driven, targets, constrained


def tissue_mesh(model, *, split_lips: bool | None = None) -> TissueMesh:
    """The tissue of ``model`` as the elastic solvers see it (same for FEM and elastic).

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model.
    split_lips : bool or None
        Crack the mouth slit (see :func:`lip_crack`); None follows the model.

    Returns
    -------
    TissueMesh
    """
    prisms, ghost_of, info = lip_crack(model, split_lips=split_lips)
    p = np.asarray(model.nodes, dtype=np.float64)
    if not np.all(np.isfinite(p)):
        raise SolverError("elastic: node positions contain NaN or infinity")
    nodes = np.concatenate([p, p[ghost_of]]) if ghost_of.size else p.copy()
    e, nu = model_materials(model)
    return TissueMesh(nodes, prisms, np.asarray(model.prism_layer, dtype=np.int64), int(p.shape[0]), ghost_of,
                      model.n_region, model.n_node_layers, e, nu, dict(info))


# ---------------------------------------------------------------------------------------
# The engine


@dataclass(eq=False)
class Factorisation:
    """``K_ff`` factorised for one boundary pattern, with the coupling block ``K_fc``.

    prescribed: (C,) sorted mesh node indices with prescribed displacement.
    free:       (F,) the other mesh nodes.
    time_s:     wall time of the factorisation (extraction of the blocks included).
    nnz_factor: non-zeros of the L and U factors.
    """

    prescribed: np.ndarray
    free: np.ndarray
    lu: object
    k_fc: object
    time_s: float
    nnz_factor: int

    def displacement(self, u_prescribed: np.ndarray) -> np.ndarray:
        """Free nodes' displacements (F, 3) for the prescribed nodes' ``u_prescribed`` (C, 3), mm.

        Parameters
        ----------
        u_prescribed : numpy.ndarray
            (C, 3) displacements of the prescribed nodes, mm.

        Returns
        -------
        numpy.ndarray
            (F, 3) displacements of the free nodes, mm.
        """
        rhs = -(self.k_fc @ np.ascontiguousarray(u_prescribed, dtype=np.float64).reshape(-1))
        return self.lu.solve(rhs).reshape(-1, 3)


@dataclass
class ElasticResult:
    """Result of an elastic solve.

    positions:  (N, 3) deformed positions of the model's nodes (mm).
    ghosts:     (G, 3) deformed positions of the lip ghosts (``TissueMesh.ghost_of``).
    time_s:     wall time of this solve (factorisation included when it was not cached).
    factorised: True when this solve had to factorise (a new boundary pattern).
    info:       timings and counts.
    """

    positions: np.ndarray
    ghosts: np.ndarray
    time_s: float
    factorised: bool
    info: dict = field(default_factory=dict)


class ElasticEngine:
    """Linear elasticity of a tissue model, factorised once per boundary pattern.

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model (materials from its layers).
    split_lips : bool or None
        Crack the mouth slit (:func:`lip_crack`); None follows the model.
    cache_size : int
        Factorisations kept (least recently used dropped first).
    stiffness_scale : numpy.ndarray, optional
        (P,) factor on each prism's Young's modulus (its layer's Poisson ratio kept), for
        tissue stiffer or softer than its layer in part of the model (a candidate: the
        nasal cartilage, ``benchmarks/midface_candidates.py``); None: every prism its
        layer's material. The FEM reference gets the same tissue from a layer table with
        one row per distinct (layer, factor).
    element : str or None
        One of :data:`ELEMENTS` (module notes, "Elements": ``"p1"`` linear tetrahedra,
        ``"bbar"`` mean dilatation per prism, ``"anp"`` average nodal pressure,
        ``"esbbar"`` edge-smoothed deviatoric with the prism's mean dilatation, ``"esnp"``,
        ``"fsbbar"``); None: :data:`DEFAULT_ELEMENT` (``"esbbar"``). The FEM reference
        takes the same ``element``.

    Notes
    -----
    Construction assembles ``K`` (CPU, at the 11 862 tetrahedra of the vhf model: 0.06 s
    with ``"esbbar"``, 0.12 s with ``"p1"``); the first solve with a new set of prescribed
    nodes factorises (the setback: 0.11 s with ``"esbbar"``, 1.8 M non-zeros in the
    factors; 0.04 s, 0.7 M with ``"p1"``); later ones are a back-substitution (about 2.5
    ms, 1.5 ms with ``"p1"``).
    """

    def __init__(self, model, *, split_lips: bool | None = None, cache_size: int = 8,
                 stiffness_scale: np.ndarray | None = None, element: str | None = None) -> None:
        t0 = time.perf_counter()
        self.element = check_element(element)
        self.mesh = tissue_mesh(model, split_lips=split_lips)
        m = self.mesh
        e, nu = check_materials(m.youngs_kpa, m.poisson, m.prism_layer, "elastic")
        self.tets = tetrahedra(m.nodes, m.prisms)
        lam, mu = lame(e, nu)
        layer = m.prism_layer[self.tets.tet_prism]
        lam_t, mu_t = lam[layer], mu[layer]
        if stiffness_scale is not None:
            scale = np.asarray(stiffness_scale, dtype=np.float64).reshape(-1)
            if scale.size != m.prisms.shape[0] or not (np.isfinite(scale).all() and (scale > 0).all()):
                raise ModelError(f"elastic: stiffness_scale needs {m.prisms.shape[0]} positive finite factors "
                                 f"(one per prism), got {scale.size}")
            lam_t, mu_t = lam_t * scale[self.tets.tet_prism], mu_t * scale[self.tets.tet_prism]
        t1 = time.perf_counter()
        self.k = element_stiffness(m.nodes, self.tets, lam_t, mu_t, self.element)
        used = np.zeros(m.nodes.shape[0], dtype=bool)
        used[self.tets.tets.ravel()] = True
        self.orphans = np.flatnonzero(~used)
        self.cache_size = int(cache_size)
        self.n_factorisations = 0
        self._cache: OrderedDict[bytes, Factorisation] = OrderedDict()
        self.info = dict(m.info, element=self.element, n_tets=int(self.tets.tets.shape[0]), n_tets_dropped=self.tets.n_dropped,
                         n_tets_inverted=self.tets.n_inverted, n_orphan_nodes=int(self.orphans.size),
                         mesh_s=t1 - t0, assemble_s=time.perf_counter() - t1)

    @property
    def n_nodes(self) -> int:
        """N, the model's node count."""
        return self.mesh.n_model

    def prepare(self, prescribed: np.ndarray) -> Factorisation:
        """The factorisation for a set of prescribed mesh nodes (cached).

        Parameters
        ----------
        prescribed : (C,) int array
            Mesh node indices with a prescribed displacement (nodes in no tetrahedron are
            added).

        Returns
        -------
        Factorisation
        """
        pres = np.union1d(np.asarray(prescribed, dtype=np.int64), self.orphans)
        if pres.size == 0:
            raise SolverError("elastic: no prescribed node holds the tissue (no bone in the boundary conditions)")
        key = pres.tobytes()
        fac = self._cache.get(key)
        if fac is not None:
            self._cache.move_to_end(key)
            return fac
        fac = self._factorise(pres)
        self._cache[key] = fac
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return fac

    def _factorise(self, pres: np.ndarray) -> Factorisation:
        t0 = time.perf_counter()
        n = self.mesh.nodes.shape[0]
        mask = np.zeros(n, dtype=bool)
        mask[pres] = True
        free = np.flatnonzero(~mask)
        if free.size == 0:
            lu, k_fc, nnz = None, None, 0
        else:
            fd = (3 * free[:, None] + np.arange(3)).ravel()
            cd = (3 * pres[:, None] + np.arange(3)).ravel()
            rows = self.k[fd]
            lu = _factorise_free(rows[:, fd])
            k_fc = rows[:, cd].tocsr()
            nnz = int(lu.L.nnz + lu.U.nnz)
        self.n_factorisations += 1
        return Factorisation(pres, free, lu, k_fc, time.perf_counter() - t0, nnz)

    def solve(self, driven, targets, constrained=()) -> ElasticResult:
        """Static equilibrium with ``driven`` nodes at ``targets`` and ``constrained`` at rest.

        Parameters
        ----------
        driven : (K,) int array_like
            Model nodes moved to ``targets``.
        targets : (K, 3) array_like
            Their positions (mm).
        constrained : (C,) int array_like
            Model nodes held at rest; every other node is free.

        Returns
        -------
        ElasticResult

        Raises
        ------
        SolverError
            On bad indices or targets, or a singular system.
        """
        t0 = time.perf_counter()
        m = self.mesh
        d, tg, c = m.boundary(driven, targets, constrained, "elastic")
        before = self.n_factorisations
        fac = self.prepare(np.union1d(d, c))
        cached = self.n_factorisations == before
        u = np.zeros((m.nodes.shape[0], 3))
        u[d] = tg - m.nodes[d]
        if fac.free.size:
            u[fac.free] = fac.displacement(u[fac.prescribed])
        pos = m.nodes + u
        if not np.all(np.isfinite(pos)):
            raise SolverError("elastic: the solve produced NaN or infinity")
        dt = time.perf_counter() - t0
        info = {"factorise_s": 0.0 if cached else fac.time_s, "solve_s": dt - (0.0 if cached else fac.time_s),
                "n_free_nodes": int(fac.free.size), "n_prescribed_nodes": int(fac.prescribed.size)}
        return ElasticResult(pos[: m.n_model], pos[m.n_model:], dt, not cached, info)

    def solve_sliding(self, driven, targets, constrained, nodes, normals, normal_mm) -> ElasticResult:
        """:meth:`solve` with some nodes sliding on a surface (module notes, "Sliding contact").

        Parameters
        ----------
        driven, targets, constrained :
            As in :meth:`solve` (model nodes; none of them may slide).
        nodes : (S,) int array_like
            Model nodes that slide: their displacement along ``normals`` is ``normal_mm``,
            the tangential components are free (zero tangential reaction).
        normals : (S, 3) array_like
            The surface normal at each sliding node.
        normal_mm : (S,) array_like
            Prescribed displacement along the (unit) normal (mm).

        Returns
        -------
        ElasticResult
            As :meth:`solve`; with no sliding node, exactly :meth:`solve`'s answer.

        Raises
        ------
        SolverError
            On bad indices, a sliding node that is also driven or constrained, a bad
            normal, or a singular system.

        Examples
        --------
        Every bone node of the phantom slides with the normal part of a 2 mm lateral
        translation: the whole tissue translates (zero strain is the unique equilibrium).

        >>> from craniosim.pipeline import phantom_model
        >>> m = phantom_model()
        >>> eng = ElasticEngine(m)
        >>> bone = m.bone_nodes
        >>> nrm = m.nodes[:m.n_region] - m.nodes[bone]
        >>> t = np.array([2.0, 0.0, 0.0])
        >>> res = eng.solve_sliding([], np.zeros((0, 3)), [], bone, nrm, (nrm / np.linalg.norm(nrm, axis=1)[:, None]) @ t)
        >>> bool(np.abs(res.positions - m.nodes - t).max() < 1e-6)
        True
        """
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        if nodes.size == 0:
            return self.solve(driven, targets, constrained)
        t0 = time.perf_counter()
        m = self.mesh
        n_all = m.nodes.shape[0]
        if nodes.min() < 0 or nodes.max() >= m.n_model or np.unique(nodes).size != nodes.size:
            raise SolverError("elastic: sliding nodes must be distinct model nodes")
        frames = sliding_frames(normals)
        g = np.asarray(normal_mm, dtype=np.float64).reshape(-1)
        if frames.shape[0] != nodes.size or g.size != nodes.size or not np.all(np.isfinite(g)):
            raise SolverError("elastic: sliding nodes, normals and normal moves must match and be finite")
        d, tg, c = m.boundary(driven, targets, constrained, "elastic")
        if np.isin(nodes, d).any() or np.isin(nodes, c).any():
            raise SolverError("elastic: a sliding node is also driven or constrained")
        # the turn T (old = T new): identity, the transposed frame at each sliding node
        dof = 3 * nodes[:, None] + np.arange(3)  # (S, 3)
        other = np.setdiff1d(np.arange(3 * n_all), dof.ravel())
        rows = np.concatenate([other, np.repeat(dof, 3, axis=1).ravel()])  # old dof b of node s
        cols = np.concatenate([other, np.tile(dof, (1, 3)).ravel()])  # new dof a of node s
        vals = np.concatenate([np.ones(other.size), frames.transpose(0, 2, 1).reshape(-1)])  # T[b, a] = Q[a, b]
        from scipy.sparse import csr_matrix

        turn = csr_matrix((vals, (rows, cols)), shape=(3 * n_all, 3 * n_all))
        pres_nodes = np.union1d(np.union1d(d, c), self.orphans)
        prescribed = np.zeros(3 * n_all, dtype=bool)
        prescribed[(3 * pres_nodes[:, None] + np.arange(3)).ravel()] = True
        prescribed[dof[:, 0]] = True
        u = np.zeros((n_all, 3))
        u[d] = tg - m.nodes[d]
        u = u.reshape(-1)
        u[dof[:, 0]] = g  # in the turned frame: dof 0 of a sliding node is its normal move
        free = np.flatnonzero(~prescribed)
        pres = np.flatnonzero(prescribed)
        if free.size:
            k = (turn.T @ self.k @ turn).tocsr()
            rows_f = k[free]
            lu = _factorise_free(rows_f[:, free])
            u[free] = lu.solve(-(rows_f[:, pres] @ u[pres]))
        pos = m.nodes + (turn @ u).reshape(-1, 3)
        if not np.all(np.isfinite(pos)):
            raise SolverError("elastic: the solve produced NaN or infinity")
        dt = time.perf_counter() - t0
        info = {"factorise_s": dt, "solve_s": 0.0, "n_free_nodes": int(n_all - pres_nodes.size),
                "n_prescribed_nodes": int(pres_nodes.size), "n_sliding_nodes": int(nodes.size)}
        return ElasticResult(pos[: m.n_model], pos[m.n_model:], dt, True, info)

    def contact_forces(self, result: ElasticResult, nodes) -> np.ndarray:
        """The force (N per mm of the moduli's kPa scale) the prescriptions exert on ``nodes``.

        Parameters
        ----------
        result : ElasticResult
            A solve of this engine.
        nodes : (S,) int array_like
            Model nodes.

        Returns
        -------
        numpy.ndarray
            (S, 3) ``K u`` at the nodes: zero at a free node, the reaction at a prescribed one
            (kPa mm^2 with the moduli in kPa and lengths in mm).
        """
        m = self.mesh
        u = np.zeros((m.nodes.shape[0], 3))
        u[: m.n_model] = result.positions - m.nodes[: m.n_model]
        u[m.n_model:] = result.ghosts - m.nodes[m.n_model:]
        return (self.k @ u.reshape(-1)).reshape(-1, 3)[np.asarray(nodes, dtype=np.int64)]

    def solve_contact(self, driven, targets, constrained, nodes, normals, normal_mm, *,
                      max_sets: int = 50) -> tuple[ElasticResult, np.ndarray]:
        """Frictionless unilateral contact: the nodes may leave their surface but not pass into it.

        Each node ``i`` lies on a surface that moves ``normal_mm[i]`` along its normal:
        either it stays on it (normal move equal to the surface's, tangential free, the
        surface pushes: ``f . n >= 0``) or it is released (no force, normal move at least
        the surface's). Solved by an active set (module notes); linear elasticity makes
        each set one :meth:`solve_sliding`.

        Parameters
        ----------
        driven, targets, constrained :
            As in :meth:`solve`.
        nodes, normals, normal_mm :
            As in :meth:`solve_sliding` (the normal points out of the surface, into the tissue).
        max_sets : int
            Active sets tried before giving up.

        Returns
        -------
        result : ElasticResult
            The solve of the final set (``info["contact_sets"]``: sets tried).
        contact : numpy.ndarray
            (S,) bool: the nodes that stay on their surface.

        Raises
        ------
        SolverError
            As :meth:`solve_sliding`, or when the active set does not settle in ``max_sets``.

        Examples
        --------
        The Le Fort I segment's bone retreats 1 mm along every normal, nothing else moves:
        the tissue stays where it was and leaves the bone everywhere.

        >>> from craniosim.pipeline import phantom_model
        >>> from craniosim.plan import preset
        >>> from craniosim.surgery import surgery_setup
        >>> m = phantom_model()
        >>> s = surgery_setup(m, preset("lefort1_advancement", 6))
        >>> cols = np.flatnonzero(s.node_segment == s.segment_names.index("maxilla"))
        >>> bone = m.bone_nodes[cols]
        >>> nrm = m.nodes[cols] - m.nodes[bone]
        >>> res, on = ElasticEngine(m).solve_contact([], np.zeros((0, 3)), s.constrained, bone, nrm, -np.ones(cols.size))
        >>> int(on.sum()), bool(np.abs(res.positions - m.nodes).max() < 1e-9)
        (0, True)
        """
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        frames = sliding_frames(normals) if nodes.size else np.zeros((0, 3, 3))
        n = frames[:, 0]
        g = np.asarray(normal_mm, dtype=np.float64).reshape(-1)
        if g.size != nodes.size:
            raise SolverError("elastic: sliding nodes, normals and normal moves must match and be finite")
        on = np.ones(nodes.size, dtype=bool)
        seen: set[bytes] = set()
        for k in range(1, int(max_sets) + 1):
            seen.add(on.tobytes())
            res = self.solve_sliding(driven, targets, constrained, nodes[on], n[on], g[on])
            un = np.einsum("ij,ij->i", res.positions[nodes] - self.mesh.nodes[nodes], n)
            fn = np.einsum("ij,ij->i", self.contact_forces(res, nodes), n)
            scale = max(float(np.abs(fn).max(initial=0.0)), 1e-300)
            nxt = on.copy()
            nxt[on & (fn < -1e-9 * scale)] = False  # the surface would pull: the tissue leaves it
            nxt[~on & (un < g - 1e-9)] = True  # a released node would pass into the surface
            if np.array_equal(nxt, on):
                res.info["contact_sets"] = k
                return res, on
            if nxt.tobytes() in seen:
                break
            on = nxt
        raise SolverError(f"elastic: the contact's active set did not settle in {k} sets")

    def solve_bc(self, bc) -> ElasticResult:
        """:meth:`solve` with ``bc.driven``, ``bc.targets``, ``bc.constrained``
        (as from ``surgery.surgery_setup``).

        Parameters
        ----------
        bc : SurgerySetup
            The boundary conditions (driven nodes, their targets in mm, constrained nodes).

        Returns
        -------
        ElasticResult
            The result of :meth:`solve`.
        """
        return self.solve(bc.driven, bc.targets, bc.constrained)


def solve_elastic(model, bc, **options) -> ElasticResult:
    """One elastic solve of ``model`` under ``bc`` (a fresh :class:`ElasticEngine`).

    Parameters
    ----------
    model : craniosim.tissue.TissueModel
        The model.
    bc :
        Boundary conditions with ``driven``, ``targets``, ``constrained``.
    **options :
        ``split_lips`` (see :class:`ElasticEngine`).

    Returns
    -------
    ElasticResult
    """
    return ElasticEngine(model, **options).solve_bc(bc)
