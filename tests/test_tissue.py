"""Tissue model: rays, prisms, layers, springs, files (synthetic meshes, the phantom, real CTs)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from craniosim.errors import ModelError
from craniosim.landmarks import Landmarks
from craniosim.segment import PIECE_MANDIBLE, PIECE_NONE, PIECE_SKULL
from craniosim.surface import Mesh, Surfaces
from craniosim import tissue as T
from craniosim.geometry import cast_rays, unique_edges
from craniosim.pipeline import build_model


# ---------------------------------------------------------------------------------------
# synthetic heads: a skin sphere around a bone sphere


def _sphere(radius: float, sub: int = 4, centre=(0.0, 0.0, 0.0)) -> Mesh:
    s = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return Mesh(s.vertices + np.asarray(centre), s.faces)


def _pieces(bone: Mesh) -> np.ndarray:
    zc = bone.vertices[bone.faces].mean(axis=1)[:, 2]
    return np.where(zc > 0, PIECE_SKULL, PIECE_MANDIBLE).astype(np.uint8)


def _landmarks(centre=(0.0, 0.0, 0.0), lip_z=0.0, lower=None) -> Landmarks:
    c = np.asarray(centre, dtype=float)
    return Landmarks(
        lip_z=lip_z,
        stomion=np.array([0.0, -100.0, lip_z]),
        upper_centre=c.copy(),
        lower_centre=c.copy() if lower is None else np.asarray(lower, dtype=float),
        source={"lip_z": "user", "upper_centre": "user", "lower_centre": "user"},
        midline_x=0.0,
        chin_z=-80.0,
        brow_z=80.0,
        ear_y=0.0,
    )


@pytest.fixture(scope="module")
def spheres() -> Surfaces:
    bone = _sphere(85.0, 5)
    return Surfaces(_sphere(100.0, 4), bone, _pieces(bone))


@pytest.fixture(scope="module")
def sphere_model(spheres):
    return T.build_tissue(spheres, landmarks=_landmarks(), region="whole-head")


def test_cast_rays_sphere():
    bone = _sphere(50.0, 5)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, f = cast_rays(bone, -100.0 * d, d)
    assert (f >= 0).all()
    # faceted sphere: the hit lies between the inscribed and the circumscribed radius
    assert np.all(t >= 50.0 - 1e-3) and np.all(t <= 50.0 + 0.2)
    # stopping short of the sphere: every ray misses
    t2, f2 = cast_rays(bone, -100.0 * d, d, max_dist=40.0)
    assert (f2 == -1).all() and np.isinf(t2).all()
    # rays that pass beside the sphere miss
    t3, f3 = cast_rays(bone, np.array([[0.0, -100.0, 60.0]]), np.array([[0.0, 1.0, 0.0]]))
    assert f3[0] == -1


def test_sphere_thickness_and_counts(sphere_model, spheres):
    m = sphere_model
    v = m.n_region
    assert m.hit.all()
    # rays run radially to the common centre: thickness = 100 - 85 up to faceting
    assert np.all(np.abs(m.thickness - 15.0) < 0.25)
    # the paper's arithmetic: nodes = 3V, springs = 2E + 2V (less the springs cut at the mouth)
    e = unique_edges(m.region_faces).shape[0]
    cut = m.info["lip_split_springs"]
    assert m.nodes.shape == (3 * v, 3)
    assert m.springs.shape == (2 * e + 2 * v - cut, 2)
    assert m.info["springs"] == 2 * e + 2 * v - cut
    assert (m.spring_kind == T.SPRING_VERTICAL).sum() == 2 * v
    assert m.prisms.shape == (2 * m.region_faces.shape[0], 6)
    # bone layer nodes carry no edge springs (bone is rigid)
    bone_nodes = set(m.bone_nodes.tolist())
    edge = m.springs[m.spring_kind == T.SPRING_EDGE]
    assert not any(int(a) in bone_nodes for a in edge.ravel())
    # rest lengths are the rest distances
    assert np.allclose(m.spring_rest, np.linalg.norm(m.nodes[m.springs[:, 0]] - m.nodes[m.springs[:, 1]], axis=1))
    # attachment piece comes from the hit bone face
    assert np.array_equal(m.attachment, spheres.bone_piece[m.bone_face])
    assert m.info["prisms_inverted"] == 0 and m.info["prisms_degenerate"] == 0
    assert m.info["triangles_dropped_inverted"] == 0
    # region: whole-head stops at the bone's vertical extent (|z| <= 85)
    assert np.abs(m.nodes[: m.n_region, 2]).max() <= 85.0 + 1e-9
    assert m.info["region_vertices"] == v and m.info["region_triangles"] == m.region_faces.shape[0]


def test_prism_volumes_match_vtk(sphere_model):
    m = sphere_model
    vol = T.prism_volumes(m.nodes, m.prisms)
    grid = T.to_pyvista(m)
    vtk_vol = np.asarray(grid.compute_cell_sizes(length=False, area=False).cell_data["Volume"])
    assert np.all(vol > 0)
    assert np.allclose(vol, vtk_vol, rtol=1e-6, atol=1e-9)
    # total: the share of the spherical shell under the region's skin triangles
    skin_area = lambda v, f: 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    share = skin_area(m.nodes, m.region_faces) / skin_area(m.skin.vertices, m.skin.faces)
    assert vol.sum() == pytest.approx(share * 4 / 3 * np.pi * (100.0**3 - 85.0**3), rel=0.02)


def test_wedge_orientation_and_flags():
    # a unit wedge in VTK order: first triangle's normal points toward the second
    x = np.array([[0, 0, 1], [0, 1, 1], [1, 0, 1], [0, 0, 0], [0, 1, 0], [1, 0, 0]], float)
    good = np.arange(6)[None]
    q = T.prism_quality(x, good)
    assert q["volume"][0] == pytest.approx(0.5)
    assert not q["inverted"][0] and not q["overlapping"][0] and not q["degenerate"][0]
    bad = good[:, [0, 2, 1, 3, 5, 4]]
    assert T.prism_quality(x, bad)["inverted"][0]
    flat = x.copy()
    flat[3:, 2] = 1.0 - 1e-6
    assert T.prism_quality(flat, good)["degenerate"][0]
    folded = x.copy()
    folded[5] = [-3.0, 0.0, 0.6]  # inner corner swings past the opposite side
    q = T.prism_quality(folded, good)
    assert q["overlapping"][0] or q["inverted"][0]


def test_shear_and_more_layers(spheres):
    lm = _landmarks()
    m = T.build_tissue(spheres, landmarks=lm, region="whole-head", shear=True)
    v, e = m.n_region, unique_edges(m.region_faces).shape[0]
    assert m.springs.shape[0] == 2 * e + 2 * v + 2 * e - m.info["lip_split_springs"]
    assert (m.spring_kind == T.SPRING_SHEAR).sum() == 2 * e
    # shear springs are unique and connect consecutive node layers
    key = np.sort(m.springs, axis=1)
    assert np.unique(key, axis=0).shape[0] == key.shape[0]
    sh = m.springs[m.spring_kind == T.SPRING_SHEAR]
    assert np.all(m.node_layer[sh[:, 1]] - m.node_layer[sh[:, 0]] == 1)
    m4 = T.build_tissue(spheres, landmarks=lm, region="whole-head", layers=4)
    assert [l.name for l in m4.layers] == ["dermis", "fat", "muscle"]
    assert m4.nodes.shape[0] == 4 * m4.n_region
    assert m4.springs.shape[0] == 3 * e + 3 * v
    # dermis is 1.5 mm deep along every ray, fat 40 % of the thickness
    r = np.arange(m4.n_region)
    d1 = np.linalg.norm(m4.nodes[r + m4.n_region] - m4.nodes[r], axis=1)
    d2 = np.linalg.norm(m4.nodes[r + 2 * m4.n_region] - m4.nodes[r + m4.n_region], axis=1)
    assert np.allclose(d1, 1.5) and np.allclose(d2, 0.4 * m4.thickness)
    assert m4.info["prisms_inverted"] == 0
    # spring layers: each tissue layer has springs, materials per spring follow the layer
    mats = m4.spring_material_arrays()
    assert np.allclose(mats["alpha"][m4.spring_layer == 0], T.DERMIS.alpha)
    assert np.allclose(mats["alpha"][m4.spring_layer == 1], T.FAT.alpha)


def test_layer_fractions_rules():
    layers = (T.Layer("a", T.DERMIS, thickness_mm=2.0), T.Layer("b", T.FAT, fraction=0.5), T.Layer("c", T.MUSCLE))
    f = T.layer_fractions(np.array([10.0, 2.0]), layers)
    assert np.allclose(f[0], [0.0, 0.2, 0.7, 1.0])
    # thin ray: fixed layers scaled so the remainder layer keeps 10 %
    assert f[1, -2] == pytest.approx(0.9) and f[1, 1] < f[1, 2]
    assert np.all(np.diff(f, axis=1) > 0)
    with pytest.raises(ModelError):
        T.as_layers((T.Layer("a", T.FAT), T.Layer("a", T.FAT)), None)
    with pytest.raises(ModelError):
        T.as_layers((T.Layer("a", T.FAT, fraction=1.5),), None)


def test_override_centre_changes_rays(spheres):
    lm = _landmarks()
    base = T.build_tissue(spheres, landmarks=lm, region="whole-head")
    c = np.array([0.0, 10.0, 20.0])
    m = T.build_tissue(spheres, landmarks=lm, region="whole-head", upper_centre=c)
    assert m.landmarks.source["upper_centre"] == "user"
    assert np.array_equal(m.landmarks.upper_centre, c)
    p = m.nodes[: m.n_region]
    up = p[:, 2] > m.landmarks.lip_z
    want = (c - p[up]) / np.linalg.norm(c - p[up], axis=1, keepdims=True)
    assert np.allclose(m.ray_dir[up], want, atol=1e-12)
    # lower rays are unchanged, upper rays moved
    assert np.array_equal(base.region_vertices, m.region_vertices)
    assert np.allclose(m.ray_dir[~up], base.ray_dir[~up])
    assert np.abs(m.ray_dir[up] - base.ray_dir[up]).max() > 0.05
    # hits lie on the bone sphere and on the new rays
    hit = m.hit & up
    att = m.nodes[m.bone_nodes][hit]
    assert np.allclose(np.linalg.norm(att, axis=1), 85.0, atol=0.2)
    assert np.allclose(att, p[hit] + m.ray_dir[hit] * m.thickness[hit, None])


def test_miss_gets_average_thickness():
    # bone sphere, offset upward so thickness varies, with its bottom cap cut away:
    # rays of low skin vertices reach the centre without meeting bone
    full = _sphere(80.0, 5, centre=(0.0, 0.0, 5.0))
    keep = full.vertices[full.faces].mean(axis=1)[:, 2] > -40.0
    bone = Mesh(full.vertices, full.faces[keep])
    surf = Surfaces(_sphere(100.0, 4), bone, _pieces(bone))
    lm = _landmarks(centre=(0.0, 0.0, 5.0), lip_z=5.0)
    m = T.build_tissue(surf, landmarks=lm, region="whole-head", fill="average", retry=False, bone_margin=None)  # the paper's
    miss = ~m.hit
    assert miss.sum() > 50 and m.info["rejected"]["miss"] == miss.sum() == m.info["fills"]
    avg = m.thickness[m.hit].mean()
    assert np.allclose(m.thickness[miss], avg)
    assert m.info["fill_thickness_mm"] == pytest.approx(avg)
    assert np.all(m.attachment[miss] == PIECE_NONE) and np.all(m.bone_face[miss] == -1)
    assert np.all(m.attachment[m.hit] != PIECE_NONE)
    # the filled node lies on its own ray, at that depth
    p = m.nodes[: m.n_region]
    assert np.allclose(m.nodes[m.bone_nodes][miss], p[miss] + m.ray_dir[miss] * avg)
    # local fill: the mean of accepted hits within the radius (here near the cut rim)
    ml = T.build_tissue(surf, landmarks=lm, region="whole-head", fill="local", fill_radius=25.0, retry=False,
                        bone_margin=None)
    assert np.array_equal(ml.hit, m.hit)
    dist = np.linalg.norm(p[miss][:, None, :] - p[m.hit][None, :, :], axis=2)
    near = dist <= 25.0
    cnt = near.sum(axis=1)
    want = np.where(cnt > 0, (near * m.thickness[m.hit][None, :]).sum(axis=1) / np.maximum(cnt, 1), avg)
    assert np.allclose(ml.thickness[miss], want)
    assert (cnt > 0).sum() > 10 and abs(np.median(want[cnt > 0]) - avg) > 0.5


def test_retries_attach_to_real_bone_and_the_region_keeps_a_margin():
    """The cut-away bone cap of test_miss_gets_average_thickness: rays that miss choose
    another direction (inward normal, nearest bone vertex, ...); every accepted hit lies
    on the bone sphere, no prism inverts, and skin farther than the margin from any
    vertex with bone is dropped from the region."""
    full = _sphere(80.0, 5, centre=(0.0, 0.0, 5.0))
    keep = full.vertices[full.faces].mean(axis=1)[:, 2] > -40.0
    bone = Mesh(full.vertices, full.faces[keep])
    surf = Surfaces(_sphere(100.0, 4), bone, _pieces(bone))
    lm = _landmarks(centre=(0.0, 0.0, 5.0), lip_z=5.0)
    paper = T.build_tissue(surf, landmarks=lm, region="whole-head", fill="average", retry=False, bone_margin=None)
    m = T.build_tissue(surf, landmarks=lm, region="whole-head", bone_margin=None)
    kept = m.info["retried_hits"]["kept"]
    moved = m.info["retried_hits"]["from_first_pass_hits"]
    assert kept["nearest"] > 0
    assert m.info["hits"] == paper.info["hits"] + kept["normal"] + kept["nearest"] - moved["retry"] - moved["fill"]
    # no prism inverts; the tangles no single ray's choice undoes cost a few triangles
    # (measured 26 of 4000 here, the first pass alone none)
    assert m.info["prisms_inverted"] == 0
    assert m.info["triangles_dropped_inverted"] <= paper.info["triangles_dropped_inverted"] + 0.01 * paper.region_faces.shape[0]
    att = m.nodes[m.bone_nodes][m.hit]
    assert np.allclose(np.linalg.norm(att - np.array([0.0, 0.0, 5.0]), axis=1), 80.0, atol=0.3)  # on the bone
    p = m.nodes[: m.n_region]
    assert np.allclose(att, p[m.hit] + m.ray_dir[m.hit] * m.thickness[m.hit, None])  # on its own ray
    assert m.info["attachment_share"]["overall"] == pytest.approx(m.hit.mean())
    # the margin: vertices without bone are kept only within 10 mm of one with bone
    lim = T.build_tissue(surf, landmarks=lm, region="whole-head", bone_margin=10.0)
    q = lim.nodes[: lim.n_region]
    assert lim.info["dropped_no_bone"] > 0 and lim.n_region < m.n_region
    far = np.linalg.norm(q[~lim.hit][:, None, :] - q[lim.hit][None, :, :], axis=2).min(axis=1)
    assert far.max() <= 10.0 + 1e-9
    assert lim.hit.mean() > m.hit.mean()


def test_rejections_backface_and_thickness():
    # a 5 mm bone shell (outer surface out, inner surface facing the centre) with a hole in
    # the outer surface at the front: rays through it meet the inner surface from inside
    outer = _sphere(85.0, 5)
    inner = _sphere(80.0, 5)
    front = outer.vertices[outer.faces].mean(axis=1)[:, 1] < -75.0
    of = outer.faces[~front]
    bone = Mesh(np.vstack([outer.vertices, inner.vertices]), np.vstack([of, inner.faces[:, ::-1] + outer.n_vertices]))
    surf = Surfaces(_sphere(100.0, 4), bone, _pieces(bone))
    m = T.build_tissue(surf, landmarks=_landmarks(), region="whole-head", retry=False, bone_margin=None)  # first pass
    p = m.nodes[: m.n_region]
    assert m.info["rejected"]["backface"] > 10
    assert not m.hit[p[:, 1] < -95.0].any()
    # thickness bound: an offset bone makes thickness vary from 10 to 20 mm
    bone2 = _sphere(85.0, 5, centre=(0.0, 0.0, 5.0))
    surf2 = Surfaces(_sphere(100.0, 4), bone2, _pieces(bone2))
    lm = _landmarks(centre=(0.0, 0.0, 5.0), lip_z=5.0)
    ref = T.build_tissue(surf2, landmarks=lm, region="whole-head", retry=False)
    m2 = T.build_tissue(surf2, landmarks=lm, region="whole-head", max_thickness=15.0, retry=False, bone_margin=None)
    assert m2.info["rejected"]["too_thick"] == int((ref.thickness > 15.0).sum()) > 0
    assert np.all(m2.thickness[m2.hit] <= 15.0)
    s = m2.info["thickness_hits_mm"]
    assert s["min"] <= s["median"] <= s["max"] <= 15.0


def test_errors(spheres):
    empty = Surfaces(spheres.skin, Mesh(np.zeros((0, 3)), np.zeros((0, 3))), np.zeros(0, np.uint8))
    with pytest.raises(ModelError, match="no bone"):
        T.build_tissue(empty, landmarks=_landmarks())
    with pytest.raises(ModelError, match="outside the bone"):
        T.build_tissue(spheres, landmarks=_landmarks(), upper_centre=(0.0, 0.0, 300.0))
    with pytest.raises(ModelError, match="outside the face"):
        T.build_tissue(spheres, landmarks=_landmarks(), lip_z=120.0)
    lm = _landmarks()
    lm.brow_z, lm.chin_z = -150.0, -120.0  # a face region below the bone
    with pytest.raises(ModelError, match="no skin triangles"):
        T.build_tissue(spheres, landmarks=lm, region="face")
    with pytest.raises(ModelError, match="unknown region"):
        T.build_tissue(spheres, landmarks=lm, region="ears")
    with pytest.raises(ModelError, match="fill"):
        T.build_tissue(spheres, landmarks=lm, fill="nearest")
    for e in (ModelError("x"),):
        assert "\n" not in str(e)


def test_save_load_round_trip(sphere_model, tmp_path):
    m = sphere_model
    out = T.save_model(m, tmp_path / "model")
    assert (out / "model.vtu").exists() and (out / "model.npz").exists()
    r = T.load_model(out)
    for name in T.MODEL_ARRAYS + ("ray_dir",):
        a, b = getattr(m, name), getattr(r, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert np.array_equal(r.skin.vertices, m.skin.vertices) and np.array_equal(r.bone.faces, m.bone.faces)
    assert r.layers == m.layers
    assert r.info == json.loads(json.dumps(m.info))
    assert r.landmarks.to_dict() == m.landmarks.to_dict()
    # the VTU: wedges with layer/piece cell data and node data
    import pyvista as pv
    import vtk

    g = pv.read(out / "model.vtu")
    assert g.n_cells == m.prisms.shape[0] and g.n_points == m.nodes.shape[0]
    assert set(np.unique(g.celltypes)) == {vtk.VTK_WEDGE}
    assert np.array_equal(g.cell_data["layer"], m.prism_layer)
    assert np.array_equal(g.point_data["node_layer"], m.node_layer)
    assert set(np.unique(g.cell_data["piece"])) <= {PIECE_SKULL, PIECE_MANDIBLE}
    assert np.all(g.compute_cell_sizes().cell_data["Volume"] > 0)
    with pytest.raises(ModelError):
        T.load_model(tmp_path / "nowhere")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "model.npz").write_text("not a model")
    with pytest.raises(ModelError, match="not a craniosim model"):
        T.load_model(tmp_path / "junk")


def test_save_model_is_atomic(sphere_model, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")

    from craniosim.tissue import model as tissue_model

    monkeypatch.setattr(tissue_model, "jsonable", boom)
    with pytest.raises(RuntimeError):
        T.save_model(sphere_model, tmp_path / "m")
    assert not (tmp_path / "m").exists()
    assert list(tmp_path.iterdir()) == []


def test_materials_files(sphere_model, tmp_path):
    m = sphere_model
    soft = T.Material(alpha=0.1, beta=1.0, d_max=0.5, s_max=0.6, c_max=0.5, youngs_kpa=3.0, poisson=0.49)
    path = T.write_materials({"deep": soft, "superficial": T.DERMIS}, tmp_path / "mat.json")
    back = T.read_materials(path)
    assert back == {"deep": soft, "superficial": T.DERMIS}
    m2 = m.with_materials(back)
    assert m2.materials["deep"] == soft and m.materials["deep"] == T.DEEP
    arr = m2.spring_material_arrays()
    assert np.allclose(arr["alpha"][m2.spring_layer == 1], 0.1)
    assert m2.nodes is m.nodes
    with pytest.raises(ModelError, match="unknown layers"):
        m.with_materials({"bone": soft})
    (tmp_path / "bad.json").write_text('{"layers": {"deep": {"alpha": 0.2, "stiffness": 3}}}')
    with pytest.raises(ModelError, match="layers.deep: unknown key .stiffness."):
        T.read_materials(tmp_path / "bad.json")
    (tmp_path / "bad2.json").write_text("{not json")
    with pytest.raises(ModelError, match="not a JSON"):
        T.read_materials(tmp_path / "bad2.json")
    # a partial file keeps the defaults for missing keys
    (tmp_path / "part.json").write_text('{"layers": {"deep": {"alpha": 0.25}}}')
    assert T.read_materials(tmp_path / "part.json")["deep"] == T.Material(alpha=0.25)


# ---------------------------------------------------------------------------------------
# the phantom (ground truth) and the real CTs, through the whole pipeline


def _check_model(m: T.TissueModel) -> None:
    """Invariants every default model satisfies."""
    v = m.n_region
    e = unique_edges(m.region_faces).shape[0]
    cut = m.info["lip_split_springs"]
    assert m.nodes.shape == (3 * v, 3) and m.springs.shape == (2 * e + 2 * v - cut, 2)
    assert m.info["nodes"] == 3 * v and m.info["springs"] == 2 * e + 2 * v - cut
    assert m.info["region_vertices"] == v and m.info["region_triangles"] == m.region_faces.shape[0]
    q = T.prism_quality(m.nodes, m.prisms)
    assert not q["inverted"].any() and m.info["prisms_inverted"] == 0
    assert m.info["prisms_overlapping"] == int(q["overlapping"].sum())
    assert m.info["hits"] + m.info["fills"] == v == m.hit.size
    kept = m.info["retried_hits"]["kept"]  # a first-pass rejection is retried, else filled
    moved = m.info["retried_hits"]["from_first_pass_hits"]  # (a first-pass hit may take another direction)
    assert sum(m.info["rejected"].values()) == m.info["fills"] - moved["fill"] + kept["normal"] + kept["nearest"] - moved["retry"]
    assert np.all((m.attachment == PIECE_NONE) == ~m.hit) and np.all((m.bone_face < 0) == ~m.hit)
    assert np.array_equal(m.attachment[m.hit], m.bone_piece[m.bone_face[m.hit]])
    assert {PIECE_SKULL, PIECE_MANDIBLE} <= set(np.unique(m.attachment).tolist())
    assert np.all(m.thickness[m.hit] <= 40.0) and np.all(m.thickness > 0)
    s = m.info["thickness_hits_mm"]
    assert 0 < s["min"] <= s["median"] <= s["max"] <= 40.0
    for key in ("segment", "surfaces", "tissue", "rays", "total"):
        assert m.info["timing_s"][key] >= 0
    # every region vertex above the lip casts toward the upper centre
    p = m.nodes[:v]
    up = p[:, 2] > m.landmarks.lip_z
    want = np.where(up[:, None], m.landmarks.upper_centre, m.landmarks.lower_centre) - p
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    # rays on bone point to their centre, except the accepted retries (which point into
    # the tissue); a fill runs toward its centre or along the smoothed inward normal
    same = np.isclose(np.einsum("ij,ij->i", m.ray_dir, want), 1.0)
    kept = m.info.get("retried_hits", {}).get("kept", {"normal": 0, "nearest": 0})
    assert (~same & m.hit).sum() == kept["normal"] + kept["nearest"]
    assert np.all(np.einsum("ij,ij->i", m.ray_dir, want) > 0.0)
    regions = T.face_regions(m)
    for name in ("lips", "chin", "cheeks", "nose", "forehead"):
        assert regions[name].shape == (v,) and regions[name].sum() > 0, name


def test_phantom_thickness_matches_ground_truth(phantom_model, phantom):
    m = phantom_model
    _check_model(m)
    p = m.nodes[: m.n_region]
    truth = phantom.tissue_thickness(p[m.hit], m.ray_dir[m.hit])
    assert np.isfinite(truth).mean() > 0.99
    err = np.abs(m.thickness[m.hit] - truth)
    assert np.nanmedian(err) <= float(phantom.volume.spacing.max())
    assert m.info["hit_fraction"] > 0.75
    assert abs(m.landmarks.lip_z - phantom.lip_z) <= 1.5


def _default_nose(model):
    """The nose rule's skeleton the default build gave ``model`` (None with the rule off):
    a rebuild that changes one option passes it, so that it differs from the model in
    that option only."""
    from craniosim.pipeline import TissueOptions, nasal_skeleton

    return nasal_skeleton(model.cephalometry, TissueOptions().nose_rule)


def test_phantom_patient_layers(phantom_model, phantom):
    """The layer boundaries from the CT; the rebuild differs from the default model only
    in ``patient_layers`` (it is given the default build's nose rule too)."""
    m = phantom_model
    surf = Surfaces(m.skin, m.bone, m.bone_piece)
    nose = _default_nose(m)
    mp = T.build_tissue(surf, volume=phantom.volume, patient_layers=True, landmarks=m.landmarks, nose=nose)
    assert mp.info["patient_layers"] and mp.info["prisms_inverted"] == 0
    assert np.array_equal(mp.thickness, m.thickness)
    v = mp.n_region
    p = mp.nodes[:v]
    truth = phantom.layer_thickness(p, mp.ray_dir)
    depth = np.linalg.norm(mp.nodes[v : 2 * v] - p, axis=1)  # the inner node: fat / muscle
    ok = mp.hit & np.all(np.isfinite(truth), axis=1)
    err = np.abs(depth[ok] - (truth[ok, 0] + truth[ok, 1]))
    assert mp.info["patient_layers_found"] > 0.8 * v
    assert np.median(err) <= float(phantom.volume.spacing.max())
    # the default (fraction) layers are far off the phantom's anatomy by comparison
    d0 = np.linalg.norm(m.nodes[v : 2 * v] - p, axis=1)
    assert np.median(np.abs(d0[ok] - (truth[ok, 0] + truth[ok, 1]))) > 2 * np.median(err)
    # four node layers: dermis | fat | muscle boundaries from the CT
    m4 = T.build_tissue(surf, volume=phantom.volume, patient_layers=True, layers=4, landmarks=m.landmarks, nose=nose)
    d2 = np.linalg.norm(m4.nodes[2 * v : 3 * v] - p, axis=1)
    assert np.median(np.abs(d2[ok] - (truth[ok, 0] + truth[ok, 1]))) <= 1.0
    with pytest.raises(ModelError, match="needs the CT"):
        T.build_tissue(surf, patient_layers=True)
    with pytest.raises(ModelError, match="patient_layers needs 2"):
        T.build_tissue(surf, volume=phantom.volume, patient_layers=True, layers=5)


def test_phantom_model_files(phantom_model, tmp_path):
    out = T.save_model(phantom_model, tmp_path / "m")
    r = T.load_model(out)
    assert all(np.array_equal(getattr(r, k), getattr(phantom_model, k)) for k in T.MODEL_ARRAYS)
    assert r.info == json.loads(json.dumps(phantom_model.info))
    _check_model(r)


@pytest.mark.parametrize("which", ["vhf", "headsq"])
def test_build_real_volumes(which, request):
    m = request.getfixturevalue(f"{which}_model")
    _check_model(m)
    assert m.info["hit_fraction"] > 0.5
    assert m.n_region > 500
    # the lip level lies between the chin and the nose
    lm = m.landmarks
    assert lm.chin_z + 10 < lm.lip_z < lm.nose_z - 10


def test_given_landmarks_are_validated(spheres):
    lm = _landmarks()
    lm.lower_centre = np.array([0.0, 0.0, -200.0])
    with pytest.raises(ModelError, match="lower centre .* outside the bone"):
        T.build_tissue(spheres, landmarks=lm)
    lm = _landmarks(lip_z=95.0)
    with pytest.raises(ModelError, match="outside the face"):
        T.build_tissue(spheres, landmarks=lm)


def test_build_model_errors_and_timing():
    from craniosim.phantom import make_phantom

    vol = make_phantom(spacing=2.0).volume
    with pytest.raises(ModelError, match="no bone surface"):
        build_model(vol, bone_hu=2500.0)  # above even the teeth
    m = build_model(vol, region="lower-face", fill="local", shear=True, skin_faces=6000, bone_faces=8000)
    assert m.info["region"] == "lower-face" and m.info["fill"] == "local" and m.info["shear"]
    assert m.info["prisms_inverted"] == 0
    assert m.info["timing_s"]["total"] >= m.info["timing_s"]["segment"] + m.info["timing_s"]["surfaces"]
    assert m.info["skin_triangles"] <= 6000 and m.info["bone_triangles"] <= 8000
    assert m.landmarks.lip_z > m.nodes[: m.n_region, 2].min()
    assert m.nodes[: m.n_region, 2].max() < m.landmarks.nose_z


def test_model_summary(sphere_model):
    s = T.model_summary(sphere_model)
    json.dumps(s)
    assert s["nodes"] == sphere_model.nodes.shape[0] and s["prisms_inverted"] == 0
    assert s["landmarks"]["source"]["lip_z"] == "user"
    assert [l["name"] for l in s["layers"]] == ["superficial", "deep"]
    assert set(s["rejected"]) == {"miss", "backface", "too_thick", "too_thin"}


def test_lip_split_cuts_only_springs_across_the_mouth(phantom_model):
    """The default model cuts the edge springs across the mouth slit; without the cut the
    count is exactly the paper's 2E + 2V (the build without the cut is given the default
    build's nose rule, so that it differs from the model in the cut only)."""
    m = phantom_model
    lm = m.landmarks
    cut = m.info["lip_split_springs"]
    assert cut > 0
    p = m.nodes[: m.n_region]
    v = m.n_region
    mouth = T.Mouth.from_dict(m.info["mouth"])
    assert mouth.found
    # no remaining edge spring crosses the lip level inside the mouth
    mask = T.lip_split(p, m.springs, m.spring_kind, lm, v, mouth=mouth)
    assert not mask.any()
    # every cut spring joins a vertex above the lip level to one below, the skin edge
    # crossing the lip level between the commissures (one cut per tissue layer's edge)
    e = unique_edges(m.region_faces)
    a, b = p[e[:, 0]], p[e[:, 1]]
    crossing = (a[:, 2] > lm.lip_z) != (b[:, 2] > lm.lip_z)
    t = (lm.lip_z - a[:, 2]) / np.where(crossing, b[:, 2] - a[:, 2], 1.0)
    xc = a[:, 0] + t * (b[:, 0] - a[:, 0])
    between = crossing & (xc >= mouth.right[0]) & (xc <= mouth.left[0])
    assert cut == (m.n_node_layers - 1) * int(between.sum())
    from craniosim.surface import Surfaces

    whole = T.build_tissue(Surfaces(m.skin, m.bone, m.bone_piece), landmarks=lm, split_lips=False, nose=_default_nose(m))
    assert whole.info["lip_split_springs"] == 0
    assert whole.springs.shape[0] == 2 * e.shape[0] + 2 * v
    assert whole.springs.shape[0] - m.springs.shape[0] == cut


def test_vhf_attachments_are_real_bone(vhf_model):
    """vhf_head_ct.nrrd: the issue's goal, at least 90 % of the face's bottom nodes on
    bone found in the CT, is met (measured 0.968; the first pass alone 0.65 of the
    region it casts; before the per-ray choice of directions 0.730), with the region
    kept (measured 1120 of the 1149 vertices cast: the chin, lips and cheeks keep their
    tissue; the 5 mm free margin drops 28) and the share reported per facial region
    (measured: lips 0.96, chin 1.00, nose 1.00, cheeks 0.96, forehead 0.99)."""
    m = vhf_model
    i = m.info
    share = i["attachment_share"]
    assert set(share) >= {"overall", "lips", "chin", "cheeks", "nose", "forehead"}
    assert share["overall"] == pytest.approx(m.hit.mean())
    paper = T.build_tissue(Surfaces(m.skin, m.bone, m.bone_piece), landmarks=m.landmarks, retry=False, bone_margin=None)
    assert share["overall"] >= paper.info["attachment_share"]["overall"] + 0.2
    assert share["overall"] >= 0.90 and share["chin"] > 0.95 and share["lips"] > 0.9 and share["cheeks"] > 0.9
    # the region is not shrunk to reach the share: at most 5 % of the cast vertices dropped for want of bone
    assert i["dropped_no_bone"] <= 0.05 * i["region_vertices_cast"]
    assert m.n_region >= 0.9 * paper.n_region
    # the soft landmarks the validation measures stand on the modelled skin, on bone
    from scipy.spatial import cKDTree

    skin = m.nodes[: m.n_region]
    for name in ("soft_pogonion", "soft_b", "labrale_superius", "labrale_inferius", "subnasale", "stomion_superius"):
        d, k = cKDTree(skin).query(np.asarray(m.cephalometry[name], dtype=float))
        assert d < 5.0 and m.hit[k], name
    # the tangles no single ray's choice undoes cost skin triangles: measured 69 of about
    # 2 050 against 29 for the first pass alone; none of the prisms left inverts
    assert i["triangles_dropped_inverted"] <= paper.info["triangles_dropped_inverted"] + 0.025 * m.region_faces.shape[0]
    assert i["prisms_inverted"] == 0
    # every attached bottom node lies on the bone face its ray hit
    hit = np.flatnonzero(m.hit)
    tri = m.bone.vertices[m.bone.faces[m.bone_face[hit]]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    off = np.einsum("ij,ij->i", m.nodes[m.bone_nodes][hit] - tri[:, 0], n)
    assert np.abs(off).max() < 1e-3


def test_materials_file_carries_what_it_measured(tmp_path):
    """A materials file may carry a "measured" block (what the materials achieve); reading
    ignores it, and the shipped FEM-calibrated file has one."""
    from pathlib import Path

    from craniosim.tissue import Material, read_materials, write_materials

    path = write_materials({"deep": Material(alpha=0.4)}, tmp_path / "m.json", measured={"train_mm": 0.8})
    assert json.loads(path.read_text())["measured"] == {"train_mm": 0.8}
    assert read_materials(path) == {"deep": Material(alpha=0.4)}
    shipped = Path(__file__).resolve().parents[1] / "examples" / "materials" / "fem_calibrated.json"
    doc = json.loads(shipped.read_text())
    err = doc["measured"]["mean_skin_error_vs_fem_mm"]
    assert err["these_materials"]["test"] < err["default_materials"]["test"]
    assert set(read_materials(shipped)) == {"superficial", "deep"}


def test_phantom_mouth_is_found_at_its_commissures(phantom_model, caplog, tmp_path):
    """The phantom's mouth slit (air at the lip level within SLIT_HALF_WIDTH_MM of the
    midline) is found from its CT: commissures within 1.5 mm of the truth, at the lip
    level, the slit's depth the phantom's (lips' front to ``slit_y``, 6-9 mm); without a
    CT the fixed box, with a warning, and it cuts what the old box cut."""
    from craniosim.phantom import LIP_Z, SLIT_HALF_WIDTH_MM

    m = phantom_model
    mouth = T.Mouth.from_dict(m.info["mouth"])
    assert mouth.found and mouth.source == "ct"
    assert abs(mouth.right[0] - (-SLIT_HALF_WIDTH_MM)) <= 1.5 and abs(mouth.left[0] - SLIT_HALF_WIDTH_MM) <= 1.5
    assert abs(mouth.right[2] - LIP_Z) <= 1.0 and abs(mouth.left[2] - LIP_Z) <= 1.0
    assert 6.0 <= mouth.depth <= 9.0
    s = T.model_summary(m)["mouth"]
    assert s["found"] and abs(s["width_mm"] - 2 * SLIT_HALF_WIDTH_MM) <= 3.0
    with caplog.at_level("WARNING", logger="craniosim"):
        box = T.find_mouth(m.landmarks, None)
    assert not box.found and "no CT" in box.reason and "fixed box" in caplog.text
    p, v = m.nodes[: m.n_region], m.n_region
    e = unique_edges(m.region_faces)
    k = np.zeros(e.shape[0], np.int8)
    old = T.lip_split(p, e, k, m.landmarks, v)
    assert np.array_equal(T.lip_split(p, e, k, m.landmarks, v, mouth=box), old) and old.any()
    assert T.Mouth.from_dict(None).found is False  # a model file from before the mouth: the box
    back = T.load_model(T.save_model(m, tmp_path / "model"))  # the slit travels with the model file
    assert back.info["mouth"] == m.info["mouth"]


def test_vhf_mouth_reaches_the_corners(vhf_model):
    """On vhf_head_ct.nrrd (closed lips) the lip crease is found and runs to commissures
    28 and 38 mm either side of the mandible's midline (the nose is centred 5 mm to the
    left of it): beyond the old box's 22 mm, so more springs are cut than by the box."""
    m = vhf_model
    lm = m.landmarks
    mouth = T.Mouth.from_dict(m.info["mouth"])
    assert mouth.found
    assert 24.0 <= lm.midline_x - mouth.right[0] <= 34.0 and 32.0 <= mouth.left[0] - lm.midline_x <= 44.0
    assert np.all(np.abs(mouth.z - lm.lip_z) <= 8.0) and 0.5 <= mouth.depth <= 5.0
    p, v = m.nodes[: m.n_region], m.n_region
    e = unique_edges(m.region_faces)
    k = np.zeros(e.shape[0], np.int8)
    assert T.lip_split(p, e, k, lm, v, mouth=mouth).sum() > T.lip_split(p, e, k, lm, v).sum()


def test_a_column_without_bone_takes_the_depth_of_the_bone_beside_it(phantom_model, vhf_model):
    """Rays that found no bone end, by default (``fill="local"``), at the mean depth of the
    bone found within 15 mm on the skin: on both models every such column outside the nose
    with found columns in that reach lies within their depths (the paper's mean depth of
    every hit would leave 21 of vhf's 36 and 24 of the phantom's 50 outside them: on vhf
    fill points 23.4 mm deep beside bone 32-39 mm deep at the jaw's sides). The nose's keep
    the mean of all hits (the nasal cavity lies beneath them: no bone by anatomy)."""
    from scipy.spatial import cKDTree

    from craniosim.landmarks import region_masks

    for m in (phantom_model, vhf_model):
        assert m.info["fill"] == "local"
        v, nl = m.n_region, m.n_node_layers
        skin = m.nodes[:v]
        depth = np.linalg.norm(m.nodes[(nl - 1) * v + np.arange(v)] - skin, axis=1)
        found = np.asarray(m.attachment) != PIECE_NONE
        nose = region_masks(skin, m.landmarks)["nose"]
        tree = cKDTree(skin[found])
        inside = outside_mean = checked = 0
        for r in np.flatnonzero(~found & ~nose):
            near = tree.query_ball_point(skin[r], 15.0)
            if not near:
                continue
            lo, hi = depth[found][near].min(), depth[found][near].max()
            checked += 1
            inside += lo - 1e-6 <= depth[r] <= hi + 1e-6
            outside_mean += not lo <= depth[found].mean() <= hi
        assert checked >= 30 and inside == checked
        assert outside_mean >= 20  # the test tells the rules apart
        nose_fill = depth[~found & nose]
        if nose_fill.size:  # the phantom's 4
            assert np.ptp(nose_fill) < 1e-9 and abs(nose_fill[0] - depth[found].mean()) < 0.1
