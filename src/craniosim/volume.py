"""CT volumes: the :class:`Volume` data type and :func:`load_ct`.

Conventions
-----------
* ``Volume.hu`` is a float32 array indexed ``hu[k, j, i]`` (slice, row, column), the
  order SimpleITK's ``GetArrayFromImage`` uses.
* Geometry follows ITK/DICOM: the physical (patient, LPS, millimetre) position of
  voxel index ``(i, j, k)`` is ``origin + direction @ (spacing * (i, j, k))`` where
  the columns of ``direction`` are the unit vectors of the i, j and k axes in LPS.
* LPS: +x towards the patient's Left, +y Posterior, +z Superior.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class Volume:
    """A CT volume in Hounsfield units with its patient-frame geometry."""

    hu: np.ndarray
    spacing: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.hu = np.asarray(self.hu, dtype=np.float32)
        self.spacing = np.asarray(self.spacing, dtype=np.float64).reshape(3)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.direction = np.asarray(self.direction, dtype=np.float64).reshape(3, 3)

    @property
    def shape_ijk(self) -> tuple[int, int, int]:
        """Number of voxels along i, j, k."""
        k, j, i = self.hu.shape
        return (i, j, k)

    @property
    def affine(self) -> np.ndarray:
        """4 x 4 matrix mapping homogeneous voxel index (i, j, k, 1) to LPS mm."""
        a = np.eye(4)
        a[:3, :3] = self.direction * self.spacing[None, :]
        a[:3, 3] = self.origin
        return a

    def index_to_lps(self, ijk: np.ndarray) -> np.ndarray:
        """Map (n, 3) continuous voxel indices (i, j, k) to (n, 3) LPS millimetres."""
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ (self.direction * self.spacing[None, :]).T + self.origin

    def lps_to_index(self, xyz: np.ndarray) -> np.ndarray:
        """Map (n, 3) LPS millimetres to (n, 3) continuous voxel indices (i, j, k)."""
        xyz = np.asarray(xyz, dtype=np.float64)
        m = self.direction * self.spacing[None, :]
        return np.linalg.solve(m, (xyz - self.origin).T).T
