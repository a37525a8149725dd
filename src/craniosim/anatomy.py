"""Anatomy sanity checks: is this the head the program assumes?

The pipeline assumes an upright head (superior +z, face toward -y, LPS), a whole face
inside the field of view, a mandible below the maxilla and landmarks where faces have
them. Each check here returns a :class:`Check`; :func:`enforce` turns failed checks into
one :class:`~craniosim.errors.ModelError` unless the user accepts them
(``--accept-anatomy``), in which case they stay in the list as warnings. Every check and
its result goes into ``summary.json`` (``anatomy_checks``) and the report.

Checks, in pipeline order:

* ``orientation`` (before segmentation, :func:`orient`): the head's top is found as the
  end of the head's long axis where its cross-section tapers (the vertex) opposite a
  wide end (neck or a cut), and the face as the side that protrudes furthest in the lower
  half. An upside-down or sideways head is turned upright by changing the direction
  cosines only (voxels untouched; left-right kept as stored) when both are clear, and
  refused when they are not. A field of view without the top of the head is not judged.
* ``skin``, ``bone``: the surfaces are not empty (always errors).
* ``mandible``: a mandible was found (a bone piece) and lies below the maxilla: its
  front top (the lower incisors) is below the nose tip.
* ``field_of_view``: the face does not touch the anterior edge of the image, and the
  mandible not its inferior edge (a face cut by the field of view).
* ``landmarks``: lip level, chin, nose and centres within plausible adult ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelError

__all__ = ["Check", "check_landmarks", "check_surfaces", "enforce", "orient"]

#: The flag that accepts failed checks, as the command line spells it.
ACCEPT_FLAG = "--accept-anatomy"


@dataclass
class Check:
    """One check: ``status`` is ``"pass"``, ``"fixed"`` (corrected automatically),
    ``"skipped"`` (not judged, with the reason), ``"warning"`` (failed, accepted by the
    user) or ``"fail"``."""

    name: str
    status: str
    message: str

    def to_dict(self) -> dict:
        """``{"name", "status", "message"}``.

        Returns
        -------
        dict
            ``{"name", "status", "message"}`` of the check.
        """
        return {"name": self.name, "status": self.status, "message": self.message}


def enforce(checks: list[Check], accept: bool = False) -> list[dict]:
    """Raise for the first failed check unless accepted; the checks as dicts.

    Parameters
    ----------
    checks : list of Check
        The checks made.
    accept : bool
        Keep going: failed checks become ``"warning"``.

    Returns
    -------
    list of dict
        Every check, for ``summary.json``.

    Raises
    ------
    ModelError
        One line: the failed check and how to accept it.

    Examples
    --------
    >>> enforce([Check("mandible", "fail", "no mandible found")])
    Traceback (most recent call last):
    ...
    craniosim.errors.ModelError: anatomy check 'mandible': no mandible found (use --accept-anatomy to build anyway)
    """
    for c in checks:
        if c.status == "fail":
            if not accept:
                raise ModelError(f"anatomy check {c.name!r}: {c.message} (use {ACCEPT_FLAG} to build anyway)")
            c.status = "warning"
    return [c.to_dict() for c in checks]


# ---------------------------------------------------------------------------------------
# Orientation (before segmentation)


def _end_areas(head: np.ndarray, axis: int, spacing_mm: float) -> tuple[float, float]:
    """Mean cross-section (relative to the largest) over 10 mm at each end of the head
    along an array axis; an end cut by the image counts as wide."""
    other = tuple(a for a in range(3) if a != axis)
    area = head.sum(axis=other).astype(np.float64)
    area /= max(area.max(), 1.0)
    nz = np.flatnonzero(area > 0.01)
    if nz.size < 3:
        return 1.0, 1.0
    lo, hi = int(nz[0]), int(nz[-1])
    k = max(1, int(round(10.0 / spacing_mm)))
    a_lo, a_hi = float(area[lo : lo + k].mean()), float(area[hi - k + 1 : hi + 1].mean())
    if lo == 0 and area[0] > 0.3:
        a_lo = 1.0
    if hi == area.size - 1 and area[-1] > 0.3:
        a_hi = 1.0
    return a_lo, a_hi


def _lps_points(volume, skin_hu: float, step: int) -> np.ndarray:
    """LPS positions (mm) of every ``step``-th voxel along each axis above ``skin_hu``
    (thresholded on that subgrid only: the whole volume is never compared)."""
    idx = np.argwhere(volume.hu[::step, ::step, ::step] > np.float32(skin_hu)) * step  # (n, 3) k, j, i
    return volume.index_to_lps(idx[:, ::-1].astype(np.float64))


def orient(volume, skin_hu: float = -300.0):
    """Check that the head is upright; turn it upright when that is unambiguous.

    Parameters
    ----------
    volume : Volume
        The CT (HU, LPS).
    skin_hu : float
        Air / tissue threshold (HU).

    Returns
    -------
    tuple of (Volume, Check)
        The volume (a re-oriented copy sharing the voxels when fixed) and the check.

    Examples
    --------
    >>> from craniosim import make_phantom
    >>> vol = make_phantom(spacing=2.0).volume
    >>> _, check = orient(vol)
    >>> check.status
    'pass'
    >>> upside_down = type(vol)(vol.hu, vol.spacing, vol.origin, vol.direction * [[1], [1], [-1]])
    >>> fixed, check = orient(upside_down)
    >>> check.status, bool(np.allclose(fixed.direction, vol.direction))
    ('fixed', True)
    """
    from .volume import Volume

    step = max(1, int(round(2.0 / float(volume.spacing.min()))))
    head = volume.hu[::step, ::step, ::step] > np.float32(skin_hu)
    if not head.any():
        return volume, Check("orientation", "skipped", "no tissue above the skin threshold")
    # the head's superior-inferior array axis: one end tapers (vertex), the other is wide
    cands = []
    for axis in range(3):
        a_lo, a_hi = _end_areas(head, axis, float(volume.spacing[2 - axis]) * step)
        small, big = min(a_lo, a_hi), max(a_lo, a_hi)
        if small <= 0.2 and big >= 0.3:
            cands.append((big - small, axis, a_lo > a_hi))
    if not cands:
        return volume, Check("orientation", "skipped", "the top of the head is not in the field of view (not judged)")
    # trust the header's superior-inferior axis when it shows the taper (either way up);
    # only a head lying on its side is judged from another axis, and only if just one tapers
    along_z = [c for c in cands if int(np.argmax(np.abs(volume.direction[:, 2 - c[1]]))) == 2]
    if along_z:
        cands = along_z
    elif len(cands) > 1:
        return volume, Check("orientation", "fail", "cannot tell the top of the head from the neck (two axes taper)")
    _, axis, top_is_hi = max(cands)
    col = volume.direction[:, 2 - axis] * (1.0 if top_is_hi else -1.0)  # LPS direction of the vertex
    s_ax = int(np.argmax(np.abs(col)))
    if abs(col[s_ax]) < 0.9:
        return volume, Check("orientation", "fail", "the head's long axis is oblique to the patient frame")
    sup = np.zeros(3)
    sup[s_ax] = np.sign(col[s_ax])
    # the face: the side that protrudes furthest from the cranium's centre in the lower half
    pts = _lps_points(volume, skin_hu, max(step, int(round(3.0 / float(volume.spacing.min())))))
    depth = pts @ sup
    depth = depth.max() - depth  # mm below the vertex
    upper, lower = pts[depth <= 80.0], pts[(depth >= 90.0) & (depth <= 160.0)]  # cranium; nose to chin
    if upper.shape[0] < 10 or lower.shape[0] < 10:
        return volume, Check("orientation", "skipped", "too little tissue to judge the orientation")
    c = upper.mean(axis=0)
    reach = {}
    for ax in range(3):
        if ax == s_ax:
            continue
        d = lower[:, ax] - c[ax]
        reach[(ax, 1.0)] = float(d.max())
        reach[(ax, -1.0)] = float(-d.min())
    (a_ax, a_sign), best = max(reach.items(), key=lambda kv: kv[1])
    others = sorted((v for k, v in reach.items() if k != (a_ax, a_sign)), reverse=True)
    clear = best - others[0] >= 8.0
    upright = s_ax == 2 and sup[2] > 0
    if upright and (not clear or (a_ax == 1 and a_sign < 0)):
        return volume, Check("orientation", "pass", "upright: the top of the head is superior (+z)")
    if not clear:
        return volume, Check("orientation", "fail", f"the top of the head points along {_word(sup)} and the face "
                                                    "cannot be told from the back of the head")
    ant = np.zeros(3)
    ant[a_ax] = a_sign
    # the signed permutation taking the found superior to +z and anterior to -y, the
    # remaining (left-right) axis keeping the sign it was stored with
    t = np.zeros((3, 3))
    t[2, s_ax] = sup[s_ax]
    t[1, a_ax] = -ant[a_ax]
    u_ax = 3 - s_ax - a_ax
    t[0, u_ax] = 1.0
    if np.allclose(t, np.eye(3)):
        return volume, Check("orientation", "pass", "upright: the top of the head is superior (+z)")
    fixed = Volume(hu=volume.hu, spacing=volume.spacing, origin=t @ volume.origin, direction=t @ volume.direction,
                   metadata=dict(volume.metadata))
    fixed.metadata["reoriented"] = f"top of the head was {_word(sup)}, face {_word(ant)}; direction cosines corrected"
    return fixed, Check("orientation", "fixed", f"the head was stored with its top {_word(sup)} and face {_word(ant)}; "
                                                "turned upright by correcting the direction cosines (left-right as stored)")


def _word(v: np.ndarray) -> str:
    ax = int(np.argmax(np.abs(v)))
    return {(0, 1): "left (+x)", (0, -1): "right (-x)", (1, 1): "posterior (+y)", (1, -1): "anterior (-y)",
            (2, 1): "superior (+z)", (2, -1): "inferior (-z)"}[(ax, int(np.sign(v[ax])))]


# ---------------------------------------------------------------------------------------
# After segmentation and surfaces


def check_surfaces(volume, seg, surfaces, *, find_mandible: bool = True) -> list[Check]:
    """Checks of the segmentation and surfaces: non-empty skin and bone (errors even
    with ``--accept-anatomy``), a mandible, the face inside the field of view.

    Parameters
    ----------
    volume : Volume
        The (upright) CT.
    seg : Segmentation
        Its segmentation.
    surfaces : Surfaces
        Its surfaces.
    find_mandible : bool
        False when the user turned the automatic mandible off (then its absence is
        not a failure).

    Returns
    -------
    list of Check

    Raises
    ------
    ModelError
        For an empty skin or bone surface.
    """
    from .segment import PIECE_MANDIBLE

    if surfaces.skin.n_faces == 0:
        raise ModelError(f"no skin surface: nothing above the skin threshold ({seg.skin_hu:g} HU, skin_hu) in this CT")
    if surfaces.bone.n_faces == 0:
        raise ModelError(f"no bone surface: no bone above the bone threshold ({seg.bone_hu:g} HU, bone_hu) in this CT")
    checks = [Check("skin", "pass", f"{surfaces.skin.n_faces} triangles"),
              Check("bone", "pass", f"{surfaces.bone.n_faces} triangles")]
    n_mand = int(np.count_nonzero(np.asarray(surfaces.bone_piece) == PIECE_MANDIBLE))
    if n_mand == 0:
        if find_mandible or seg.info.get("mandible", {}).get("method") == "planes":
            checks.append(Check("mandible", "fail", "no mandible found (give it with --mandible-plane, or check "
                                                    "--bone-hu)"))
        else:
            checks.append(Check("mandible", "skipped", "automatic mandible turned off (--no-auto-mandible)"))
    else:
        checks.append(Check("mandible", "pass", f"{n_mand} bone triangles"))
    checks.append(_field_of_view(volume, seg))
    return checks


def _field_of_view(volume, seg) -> Check:
    """The head must not touch the image edge in front of the face, nor the mandible its
    inferior edge."""
    from .segment import PIECE_MANDIBLE

    where = []
    for mask, value, target, what in ((seg.head, None, np.array([0.0, -1.0, 0.0]), "the face touches the anterior edge"),
                                      (seg.pieces, PIECE_MANDIBLE, np.array([0.0, 0.0, -1.0]),
                                       "the mandible touches the inferior edge")):
        # the array face whose outward normal points most toward ``target``
        align = volume.direction.T @ target  # per i, j, k axis
        ax = int(np.argmax(np.abs(align)))
        if abs(align[ax]) < 0.7:
            continue
        arr_axis = 2 - ax
        index = mask.shape[arr_axis] - 1 if align[ax] > 0 else 0
        edge = np.take(mask, index, axis=arr_axis)  # only the edge slice is compared (not the whole volume)
        n = int(np.count_nonzero(edge if value is None else edge == value))
        if n > 0:
            where.append(f"{what} of the image ({n} voxels)")
    if where:
        return Check("field_of_view", "fail", "the face is cut by the field of view: " + "; ".join(where))
    return Check("field_of_view", "pass", "the face lies inside the field of view")


# ---------------------------------------------------------------------------------------
# After landmarks

#: Plausible adult distances (mm): (low, high).
LANDMARK_RANGES = {
    "nose_above_lip": (8.0, 60.0),    # nose tip (pronasale) above stomion
    "lip_above_chin": (20.0, 80.0),   # stomion above menton
    "centres_apart": (5.0, 90.0),     # upper centre above lower centre
}


def check_landmarks(landmarks, bone, bone_piece) -> list[Check]:
    """The landmarks within plausible adult ranges, and the mandible below the maxilla.

    Parameters
    ----------
    landmarks : Landmarks
        As found (or given).
    bone : Mesh
        The bone surface.
    bone_piece : numpy.ndarray
        (F,) piece of each bone face.

    Returns
    -------
    list of Check
        ``mandible_position`` and ``landmarks``.
    """
    from .geometry import vertex_labels
    from .segment import PIECE_MANDIBLE

    checks = []
    lm = landmarks
    vpiece = vertex_labels(bone.faces, np.asarray(bone_piece), bone.n_vertices, dtype=np.uint8)
    mand = bone.vertices[vpiece == PIECE_MANDIBLE]
    if mand.shape[0] >= 10 and np.isfinite(lm.nose_z):
        front = mand[(mand[:, 1] < mand[:, 1].min() + 15.0) & (np.abs(mand[:, 0] - lm.midline_x) < 15.0)]
        top = float(front[:, 2].max()) if front.shape[0] else float(mand[:, 2].max())
        if top >= lm.nose_z - 5.0:
            checks.append(Check("mandible_position", "fail",
                                f"the 'mandible' reaches z {top:.1f} mm at the front, at or above the nose tip "
                                f"({lm.nose_z:.1f} mm): it is not below the maxilla (the mandible was not found; give it "
                                "with --mandible-plane)"))
        else:
            checks.append(Check("mandible_position", "pass", f"front of the mandible {lm.nose_z - top:.1f} mm below the nose tip"))
    problems = []
    values = {"nose_above_lip": lm.nose_z - lm.lip_z, "lip_above_chin": lm.lip_z - lm.chin_z,
              "centres_apart": float(lm.upper_centre[2] - lm.lower_centre[2])}
    words = {"nose_above_lip": "nose tip above the lip level", "lip_above_chin": "lip level above the chin (menton)",
             "centres_apart": "upper centre above the lower centre"}
    for key, value in values.items():
        lo, hi = LANDMARK_RANGES[key]
        if not np.isfinite(value):
            continue
        if not lo <= value <= hi:
            problems.append(f"{words[key]} {value:.1f} mm (plausible {lo:g}..{hi:g} mm)")
    if problems:
        hint = "; give them with --lip-z, --upper-centre, --lower-centre" if lm.source.get("lip_z") == "auto" else ""
        checks.append(Check("landmarks", "fail", "implausible landmarks: " + "; ".join(problems) + hint))
    else:
        checks.append(Check("landmarks", "pass", ", ".join(f"{words[k]} {v:.1f} mm" for k, v in values.items()
                                                           if np.isfinite(v))))
    return checks
