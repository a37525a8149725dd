"""The built-in synthetic head CT (the embedded default) and its ground truth.

:func:`make_phantom` samples an analytic head, built from implicit shapes (approximate
signed distance functions of ellipsoids, rounded boxes, tapered capsules and extruded
polylines, blended with smooth unions), on a regular grid of about 1 mm voxels. The
same analytic label function (:func:`label_at`) answers ground-truth queries at any
point, so :meth:`Phantom.layer_thickness` measures the layers of the analytic head
(label changes located to ~0.002 mm), independent of the voxel grid; the voxel labels
are exactly that function sampled at the voxel centres.

Geometry: LPS millimetres, identity direction, the head's centre near the origin,
face toward -y (anterior), vertex toward +z. Grid: x in [-85, 85], y in [-125, 110],
z in [-135, 105] mm (171 x 236 x 241 voxels at 1 mm).

Anatomy and Hounsfield units (``labels`` codes in brackets):

============================  =========  =============================================
tissue                        HU         where
============================  =========  =============================================
air [0]                       -1000      outside, and the mouth slit (stomion groove)
skin / dermis [1]             +40        1.5 mm shell under the outer surface
subcutaneous fat [2]          -100       2 mm (forehead, scalp) to ~7 mm (cheeks),
                                         ~5 mm at the chin; also the orbital fat
muscle / soft tissue [3]      +40        everything else inside the head that is not
                                         listed below (muscle, tongue, neck); the
                                         brain (+35) and the eyeballs (+15) also carry
                                         label 3
cortical bone [4]             +1400      2 mm tables of the cranium, walls of the face
cancellous bone [4]           +500       cranial diploe (3 mm), core of the mandible
                                         and of the cervical spine
teeth [5]                     +2000      upper and lower dental arches
cavity, air inside [6]        -1000      nasal cavity (incl. the nostrils), maxillary
                                         sinuses
============================  =========  =============================================

Bones: cranium (ellipsoidal shell, 7 mm, with a skull base rising toward the front),
orbital frame with two orbits (eyeball and orbital fat inside), zygomas and zygomatic
arches, midface block (maxilla) with nasal cavity, maxillary sinuses and palate,
upper alveolar process with the upper teeth, cervical spine joined to the skull base,
and a **separate mandible**: anterior arch and posterior body (extruded polylines),
mental protuberance (chin), rami, coronoid processes, condylar necks and condyles.
Each condyle sits in a glenoid fossa carved into the skull base; every skull voxel is
at least :data:`GAP_MM` (2.5 mm) from the mandible and the lower teeth are
:data:`OCCLUSAL_GAP_MM` (2 mm) below the upper teeth, so a bone threshold plus
26-connected components separates the mandible from the skull at spacings up to
1.25 mm.

Soft tissue: the outer surface is a smooth union of the cranium envelope (5.5 mm over
the bone), the upper face, the midface (~10-12 mm over the maxilla and cheeks), the
lower face (~10-12 mm over the mandible), nose (with nostrils), upper and lower lips
(~14 mm over the incisors) meeting at the stomion ``lip_z`` = -62 mm, and a closed neck
stub ending at z = -124 mm.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import forked
from .errors import InputError
from .heap import kept_heap
from .volume import Volume

#: Minimum distance (mm) between any skull voxel and the mandible (condyles in fossae).
GAP_MM = 2.5
#: Vertical gap (mm) between the upper and the lower teeth.
OCCLUSAL_GAP_MM = 2.0
#: Height (LPS z, mm) of the occlusal plane and of the stomion.
Z_OCCLUSAL = -62.0
LIP_Z = Z_OCCLUSAL
#: Half width (mm, before the variant's scale) of the mouth slit: the commissures lie at x = ±this.
SLIT_HALF_WIDTH_MM = 20.0
#: Grid extent (mm) of the phantom, voxel centres at the bounds.
BOUNDS = np.array([[-85.0, 85.0], [-125.0, 110.0], [-135.0, 105.0]])

# material codes -> (label, HU)
(_AIR, _SKIN, _FAT, _MUSCLE, _CORTICAL, _TEETH, _CAVITY, _CANCELLOUS, _BRAIN, _EYE,
 _M_CORTICAL, _M_CANCELLOUS, _M_TEETH) = range(13)
_MAT_LABEL = np.array([0, 1, 2, 3, 4, 5, 6, 4, 3, 3, 4, 4, 5], dtype=np.uint8)
_MAT_HU = np.array([-1000, 40, -100, 40, 1400, 2000, -1000, 500, 35, 15, 1400, 500, 2000], dtype=np.int16)
_MAT_HU_F32 = _MAT_HU.astype(np.float32)
_MAT_MANDIBLE = np.zeros(13, bool)
_MAT_MANDIBLE[[_M_CORTICAL, _M_CANCELLOUS, _M_TEETH]] = True
_MAT_BONE = (_MAT_LABEL == 4) | (_MAT_LABEL == 5)  # bone or teeth

LABEL_NAMES = {0: "air", 1: "skin", 2: "fat", 3: "muscle", 4: "bone", 5: "teeth", 6: "cavity"}

_BLOCK_MM = 32.0  # edge of the blocks the grid is sampled in
_MARGIN = np.float32(20.0)  # mm: a shape farther than this from a point cannot change its label


# ---------------------------------------------------------------------------------------
# implicit primitives (vectorised over flat float32 arrays x, y, z)


class _Shape:
    """An (approximate) signed distance function with an axis-aligned bounding box."""

    __slots__ = ("fn", "lo", "hi", "lo_m", "hi_m", "lo_t", "hi_t")

    def __init__(self, fn, lo, hi) -> None:
        self.fn = fn
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.lo_m, self.hi_m = self.lo - _MARGIN, self.hi + _MARGIN  # the box grown by the margin
        self.lo_t = tuple(float(v) for v in self.lo_m)  # (the same doubles, for the per-block tests)
        self.hi_t = tuple(float(v) for v in self.hi_m)

    def __call__(self, x, y, z, box: "_Box"):
        """Distances at the points; ``None`` when the whole point set is far (> margin).

        Inside a partly covered point set, points farther than the margin from the
        bounding box get the constant ``_MARGIN`` (inert: every label decision uses
        thresholds and blend radii well below it), so labels do not depend on how
        points are grouped into blocks.
        """
        lo, hi = self.lo_t, self.hi_t
        blo, bhi = box.lo, box.hi
        if (lo[0] > bhi[0] or lo[1] > bhi[1] or lo[2] > bhi[2]
                or hi[0] < blo[0] or hi[1] < blo[1] or hi[2] < blo[2]):
            return None
        if (lo[0] <= blo[0] and lo[1] <= blo[1] and lo[2] <= blo[2]
                and hi[0] >= bhi[0] and hi[1] >= bhi[1] and hi[2] >= bhi[2]):
            return self.fn(x, y, z)
        if box.axes is not None:  # a grid block's axes: the points within the box are a sub-grid
            cut = _sub_grid(box.axes, lo[::-1], hi[::-1])
            out = np.full(box.shape, _MARGIN, np.float32)
            if cut:
                kz, jy, ix = cut
                out[kz, jy, ix] = self.fn(x[:, :, ix], y[:, jy, :], z[kz, :, :])
            return out
        if x.ndim == 3:  # (axes not ascending: the points are masked one by one)
            x, y, z = (np.broadcast_to(c, box.shape) for c in (x, y, z))
        lo, hi = self.lo_m, self.hi_m
        sel = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2])
        out = np.full(x.shape, _MARGIN, np.float32)
        if sel.any():
            out[sel] = self.fn(x[sel], y[sel], z[sel])
        return out


class _Box:
    """The points a shape is evaluated at, as :meth:`_Shape.__call__` tests them: their
    bounds (``lo``, ``hi``: x, y, z as Python floats, the same doubles as numpy's) and,
    for a grid block (axes shaped ``(1, 1, nx)``, ``(1, ny, 1)``, ``(nz, 1, 1)``, each
    ascending), its axes as lists of floats (z, y, x), else None; ``shape`` the points'."""

    __slots__ = ("lo", "hi", "axes", "shape")

    def __init__(self, x, y, z) -> None:
        self.shape = np.broadcast_shapes(x.shape, y.shape, z.shape)
        self.lo = (float(x.min()), float(y.min()), float(z.min()))
        self.hi = (float(x.max()), float(y.max()), float(z.max()))
        self.axes = None
        if x.ndim == 3:
            axes = tuple(c.reshape(-1).tolist() for c in (z, y, x))
            if all(a[i] <= a[i + 1] for a in axes for i in range(len(a) - 1)):
                self.axes = axes


def _sub_grid(axes, lo, hi) -> tuple[slice, ...]:
    """The slices (one per axis, in ``axes``' order: z, y, x) of the grid points within
    ``lo..hi``: the points ``lo <= c <= hi`` of each ascending axis (the same comparisons
    of doubles as on the points themselves); ``()`` when none is."""
    from bisect import bisect_left, bisect_right

    cut = []
    for c, l, h in zip(axes, lo, hi):
        i0, i1 = bisect_left(c, l), bisect_right(c, h)
        if i1 <= i0:
            return ()
        cut.append(slice(i0, i1))
    return tuple(cut)


def _ellipsoid(c, r) -> _Shape:
    c = np.asarray(c, np.float32)
    r = np.asarray(r, np.float32)

    def fn(x, y, z):
        px, py, pz = (x - c[0]) / r[0], (y - c[1]) / r[1], (z - c[2]) / r[2]
        # k0 (k0 - 1) / max(k1, 1e-6) where k1 > 1e-6, else -min(r); the same operations
        # in the same order, in place in the two block-sized arrays
        k0 = px * px + py * py + pz * pz
        np.sqrt(k0, out=k0)
        k1 = (px / r[0]) ** 2 + (py / r[1]) ** 2 + (pz / r[2]) ** 2
        np.sqrt(k1, out=k1)
        centre = k1 <= 1e-6
        np.maximum(k1, 1e-6, out=k1)
        out = k0 - 1.0
        out *= k0
        out /= k1
        out[centre] = -r.min()
        return out

    return _Shape(fn, c - r, c + r)


def _superellipsoid4(c, r) -> _Shape:
    """A box-like superellipsoid (exponent 4); distance scaled by the smallest radius."""
    c = np.asarray(c, np.float32)
    r = np.asarray(r, np.float32)
    s = np.float32(r.min())

    def fn(x, y, z):
        px, py, pz = ((x - c[0]) / r[0]) ** 2, ((y - c[1]) / r[1]) ** 2, ((z - c[2]) / r[2]) ** 2
        return (np.sqrt(np.sqrt(px * px + py * py + pz * pz)) - 1.0) * s

    return _Shape(fn, c - r, c + r)


def _round_box(c, h, rounding=1.0) -> _Shape:
    """Exact SDF of an axis-aligned box of half sizes ``h`` with rounded edges."""
    c = np.asarray(c, np.float32)
    h = np.asarray(h, np.float32) - rounding

    def fn(x, y, z):
        qx, qy, qz = np.abs(x - c[0]) - h[0], np.abs(y - c[1]) - h[1], np.abs(z - c[2]) - h[2]
        out = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2 + np.maximum(qz, 0) ** 2)
        return out + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0) - rounding

    return _Shape(fn, c - h - rounding, c + h + rounding)


def _capsule(a, b, ra, rb) -> _Shape:
    """Tapered capsule from ``a`` (radius ``ra``) to ``b`` (radius ``rb``)."""
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    ab = b - a
    ll = np.float32(ab @ ab)

    def fn(x, y, z):
        dx, dy, dz = x - a[0], y - a[1], z - a[2]
        t = np.clip((dx * ab[0] + dy * ab[1] + dz * ab[2]) / ll, 0, 1)
        ex, ey, ez = dx - t * ab[0], dy - t * ab[1], dz - t * ab[2]
        return np.sqrt(ex * ex + ey * ey + ez * ez) - (ra + t * (rb - ra))

    rmax = max(ra, rb)
    return _Shape(fn, np.minimum(a, b) - rmax, np.maximum(a, b) + rmax)


def _extruded_polyline(pts, w, zlo, zhi) -> _Shape:
    """Exact SDF of a 2-D band of half-width ``w`` around a polyline (xy), extruded in z."""
    pts = np.asarray(pts, np.float32)

    def fn(x, y, z):
        d2 = None
        for a, b in zip(pts[:-1], pts[1:]):
            ab = b - a
            dx, dy = x - a[0], y - a[1]
            t = np.clip((dx * ab[0] + dy * ab[1]) / np.float32(ab @ ab), 0, 1)
            ex, ey = dx - t * ab[0], dy - t * ab[1]
            d = ex * ex + ey * ey
            d2 = d if d2 is None else np.minimum(d2, d)
        dxy = np.sqrt(d2) - w
        dz = np.maximum(zlo - z, z - zhi)
        out = np.sqrt(np.maximum(dxy, 0) ** 2 + np.maximum(dz, 0) ** 2)
        return out + np.minimum(np.maximum(dxy, dz), 0)

    lo = [pts[:, 0].min() - w, pts[:, 1].min() - w, zlo]
    hi = [pts[:, 0].max() + w, pts[:, 1].max() + w, zhi]
    return _Shape(fn, lo, hi)


def _extruded_ellipse(c, r, zlo, zhi) -> _Shape:
    """An elliptic cylinder (approximate 2-D distance) from ``zlo`` to ``zhi``."""
    c = np.asarray(c, np.float32)
    r = np.asarray(r, np.float32)

    def fn(x, y, z):
        px, py = (x - c[0]) / r[0], (y - c[1]) / r[1]
        k0 = np.sqrt(px * px + py * py)
        k1 = np.sqrt((px / r[0]) ** 2 + (py / r[1]) ** 2)
        dxy = np.where(k1 > 1e-6, k0 * (k0 - 1.0) / np.maximum(k1, 1e-6), -r.min())
        dz = np.maximum(zlo - z, z - zhi)
        out = np.sqrt(np.maximum(dxy, 0) ** 2 + np.maximum(dz, 0) ** 2)
        return out + np.minimum(np.maximum(dxy, dz), 0)

    return _Shape(fn, [c[0] - r[0], c[1] - r[1], zlo], [c[0] + r[0], c[1] + r[1], zhi])


def _union(shapes, x, y, z, box: _Box):
    """Hard union (min) of shapes; ``None`` where every shape was culled."""
    out = None
    for s in shapes:
        d = s(x, y, z, box)
        if d is not None:
            out = d if out is None else np.minimum(out, d)
    return out


def _smooth_union(shapes, k, x, y, z, box: _Box):
    """Polynomial smooth minimum (blend radius ``k`` mm) of shapes."""
    out = None
    for s in shapes:
        d = s(x, y, z, box)
        if d is not None:
            out = d if out is None else _smooth_min(out, d, k)
    return out


# ---------------------------------------------------------------------------------------
# the anatomy

_CRAN_C = (0.0, 5.0, 15.0)
_CRAN_R = (70.0, 92.0, 78.0)
_CRANIAL_SHELL = 7.0
_TABLE = 2.0


def _arch(a, b, yc, theta_max_deg, n=10):
    t = np.radians(np.linspace(-theta_max_deg, theta_max_deg, n))
    return np.stack([a * np.sin(t), yc - b * np.cos(t)], axis=1)


_DENTAL_ARCH = _arch(25.0, 30.0, -45.0, 100.0)
_MAND_ARCH = np.concatenate(
    [[[-45.0, -2.0], [-36.0, -30.0]], _arch(27.0, 30.0, -45.0, 90.0, 9), [[36.0, -30.0], [45.0, -2.0]]]
)


# ---------------------------------------------------------------------------------------
# variants

#: Angle classes of the jaw relation, by mandible position (variant ``N`` has class
#: ``JAW_CLASSES[N % 3]``).
JAW_CLASSES = ("I", "II", "III")
# Weyl sequences (fractional parts of sqrt of primes): evenly spread, exactly reproducible
_WEYL = (0.4142135623730951, 0.7320508075688772, 0.2360679774997898, 0.6457513110645907, 0.3166247903554,
         0.6055512754639891)


@dataclass(frozen=True)
class PhantomVariant:
    """The parameters of one phantom variant (:func:`phantom_variant`).

    Attributes
    ----------
    variant : int
        The variant number (0: the original phantom).
    scale : float
        Head size: the whole head is scaled by this about the origin.
    soft_mm : float
        Extra facial soft-tissue thickness (mm, before scaling): the face, nose and lips
        move outward by this much (negative: thinner).
    fat_factor : float
        Factor on the subcutaneous fat thickness.
    jaw_class : str
        Angle class of the jaw relation: ``"I"``, ``"II"`` (mandible retruded) or ``"III"``
        (mandible protruded).
    mandible_mm : float
        Mandible (with the lower teeth, chin and lower lip) moved posteriorly (+y) by this
        (mm, before scaling): positive for class II, negative for class III.
    arch_mm : float
        Half-width of the dental arches (mm; the mandible follows).
    crown_mm : float
        Height of the upper teeth above the occlusal plane (mm; the lower teeth likewise).
    """

    variant: int = 0
    scale: float = 1.0
    soft_mm: float = 0.0
    fat_factor: float = 1.0
    jaw_class: str = "I"
    mandible_mm: float = 0.0
    arch_mm: float = 25.0
    crown_mm: float = 16.0


def phantom_variant(variant: int = 0) -> PhantomVariant:
    """The deterministic parameters of phantom variant ``variant``.

    Variant 0 is the original phantom. Variant ``N`` has jaw class ``JAW_CLASSES[N % 3]``
    (class II: mandible 2.5-4.5 mm retruded; class III: 3-6 mm protruded; class I:
    within 1 mm), head size 0.93-1.07, facial soft tissue -1.5..+3 mm, fat x0.8-1.3,
    arch half-width 23-27 mm and crown height 13-18 mm, spread evenly over N.

    Parameters
    ----------
    variant : int
        Non-negative variant number.

    Returns
    -------
    PhantomVariant

    Raises
    ------
    InputError
        For a negative or non-integer variant.

    Examples
    --------
    >>> phantom_variant(0) == PhantomVariant()
    True
    >>> [phantom_variant(n).jaw_class for n in (1, 2, 3)]
    ['II', 'III', 'I']
    """
    if isinstance(variant, bool) or not isinstance(variant, (int, np.integer)) or variant < 0:
        raise InputError(f"phantom variant must be a non-negative integer, got {variant!r}")
    n = int(variant)
    if n == 0:
        return PhantomVariant()
    u = [(n * w) % 1.0 for w in _WEYL]
    jaw = JAW_CLASSES[n % 3]
    shift = {"I": -1.0 + 2.0 * u[5], "II": 2.5 + 2.0 * u[5], "III": -3.0 - 3.0 * u[5]}[jaw]
    return PhantomVariant(
        variant=n,
        scale=round(0.93 + 0.14 * u[0], 4),
        soft_mm=round(-1.5 + 4.5 * u[1], 3),
        fat_factor=round(0.8 + 0.5 * u[2], 3),
        jaw_class=jaw,
        mandible_mm=round(shift, 3),
        arch_mm=round(23.0 + 4.0 * u[3], 3),
        crown_mm=round(13.0 + 5.0 * u[4], 3),
    )


class _Anatomy:
    """The phantom's shapes (built once)."""

    def __init__(self, v: PhantomVariant = PhantomVariant()) -> None:
        self.v = v
        zo = Z_OCCLUSAL
        g2 = OCCLUSAL_GAP_MM / 2.0
        t, dy = v.soft_mm, v.mandible_mm  # (both 0 for variant 0: every shape as it was)
        # --- outer skin surface (smooth union)
        self.soft = [
            _ellipsoid(_CRAN_C, (75.5, 97.5, 83.5)),  # scalp and forehead
            _ellipsoid((0, -52, -5), (66 + t, 43 + t, 30 + t)),  # brows, eyelids
            _ellipsoid((0, -42, -46), (72 + t, 53 + t, 46 + t)),  # midface, cheeks
            _ellipsoid((0, -15, -65), (66 + t, 48 + t, 38 + t)),  # jaw angles, masseters
            _ellipsoid((0, -40 + dy, -82), (60 + t, 50 + t, 24 + t)),  # lower face, submental
            _ellipsoid((0, -81 + dy, -88), (22 + t, 14 + t, 14 + t)),  # chin
            _extruded_ellipse((0, 15), (56, 58), -124.0, -10.0),  # neck stub
        ]
        self.nose = [
            _capsule((0, -91 - t, -10), (0, -111 - t, -41), 4.0, 7.0),  # dorsum and tip
            _ellipsoid((0, -99 - t, -43), (17, 11, 7.5)),  # alae and columella
        ]
        self.lips = [
            _ellipsoid((0, -84 - t, zo + 6.0), (25, 8.5, 7.5)),
            _ellipsoid((0, -83.5 - t + dy, zo - 6.0), (23, 8.5, 7.5)),
        ]
        self.slit_y = -84.0 - t + 0.5 * max(dy, 0.0)  # the mouth slit reaches back to here
        da = v.arch_mm - 25.0
        dental = _DENTAL_ARCH if da == 0 else _arch(25.0 + da, 30.0, -45.0, 100.0)
        lower_dental = dental + np.array([0.0, dy]) if dy else dental
        mand_arch = _MAND_ARCH if da == 0 else np.concatenate(
            [[[-45.0, -2.0], [-36.0 - da, -30.0]], _arch(27.0 + da, 30.0, -45.0, 90.0, 9), [[36.0 + da, -30.0], [45.0, -2.0]]]
        )
        mand_arch = mand_arch + np.array([0.0, dy]) if dy else mand_arch
        self.dental_arch = dental
        # --- cranium
        self.cran_outer = _ellipsoid(_CRAN_C, _CRAN_R)
        # --- skull (everything but the mandible)
        self.face_bone = [
            _superellipsoid4((0, -70, -2), (52, 16, 16)),  # orbital frame
            _ellipsoid((0, -59, -30), (50, 25, 22)),  # midface block (maxilla)
            *[_ellipsoid((s * 46, -62, -20), (10, 12, 12)) for s in (1, -1)],  # zygomas
            *[_capsule((s * 46, -60, -20), (s * 62, -8, -12), 4.0, 4.0) for s in (1, -1)],  # zygomatic arches
            _extruded_polyline(dental, 6.0, zo + 8.0, -30.0),  # upper alveolar process
            _capsule((0, 30, -25), (0, 30, -128), 9.0, 9.0),  # cervical spine
        ]
        self.upper_teeth = _extruded_polyline(dental, 3.5, zo + g2, zo + v.crown_mm)
        self.orbits = [_ellipsoid((s * 32, -72, -2), (16, 24, 15)) for s in (1, -1)]
        self.eyes = [_ellipsoid((s * 32, -74, -2), (11, 11, 11)) for s in (1, -1)]
        self.cavities = [
            _ellipsoid((0, -62, -30), (10, 24, 19)),  # nasal cavity
            _capsule((0, -84, -26), (0, -100, -40), 6.0, 3.0),  # nasal vestibule
            *[_ellipsoid((s * 7, -101, -43), (3.5, 6, 3.5)) for s in (1, -1)],  # nostrils
            *[_ellipsoid((s * 24, -60, -33), (12, 14, 12)) for s in (1, -1)],  # sinuses
        ]
        # --- mandible
        self.mandible = [
            _extruded_polyline(mand_arch, 6.0, -94.0, zo - 8.0),  # body
            _ellipsoid((0, -79 + dy, -88), (14, 6, 8)),  # mental protuberance
            *[_round_box((s * 46.5, -10 + dy, -60), (3.5, 14, 26), 1.5) for s in (1, -1)],  # rami
            *[_ellipsoid((s * 45, -20 + dy, -36), (3, 5, 9)) for s in (1, -1)],  # coronoids
            *[_ellipsoid((s * 48, -3 + dy, -40), (4, 5, 9)) for s in (1, -1)],  # condylar necks
            *[_ellipsoid((s * 48, -3 + dy, -28), (9, 5, 5)) for s in (1, -1)],  # condyles
        ]
        self.lower_teeth = _extruded_polyline(lower_dental, 3.5, zo - v.crown_mm, zo - g2)

    # -----------------------------------------------------------------------------------
    def materials(self, x, y, z) -> np.ndarray:
        """Material codes at points: flat float32 arrays of one shape, or a grid block's
        axes shaped to broadcast (``(1, 1, nx)``, ``(1, ny, 1)``, ``(nz, 1, 1)``; each
        shape is then computed on the sub-grid its box covers, the same operations point
        by point, so the same codes)."""
        box = _Box(x, y, z)
        shape = box.shape
        mat = np.zeros(shape, np.uint8)
        skin = _smooth_union(self.soft, 10.0, x, y, z, box)
        if skin is None:
            return mat
        nose = _smooth_union(self.nose, 6.0, x, y, z, box)
        if nose is not None:
            skin = _smooth_min(skin, nose, 5.0)
        lips = _smooth_union(self.lips, 2.0, x, y, z, box)
        if lips is not None:
            skin = _smooth_min(skin, lips, 5.0)
        inside = skin < 0
        if not inside.any():
            return mat
        # soft-tissue layers by depth below the outer surface
        mat[inside] = _MUSCLE
        f = self.v.fat_factor
        shell = np.flatnonzero(inside & (skin > -(1.5 + f * _FAT_MAX)))
        if shell.size:
            sx, sy, sz = (np.broadcast_to(c, shape).reshape(-1)[shell] for c in (x, y, z))
            ss = skin.reshape(-1)[shell]
            fat_depth = 1.5 + f * _fat_thickness(sx, sy, sz)
            flat = mat.reshape(-1)
            flat[shell[ss > -fat_depth]] = _FAT
            flat[shell[ss > -1.5]] = _SKIN
        # cranium
        co = self.cran_outer(x, y, z, box)
        if co is not None:
            zb = _skull_base(y)
            cran = (co < 0) & (z > zb - 10.0)
            brain = (co < -_CRANIAL_SHELL) & (z > zb)
            mat[brain] = _BRAIN
            shell = cran & ~brain
            diploe = shell & (co < -_TABLE) & (co > -(_CRANIAL_SHELL - _TABLE)) & (z > zb)
            mat[shell] = _CORTICAL
            mat[diploe] = _CANCELLOUS
        # face bones
        fb = _union(self.face_bone, x, y, z, box)
        if fb is not None:
            mat[fb < 0] = _CORTICAL
            spine = self.face_bone[-1](x, y, z, box)
            if spine is not None:
                mat[spine < -2.0] = _CANCELLOUS
        orb = _union(self.orbits, x, y, z, box)
        if orb is not None:
            mat[orb < 0] = _FAT
            eye = _union(self.eyes, x, y, z, box)
            if eye is not None:
                mat[eye < 0] = _EYE
        cav = _union(self.cavities, x, y, z, box)
        if cav is not None:
            mat[(cav < 0) & inside] = _CAVITY
        ut = self.upper_teeth(x, y, z, box)
        if ut is not None:
            mat[ut < 0] = _TEETH
        # mandible: the skull is carved wherever it comes within GAP_MM of it
        md = _union(self.mandible, x, y, z, box)
        lt = self.lower_teeth(x, y, z, box)
        if md is not None:
            near = md < GAP_MM
            if lt is not None:
                near |= lt < OCCLUSAL_GAP_MM * 0.999
            bone_here = (mat == _CORTICAL) | (mat == _CANCELLOUS) | (mat == _TEETH)
            mat[near & bone_here] = _MUSCLE
            mat[md < 0] = _M_CORTICAL
            mat[md < -2.0] = _M_CANCELLOUS
        if lt is not None:
            mat[lt < 0] = _M_TEETH
        # the mouth slit (stomion groove), open to the air
        slit = (np.abs(z - LIP_Z) < 0.8) & (y < self.slit_y) & (np.abs(x) < SLIT_HALF_WIDTH_MM) & inside
        mat[slit] = _AIR
        mat[~inside] = _AIR
        return mat


def _smooth_min(a, b, k):
    """Quadratic smooth minimum; exactly ``min(a, b)`` where ``|a - b| >= k``."""
    h = a - b  # max(k - |a - b|, 0) / k, in place
    np.abs(h, out=h)
    np.subtract(k, h, out=h)
    np.maximum(h, 0.0, out=h)
    h /= k
    blend = h * (0.25 * k)
    blend *= h
    out = np.minimum(a, b)
    out -= blend
    return out


def _skull_base(y):
    """Height (z, mm) of the cranial floor: -20 posteriorly, rising to +15 at the front."""
    return -20.0 + 35.0 / (1.0 + np.exp((y + 52.0) / 5.0))


_FAT_MAX = 10.0  # mm, bound of _fat_thickness


def _fat_thickness(x, y, z):
    """Subcutaneous fat thickness (mm): 2 mm base, thicker over the cheeks and chin."""
    ax = np.abs(x)
    cheek = np.exp(-((ax - 38.0) ** 2 + (z + 45.0) ** 2) / (2 * 14.0**2))
    chin = np.exp(-(ax**2 + (z + 90.0) ** 2) / (2 * 12.0**2)) * (y < -40)
    return 2.0 + 5.0 * cheek * (y < -20) + 3.0 * chin


_ANATOMIES: dict[int, _Anatomy] = {}


def _anatomy(variant: int = 0) -> _Anatomy:
    """The shapes of a variant in its unscaled frame (built once per variant)."""
    an = _ANATOMIES.get(variant)
    if an is None:
        if len(_ANATOMIES) >= 16:
            _ANATOMIES.pop(next(iter(_ANATOMIES)))
        an = _ANATOMIES[variant] = _Anatomy(phantom_variant(variant))
    return an


def label_at(points: np.ndarray, variant: int = 0) -> np.ndarray:
    """Ground-truth tissue labels (uint8, codes of :data:`LABEL_NAMES`) at (n, 3) LPS mm.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) LPS mm.
    variant : int
        The phantom variant (:func:`phantom_variant`).

    Returns
    -------
    numpy.ndarray
        (n,) uint8 labels.
    """
    an = _anatomy(variant)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = (p if an.v.scale == 1.0 else p / an.v.scale).astype(np.float32)
    out = np.empty(p.shape[0], np.uint8)
    step = 1 << 19
    for s in range(0, p.shape[0], step):
        q = p[s : s + step]
        out[s : s + step] = _MAT_LABEL[an.materials(q[:, 0].copy(), q[:, 1].copy(), q[:, 2].copy())]
    return out


# ---------------------------------------------------------------------------------------
# the phantom


@dataclass(eq=False)
class Phantom:
    """The synthetic head CT with its ground truth (see the module docstring).

    ``labels`` (uint8[k, j, i]): 0 air, 1 skin, 2 fat, 3 muscle/soft tissue, 4 bone,
    5 teeth, 6 cavity. ``bone_mask``: labels 4 or 5. ``mandible_mask``: the mandible
    and the lower teeth. ``lip_z``: stomion height (z, mm); ``stomion``: the stomion on
    the skin surface in the mid-sagittal plane; ``upper_centre``/``lower_centre``:
    points inside the maxilla and the mandible (ray targets of the tissue model).
    ``variant``: the variant number (:func:`phantom_variant`); the ground-truth methods
    answer for that variant. ``codes`` (uint8[k, j, i]) are the voxels' material codes,
    from which ``labels``, ``bone_mask`` and ``mandible_mask`` are made when first asked
    for (a caller that needs only the CT, such as ``craniosim demo``, never makes them).
    """

    volume: Volume
    codes: np.ndarray
    lip_z: float
    stomion: np.ndarray
    upper_centre: np.ndarray
    lower_centre: np.ndarray
    variant: int = 0

    @functools.cached_property
    def labels(self) -> np.ndarray:
        """uint8[k, j, i] tissue labels (codes of :data:`LABEL_NAMES`)."""
        return _MAT_LABEL[self.codes]

    @functools.cached_property
    def bone_mask(self) -> np.ndarray:
        """bool[k, j, i]: bone or teeth (labels 4 or 5)."""
        return _MAT_BONE[self.codes]

    @functools.cached_property
    def mandible_mask(self) -> np.ndarray:
        """bool[k, j, i]: the mandible and the lower teeth."""
        return _MAT_MANDIBLE[self.codes]

    @property
    def params(self) -> PhantomVariant:
        """The variant's parameters."""
        return phantom_variant(self.variant)

    def layer_thickness(
        self, points: np.ndarray, directions: np.ndarray, *, max_mm: float = 80.0, step: float = 0.25
    ) -> np.ndarray:
        """Thickness (mm) of (skin, fat, muscle) along each ray until the first bone.

        ``points`` (n, 3) are skin points, ``directions`` (n, 3) the (inward) rays;
        returns (n, 3) lengths of label 1, 2 and 3 met from each point to the first
        bone or tooth (air and cavities are not counted), from the analytic phantom:
        labels are sampled every ``step`` mm and each change of label is located by
        bisection to ``step / 128``. Rows are NaN where no bone lies within ``max_mm``.

        Parameters
        ----------
        points : numpy.ndarray
            (n, 3) skin points, LPS mm.
        directions : numpy.ndarray
            (n, 3) inward ray directions (normalised here).
        max_mm : float, optional
            Farthest distance searched for bone, mm.
        step : float, optional
            Sampling step along the rays, mm.

        Returns
        -------
        numpy.ndarray
            (n, 3) skin, fat and muscle thickness, mm.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        if p.shape != d.shape:
            raise ValueError("points and directions must both be (n, 3)")
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        t = np.arange(int(np.ceil(max_mm / step)) + 1) * step
        out = np.zeros((p.shape[0], 3))
        chunk = max(1, (1 << 20) // t.size)
        for s in range(0, p.shape[0], chunk):
            pp, dd = p[s : s + chunk], d[s : s + chunk]
            m = pp.shape[0]
            lab = label_at((pp[:, None, :] + t[None, :, None] * dd[:, None, :]).reshape(-1, 3), self.variant)
            lab = lab.reshape(m, t.size)
            bone = (lab == 4) | (lab == 5)
            hit = bone.any(axis=1)
            first = np.where(hit, bone.argmax(axis=1), 0)
            # label changes between samples i and i + 1, up to the first bone sample
            change = (lab[:, 1:] != lab[:, :-1]) & (np.arange(t.size - 1)[None, :] < first[:, None])
            ri, ii = np.nonzero(change)  # sorted by ray, then along the ray
            lab_lo = lab[ri, ii]
            lo, hi = t[ii], t[ii + 1]
            for _ in range(7):
                mid = 0.5 * (lo + hi)
                same = label_at(pp[ri] + mid[:, None] * dd[ri], self.variant) == lab_lo
                lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
            tb = 0.5 * (lo + hi)
            prev = np.zeros_like(tb)
            cont = np.r_[False, ri[1:] == ri[:-1]]
            prev[cont] = tb[:-1][cont[1:]]
            seg = tb - prev
            res = np.zeros((m, 3))
            for c, code in enumerate((1, 2, 3)):
                sel = lab_lo == code
                np.add.at(res[:, c], ri[sel], seg[sel])
            res[~hit] = np.nan
            out[s : s + chunk] = res
        return out

    def tissue_thickness(self, points: np.ndarray, directions: np.ndarray, **kw) -> np.ndarray:
        """Total soft-tissue thickness (mm) along each ray: the sum of :meth:`layer_thickness`.

        Parameters
        ----------
        points, directions : numpy.ndarray
            As for :meth:`layer_thickness`.
        **kw
            ``max_mm`` and ``step`` of :meth:`layer_thickness`.

        Returns
        -------
        numpy.ndarray
            (n,) total soft-tissue thickness, mm.
        """
        return self.layer_thickness(points, directions, **kw).sum(axis=1)

    def skin_point(self, origin: np.ndarray, direction: np.ndarray, *, max_mm: float = 200.0) -> np.ndarray:
        """The first skin (outer surface) point on the ray ``origin + t * direction`` (t > 0),
        marching from outside inward at 0.05 mm; NaN if the ray misses the head.

        Parameters
        ----------
        origin : numpy.ndarray
            (3,) ray origin outside the head, LPS mm.
        direction : numpy.ndarray
            (3,) ray direction (normalised here).
        max_mm : float, optional
            Length of the ray searched, mm.

        Returns
        -------
        numpy.ndarray
            (3,) the skin point, LPS mm, or NaN.
        """
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        dv = np.asarray(direction, dtype=np.float64).reshape(3)
        dv = dv / np.linalg.norm(dv)
        t = np.arange(0.0, max_mm, 0.05)
        lab = label_at(o[None, :] + t[:, None] * dv[None, :], self.variant)
        idx = np.flatnonzero(lab != 0)
        return np.full(3, np.nan) if idx.size == 0 else o + t[idx[0]] * dv


def make_phantom(spacing: float = 1.0, variant: int = 0, *, cache: "bool | str | Path" = False) -> Phantom:
    """Sample the synthetic head on a grid of voxels (deterministic).

    Parameters
    ----------
    spacing : float
        Voxel size in mm (0.5 to 4).
    variant : int
        Which head (:func:`phantom_variant`): 0 is the original phantom; others differ in
        head size, soft-tissue thickness, jaw relation (class I/II/III) and dentition.
        The grid spans :data:`BOUNDS` times the variant's scale.
    cache : bool or path
        Read the voxels' material codes from a cache folder (True:
        :func:`phantom_cache_dir`; a path: that folder) instead of sampling them, where a
        sound copy made from this very source is there; else sample and store them there
        (one file per spacing and variant, written atomically; a folder that cannot be
        written is left alone). The phantom is the same bit for bit either way
        (:func:`cached_codes`). The command line's ``demo`` and its ``phantom`` input
        use it; default False (sampled, nothing written).

    Returns
    -------
    Phantom
        ``volume`` (identity direction, LPS mm, HU as in the module notes) and its
        ground truth (labels, bone and mandible masks, stomion, jaw centres).

    Raises
    ------
    InputError
        For a spacing outside 0.5..4 mm or a negative variant.

    Examples
    --------
    >>> ph = make_phantom(spacing=4.0)
    >>> ph.volume.hu.dtype.name, bool(ph.mandible_mask.any())
    ('float32', True)
    >>> make_phantom(spacing=4.0, variant=2).params.jaw_class
    'III'
    """
    spacing = float(spacing)
    if not (0.5 <= spacing <= 4.0):
        raise InputError(f"phantom spacing must be within 0.5..4 mm, got {spacing:g}")
    pv = phantom_variant(variant)
    s = pv.scale
    bounds = BOUNDS * s
    n = np.floor((bounds[:, 1] - bounds[:, 0]) / spacing + 1e-9).astype(int) + 1
    ax = [bounds[a, 0] + spacing * np.arange(n[a]) for a in range(3)]
    an = _anatomy(pv.variant)
    folder = None if cache is False else (phantom_cache_dir() if cache is True else Path(cache))
    mat = None if folder is None else cached_codes(folder, spacing, pv.variant, (int(n[2]), int(n[1]), int(n[0])))
    if mat is None:
        b = max(8, int(round(_BLOCK_MM / spacing)))
        # the upper half of the blocks in a forked child meanwhile (the same blocks, the same codes)
        half = b * (((n[2] + b - 1) // b) // 2)
        with kept_heap():  # the blocks' temporaries reuse freed pages (craniosim.heap): the same codes
            mat = np.empty((n[2], n[1], n[0]), np.uint8)
            upper = forked.start(_sample_blocks, an, ax, s, b, half, int(n[2]))
            mat[:half] = _sample_blocks(an, ax, s, b, 0, half)
            mat[half:] = upper.result()
        if folder is not None:
            _store_codes(folder, spacing, pv.variant, mat)
    hu = _MAT_HU_F32[mat]
    origin = bounds[:, 0].copy()
    volume = Volume(
        hu=hu,
        spacing=np.full(3, spacing),
        origin=origin,
        direction=np.eye(3),
        metadata={"modality": "CT", "source_format": "phantom",
                  "series_description": "craniosim phantom" + (f" variant {pv.variant}" if pv.variant else "")},
    )
    # the stomion: mid-sagittal front of the lips just above and below the slit
    y_st = 0.5 * (_surface_y(an, 0.0, LIP_Z + 0.85) + _surface_y(an, 0.0, LIP_Z - 0.85))
    return Phantom(
        volume=volume,
        codes=mat,
        lip_z=LIP_Z * s,
        stomion=np.array([0.0, y_st, LIP_Z]) * s,
        upper_centre=np.array([0.0, -60.0, -51.0]) * s,
        lower_centre=np.array([0.0, -75.0 + pv.mandible_mm, -85.0]) * s,
        variant=pv.variant,
    )


def phantom_cache_dir() -> Path:
    """The folder of the phantom's cached voxels: ``phantom`` in the compiled kernels' cache
    folder (:func:`craniosim.jit.cache_dir`: the package's ``__pycache__``, or the user's
    cache where that is not writable).

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> phantom_cache_dir().name
    'phantom'
    """
    from .jit import cache_dir

    return cache_dir() / "phantom"


def _cache_stem(spacing: float, variant: int) -> str:
    return f"phantom-v{int(variant)}-{spacing:g}mm-"


def _source_key(spacing: float, variant: int) -> str:
    """What the codes were sampled from: this module's source, numpy's version, the grid."""
    h = hashlib.sha256(Path(__file__).read_bytes())
    h.update(f"{np.__version__}|{float(spacing)!r}|{int(variant)}".encode())
    return h.hexdigest()[:16]


def cached_codes(folder: "str | Path", spacing: float, variant: int, shape: tuple[int, int, int]) -> np.ndarray | None:
    """The phantom's material codes cached in ``folder`` for this source, spacing and
    variant, or None. A copy whose size, type, values or CRC-32 (in its name) are not as
    written is damaged: it is removed (its name says craniosim wrote it) and None returned.

    Parameters
    ----------
    folder : str or Path
        The cache folder.
    spacing : float
        Voxel size, mm.
    variant : int
        The phantom variant.
    shape : tuple of int
        The grid's (k, j, i) shape.

    Returns
    -------
    numpy.ndarray or None
        uint8[k, j, i] codes.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     ph = make_phantom(spacing=4.0, cache=d)  # sampled, then stored
    ...     again = cached_codes(d, 4.0, 0, ph.codes.shape)
    >>> bool(np.array_equal(again, ph.codes))
    True
    """
    import zlib

    stem = _cache_stem(spacing, variant) + _source_key(spacing, variant) + "-"
    for path in sorted(Path(folder).glob(stem + "*.npy")):
        try:
            crc = int(path.stem[len(stem):], 16)
            codes = np.load(path, allow_pickle=False)
            sound = (codes.dtype == np.uint8 and codes.shape == tuple(shape) and codes.flags.c_contiguous
                     and int(codes.max(initial=0)) < _MAT_HU_F32.size and zlib.crc32(codes) == crc)
        except (OSError, ValueError):
            sound = False
        if sound:
            return codes
        try:
            path.unlink()
        except OSError:
            pass
    return None


def _store_codes(folder: Path, spacing: float, variant: int, codes: np.ndarray) -> None:
    """Write the codes into the cache (atomically), and remove this spacing's and variant's
    copies from other sources; a folder that cannot be written is left as it is."""
    import os
    import zlib

    stem = _cache_stem(spacing, variant)
    name = f"{stem}{_source_key(spacing, variant)}-{zlib.crc32(codes):08x}.npy"
    tmp = folder / f".{name}.{os.getpid()}.tmp"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            np.save(f, np.ascontiguousarray(codes), allow_pickle=False)
        os.replace(tmp, folder / name)
        for old in folder.glob(stem + "*.npy"):
            if old.name != name:
                old.unlink()
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass


def _sample_blocks(an: _Anatomy, ax: list, s: float, b: int, k_start: int, k_stop: int) -> np.ndarray:
    """Material codes of the grid slices ``k_start:k_stop`` ([k, j, i]), sampled in
    blocks of ``b`` voxels (``k_start`` a multiple of ``b``), in the unscaled frame."""
    out = np.empty((k_stop - k_start, ax[1].size, ax[0].size), np.uint8)
    xs = (ax[0] / s).astype(np.float32)  # the shapes are sampled in the unscaled frame
    for k0 in range(k_start, k_stop, b):
        zs = (ax[2][k0 : min(k0 + b, k_stop)] / s).astype(np.float32)
        for j0 in range(0, ax[1].size, b):
            ys = (ax[1][j0 : j0 + b] / s).astype(np.float32)
            for i0 in range(0, ax[0].size, b):
                xx = xs[i0 : i0 + b]
                # the block's axes, broadcast (the points of the grid block, z, y, x order)
                m = an.materials(xx[None, None, :], ys[None, :, None], zs[:, None, None])
                out[k0 - k_start : k0 - k_start + b, j0 : j0 + b, i0 : i0 + b] = m
    return out


def _surface_y(an: _Anatomy, x: float, z: float) -> float:
    """Most anterior y of the skin surface at (x, z)."""
    y = np.arange(-125.0, -40.0, 0.02, dtype=np.float32)
    zz = np.full_like(y, z)
    mat = an.materials(np.full_like(y, x), y, zz)
    idx = np.flatnonzero(mat != _AIR)
    return float(y[idx[0]]) if idx.size else float("nan")


# ---------------------------------------------------------------------------------------
# cephalometric ground truth

_GT: dict[int, dict[str, np.ndarray]] = {}


def ground_truth_landmarks(variant: int = 0) -> dict[str, np.ndarray]:
    """Cephalometric landmarks of the analytic phantom where its anatomy defines them
    (LPS mm, names of :data:`craniosim.cephalometry.LANDMARKS`), plus ``occlusal_z``.

    Computed from the shape definitions, not from the voxels: the bony points in closed
    form (the phantom's bones are hard unions of exact shapes), the soft-tissue points
    on the exact skin surface (:func:`label_at` marched at 0.02 mm). The phantom has no
    nasal bones (no nasion), no anterior nasal spine (the nasal cavity opens through the
    front of the maxilla: its lower rim stands for ANS), no A-point or labiomental
    concavity, no lip prominences and no mental foramina, so ``nasion``, ``a_point``,
    ``soft_nasion``, ``subnasale``, ``soft_a``, ``labrale_superius``,
    ``labrale_inferius``, ``soft_b``, the foramina and the molar points are absent.

    Parameters
    ----------
    variant : int
        The phantom variant (:func:`phantom_variant`): the points follow its mandible
        position, arches, soft tissue and scale.

    Returns
    -------
    dict of str to numpy.ndarray
        Landmark name -> (3,) LPS mm; ``occlusal_z`` -> (1,).

    Examples
    --------
    >>> gt0, gt2 = ground_truth_landmarks(), ground_truth_landmarks(2)  # variant 2: class III
    >>> bool(gt2["pogonion"][1] < gt0["pogonion"][1])  # its chin lies further anterior (-y)
    True
    """
    pv = phantom_variant(variant)
    if pv.variant in _GT:
        return dict(_GT[pv.variant])
    an = _anatomy(pv.variant)
    dy = pv.mandible_mm
    zo, g2 = Z_OCCLUSAL, OCCLUSAL_GAP_MM / 2.0
    # the dental arch is a polyline: its front at x = 0 is the segment between the two
    # middle points (there is no point at the midline)
    arch = an.dental_arch
    k = int(np.argmin(np.abs(arch[:, 0])))
    k2 = k + 1 if arch[k, 0] < 0 else k - 1
    a, b = arch[min(k, k2)], arch[max(k, k2)]
    y_arch = float(a[1] + (b[1] - a[1]) * (0.0 - a[0]) / (b[0] - a[0]))
    y_teeth, y_alv = y_arch - 3.5, y_arch - 6.0
    # lower rim of the nasal cavity's opening through the alveolar front (cavity ellipsoid
    # centre (0, -62, -30), radii y 24, z 19): where its front reaches y_alv
    zc = -30.0 - 19.0 * float(np.sqrt(1.0 - ((y_alv + 62.0) / 24.0) ** 2))
    # chin: mental protuberance ellipsoid centre (0, -79, -88), radii y 6, z 8
    cy, cz, ry, rz = -79.0 + dy, -88.0, 6.0, 8.0
    pog = np.array([0.0, cy - ry, cz])
    me = np.array([0.0, cy, cz - rz])
    chord = me[1:] - pog[1:]
    n = np.array([chord[1], -chord[0]]) / np.linalg.norm(chord)
    if n @ np.array([-1.0, -1.0]) < 0:  # outward: anterior (-y) and inferior
        n = -n
    g = np.array([ry**2 * n[0], rz**2 * n[1]]) / np.sqrt(ry**2 * n[0] ** 2 + rz**2 * n[1] ** 2)
    gn = np.array([0.0, cy + g[0], cz + g[1]])
    # B point: the arch front (y = -81 at x = 0) meets the protuberance
    y_mand = -75.0 - 6.0 + dy
    zb = cz + rz * float(np.sqrt(1.0 - ((y_mand - cy) / ry) ** 2))
    out = {
        "pogonion": pog, "menton": me, "gnathion": gn, "b_point": np.array([0.0, y_mand, zb]),
        "upper_incisor": np.array([0.0, y_teeth, zo + g2]), "lower_incisor": np.array([0.0, y_teeth + dy, zo - g2]),
        "ans": np.array([0.0, y_alv, zc]),
    }
    for s, side in ((1.0, "l"), (-1.0, "r")):
        out[f"condylion_{side}"] = np.array([s * 48.0, -3.0 + dy, -28.0 + 5.0])  # condyle top
        out[f"coronoid_{side}"] = np.array([s * 45.0, -20.0 + dy, -36.0 + 9.0])  # coronoid top
        out[f"gonion_{side}"] = np.array([s * 45.0, -2.0 + 6.0 + dy, -94.0])  # body end cap meets its base
    # soft tissue on the exact skin profile (x = 0)
    def profile(z):
        return np.array([_surface_y(an, 0.0, float(zz)) for zz in z])

    z = np.arange(-60.0, -20.0, 0.5)  # the nose tip: coarse, then refined
    z0 = float(z[int(np.nanargmin(profile(z)))])
    z = np.arange(z0 - 1.0, z0 + 1.0, 0.05)
    y = profile(z)
    i = int(np.nanargmin(y))
    out["pronasale"] = np.array([0.0, y[i], z[i]])
    z = np.arange(me[2], zb, 0.1)  # soft chin between menton and B (flat top: its middle)
    y = profile(z)
    top = np.flatnonzero(y <= y.min() + 0.1)
    j = int(top[len(top) // 2])
    out["soft_pogonion"] = np.array([0.0, y[j], z[j]])
    for name, zz in (("stomion_superius", LIP_Z + 0.8), ("stomion_inferius", LIP_Z - 0.8)):
        out[name] = np.array([0.0, _surface_y(an, 0.0, zz + np.sign(zz - LIP_Z) * 0.02), zz])
    zz = np.arange(me[2], -135.0, -0.02, dtype=np.float32)
    lab = an.materials(np.zeros_like(zz), np.full_like(zz, me[1]), zz)
    out["soft_menton"] = np.array([0.0, me[1], float(zz[np.flatnonzero(lab == _AIR)[0]])])
    out["occlusal_z"] = np.array([zo])
    out = {k: v * pv.scale for k, v in out.items()}  # the unscaled frame -> LPS mm
    _GT[pv.variant] = out
    return dict(out)
