"""craniosim: craniofacial surgery simulation with the mass-spring chain algorithm.

CT volume -> segmentation -> skin and bone surfaces -> layered tissue model ->
surgical plan -> MSC solve -> results. Every stage is a plain function over plain
data (dataclasses of numpy arrays, millimetres, LPS patient frame).
"""

from __future__ import annotations

__version__ = "0.1.0"

from .errors import CraniosimError, InputError, ModelError, PlanError, SolverError
from .volume import Volume

__all__ = [
    "CraniosimError",
    "InputError",
    "ModelError",
    "PlanError",
    "SolverError",
    "Volume",
    "__version__",
]
