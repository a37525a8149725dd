"""The built-in phantom: geometry, HU, labels, separate mandible, layer ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from craniosim.errors import InputError
from craniosim.phantom import BOUNDS, GAP_MM, LIP_Z, Phantom, label_at, make_phantom

ANTERIOR = np.array([0.0, 1.0, 0.0])  # inward ray direction from the face (toward +y)


@pytest.fixture(scope="module")
def ph(phantom) -> Phantom:
    return phantom


def _ray_from_front(ph: Phantom, x: float, z: float) -> np.ndarray:
    p = ph.skin_point(np.array([x, -130.0, z]), ANTERIOR)
    assert np.all(np.isfinite(p)), (x, z)
    return p


def test_geometry_and_types(ph):
    v = ph.volume
    assert v.hu.dtype == np.float32 and ph.labels.dtype == np.uint8
    assert v.hu.shape == ph.labels.shape == ph.bone_mask.shape == ph.mandible_mask.shape
    assert v.hu.shape == (241, 236, 171)
    np.testing.assert_array_equal(v.spacing, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(v.direction, np.eye(3))
    np.testing.assert_array_equal(v.origin, [-85.0, -125.0, -135.0])
    assert set(np.unique(ph.labels)) == {0, 1, 2, 3, 4, 5, 6}
    assert v.metadata["modality"] == "CT"
    # the head is closed inside the grid: no tissue on the border faces
    lab = ph.labels
    for face in (lab[0], lab[-1], lab[:, 0], lab[:, -1], lab[:, :, 0], lab[:, :, -1]):
        assert not face.any()


def test_hu_per_label(ph):
    hu, lab = ph.volume.hu, ph.labels
    assert np.all(hu[lab == 0] == -1000) and np.all(hu[lab == 6] == -1000)
    assert np.all((hu[lab == 1] >= 20) & (hu[lab == 1] <= 50))
    assert np.all(hu[lab == 2] == -100)
    assert np.all((hu[lab == 3] >= 0) & (hu[lab == 3] <= 60))
    bone = hu[lab == 4]
    assert set(np.unique(bone)) == {500.0, 1400.0}  # cancellous and cortical both present
    assert (bone == 1400).mean() > 0.5
    assert np.all(hu[lab == 5] == 2000)


def test_deterministic_and_matches_analytic_labels():
    a, b = make_phantom(spacing=2.0), make_phantom(spacing=2.0)
    np.testing.assert_array_equal(a.volume.hu, b.volume.hu)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.mandible_mask, b.mandible_mask)
    assert a.volume.hu.shape == (121, 118, 86)
    # the voxel labels are the analytic label function sampled at voxel centres
    rng = np.random.default_rng(1)
    kji = np.stack([rng.integers(0, n, 20000) for n in a.labels.shape], axis=1)
    pts = a.volume.index_to_lps(kji[:, ::-1].astype(float))
    np.testing.assert_array_equal(label_at(pts), a.labels[tuple(kji.T)])


def test_grid_blocks_label_their_voxels_as_the_same_points_given_one_by_one():
    """The grid is sampled block by block from each block's broadcast axes, every shape on
    the sub-grid its box covers; the analytic function at the same block's voxel centres,
    given as a flat list of points (each shape masked point by point), labels every voxel
    of the block the same (all blocks of the 2 mm grid: 16 voxels a side, inside, outside
    and across every shape's box)."""
    for variant in (0, 2):
        a = make_phantom(spacing=2.0, variant=variant)
        b = 16
        shape = a.labels.shape
        for k0 in range(0, shape[0], b):
            for j0 in range(0, shape[1], b):
                for i0 in range(0, shape[2], b):
                    kji = np.indices(a.labels[k0:k0 + b, j0:j0 + b, i0:i0 + b].shape).reshape(3, -1).T + [k0, j0, i0]
                    pts = a.volume.index_to_lps(kji[:, ::-1].astype(float))
                    np.testing.assert_array_equal(label_at(pts, variant), a.labels[tuple(kji.T)])


def test_mandible_is_a_separate_bone_component(ph):
    lab, n = ndi.label(ph.bone_mask, structure=np.ones((3, 3, 3)))
    assert n == 2
    sizes = np.bincount(lab.ravel())[1:]
    ids = np.unique(lab[ph.mandible_mask])
    assert ids.size == 1
    assert sizes[ids[0] - 1] == ph.mandible_mask.sum()  # the component is exactly the mandible
    assert sizes.argmax() + 1 != ids[0]  # the skull is the larger piece
    # every skull voxel keeps the gap from the mandible
    box = tuple(slice(max(0, sl.start - 6), sl.stop + 6) for sl in ndi.find_objects(ph.mandible_mask.view(np.uint8))[0])
    mand = ph.mandible_mask[box]
    dist = ndi.distance_transform_edt(~mand)
    skull = ph.bone_mask[box] & ~mand
    assert skull.any() and dist[skull].min() >= GAP_MM - 0.5
    # lower teeth belong to the mandible, upper teeth to the skull, with an occlusal gap
    teeth = ph.labels == 5
    z = ph.volume.origin[2] + np.arange(ph.labels.shape[0])
    below = z < LIP_Z
    assert np.all(ph.mandible_mask[below][teeth[below]])
    assert not np.any(ph.mandible_mask[~below][teeth[~below]])
    assert not teeth[np.abs(z - LIP_Z) < 0.9].any()


def test_condyles_sit_in_glenoid_fossae(ph):
    m = ph.mandible_mask
    k_top = np.flatnonzero(m.any(axis=(1, 2))).max()
    z_top = ph.volume.origin[2] + k_top
    assert -30.0 < z_top < -15.0  # condyles reach the skull base
    for side in (1, -1):
        i = int(round(48 * side + 85))
        col = m[:, :, i].any(axis=1)
        k = np.flatnonzero(col).max()
        j = np.flatnonzero(m[k, :, i])[0]
        above = ph.bone_mask[k + 1 : k + 8, j, i] & ~m[k + 1 : k + 8, j, i]
        gap = np.flatnonzero(above)
        assert gap.size and 2 <= gap[0] + 1 <= 5  # fossa roof 2..5 mm above the condyle


def test_centres_and_stomion(ph):
    v = ph.volume
    ij = lambda p: tuple(np.round(v.lps_to_index(p[None])[0]).astype(int)[::-1])  # noqa: E731
    assert ph.labels[ij(ph.upper_centre)] == 4 and not ph.mandible_mask[ij(ph.upper_centre)]
    assert ph.labels[ij(ph.lower_centre)] == 4 and ph.mandible_mask[ij(ph.lower_centre)]
    assert ph.lip_z == LIP_Z and ph.stomion[2] == LIP_Z
    # the mouth slit: air at the stomion height inside the lips, tissue just above and below
    s = ph.stomion
    assert label_at(s + [0, 3.0, 0])[0] == 0
    assert label_at(s + [0, 3.0, 2.0])[0] != 0 and label_at(s + [0, 3.0, -2.0])[0] != 0
    # the stomion lies on the lips' front surface
    assert label_at(s + [0, -1.0, 1.0])[0] == 0 and label_at(s + [0, 1.0, 1.0])[0] != 0


def test_layer_thickness_matches_voxel_counts(ph):
    lab = ph.labels
    v = ph.volume
    for x, z in [(0, 50), (25, 40), (38, -40), (0, -56), (0, -69), (0, -88), (20, -75)]:
        p = _ray_from_front(ph, x, z)
        lt = ph.layer_thickness(p[None], ANTERIOR[None])[0]
        i, k = int(x - v.origin[0]), int(z - v.origin[2])
        row = lab[k, :, i]
        j0 = np.flatnonzero(row != 0)[0]
        j1 = np.flatnonzero((row == 4) | (row == 5))[0]
        counts = [np.count_nonzero(row[j0:j1] == c) for c in (1, 2, 3)]
        np.testing.assert_allclose(lt, counts, atol=1.05, err_msg=f"ray at x={x}, z={z}")
        assert np.all(lt > 0)


def test_layer_thickness_is_realistic(ph):
    def total(x, z):
        p = _ray_from_front(ph, x, z)
        return ph.tissue_thickness(p[None], ANTERIOR[None])[0]

    assert 5.0 <= total(0, 50) <= 7.5  # forehead
    assert 10.0 <= total(38, -40) <= 18.0  # cheek
    assert 10.0 <= total(0, -56) <= 18.0  # upper lip
    assert 10.0 <= total(0, -69) <= 18.0  # lower lip
    assert 8.0 <= total(0, -88) <= 15.0  # chin
    p = _ray_from_front(ph, 25, 40)
    skin, fat, muscle = ph.layer_thickness(p[None], ANTERIOR[None])[0]
    assert 1.3 <= skin <= 2.0 and fat > 1.5 and muscle > 1.0


def test_layer_thickness_nan_without_bone_and_sum(ph):
    tip = _ray_from_front(ph, 0, -36)
    pts = np.array([tip, _ray_from_front(ph, 38, -40)])
    dirs = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])  # outward from the nose: no bone
    lt = ph.layer_thickness(pts, dirs)
    assert np.all(np.isnan(lt[0])) and np.all(np.isfinite(lt[1]))
    tt = ph.tissue_thickness(pts, dirs)
    assert np.isnan(tt[0]) and tt[1] == pytest.approx(lt[1].sum())
    with pytest.raises(ValueError):
        ph.layer_thickness(pts, dirs[:1])


# --------------------------------------------------------------------------- variants

from craniosim.phantom import JAW_CLASSES, PhantomVariant, ground_truth_landmarks, phantom_variant  # noqa: E402


def test_variant_zero_is_the_original_phantom():
    import hashlib

    assert phantom_variant(0) == PhantomVariant()
    a, b = make_phantom(spacing=2.0), make_phantom(spacing=2.0, variant=0)
    np.testing.assert_array_equal(a.volume.hu, b.volume.hu)
    # sha256 of labels + mandible mask at 2 mm, recorded from the phantom before variants existed
    h = hashlib.sha256(b.labels.tobytes() + b.mandible_mask.tobytes()).hexdigest()
    assert h == "8fdbb1654a8f60376dcf32f8a6aa6566c4d5c099866ea94c3fec09672fac09f4"
    assert b.variant == 0 and b.lip_z == LIP_Z and b.volume.metadata["series_description"] == "craniosim phantom"


def test_variant_parameters_are_deterministic_and_spread():
    params = [phantom_variant(n) for n in range(1, 31)]
    assert params == [phantom_variant(n) for n in range(1, 31)]
    assert [p.jaw_class for p in params[:3]] == ["II", "III", "I"]
    for p in params:
        assert p.jaw_class == JAW_CLASSES[p.variant % 3]
        assert 0.93 <= p.scale <= 1.07 and -1.5 <= p.soft_mm <= 3.0 and 0.8 <= p.fat_factor <= 1.3
        assert 23.0 <= p.arch_mm <= 27.0 and 13.0 <= p.crown_mm <= 18.0
        lo, hi = {"I": (-1.0, 1.0), "II": (2.5, 4.5), "III": (-6.0, -3.0)}[p.jaw_class]
        assert lo <= p.mandible_mm <= hi
    scales = np.array([p.scale for p in params])
    assert scales.max() - scales.min() > 0.1  # the sizes really vary
    with pytest.raises(InputError):
        phantom_variant(-1)
    with pytest.raises(InputError):
        make_phantom(spacing=3.0, variant=1.5)


def test_variant_volume_follows_its_parameters():
    a, b = make_phantom(spacing=3.0, variant=4), make_phantom(spacing=3.0, variant=4)
    np.testing.assert_array_equal(a.volume.hu, b.volume.hu)
    p = a.params
    np.testing.assert_allclose(a.volume.origin, BOUNDS[:, 0] * p.scale)
    assert a.lip_z == pytest.approx(LIP_Z * p.scale)
    assert a.labels.shape != make_phantom(spacing=3.0).labels.shape  # scale 1.022: a larger grid
    # voxels are the variant's analytic labels
    rng = np.random.default_rng(2)
    kji = np.stack([rng.integers(0, n, 5000) for n in a.labels.shape], axis=1)
    pts = a.volume.index_to_lps(kji[:, ::-1].astype(float))
    np.testing.assert_array_equal(label_at(pts, 4), a.labels[tuple(kji.T)])


@pytest.mark.parametrize("variant", [1, 2, 5])
def test_variant_ground_truth_lies_on_the_variant(variant):
    p = phantom_variant(variant)
    gt, gt0 = ground_truth_landmarks(variant), ground_truth_landmarks(0)
    s, e = p.scale, 0.3 * p.scale
    lab = lambda q: int(label_at(np.asarray(q, float)[None], variant)[0])  # noqa: E731
    # the chin's bony front: bone just behind pogonion, soft tissue just in front
    assert lab(gt["pogonion"] + [0, e, 0]) == 4 and lab(gt["pogonion"] - [0, e, 0]) != 4
    # incisal edges: tooth just above / below, not in front
    assert lab(gt["upper_incisor"] + [0, e, e]) == 5 and lab(gt["upper_incisor"] + [0, -e, e]) != 5
    assert lab(gt["lower_incisor"] + [0, e, -e]) == 5 and lab(gt["lower_incisor"] + [0, -e, -e]) != 5
    # soft chin on the skin surface
    assert lab(gt["soft_pogonion"] + [0, e, 0]) != 0 and lab(gt["soft_pogonion"] - [0, e, 0]) == 0
    # the jaw relation: the lower incisors sit mandible_mm behind the upper ones (scaled)
    overjet = gt["lower_incisor"][1] - gt["upper_incisor"][1]
    assert overjet == pytest.approx(s * p.mandible_mm, abs=0.5 * s)
    assert (overjet > 1.0) if p.jaw_class == "II" else (overjet < -1.0) if p.jaw_class == "III" else True
    # facial soft tissue at the chin: thicker by soft_mm (before scaling) than the original
    t, t0 = gt["pogonion"][1] - gt["soft_pogonion"][1], gt0["pogonion"][1] - gt0["soft_pogonion"][1]
    assert t / s - t0 == pytest.approx(p.soft_mm, abs=0.6)
    assert gt["occlusal_z"][0] == pytest.approx(LIP_Z * s)


def test_variant_mandible_is_separate_and_segmented():
    from craniosim.segment import PIECE_MANDIBLE, segment

    ph = make_phantom(spacing=1.25, variant=2)  # class III
    lab, _ = ndi.label(ph.bone_mask, structure=np.ones((3, 3, 3)))
    ids = np.unique(lab[ph.mandible_mask])
    assert ids.size == 1 and np.count_nonzero(lab == ids[0]) == ph.mandible_mask.sum()
    seg = segment(ph.volume)
    mand = seg.pieces == PIECE_MANDIBLE
    dice = 2 * np.count_nonzero(mand & ph.mandible_mask) / (mand.sum() + ph.mandible_mask.sum())
    assert dice > 0.97


@pytest.mark.parametrize("spacing,variant", [(4.0, 0), (2.5, 2)])
def test_sampling_half_in_a_child_gives_the_same_volume(monkeypatch, spacing, variant):
    """make_phantom samples the upper half of its blocks in a forked child: bit for bit
    the volume sampled all in this process."""
    forked = make_phantom(spacing, variant)
    monkeypatch.setenv("CRANIOSIM_FORK", "0")
    here = make_phantom(spacing, variant)
    assert np.array_equal(forked.volume.hu, here.volume.hu)
    assert np.array_equal(forked.labels, here.labels)


def test_masks_are_made_from_the_material_codes_once():
    """labels, bone_mask and mandible_mask are made from the material codes when first
    asked for, once: bone is labels 4 and 5, the mandible is bone, and each tissue's HU
    is the one of the module notes."""
    ph = make_phantom(spacing=4.0)
    assert "labels" not in vars(ph) and "bone_mask" not in vars(ph)  # nothing made ahead
    labels = ph.labels
    assert labels is ph.labels and labels.dtype == np.uint8 and labels.shape == ph.codes.shape
    np.testing.assert_array_equal(ph.bone_mask, (labels == 4) | (labels == 5))
    assert ph.mandible_mask.any() and not (ph.mandible_mask & ~ph.bone_mask).any()
    hu = ph.volume.hu
    assert set(np.unique(hu[labels == 0]).tolist()) == {-1000.0}
    assert set(np.unique(hu[labels == 5]).tolist()) == {2000.0}


def test_a_block_with_an_axis_not_ascending_gets_the_same_codes():
    """A grid block's axes are tested by bisection when they ascend; given descending,
    each shape masks the points one by one: the same codes, flipped."""
    from craniosim.phantom import _anatomy

    an = _anatomy(0)
    xs = np.linspace(-30.0, 30.0, 23, dtype=np.float32)
    ys = np.linspace(-100.0, -60.0, 19, dtype=np.float32)
    zs = np.linspace(-90.0, -40.0, 17, dtype=np.float32)
    up = an.materials(xs[None, None, :], ys[None, :, None], zs[:, None, None])
    down = an.materials(xs[None, None, ::-1], ys[None, :, None], zs[:, None, None])
    assert len(np.unique(up)) > 3  # skin, fat, muscle, bone, teeth, air around the mouth
    np.testing.assert_array_equal(down, up[:, :, ::-1])


# --------------------------------------------------------------------------- the voxels' cache


def _same_phantom(a, b) -> bool:
    return (np.array_equal(a.codes, b.codes) and np.array_equal(a.volume.hu, b.volume.hu)
            and a.volume.hu.dtype == b.volume.hu.dtype and np.array_equal(a.volume.origin, b.volume.origin)
            and np.array_equal(a.volume.spacing, b.volume.spacing) and a.lip_z == b.lip_z
            and np.array_equal(a.stomion, b.stomion) and np.array_equal(a.lower_centre, b.lower_centre))


def test_cached_phantom_is_the_sampled_one_and_is_read_without_sampling(tmp_path, monkeypatch):
    import craniosim.phantom as P

    sampled = make_phantom(spacing=3.0, variant=2)
    first = make_phantom(spacing=3.0, variant=2, cache=tmp_path)  # sampled and stored
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 1 and files[0].startswith("phantom-v2-3mm-") and files[0].endswith(".npy")
    assert _same_phantom(first, sampled)

    def no_sampling(*args):
        raise AssertionError("sampled although cached")

    monkeypatch.setattr(P, "_sample_blocks", no_sampling)
    again = make_phantom(spacing=3.0, variant=2, cache=tmp_path)
    assert _same_phantom(again, sampled)
    assert sorted(p.name for p in tmp_path.iterdir()) == files
    with pytest.raises(AssertionError, match="sampled although cached"):
        make_phantom(spacing=3.0, variant=2)  # no cache: sampled
    with pytest.raises(AssertionError, match="sampled although cached"):
        make_phantom(spacing=3.0, variant=1, cache=tmp_path)  # another variant: its own file


@pytest.mark.parametrize("damage", ["flip", "truncate", "not_npy", "wrong_shape"])
def test_a_damaged_cache_file_is_sampled_again_and_replaced(tmp_path, damage):
    sampled = make_phantom(spacing=3.0)
    make_phantom(spacing=3.0, cache=tmp_path)
    (path,) = tmp_path.iterdir()
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[-100] ^= 1  # a voxel's code: the CRC-32 in the name tells
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "not_npy":
        data = bytearray(b"not a numpy file")
    else:
        np.save(path, np.zeros((3, 4, 5), np.uint8))
        data = bytearray(path.read_bytes())
    path.write_bytes(bytes(data))
    again = make_phantom(spacing=3.0, cache=tmp_path)
    assert _same_phantom(again, sampled)
    (new,) = tmp_path.iterdir()
    assert new.name == path.name and new.read_bytes() != bytes(data)


def test_the_cache_keeps_others_files_drops_its_stale_ones_and_survives_an_unwritable_folder(tmp_path):
    theirs = tmp_path / "notes.txt"
    theirs.write_text("kept")
    stale = tmp_path / "phantom-v0-3mm-0000000000000000-00000000.npy"  # another source's copy
    stale.write_bytes(b"old")
    other_spacing = tmp_path / "phantom-v0-2mm-0000000000000000-00000000.npy"
    other_spacing.write_bytes(b"old")
    make_phantom(spacing=3.0, cache=tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert "notes.txt" in names and other_spacing.name in names and stale.name not in names
    assert sum(n.startswith("phantom-v0-3mm-") for n in names) == 1
    blocked = tmp_path / "a_file"
    blocked.write_text("x")
    ph = make_phantom(spacing=3.0, cache=blocked / "cache")  # cannot be made: sampled, nothing written
    assert _same_phantom(ph, make_phantom(spacing=3.0))
    assert blocked.read_text() == "x" and not list(tmp_path.glob("**/.phantom*"))
