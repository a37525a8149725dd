"""Landmarks: lip level, centre points, regions (on the phantom with its ground truth)."""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.errors import ModelError
from craniosim.landmarks import REGIONS, find_landmarks, region_masks, select_region, skin_profile
from craniosim.segment import PIECE_MANDIBLE
from craniosim.surface import Mesh


@pytest.fixture(scope="module")
def surfaces(phantom_surfaces):
    return phantom_surfaces


@pytest.fixture(scope="module")
def auto(surfaces):
    return find_landmarks(surfaces.skin, surfaces.bone, surfaces.bone_piece)


def test_lip_level_and_stomion(auto, phantom):
    assert auto.source == {"lip_z": "auto", "upper_centre": "auto", "lower_centre": "auto"}
    spacing = float(phantom.volume.spacing.max())
    assert abs(auto.lip_z - phantom.lip_z) <= 1.5 * spacing
    assert abs(auto.stomion[0] - phantom.stomion[0]) <= spacing
    # ours lies on the (decimated, smoothed) skin profile, in the lip groove if the surface
    # keeps one; the phantom's is the mean of the two lip fronts beside its 1 mm slit
    assert abs(auto.stomion[1] - phantom.stomion[1]) <= 5.0
    # the occlusal gap (bone piece boundary at the incisors) is near the phantom's too
    assert abs(auto.occlusal_z - phantom.lip_z) <= 2.0 * spacing


def test_centres_inside_the_jaws(auto, surfaces, phantom):
    bv = surfaces.bone.vertices
    lo, hi = bv.min(axis=0), bv.max(axis=0)
    for c in (auto.upper_centre, auto.lower_centre):
        assert np.all(c >= lo) and np.all(c <= hi)
        assert abs(c[0] - auto.midline_x) < 1e-9
    assert auto.upper_centre[2] > auto.lip_z > auto.lower_centre[2] > auto.chin_z
    # both lie behind the front of the face and near the phantom's own jaw centres
    assert auto.upper_centre[1] > auto.stomion[1] + 20.0 and auto.lower_centre[1] > auto.stomion[1] + 20.0
    assert np.linalg.norm(auto.upper_centre - phantom.upper_centre) < 10.0
    assert np.linalg.norm(auto.lower_centre - phantom.lower_centre) < 20.0
    # the chin lies at the bottom of the mandible and the ear line behind the face
    mand = np.unique(surfaces.bone.faces[surfaces.bone_piece == PIECE_MANDIBLE])
    assert auto.chin_z == pytest.approx(bv[mand, 2].min(), abs=3.0)
    assert auto.ear_y > auto.stomion[1] + 60.0
    assert auto.chin_z < auto.lip_z < auto.nose_z < auto.brow_z


def test_overrides_and_validation(surfaces, auto):
    s = surfaces
    lm = find_landmarks(s.skin, s.bone, s.bone_piece, lip_z=auto.lip_z + 3.0, upper_centre=(0.0, -50.0, -40.0))
    assert lm.source == {"lip_z": "user", "upper_centre": "user", "lower_centre": "auto"}
    assert lm.lip_z == auto.lip_z + 3.0
    assert np.array_equal(lm.upper_centre, [0.0, -50.0, -40.0])
    lc = np.array([1.0, -60.0, -80.0])
    assert np.array_equal(find_landmarks(s.skin, s.bone, s.bone_piece, lower_centre=lc).lower_centre, lc)
    with pytest.raises(ModelError, match="lower centre .* outside the bone"):
        find_landmarks(s.skin, s.bone, s.bone_piece, lower_centre=(0.0, -300.0, -80.0))
    with pytest.raises(ModelError, match="upper centre"):
        find_landmarks(s.skin, s.bone, s.bone_piece, upper_centre=(0.0, "a", 1.0))
    with pytest.raises(ModelError, match="outside the face"):
        find_landmarks(s.skin, s.bone, s.bone_piece, lip_z=500.0)
    with pytest.raises(ModelError, match="lip level"):
        find_landmarks(s.skin, s.bone, s.bone_piece, lip_z="low")
    with pytest.raises(ModelError, match="no bone"):
        find_landmarks(s.skin, Mesh(np.zeros((0, 3)), np.zeros((0, 3))), np.zeros(0))
    with pytest.raises(ModelError) as e:
        find_landmarks(s.skin, s.bone, s.bone_piece, lip_z=-1e4)
    assert "\n" not in str(e.value)


def test_profile_sees_the_face(surfaces, auto, phantom):
    z, y = skin_profile(surfaces.skin, auto.midline_x)
    assert np.all(np.diff(z) > 0)
    # the profile at the nose tip is the most anterior point of the face band
    band = (z > auto.lip_z) & (z < auto.lip_z + 60.0)
    assert np.interp(auto.nose_z, z, y) == pytest.approx(y[band].min())
    # the stomion lies on the profile
    assert np.interp(auto.lip_z, z, y) == pytest.approx(auto.stomion[1])


def test_lip_groove_detection():
    from craniosim.landmarks import _stomion_on_profile

    z = np.arange(-100.0, -20.0, 0.5)
    lips = -95.0 + 0.002 * (z + 60.0) ** 2  # smooth, closed lips: no groove
    assert _stomion_on_profile(z, lips, -68.0, -56.0) is None
    groove = lips + 4.0 * np.exp(-(((z + 63.5) / 1.5) ** 2))  # a 4 mm deep groove at -63.5
    i = _stomion_on_profile(z, groove, -68.0, -56.0)
    assert i is not None and z[i] == pytest.approx(-63.5, abs=0.5)
    # a slope toward the nose at the window's edge is not a groove
    slope = lips - np.clip(z + 54.0, 0, None) * 3.0  # the nose begins above the window
    assert _stomion_on_profile(z, slope, -68.0, -56.0) is None


def test_regions(surfaces, auto):
    s = surfaces
    masks = {r: select_region(s.skin, s.bone, auto, r) for r in REGIONS}
    v = s.skin.vertices
    zb = s.bone.vertices[:, 2]
    for r, m in masks.items():
        assert m.any(), r
        assert v[m, 2].max() <= zb.max() and v[m, 2].min() >= zb.min()
    assert np.all(masks["lower-face"] <= masks["face"]) and np.all(masks["face"] <= masks["whole-head"])
    assert masks["lower-face"].sum() < masks["face"].sum() < masks["whole-head"].sum()
    face = v[masks["face"]]
    assert np.all(face[:, 1] < auto.ear_y)
    assert face[:, 2].max() <= auto.brow_z and face[:, 2].min() >= auto.chin_z - 15.0
    with pytest.raises(ModelError, match="unknown region"):
        select_region(s.skin, s.bone, auto, "neck")


def test_region_masks(surfaces, auto):
    pts = surfaces.skin.vertices[select_region(surfaces.skin, surfaces.bone, auto, "face")]
    m = region_masks(pts, auto)
    for name in ("lips", "chin", "cheeks", "nose", "forehead"):
        assert m[name].sum() >= 5, name
    assert np.all(np.abs(pts[m["lips"], 2] - auto.lip_z) <= 10.0)
    assert pts[m["chin"], 2].max() < auto.lip_z < pts[m["nose"], 2].min()
    assert pts[m["forehead"], 2].min() > pts[m["nose"], 2].mean()
    assert np.all(np.abs(pts[m["cheeks"], 0] - auto.midline_x) >= 30.0)
    assert not (m["upper_face"] & m["lower_face"]).any()


def _plate(h: float):
    """A flat face (y = -90) 60 mm wide and 30 mm high in triangles of side h, and its landmarks."""
    from craniosim.landmarks import Landmarks

    xs, zs = np.arange(-30.0, 30.0 + 1e-9, h), np.arange(-15.0, 15.0 + 1e-9, h)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    pts = np.stack([gx.ravel(), np.full(gx.size, -90.0), gz.ravel()], axis=1)
    nz = zs.size
    i, j = np.meshgrid(np.arange(xs.size - 1), np.arange(nz - 1), indexing="ij")
    a = (i * nz + j).ravel()
    faces = np.concatenate([np.stack([a, a + nz, a + 1], 1), np.stack([a + 1, a + nz, a + nz + 1], 1)])
    lm = Landmarks(0.37, np.array([0.0, -90.0, 0.37]), np.zeros(3), np.zeros(3), {}, midline_x=0.0,
                   chin_z=-40.0, nose_z=30.0, brow_z=70.0)
    return pts, faces, lm


@pytest.mark.parametrize("h", [5.0, 2.5, 1.25])
def test_region_means_same_skin_on_every_mesh(h):
    """A lower lip moved 6 mm and a still upper lip, torn at the lip level (which falls inside
    triangles): the lips band (|x| < 25, lip level +- 10 mm) is half of each, 3.0 mm, on every
    mesh."""
    from craniosim.landmarks import region_means

    pts, faces, lm = _plate(h)
    lower = pts[:, 2] <= lm.lip_z
    u = np.where(lower[:, None], [0.0, 6.0, 0.0], 0.0)
    side = lower[faces]
    torn = side.any(axis=1) & ~side.all(axis=1)
    got = region_means(pts, faces, u, lm, torn=torn)
    assert abs(got["lips"] - 3.0) <= 0.02
    assert abs(got["chin"] - 6.0) < 1e-9 and got["forehead"] != got["forehead"]  # chin all moved; no forehead
    # linear field (the height above the lip level): 0 over the band symmetric about it, to the
    # quadrature of the band's edges (sub-triangles of h / 8, where the field is +-10 mm)
    lin = region_means(pts, faces, pts[:, 2] - lm.lip_z, lm)
    assert abs(lin["lips"]) <= 0.1
    assert abs(region_means(pts, faces, pts[:, 2] - lm.lip_z, lm, subdivisions=32)["lips"]) <= 0.1 / 4


def test_region_means_rejects_no_subdivision():
    from craniosim.landmarks import region_means

    pts, faces, lm = _plate(5.0)
    with pytest.raises(ModelError, match="subdivisions"):
        region_means(pts, faces, pts[:, 2], lm, subdivisions=0)
