"""Shared fixtures: the real CT volumes in ../shared/data and the built-in phantom.

Each pipeline is built once per test session and its stages are chained:
volume -> segmentation -> surfaces -> model (default options), for the phantom and
for the two real CTs. Tests treat these objects as read-only.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
VHF = SHARED_DATA / "vhf_head_ct.nrrd"
HEADSQ = SHARED_DATA / "headsq_quarter_ct.nrrd"


@pytest.fixture(scope="session")
def vhf_path() -> Path:
    if not VHF.exists():
        pytest.fail(f"real data missing: {VHF}")
    return VHF


@pytest.fixture(scope="session")
def headsq_path() -> Path:
    if not HEADSQ.exists():
        pytest.fail(f"real data missing: {HEADSQ}")
    return HEADSQ


# --------------------------------------------------------------------------- the phantom


@pytest.fixture(scope="session")
def phantom():
    """The built-in phantom head (volume and ground truth)."""
    from craniosim.phantom import make_phantom

    return make_phantom()


@pytest.fixture(scope="session")
def phantom_seg(phantom):
    """The phantom's segmentation with default options."""
    from craniosim.segment import segment

    return segment(phantom.volume)


@pytest.fixture(scope="session")
def phantom_surfaces(phantom, phantom_seg):
    """The phantom's skin and bone surfaces with default options."""
    from craniosim.surface import extract_surfaces

    return extract_surfaces(phantom.volume, phantom_seg)


@pytest.fixture(scope="session")
def phantom_model(phantom, phantom_seg, phantom_surfaces):
    """The tissue model of the built-in phantom with default options (built once per run)."""
    from craniosim.pipeline import build_model

    return build_model(phantom.volume, segmentation=phantom_seg, surfaces=phantom_surfaces)


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory, phantom_model) -> Path:
    """``phantom_model`` saved as a model folder."""
    from craniosim.tissue import save_model

    out = tmp_path_factory.mktemp("model") / "phantom_model"
    save_model(phantom_model, out)
    return out


# --------------------------------------------------------------------------- the real CTs


def _chain(path: Path) -> dict:
    """Volume, segmentation and surfaces of a CT (default options); the model on demand."""
    from craniosim.segment import segment
    from craniosim.surface import extract_surfaces
    from craniosim.volume import load_ct

    vol = load_ct(path)
    seg = segment(vol)
    return {"volume": vol, "seg": seg, "surfaces": extract_surfaces(vol, seg)}


@pytest.fixture(scope="session")
def vhf_ct(vhf_path) -> dict:
    """``vhf_head_ct.nrrd``: ``{"volume", "seg", "surfaces"}`` with default options."""
    return _chain(vhf_path)


@pytest.fixture(scope="session")
def headsq_ct(headsq_path) -> dict:
    """``headsq_quarter_ct.nrrd``: ``{"volume", "seg", "surfaces"}`` with default options."""
    return _chain(headsq_path)


@pytest.fixture(scope="session")
def vhf_model(vhf_ct):
    """The one vhf tissue model of the session (default options)."""
    from craniosim.pipeline import build_model

    return build_model(vhf_ct["volume"], segmentation=vhf_ct["seg"], surfaces=vhf_ct["surfaces"])


@pytest.fixture(scope="session")
def headsq_model(headsq_ct):
    """The headsq tissue model (default options)."""
    from craniosim.pipeline import build_model

    return build_model(headsq_ct["volume"], segmentation=headsq_ct["seg"], surfaces=headsq_ct["surfaces"])


def pytest_collection_modifyitems(session, config, items):
    """Run the fork tests first: a thread that an earlier test leaves alive (a Dask
    cluster's offload pool) switches forking off by design (craniosim.forked)."""
    items.sort(key=lambda item: 0 if item.nodeid.startswith("tests/test_forked.py") else 1)


@pytest.fixture
def bench_kernel(monkeypatch):
    """``benchmarks/bench_kernel.py`` as a module, threads pinned as the script pins them
    (restored afterwards) and importable by name while the test runs: numba's cache
    records the kernels' module (an unnamed one, '<dynamic>', breaks the script's later
    loads of the same cache)."""
    import sys

    from scripts import load_script

    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        monkeypatch.setenv(v, "1")
    return load_script("bench_kernel", register=lambda m: monkeypatch.setitem(sys.modules, "bench_kernel", m))


@pytest.fixture
def kernel_examples():
    """The small example lattices the kernel tests solve (``figure7``, ``moon``, ``face``):
    (name, lattice, driven, targets, constrained), the arrays as ``solve`` hands them on."""
    import numpy as np

    from craniosim.bench import lattices

    out = []
    for name in ("figure7", "moon", "face"):
        ex = lattices.example(name)
        out.append((name, ex.lattice, np.ascontiguousarray(ex.driven, dtype=np.int64),
                    np.ascontiguousarray(ex.targets, dtype=np.float64),
                    np.ascontiguousarray(ex.constrained, dtype=np.int64)))
    return out
