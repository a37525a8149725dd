"""The compiled kernels' cache: where numba keeps them, and the warm-up that fills it.

The hot loops (the MSC kernel in :mod:`craniosim.msc`, the spring forces of
:mod:`craniosim.reference.mss`, the elastic stiffness of :mod:`craniosim.elastic_kernels`) are ``numba.njit(cache=True)`` functions. Compiling them
takes a few seconds once; later processes load them from numba's cache in a fraction of
a second. So that no user waits for a compiler:

* ``make demo`` / ``make test`` run ``craniosim warmup`` right after installing;
* an installation without that step (``pip install``) compiles on its first solve, after
  one line on stderr saying so (:func:`ensure_warm`); every later run is warm;
* the cache lives beside the package's sources (numba's default). Where that folder is
  not writable (a system-wide or read-only installation), :func:`configure_cache` points
  ``NUMBA_CACHE_DIR`` at the user's cache folder (``$XDG_CACHE_HOME/craniosim/numba``,
  ``~/.cache/craniosim/numba``), else at a folder in the temporary directory, before numba
  is imported. A ``NUMBA_CACHE_DIR`` set by the user is kept. A stale cache (kernels
  edited, another numba) is recompiled by numba itself; the warm stamp
  (:func:`warm_stamp`) notices it too and the note is shown again.

Nothing here imports numba until :func:`warmup` runs.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

__all__ = ["KERNEL_SOURCES", "cache_dir", "configure_cache", "ensure_warm", "is_warm", "warm_stamp", "warmup"]

PACKAGE_DIR = Path(__file__).resolve().parent

#: The source files that hold ``njit(cache=True)`` kernels (relative to the package).
KERNEL_SOURCES = ("msc.py", "reference/mss.py", "tissue/kernels.py", "nearest.py", "elastic_kernels.py",
                  "cephalometry_kernels.py")

STAMP_NAME = "craniosim-kernels.json"


def _writable_dir(path: Path) -> bool:
    """Whether ``path`` is (or can be made) a folder a file can be written in (a real
    write, so also right for root and read-only file systems)."""
    probe = path / f".craniosim-probe-{os.getpid()}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.close(os.open(probe, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o600))
        os.unlink(probe)
        return True
    except OSError:
        return False


def _user_cache_root(environ) -> Path:
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "craniosim" / "numba"


def configure_cache(environ=None, package_dir: Path | None = None) -> Path | None:
    """Choose numba's cache folder before numba is imported (see the module notes).

    Parameters
    ----------
    environ : mapping, optional
        The environment to read and update (default ``os.environ``).
    package_dir : Path, optional
        The package folder (default this package's; for tests).

    Returns
    -------
    Path or None
        The folder put into (or found in) ``NUMBA_CACHE_DIR``; None when numba caches
        beside the sources (the ``__pycache__`` folders of the kernel sources are writable).

    Examples
    --------
    >>> env = {"NUMBA_CACHE_DIR": "/somewhere"}
    >>> str(configure_cache(env)), env["NUMBA_CACHE_DIR"]
    ('/somewhere', '/somewhere')
    """
    environ = os.environ if environ is None else environ
    if environ.get("NUMBA_CACHE_DIR"):
        return Path(environ["NUMBA_CACHE_DIR"])
    package_dir = PACKAGE_DIR if package_dir is None else Path(package_dir)
    if all(_writable_dir((package_dir / src).parent / "__pycache__") for src in KERNEL_SOURCES):
        return None
    uid = os.getuid() if hasattr(os, "getuid") else 0
    import tempfile

    for cand in (_user_cache_root(environ), Path(tempfile.gettempdir()) / f"craniosim-numba-{uid}"):
        if _writable_dir(cand):
            environ["NUMBA_CACHE_DIR"] = str(cand)
            return cand
    return None  # nowhere to write: numba compiles in memory each run


def cache_dir() -> Path:
    """The folder that holds the warm stamp: ``NUMBA_CACHE_DIR``, else the package's ``__pycache__``.

    Returns
    -------
    Path
    """
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else PACKAGE_DIR / "__pycache__"


def warm_stamp() -> dict:
    """What the cached kernels were compiled from: versions and the kernel sources' stamps.

    Returns
    -------
    dict
        ``craniosim``, ``python``, ``numba`` versions and, per kernel source, its
        modification time (ns) and size (stricter than numba's test, a hash of the source:
        a file touched but not edited shows the note again, and the warm-up reloads).

    Examples
    --------
    >>> sorted(warm_stamp()["sources"]) == sorted(KERNEL_SOURCES)
    True
    """
    from importlib.metadata import PackageNotFoundError, version

    from .version import __version__

    try:
        numba_version = version("numba")
    except PackageNotFoundError:  # pragma: no cover - numba is a dependency
        numba_version = None
    sources = {}
    for src in KERNEL_SOURCES:
        st = (PACKAGE_DIR / src).stat()
        sources[src] = [st.st_mtime_ns, st.st_size]
    return {"craniosim": __version__, "python": sys.version.split()[0], "numba": numba_version, "sources": sources}


def is_warm() -> bool:
    """Whether :func:`warmup` has filled the cache for the current sources and versions.

    Returns
    -------
    bool
    """
    try:
        return json.loads((cache_dir() / STAMP_NAME).read_text()) == warm_stamp()
    except (OSError, ValueError):
        return False


def warmup() -> dict:
    """Compile every kernel into numba's cache (or load it from there) and write the stamp.

    Every kernel a command runs is compiled here for the argument types the command
    passes, so the first ``simulate`` after a warm-up loads everything from the cache and
    compiles nothing (``tests/test_jit.py`` checks it against a real simulation).

    Returns
    -------
    dict
        Seconds per kernel source (``msc``; ``mss`` with the tissue kernels), ``total``, the ``cache`` folder and
        whether the stamp could be written (``stamped``).
    """
    import numpy as np

    t0 = time.perf_counter()
    from .msc import make_lattice, solve
    from .msc import warmup as msc_warmup

    msc_warmup()
    # the results' lazy kernels, which every simulate uses (the springs' strain and
    # limits) or the planner (the displacement in node order): msc.warmup() solves only
    res = solve(make_lattice(np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]]), np.array([[0, 1], [1, 2], [2, 0]])),
                np.array([0]), np.array([[0.1, 0.0, 0.0]]), np.array([2]))
    res.violated, res.displacement  # noqa: B018 - computed on first access
    t1 = time.perf_counter()
    from .reference.mss import spring_forces

    spring_forces(np.zeros((2, 3)), np.array([[0, 1]]), np.ones(1), np.ones(1))
    from .tissue.kernels import prism_volumes_kernel

    prism_volumes_kernel(np.zeros((6, 3)), np.arange(6, dtype=np.int64).reshape(1, 6))
    from .engine import warm_volume_limit  # MSC rule 8 (the tissue kernels' volume limit)

    warm_volume_limit()
    from .nearest import warmup as nearest_warmup  # the mid-sagittal plane's fit (build)

    nearest_warmup()
    from .cephalometry_kernels import warmup as section_warmup  # the cephalometric section (build)
    section_warmup()
    from .elastic_kernels import warmup as elastic_warmup  # the elastic engine's stiffness

    elastic_warmup()
    t2 = time.perf_counter()
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / STAMP_NAME).write_text(json.dumps(warm_stamp()))
        stamped = True
    except OSError:
        stamped = False
    return {"msc": t1 - t0, "mss": t2 - t1, "total": t2 - t0, "cache": str(folder), "stamped": stamped}


def ensure_warm(stream=None) -> float:
    """Before a command that solves: warm the kernels if the cache is cold, saying so once.

    Parameters
    ----------
    stream : file, optional
        Where the one-line note goes (default ``sys.stderr``).

    Returns
    -------
    float
        Seconds spent compiling (0.0 when the cache was warm).
    """
    if is_warm():
        return 0.0
    stream = sys.stderr if stream is None else stream
    stream.write("craniosim: compiling the solver kernels once for this installation "
                 "(a few seconds; 'craniosim warmup' does it ahead)\n")
    stream.flush()
    return warmup()["total"]
