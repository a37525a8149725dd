"""``columns="sound"``: the tissue's skin-to-bone columns do not collapse, so its prisms
split into no slivers (issue 11, the trust of the elastic engine).

With the default rule (``"inverted"``) the retries toward the nearest bone *vertex* end
neighbouring rays on one bone point: on vhf_head_ct.nrrd 144 bone triangles of zero area
and 176 tetrahedra under 1e-6 of the median volume (phantom 74 and 80), and the elastic
engine's 6 mm setback has a tail 3.6 mm (p99) from the quadratic reference on the same
mesh (1.8 mm with "sound").
"""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.elastic import prisms_to_tets, tet_volumes, tetrahedra
from craniosim.geometry import unique_edges
from craniosim.tissue.build import MIN_SECTION, _columns_bad


@pytest.fixture(scope="module")
def sound(phantom, phantom_seg, phantom_surfaces, vhf_ct):
    """The phantom and vhf models built with ``columns="sound"``."""
    from craniosim.pipeline import build_model

    return {
        "phantom": build_model(phantom.volume, segmentation=phantom_seg, surfaces=phantom_surfaces, columns="sound"),
        "vhf": build_model(vhf_ct["volume"], segmentation=vhf_ct["seg"], surfaces=vhf_ct["surfaces"], columns="sound"),
    }

#: No tetrahedron of a session model is smaller than this share of the median
#: (measured with "sound": phantom 1.9e-3, vhf 4.1e-4; "inverted": 3e-9 and 4e-9).
SLIVER_SHARE = 1e-4


def _faces_count(tets: np.ndarray) -> np.ndarray:
    f = np.sort(np.r_[tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]], axis=1)
    return np.unique(f, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("name", ["phantom", "vhf"])
def test_no_sliver_tetrahedra(sound, name):
    """Every tetrahedron of the split keeps at least SLIVER_SHARE of the median volume,
    none is dropped as degenerate, and no bone triangle has two corners on one point;
    the real-bone share stays above the issue's 90 %."""
    m = sound[name]
    assert m.info["columns"] == "sound"
    assert m.info["attachment_share"]["overall"] >= 0.9
    tets, _ = prisms_to_tets(m.prisms)
    vol = np.abs(tet_volumes(m.nodes, tets))
    assert vol.min() >= SLIVER_SHARE * np.median(vol)
    t = tetrahedra(m.nodes, m.prisms)
    assert t.n_dropped == 0 and t.tets.shape[0] == 3 * m.prisms.shape[0]
    v, f = m.n_region, m.region_faces
    bone = m.nodes[(m.n_node_layers - 1) * v:]
    skin = m.nodes[:v]
    edge = np.stack([np.linalg.norm(bone[f[:, i]] - bone[f[:, (i + 1) % 3]], axis=1) for i in range(3)], axis=1)
    skin_edge = np.stack([np.linalg.norm(skin[f[:, i]] - skin[f[:, (i + 1) % 3]], axis=1) for i in range(3)], axis=1)
    # measured shortest bone edge / longest skin edge: phantom 3.3e-2, vhf 1.2e-3 (a few
    # columns the ray choice cannot untangle); "inverted": 1e-6 (one bone point, float noise)
    assert (edge.min(axis=1) > 5e-4 * skin_edge.max(axis=1)).all()


@pytest.mark.parametrize("name", ["phantom", "vhf", "phantom_model", "vhf_model"])
def test_split_of_the_models_is_conforming(request, sound, name):
    """Neighbouring prisms cut their shared side face along the same diagonal: no
    triangle is in more than two tetrahedra, and the triangles in one only are the skin
    and bone triangles and two per side face on the region's rim (both column rules)."""
    m = sound[name] if name in sound else request.getfixturevalue(name)
    tets, owner = prisms_to_tets(m.prisms)
    assert np.array_equal(owner, np.repeat(np.arange(m.prisms.shape[0]), 3))
    counts = _faces_count(tets)
    assert counts.max() == 2
    _, c = unique_edges(m.region_faces, m.n_region, return_counts=True)
    rim_edges = int((c == 1).sum())
    n_tri = m.region_faces.shape[0]
    assert int((counts == 1).sum()) == 2 * n_tri + 2 * rim_edges * (m.n_node_layers - 1)


def test_columns_bad_flags_a_collapsed_column():
    """Two rays of a triangle that end on one point make a bad column (the sliver's
    source); the same triangle with rays that converge by half is good; a column that
    inverts is bad."""
    o = np.array([[[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]]])  # outward normal +z
    ends_good = np.array([[[0.5, 0.5, -8.0], [2.5, 0.5, -8.0], [0.5, 2.5, -8.0]]])
    ends_met = np.array([[[1.0, 1.0, -8.0], [1.0, 1.0, -8.0], [0.5, 2.5, -8.0]]])
    ends_crossed = np.array([[[4.0, 0.0, -8.0], [0.0, 0.0, -8.0], [0.0, 4.0, -8.0]]])

    def column(ends):
        d = ends - o
        t = np.linalg.norm(d, axis=2)
        inverted, collapsed, _ = _columns_bad(o, d / t[..., None], t)
        return inverted | collapsed

    assert column(ends_good).tolist() == [False]
    assert column(ends_met).tolist() == [True]
    assert column(ends_crossed).tolist() == [True]
    # the threshold: a bone triangle with just under / over MIN_SECTION of the skin's area
    for share, bad in ((0.5 * MIN_SECTION, True), (4.0 * MIN_SECTION, False)):
        s = np.sqrt(share)
        ends = np.array([[[0.0, 0.0, -8.0], [4.0 * s, 0.0, -8.0], [0.0, 4.0 * s, -8.0]]])
        assert column(ends).tolist() == [bad]


def test_the_default_rule_keeps_the_collapsed_columns(phantom_model):
    """The default rule (``"inverted"``) is the former build: the phantom keeps its
    collapsed columns (bone triangles with two corners on one point, measured 74)."""
    from craniosim.tissue import COLUMNS_DEFAULT

    m = phantom_model
    assert COLUMNS_DEFAULT == "inverted" and m.info["columns"] == "inverted"
    v, f = m.n_region, m.region_faces
    bone = m.nodes[(m.n_node_layers - 1) * v:]
    edge = np.stack([np.linalg.norm(bone[f[:, i]] - bone[f[:, (i + 1) % 3]], axis=1) for i in range(3)], axis=1)
    assert 50 <= int((edge.min(axis=1) < 1e-3).sum()) <= 100


def test_an_unknown_column_rule_is_refused(phantom_surfaces):
    from craniosim.errors import ModelError
    from craniosim.pipeline import TissueOptions
    from craniosim.tissue import build_tissue

    with pytest.raises(ModelError, match="column rule"):
        TissueOptions(columns="tidy").validate()
    with pytest.raises(ModelError, match="column rule"):
        build_tissue(phantom_surfaces, columns="tidy")
