"""The anatomy checks' orientation step (craniosim.anatomy.orient)."""

import numpy as np
import pytest

from craniosim import anatomy
from craniosim.phantom import make_phantom
from craniosim.volume import Volume


@pytest.mark.parametrize("step", [1, 2, 3])
def test_subgrid_points_are_those_of_the_whole_threshold(step):
    """orient thresholds only every step-th voxel: the same points as thresholding the
    whole volume and then taking every step-th voxel (odd sizes, a value on the threshold)."""
    rng = np.random.default_rng(3)
    hu = rng.uniform(-1000, 500, size=(17, 12, 23)).astype(np.float32)
    hu[::2, ::3, ::5] = -300.0  # exactly on the threshold: not above it
    vol = Volume(hu, [0.7, 0.8, 1.1], [10.0, -5.0, 3.0], np.diag([1.0, -1.0, 1.0]))
    got = anatomy._lps_points(vol, -300.0, step)
    idx = np.argwhere((hu > np.float32(-300.0))[::step, ::step, ::step]) * step
    want = vol.index_to_lps(idx[:, ::-1].astype(np.float64))
    assert got.shape == want.shape and got.shape[0] > 0
    assert np.array_equal(got, want)


def test_orient_turns_an_upside_down_head_upright():
    """A head stored turned 180 degrees about the left-right axis (vertex along -z, face
    along +y) is turned upright; an upright one passes."""
    vol = make_phantom(spacing=2.0).volume
    _, check = anatomy.orient(vol)
    assert check.status == "pass"
    flipped = Volume(vol.hu, vol.spacing, vol.origin, vol.direction * [[1], [-1], [-1]])
    fixed, check = anatomy.orient(flipped)
    assert check.status == "fixed"
    assert np.allclose(fixed.direction, vol.direction)


def test_build_of_an_upside_down_head_segments_the_turned_one():
    """build_model judges the orientation in a thread while the head mask of the volume as
    stored is made; a head stored upside down is turned upright and segmented again: the
    very model of the turned CT given upright, the check 'fixed' in its info."""
    from craniosim.pipeline import build_model

    vol = make_phantom(spacing=2.0).volume
    flipped = Volume(vol.hu, vol.spacing, vol.origin, vol.direction * [[1], [-1], [-1]])
    fixed, _ = anatomy.orient(flipped)
    turned = build_model(flipped, skin_faces=3000, bone_faces=4000)
    given = build_model(fixed, skin_faces=3000, bone_faces=4000)
    assert {c["name"]: c["status"] for c in turned.info["anatomy_checks"]}["orientation"] == "fixed"
    assert {c["name"]: c["status"] for c in given.info["anatomy_checks"]}["orientation"] == "pass"
    for name in ("nodes", "springs", "prisms"):
        assert np.array_equal(getattr(turned, name), getattr(given, name)), name
