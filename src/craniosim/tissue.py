"""The layered soft-tissue model: rays, prisms, layers, springs (paper section 2).

Node numbering: the model uses ``V`` region skin vertices and ``L`` node layers
(layer 0 is the skin surface, layer ``L - 1`` the bone attachment). Node
``l * V + r`` lies on the ray of region vertex ``r`` in node layer ``l``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .landmarks import Landmarks
from .surface import Mesh

#: Spring kinds.
SPRING_EDGE = 0  # an edge of one node layer's triangle mesh
SPRING_VERTICAL = 1  # along a ray, between consecutive node layers
SPRING_SHEAR = 2  # diagonal across a prism side face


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


@dataclass(frozen=True)
class Layer:
    """One tissue layer between two node layers: its name and material."""

    name: str
    material: Material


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
                    for a second-pass node with no bone under it.
    bone_face:      (V,) index of the bone face hit, -1 for a second-pass node.
    thickness:      (V,) skin-to-attachment distance in mm.
    hit:            (V,) True where the first pass found an accepted bone hit.
    skin, bone, bone_piece: the surfaces the model was built from.
    landmarks:      lip level and centres used.
    info:           counts and quality numbers (JSON-serialisable).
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

    def spring_material_arrays(self) -> dict[str, np.ndarray]:
        """Per-spring MSC parameters ``alpha, beta, d_max, s_max, c_max`` as (M,) arrays."""
        names = ("alpha", "beta", "d_max", "s_max", "c_max")
        table = np.array([[getattr(l.material, n) for n in names] for l in self.layers])
        per = table[self.spring_layer]
        return {n: np.ascontiguousarray(per[:, c]) for c, n in enumerate(names)}
