"""Cephalometric landmarks in 3-D: the mid-sagittal plane, hard- and soft-tissue points.

Conventions: LPS millimetres; the face looks toward -y, +z is superior. Entry point:
:func:`find_cephalometry` (CT volume, its segmentation, its skin and bone surfaces) ->
:class:`Cephalometry` (plain numpy). Every landmark records whether it was
``detected`` (found by its definition), ``approximated`` (placed by a stated rule
because the CT does not show the structure, or the definition's feature is absent),
``overridden`` (given by the user, :func:`apply_overrides`, 3D Slicer markups via
:func:`read_markups` / :func:`write_markups`) or ``missing`` (e.g. outside the scan).

How it works
------------
1. **Mid-sagittal plane** (:func:`fit_midsagittal_plane`): the plane of best bilateral
   symmetry of the skin and bone vertices (above the chin), by mirroring them across a
   first plane and registering the mirror onto the original with trimmed ICP; not an
   assumed x = const. It defines the head frame: lateral ``w`` (the normal, toward the
   left), anterior ``u`` (the CT's -y in the plane), superior ``v``.
2. **Mid-sagittal section**: the head mask, the skull and mandible pieces and the
   HU tissue mask are sampled on the plane every 0.25 mm (linear interpolation,
   a 0.4-voxel Gaussian to round the voxel staircase); from them the anterior profiles
   of skin, skull and mandible (most anterior crossing per height) and their outlines.
   "Most anterior", "lowest", "highest" refer to this frame (the CT's orientation made
   orthogonal to the fitted plane; no Frankfort or natural-head-position correction).
   "Deepest point of a concavity" is the profile point farthest behind the anterior
   convex hull of the named stretch (behind the chord of its two bounding convexities).
3. **Bilateral landmarks** from the mandible's surface voxels on each side (|w| > 15 mm).

Definitions (hard tissue after Jacobson & Jacobson, *Radiographic Cephalometry: From
Basics to 3-D Imaging*, 2nd ed., Quintessence 2006; Downs, Am J Orthod 1948 for the
occlusal plane; soft tissue after Legan & Burstone, J Oral Surg 1980;38:744-751 and
Holdaway, Am J Orthod 1983; the operational rule used here follows each definition):

* **nasion (N)**: most anterior point of the frontonasal suture; here the deepest point
  of the bony profile's concavity between glabella and the nasal bones (searched 20-90
  mm above ANS, rows within 15 mm of the most anterior bone there).
* **ANS**: tip of the anterior nasal spine; walking up the anterior maxilla from the
  upper incisor until the profile falls back into the piriform aperture (stays 5 mm
  behind for 8 mm of height), the most anterior point of the last 10 mm.
* **A point (subspinale)**: deepest point of the anterior maxillary concavity between
  ANS and prosthion (above the crown when dentate).
* **upper incisor tip (incision superius)**: incisal edge of the most prominent upper
  incisor; the lowest, slightly anterior extreme of the skull piece's midline dental
  region. Where no tooth density (> :data:`TOOTH_HU`) lies within 3 mm and there is no
  overbite, the arch is edentulous and the point is **prosthion** (alveolar crest),
  said in the note. **lower incisor tip / infradentale** likewise on the mandible.
* **B point (supramentale)**: deepest point of the anterior symphyseal concavity between
  infradentale and pogonion.
* **pogonion (Pog)**: most anterior point of the bony chin (lower 55 % of the symphysis).
* **gnathion (Gn)**: midway between pogonion and menton on the chin outline; here the
  outline point farthest from the Pog-Me chord (where the bisector of the facial and
  mandibular planes meets the chin).
* **menton (Me)**: lowest point of the symphyseal outline.
* **gonion (Go) L/R**: the point of the mandibular angle on the bisector of the angle
  between the ramus tangent (through the posterior condyle) and the mandibular plane
  (tangent to the lower border through menton).
* **condylion (Co) L/R**: most superior point of the condylar head; **coronoid tip** L/R:
  most superior point of the coronoid process (the highest top 8-40 mm in front of
  the condyle, past a sigmoid notch of at least 3 mm).
* **mental foramen** L/R: not resolved by a bone threshold at clinical CT resolution, so
  always *approximated*: on the outer cortex 27 mm from the mid-sagittal plane and
  12 mm above the lower border (:data:`MENTAL_FORAMEN_LATERAL_MM`, sources there).
* **molar points** L/R and the **occlusal plane** (Downs): midway between the upper and
  lower arches 15-35 mm lateral and 20-45 mm behind the incisors; the plane passes
  through them and the incisal point (midway between the incisor tips). Approximated
  (between the ridges) for an edentulous arch.

Soft tissue (mid-sagittal skin profile):

* **soft nasion (N')**: deepest point of the soft-tissue concavity between forehead and
  nose. **pronasale (Prn)**: most anterior point of the nose.
* **subnasale (Sn)**: where the columella merges with the upper lip; the deepest point
  behind the chord pronasale-labrale superius. **soft A (A', superior labial sulcus)**:
  deepest point of the upper lip concavity between subnasale and labrale superius.
* **labrale superius (Ls)** / **labrale inferius (Li)**: most anterior point of the upper /
  lower lip (the most convex point of the stretch where the lip shows no prominence:
  approximated).
* **stomion superius / inferius (Sts, Sti)**: lowest point of the upper lip, highest point
  of the lower lip. The lips are read from the profile's notches (:func:`lip_landmarks`;
  no tooth level is used, so closed-mouth and edentulous CTs work); where the HU show an
  open slit (tissue 4 mm behind both lips) Sts and Sti are its roof and floor, with closed
  lips both are the notch's deepest point (:attr:`Cephalometry.lip_z`).
* **soft B (B', labiomental fold)**: deepest point between labrale inferius and soft
  pogonion. **soft pogonion (Pog')**: most anterior point of the soft chin (between the
  heights of menton and B point). **soft menton (Me')**: the soft chin outline directly
  below menton (along -v).

Published soft/hard movement ratios per operation: :func:`load_clinical_ratios`.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, ModelError
from .segment import PIECE_MANDIBLE, PIECE_SKULL

_NAN3 = np.full(3, np.nan)

#: Status of a landmark: found by its definition, placed by an approximation rule (the
#: CT does not show the structure), given by the user, or not found (outside the scan).
STATUSES = ("detected", "approximated", "overridden", "missing")

#: Landmark names (keys), their usual abbreviation (the markups label written) and
#: their tissue, in cephalometric order.
LANDMARKS: dict[str, tuple[str, str]] = {
    "nasion": ("N", "hard"),
    "ans": ("ANS", "hard"),
    "a_point": ("A", "hard"),
    "upper_incisor": ("UIT", "hard"),
    "lower_incisor": ("LIT", "hard"),
    "b_point": ("B", "hard"),
    "pogonion": ("Pog", "hard"),
    "gnathion": ("Gn", "hard"),
    "menton": ("Me", "hard"),
    "gonion_l": ("Go-L", "hard"),
    "gonion_r": ("Go-R", "hard"),
    "condylion_l": ("Co-L", "hard"),
    "condylion_r": ("Co-R", "hard"),
    "coronoid_l": ("Cor-L", "hard"),
    "coronoid_r": ("Cor-R", "hard"),
    "mental_foramen_l": ("MF-L", "hard"),
    "mental_foramen_r": ("MF-R", "hard"),
    "molar_l": ("Mo-L", "hard"),
    "molar_r": ("Mo-R", "hard"),
    "soft_nasion": ("N'", "soft"),
    "pronasale": ("Prn", "soft"),
    "subnasale": ("Sn", "soft"),
    "soft_a": ("A'", "soft"),
    "labrale_superius": ("Ls", "soft"),
    "stomion_superius": ("Sts", "soft"),
    "stomion_inferius": ("Sti", "soft"),
    "labrale_inferius": ("Li", "soft"),
    "soft_b": ("B'", "soft"),
    "soft_pogonion": ("Pog'", "soft"),
    "soft_menton": ("Me'", "soft"),
}
MIDLINE = tuple(k for k in LANDMARKS if not k.endswith(("_l", "_r")))


# ---------------------------------------------------------------------------------------
# the mid-sagittal plane and the head frame


@dataclass(eq=False)
class HeadFrame:
    """The mid-sagittal plane and a right-handed head frame on it (LPS mm).

    ``point`` lies on the plane, ``normal`` is its unit normal toward the patient's left
    (+x side), ``anterior`` the unit vector in the plane toward the face (the CT's -y
    made orthogonal to the normal) and ``superior`` = ``anterior`` x ``normal`` (the CT's
    +z made orthogonal to both). ``rms_mm`` is the root mean square distance between the
    mirrored points and their partners at the fit, ``pairs`` their number.
    """

    point: np.ndarray
    normal: np.ndarray
    anterior: np.ndarray
    superior: np.ndarray
    rms_mm: float = float("nan")
    pairs: int = 0

    def to_frame(self, p: np.ndarray) -> np.ndarray:
        """(n, 3) LPS points -> (n, 3) frame coordinates (lateral w, anterior u, superior v).

        Parameters
        ----------
        p : numpy.ndarray
            (n, 3) points, LPS mm.

        Returns
        -------
        numpy.ndarray
            (n, 3) frame coordinates (w, u, v), mm.
        """
        q = np.asarray(p, dtype=np.float64).reshape(-1, 3) - self.point
        return np.stack([q @ self.normal, q @ self.anterior, q @ self.superior], axis=1)

    def to_lps(self, wuv: np.ndarray) -> np.ndarray:
        """(n, 3) frame coordinates (w, u, v) -> (n, 3) LPS points.

        Parameters
        ----------
        wuv : numpy.ndarray
            (n, 3) frame coordinates, mm.

        Returns
        -------
        numpy.ndarray
            (n, 3) points, LPS mm.
        """
        f = np.asarray(wuv, dtype=np.float64).reshape(-1, 3)
        # point + w normal + u anterior + v superior, summed in that order into one array
        # (a large section's points need no more arrays than the result and one term)
        out = f[:, :1] * self.normal
        out += self.point  # (point + term: the same sum)
        term = f[:, 1:2] * self.anterior
        out += term
        np.multiply(f[:, 2:3], self.superior, out=term)
        out += term
        return out

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (mm, + toward the left) of (n, 3) points from the plane.

        Parameters
        ----------
        p : numpy.ndarray
            (n, 3) points, LPS mm.

        Returns
        -------
        numpy.ndarray
            (n,) signed distances, mm.
        """
        return (np.asarray(p, dtype=np.float64).reshape(-1, 3) - self.point) @ self.normal


def head_frame(point: np.ndarray, normal: np.ndarray, rms_mm: float = float("nan"), pairs: int = 0) -> HeadFrame:
    """The :class:`HeadFrame` of a plane given by a point and a normal (LPS mm).

    Parameters
    ----------
    point : numpy.ndarray
        (3,) a point of the mid-sagittal plane, LPS mm.
    normal : numpy.ndarray
        (3,) its normal (flipped to point left; need not be unit).
    rms_mm : float, optional
        RMS residual of the plane fit (mm), stored in the frame.
    pairs : int, optional
        Number of landmark pairs the plane was fitted to, stored in the frame.

    Returns
    -------
    HeadFrame
        The frame: anterior is the posterior-negative axis projected into the plane.
    """
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    if n[0] < 0:
        n = -n
    a = np.array([0.0, -1.0, 0.0]) - (np.array([0.0, -1.0, 0.0]) @ n) * n
    a /= np.linalg.norm(a)
    s = np.cross(a, n)
    p = np.asarray(point, dtype=np.float64).reshape(3)
    return HeadFrame(point=p, normal=n, anterior=a, superior=s, rms_mm=float(rms_mm), pairs=int(pairs))


def fit_midsagittal_plane(
    point_sets: list[np.ndarray], *, initial_x: float | None = None, keep: float = 0.7, iterations: int = 60,
    max_points: int = 6000, restarts: int = 6,
) -> HeadFrame:
    """Fit the mid-sagittal plane as the plane of best bilateral symmetry (mirror and ICP).

    The points are mirrored across a first plane (``x = initial_x``), and the mirrored
    copy is registered rigidly onto the original by iterative closest points (each
    point set, e.g. skin and bone vertices, matched within itself; one rigid motion for
    all; in each iteration the ``keep`` share of closest pairs is used, so asymmetry,
    noise and unpaired structures drop out; Kabsch's least-squares rotation; the nearest
    points exact, :class:`craniosim.nearest.WarmNearest`, each search starting from the
    last iteration's partner). The
    registered mirror gives every point ``p`` its partner ``p'``: the plane's normal is
    the principal direction of the differences ``p - p'`` and the plane passes through
    the mean of the midpoints along it. The mirror-then-register map is an improper
    isometry; for a symmetric head it is the reflection across the symmetry plane.

    Parameters
    ----------
    point_sets : list of (n, 3) arrays, LPS mm; each matched within itself.
    initial_x : first plane x = ``initial_x`` (mm); default the median x of all points.
    keep : share (0..1) of the closest pairs used in each ICP iteration.
    iterations : ICP iterations (stops earlier when the motion changes < 1e-4 mm).
    restarts : the mirror is rebuilt across the refitted plane and registered again, up
        to this many times (until the plane moves < 0.01 mm), which removes the bias
        of nearest-point matching toward the first plane.
    max_points : each set is subsampled evenly to at most this many points.

    Returns
    -------
    HeadFrame of the fitted plane; ``rms_mm`` is the RMS distance of the kept pairs
    after registration (how symmetric the head is), ``pairs`` their number.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t, c = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(-1, 1, 4000)
    >>> s = np.sqrt(1 - c**2)
    >>> egg = np.stack([60 * s * np.cos(t), 80 * s * np.sin(t) + 10 * c**2, 70 * c + 5 * s * np.sin(t)], 1)
    >>> f = fit_midsagittal_plane([egg + [10.0, 0, 0]], initial_x=16.0)  # symmetric about x = 10
    >>> round(float(f.point @ f.normal), 1), round(float(f.normal[0]), 3)
    (10.0, 1.0)
    """
    from .nearest import WarmNearest, keep_pairs

    sets = []
    for p in point_sets:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] > max_points:
            p = p[np.linspace(0, p.shape[0] - 1, max_points).astype(np.int64)]
        if p.shape[0] >= 10:
            sets.append(p)
    if not sets:
        raise ModelError("no points to fit the mid-sagittal plane to")
    trees = [WarmNearest(p) for p in sets]  # exact; each query starts from the last answer
    allp = np.vstack(sets)
    n = np.array([1.0, 0.0, 0.0])
    d = float(np.median(allp[:, 0])) if initial_x is None else float(initial_x)
    rr = np.zeros(1)

    from concurrent.futures import ThreadPoolExecutor

    def near(pm, tree, rot, tr):
        """One set under the current map: (moved points, distances and indices of their
        nearest points, the ``keep`` quantile of the distances)."""
        m = pm @ rot.T + tr
        dist, j = tree.query(m)
        return m, dist, j, np.quantile(dist, keep)

    # in each iteration the sets are matched at once, the later ones in a second thread
    # (the nearest-point kernel and numpy's partition let go of Python's lock); then, set
    # by set in order (the first set's while the thread still works), the pairs within
    # the quantile are gathered into one array
    # (keep_pairs: the rows ``m[sel]``, ``p[j[sel]]``, ``dist[sel]`` would give, stacked)
    rows = sum(p.shape[0] for p in sets)
    pair_a, pair_b, pair_r = np.empty((rows, 3)), np.empty((rows, 3)), np.empty(rows)  # reused by every iteration
    with ThreadPoolExecutor(max_workers=1) as pool:  # joined on leaving: no thread outlives the fit
        for _ in range(restarts):  # mirror across the current plane, register, refit
            mirror = np.eye(3) - 2.0 * np.outer(n, n)
            shift = 2.0 * d * n
            rot, tr = np.eye(3), np.zeros(3)  # current map: x -> rot (mirror x + shift) + tr
            mirrored = [p @ mirror.T + shift for p in sets]
            for _ in range(iterations):
                later = [pool.submit(near, pm, tree, rot, tr) for pm, tree in zip(mirrored[1:], trees[1:])]
                m, dist, j, limit = near(mirrored[0], trees[0], rot, tr)
                k = keep_pairs(m, sets[0], j, dist, limit, pair_a, pair_b, pair_r, 0)  # while the thread works
                for p, f in zip(sets[1:], later):
                    m, dist, j, limit = f.result()
                    k = keep_pairs(m, p, j, dist, limit, pair_a, pair_b, pair_r, k)
                a, b, rr = pair_a[:k], pair_b[:k], pair_r[:k]
                rot, tr, moved = _kabsch_step(a, b, rot, tr)
                if moved < 1e-4:
                    break
            n, d, change = _symmetry_plane(allp, (allp @ mirror.T + shift) @ rot.T + tr, n, d)
            if change < 0.01:
                break
    return head_frame(d * n, n, float(np.sqrt(np.mean(rr**2))), int(rr.size))


def _kabsch_step(a: np.ndarray, b: np.ndarray, rot: np.ndarray, tr: np.ndarray):
    """One ICP step of :func:`fit_midsagittal_plane`: Kabsch's least-squares rigid motion
    taking the pairs' points ``a`` onto ``b``, composed with the map ``x -> rot x + tr``;
    returns the new map and how far the step moved (rotation x 100 + translation)."""
    from .cephalometry_kernels import centred

    ca, cb, da, db = centred(a, b)  # a.mean(axis=0), b.mean(axis=0), a - ca, b - cb: one compiled pass
    u_, _, vt = np.linalg.svd(da.T @ db)
    dfix = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(vt.T @ u_.T)))])
    r_step = vt.T @ dfix @ u_.T
    t_step = cb - r_step @ ca
    moved = np.linalg.norm(r_step - np.eye(3)) * 100.0 + np.linalg.norm(t_step)
    return r_step @ rot, r_step @ tr + t_step, moved


def _symmetry_plane(points: np.ndarray, partner: np.ndarray, n: np.ndarray, d: float):
    """The plane of :func:`fit_midsagittal_plane` from each point's registered mirror
    partner: the normal is the principal direction of the differences (x >= 0), the
    offset the mean of the midpoints along it; returns (normal, offset, the change from
    ``n``, ``d``: offset + 100 x normal)."""
    diff = points - partner
    _, vecs = np.linalg.eigh(diff.T @ diff)
    n_new = vecs[:, -1]
    if n_new[0] < 0:
        n_new = -n_new
    d_new = float(np.mean(0.5 * (points + partner) @ n_new))
    return n_new, d_new, abs(d_new - d) + 100.0 * float(np.linalg.norm(n_new - n))


# ---------------------------------------------------------------------------------------
# the mid-sagittal section


@dataclass(eq=False)
class _Section:
    """Fields sampled on the mid-sagittal plane: rows ``v`` (superior), columns ``u``
    (anterior), each in [0, 1] (a mask interpolated linearly; the boundary is at 0.5)."""

    u: np.ndarray
    v: np.ndarray
    skin: np.ndarray
    skull: np.ndarray
    mandible: np.ndarray
    inside: np.ndarray  # 1 inside the scanned volume


def in_field_of_view(volume, points: np.ndarray) -> np.ndarray:
    """Whether points lie inside the scanner's reconstruction field of view.

    A CT scanner reconstructs a disc (the display field of view) in each slice; the image
    outside it holds one constant padding value (often the lowest value the file can
    hold), while air inside the field is noisy. The padding is the volume's lowest value
    -- provided the volume also holds air above it (at least 0.1 % of the voxels between
    it and :data:`AIR_HU`; otherwise, as in a noise-free phantom, the lowest value is the
    air itself and every point inside the image counts as inside the field). A point is
    inside when, in its slice, voxels other than padding lie on both sides of it along
    its line of constant i (the field is convex: that is the chord through it). On
    ``vhf_head_ct.nrrd`` the padding is -1024 HU against air at -1008 to -976 HU, and
    the disc's edge passes 124.5 mm from the array's anterior face at the midline, through
    the nose: the scan cuts off the nasal tip (the nose's front is a flat wall 24 mm high).

    Parameters
    ----------
    volume : Volume
        The CT (``hu`` indexed k, j, i).
    points : numpy.ndarray
        (n, 3) LPS positions (mm).

    Returns
    -------
    numpy.ndarray
        (n,) bool, True inside the image and its field of view (nearest voxel).

    Examples
    --------
    >>> from craniosim.volume import Volume
    >>> hu = np.full((1, 5, 5), -1024.0); hu[0, 1:4, 1:4] = -990.0; hu[0, 2, 2] = 40.0
    >>> vol = Volume(hu, np.ones(3), np.zeros(3), np.eye(3))
    >>> in_field_of_view(vol, np.array([[2.0, 2, 0], [1, 3, 0], [0, 2, 0], [2, 4, 0]])).tolist()
    [True, True, False, False]
    """
    kji = volume.lps_to_index(np.asarray(points, dtype=np.float64).reshape(-1, 3))[:, ::-1]
    return _in_field(volume, kji)


def _field_padding(volume) -> tuple[np.float32, bool]:
    """The volume's lowest value, and whether it is the padding outside the field of view
    (:func:`in_field_of_view`: air above it in at least 0.1 % of a sample of the voxels)."""
    hu = np.asarray(volume.hu)
    lo = np.float32(hu.min())
    step = max(1, int(round((hu.size / 2e6) ** (1 / 3))))  # a sample of the voxels tells air from padding
    sub = hu[::step, ::step, ::step]
    return lo, np.count_nonzero((sub > lo) & (sub < AIR_HU)) >= 1e-3 * sub.size


def _in_field(volume, kji: np.ndarray, padding: tuple[np.float32, bool] | None = None) -> np.ndarray:
    """:func:`in_field_of_view` of (n, 3) fractional voxel indices (k, j, i); ``padding``:
    :func:`_field_padding` of the volume, if made already."""
    hu = np.asarray(volume.hu)
    lo, padded = _field_padding(volume) if padding is None else padding
    if not padded:
        r = np.rint(kji).astype(np.int64)
        return np.all((r >= 0) & (r < np.array(hu.shape)[None, :]), axis=1)
    from .cephalometry_kernels import field_chords

    # the field is convex (a disc): a point lies in it when it lies between the first and
    # the last voxel that is not padding on its line along j (the chord through it)
    return field_chords(np.ascontiguousarray(hu, dtype=np.float32), kji, lo)


def _sample(volume, frame: HeadFrame, masks, box, u: np.ndarray, v: np.ndarray, w: float = 0.0,
            field: bool = False, padding: tuple[np.float32, bool] | None = None):
    """Sample boolean masks on the plane ``w`` (mm from the mid-sagittal plane) at rows
    ``v`` x columns ``u``: linear interpolation. ``masks(sub)`` gives the masks (name ->
    uint8 array) on the volume's k, j, i slices ``sub``: ``box`` cropped to the voxels the
    samples need (their range and 2 voxels more on each cut side, so every sample's value
    is the one the whole ``box`` gives). ``inside`` is 1 within the image and, with
    ``field``, within the scanner's field of view (:func:`in_field_of_view`; ``padding``:
    the volume's :func:`_field_padding`, if made already)."""
    from scipy import ndimage as ndi

    from .cephalometry_kernels import section_points

    # the rows v x columns u on the plane w, row by row, in LPS (frame.to_lps's bits, in one
    # compiled pass) and their fractional voxel indices; each array is let go as soon as
    # the next one is made (a section of a head is close to a million samples)
    nv, nu = v.size, u.size
    pts = section_points(frame, u, v, w)
    ijk = volume.lps_to_index(pts)
    del pts
    kji = np.ascontiguousarray(ijk[:, ::-1].T)  # (3, n): k, j, i
    del ijk
    shape = np.array(volume.hu.shape)
    inside = np.ones(kji.shape[1], dtype=bool)
    for a in range(3):
        inside &= (kji[a] >= -0.5) & (kji[a] <= shape[a] - 0.5)
    if field:
        inside &= _in_field(volume, kji.T, padding)
    inside = inside.reshape(nv, nu)
    sub = []
    for a in range(3):  # a cut side lies 2 voxels beyond every sample's neighbours
        lo = max(box[a].start, int(np.floor(kji[a].min())) - 2)
        hi = min(box[a].stop, int(np.ceil(kji[a].max())) + 3)
        sub.append(slice(lo, hi) if lo < hi else box[a])  # (no sample near the box: the box)
    sub = tuple(sub)
    coords = kji  # the indices in the crop ``sub``, in place
    for a in range(3):
        coords[a] -= sub[a].start
    # a sample whose 8 neighbours are all 0 is 0 (exactly: map_coordinates adds 0 * weight)
    # and one whose 8 neighbours are all 1 is 1 (the weights' sum is 1 within a few units of
    # double rounding, far below float32's): the interpolation is run only on the others
    # (and on every sample near the crop's faces)
    dims = np.array([s.stop - s.start for s in sub])
    interior = np.ones(coords.shape[1], dtype=bool)
    flat = np.zeros(coords.shape[1], dtype=np.int64)  # the cell's first corner in the crop, C order
    for a in range(3):
        cell = np.floor(coords[a]).astype(np.int64)
        interior &= (cell >= 0) & (cell <= dims[a] - 2)
        flat *= dims[a]
        flat += cell
    del cell
    flat[~interior] = 0
    out = {}
    for name, m in masks(sub).items():
        near, full = m.astype(bool), m.astype(bool)  # any / every voxel among the corners [c, c + 1] of cell c
        for a in range(3):
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[a], hi[a] = slice(None, -1), slice(1, None)
            near[tuple(lo)] |= near[tuple(hi)]
            full[tuple(lo)] &= full[tuple(hi)]
        one = full.ravel()[flat] & interior
        need = near.ravel()[flat] & ~one
        need |= ~interior
        values = one.astype(np.float32)
        values[need] = ndi.map_coordinates(m, coords[:, need], order=1, output=np.float32, mode="constant", cval=0.0)
        out[name] = values.reshape(nv, nu)
    out["inside"] = inside.astype(np.float32)
    return out


def _front(field: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per row, the most anterior u where ``field`` crosses 0.5 (sub-sample), NaN if none."""
    f = field >= 0.5
    any_ = f.any(axis=1)
    j = f.shape[1] - 1 - np.argmax(f[:, ::-1], axis=1)  # last True column
    out = np.full(field.shape[0], np.nan)
    rows = np.flatnonzero(any_)
    jj = j[rows]
    inner = jj < f.shape[1] - 1
    h = u[1] - u[0]
    a = field[rows, jj]
    b = np.where(inner, field[rows, np.minimum(jj + 1, f.shape[1] - 1)], 0.0)
    t = np.where(inner, np.clip((a - 0.5) / np.maximum(a - b, 1e-9), 0, 1), 0.0)
    out[rows] = u[jj] + t * h
    return out


def _bottom(field: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Per column, the lowest v where ``field`` crosses 0.5 (sub-sample), NaN if none."""
    return -_front(field[::-1].T, -v[::-1])


def _hull_depth(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Depth (mm) of each profile point behind the anterior convex hull of the profile.

    ``v`` ascending heights, ``u`` the anterior coordinate at each (finite). The hull is
    the upper hull of the points (v, u) in u; a convexity touches it (depth 0), the
    deepest point of a concavity lies farthest behind it (measured along u)."""
    hull: list[int] = []
    for i in range(v.size):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (v[b] - v[a]) * (u[i] - u[a]) - (u[b] - u[a]) * (v[i] - v[a])
            if cross >= 0:  # b lies on or below the chord a-i: not on the upper hull
                hull.pop()
            else:
                break
        hull.append(i)
    hu = np.interp(v, v[hull], u[hull])
    return hu - u


def _deepest(v: np.ndarray, u: np.ndarray, v0: float, v1: float, within: float = np.inf) -> tuple[int, float]:
    """Index and depth (mm) of the deepest point of the profile between heights v0 and v1
    behind the anterior hull of that stretch (the concavity's deepest point), using only
    rows within ``within`` mm of the stretch's most anterior point (gaps between teeth
    and holes are skipped); (-1, 0) when the stretch holds fewer than 3 finite points."""
    lo, hi = min(v0, v1), max(v0, v1)
    idx = np.flatnonzero((v >= lo) & (v <= hi) & np.isfinite(u))
    if idx.size and math.isfinite(within):
        idx = idx[u[idx] >= u[idx].max() - within]
    if idx.size < 3:
        return -1, 0.0
    d = _hull_depth(v[idx], u[idx])
    k = int(np.argmax(d))
    return int(idx[k]), float(d[k])


def _argmax_in(v: np.ndarray, u: np.ndarray, v0: float, v1: float, tol: float = 0.1) -> int:
    """Index of the most anterior profile point between heights v0 and v1 (the middle of
    the run within ``tol`` mm of the maximum: a flat top); -1 if none."""
    lo, hi = min(v0, v1), max(v0, v1)
    idx = np.flatnonzero((v >= lo) & (v <= hi) & np.isfinite(u))
    if idx.size == 0:
        return -1
    k = int(np.argmax(u[idx]))
    top = u[idx] >= u[idx[k]] - tol  # a flat top (voxel steps): its middle
    a = k
    while a > 0 and top[a - 1]:
        a -= 1
    b = k
    while b < idx.size - 1 and top[b + 1]:
        b += 1
    return int(idx[(a + b) // 2])


def _extreme(pts: np.ndarray, direction, tol: float = 0.3) -> int:
    """Index of the (n, k) point farthest along ``direction``; where several lie within
    ``tol`` mm of the farthest (a flat top), the one nearest their centroid."""
    d = np.asarray(direction, dtype=np.float64)
    h = pts @ (d / np.linalg.norm(d))
    top = np.flatnonzero(h >= h.max() - tol)
    c = pts[top].mean(axis=0)
    return int(top[np.argmin(np.linalg.norm(pts[top] - c, axis=1))])


def _boundary_pixels(field: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 2) (u, v) of the section samples inside ``field`` (>= 0.5) that touch outside."""
    f = field >= 0.5
    edge = f.copy()
    inner = f.copy()
    inner[1:] &= f[:-1]
    inner[:-1] &= f[1:]
    inner[:, 1:] &= f[:, :-1]
    inner[:, :-1] &= f[:, 1:]
    edge &= ~inner
    r, c = np.nonzero(edge)
    return np.stack([u[c], v[r]], axis=1)


# ---------------------------------------------------------------------------------------
# soft tissue on the profile


def lip_landmarks(v: np.ndarray, u: np.ndarray, v_chin: float, v_nose: float, *, smooth_mm: float = 0.75,
                  min_depth: float = 0.3, lip_mm: float = 15.0) -> dict[str, int] | None:
    """The lips on a mid-sagittal skin profile: stomion, labrale superius and inferius.

    ``v`` ascending heights (mm, superior), ``u`` the most anterior skin point at each
    (mm, anterior positive, NaN where unknown); the lips are searched between the soft
    chin ``v_chin`` and the nose tip ``v_nose``. The profile, lightly smoothed
    (``smooth_mm``), is read as its sequence of notches (local minima of ``u`` at least
    ``min_depth`` mm behind the prominences beside them). From the nose down a profile
    shows the nasolabial notch, the **stomion** and the labiomental fold; the stomion is
    the notch framed by other notches above and below (the deepest such, measured at
    the lip scale: the mean depth behind the chords 1, 2 and 3 mm above and below);
    where the profile shows fewer notches, the notch with the largest lip-scale depth.
    No tooth level is used, so closed, parted and edentulous lips are found alike.
    Labrale superius and inferius: the most anterior points between the stomion and the
    next notch (at most ``lip_mm`` mm away) above and below.

    Where a lip shows no prominence (the profile only rises toward the nose or the
    chin), its labrale is the most convex point of that stretch (farthest in front of
    the chord) and ``labrale_superius_approximated`` (or ``..._inferius_...``) is set.

    Returns indices into ``v`` (``stomion``, ``labrale_superius``, ``labrale_inferius``),
    or None when the profile shows no notch.

    Parameters
    ----------
    v : numpy.ndarray
        (m,) ascending heights, mm.
    u : numpy.ndarray
        (m,) most anterior skin point at each height, mm (NaN where unknown).
    v_chin, v_nose : float
        Heights of the soft chin and the nose tip (mm) bounding the search.
    smooth_mm : float, optional
        Smoothing width of the profile, mm.
    min_depth : float, optional
        Least depth of a notch behind its prominences, mm.
    lip_mm : float, optional
        Farthest a labrale lies from the stomion, mm.

    Returns
    -------
    dict of str to int, or None
        Indices into ``v`` (with the ``..._approximated`` flags where set), or None.

    Examples
    --------
    >>> z = np.arange(0.0, 60.0, 0.25)
    >>> bumps = [(8, 3, 4.0), (22, 3, 2.5), (32, 3, 3.0), (52, 4, 6.0)]  # chin, lips, nose
    >>> prof = sum(h * np.exp(-((z - c) / w) ** 2 / 2) for c, w, h in bumps)
    >>> i = lip_landmarks(z, prof, 8.0, 52.0)
    >>> float(z[i["stomion"]]), float(z[i["labrale_inferius"]]), float(z[i["labrale_superius"]])
    (26.75, 22.0, 32.0)
    """
    from scipy.ndimage import gaussian_filter1d

    sel = np.flatnonzero((v > v_chin) & (v < v_nose) & np.isfinite(u))
    if sel.size < 9:
        return None
    vs, us = v[sel], u[sel]
    h = float(np.median(np.diff(vs)))
    us_s = gaussian_filter1d(us, max(smooth_mm / h, 0.1), mode="nearest")
    # local extrema (plateaus count once), insignificant (min, max) pairs merged away
    d = np.sign(np.diff(us_s))
    for k in range(1, d.size):
        if d[k] == 0:
            d[k] = d[k - 1]
    turns = np.flatnonzero(d[1:] != d[:-1]) + 1
    ext = [(int(t), "max" if d[t - 1] > 0 else "min") for t in turns]
    changed = True
    while changed and len(ext) >= 2:
        changed = False
        for k in range(len(ext) - 1):
            if abs(us_s[ext[k][0]] - us_s[ext[k + 1][0]]) < min_depth:
                del ext[k : k + 2]
                changed = True
                break
    mins = [k for k, (_, kind) in enumerate(ext) if kind == "min"]
    if not mins:
        return None

    def lip_scale(i: int) -> float:
        return float(np.mean([0.5 * (np.interp(vs[i] + r, vs, us_s) + np.interp(vs[i] - r, vs, us_s)) - us_s[i]
                              for r in (1.0, 2.0, 3.0)]))

    framed = [k for k in mins if any(j < k for j in mins) and any(j > k for j in mins)]
    best = max(framed or mins, key=lambda k: lip_scale(ext[k][0]))
    # the notch's deepest raw sample near the smoothed minimum
    a = ext[best - 1][0] if best > 0 else 0
    b = ext[best + 1][0] if best + 1 < len(ext) else vs.size - 1
    st = a + int(np.argmin(us[a : b + 1]))
    below = [ext[j][0] for j in mins if j < best]
    above = [ext[j][0] for j in mins if j > best]
    lo = max(max(below) if below else 0, int(np.searchsorted(vs, vs[st] - lip_mm)))
    hi = min(min(above) if above else vs.size - 1, int(np.searchsorted(vs, vs[st] + lip_mm)) - 1)
    out = {"stomion": int(sel[st])}
    for name, a, b in (("labrale_inferius", lo, st), ("labrale_superius", st, hi)):
        k = a + int(np.argmax(us[a : b + 1]))
        if k in (a, b) and b - a >= 2:  # a slope, no prominence: the most convex point
            chord = us[a] + (us[b] - us[a]) * (vs[a : b + 1] - vs[a]) / (vs[b] - vs[a])
            k = a + int(np.argmax(us[a : b + 1] - chord))
            out[name + "_approximated"] = 1
        out[name] = int(sel[k])
    return out


# ---------------------------------------------------------------------------------------
# the landmark set


@dataclass(eq=False)
class Landmark:
    """One landmark: ``position`` (3,) LPS mm (NaN when missing), ``status`` (one of
    :data:`STATUSES`) and a ``note`` saying how it was found or why it is approximate."""

    name: str
    position: np.ndarray
    status: str
    note: str = ""

    @property
    def at_scan_edge(self) -> bool:
        """Whether the scan's field of view cuts the skin next to this landmark (the point
        found is the edge of the scan, not the structure: the note says
        :data:`AT_SCAN_EDGE`).

        Returns
        -------
        bool
            True for an approximated landmark at the edge of the field of view.
        """
        return self.status == "approximated" and AT_SCAN_EDGE in self.note

    def to_dict(self) -> dict:
        """JSON-serialisable form of the landmark.

        Returns
        -------
        dict
            ``{"position": [x, y, z] (LPS mm, None where not finite), "status", "note"}``.
        """
        p = [None if not math.isfinite(float(c)) else float(c) for c in self.position]
        return {"position": p, "status": self.status, "note": self.note}

    @classmethod
    def from_dict(cls, name: str, d: dict) -> "Landmark":
        """Inverse of :meth:`to_dict` (``None`` coordinates become NaN).

        Parameters
        ----------
        name : str
            The landmark key.
        d : dict
            A :meth:`to_dict` mapping.

        Returns
        -------
        Landmark
            The landmark.
        """
        p = np.array([np.nan if c is None else float(c) for c in d["position"]], dtype=np.float64)
        return cls(name, p, str(d["status"]), str(d.get("note", "")))


@dataclass(eq=False)
class Cephalometry:
    """The cephalometric landmarks of one head (LPS mm) and the planes they define.

    ``landmarks`` maps every name of :data:`LANDMARKS` to a :class:`Landmark`;
    ``frame`` is the fitted mid-sagittal plane (:class:`HeadFrame`); ``occlusal_point``
    and ``occlusal_normal`` the occlusal plane (through the incisal point and the two
    molar points, normal superior); ``dentate`` says per arch (``"upper"``,
    ``"lower"``) whether teeth were found at the incisor site; ``info`` holds the
    quantities the detection used (notch depths, symmetry residual, ...).
    """

    landmarks: dict[str, Landmark]
    frame: HeadFrame
    occlusal_point: np.ndarray
    occlusal_normal: np.ndarray
    dentate: dict[str, bool] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.landmarks[name].position

    @property
    def lip_z(self) -> float:
        """Height (z, mm) of the lip level for the tissue model: midway between stomion
        superius and inferius (the notch between closed lips); NaN when not found."""
        a, b = self.landmarks["stomion_superius"], self.landmarks["stomion_inferius"]
        if a.status == "missing" or b.status == "missing":
            return float("nan")
        return 0.5 * float(a.position[2] + b.position[2])

    def positions(self) -> dict[str, np.ndarray]:
        """Name -> (3,) position of every landmark that is not missing.

        Returns
        -------
        dict of str to numpy.ndarray
            Landmark key -> (3,) position, LPS mm.
        """
        return {k: lm.position for k, lm in self.landmarks.items() if lm.status != "missing"}

    def status(self) -> dict[str, str]:
        """Name -> status of every landmark.

        Returns
        -------
        dict of str to str
            Landmark key -> status.
        """
        return {k: lm.status for k, lm in self.landmarks.items()}

    def to_dict(self) -> dict:
        """JSON-serialisable form.

        Returns
        -------
        dict
            Landmarks, mid-sagittal and occlusal planes (LPS mm), dentition and info.
        """
        return {
            "landmarks": {k: lm.to_dict() for k, lm in self.landmarks.items()},
            "midsagittal_plane": {"point": self.frame.point.tolist(), "normal": self.frame.normal.tolist(),
                                  "rms_mm": self.frame.rms_mm, "pairs": self.frame.pairs},
            "occlusal_plane": {"point": [float(c) for c in self.occlusal_point],
                               "normal": [float(c) for c in self.occlusal_normal]},
            "dentate": dict(self.dentate),
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Cephalometry":
        """Inverse of :meth:`to_dict` (as stored in model files).

        Parameters
        ----------
        d : dict
            A :meth:`to_dict` mapping; landmarks it lacks become missing.

        Returns
        -------
        Cephalometry
            The cephalometry.

        Examples
        --------
        >>> lm = {k: Landmark(k, np.zeros(3), "detected") for k in LANDMARKS}
        >>> c = Cephalometry(lm, head_frame(np.zeros(3), [1.0, 0, 0]), np.zeros(3), np.array([0, 0, 1.0]))
        >>> Cephalometry.from_dict(c.to_dict()).frame.anterior.tolist()
        [0.0, -1.0, 0.0]
        """
        plane = d["midsagittal_plane"]
        frame = head_frame(np.asarray(plane["point"], dtype=np.float64), np.asarray(plane["normal"], dtype=np.float64),
                           rms_mm=float(plane.get("rms_mm") if plane.get("rms_mm") is not None else np.nan),
                           pairs=int(plane.get("pairs", 0)))
        lms = {k: Landmark.from_dict(k, v) for k, v in d["landmarks"].items()}
        for name in LANDMARKS:
            lms.setdefault(name, _missing(name, "not in the stored landmarks"))
        occ = d.get("occlusal_plane", {})
        nan3 = [None] * 3
        op = np.array([np.nan if c is None else float(c) for c in occ.get("point", nan3)])
        on = np.array([np.nan if c is None else float(c) for c in occ.get("normal", nan3)])
        return cls(landmarks=lms, frame=frame, occlusal_point=op, occlusal_normal=on,
                   dentate=dict(d.get("dentate", {})), info=dict(d.get("info", {})))


def _plane_through(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.cross(p1 - p0, p2 - p0)
    nn = np.linalg.norm(n)
    if not np.isfinite(nn) or nn < 1e-9:
        return np.full(3, np.nan), np.full(3, np.nan)
    n = n / nn
    if n @ up < 0:
        n = -n
    return (p0 + p1 + p2) / 3.0, n


def occlusal_plane(landmarks: dict[str, Landmark], up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The occlusal plane (Downs): through the incisal point (midway between the upper
    and lower incisor tips) and the left and right molar points; (centroid, unit normal
    toward ``up``). NaN when a point is missing.

    Parameters
    ----------
    landmarks : dict of str to Landmark
        Must hold ``upper_incisor``, ``lower_incisor``, ``molar_l`` and ``molar_r``.
    up : numpy.ndarray
        (3,) the direction the normal is turned toward.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        (3,) centroid (LPS mm) and (3,) unit normal.
    """
    p = {k: landmarks[k].position for k in ("upper_incisor", "lower_incisor", "molar_l", "molar_r")}
    inc = 0.5 * (p["upper_incisor"] + p["lower_incisor"])
    return _plane_through(inc, p["molar_l"], p["molar_r"], up)


#: Mental foramen approximation (the foramen is rarely visible at clinical CT
#: resolution after thresholding): centre |w| = 27 mm from the mid-sagittal plane
#: (anterior border 25.5-25.9 mm from the midline plus half its ~3 mm length; Sheikhi &
#: Karbasi Kheir, Int J Dent 2016, doi:10.1155/2016/5821048) and 12 mm above the lower
#: border of the mandible (its superior border 13.3 mm above it, height ~3 mm; the
#: same study; Oliveira et al., Int J Dent 2018, doi:10.1155/2018/4571895: 12.3 mm from
#: the base, 11.2 mm from the crest), at most 2 mm below the alveolar crest.
MENTAL_FORAMEN_LATERAL_MM = 27.0
MENTAL_FORAMEN_HEIGHT_MM = 12.0

#: HU above which a voxel near an incisor site counts as tooth (enamel, dentin) rather
#: than bone (cortical bone stays below about 1800 HU).
TOOTH_HU = 1800.0
#: The note's words for a soft landmark where the scan's field of view cuts the skin
#: (:attr:`Landmark.at_scan_edge`).
AT_SCAN_EDGE = "at the edge of the field of view (the true point may lie outside)"
#: HU below which a voxel is air (:func:`in_field_of_view` tells padding from air by it).
AIR_HU = -900.0


def _missing(name: str, note: str) -> Landmark:
    return Landmark(name, _NAN3.copy(), "missing", note)


def _max_hu_near(volume, p: np.ndarray, radius: float) -> float:
    """Highest HU among the voxels within ``radius`` mm of the LPS point ``p``."""
    c = volume.lps_to_index(p[None, :])[0]
    r = np.ceil(radius / volume.spacing).astype(int)
    lo = np.maximum(np.floor(c).astype(int) - r, 0)
    hi = np.minimum(np.ceil(c).astype(int) + r + 1, np.array(volume.shape_ijk))
    if np.any(hi <= lo):
        return float("-inf")
    ii, jj, kk = np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij")
    ijk = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1)
    near = np.linalg.norm(volume.index_to_lps(ijk) - p, axis=1) <= radius
    if not near.any():
        return float("-inf")
    ijk = ijk[near]
    return float(volume.hu[ijk[:, 2], ijk[:, 1], ijk[:, 0]].max())


def _surface_voxels(volume, mask: np.ndarray, box) -> np.ndarray:
    """(n, 3) LPS centres of the voxels of ``mask`` (cropped to ``box``) on its surface."""
    from scipy import ndimage as ndi

    from .segment import bounding_box

    crop = bounding_box(mask, pad=1)  # the same erosion and voxel order on the mask's own box
    if crop is None:
        return np.zeros((0, 3))
    mask = mask[crop]
    edge = mask & ~ndi.binary_erosion(mask)
    k, j, i = np.nonzero(edge)
    ijk = np.stack([i + box[2].start + crop[2].start, j + box[1].start + crop[1].start,
                    k + box[0].start + crop[0].start], axis=1)
    return volume.index_to_lps(ijk)


def _line_intersection(p1, d1, p2, d2) -> np.ndarray:
    a = np.array([[d1[0], -d2[0]], [d1[1], -d2[1]]])
    if abs(np.linalg.det(a)) < 1e-9:
        return 0.5 * (p1 + p2)
    t = np.linalg.solve(a, p2 - p1)
    return p1 + t[0] * d1


def _ramus_landmarks(side: np.ndarray, me_uv: np.ndarray, tol: float = 0.3) -> dict[str, np.ndarray]:
    """Gonion, condylion and coronoid tip of one side from its mandible surface points
    ``side`` (n, 3) in frame coordinates (w, u, v); ``me_uv`` is menton (u, v); a flat
    top within ``tol`` mm (voxel steps) counts by its middle."""
    out: dict[str, np.ndarray] = {}
    uv = side[:, 1:]
    # ramus top: highest point per 1 mm of depth from the posterior border forward
    u_post = float(uv[:, 0].min())
    b = np.floor(uv[:, 0] - u_post).astype(int)
    nb = int(min(b.max() + 1, 60))
    top = np.full(nb, -np.inf)
    for k in np.unique(b[b < nb]):
        top[k] = uv[b == k, 1].max()
    up = np.array([0.0, 0.0, 1.0])
    c_b = int(np.argmax(top[:16]))
    cond = np.flatnonzero(np.abs(uv[:, 0] - (u_post + c_b + 0.5)) < 8.0)
    out["condylion"] = side[cond[_extreme(side[cond], up, tol)]]
    # coronoid: the highest top 8-40 mm in front of the condyle with a notch >= 3 mm between
    best = -1
    for k in range(c_b + 8, min(c_b + 41, nb)):
        if np.isfinite(top[k]) and top[k] - top[c_b : k + 1].min() >= 3.0 and (best < 0 or top[k] > top[best]):
            best = k
    if best >= 0:
        cor = np.flatnonzero(np.abs(uv[:, 0] - (u_post + best + 0.5)) < 4.0)
        out["coronoid"] = side[cor[_extreme(side[cor], up, tol)]]
    # gonion: bisector of the ramus tangent and the mandibular plane (lower border tangent)
    post = np.flatnonzero(uv[:, 0] < me_uv[0] - 20.0)
    cond = np.flatnonzero(uv[:, 1] > uv[:, 1].max() - 20.0)
    if post.size and cond.size:
        theta = np.arctan2(uv[post, 1] - me_uv[1], me_uv[0] - uv[post, 0])
        t1 = uv[post[np.argmin(theta)]]
        pc = uv[cond[np.argmin(uv[cond, 0])]]
        below = np.flatnonzero(uv[:, 1] < pc[1] - 15.0)
        if below.size:
            slope = (uv[below, 0] - pc[0]) / (pc[1] - uv[below, 1])
            t2 = uv[below[np.argmin(slope)]]
            d1 = (me_uv - t1) / np.linalg.norm(me_uv - t1)
            d2 = (pc - t2) / np.linalg.norm(pc - t2)
            x = _line_intersection(t1, d1, t2, d2)
            bis = d1 + d2
            bis /= np.linalg.norm(bis)
            rel = uv - x
            t = rel @ bis
            off = np.abs(rel @ np.array([-bis[1], bis[0]]))
            near = np.flatnonzero((off < 1.0) & (t > -3.0))
            if near.size:
                first = near[t[near] <= t[near].min() + 1.0]
                c = side[first].mean(axis=0)
                out["gonion"] = side[first[np.argmin(np.linalg.norm(side[first] - c, axis=1))]]
    return out


def soft_tissue_landmarks(v: np.ndarray, u: np.ndarray, hard: dict[str, np.ndarray]) -> dict[str, tuple[int, str]]:
    """Soft-tissue landmarks on a mid-sagittal skin profile, placed by the hard tissue.

    ``v`` ascending heights, ``u`` the most anterior skin point at each (NaN where
    unknown), ``hard`` the mid-sagittal hard landmarks as (u, v) pairs (``menton``,
    ``pogonion``, ``b_point``, ``ans``, ``nasion`` where known). Returns name ->
    (index into ``v``, status) for ``soft_pogonion``, ``pronasale``, ``soft_nasion``,
    ``stomion``, ``labrale_superius``, ``labrale_inferius``, ``subnasale``, ``soft_a``,
    ``soft_b``; see the module docstring for the definitions.

    Parameters
    ----------
    v : numpy.ndarray
        (m,) ascending heights, mm.
    u : numpy.ndarray
        (m,) most anterior skin point at each height, mm (NaN where unknown).
    hard : dict of str to numpy.ndarray
        Mid-sagittal hard landmarks as (u, v) pairs, mm.

    Returns
    -------
    dict of str to (int, str)
        Name -> (index into ``v``, status); empty when the profile is too short.
    """
    out: dict[str, tuple[int, str]] = {}
    ok = np.isfinite(u)
    if ok.sum() < 10:
        return out
    me, pog, bp = hard.get("menton"), hard.get("pogonion"), hard.get("b_point")
    ans, na = hard.get("ans"), hard.get("nasion")
    v_lo, v_hi = float(v[ok].min()), float(v[ok].max())
    # soft pogonion: most anterior point of the soft chin, from menton up to the B point
    if me is not None and bp is not None:
        i = _argmax_in(v, u, me[1], bp[1])
        if i >= 0:
            edge = abs(v[i] - bp[1]) < 1.0 or abs(v[i] - me[1]) < 1.0  # a slope: no chin prominence
            out["soft_pogonion"] = (i, "approximated" if edge else "detected")
    # pronasale: most anterior point of the nose, between the ANS level and nasion
    if ans is not None:
        top = na[1] - 5.0 if na is not None else ans[1] + 45.0
        i = _argmax_in(v, u, ans[1] - 10.0, top)
    else:
        i = _argmax_in(v, u, (pog[1] + 40.0) if pog is not None else v_lo, v_hi)
    if i < 0:
        return out
    out["pronasale"] = (i, "detected")
    v_prn = v[i]
    # soft nasion: deepest point between pronasale and the forehead (up to nasion + 20 mm)
    top = na[1] + 20.0 if na is not None else v_prn + 45.0
    k, depth = _deepest(v, u, v_prn + 5.0, min(top, v_hi))
    if k >= 0 and v[k] > v_prn + 5.0:
        out["soft_nasion"] = (k, "detected" if depth > 0.5 else "approximated")
    if "soft_pogonion" not in out:
        return out
    v_pg = v[out["soft_pogonion"][0]]
    lips = lip_landmarks(v, u, v_pg, v_prn)
    if lips is None:
        return out
    for name in ("stomion", "labrale_superius", "labrale_inferius"):
        out[name] = (lips[name], "approximated" if name + "_approximated" in lips else "detected")
    v_ls, v_li = v[lips["labrale_superius"]], v[lips["labrale_inferius"]]
    # subnasale: deepest point behind the chord pronasale - labrale superius; soft A:
    # deepest behind subnasale - labrale superius; soft B: behind labrale inferius - Pog'
    k, _ = _deepest(v, u, v_ls, v_prn)
    if k >= 0:
        out["subnasale"] = (k, "detected")
        k2, _ = _deepest(v, u, v_ls, v[k])
        if k2 >= 0:
            out["soft_a"] = (k2, "detected")
    k, _ = _deepest(v, u, v_pg, v_li)
    if k >= 0:
        out["soft_b"] = (k, "detected")
    return out


def _slit(v: np.ndarray, u_tissue: np.ndarray, u_lips: float, i_st: int, depth_mm: float = 4.0) -> tuple[int, int] | None:
    """Rows of an open mouth slit at the stomion: the run of rows within 3 mm of
    ``i_st`` where the first tissue from the front (``u_tissue``, from the HU, the mouth
    not filled) lies at least ``depth_mm`` behind the front of the lips (``u_lips``, the
    less prominent lip); (lowest, highest) row or None when the lips touch."""
    deep = ~(u_tissue >= u_lips - depth_mm)
    h = float(np.median(np.diff(v)))
    win = int(round(3.0 / h))
    lo, hi = max(i_st - win, 0), min(i_st + win, v.size - 1)
    cand = np.flatnonzero(deep[lo : hi + 1]) + lo
    if cand.size == 0:
        return None
    c = cand[np.argmin(np.abs(cand - i_st))]
    a = c
    while a - 1 >= 0 and deep[a - 1]:
        a -= 1
    b = c
    while b + 1 < v.size and deep[b + 1]:
        b += 1
    return int(a), int(b)


@dataclass(eq=False)
class CephalometryPrep:
    """What :func:`find_cephalometry` reads from the CT and the segmentation alone (not
    from the surfaces): made by :func:`prepare_cephalometry`, e.g. while the skull's
    surface is still being decimated.

    ``box``: the segmentation's box (k, j, i slices); ``has_mandible``: any mandible voxel
    in it; ``mandible_cloud``: (n, 3) LPS centres of the mandible's surface voxels;
    ``padding``: the volume's lowest value and whether it pads a field of view.
    """

    box: tuple
    has_mandible: bool
    mandible_cloud: np.ndarray
    padding: tuple


def prepare_cephalometry(volume, segmentation) -> CephalometryPrep:
    """The part of :func:`find_cephalometry` that needs only the CT and its segmentation.

    Parameters
    ----------
    volume : the CT (:class:`~craniosim.volume.Volume`).
    segmentation : its :class:`~craniosim.segment.Segmentation`.

    Returns
    -------
    CephalometryPrep
        To pass to :func:`find_cephalometry` (``prepared=``) with the same volume and
        segmentation: the landmarks are the same bits as without it.

    Examples
    --------
    >>> from craniosim.phantom import make_phantom
    >>> from craniosim.segment import segment
    >>> vol = make_phantom(spacing=2.0).volume
    >>> prep = prepare_cephalometry(vol, segment(vol))
    >>> prep.has_mandible, prep.mandible_cloud.shape[1]
    (True, 3)
    """
    box = tuple(slice(a, b) for a, b in segmentation.info.get("bbox_kji", [[0, n] for n in segmentation.head.shape]))
    mand = segmentation.pieces[box] == PIECE_MANDIBLE
    has = bool(mand.any())
    cloud = _surface_voxels(volume, mand, box) if has else np.zeros((0, 3))
    return CephalometryPrep(box, has, cloud, _field_padding(volume))


def find_cephalometry(volume, segmentation, surfaces, *, overrides=None, step: float = 0.25,
                      tooth_hu: float = TOOTH_HU, prepared: CephalometryPrep | None = None) -> Cephalometry:
    """Find the cephalometric landmarks of a head automatically (see the module docstring).

    Parameters
    ----------
    volume : the CT (:class:`~craniosim.volume.Volume`).
    segmentation : its :class:`~craniosim.segment.Segmentation` (head mask, bone pieces).
    surfaces : its :class:`~craniosim.surface.Surfaces` (skin and bone meshes; their
        vertices fit the mid-sagittal plane).
    overrides : a 3D Slicer markups file or a mapping label -> LPS position; those
        landmarks are replaced (status ``overridden``), see :func:`apply_overrides`.
    step : sampling step (mm) of the mid-sagittal section.
    tooth_hu : HU above which the incisor site counts as dentate.
    prepared : :func:`prepare_cephalometry` of this volume and segmentation, if made
        already (default: made here).

    Returns
    -------
    Cephalometry with every landmark of :data:`LANDMARKS`, each ``detected``,
    ``approximated`` or ``missing`` (with a note). Raises :class:`ModelError` when the
    segmentation has no mandible.
    """
    from .surface import vertex_piece

    bv = surfaces.bone.vertices
    vp = vertex_piece(surfaces)
    mand_v = bv[vp == PIECE_MANDIBLE]
    # every voxel of the segmentation lies in its box (``bbox_kji``): only the box is searched
    prep = prepare_cephalometry(volume, segmentation) if prepared is None else prepared
    box = prep.box
    if mand_v.shape[0] < 10 or not prep.has_mandible:
        raise ModelError("no mandible in the segmentation: cephalometric landmarks need the mandible as its own piece")
    z_lo = float(mand_v[:, 2].min()) - 10.0
    sk = surfaces.skin.vertices
    sk = sk[sk[:, 2] >= z_lo]
    frame = fit_midsagittal_plane([sk, bv[bv[:, 2] >= z_lo]], initial_x=0.5 * float(mand_v[:, 0].min() + mand_v[:, 0].max()))

    def masks(sub) -> dict[str, np.ndarray]:
        head, pieces = segmentation.head[sub], segmentation.pieces[sub]
        return {
            "skin": head.view(np.uint8),
            "tissue": (head & (volume.hu[sub] > np.float32(segmentation.skin_hu))).view(np.uint8),
            "skull": (pieces == PIECE_SKULL).view(np.uint8),
            "mandible": (pieces == PIECE_MANDIBLE).view(np.uint8),
        }

    fsk = frame.to_frame(sk)
    u = np.arange(fsk[:, 1].min() - 3.0, fsk[:, 1].max() + 3.0, step)
    v = np.arange(fsk[:, 2].min() - 3.0, fsk[:, 2].max() + 3.0, step)
    sec = _sample(volume, frame, masks, box, u, v, field=True, padding=prep.padding)
    # round the voxel staircase of the masks (0.4 voxel: a one-voxel plate survives)
    from scipy.ndimage import gaussian_filter

    sig = 0.4 * float(volume.spacing.min()) / step
    for name in ("skin", "tissue", "skull", "mandible"):
        sec[name] = gaussian_filter(sec[name], sig)
    f_skin, f_tissue = _front(sec["skin"], u), _front(sec["tissue"], u)
    f_skull, f_mand = _front(sec["skull"], u), _front(sec["mandible"], u)
    f_fov = _front(sec["inside"], u)
    vox = float(volume.spacing.max())
    cut = np.isfinite(f_skin) & (f_skin >= f_fov - 1.5 * vox)  # skin at the edge of the scan
    f_skin_ok = np.where(cut, np.nan, f_skin)

    lm: dict[str, Landmark] = {}
    hard2: dict[str, np.ndarray] = {}  # (u, v) in the section
    info: dict = {"plane_rms_mm": frame.rms_mm, "plane_pairs": frame.pairs, "voxel_mm": vox}

    def put(name: str, uv, status: str, note: str) -> None:
        uv = np.asarray(uv, dtype=np.float64)
        hard2[name] = uv
        lm[name] = Landmark(name, frame.to_lps([[0.0, uv[0], uv[1]]])[0], status, note)

    # --- the mandible in the mid-sagittal section
    pm = _boundary_pixels(sec["mandible"], u, v)
    u_front = float(np.nanmax(f_mand)) if np.isfinite(f_mand).any() else float("nan")
    if pm.shape[0] == 0 or not math.isfinite(u_front):
        raise ModelError("the mandible does not reach the mid-sagittal plane: cannot place the chin landmarks")
    ant = pm[pm[:, 0] > u_front - 25.0]
    bot = _bottom(sec["mandible"], v)
    cols = np.flatnonzero(np.isfinite(bot) & (u > u_front - 25.0))
    low = cols[bot[cols] <= bot[cols].min() + 0.1]  # a flat bottom: its middle
    c = low[np.argmin(np.abs(low - 0.5 * (low.min() + low.max())))]
    put("menton", (u[c], bot[c]), "detected", "lowest point of the symphysis outline")
    lit = ant[_extreme(ant, (0.3, 1.0), tol=0.05)]
    top_hu = _max_hu_near(volume, frame.to_lps([[0.0, lit[0], lit[1]]])[0], 3.0)
    dent_lo = top_hu > tooth_hu
    put("lower_incisor", lit, "detected",
        "incisal tip of the lower incisor" if dent_lo else
        f"edentulous (max {top_hu:.0f} HU at the site): infradentale, the alveolar crest")
    me = hard2["menton"]
    i = _argmax_in(v, f_mand, me[1], me[1] + 0.55 * (lit[1] - me[1]))
    put("pogonion", (f_mand[i], v[i]), "detected", "most anterior point of the bony chin")
    pog = hard2["pogonion"]
    k, depth = _deepest(v, f_mand, pog[1], lit[1] - (8.0 if dent_lo else 0.0), within=12.0)
    put("b_point", (f_mand[k], v[k]), "detected" if depth > 0.3 else "approximated",
        f"deepest point of the anterior symphysis concavity ({depth:.1f} mm)")
    chord = me - pog
    nrm = np.array([chord[1], -chord[0]]) / np.linalg.norm(chord)  # outward (anterior-inferior)
    if nrm @ np.array([1.0, -1.0]) < 0:
        nrm = -nrm
    seg_pts = ant[(ant[:, 1] <= pog[1] + 0.5) & (ant[:, 0] >= me[0] - 1.0)]
    g = seg_pts[np.argmax((seg_pts - pog) @ nrm)] if seg_pts.shape[0] else 0.5 * (pog + me)
    put("gnathion", g, "detected", "chin outline point farthest from the pogonion-menton chord")

    # --- the maxilla
    pk = _boundary_pixels(sec["skull"], u, v)
    rows = (v >= lit[1] - 10.0) & (v <= lit[1] + 35.0) & np.isfinite(f_skull)
    if pk.shape[0] and rows.any():
        u_max = float(np.nanmax(f_skull[rows]))
        dent = pk[(pk[:, 1] >= lit[1] - 10.0) & (pk[:, 1] <= lit[1] + 35.0) & (pk[:, 0] > u_max - 15.0)]
        uit = dent[_extreme(dent, (0.3, -1.0), tol=0.05)]
        top_hu = _max_hu_near(volume, frame.to_lps([[0.0, uit[0], uit[1]]])[0], 3.0)
        # teeth at the site, or an overbite (the upper incisal edge below the lower one)
        dent_up = top_hu > tooth_hu or (dent_lo and uit[1] < lit[1])
        put("upper_incisor", uit, "detected",
            ("incisal tip of the upper incisor" if top_hu > tooth_hu else
             "incisal tip of the upper incisor (overbite: below the lower incisal edge)") if dent_up else
            f"edentulous (max {top_hu:.0f} HU at the site): prosthion, the alveolar crest")
        # ANS: walk up the anterior maxilla to the piriform aperture (the profile falls back)
        # (gaps of up to 8 mm, e.g. between crowns, are crossed; it stops where the
        # profile stays 5 mm behind the most anterior point so far for 8 mm of height)
        i0 = int(np.searchsorted(v, uit[1]))
        i_top, run_max, behind = i0, -np.inf, 0
        for i in range(i0, v.size):
            if np.isfinite(f_skull[i]) and f_skull[i] >= run_max - 5.0:
                run_max, i_top, behind = max(run_max, f_skull[i]), i, 0
            else:
                behind += 1
                if behind * step > 8.0:
                    break
        rr = np.flatnonzero((v >= v[i_top] - 10.0) & (v <= v[i_top]) & np.isfinite(f_skull))
        if rr.size:
            j = rr[_extreme(np.stack([f_skull[rr], v[rr]], axis=1), (1.0, 0.1), tol=0.05)]
            put("ans", (f_skull[j], v[j]), "detected", "tip of the anterior nasal spine (lower rim of the piriform aperture)")
            ans = hard2["ans"]
            # (dentate: above the crown, which stands ~8 mm out of the alveolar bone)
            k, depth = _deepest(v, f_skull, uit[1] + (8.0 if dent_up else 0.0), ans[1], within=12.0)
            put("a_point", (f_skull[k], v[k]), "detected" if depth > 0.3 else "approximated",
                f"deepest point of the anterior maxillary concavity ({depth:.1f} mm)")
            # nasion: deepest point of the bony profile between the nasal bones and glabella
            rr = np.flatnonzero((v >= ans[1] + 20.0) & (v <= ans[1] + 90.0) & np.isfinite(f_skull))
            if rr.size:
                near = rr[f_skull[rr] > np.nanmax(f_skull[rr]) - 15.0]
                k, depth = _deepest(v[near], f_skull[near], v[near].min(), v[near].max())
                if k >= 0:
                    kk = near[k]
                    put("nasion", (f_skull[kk], v[kk]), "detected" if depth > 0.5 else "approximated",
                        f"deepest point of the frontonasal concavity ({depth:.1f} mm)"
                        + ("" if depth > 0.5 else "; no concavity in the bony profile"))
    else:
        dent_up = False
    for name in ("upper_incisor", "ans", "a_point", "nasion"):
        lm.setdefault(name, _missing(name, "no maxilla found in front of the mandible in the mid-sagittal plane"))
    dentate = {"upper": bool(dent_up), "lower": bool(dent_lo)}

    # --- the rami and the mental foramina, from the mandible's surface voxels
    cloud = frame.to_frame(prep.mandible_cloud)
    for s, suffix in ((1.0, "_l"), (-1.0, "_r")):
        side = cloud[s * cloud[:, 0] > 15.0]
        got = _ramus_landmarks(side, me, max(0.3, 0.5 * vox)) if side.shape[0] > 50 else {}
        for name, how in (("gonion", "angle point on the bisector of the ramus and mandibular-plane tangents"),
                          ("condylion", "most superior point of the condylar head"),
                          ("coronoid", "most superior point of the coronoid process")):
            key = name + suffix
            if name in got:
                lm[key] = Landmark(key, frame.to_lps(got[name][None, :])[0], "detected", how)
            else:
                lm[key] = _missing(key, f"no {name.replace('_', ' ')} found on this side of the mandible")
        # mental foramen: approximated (see MENTAL_FORAMEN_*)
        slab = side[np.abs(side[:, 0] - s * MENTAL_FORAMEN_LATERAL_MM) < 1.0]
        key = "mental_foramen" + suffix
        if slab.shape[0] > 10:
            front = slab[slab[:, 1] > slab[:, 1].max() - 12.0]
            v_low, v_crest = float(front[:, 2].min()), float(front[:, 2].max())
            v_f = min(v_low + MENTAL_FORAMEN_HEIGHT_MM, v_crest - 2.0)
            band = front[np.abs(front[:, 2] - v_f) < 0.6]
            if band.shape[0]:
                p = band[np.argmax(band[:, 1])]
                lm[key] = Landmark(key, frame.to_lps(p[None, :])[0], "approximated",
                                   f"not visible in the CT: placed on the outer cortex {MENTAL_FORAMEN_LATERAL_MM:g} mm "
                                   f"from the mid-sagittal plane, {v_f - v_low:.1f} mm above the lower border")
        lm.setdefault(key, _missing(key, "the mandibular body does not reach the foramen's site"))
        # molar point: midway between the arches 15-35 mm lateral, 20-45 mm behind the incisors
        key = "molar" + suffix
        u_inc = float(lit[0])
        up_pts = frame.to_frame(bv[vp == PIECE_SKULL])
        reg = lambda q: (s * q[:, 0] >= 15.0) & (s * q[:, 0] <= 35.0) & (q[:, 1] <= u_inc - 20.0) & (q[:, 1] >= u_inc - 45.0)  # noqa: E731
        lo_pts = side[reg(side) & (side[:, 2] < lit[1] + 10.0)]
        up_pts = up_pts[reg(up_pts) & (up_pts[:, 2] > lit[1] - 10.0) & (up_pts[:, 2] < lit[1] + 30.0)]
        if lo_pts.shape[0] and up_pts.shape[0]:
            lo_top = lo_pts[lo_pts[:, 2] >= lo_pts[:, 2].max() - 1.0].mean(axis=0)
            up_bot = up_pts[up_pts[:, 2] <= up_pts[:, 2].min() + 1.0].mean(axis=0)
            both = dentate["upper"] and dentate["lower"]
            lm[key] = Landmark(key, frame.to_lps((0.5 * (lo_top + up_bot))[None, :])[0],
                               "detected" if both else "approximated",
                               "midway between the upper and lower arches at the molars"
                               + ("" if both else " (edentulous arch: between the alveolar ridges)"))
        else:
            lm[key] = _missing(key, "no dental arches found at the molar site")

    # --- soft tissue
    soft = soft_tissue_landmarks(v, f_skin_ok, {k: hard2[k] for k in ("menton", "pogonion", "b_point", "ans", "nasion") if k in hard2})
    notes = {
        "soft_pogonion": "most anterior point of the soft-tissue chin",
        "pronasale": "most anterior point of the nose",
        "soft_nasion": "deepest point of the soft tissue between forehead and nose",
        "subnasale": "junction of columella and upper lip (deepest behind pronasale-labrale superius)",
        "soft_a": "deepest point of the upper lip concavity (behind subnasale-labrale superius)",
        "labrale_superius": "most anterior point of the upper lip",
        "labrale_inferius": "most anterior point of the lower lip",
        "soft_b": "deepest point of the labiomental fold (behind labrale inferius-soft pogonion)",
    }
    edge_rows = int(round(2.0 / step))
    for name, (i, status) in soft.items():
        if name == "stomion":
            continue
        note = notes[name]
        if status == "approximated":
            note += ("; the profile shows no prominence here: the most convex point" if name.startswith("labrale")
                     else "; the profile shows no prominence: the end of its search window" if name == "soft_pogonion"
                     else "; the concavity is shallower than 0.5 mm")
        if cut[max(i - edge_rows, 0) : i + edge_rows + 1].any():  # the scan cuts the skin next to it
            status, note = "approximated", note + "; " + AT_SCAN_EDGE
        lm[name] = Landmark(name, frame.to_lps([[0.0, f_skin_ok[i], v[i]]])[0], status, note)
    if "stomion" in soft:
        i = soft["stomion"][0]
        info["stomion_z"] = float(frame.to_lps([[0.0, f_skin_ok[i], v[i]]])[0][2])
        ref = min(f_skin_ok[soft["labrale_superius"][0]], f_skin_ok[soft["labrale_inferius"][0]])
        slit = _slit(v, f_tissue, ref, i)
        if slit is None:
            p = frame.to_lps([[0.0, f_skin_ok[i], v[i]]])[0]
            for name in ("stomion_superius", "stomion_inferius"):
                lm[name] = Landmark(name, p.copy(), "detected", "lips closed: the deepest point of the notch between the lips")
        else:
            a, b = slit
            info["mouth_slit_mm"] = float((b - a + 1) * step)
            for name, r, how in (("stomion_superius", min(b + 1, v.size - 1), "lowest point of the upper lip (roof of the mouth slit)"),
                                 ("stomion_inferius", max(a - 1, 0), "highest point of the lower lip (floor of the mouth slit)")):
                vr = v[r] + (-0.5 if r > b else 0.5) * step
                lm[name] = Landmark(name, frame.to_lps([[0.0, f_tissue[r], vr]])[0], "detected", how)
    if "menton" in hard2:
        # soft menton: the skin below hard menton (along the head's inferior axis)
        mu, mv = hard2["menton"]
        jc = int(np.clip(np.searchsorted(u, mu), 0, u.size - 1))
        col = sec["skin"][:, jc]
        below = np.flatnonzero((v < mv) & (col < 0.5))
        if below.size:
            r = below[-1]
            t = (0.5 - col[r]) / max(col[r + 1] - col[r], 1e-9)
            lm["soft_menton"] = Landmark("soft_menton", frame.to_lps([[0.0, u[jc], v[r] + t * step]])[0], "detected",
                                         "soft-tissue chin outline directly below menton")
    for name in LANDMARKS:
        if name not in lm:
            why = "outside the field of view" if LANDMARKS[name][1] == "soft" and cut.any() else "not found on the profile"
            lm[name] = _missing(name, why)
    lm = {name: lm[name] for name in LANDMARKS}
    op, on = occlusal_plane(lm, frame.superior)
    info["profile_cut_rows"] = int(cut.sum())
    ceph = Cephalometry(landmarks=lm, frame=frame, occlusal_point=op, occlusal_normal=on, dentate=dentate, info=info)
    return ceph if overrides is None else apply_overrides(ceph, overrides)


# ---------------------------------------------------------------------------------------
# overrides and 3D Slicer markups

#: Schema of the 3D Slicer markups files written (read: any ``markups`` file of this form).
MARKUPS_SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/"
                  "Schema/markups-schema-v1.0.3.json#")

#: Other names accepted for landmarks in override files (lower case).
ALIASES = {
    "prosthion": ("upper_incisor",), "pr": ("upper_incisor",), "incision superius": ("upper_incisor",),
    "upper incisor tip": ("upper_incisor",), "infradentale": ("lower_incisor",), "id": ("lower_incisor",),
    "lower incisor tip": ("lower_incisor",), "stomion": ("stomion_superius", "stomion_inferius"),
    "st": ("stomion_superius", "stomion_inferius"), "a point": ("a_point",), "b point": ("b_point",),
    "sls": ("soft_a",), "ils": ("soft_b",), "labiomental fold": ("soft_b",), "sm": ("soft_b",),
}


def _label_table() -> dict[str, tuple[str, ...]]:
    table: dict[str, tuple[str, ...]] = {}
    for key, (abbr, _) in LANDMARKS.items():
        for name in (key, key.replace("_", " "), key.replace("_", "-"), abbr, abbr.replace("-", "_"), abbr.replace("-", "")):
            table[name.lower()] = (key,)
    table.update(ALIASES)
    return table


def landmark_names(label: str, *, where: str = "") -> tuple[str, ...]:
    """The landmark key(s) a label means (a key, its abbreviation, or an alias, any case);
    unknown labels raise :class:`InputError` with the closest known label.

    Parameters
    ----------
    label : str
        A landmark key, abbreviation or alias.
    where : str, optional
        Prefix of the error message (e.g. the file).

    Returns
    -------
    tuple of str
        The landmark keys the label means.
    """
    table = _label_table()
    key = str(label).strip().lower()
    if key in table:
        return table[key]
    close = difflib.get_close_matches(key, list(table), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(LANDMARKS)})"
    raise InputError(f"{where}unknown landmark label {label!r}{hint}")


def read_markups(path) -> dict[str, np.ndarray]:
    """Landmark positions (LPS mm) from a 3D Slicer markups file (``.mrk.json``).

    Reads the control points of every markup in the file; each ``label`` names a
    landmark (see :func:`landmark_names`); points whose ``positionStatus`` is
    ``"undefined"`` are skipped. ``coordinateSystem`` ``"LPS"`` is read as is,
    ``"RAS"`` converted (x and y negated). Any problem raises a one-line
    :class:`InputError` naming the file.

    Parameters
    ----------
    path : str or Path
        The ``.mrk.json`` file.

    Returns
    -------
    dict of str to numpy.ndarray
        Landmark key -> (3,) position, LPS mm.
    """
    p = Path(path)
    where = f"{p}: "
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{where}no such landmark file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{where}cannot read the landmark file ({type(e).__name__})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{where}not a JSON file ({e.msg} at line {e.lineno}, column {e.colno})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list) or not doc["markups"]:
        raise InputError(f"{where}not a 3D Slicer markups file (no 'markups' list)")
    out: dict[str, np.ndarray] = {}
    for m, mk in enumerate(doc["markups"]):
        if not isinstance(mk, dict):
            raise InputError(f"{where}markup {m + 1} is not an object")
        system = str(mk.get("coordinateSystem", "LPS")).upper()
        if system not in ("LPS", "RAS"):
            raise InputError(f"{where}coordinateSystem {mk.get('coordinateSystem')!r} is not LPS or RAS")
        units = str(mk.get("coordinateUnits", "mm"))
        if units != "mm":
            raise InputError(f"{where}coordinateUnits {units!r}: only mm is supported")
        points = mk.get("controlPoints", [])
        if not isinstance(points, list):
            raise InputError(f"{where}markup {m + 1}: 'controlPoints' is not a list")
        for c, cp in enumerate(points):
            if not isinstance(cp, dict):
                raise InputError(f"{where}control point {c + 1} is not an object")
            label = cp.get("label")
            if not isinstance(label, str) or not label.strip():
                raise InputError(f"{where}control point {c + 1} has no label")
            if cp.get("positionStatus") == "undefined":
                continue
            names = landmark_names(label, where=where)
            pos = cp.get("position")
            if pos is None or (isinstance(pos, list) and len(pos) == 0):
                raise InputError(f"{where}control point {label!r} has no position")
            try:
                xyz = np.asarray(pos, dtype=np.float64).reshape(3)
            except (TypeError, ValueError):
                raise InputError(f"{where}control point {label!r}: position must be 3 numbers, got {pos!r}") from None
            if not np.all(np.isfinite(xyz)):
                raise InputError(f"{where}control point {label!r}: position {pos!r} is not finite")
            if system == "RAS":
                xyz = xyz * np.array([-1.0, -1.0, 1.0])
            for name in names:
                if name in out:
                    raise InputError(f"{where}landmark {name!r} is given twice")
                out[name] = xyz
    return out


def write_markups(ceph: "Cephalometry", path, *, name: str = "cephalometry") -> Path:
    """Write the landmarks (not the missing ones) as a 3D Slicer markups file, LPS.

    Labels are the landmark keys (:data:`LANDMARKS`); each point's description holds its
    abbreviation, status and note. Returns the path written.

    Parameters
    ----------
    ceph : Cephalometry
        The landmarks to write.
    path : str or Path
        The file to write (written atomically, folders created).
    name : str, optional
        The markup's name.

    Returns
    -------
    Path
        The path written.
    """
    p = Path(path)
    cps = []
    for k, lm in ceph.landmarks.items():
        if lm.status == "missing":
            continue
        cps.append({
            "id": str(len(cps) + 1), "label": k,
            "description": f"{LANDMARKS[k][0]}: {lm.status}; {lm.note}", "associatedNodeID": "",
            "position": [float(c) for c in lm.position],
            "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
            "selected": True, "locked": False, "visibility": True, "positionStatus": "defined",
        })
    doc = {"@schema": MARKUPS_SCHEMA, "markups": [{
        "type": "Fiducial", "name": name, "coordinateSystem": "LPS", "coordinateUnits": "mm", "locked": False,
        "fixedNumberOfControlPoints": False, "labelFormat": "%N-%d", "lastUsedControlPointNumber": len(cps),
        "controlPoints": cps, "measurements": [],
        "display": {"visibility": True, "opacity": 1.0, "color": [0.4, 1.0, 1.0], "pointLabelsVisibility": True,
                    "textScale": 3.0, "glyphType": "Sphere3D", "glyphScale": 2.0},
    }]}
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2), encoding="utf-8")
    tmp.replace(p)
    return p


def apply_overrides(ceph: "Cephalometry", overrides, *, source: str = "user") -> "Cephalometry":
    """A copy of ``ceph`` with landmarks replaced by the user's positions.

    ``overrides`` is a markups file path (read with :func:`read_markups`) or a mapping
    label -> (3,) LPS mm. Replaced landmarks get status ``"overridden"``; the occlusal
    plane is recomputed from the (possibly replaced) incisor and molar points.

    Parameters
    ----------
    ceph : Cephalometry
        The landmarks to start from (not changed).
    overrides : str, Path or dict
        A markups file or label -> (3,) LPS mm.
    source : str, optional
        Who gave the positions, for the landmarks' note (a file's path when read from one).

    Returns
    -------
    Cephalometry
        The new cephalometry.
    """
    if isinstance(overrides, (str, Path)):
        source = str(overrides)
        points = read_markups(overrides)
    else:
        points = {}
        for label, pos in dict(overrides).items():
            for name in landmark_names(label):
                xyz = np.asarray(pos, dtype=np.float64).reshape(-1)
                if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                    raise InputError(f"landmark {label!r}: position must be 3 finite numbers, got {pos!r}")
                points[name] = xyz
    lms = {k: Landmark(k, lm.position.copy(), lm.status, lm.note) for k, lm in ceph.landmarks.items()}
    for name, xyz in points.items():
        lms[name] = Landmark(name, xyz.copy(), "overridden", f"given by {source}")
    op, on = occlusal_plane(lms, ceph.frame.superior)
    return Cephalometry(landmarks=lms, frame=ceph.frame, occlusal_point=op, occlusal_normal=on,
                        dentate=dict(ceph.dentate), info=dict(ceph.info))


# ---------------------------------------------------------------------------------------
# published soft/hard tissue movement ratios

_RATIO_KEYS = ("id", "operation", "soft", "hard", "direction", "range", "typical", "sources", "verified")


def load_clinical_ratios(path=None) -> dict:
    """The published soft/hard tissue movement ratios (``data/clinical_ratios.yaml``).

    Returns ``{"ratios": [...], "sources": {...}}``: each ratio a dict with ``id``,
    ``operation``, ``soft`` and ``hard`` (landmark names of :data:`LANDMARKS`),
    ``direction``, ``range`` (low, high), ``typical``, ``sources`` (keys of
    ``sources``, each with authors, title, journal, year and DOI or pages) and
    ``verified`` (what was checked). ``path`` reads another file of the same form.
    A malformed file raises :class:`InputError`.

    Parameters
    ----------
    path : str or Path, optional
        Another ratio file (default: the packaged table).

    Returns
    -------
    dict
        ``{"ratios": [...], "sources": {...}}``.

    Examples
    --------
    >>> r = {x["id"]: x for x in load_clinical_ratios()["ratios"]}
    >>> r["bsso_setback_soft_pogonion"]["range"]
    (0.92, 1.05)
    """
    import yaml

    if path is None:
        from importlib.resources import files

        src = files("craniosim").joinpath("data/clinical_ratios.yaml")
        where, text = "clinical_ratios.yaml", src.read_text(encoding="utf-8")
    else:
        where = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise InputError(f"{where}: cannot read ({type(e).__name__})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(f"{where}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("ratios"), list) or not isinstance(doc.get("sources"), dict):
        raise InputError(f"{where}: expected 'ratios' (a list) and 'sources' (a mapping)")
    out = []
    for r in doc["ratios"]:
        missing = [k for k in _RATIO_KEYS if not isinstance(r, dict) or k not in r]
        if missing:
            raise InputError(f"{where}: ratio {r.get('id', '?') if isinstance(r, dict) else r!r} lacks {', '.join(missing)}")
        for k in ("soft", "hard"):
            if r[k] not in LANDMARKS:
                raise InputError(f"{where}: ratio {r['id']}: unknown landmark {r[k]!r}")
        lo, hi = (float(x) for x in r["range"])
        if not lo <= float(r["typical"]) <= hi:
            raise InputError(f"{where}: ratio {r['id']}: typical {r['typical']} outside its range {lo}..{hi}")
        for s in r["sources"]:
            if s not in doc["sources"]:
                raise InputError(f"{where}: ratio {r['id']}: unknown source {s!r}")
        out.append({**r, "range": (lo, hi), "typical": float(r["typical"])})
    return {"ratios": out, "sources": doc["sources"]}
