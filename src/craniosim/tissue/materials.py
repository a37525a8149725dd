"""Tissue layers and their materials (paper section 2), and material files.

A :class:`Layer` is one tissue layer between two node layers; its :class:`Material`
holds the MSC parameters (paper section 3) and the elastic constants the reference
solvers use. :func:`layer_fractions` and :func:`patient_layer_fractions` place the node
layers along each ray.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..output import atomic_file


#: The hard limits of every layer unless its materials say otherwise (the :class:`Material`
#: defaults), fractions of the rest length: a spring's length
#: stays in ``[rest (1 - HARD_COMPRESSION), rest (1 + HARD_STRETCH)]``. Paper §3.3 leaves
#: them to the user ("a certain percentage"); they are set from the physical reference:
#: the hyperelastic FEM (``reference.fem``, neo-Hookean) on the same models and boundary
#: conditions strains the tissue, in the largest move the validation goals name (a 20 degree
#: mouth opening), up to a stretch of 0.60-0.97 and a compression of 0.22-0.46 (99.9th
#: percentiles per layer, springs away from the osteotomy; phantom and vhf_head_ct.nrrd,
#: 3 and 4 node layers; the maxima 0.80-1.92 / 0.29-0.63). The
#: earlier limits (dermis 0.25 / 0.2, fat 0.5 / 0.4, muscle and superficial
#: 0.4 / 0.3, deep 0.3 / 0.3) lay below what that continuum does: in the 20 degree opening
#: the reference strains 127-339 springs away from the osteotomy beyond them, and MSC,
#: holding them, dragged the nose (phantom 4.15 mm, the reference 0.89) and turned prisms
#: over away from the osteotomy (phantom 21, with 4 node layers 239; the reference none,
#: vhf 2). With these, MSC's skin lies nearer the reference in the 15 and 20 degree openings
#: on every model measured (phantom 20 degrees mean / p90 2.71 / 6.69 -> 2.18 / 6.13 mm), the
#: same validation rows are inside (the largest change: MSC's genioplasty chin 0.81 -> 0.84
#: on the phantom, 0.79 -> 0.80 on vhf) and MSC's distance from the elastic engine over six
#: standard plans moves by at most 0.021 mm mean / 0.084 mm p90 (vhf's 10 mm advancement;
#: the phantom's is nearer). ``python benchmarks/mouth_opening_diagnosis.py`` measures the
#: openings (README, "Convergence, move size and the mouth opening").
HARD_STRETCH = 1.0
#: See :data:`HARD_STRETCH`.
HARD_COMPRESSION = 0.5
#: The least volume of a prism, as a fraction of its rest volume (MSC rule 8,
#: :func:`craniosim.engine.volume_limit`): tissue does not turn inside out, and the nearly
#: incompressible continuum keeps its volume. Set, like the lengths' limits, below what the
#: hyperelastic reference does in the 20 degree mouth opening: the least volume ratio of
#: its prisms away from the osteotomy is 0.33 on the phantom and 0.47 on
#: vhf_head_ct.nrrd (0.1st percentiles 0.63 and 0.59); MSC's least were -1.31 and -0.14.
HARD_VOLUME = 0.25


@dataclass(frozen=True)
class Material:
    """MSC material of a tissue layer, and its elastic constants for the FEM reference.

    ``alpha`` in [0, 1] (0 super-elastic, 1 rigid); ``beta`` > 0 the deformation rate;
    ``d_max`` the maximum deformation as a fraction of the rest length; ``s_max`` and
    ``c_max`` the hard stretch and compression limits as fractions of the rest length
    (length always in [rest (1 - c_max), rest (1 + s_max)]; by default
    :data:`HARD_STRETCH` and :data:`HARD_COMPRESSION`). ``youngs_kpa`` and
    ``poisson`` are used only by the physically based reference solvers.
    """

    alpha: float = 0.5
    beta: float = 3.0
    d_max: float = 0.3
    s_max: float = HARD_STRETCH
    c_max: float = HARD_COMPRESSION
    youngs_kpa: float = 15.0
    poisson: float = 0.45

    def to_dict(self) -> dict[str, float]:
        """The parameters as a dict of floats (for model files and summaries).

        Returns
        -------
        dict of str to float
            Field name -> value.
        """
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


# Default materials. The MSC parameters are chosen by measurement for the consistent law
# (the default of craniosim.msc, where ``alpha`` is rigidity per unit of distance to the
# fixed bone), see the table below. The hard limits s_max/c_max (HARD_STRETCH,
# HARD_COMPRESSION, the same in every layer, the Material defaults) are set by the
# physical reference, above.
# The elastic constants are order-of-magnitude values: the
# ArtiSynth face model uses E ~ 15 kPa, nu ~ 0.49 for the bulk facial tissue; dermis is an
# order of magnitude stiffer than subcutaneous fat; all soft tissue is nearly
# incompressible (nu -> 0.5); we use nu = 0.45 because linear tetrahedra lock as nu
# approaches 0.5 (and CG needs 2-6x more iterations at 0.49).
DERMIS = Material(alpha=0.5, beta=2.0, d_max=0.3, youngs_kpa=100.0, poisson=0.45)
FAT = Material(alpha=0.2, beta=2.0, d_max=0.3, youngs_kpa=5.0, poisson=0.45)
MUSCLE = Material(alpha=0.1, beta=2.0, d_max=0.3, youngs_kpa=15.0, poisson=0.45)
#: The paper's outer tissue layer (dermis and subcutaneous fat together).
SUPERFICIAL = Material(alpha=0.2, beta=2.0, d_max=0.3, youngs_kpa=15.0, poisson=0.45)
#: The paper's inner tissue layer (SMAS and muscle down to the periosteum).
DEEP = Material(alpha=0.1, beta=2.0, d_max=0.3, youngs_kpa=15.0, poisson=0.45)
# How they were chosen (benchmarks/choose_materials.py, consistent law): a grid over the
# outer layers' alpha (superficial; fat, with the dermis 0.3 stiffer), the inner layers'
# alpha (deep; muscle), and a shared beta and d_max (coarse: 90 sets, then 48 around the
# best), each measured on the phantom and vhf_head_ct.nrrd, 3 and 4 node layers, with the
# standard plans of craniosim.validate (BSSO setback/advancement 3/6/10 mm, Le Fort I
# advancement 3/6 mm and impaction 3 mm, genioplasty 5 mm, bimaxillary). Score: how far
# each soft/hard ratio lies outside its published range, plus the excess over forehead
# 0.2 mm / pronasale 0.3 mm (BSSO setback 6 mm) and over 0.5 mm mean / 1 mm p90 of
# |x_MSC - x_elastic| on the region's skin (worst plan); the set with the best worst-model
# score was kept (3 layers: phantom 3.21, vhf 4.13; 4 layers: 2.53, 3.66; the materials
# used before, under the same law: 3.77, 5.86; 3.90, 5.92). With it: 13 of 25 ratios
# inside their ranges on each model (the paper's rule with the old materials: 1-5), the
# forehead <= 0.002 mm and the pronasale <= 0.02 mm in the 6 mm setback, MSC - elastic
# 0.50-0.64 mm mean / 1.05-1.59 mm p90 in the 6 mm setback (worst plan 0.91-1.10 / 1.97-2.69).
# Not met by any set of the grid: the setback's soft pogonion and soft B (0.84-0.90, range
# 0.92-1.05), the Le Fort I subnasale (0.76-0.78, range 0.38-0.64) and pronasale (0.38-0.59,
# range 0.17-0.25), the impaction's stomion (phantom 0.70, vhf 0.01; range 0.2-0.5), the
# genioplasty (0.34-0.64, range 0.77-0.91), and the 0.5 / 1 mm agreement with the elastic
# engine over every plan. The materials shift these ratios together: what raises the chin
# raises the nose, so they cannot all be met by materials alone. The deep layer is nearly
# super-elastic (alpha 0.1) in this law because alpha counts per unit of hold distance:
# tissue over moved bone, far from still bone, follows it nearly rigidly anyway, and a low
# alpha lets the tissue next to still bone shear instead of dragging the upper face.
# Measured again with `craniosim calibrate`'s scorer (craniosim.reference.calibrate.score_materials,
# its default split: each operation once at its middle size to train, 10 ratios; the 3 and 10 mm
# moves and the bimaxillary plan held out, 15 ratios; 2026-12-16): ratios inside their ranges
# phantom 4 + 9 = 13 / 25 and vhf 5 + 9 = 14 / 25, with 3 and with 4 node layers; in the 6 mm
# BSSO setback the forehead <= 0.002 mm and the nose tip (the validation's pronasale) 0.014-0.077
# mm; MSC - elastic on the worst plan (BSSO 10 mm) 0.91-1.13 mm mean / 1.97-2.69 mm p90 (3 mm
# moves: 0.23-0.35 / 0.53-0.99); no ratio changes by more than 0.042 between 3 and 10 mm. No fit
# of `craniosim calibrate` (clinic, fem or both, either model, 3 or 4 node layers) meets every
# range on both models (README, "Calibration").
# Re-measured with the consistent law's rule 2 "held length" (craniosim.msc; 2026-12-16 22:10,
# benchmarks/choose_materials.py --layers 3,4, coarse grid, 90 sets per model): these materials
# put 20 of 25 ratios inside on the phantom (3 and 4 node layers) and 18 on vhf_head_ct.nrrd
# (3 and 4; the pronasale there lies at the scan's edge), the setback's chin, soft B and lower
# lip (0.96-0.985) and the genioplasty (0.80-0.81) among them; outside on every model: the Le Fort
# I upper lip (0.93-0.95), subnasale (0.87-0.94) and the impaction stomion (0.73-0.90), as with
# the elastic engine for the first two. No set of the grid puts more ratios inside on any model
# (phantom at most 20, vhf 18), every set scores worse on vhf (best 5.29 / 4.93 with 3 / 4 node
# layers, these 5.23 / 4.89), and the phantom's best (outer alpha 0, inner 0.3, beta 3: 3.41 /
# 3.07, these 3.51 / 3.12) keeps only 17-18 ratios inside; so the defaults stay. MSC - elastic
# in the 6 mm setback: 0.52-0.57 mm mean / 1.49-2.02 mm p90 (goal 0.5 / 1), most at the BSSO cuts.


@dataclass(frozen=True)
class Layer:
    """One tissue layer between two node layers: its name and material.

    Thickness along each ray: ``thickness_mm`` (a fixed depth in mm), else ``fraction``
    (a share of that ray's tissue thickness), else (both None) an equal share of what the
    other layers leave. Fixed layers are scaled down on thin rays so that every remainder
    layer keeps at least 10 % of the ray (:func:`layer_fractions`).
    """

    name: str
    material: Material
    thickness_mm: float | None = None
    fraction: float | None = None

    def to_dict(self) -> dict:
        """JSON-serialisable form (name, material, thickness_mm, fraction).

        Returns
        -------
        dict
            ``{"name", "material", "thickness_mm", "fraction"}``.
        """
        return {
            "name": self.name,
            "material": self.material.to_dict(),
            "thickness_mm": self.thickness_mm,
            "fraction": self.fraction,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Layer":
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict
            A :meth:`to_dict` mapping.

        Returns
        -------
        Layer
            The layer.
        """
        return cls(
            name=str(d["name"]),
            material=Material(**{k: float(v) for k, v in d["material"].items()}),
            thickness_mm=None if d.get("thickness_mm") is None else float(d["thickness_mm"]),
            fraction=None if d.get("fraction") is None else float(d["fraction"]),
        )


def default_layers(n_node_layers: int = 3) -> tuple[Layer, ...]:
    """Default tissue layers for a node-layer count (outermost first).

    * 3 node layers (the paper): ``superficial`` (dermis and subcutaneous fat, the outer
      half of each ray) and ``deep`` (SMAS and muscle down to bone).
    * 4 node layers: ``dermis`` 1.5 mm (facial dermis measures 0.76-1.97 mm depending on
      the region in a cadaver study of facial skin thickness, Ha et al., Plast. Reconstr.
      Surg. 2005), ``fat`` (subcutaneous fat, 40 % of the ray) and ``muscle`` (SMAS and
      muscle, the rest).
    * more: as for 4, with the muscle split into equal sub-layers ``muscle1``, ``muscle2``...

    Parameters
    ----------
    n_node_layers : int
        L >= 2.

    Returns
    -------
    tuple of Layer
        L - 1 tissue layers.

    Raises
    ------
    ModelError
        For fewer than 2 node layers.

    Examples
    --------
    >>> [layer.name for layer in default_layers(4)]
    ['dermis', 'fat', 'muscle']
    """
    n = int(n_node_layers)
    if n < 2:
        raise ModelError(f"a tissue model needs at least 2 node layers, got {n}")
    if n == 2:
        return (Layer("tissue", DEEP),)
    if n == 3:
        return (Layer("superficial", SUPERFICIAL, fraction=0.5), Layer("deep", DEEP))
    if n == 4:
        return (Layer("dermis", DERMIS, thickness_mm=1.5), Layer("fat", FAT, fraction=0.4), Layer("muscle", MUSCLE))
    k = n - 3
    return (Layer("dermis", DERMIS, thickness_mm=1.5), Layer("fat", FAT, fraction=0.4)) + tuple(
        Layer(f"muscle{i + 1}", MUSCLE) for i in range(k)
    )


def as_layers(layers, materials: dict[str, Material] | None) -> tuple[Layer, ...]:
    """The tissue layers from a count or a sequence, checked, with materials replaced by name.

    Parameters
    ----------
    layers : None, int or sequence of Layer
        None (the paper's three node layers), a node-layer count, or the layers.
    materials : dict of str to Material, optional
        Materials replacing those of the named layers.

    Returns
    -------
    tuple of Layer

    Raises
    ------
    ModelError
        For duplicate names, bad thicknesses or fractions, or materials of unknown layers.

    Examples
    --------
    >>> as_layers(None, {"deep": Material(alpha=1.0)})[1].material.alpha
    1.0
    """
    if layers is None:
        out = default_layers(3)
    elif isinstance(layers, (int, np.integer)):
        out = default_layers(int(layers))
    else:
        out = tuple(layers)
        if not out or not all(isinstance(l, Layer) for l in out):
            raise ModelError("layers must be a node-layer count or a non-empty sequence of Layer")
    names = [l.name for l in out]
    if len(set(names)) != len(names):
        raise ModelError(f"layer names must be unique, got {names}")
    for l in out:
        if l.thickness_mm is not None and not l.thickness_mm > 0:
            raise ModelError(f"layer {l.name!r}: thickness_mm must be > 0, got {l.thickness_mm}")
        if l.fraction is not None and not 0 < l.fraction < 1:
            raise ModelError(f"layer {l.name!r}: fraction must be in (0, 1), got {l.fraction}")
    if materials:
        unknown = set(materials) - set(names)
        if unknown:
            raise ModelError(f"materials for unknown layers {sorted(unknown)}; layers are {names}")
        out = tuple(dataclasses.replace(l, material=materials.get(l.name, l.material)) for l in out)
    return out


def layer_fractions(thickness: np.ndarray, layers: tuple[Layer, ...], *, min_share: float = 0.1) -> np.ndarray:
    """Depth fractions of the node layers along each ray (0 = skin, 1 = bone).

    Layers take ``thickness_mm`` or ``fraction * thickness``; layers with neither share the
    rest equally. If the fixed layers would leave a remainder layer less than ``min_share``
    of the ray, they are scaled down; if there is no remainder layer, all shares are scaled
    to fill the ray.

    Parameters
    ----------
    thickness : numpy.ndarray
        (V,) tissue thickness of each ray (mm).
    layers : tuple of Layer
        The L - 1 tissue layers.
    min_share : float
        Smallest share of a remainder layer.

    Returns
    -------
    numpy.ndarray
        (V, L) fractions, first column 0, last 1.

    Examples
    --------
    >>> layer_fractions(np.array([10.0]), default_layers(4)).round(3).tolist()
    [[0.0, 0.15, 0.55, 1.0]]
    """
    t = np.asarray(thickness, dtype=np.float64).reshape(-1)
    nl = len(layers)
    share = np.zeros((t.size, nl))
    rest = np.array([l.thickness_mm is None and l.fraction is None for l in layers])
    for i, l in enumerate(layers):  # loop over layers (a handful), not nodes
        if l.thickness_mm is not None:
            share[:, i] = l.thickness_mm / np.maximum(t, 1e-9)
        elif l.fraction is not None:
            share[:, i] = l.fraction
    fixed = share.sum(axis=1)
    r = int(rest.sum())
    if r:
        cap = 1.0 - min_share * r
        scale = np.where(fixed > cap, cap / np.maximum(fixed, 1e-12), 1.0)
        share *= scale[:, None]
        share[:, rest] = ((1.0 - share.sum(axis=1)) / r)[:, None]
    else:
        share /= share.sum(axis=1, keepdims=True)
    out = np.zeros((t.size, nl + 1))
    out[:, 1:] = np.cumsum(share, axis=1)
    out[:, -1] = 1.0
    return out


def patient_layer_fractions(
    volume,
    skin_points: np.ndarray,
    directions: np.ndarray,
    thickness: np.ndarray,
    layers: tuple[Layer, ...],
    *,
    fat_hu: float = -100.0,
    muscle_hu: float = 40.0,
    step: float = 0.25,
    min_layer_mm: float = 0.3,
    min_run_mm: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Node-layer depth fractions from the CT intensity along each ray.

    The CT is sampled (trilinear, ``scipy.ndimage.map_coordinates``) every ``step`` mm from
    the skin vertex to its attachment and lightly smoothed; the threshold is halfway
    between ``fat_hu`` and ``muscle_hu`` (-30 HU by default). Along the ray, from the first
    sample inside the head (> -300 HU): fat begins with the first run of at least
    ``min_run_mm`` below the threshold (and above ``fat_hu - 100``, so air is not fat), muscle
    with the next run of at least ``min_run_mm`` above it (runs shorter than that, from
    partial volume at the skin or noise, are ignored); the dermis is the dense tissue
    before the fat (possibly unresolved). With 2 tissue layers the boundary is fat/muscle; with 3, dermis/fat and
    fat/muscle. A ray without a fat run, or whose boundaries leave a layer thinner than
    ``min_layer_mm``, keeps the default fractions. Returns ``(fractions (V, L), found (V,))``.

    Parameters
    ----------
    volume : Volume
        The CT.
    skin_points : numpy.ndarray
        (V, 3) skin vertices, LPS mm.
    directions : numpy.ndarray
        (V, 3) unit ray directions toward the attachments.
    thickness : numpy.ndarray
        (V,) tissue thickness along each ray, mm.
    layers : tuple of Layer
        The tissue layers.
    fat_hu, muscle_hu : float, optional
        Fat and muscle intensities, HU.
    step : float, optional
        Sampling step, mm.
    min_layer_mm : float, optional
        Thinnest layer accepted, mm.
    min_run_mm : float, optional
        Shortest run counted as fat or muscle, mm.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        (V, L) fractions and (V,) whether the boundaries were found.
    """
    from scipy import ndimage

    nt = len(layers)
    if nt not in (2, 3):
        raise ModelError(
            f"patient_layers needs 2 tissue layers (skin+fat | muscle) or 3 (dermis | fat | muscle), got {nt}"
        )
    p = np.asarray(skin_points, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    t = np.asarray(thickness, dtype=np.float64)
    v = p.shape[0]
    default = layer_fractions(t, layers)
    if v == 0:
        return default, np.zeros(0, dtype=bool)
    ns = int(math.ceil(float(t.max()) / step)) + 2
    s = np.arange(ns) * step  # (S,)
    pts = p[:, None, :] + d[:, None, :] * s[None, :, None]  # (V, S, 3)
    ijk = volume.lps_to_index(pts.reshape(-1, 3))
    hu = ndimage.map_coordinates(volume.hu, ijk[:, ::-1].T, order=1, mode="nearest").reshape(v, ns)
    hu = ndimage.gaussian_filter1d(hu, 0.5 / step, axis=1, mode="nearest")
    thr = 0.5 * (fat_hu + muscle_hu)
    valid = s[None, :] <= t[:, None]
    idx = np.arange(ns)[None, :]
    n_run = max(1, int(round(min_run_mm / step)))

    def run_start(mask: np.ndarray) -> np.ndarray:
        """True where a run of at least ``n_run`` True samples starts."""
        c = np.concatenate([np.zeros((v, 1), np.int32), np.cumsum(mask, axis=1, dtype=np.int32)], axis=1)
        out = np.zeros_like(mask)
        out[:, : ns - n_run + 1] = (c[:, n_run:] - c[:, : ns - n_run + 1]) == n_run
        return out

    fat = (hu < thr) & (hu > fat_hu - 100.0)
    dense = hu >= thr
    first_in = np.argmax(hu > -300.0, axis=1)  # first sample inside the head
    fat_mask = run_start(fat) & valid & (idx >= first_in[:, None])
    has_fat = fat_mask.any(axis=1)
    b = np.argmax(fat_mask, axis=1)
    mus_mask = run_start(dense) & valid & (idx > b[:, None])
    has_mus = mus_mask.any(axis=1)
    c = np.argmax(mus_mask, axis=1)

    def crossing(i: np.ndarray) -> np.ndarray:
        i = np.clip(i, 1, ns - 1)
        h0 = hu[np.arange(v), i - 1]
        h1 = hu[np.arange(v), i]
        w = np.clip((thr - h0) / np.where(np.abs(h1 - h0) > 1e-6, h1 - h0, 1e-6), 0.0, 1.0)
        return s[i - 1] + w * step

    # dermis/fat: the threshold crossing into the fat run if dense skin precedes it, else
    # (dermis not resolved) the start of the fat run
    prev_dense = hu[np.arange(v), np.maximum(b - 1, 0)] >= thr
    fat_depth = np.where(prev_dense & (b > 0), crossing(b), s[b])
    mus_depth = crossing(c)
    found = has_fat & has_mus
    out = default.copy()
    tt = np.maximum(t, 1e-9)
    if nt == 2:
        ok = found & (mus_depth >= min_layer_mm) & (mus_depth <= t - min_layer_mm)
        out[ok, 1] = mus_depth[ok] / tt[ok]
    else:
        fd = np.maximum(fat_depth, min_layer_mm)
        ok = found & (fd + min_layer_mm <= mus_depth) & (mus_depth <= t - min_layer_mm)
        out[ok, 1] = fd[ok] / tt[ok]
        out[ok, 2] = mus_depth[ok] / tt[ok]
    return out, ok


def read_materials(path) -> dict[str, Material]:
    """Read a materials file ``{"layers": {name: {"alpha": ..., "beta": ..., ...}}}`` (JSON).

    Missing keys take the :class:`Material` defaults.

    Parameters
    ----------
    path : str or Path
        The file (as written by :func:`write_materials` or ``craniosim calibrate``).

    Returns
    -------
    dict of str to Material

    Raises
    ------
    ModelError
        For a missing or malformed file, unknown keys or non-numbers.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "materials.json"
    >>> _ = write_materials({"deep": Material(alpha=0.8)}, path)
    >>> read_materials(path)["deep"].alpha
    0.8
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(f"{path}: no such materials file") from None
    except IsADirectoryError:
        raise ModelError(f"{path}: is a folder, not a materials file") from None
    except (OSError, ValueError) as exc:
        why = f"line {exc.lineno}: {exc.msg}" if isinstance(exc, json.JSONDecodeError) else exc.__class__.__name__
        raise ModelError(f"{path}: not a JSON materials file ({why})") from None
    try:
        return materials_from_dict(doc)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None


#: The allowed range of each material parameter: (low, high, low open, high open).
MATERIAL_RANGES = {
    "alpha": (0.0, 1.0, False, False),
    "beta": (0.0, None, True, False),
    "d_max": (0.0, 1.0, True, False),
    "s_max": (0.0, None, True, False),
    "c_max": (0.0, 1.0, True, True),
    "youngs_kpa": (0.0, None, True, False),
    "poisson": (-1.0, 0.5, True, True),
}


def materials_from_dict(doc) -> dict[str, Material]:
    """Materials from the structure of a materials file, checked.

    Parameters
    ----------
    doc : object
        ``{"layers": {name: {"alpha": ..., ...}}}``.

    Returns
    -------
    dict of str to Material

    Raises
    ------
    ModelError
        Naming the key (``layers.deep.alpha``) and what was expected: unknown keys (with
        the nearest known one), values that are not numbers, values out of range.

    Examples
    --------
    >>> materials_from_dict({"layers": {"deep": {"alfa": 0.5}}})
    Traceback (most recent call last):
    ...
    craniosim.errors.ModelError: layers.deep: unknown key 'alfa' (did you mean 'alpha'?); known: alpha, beta, d_max, s_max, c_max, youngs_kpa, poisson
    """
    from ..schema import known_keys, mapping, number

    mapping(doc, "", ModelError, '{"layers": {name: {"alpha": ..., ...}}}')
    known_keys(doc, ("layers", "measured"), "", ModelError, required=("layers",))
    layers = mapping(doc["layers"], "layers", ModelError, "a mapping of layer names to parameters")
    known = [f.name for f in dataclasses.fields(Material)]
    out = {}
    for name, params in layers.items():
        at = f"layers.{name}"
        mapping(params, at, ModelError, "a mapping of parameter names to numbers")
        known_keys(params, known, at, ModelError)
        values = {}
        for k, v in params.items():
            lo, hi, lo_open, hi_open = MATERIAL_RANGES[k]
            values[k] = number(v, f"{at}.{k}", ModelError, "a number", lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)
        out[str(name)] = Material(**values)
    return out


def write_materials(materials: dict[str, Material], path, *, measured: dict | None = None) -> Path:
    """Write materials as ``{"layers": {name: {...}}}`` JSON (atomically).

    Parameters
    ----------
    materials : dict of str to Material
        Materials by layer name.
    path : str or Path
        The file.
    measured : dict, optional
        What the materials achieve (errors, ratios; JSON-serialisable), stored as the
        file's ``"measured"`` block; :func:`read_materials` ignores it.

    Returns
    -------
    Path
        ``path``.
    """
    doc = {"layers": {name: m.to_dict() for name, m in materials.items()}}
    if measured is not None:
        doc["measured"] = measured
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return Path(path)
