"""The tissue model type (:class:`TissueModel`), its summary and its files.

``save_model`` writes ``model.vtu`` (ParaView / 3D Slicer), ``model.npz`` (exact reload
with :func:`load_model`), ``summary.json`` (:func:`model_summary`) and, for a model with
cephalometric landmarks, ``landmarks.mrk.json`` (3D Slicer markups, LPS: correct them in
Slicer and rebuild with ``craniosim build --landmarks landmarks.mrk.json``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..geometry import Mesh
from ..cephalometry import Cephalometry, write_markups
from ..landmarks import Landmarks, region_masks
from ..output import atomic_dir, jsonable
from ..segment import PIECE_NAMES, PIECE_NONE
from .materials import Layer, Material

#: Version of the model.npz layout.
MODEL_FORMAT = 1


@dataclass(eq=False)
class TissueModel:
    """A layered prism model of the facial soft tissue (all arrays numpy, mm, LPS).

    nodes:          (N, 3) rest positions, N = L * V.
    node_layer:     (N,) node layer, 0 = skin ... L - 1 = bone attachment.
    prisms:         (P, 6) wedge cells, VTK_WEDGE order: outer triangle then inner.
    prism_layer:    (P,) tissue layer index into ``layers``.
    springs:        (M, 2) node index pairs; ``spring_rest`` (M,) rest lengths;
                    ``spring_kind`` (M,) SPRING_*; ``spring_layer`` (M,) tissue layer.
    layers:         the L - 1 tissue layers, outermost first.
    region_vertices:(V,) indices of the region's vertices in ``skin``.
    region_faces:   (T, 3) the region's skin triangles in region-local indices.
    attachment:     (V,) bone piece under each bottom node (segment.PIECE_*), PIECE_NONE
                    for a second-pass node with no bone under it (see the module notes
                    for what it does when bone moves).
    bone_face:      (V,) index of the bone face hit, -1 for a second-pass node.
    thickness:      (V,) skin-to-attachment distance in mm.
    hit:            (V,) True where the first pass found an accepted bone hit.
    skin, bone, bone_piece: the surfaces the model was built from.
    landmarks:      lip level and centres used.
    info:           counts and quality numbers (JSON-serialisable).
    ray_dir:        (V, 3) unit ray direction of each region vertex (toward its centre).
    cephalometry:   the cephalometric landmarks of the head
                    (:class:`~craniosim.cephalometry.Cephalometry`: hard and soft tissue,
                    mid-sagittal plane), which place the osteotomies of plans; None for a
                    model built without them (from surfaces alone, or an older file).
    """

    nodes: np.ndarray
    node_layer: np.ndarray
    prisms: np.ndarray
    prism_layer: np.ndarray
    springs: np.ndarray
    spring_rest: np.ndarray
    spring_kind: np.ndarray
    spring_layer: np.ndarray
    layers: tuple[Layer, ...]
    region_vertices: np.ndarray
    region_faces: np.ndarray
    attachment: np.ndarray
    bone_face: np.ndarray
    thickness: np.ndarray
    hit: np.ndarray
    skin: Mesh
    bone: Mesh
    bone_piece: np.ndarray
    landmarks: Landmarks
    info: dict = field(default_factory=dict)
    ray_dir: np.ndarray | None = None
    cephalometry: Cephalometry | None = None

    @property
    def n_region(self) -> int:
        """V, the number of region skin vertices (nodes per node layer)."""
        return int(self.region_vertices.shape[0])

    @property
    def n_node_layers(self) -> int:
        """L, the number of node layers."""
        return len(self.layers) + 1

    @property
    def skin_nodes(self) -> np.ndarray:
        """Node indices of the skin surface layer (region order)."""
        return np.arange(self.n_region)

    @property
    def bone_nodes(self) -> np.ndarray:
        """Node indices of the bone attachment layer (region order)."""
        v = self.n_region
        return np.arange((self.n_node_layers - 1) * v, self.n_node_layers * v)

    @property
    def materials(self) -> dict[str, Material]:
        """Material of each tissue layer by name."""
        return {l.name: l.material for l in self.layers}

    def spring_material_arrays(self) -> dict[str, np.ndarray]:
        """Per-spring MSC parameters.

        Returns
        -------
        dict of str to numpy.ndarray
            ``alpha, beta, d_max, s_max, c_max`` as (M,) arrays (from each spring's layer).
        """
        names = ("alpha", "beta", "d_max", "s_max", "c_max")
        table = np.array([[getattr(l.material, n) for n in names] for l in self.layers])
        per = table[self.spring_layer]
        return {n: np.ascontiguousarray(per[:, c]) for c, n in enumerate(names)}

    def with_materials(self, materials: dict[str, Material]) -> "TissueModel":
        """A copy (arrays shared) with the named layers' materials replaced.

        Parameters
        ----------
        materials : dict of str to Material
            New materials by layer name.

        Returns
        -------
        TissueModel

        Raises
        ------
        ModelError
            For a layer name the model does not have.
        """
        names = [l.name for l in self.layers]
        unknown = set(materials) - set(names)
        if unknown:
            raise ModelError(f"materials for unknown layers {sorted(unknown)}; layers are {names}")
        layers = tuple(dataclasses.replace(l, material=materials.get(l.name, l.material)) for l in self.layers)
        info = dict(self.info)
        info["layers"] = [l.to_dict() for l in layers]
        return dataclasses.replace(self, layers=layers, info=info)

    @property
    def region_skin(self) -> Mesh:
        """The region's skin triangles as a mesh over the skin-layer nodes."""
        return Mesh(self.nodes[: self.n_region], self.region_faces)


def face_regions(model: TissueModel) -> dict[str, np.ndarray]:
    """Named facial regions over the model's region vertices.

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    dict of str to numpy.ndarray
        Boolean (V,) masks ``lips``, ``chin``, ``cheeks``, ``nose``, ``forehead`` (the upper
        face that stays still in a mandible move), ``upper_face`` and ``lower_face`` (see
        :func:`craniosim.landmarks.region_masks`).

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> sorted(face_regions(phantom_model()))[:3]
    ['cheeks', 'chin', 'forehead']
    """
    return region_masks(model.nodes[: model.n_region], model.landmarks)


def model_summary(model: TissueModel) -> dict:
    """The model's numbers for ``summary.json``.

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    dict
        JSON-serialisable: counts, prism quality, rays (hits, first-pass rejections by
        reason, retried hits, skin dropped for want of bone, fills, thickness),
        attachments, ``attachment_share`` (per facial region, the share of bottom nodes
        on bone found in the CT), landmarks (with their source, auto or user), the mouth slit
        (commissures, width, depth, or why the fixed box was used), layers and materials,
        timings.

    Examples
    --------
    >>> from craniosim.pipeline import phantom_model
    >>> model_summary(phantom_model())["prisms_inverted"]
    0
    """
    i = model.info
    keys = (
        "region", "region_vertices", "region_triangles", "region_edges", "skin_vertices", "skin_triangles",
        "bone_vertices", "bone_triangles", "nodes", "node_layers", "springs", "springs_by_kind", "prisms",
        "prisms_degenerate", "prisms_inverted", "prisms_overlapping", "triangles_dropped_inverted",
        "rays_upper", "rays_lower", "hits", "hit_fraction", "first_pass_hits", "retried_hits", "retry",
        "bone_margin_mm", "dropped_no_bone", "region_vertices_cast", "attachment_share", "rejected", "fills", "fill", "fill_thickness_mm",
        "max_thickness_mm", "thickness_hits_mm", "thickness_mm", "attachment", "shear", "patient_layers",
        "patient_layers_found", "timing_s", "input", "segmentation", "surfaces", "anatomy_checks",
    )  # fmt: skip
    out = {k: i[k] for k in keys if k in i}
    out["landmarks"] = model.landmarks.to_dict()
    if i.get("mouth"):  # the mouth slit: commissures, width, depth (not the crease's columns)
        out["mouth"] = {k: v for k, v in i["mouth"].items() if k not in ("x", "z", "back")}
        out["lip_split_springs"] = i.get("lip_split_springs")
    if model.cephalometry is not None:
        out["cephalometry"] = model.cephalometry.to_dict()
    out["layers"] = [l.to_dict() for l in model.layers]
    return jsonable(out)


# ---------------------------------------------------------------------------------------
# Files

MODEL_ARRAYS = (
    "nodes",
    "node_layer",
    "prisms",
    "prism_layer",
    "springs",
    "spring_rest",
    "spring_kind",
    "spring_layer",
    "region_vertices",
    "region_faces",
    "attachment",
    "bone_face",
    "thickness",
    "hit",
    "bone_piece",
)


def prism_piece(model: TissueModel) -> np.ndarray:
    """The bone piece under each prism.

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    numpy.ndarray
        (P,) uint8: the most frequent attachment of the prism's three rays (ties to the
        larger label, ``PIECE_NONE`` only if all three are second-pass nodes).
    """
    f = model.region_faces
    a = model.attachment[f]  # (T, 3)
    best = np.zeros(f.shape[0], dtype=np.uint8)
    bestc = np.zeros(f.shape[0], dtype=np.int64)
    for k in sorted(PIECE_NAMES):
        if k == PIECE_NONE:
            continue
        c = (a == k).sum(axis=1)
        better = c >= bestc
        better &= c > 0
        best = np.where(better, k, best).astype(np.uint8)
        bestc = np.where(better, c, bestc)
    return np.tile(best, model.n_node_layers - 1)


def vtk_grid(model: TissueModel):
    """The model as a ``vtkUnstructuredGrid`` of VTK_WEDGE cells, built with VTK alone.

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    vtkUnstructuredGrid
        Cell data ``layer`` and ``piece``; point data ``node_layer``, ``attachment_piece``
        (piece under each node's ray), ``thickness`` (mm) and ``hit``.
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import VTK_WEDGE, vtkCellArray, vtkUnstructuredGrid

    grid = vtkUnstructuredGrid()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(model.nodes, dtype=np.float64), deep=True))
    grid.SetPoints(points)
    prisms = np.ascontiguousarray(model.prisms, dtype=np.int64)
    n = prisms.shape[0]
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 6 * n + 1, 6, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(prisms.ravel(), deep=True))
    grid.SetCells(VTK_WEDGE, cells)
    l = model.n_node_layers

    def add(data, name, values) -> None:
        arr = numpy_to_vtk(np.ascontiguousarray(values), deep=True)
        arr.SetName(name)
        data.AddArray(arr)

    add(grid.GetCellData(), "layer", model.prism_layer.astype(np.int32))
    add(grid.GetCellData(), "piece", prism_piece(model).astype(np.int32))
    add(grid.GetPointData(), "node_layer", model.node_layer.astype(np.int32))
    add(grid.GetPointData(), "attachment_piece", np.tile(model.attachment, l).astype(np.int32))
    add(grid.GetPointData(), "thickness", np.tile(model.thickness, l).astype(np.float64))
    add(grid.GetPointData(), "hit", np.tile(model.hit, l).astype(np.uint8))
    grid.GetCellData().SetActiveScalars("layer")
    grid.GetPointData().SetActiveScalars("node_layer")
    return grid


def to_pyvista(model: TissueModel):
    """The model as a ``pyvista.UnstructuredGrid`` of VTK_WEDGE cells (:func:`vtk_grid`).

    Parameters
    ----------
    model : TissueModel
        The model.

    Returns
    -------
    pyvista.UnstructuredGrid
        Cell data ``layer`` and ``piece``; point data ``node_layer``, ``attachment_piece``
        (piece under each node's ray), ``thickness`` (mm) and ``hit``.
    """
    import pyvista as pv

    return pv.wrap(vtk_grid(model))


def save_model(model: TissueModel, directory) -> Path:
    """Write a model folder, atomically.

    Parameters
    ----------
    model : TissueModel
        The model.
    directory : str or Path
        The folder: ``model.vtu`` (ParaView / 3D Slicer), ``model.npz`` (exact, fast reload
        with :func:`load_model`), ``summary.json`` (:func:`model_summary`) and
        ``landmarks.mrk.json`` (the cephalometric landmarks as 3D Slicer markups, when the
        model has them).

    Returns
    -------
    Path
        ``directory``.

    Examples
    --------
    >>> import tempfile
    >>> from craniosim.pipeline import phantom_model
    >>> folder = save_model(phantom_model(), tempfile.mkdtemp())
    >>> sorted(p.name for p in folder.iterdir())  # and the manifest of craniosim's files
    ['.craniosim-manifest.json', 'landmarks.mrk.json', 'model.npz', 'model.vtu', 'summary.json']
    >>> bool((load_model(folder).nodes == phantom_model().nodes).all())
    True
    """
    from ..surface import write_vtk

    with atomic_dir(directory) as tmp:
        write_vtk(vtk_grid(model), tmp / "model.vtu")
        arrays = {k: getattr(model, k) for k in MODEL_ARRAYS}
        arrays["skin_vertices"] = model.skin.vertices
        arrays["skin_faces"] = model.skin.faces
        arrays["bone_vertices"] = model.bone.vertices
        arrays["bone_faces"] = model.bone.faces
        if model.ray_dir is not None:
            arrays["ray_dir"] = model.ray_dir
        meta = {
            "format": MODEL_FORMAT,
            "layers": [l.to_dict() for l in model.layers],
            "landmarks": model.landmarks.to_dict(),
            "info": jsonable(model.info),
        }
        if model.cephalometry is not None:
            meta["cephalometry"] = jsonable(model.cephalometry.to_dict())
            write_markups(model.cephalometry, tmp / "landmarks.mrk.json")
        arrays["meta"] = np.array(json.dumps(meta))
        with open(tmp / "model.npz", "wb") as fh:
            np.savez(fh, **arrays)
        (tmp / "summary.json").write_text(json.dumps(model_summary(model), indent=2))
    return Path(directory)


#: The arrays of a model file: (dtype kind, number of columns or None for 1-D, length group).
_ARRAY_SPEC = {
    "nodes": ("f", 3, "N"), "node_layer": ("iu", None, "N"),
    "prisms": ("iu", 6, "P"), "prism_layer": ("iu", None, "P"),
    "springs": ("iu", 2, "M"), "spring_rest": ("f", None, "M"), "spring_kind": ("iu", None, "M"),
    "spring_layer": ("iu", None, "M"),
    "region_vertices": ("iu", None, "V"), "region_faces": ("iu", 3, None),
    "attachment": ("iu", None, "V"), "bone_face": ("iu", None, "V"), "thickness": ("f", None, "V"),
    "hit": ("biu", None, "V"), "bone_piece": ("iu", None, "Fb"),
    "skin_vertices": ("f", 3, None), "skin_faces": ("iu", 3, None),
    "bone_vertices": ("f", 3, None), "bone_faces": ("iu", 3, "Fb"),
}


def _check_model_data(data: dict, meta) -> None:
    """Check the arrays and the metadata of a model file (one-line ModelError)."""
    from ..schema import known_keys, mapping, number, numbers, sequence, text
    from .materials import materials_from_dict

    mapping(meta, "meta", ModelError)
    known_keys(meta, ("format", "layers", "landmarks", "info", "cephalometry"), "meta", ModelError,
               required=("format", "layers", "landmarks", "info"))
    if meta["format"] != MODEL_FORMAT:
        raise ModelError(f"model format {meta['format']!r} is not {MODEL_FORMAT}")
    sizes: dict[str, int] = {}
    for name, (kinds, cols, group) in _ARRAY_SPEC.items():
        if name not in data:
            raise ModelError(f"the array {name!r} is missing")
        a = data[name]
        shape_ok = a.ndim == 1 if cols is None else (a.ndim == 2 and a.shape[1] == cols)
        if not shape_ok or a.dtype.kind not in kinds:
            want = f"(n,{cols})" if cols else "(n,)"
            raise ModelError(f"the array {name!r} has shape {a.shape} and type {a.dtype}, expected {want} "
                             f"{'numbers' if kinds == 'f' else 'integers'}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise ModelError(f"the array {name!r} holds NaN or infinite values")
        if group is not None:
            if sizes.setdefault(group, a.shape[0]) != a.shape[0]:
                raise ModelError(f"the array {name!r} has {a.shape[0]} rows, its companions {sizes[group]}")
    n, v = data["nodes"].shape[0], data["region_vertices"].shape[0]
    for name, bound in (("springs", n), ("prisms", n), ("region_faces", v), ("skin_faces", data["skin_vertices"].shape[0]),
                        ("bone_faces", data["bone_vertices"].shape[0]), ("region_vertices", data["skin_vertices"].shape[0])):
        a = data[name]
        if a.size and (a.min() < 0 or a.max() >= bound):
            raise ModelError(f"the array {name!r} holds indices outside 0..{bound - 1}")
    if v == 0 or n % v:
        raise ModelError(f"{n} nodes are not a whole number of layers of {v} region vertices")
    layers = sequence(meta["layers"], "meta.layers", ModelError, "a list of tissue layers")
    if len(layers) != n // v - 1:
        raise ModelError(f"meta.layers lists {len(layers)} tissue layers for {n // v} node layers")
    for i, layer in enumerate(layers):
        at = f"meta.layers[{i + 1}]"
        mapping(layer, at, ModelError)
        known_keys(layer, ("name", "material", "thickness_mm", "fraction"), at, ModelError, required=("name", "material"))
        text(layer["name"], f"{at}.name", ModelError)
        try:
            materials_from_dict({"layers": {layer["name"]: layer["material"]}})
        except ModelError as exc:
            raise ModelError(f"{at}.material: {str(exc).split(': ', 1)[-1]}") from None
        for k in ("thickness_mm", "fraction"):
            if layer.get(k) is not None:
                number(layer[k], f"{at}.{k}", ModelError, lo=0.0, lo_open=True)
    for k, arr in (("spring_layer", data["spring_layer"]), ("prism_layer", data["prism_layer"])):
        if arr.size and arr.max() >= len(layers):
            raise ModelError(f"the array {k!r} names tissue layer {int(arr.max())} of {len(layers)}")
    lm = mapping(meta["landmarks"], "meta.landmarks", ModelError)
    for key in ("stomion", "upper_centre", "lower_centre"):
        numbers(lm.get(key), 3, f"meta.landmarks.{key}", ModelError, "three numbers (mm)")
    number(lm.get("lip_z"), "meta.landmarks.lip_z", ModelError, "a number (mm)")
    mapping(lm.get("source", {}), "meta.landmarks.source", ModelError)
    mapping(meta["info"], "meta.info", ModelError)


def _cephalometry(d, path) -> Cephalometry | None:
    """The stored cephalometric landmarks (None when the model has none)."""
    if not d:
        return None
    try:
        return Cephalometry.from_dict(d)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelError(f"{path}: meta.cephalometry is malformed ({type(exc).__name__}: {exc}); rebuild the model "
                         "with 'craniosim build'") from None


def load_model(directory) -> TissueModel:
    """Read a model written by :func:`save_model`.

    Parameters
    ----------
    directory : str or Path
        The model folder or its ``model.npz``.

    Returns
    -------
    TissueModel

    Raises
    ------
    ModelError
        For a missing or unreadable file or another model format.
    """
    path = Path(directory)
    if path.is_dir():
        path = path / "model.npz"
    if not path.exists():
        raise ModelError(f"{path}: no such model file (expected a directory written by 'craniosim build')")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a user error
        raise ModelError(f"{path}: not a craniosim model file ({type(exc).__name__})") from None
    if "meta" not in data:
        raise ModelError(f"{path}: not a craniosim model file (no 'meta' entry)")
    try:
        meta = json.loads(str(data.pop("meta")))
    except ValueError:
        raise ModelError(f"{path}: not a craniosim model file (its 'meta' entry is not JSON)") from None
    try:
        _check_model_data(data, meta)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc} (a damaged or incomplete model; rebuild it with 'craniosim build')") from None
    return TissueModel(
        **{k: data[k] for k in MODEL_ARRAYS},
        layers=tuple(Layer.from_dict(l) for l in meta["layers"]),
        skin=Mesh(data["skin_vertices"], data["skin_faces"]),
        bone=Mesh(data["bone_vertices"], data["bone_faces"]),
        landmarks=Landmarks.from_dict(meta["landmarks"]),
        info=meta["info"],
        ray_dir=data.get("ray_dir"),
        cephalometry=_cephalometry(meta.get("cephalometry"), path),
    )
