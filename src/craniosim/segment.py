"""Segmentation of a head CT into skin (head) and bone masks, and bone pieces.

Masks are boolean arrays indexed like ``Volume.hu`` (``[k, j, i]``).

Pipeline (:func:`segment`):

1. head: HU > ``skin_hu`` (default :data:`SKIN_HU` = -300), optionally only above
   ``shoulder_cut_z``; one voxel of erosion detaches thin objects (CT table, lines,
   tubes), the largest component is kept and grown back; holes are filled slice by
   slice (axial, coronal, axial) so internal air (sinuses, airway, the mouth and the
   nasal cavity behind the lips and nostrils) makes no inner skin surface.
2. bone: HU > ``bone_hu`` (default :data:`BONE_HU` = 250) inside the head, without
   components under ``min_bone_mm3``.
3. pieces: the mandible split from the rest of the skull, automatically (a raised
   threshold and/or erosion until it separates at the condyles and teeth, then grown
   back inside the bone) or by cut planes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

#: Bone piece labels, used in masks, per-face labels and attachments.
PIECE_NONE = 0
PIECE_SKULL = 1  # cranium, maxilla, upper teeth: everything but the mandible
PIECE_MANDIBLE = 2
PIECE_NAMES = {PIECE_NONE: "none", PIECE_SKULL: "skull", PIECE_MANDIBLE: "mandible"}


@dataclass(eq=False)
class Segmentation:
    """Masks of one head: ``head`` (inside the skin, holes filled), ``bone`` and
    ``pieces`` (uint8 labels: 0 none, 1 skull, 2 mandible, the ``PIECE_*`` constants)."""

    head: np.ndarray
    bone: np.ndarray
    pieces: np.ndarray
    skin_hu: float
    bone_hu: float
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# Thresholds and clean-up
# ---------------------------------------------------------------------------

#: Default skin threshold (HU): between air (-1000) and fat (-100); -300 keeps the
#: air/skin boundary stable against partial volume and CT noise in air.
SKIN_HU = -300.0
#: Default bone threshold (HU): above soft tissue and muscle (< 100) and enhanced
#: vessels, below cortical bone (> 1000); 250 keeps thin facial bone.
BONE_HU = 250.0

def erode6(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """Binary erosion by the 6-connected cross, outside the array counting as empty.

    The same as ``scipy.ndimage.binary_erosion(mask, generate_binary_structure(3, 1))``
    (border value 0), as six shifted ANDs: about 10 times faster on a head CT.

    Parameters
    ----------
    mask : numpy.ndarray
        3-D boolean mask.
    iterations : int
        Times to erode.

    Returns
    -------
    numpy.ndarray
        The eroded mask (a new array).

    Examples
    --------
    >>> m = np.ones((3, 3, 3), dtype=bool)
    >>> erode6(m).sum(), int(erode6(np.pad(m, 1)).sum())
    (np.int64(1), 1)
    """
    src = np.asarray(mask, dtype=bool)
    out = src.copy()
    for n in range(int(iterations)):
        if n:
            src = out.copy()  # (the first pass reads the mask itself)
        for axis in range(3):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(1, None), slice(None, -1)
            out[tuple(lo)] &= src[tuple(hi)]
            out[tuple(hi)] &= src[tuple(lo)]
            edge = [slice(None)] * 3
            for end in (0, -1):
                edge[axis] = end
                out[tuple(edge)] = False
    return out


def dilate6(mask: np.ndarray) -> np.ndarray:
    """Binary dilation by the 6-connected cross (as ``scipy.ndimage.binary_dilation``).

    Parameters
    ----------
    mask : numpy.ndarray
        3-D boolean mask.

    Returns
    -------
    numpy.ndarray
        The dilated mask (a new array).

    Examples
    --------
    >>> m = np.zeros((3, 3, 3), dtype=bool); m[1, 1, 1] = True
    >>> int(dilate6(m).sum())
    7
    """
    src = np.asarray(mask, dtype=bool)
    out = src.copy()
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(1, None), slice(None, -1)
        out[tuple(lo)] |= src[tuple(hi)]
        out[tuple(hi)] |= src[tuple(lo)]
    return out


def bounding_box(mask: np.ndarray, pad: int = 0) -> tuple[slice, slice, slice] | None:
    """Bounding box of the True voxels, grown by ``pad`` voxels (clipped to the array).

    Parameters
    ----------
    mask : numpy.ndarray
        Boolean array (any number of dimensions).
    pad : int
        Voxels added on every side.

    Returns
    -------
    tuple of slice or None
        One slice per axis; None for an empty mask.

    Examples
    --------
    >>> m = np.zeros((5, 5, 5), dtype=bool); m[2, 1:3, 4] = True
    >>> bounding_box(m, pad=1)
    (slice(1, 4, None), slice(0, 4, None), slice(3, 5, None))
    """
    if mask.ndim == 3:  # two passes over the mask: its (k, j) and its i projections
        kj = np.any(mask, axis=2)
        occupied = (np.any(kj, axis=1), np.any(kj, axis=0), np.any(mask, axis=(0, 1)))
    else:
        occupied = tuple(np.any(mask, axis=tuple(a for a in range(mask.ndim) if a != axis)) for axis in range(mask.ndim))
    slices = []
    for axis, along in enumerate(occupied):
        nz = np.flatnonzero(along)
        if nz.size == 0:
            return None
        slices.append(slice(max(int(nz[0]) - pad, 0), min(int(nz[-1]) + pad + 1, mask.shape[axis])))
    return tuple(slices)  # type: ignore[return-value]


#: Threads each of ITK's labelling filters runs in: all cores but one (at least one). The
#: model build keeps one core busy meanwhile (the skin surface's child, imports, the other
#: half of a slice fill); on two cores a second ITK thread only adds its synchronisation
#: (measured: labelling 1.3-1.4 times slower with two). The labels do not depend on it.
ITK_THREADS = max(1, (os.cpu_count() or 1) - 1)


def _label(img):
    """ITK's 6-connected (face-connected) labelling of a uint8 image, in :data:`ITK_THREADS`:
    components numbered 1, 2, ... in the order of their first voxel."""
    import SimpleITK as sitk

    cc = sitk.ConnectedComponentImageFilter()
    cc.SetFullyConnected(False)
    cc.SetNumberOfThreads(ITK_THREADS)
    return cc.Execute(img)


def _relabelled(mask: np.ndarray):
    """6-connected components of a mask, labelled 1, 2, ... largest first (ITK's relabelling:
    equal sizes in the order of their first voxel); (the uint32 label image, voxel counts)."""
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(np.ascontiguousarray(mask).view(np.uint8))
    relabel = sitk.RelabelComponentImageFilter()
    relabel.SetSortByObjectSize(True)
    relabel.SetNumberOfThreads(ITK_THREADS)
    lab = relabel.Execute(_label(img))
    return lab, np.asarray(relabel.GetSizeOfObjectsInPixels(), dtype=np.int64)


def _components(mask: np.ndarray, keep: int = 254) -> tuple[np.ndarray, np.ndarray]:
    """6-connected components, largest first: (uint8 labels 1..keep, with 255 for
    every smaller component; voxel counts of all components)."""
    import SimpleITK as sitk

    if not mask.any():
        return np.zeros(mask.shape, dtype=np.uint8), np.zeros(0, dtype=np.int64)
    lab, sizes = _relabelled(mask)
    out = np.empty(mask.shape, dtype=np.uint8)  # labels above keep + 1 clipped to it, in one pass
    np.minimum(sitk.GetArrayViewFromImage(lab), min(int(keep) + 1, 255), out=out, casting="unsafe")
    if keep < 254:
        out[out == keep + 1] = 255
    return out, sizes


def _largest_component(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """The largest 6-connected component of a non-empty mask (of equal ones the first in
    array order, as :func:`_components` labels 1) and the number of components."""
    import SimpleITK as sitk

    lab, sizes = _relabelled(mask)
    return sitk.GetArrayViewFromImage(lab) == 1, int(sizes.size)


#: Masks of at least this many voxels are filled in two threads (half the slices each:
#: ITK's labelling runs on one core and lets go of Python's lock).
FILL_THREADS_MIN_VOXELS = 2_000_000


def fill_holes_slices(mask: np.ndarray, axis: int) -> np.ndarray:
    """Fill the holes of every 2-D slice of a mask across one array axis.

    The slices, each framed by one background pixel, are tiled into one 2-D image (one
    below the other, or side by side for the last array axis) so one 4-connected labelling
    finds the background connected to the frames; everything else is inside. A big mask
    is done in two halves of its slices at once, in two threads (the slices are independent:
    the same result).

    Parameters
    ----------
    mask : numpy.ndarray
        3-D boolean mask.
    axis : int
        The array axis the slices are taken across.

    Returns
    -------
    numpy.ndarray
        The filled mask (same shape).

    Examples
    --------
    >>> ring = np.zeros((1, 5, 5), dtype=bool); ring[0, 1:4, 1:4] = True; ring[0, 2, 2] = False
    >>> bool(fill_holes_slices(ring, 0)[0, 2, 2])
    True
    """
    m = np.moveaxis(mask, axis, 0)  # (n, r, c)
    n = m.shape[0]
    if n < 2 or m.size < FILL_THREADS_MIN_VOXELS:
        return np.moveaxis(_fill_tiled(m, axis == 2), 0, axis)
    from concurrent.futures import ThreadPoolExecutor

    half = n // 2
    out = np.empty(m.shape, dtype=bool)

    def part(lo: int, hi: int) -> None:
        out[lo:hi] = _fill_tiled(m[lo:hi], axis == 2)

    with ThreadPoolExecutor(max_workers=1) as pool:  # joined on leaving: no thread outlives the call
        other = pool.submit(part, half, n)
        part(0, half)
        other.result()
    return np.moveaxis(out, 0, axis)


def refill_changed_slices(mask: np.ndarray, before: np.ndarray, axis: int) -> np.ndarray:
    """:func:`fill_holes_slices` of ``mask`` across ``axis``, given that every slice in which
    ``mask`` equals ``before`` is filled already (``before`` was filled across ``axis``
    and ``mask`` made from it): only the slices where they differ are filled again.

    Filling the holes of a slice whose holes are filled changes nothing, so the result is
    the same as ``fill_holes_slices(mask, axis)``.

    Parameters
    ----------
    mask : numpy.ndarray
        3-D boolean mask; changed in place and returned.
    before : numpy.ndarray
        A boolean mask of the same shape whose slices across ``axis`` are filled.
    axis : int
        The array axis the slices are taken across.

    Returns
    -------
    numpy.ndarray
        ``mask`` with the holes of its changed slices filled.

    Examples
    --------
    >>> ring = np.zeros((2, 5, 5), dtype=bool); ring[:, 1:4, 1:4] = True
    >>> before = ring.copy(); ring[1, 2, 2] = False  # slice 1 changed: a hole
    >>> bool(refill_changed_slices(ring, before, 0)[1, 2, 2])
    True
    """
    others = tuple(a for a in range(3) if a != axis)
    changed = np.flatnonzero(np.any(mask != before, axis=others))
    if changed.size == 0:
        return mask
    lo, hi = int(changed[0]), int(changed[-1]) + 1
    if changed.size == hi - lo:  # one run of slices: a view, filled in one go
        index = [slice(None)] * 3
        index[axis] = slice(lo, hi)
        mask[tuple(index)] = fill_holes_slices(mask[tuple(index)], axis)
        return mask
    sel = np.take(mask, changed, axis=axis)
    index = [slice(None)] * 3
    index[axis] = changed
    mask[tuple(index)] = fill_holes_slices(sel, axis)
    return mask


def _fill_tiled(m: np.ndarray, side_by_side: bool) -> np.ndarray:
    """:func:`fill_holes_slices` of the slices ``m[0], m[1], ...`` (n, r, c): the filled (n, r, c) mask."""
    import SimpleITK as sitk

    n, r, c = m.shape
    if not side_by_side:  # the framed slices one below the other (a 2-D image of n (r + 2) rows)
        tiled = np.ones((n, r + 2, c + 2), dtype=bool)  # True = background
        np.logical_not(m, out=tiled[:, 1:-1, 1:-1])
        img = sitk.GetImageFromArray(tiled.view(np.uint8).reshape(n * (r + 2), c + 2))
    else:  # side by side (the rows of the array's last axis stay contiguous)
        tiled = np.ones((r + 2, n, c + 2), dtype=bool)
        np.logical_not(m.transpose(1, 0, 2), out=tiled[1:-1, :, 1:-1])
        img = sitk.GetImageFromArray(tiled.view(np.uint8).reshape(r + 2, n * (c + 2)))
    del tiled
    labels = _label(img)
    lab = sitk.GetArrayViewFromImage(labels)  # no copy: ``labels`` lives until the end
    inside = lab != lab[0, 0]  # the frames' component is outside, everything else inside
    if not side_by_side:
        return inside.reshape(n, r + 2, c + 2)[:, 1:-1, 1:-1]
    return inside.reshape(r + 2, n, c + 2)[1:-1, :, 1:-1].transpose(1, 0, 2)


def z_axis(volume) -> int:
    """The array axis most aligned with the patient's z (superior) axis.

    Parameters
    ----------
    volume : Volume
        The CT.

    Returns
    -------
    int
        0 (k), 1 (j) or 2 (i).
    """
    return 2 - int(np.argmax(np.abs(volume.direction[2, :])))


def y_axis(volume) -> int:
    """The array axis most aligned with the patient's y (anterior-posterior) axis.

    Parameters
    ----------
    volume : Volume
        The CT.

    Returns
    -------
    int
        0 (k), 1 (j) or 2 (i).
    """
    return 2 - int(np.argmax(np.abs(volume.direction[1, :])))


def _lps_coord(volume, axis: int, box, idx_kji: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """LPS coordinate ``axis`` (0 x, 1 y, 2 z) of voxels (k, j, i index arrays in ``box``)."""
    k, j, i = (a + s.start for a, s in zip(idx_kji, box))
    m = volume.direction * volume.spacing[None, :]
    return volume.origin[axis] + m[axis, 0] * i + m[axis, 1] * j + m[axis, 2] * k


def _above_z(volume, box, z_cut: float) -> np.ndarray:
    """Boolean [k, j, i] array over ``box``: voxel centre z (LPS mm) >= ``z_cut``."""
    m = volume.direction * volume.spacing[None, :]
    k = np.arange(box[0].start, box[0].stop, dtype=np.float32)[:, None, None]
    j = np.arange(box[1].start, box[1].stop, dtype=np.float32)[None, :, None]
    i = np.arange(box[2].start, box[2].stop, dtype=np.float32)[None, None, :]
    z = np.float32(volume.origin[2]) + np.float32(m[2, 2]) * k
    z = z + np.float32(m[2, 1]) * j + np.float32(m[2, 0]) * i
    return z >= np.float32(z_cut)


def head_mask(volume, skin_hu: float = SKIN_HU, shoulder_cut_z: float | None = None
              ) -> tuple[np.ndarray, tuple[slice, slice, slice], dict]:
    """The head: voxels above ``skin_hu``, one voxel of erosion to detach thin
    objects (table, lines, tubes, noise), the largest 6-connected component, grown
    back by one voxel inside the threshold mask, holes filled in every axial slice
    (sinuses, airway, closed mouth and any enclosed cavity), then in every coronal
    slice (nasal cavity and mouth behind the nostrils and lips, which stay open), and
    once more in axial slices. Returns the mask over
    its bounding box, the box (k, j, i slices) and info.

    Parameters
    ----------
    volume : Volume
        The CT.
    skin_hu : float, optional
        Skin threshold, HU.
    shoulder_cut_z : float, optional
        Height (mm) below which the head is cut off, if given.

    Returns
    -------
    (numpy.ndarray, tuple of slice, dict)
        Mask over the bounding box, the box and info.
    """
    from .errors import InputError

    hu = volume.hu
    body = hu > np.float32(skin_hu)
    if shoulder_cut_z is not None:
        full = (slice(0, hu.shape[0]), slice(0, hu.shape[1]), slice(0, hu.shape[2]))
        body &= _above_z(volume, full, float(shoulder_cut_z))
    box = bounding_box(body, pad=1)
    if box is None:
        raise InputError(f"no voxel above the skin threshold {skin_hu:g} HU: not a CT of a head (or wrong rescale)")
    sub = body[box]
    del body
    eroded = erode6(sub)
    eb = bounding_box(eroded)
    if eb is None:
        eroded, eb = sub, tuple(slice(0, n) for n in sub.shape)
    # labelled in the eroded mask's own box (the CT table's thin parts are gone): the same
    # components in the same (array) order, fewer voxels
    comp, n_components = _largest_component(eroded[eb])
    del eroded
    # grown back by one voxel in the component's box widened by 2 voxels (clipped to ``sub``),
    # which holds the head and the one voxel of padding around it
    cb = bounding_box(comp)
    region = tuple(slice(max(e.start + c.start - 2, 0), min(e.start + c.stop + 2, n))
                   for e, c, n in zip(eb, cb, sub.shape))
    comp_r = np.zeros([r.stop - r.start for r in region], dtype=bool)
    comp_r[tuple(slice(e.start + c.start - r.start, e.start + c.stop - r.start)
                 for e, c, r in zip(eb, cb, region))] = comp[cb]
    del comp
    head = dilate6(comp_r) & sub[region]
    dropped = int(np.count_nonzero(sub) - np.count_nonzero(head))
    del comp_r
    # shrink the box to the head before filling: a slice's holes lie within its mask's
    # bounding box, so the fills (and the box of their result) are the same in it
    inner = bounding_box(head, pad=1)
    head = head[inner]
    box = tuple(slice(b.start + r.start + s.start, b.start + r.start + s.stop) for b, r, s in zip(box, region, inner))
    # fill holes in axial slices (sinuses, airway, mouth closed in the slice), then in
    # coronal slices (the nasal cavity and mouth behind the nostrils and the lips)
    head = fill_holes_slices(head, z_axis(volume))
    axial = fill_holes_slices(head, y_axis(volume))
    # holes the coronal pass closed off: only in the axial slices it changed (every other
    # one is as the first axial pass filled it, and filling a filled slice changes nothing)
    # (in C order: the coronal pass leaves the mask in its slices' order, which every
    # later pass over the head would read across)
    head = refill_changed_slices(np.ascontiguousarray(axial), head, z_axis(volume))
    info = {"components": n_components, "dropped_voxels": dropped, "voxels": int(np.count_nonzero(head))}
    return head, box, info  # type: ignore[return-value]


# ---------------------------------------------------------------------------
# Bone and the mandible
# ---------------------------------------------------------------------------

#: Search schedule for the automatic mandible split: (HU above ``bone_hu``, erosion
#: in voxels). Tried in order until a mandible-like component separates.
MANDIBLE_SCHEDULE = ((0, 0), (0, 1), (150, 0), (150, 1), (350, 0), (350, 1), (550, 0), (550, 1),
                     (750, 0), (750, 1), (1000, 0))


def _component_stats(volume, box, lab: np.ndarray, sizes: np.ndarray, n: int, voxel_mm3: float) -> list[dict]:
    """LPS extents and centroids of the ``n`` largest labelled components (from at most
    about 20 000 of each one's voxels, every ``step``-th in array order)."""
    out = []
    flat = lab.ravel()
    voxels = np.flatnonzero((flat >= 1) & (flat <= n))  # one pass for all labels, array order
    labels = flat[voxels]
    order = np.argsort(labels, kind="stable")  # grouped by label, array order kept within
    voxels, labels = voxels[order], labels[order]
    ends = np.searchsorted(labels, np.arange(1, n + 2))
    for label in range(1, min(n, sizes.size) + 1):
        own = voxels[ends[label - 1]:ends[label]]
        if own.size == 0:
            continue
        step = max(1, own.size // 20000)
        idx = np.unravel_index(own[::step], lab.shape)
        x, y, z = (_lps_coord(volume, ax, box, idx) for ax in range(3))
        out.append({"label": label, "volume_mm3": float(sizes[label - 1] * voxel_mm3),
                    "x": (float(x.min()), float(x.max())), "y_min": float(y.min()),
                    "z": (float(z.min()), float(z.max())), "centroid": (float(x.mean()), float(y.mean()), float(z.mean()))})
    return out


def _pick_mandible(stats: list[dict], y_front: float) -> dict | None:
    """The mandible among components (largest first; the first is the skull):
    at least 3 cm³ and 50 mm wide (x), reaching within 40 mm of the most anterior
    bone (y), centroid below the skull's; of those with at least 30 % of the
    largest such volume, the lowest."""
    if len(stats) < 2:
        return None
    skull = stats[0]
    cands = [c for c in stats[1:]
             if c["volume_mm3"] >= 3000.0 and c["x"][1] - c["x"][0] >= 50.0
             and c["y_min"] <= y_front + 40.0 and c["centroid"][2] < skull["centroid"][2]]
    if not cands:
        return None
    vmax = max(c["volume_mm3"] for c in cands)
    cands = [c for c in cands if c["volume_mm3"] >= 0.3 * vmax]
    return min(cands, key=lambda c: c["centroid"][2])


def _grow_pieces(bone: np.ndarray, core_m: np.ndarray, core_s: np.ndarray, n_iter: int) -> np.ndarray:
    """Split ``bone`` into mandible (True) and the rest by growing the two cores
    alternately, one 6-connected voxel layer at a time inside ``bone``; voxels not
    reached after ``n_iter`` layers go to the nearest labelled voxel; finally only
    the mandible part connected to its core is kept."""
    lab = np.zeros(bone.shape, dtype=np.uint8)
    lab[core_s & bone] = 1
    lab[core_m & bone] = 2
    free = bone & (lab == 0)
    for it in range(n_iter):
        changed = False
        for value in ((2, 1) if it % 2 == 0 else (1, 2)):
            grow = dilate6(lab == value) & free
            if grow.any():
                lab[grow] = value
                free &= ~grow
                changed = True
        if not changed:
            break
    if free.any() and (lab > 0).any():
        from scipy import ndimage as ndi  # only here: a slow import the phantom does not need

        nearest = ndi.distance_transform_edt(lab == 0, return_distances=False, return_indices=True)
        lab[free] = lab[tuple(n[free] for n in nearest)]
        del nearest
    mand = lab == 2
    comp, _ = _components(mand)
    touching = np.unique(comp[core_m & mand])
    touching = touching[touching > 0]
    return np.isin(comp, touching) & mand


def _find_mandible(volume, box, hu: np.ndarray, bone: np.ndarray, bone_hu: float,
                   n_components: int | None = None) -> tuple[np.ndarray | None, dict]:
    """Automatic mandible: raise the threshold and/or erode the bone
    (:data:`MANDIBLE_SCHEDULE`) until a mandible-like component separates from the
    skull, then grow it back inside the bone mask (:func:`_grow_pieces`).
    ``n_components``: the number of 6-connected components of ``bone``, if known (a
    bone in one piece skips labelling it again at the first step)."""
    voxel_mm3 = float(np.prod(volume.spacing))
    idx = np.nonzero(bone)
    step = max(1, idx[0].size // 200000)
    y_front = float(_lps_coord(volume, 1, box, tuple(a[::step] for a in idx)).min())
    for extra, erosion in MANDIBLE_SCHEDULE:
        if not extra and not erosion and n_components is not None and n_components < 2:
            continue  # the bone as it is: one piece, as labelling it would find
        mask = bone & (hu > np.float32(bone_hu + extra)) if extra else bone
        if erosion:
            mask = erode6(mask, erosion)
        lab, sizes = _components(mask, keep=16)
        if sizes.size < 2:
            continue
        stats = _component_stats(volume, box, lab, sizes, 16, voxel_mm3)
        pick = _pick_mandible(stats, y_front)
        if pick is None:
            continue
        core_m = lab == pick["label"]
        core_s = (lab > 0) & ~core_m
        # grow back in a box around the mandible core, 15 mm margin
        margin = np.ceil(15.0 / volume.spacing[::-1]).astype(int)
        cb = bounding_box(core_m)
        cb = tuple(slice(max(s.start - m, 0), min(s.stop + m, n)) for s, m, n in zip(cb, margin, bone.shape))
        n_iter = int(np.ceil(4.0 / float(volume.spacing.min()))) + 1
        mand = np.zeros(bone.shape, dtype=bool)
        mand[cb] = _grow_pieces(bone[cb], core_m[cb], core_s[cb], n_iter)
        info = {"method": "auto", "threshold_hu": float(bone_hu + extra), "erosion_voxels": int(erosion),
                "core_voxels": int(np.count_nonzero(core_m)),
                "voxels": int(np.count_nonzero(mand)),
                "volume_mm3": float(np.count_nonzero(mand) * voxel_mm3),
                "z_range_mm": list(pick["z"]), "width_mm": float(pick["x"][1] - pick["x"][0])}
        return mand, info
    return None, {"method": "auto", "found": False, "voxels": 0}


def _zeroed(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed head, bone (bool) and pieces (uint8) arrays whose pages come in when written.

    Each is an anonymous memory map: the kernel's zero pages until a page is written (the
    masks' box, about half of a head CT's pages), nothing to clear or fault in for the rest
    (pages read there read as zeros). Taken from the C heap instead (:mod:`craniosim.heap`)
    every page would be cleared once and, after the skin surface's child is forked,
    copied again where the box is written (the child shares the pages).
    """
    import mmap

    out = []
    n = int(np.prod(shape))
    for dtype in (np.bool_, np.bool_, np.uint8):
        if n == 0 or not hasattr(mmap, "MAP_PRIVATE"):  # (no private maps here: the C heap's zeros)
            out.append(np.zeros(shape, dtype=dtype))
            continue
        # private: a forked child's writes stay its own (copy-on-write), as with heap memory
        out.append(np.frombuffer(mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE), dtype=dtype).reshape(shape))
    return out[0], out[1], out[2]


def _parse_planes(planes) -> list[tuple[np.ndarray, np.ndarray]]:
    """Validate cut planes: a sequence of (point, normal), each 3 finite numbers."""
    from .errors import InputError

    out = []
    for n_plane, plane in enumerate(planes):
        try:
            point, normal = (np.asarray(a, dtype=np.float64).reshape(3) for a in plane)
        except (TypeError, ValueError):
            raise InputError(f"mandible plane {n_plane + 1}: expected (point, normal), each 3 numbers") from None
        if not np.all(np.isfinite(point)) or not np.all(np.isfinite(normal)) or np.linalg.norm(normal) == 0:
            raise InputError(f"mandible plane {n_plane + 1}: point and normal must be finite, normal non-zero")
        out.append((point, normal))
    return out


def _mandible_from_planes(volume, box, bone: np.ndarray, planes) -> tuple[np.ndarray, dict]:
    """Bone voxels whose centres lie on the normal side of every plane,
    (x - point) · normal > 0, then the largest 6-connected component of those."""
    keep = bone.copy()
    idx = np.nonzero(bone)
    pos = np.stack([_lps_coord(volume, ax, box, idx) for ax in range(3)], axis=1)
    side = np.ones(pos.shape[0], dtype=bool)
    for point, normal in planes:
        side &= (pos - point) @ normal > 0
    keep[idx] = side
    lab, sizes = _components(keep, keep=1)
    mand = lab == 1
    info = {"method": "planes", "planes": [[p.tolist(), n.tolist()] for p, n in planes],
            "voxels": int(np.count_nonzero(mand)),
            "volume_mm3": float(np.count_nonzero(mand) * np.prod(volume.spacing))}
    return mand, info


def segment(volume, *, skin_hu: float = SKIN_HU, bone_hu: float = BONE_HU,
            shoulder_cut_z: float | None = None, mandible_planes=None,
            min_bone_mm3: float = 1500.0, find_mandible: bool = True, on_head=None) -> Segmentation:
    """Segment a head CT into head (inside the skin), bone and bone pieces.

    * head: HU > ``skin_hu`` (default -300), optionally only at LPS z >=
      ``shoulder_cut_z`` mm; thin objects detached by one voxel of erosion (table,
      lines, tubes) and everything but the largest component dropped; holes in
      every axial and then every coronal slice filled (see :func:`head_mask`).
    * bone: HU > ``bone_hu`` (default 250) inside the head; components under
      ``min_bone_mm3`` (default 1.5 cm³) dropped (noise, wires and lines, calcifications,
      metal streaks, loose fragments).
    * pieces: 1 skull (everything but the mandible), 2 mandible. By default the
      mandible is found automatically (:data:`MANDIBLE_SCHEDULE`: a raised threshold
      and/or erosion until a component at least 50 mm wide, near the front and below
      the skull separates, then grown back inside the bone). ``mandible_planes``, a
      sequence of (point, normal) in LPS mm, overrides it: the mandible is the largest
      6-connected set of bone voxels with (x - point) · normal > 0 for every plane.
      ``info["mandible"]`` says how it was found and its voxel count.

    Parameters
    ----------
    volume : Volume
        The head CT (HU).
    skin_hu : float
        Air / tissue threshold (HU).
    bone_hu : float
        Bone threshold (HU).
    shoulder_cut_z : float, optional
        Drop everything below this LPS z (mm).
    mandible_planes : sequence of (point, normal), optional
        Manual mandible split (LPS mm).
    min_bone_mm3 : float
        Smallest bone component kept (mm³).
    find_mandible : bool
        Split the mandible off automatically.
    on_head : callable, optional
        Called as ``on_head(head, start_kji)`` as soon as the head mask is made (its crop
        holding all of it, and the voxel (k, j, i) of the crop's first voxel), before the
        bone is segmented: work that needs only the head (the skin surface) can start.
        ``head`` must not be changed.

    Returns
    -------
    Segmentation
        ``head``, ``bone`` and ``pieces`` masks indexed like ``volume.hu``; numbers in ``info``.

    Raises
    ------
    InputError
        For a volume that is not a 3-D head CT, or bad cut planes.

    Examples
    --------
    >>> from craniosim import make_phantom
    >>> seg = segment(make_phantom(spacing=2.0).volume)
    >>> sorted(np.unique(seg.pieces).tolist())
    [0, 1, 2]
    """
    import time

    from .errors import InputError

    hu = np.asarray(volume.hu)
    if hu.ndim != 3 or min(hu.shape) < 2:
        raise InputError(f"segment: expected a 3-D volume, got shape {hu.shape}")
    planes = _parse_planes(mandible_planes) if mandible_planes is not None else []
    t0 = time.perf_counter()
    head_sub, box, head_info = head_mask(volume, skin_hu, shoulder_cut_z)
    head, bone, pieces = _zeroed(hu.shape)  # (lazily zero: only the box's pages are written)
    if on_head is not None:
        on_head(head_sub, tuple(s.start for s in box))
    t1 = time.perf_counter()
    hu_sub = hu[box]
    bone_sub = (hu_sub > np.float32(bone_hu)) & head_sub
    voxel_mm3 = float(np.prod(volume.spacing))
    rb = bounding_box(bone_sub)  # labelled in the bone's own box: the same labels, half the voxels
    rb = rb if rb is not None else tuple(slice(0, 0) for _ in range(3))
    lab, sizes = _components(bone_sub[rb], keep=254)
    big = np.flatnonzero(sizes * voxel_mm3 >= min_bone_mm3) + 1
    big = big[big < 255]
    lut = np.zeros(256, dtype=bool)
    lut[big] = True
    bone_sub = np.zeros(bone_sub.shape, dtype=bool)
    bone_sub[rb] = lut[lab]
    del lab
    t2 = time.perf_counter()
    pieces_sub = bone_sub.astype(np.uint8) * np.uint8(PIECE_SKULL)
    bb = bounding_box(bone_sub)
    if bb is None:
        mand_info = {"method": "none", "voxels": 0}
    else:
        bbox_abs = tuple(slice(b.start + s.start, b.start + s.stop) for b, s in zip(box, bb))
        if planes:
            mand, mand_info = _mandible_from_planes(volume, bbox_abs, bone_sub[bb], planes)
        elif find_mandible:
            mand, mand_info = _find_mandible(volume, bbox_abs, hu_sub[bb], bone_sub[bb], bone_hu, int(big.size))
        else:
            mand, mand_info = None, {"method": "none", "voxels": 0}
        if mand is not None:
            pieces_sub[bb][mand] = PIECE_MANDIBLE
    t3 = time.perf_counter()
    head[box] = head_sub
    bone[box] = bone_sub
    pieces[box] = pieces_sub
    info = {
        "skin_hu": float(skin_hu), "bone_hu": float(bone_hu), "shoulder_cut_z": shoulder_cut_z,
        "bbox_kji": [[s.start, s.stop] for s in box],
        "head": head_info,
        "bone": {"voxels": int(np.count_nonzero(bone_sub)), "volume_mm3": float(np.count_nonzero(bone_sub) * voxel_mm3),
                 "components_kept": int(big.size), "min_bone_mm3": float(min_bone_mm3)},
        "mandible": mand_info,
        "timing_s": {"head": t1 - t0, "bone": t2 - t1, "mandible": t3 - t2, "total": time.perf_counter() - t0},
    }
    return Segmentation(head=head, bone=bone, pieces=pieces, skin_hu=float(skin_hu), bone_hu=float(bone_hu), info=info)
