"""The project's scripts under ``benchmarks/`` as modules, for the tests that check them."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Callable

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_script(name: str, register: Callable[[ModuleType], object] | None = None) -> ModuleType:
    """``benchmarks/<name>.py`` as a module named ``name``; ``register(module)`` runs before
    its code does (to make it importable by name while it loads, e.g. in ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    if register is not None:
        register(module)
    spec.loader.exec_module(module)
    return module
