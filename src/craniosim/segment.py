"""Segmentation of a head CT into skin (head) and bone masks, and bone pieces.

Masks are boolean arrays indexed like ``Volume.hu`` (``[k, j, i]``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Bone piece labels, used in masks, per-face labels and attachments.
PIECE_NONE = 0
PIECE_SKULL = 1  # cranium, maxilla, upper teeth: everything but the mandible
PIECE_MANDIBLE = 2
PIECE_NAMES = {PIECE_NONE: "none", PIECE_SKULL: "skull", PIECE_MANDIBLE: "mandible"}


@dataclass(eq=False)
class Segmentation:
    """Masks of one head: ``head`` (inside the skin, holes filled), ``bone`` and
    ``pieces`` (uint8 labels: 0 none, 1 skull, 2 mandible, the ``PIECE_*`` constants)."""

    head: np.ndarray
    bone: np.ndarray
    pieces: np.ndarray
    skin_hu: float
    bone_hu: float
    info: dict = field(default_factory=dict)
