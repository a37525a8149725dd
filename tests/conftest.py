"""Shared fixtures: the real CT volumes in ../shared/data and the built-in phantom."""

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
