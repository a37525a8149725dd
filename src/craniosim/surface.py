"""Triangle surfaces: the :class:`Mesh` type, contouring, decimation, smoothing, quality.

Meshes are V/F arrays (libigl style): ``vertices`` (n, 3) float64 in LPS millimetres
and ``faces`` (m, 3) int64, counter-clockwise seen from outside (outward normals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .segment import PIECE_MANDIBLE, PIECE_NAMES, PIECE_NONE, PIECE_SKULL  # noqa: F401


@dataclass(eq=False)
class Mesh:
    """A triangle mesh: (n, 3) vertices in mm (LPS) and (m, 3) vertex indices."""

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


@dataclass(eq=False)
class Surfaces:
    """The skin surface and the bone surface of one head, with bone pieces.

    ``bone`` holds every bone piece; ``bone_piece`` labels each bone face with
    ``segment.PIECE_SKULL`` or ``segment.PIECE_MANDIBLE``.
    """

    skin: Mesh
    bone: Mesh
    bone_piece: np.ndarray
