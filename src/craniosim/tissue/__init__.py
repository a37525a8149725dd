"""The layered soft-tissue model: rays, prisms, layers, springs (paper section 2).

Modules: :mod:`.materials` (materials, layers, layer depths, material files),
:mod:`.elements` (prisms, springs, the lip split), :mod:`.build` (:func:`build_tissue`,
surfaces -> model) and :mod:`.model` (the :class:`TissueModel` type, its summary and
files). The whole CT -> model pipeline is :func:`craniosim.pipeline.build_model`.

Node numbering: the model uses ``V`` region skin vertices and ``L`` node layers
(layer 0 is the skin surface, layer ``L - 1`` the bone attachment). Node
``l * V + r`` lies on the ray of region vertex ``r`` in node layer ``l``.

Construction (:func:`build_tissue`)
-----------------------------------
1. Landmarks (:func:`craniosim.landmarks.find_landmarks`): lip level and the two centre
   points, each overridable.
2. Region of interest (:func:`craniosim.landmarks.select_region`): the skin triangles
   whose three vertices are in the region; only the largest connected piece is kept and
   only vertices used by its triangles (V vertices, T triangles).
3. Rays, first pass: from each region vertex toward its centre (z above the lip level:
   upper centre, else lower), cast with Embree, at most as far as the centre. The first
   bone hit is the attachment, unless it is rejected:

   * ``miss``: no bone between the skin vertex and the centre;
   * ``backface``: the first bone triangle hit faces away from the skin vertex (its outward
     normal points along the ray), i.e. the ray met the bone from the inside: it went
     through a hole or cavity of the bone surface (orbit floor, thin sinus walls lost in
     segmentation, an open mesh) or started inside bone;
   * ``too_thick``: thicker than ``max_thickness`` (40 mm; the thickest facial soft tissue,
     at the cheek and the lower lip/chin, is well under that);
   * ``too_thin``: thinner than ``min_thickness`` (0.5 mm; skin lying on bone that thin is
     a segmentation artefact and would give a degenerate prism).

   Retries (``retry=True``, default; :func:`~craniosim.tissue.build._choose_rays`): every
   ray chooses among candidate directions (toward its centre, the inward skin normal, the
   normal smoothed over the region, halfway between, toward the nearest bone vertex and
   toward the nearest vertex of its own jaw, within 60° of the inward normal), each hit
   judged by the same rule, required to run within 90° of the first-pass direction and,
   within 30 mm of the midline, to land on its own jaw (skull above the lip level,
   mandible below). Rounds of local improvement pick for every ray the candidate that
   turns none of its triangles' skin-to-bone columns inside out (checked at nine depths),
   then one on real bone, then the first pass -- except over the chin (below the lip
   level within 30 mm of the midline), where the normal smoothed over the region comes
   first: the chin's tissue stands on the bone beneath it, not on the symphysis 4-5 mm
   higher where the rays toward the lower centre land, above the genioplasty cut
   (:data:`~craniosim.tissue.build.CANDIDATE_ORDER_CHIN`; ``info["retried_hits"]``).
   The nose rule, opt-in (``nose=``, a :class:`craniosim.landmarks.NasalSkeleton`, which
   :func:`craniosim.pipeline.build_model` gives from the cephalometry with
   ``TissueOptions(nose_rule="skeleton"|"skeleton_tip")``; default none): the external
   nose's rays but the columella's accept only the nasal skeleton (skull bone 3 mm above
   the Le Fort I line), their nearest-bone candidates aim at its nearest face, and a nose
   ray that finds none keeps no bone (``info["nose"]``); straight rays from the nose run
   through the nasal cavity to the maxilla below the cut, which a Le Fort I moves.
   Region limit (``bone_margin``, default :data:`BONE_MARGIN_MM` = 5 mm, about one skin
   edge): skin without bone farther than the margin from every vertex with bone is
   dropped (``info["dropped_no_bone"]``); the share of bottom nodes on bone found in the
   CT is reported per facial region (``info["attachment_share"]``; on
   ``vhf_head_ct.nrrd`` 0.97 of the face). The ``rejected`` counts are the first pass's.
4. Rays, second pass: every vertex still without an accepted hit (the free margin, and
   the few columns inside the region whose ray found no bone) gets the point on its own
   ray at the mean depth of the accepted hits within ``fill_radius`` mm (15) on the skin
   (``fill="local"``, the default; falling back to the mean of all hits), the nose's rays
   at the mean of all hits: the nasal cavity lies beneath them, no bone by anatomy, and
   the bone beside it is the maxilla's. ``fill="average"`` is the paper's rule, the mean
   of all hits for every such ray; on ``vhf_head_ct.nrrd`` it put fill points 23.4 mm
   deep beside columns on bone 32-39 mm deep at the jaw's sides, and the prisms between
   them turned over in a 20 degree mouth opening. Neighbouring intersection points are
   never interpolated. Such nodes record ``attachment = PIECE_NONE`` and ``bone_face = -1``.
5. Layers: each ray is divided into ``L - 1`` tissue layers (:func:`default_layers`,
   :func:`layer_fractions`), or, with ``patient_layers=True``, at the fat / muscle
   boundaries found in the CT along the ray (:func:`patient_layer_fractions`).
6. Prisms: one VTK_WEDGE per region triangle per tissue layer. VTK's wedge convention:
   the first triangle ``(0, 1, 2)``, by the right-hand rule, has its normal pointing toward
   the second ``(3, 4, 5)`` (verified: VTK's cell volume is positive then). The skin
   triangle ``(a, b, c)`` faces outward, so a prism is
   ``(a_l, c_l, b_l, a_{l+1}, c_{l+1}, b_{l+1})``: outer triangle first, then inner.
   Quality (:func:`prism_quality`): *degenerate* (flat or collapsed), *inverted* (negative
   signed volume) and *overlapping* (a negative corner Jacobian or an inner triangle whose
   normal points against the outer one's: the prism folds over its neighbour, as when
   adjacent rays cross).

   Why prisms invert and what is done about it: rays toward one centre point never cross
   before the centre, so with every attachment between the skin and the centre a prism's
   inner triangle keeps the orientation of its skin triangle *as seen from the centre*;
   the depths cannot invert a prism. A prism is inverted exactly when its skin triangle is
   seen from behind from its centre: where the skin folds relative to the centre (the
   inside of the nostrils and of a parted mouth, the skin under the brow seen from the
   upper jaw, the fold under the jaw line, the rim of a lip-level triangle whose corners
   use different centres). No depth, smoothing or limit fixes those (they invert for any
   depth > 0), so with ``drop_inverted=True`` (default) such skin triangles are removed
   from the region (then the largest connected piece is kept again) and counted in
   ``info["triangles_dropped_inverted"]``; this is what gives zero inverted prisms (2-5 %
   of the region's triangles: under the brow on ``vhf_head_ct``, nostrils and the parted
   lips on ``headsq``, the nose on the phantom). Bending the rays toward the skin normal
   there was tried and rejected: the bent rays cross their neighbours and invert more
   prisms than they save.
7. Springs (:func:`make_springs`): the edges of the region mesh on every node layer except
   the bone layer (bone is rigid, so springs between attachment nodes would never
   deform), ``L - 1`` vertical springs per ray and, with ``shear=True``, one diagonal per
   prism side face (deduplicated: a side face is shared by the two prisms of an edge).
   With the paper's three node layers: ``nodes = 3 V`` and ``springs = 2 E + 2 V``
   (the paper: V = 2628, E = 7234 → 7884 nodes and 19724 springs).

A bottom node whose attachment is ``PIECE_NONE`` (a second-pass node with no bone under
it) has no bone of its own. When bone moves (:func:`craniosim.surgery.surgery_setup`)
it joins the segment of the nearest attached bottom node within 15 mm (the tissue just
past a bone's edge is carried by that bone) and is otherwise free: neither driven nor
constrained, moved by the chain like any tissue node.

``split_lips`` (default on) cuts the edge springs that cross the mouth slit
(:func:`lip_split`), so that the lips can part when the jaw opens; the spring count is
then ``2 E + 2 V`` less ``info["lip_split_springs"]``. The slit runs from commissure to
commissure as found on the CT (:func:`find_mouth`, :class:`Mouth`, ``info["mouth"]``),
or along a fixed box where it is not found.
"""

from __future__ import annotations

from .elements import (
    SPRING_EDGE,
    SPRING_SHEAR,
    SPRING_VERTICAL,
    Mouth,
    find_mouth,
    lip_split,
    make_prisms,
    make_springs,
    prism_quality,
    prism_volumes,
    torn_triangles,
)
from .materials import (
    DEEP,
    DERMIS,
    FAT,
    HARD_COMPRESSION,
    HARD_STRETCH,
    HARD_VOLUME,
    MUSCLE,
    SUPERFICIAL,
    Layer,
    Material,
    as_layers,
    default_layers,
    layer_fractions,
    patient_layer_fractions,
    read_materials,
    write_materials,
)
from .model import (
    MODEL_ARRAYS,
    MODEL_FORMAT,
    TissueModel,
    face_regions,
    load_model,
    model_summary,
    prism_piece,
    save_model,
    to_pyvista,
)

# CT -> model: loaded when a model is built
_LAZY = {"BONE_MARGIN_MM": "build", "COLUMN_RULES": "build", "COLUMNS_DEFAULT": "build", "Rays": "build",
         "build_tissue": "build"}


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'craniosim.tissue' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "BONE_MARGIN_MM",
    "COLUMN_RULES",
    "COLUMNS_DEFAULT",
    "DEEP",
    "DERMIS",
    "FAT",
    "HARD_COMPRESSION",
    "HARD_STRETCH",
    "HARD_VOLUME",
    "MODEL_ARRAYS",
    "MODEL_FORMAT",
    "MUSCLE",
    "SPRING_EDGE",
    "SPRING_SHEAR",
    "SPRING_VERTICAL",
    "SUPERFICIAL",
    "Layer",
    "Material",
    "Mouth",
    "Rays",
    "TissueModel",
    "as_layers",
    "build_tissue",
    "default_layers",
    "face_regions",
    "find_mouth",
    "layer_fractions",
    "lip_split",
    "load_model",
    "make_prisms",
    "make_springs",
    "model_summary",
    "patient_layer_fractions",
    "prism_piece",
    "prism_quality",
    "prism_volumes",
    "read_materials",
    "torn_triangles",
    "save_model",
    "to_pyvista",
    "write_materials",
]
