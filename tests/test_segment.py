"""Segmentation: head mask clean-up, bone, the automatic and the plane-based
mandible, on the phantom (against its ground truth) and on the real CTs."""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.errors import InputError
from craniosim.segment import (
    PIECE_MANDIBLE,
    PIECE_SKULL,
    Segmentation,
    _components,
    fill_holes_slices,
    segment,
)
from craniosim.volume import Volume


def _dice(a: np.ndarray, b: np.ndarray) -> float:
    return 2.0 * np.count_nonzero(a & b) / (np.count_nonzero(a) + np.count_nonzero(b))


def test_phantom_masks_match_ground_truth(phantom, phantom_seg):
    seg = phantom_seg
    assert isinstance(seg, Segmentation)
    lab = phantom.labels
    tissue = (lab >= 1) & (lab <= 5)
    assert np.mean(seg.head[tissue]) > 0.999
    assert np.mean(seg.head[lab == 6]) > 0.95  # internal air (nasal cavity, sinuses) filled
    assert np.count_nonzero(seg.head & (lab == 0)) < 0.01 * np.count_nonzero(seg.head)
    assert _dice(seg.bone, phantom.bone_mask) > 0.99
    mand = seg.pieces == PIECE_MANDIBLE
    assert _dice(mand, phantom.mandible_mask) > 0.97
    assert np.array_equal(seg.pieces > 0, seg.bone)
    assert seg.pieces.dtype == np.uint8 and set(np.unique(seg.pieces)) == {0, PIECE_SKULL, PIECE_MANDIBLE}
    info = seg.info["mandible"]
    assert info["method"] == "auto" and info["voxels"] == np.count_nonzero(mand)
    assert seg.skin_hu == -300.0 and seg.bone_hu == 250.0


def test_foreign_objects_table_and_lines_are_dropped(phantom, phantom_seg):
    vol = phantom.volume
    hu = vol.hu.copy()
    k, j, i = np.nonzero(phantom_seg.head)
    # a table: a 3-voxel plate 3 voxels behind the head, as wide as the volume
    jb = j.max() + 4
    assert jb + 3 < hu.shape[1]
    hu[:, jb : jb + 3, :] = 200.0
    # a thin rod (tube, wire) touching the cheek and running out of the head
    kc = int(np.median(k))
    front = j[k == kc].min()
    hu[kc, 1 : front + 2, int(np.median(i))] = 100.0
    # a blob floating beside the head
    hu[kc - 3 : kc + 3, 5:11, 2:8] = 0.0
    seg = segment(Volume(hu, vol.spacing, vol.origin, vol.direction))
    extra = np.count_nonzero(seg.head & ~phantom_seg.head)
    assert extra <= 3  # at most the rod's voxel touching the skin
    assert _dice(seg.head, phantom_seg.head) > 0.9999
    assert np.array_equal(seg.pieces, phantom_seg.pieces)


def test_shoulder_cut(phantom, phantom_seg):
    vol = phantom.volume
    z_cut = phantom.lip_z - 40.0
    seg = segment(vol, shoulder_cut_z=z_cut)
    z = vol.origin[2] + vol.spacing[2] * np.arange(vol.hu.shape[0])
    assert not seg.head[z < z_cut].any()
    above = z >= z_cut + 2
    assert np.array_equal(seg.head[above], phantom_seg.head[above])
    assert seg.info["shoulder_cut_z"] == z_cut


def test_mandible_planes_override(phantom, phantom_seg):
    vol = phantom.volume
    point = np.array([0.0, 0.0, phantom.lip_z - 5.0])
    normal = np.array([0.0, 0.0, -1.0])  # everything below z = lip_z - 5
    seg = segment(vol, mandible_planes=[(point, normal)])
    mand = seg.pieces == PIECE_MANDIBLE
    assert seg.info["mandible"]["method"] == "planes"
    assert seg.info["mandible"]["voxels"] == np.count_nonzero(mand) > 1000
    k, j, i = np.nonzero(mand)
    xyz = vol.index_to_lps(np.stack([i, j, k], axis=1).astype(float))
    assert np.all((xyz - point) @ normal > 0)
    # the rule: the largest 6-connected set of bone voxels on the normal side
    z = vol.origin[2] + vol.spacing[2] * np.arange(vol.hu.shape[0])
    side = seg.bone & (z < point[2])[:, None, None]
    lab, sizes = _components(side, keep=1)
    assert np.array_equal(mand, lab == 1)
    assert np.array_equal(seg.bone, phantom_seg.bone)
    off = segment(vol, find_mandible=False)
    assert not (off.pieces == PIECE_MANDIBLE).any() and off.info["mandible"]["method"] == "none"


def test_segmentation_follows_the_patient_frame(phantom, phantom_seg):
    """The same anatomy stored with the i axis reversed (direction diag(-1, 1, 1))
    gives the same masks in the patient frame."""
    vol = phantom.volume
    ni = vol.hu.shape[2]
    origin = vol.origin + vol.direction[:, 0] * vol.spacing[0] * (ni - 1)
    flipped = Volume(vol.hu[:, :, ::-1].copy(), vol.spacing, origin, vol.direction @ np.diag([-1.0, 1.0, 1.0]))
    seg = segment(flipped)
    assert np.array_equal(seg.pieces[:, :, ::-1], phantom_seg.pieces)
    assert np.array_equal(seg.head[:, :, ::-1], phantom_seg.head)


def testfill_holes_slices():
    m = np.zeros((3, 9, 9), bool)
    m[:, 1:8, 1:8] = True
    m[:, 3:6, 3:6] = False  # a hole in every slice
    m[1, 4, 1:4] = False  # slice 1: the hole opens to the outside
    filled = fill_holes_slices(m, 0)
    assert filled[0, 4, 4] and filled[2, 4, 4]
    assert not filled[1, 4, 4] and not filled[1, 4, 0]
    # along another axis: only holes inside each (k, i) plane are filled
    assert not fill_holes_slices(m, 1)[1, 4, 4]


def test_bad_input():
    air = Volume(np.full((10, 10, 10), -1000.0, np.float32), [1, 1, 1], [0, 0, 0], np.eye(3))
    with pytest.raises(InputError, match="skin threshold"):
        segment(air)
    with pytest.raises(InputError):
        segment(Volume(np.zeros((1, 10, 10), np.float32), [1, 1, 1], [0, 0, 0], np.eye(3)))
    hu = np.full((30, 30, 30), -1000.0, np.float32)
    hu[3:27, 3:27, 3:27] = 0.0
    hu[8:22, 8:22, 8:22] = 1000.0
    box = Volume(hu, [1, 1, 1], [0, 0, 0], np.eye(3))
    with pytest.raises(InputError, match="plane 1"):
        segment(box, mandible_planes=[((0, 0, 0), (0, 0, 0))])
    seg = segment(box)  # no mandible-like component: all bone is skull
    assert seg.info["mandible"]["voxels"] == 0 and np.count_nonzero(seg.pieces == PIECE_SKULL) == 14**3


# --------------------------------------------------------------------------- real CTs


@pytest.fixture(scope="module")
def vhf(vhf_ct):
    return vhf_ct["volume"], vhf_ct["seg"]


@pytest.fixture(scope="module")
def headsq(headsq_ct):
    return headsq_ct["volume"], headsq_ct["seg"]


@pytest.mark.parametrize("case", ["vhf", "headsq"])
def test_real_ct_segmentation(case, request):
    vol, seg = request.getfixturevalue(case)
    box = tuple(slice(a, b) for a, b in seg.info["bbox_kji"])
    head = seg.head[box]
    assert np.count_nonzero(seg.head) == np.count_nonzero(head)
    _, sizes = _components(head, keep=1)
    assert sizes.size == 1  # one head, foreign objects dropped
    assert np.array_equal(fill_holes_slices(head, 0), head)  # no enclosed air left
    vv = float(np.prod(vol.spacing))
    assert np.count_nonzero(head) * vv > 1.5e6
    mand = seg.pieces == PIECE_MANDIBLE
    info = seg.info["mandible"]
    assert info["method"] == "auto" and info["voxels"] == np.count_nonzero(mand)
    assert 15e3 < info["volume_mm3"] < 120e3
    # the mandible is below the skull's centroid and in front of the spine
    k, j, i = np.nonzero(mand)
    m_xyz = vol.index_to_lps(np.stack([i, j, k], axis=1)[::10].astype(float))
    k, j, i = np.nonzero(seg.pieces == PIECE_SKULL)
    s_xyz = vol.index_to_lps(np.stack([i, j, k], axis=1)[::50].astype(float))
    assert m_xyz[:, 2].mean() < s_xyz[:, 2].mean()
    assert m_xyz[:, 1].min() < np.median(s_xyz[:, 1])  # the chin is in front
    assert m_xyz[:, 1].min() < s_xyz[:, 1].min() + 40
    assert not (seg.bone & ~seg.head).any()


def test_vhf_table_and_lines_outside(vhf):
    vol, seg = vhf
    # the CT table lies at rows j >= 440 in the lowest slices: not part of the head
    assert (vol.hu[:8, 440:, :] > -300).any()
    assert not seg.head[:, 440:, :].any()
    # small bright lines and fragments are not bone
    _, sizes = _components(seg.bone, keep=1)
    assert np.all(sizes * np.prod(vol.spacing) >= seg.info["bone"]["min_bone_mm3"])


def test_cross_erosion_and_dilation_equal_scipys():
    """The shifted-AND erosion and shifted-OR dilation give scipy.ndimage's masks exactly."""
    from scipy import ndimage as ndi

    from craniosim.segment import dilate6, erode6

    cross = ndi.generate_binary_structure(3, 1)
    rng = np.random.default_rng(7)
    for shape in ((1, 5, 5), (4, 7, 9), (30, 20, 12)):
        for p in (0.3, 0.8, 0.97):
            m = rng.random(shape) < p
            for it in (1, 2):
                assert np.array_equal(erode6(m, it), ndi.binary_erosion(m, cross, iterations=it)), (shape, p, it)
            assert np.array_equal(dilate6(m), ndi.binary_dilation(m, cross)), (shape, p)



def test_on_head_gets_the_head_mask_crop(phantom, phantom_seg):
    """segment(on_head=...) hands out the head mask crop (and its first voxel) once."""
    seen = []
    seg = segment(phantom.volume, on_head=lambda head, start: seen.append((head.copy(), start)))
    (head, start), = seen
    box = tuple(slice(a, b) for a, b in seg.info["bbox_kji"])
    assert start == tuple(s.start for s in box)
    assert np.array_equal(head, seg.head[box]) and np.array_equal(seg.head, phantom_seg.head)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_fill_holes_slices_matches_scipy_per_slice(axis):
    """Every slice filled as scipy's 2-D binary_fill_holes fills it (4-connected background)."""
    from scipy import ndimage as ndi

    rng = np.random.default_rng(axis)
    m = ndi.binary_opening(rng.random((9, 23, 31)) < 0.55)
    expect = np.stack([ndi.binary_fill_holes(s) for s in np.moveaxis(m, axis, 0)], axis=0)
    assert np.array_equal(fill_holes_slices(m, axis), np.moveaxis(expect, 0, axis))


def _itk_components(mask: np.ndarray, keep: int) -> tuple[np.ndarray, np.ndarray]:
    """The labelling as SimpleITK's own filters clip it (relabel, Minimum, Cast, 255 above keep)."""
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(mask.view(np.uint8))
    relabel = sitk.RelabelComponentImageFilter()
    relabel.SetSortByObjectSize(True)
    lab = relabel.Execute(sitk.ConnectedComponent(img, False))
    out = sitk.GetArrayFromImage(sitk.Cast(sitk.Minimum(lab, min(keep + 1, 255)), sitk.sitkUInt8))
    if keep < 254:
        out[out == keep + 1] = 255
    return out, np.asarray(relabel.GetSizeOfObjectsInPixels(), dtype=np.int64)


def test_components_are_itks_labelling_with_ties():
    """Many components of equal size (single voxels, pairs): the labels and sizes are
    ITK's, whatever ``keep``; the largest component is the one labelled 1."""
    from craniosim.segment import _largest_component

    rng = np.random.default_rng(3)
    for shape, p in (((12, 17, 19), 0.2), ((20, 30, 25), 0.35), ((6, 40, 40), 0.5)):
        m = rng.random(shape) < p
        for keep in (1, 3, 16, 254):
            lab, sizes = _components(m, keep=keep)
            ref_lab, ref_sizes = _itk_components(m, keep)
            assert lab.dtype == np.uint8 and np.array_equal(lab, ref_lab), (shape, keep)
            assert np.array_equal(sizes, ref_sizes)
        assert np.count_nonzero(sizes == 1) > 10  # ties for real
        comp, n = _largest_component(m)
        assert np.array_equal(comp, _itk_components(m, 1)[0] == 1) and n == sizes.size
    assert _components(np.zeros((3, 3, 3), bool))[1].size == 0


def test_fills_in_the_box_of_the_mask_are_the_fills_of_the_whole():
    """head_mask fills the head in its own box: a slice's holes lie inside the mask's box,
    so the padded array's fills, cropped, are the same (and nothing outside is filled)."""
    from scipy import ndimage as ndi

    from craniosim.segment import bounding_box

    rng = np.random.default_rng(11)
    m = ndi.binary_opening(rng.random((10, 25, 30)) < 0.6)
    big = np.zeros((16, 40, 44), bool)
    big[3:13, 7:32, 9:39] = m
    box = bounding_box(big, pad=1)
    for axis in (0, 1, 2):
        full = fill_holes_slices(big, axis)
        crop = fill_holes_slices(big[box], axis)
        assert np.array_equal(full[box], crop) and np.count_nonzero(full) == np.count_nonzero(crop), axis


def test_mandible_search_skips_relabelling_a_bone_in_one_piece(vhf):
    """Telling _find_mandible that the bone is one piece (vhf's is) gives the same mandible."""
    from craniosim.segment import _find_mandible, bounding_box

    vol, seg = vhf
    bb = bounding_box(seg.bone)
    n = _components(seg.bone[bb], keep=254)[1].size
    a, info_a = _find_mandible(vol, bb, vol.hu[bb], seg.bone[bb], seg.bone_hu)
    b, info_b = _find_mandible(vol, bb, vol.hu[bb], seg.bone[bb], seg.bone_hu, n_components=n)
    assert n == 1 and np.array_equal(a, b) and info_a == info_b and info_a["method"] == "auto"
    assert np.array_equal(a, seg.pieces[bb] == PIECE_MANDIBLE)


def test_components_of_a_crop_are_those_of_the_whole():
    """Labels (ties included) do not depend on empty space around the mask: the bone is
    labelled in its own box."""
    from craniosim.segment import bounding_box

    rng = np.random.default_rng(5)
    m = rng.random((9, 14, 16)) < 0.3
    big = np.zeros((15, 22, 27), bool)
    big[4:13, 3:17, 8:24] = m
    box = bounding_box(big)
    for keep in (1, 16, 254):
        whole, sizes = _components(big, keep=keep)
        crop, crop_sizes = _components(big[box], keep=keep)
        assert np.array_equal(whole[box], crop) and np.array_equal(sizes, crop_sizes), keep
        assert np.count_nonzero(whole) == np.count_nonzero(crop)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_fill_holes_in_two_threads_is_the_same(axis, monkeypatch):
    """A big mask's slices are filled in two halves at once: the same as in one piece."""
    from scipy import ndimage as ndi

    import importlib

    seg_module = importlib.import_module("craniosim.segment")  # the module, not the function
    rng = np.random.default_rng(20 + axis)
    m = ndi.binary_opening(rng.random((11, 26, 29)) < 0.55)
    one = fill_holes_slices(m, axis)
    monkeypatch.setattr(seg_module, "FILL_THREADS_MIN_VOXELS", 10)
    two = fill_holes_slices(m, axis)
    expect = np.stack([ndi.binary_fill_holes(s) for s in np.moveaxis(m, axis, 0)], axis=0)
    assert np.array_equal(one, two) and np.array_equal(two, np.moveaxis(expect, 0, axis))


def test_bounding_box_is_the_extent_of_the_true_voxels_on_every_axis():
    """The 3-D box from two projections equals each axis's own extent (np.nonzero), for
    sparse, single-voxel, edge-touching and empty masks, with and without padding."""
    from craniosim.segment import bounding_box

    rng = np.random.default_rng(7)
    masks = [rng.random((9, 13, 11)) < p for p in (0.002, 0.02, 0.5)]
    one = np.zeros((6, 7, 8), bool)
    one[5, 0, 3] = True
    masks += [one, np.zeros((4, 5, 6), bool), np.ones((3, 4, 5), bool)]
    for m in masks:
        for pad in (0, 1, 3):
            got = bounding_box(m, pad=pad)
            idx = np.nonzero(m)
            if idx[0].size == 0:
                assert got is None
                continue
            want = tuple(slice(max(int(i.min()) - pad, 0), min(int(i.max()) + pad + 1, n)) for i, n in zip(idx, m.shape))
            assert got == want, (m.shape, pad)
    assert bounding_box(np.array([[False, True], [False, False]])) == (slice(0, 1), slice(1, 2))  # 2-D too


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_refill_changed_slices_is_a_fill_of_every_slice(axis):
    """Filling again only the slices that changed since a fill across the same axis gives
    what filling every slice gives (a filled slice stays as it is), in one run of slices or
    scattered ones, and with no change at all."""
    from scipy import ndimage as ndi

    from craniosim.segment import refill_changed_slices

    rng = np.random.default_rng(10 + axis)
    m = ndi.binary_opening(rng.random((12, 21, 27)) < 0.55)
    m[3:10, 4:18, 5:23] = True  # a solid block: room for holes in every slice across it
    before = fill_holes_slices(m, axis)
    refilled = 0
    for changed in ([5], [4, 5, 6], [0, 5, 8, 11], []):
        after = before.copy()
        moved = np.moveaxis(after, axis, 0)
        for k in changed:  # punch holes into the slice (a change the first fill did not see)
            moved[k] ^= ndi.binary_erosion(moved[k], iterations=2) & (rng.random(moved[k].shape) < 0.3)
        expect = fill_holes_slices(after, axis)
        refilled += int(np.count_nonzero(expect != after))
        got = refill_changed_slices(after.copy(), before, axis)
        assert np.array_equal(got, expect), changed
    assert refilled > 0  # the changed slices had holes to fill again


def test_whole_volume_masks_are_zero_writable_and_private_to_a_fork():
    """The masks' lazily zeroed maps read as zeros, take writes, and (private) keep a
    forked child's writes out of the parent, as heap memory would."""
    import os
    import sys

    from craniosim.segment import _zeroed

    head, bone, pieces = _zeroed((5, 7, 9))
    assert head.dtype == bool and bone.dtype == bool and pieces.dtype == np.uint8
    assert not head.any() and not bone.any() and not pieces.any()
    pieces[1:3, 2:5, 4:8] = PIECE_MANDIBLE
    assert int(np.count_nonzero(pieces)) == 2 * 3 * 4
    if sys.platform.startswith("linux"):
        pid = os.fork()
        if pid == 0:  # the child writes everywhere, then leaves at once
            head[:] = True
            os._exit(0)
        os.waitpid(pid, 0)
        assert not head.any()
