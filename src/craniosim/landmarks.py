"""Facial landmarks for the tissue model: lip level, the two centre points, face regions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(eq=False)
class Landmarks:
    """Lip level and ray centres, LPS mm.

    ``lip_z`` is the superior coordinate of the stomion (skin vertices with z above it
    cast rays toward ``upper_centre``, the others toward ``lower_centre``).
    ``stomion`` is the 3-D point on the skin, ``source`` says per field whether it was
    found automatically (``"auto"``) or given by the user (``"user"``).
    """

    lip_z: float
    stomion: np.ndarray
    upper_centre: np.ndarray
    lower_centre: np.ndarray
    source: dict[str, str]
