"""Surfaces: contouring in the patient frame, decimation, smoothing, repair, quality,
mesh files; the phantom's surfaces against its analytic geometry; the real CTs."""

from __future__ import annotations

import numpy as np
import pytest

from craniosim.errors import CraniosimError, InputError
from craniosim.segment import PIECE_MANDIBLE, PIECE_SKULL, segment
from craniosim.surface import (
    Mesh,
    contour,
    decimate,
    extract_surfaces,
    face_components,
    fill_holes,
    from_pyvista,
    largest_component,
    mesh_quality,
    read_mesh,
    repair,
    save_mesh,
    smooth,
    submesh,
    to_pyvista,
    vertex_normals,
)
from craniosim.volume import Volume


def _ball(shape=(40, 50, 60), centre=(20, 25, 30), radius=12.0) -> np.ndarray:
    k, j, i = np.indices(shape)
    return (i - centre[2]) ** 2 + (j - centre[1]) ** 2 + (k - centre[0]) ** 2 < radius**2


def _rotation(axis, angle_deg) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(angle_deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


DIRECTIONS = {
    "identity": np.eye(3),
    "flip_i": np.diag([-1.0, 1.0, 1.0]),  # left-handed: winding must be reversed
    "swap_ij": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # left-handed
    "oblique": _rotation([1, 2, 3], 25.0),
    "oblique_flip_k": _rotation([1, -1, 0.5], 40.0) @ np.diag([1.0, 1.0, -1.0]),
}


def _tetra() -> Mesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return Mesh(v, f)


# --------------------------------------------------------------------------- contour


@pytest.mark.parametrize("name", sorted(DIRECTIONS))
def test_contour_lps_position_and_outward_normals(name):
    direction = DIRECTIONS[name]
    spacing = np.array([0.8, 1.1, 1.5])
    origin = np.array([-40.0, 12.0, 100.0])
    mask = _ball()
    vol = Volume(np.zeros(mask.shape, np.float32), spacing, origin, direction)
    mesh = contour(mask, vol)
    q = mesh_quality(mesh)
    assert q["closed"] and q["components"] == 1
    # the sphere's centre voxel (i, j, k) = (30, 25, 20) in LPS
    centre = origin + direction @ (spacing * np.array([30.0, 25.0, 20.0]))
    assert np.allclose(mesh.vertices.mean(axis=0), centre, atol=0.3)
    # in index space it is a sphere of radius 12 voxels
    ijk = vol.lps_to_index(mesh.vertices)
    r = np.linalg.norm(ijk - [30, 25, 20], axis=1)
    assert abs(r.mean() - 12.0) < 0.3
    # outward: every face normal points away from the centre, volume positive
    v = mesh.vertices[mesh.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert np.mean(np.einsum("ij,ij->i", n, v.mean(axis=1) - centre) > 0) > 0.999
    expected = 4 / 3 * np.pi * 12.0**3 * np.prod(spacing)
    assert q["volume_mm3"] == pytest.approx(expected, rel=0.03)
    vn = vertex_normals(mesh)
    assert np.allclose(np.linalg.norm(vn, axis=1), 1.0)
    assert np.mean(np.einsum("ij,ij->i", vn, mesh.vertices - centre) > 0) > 0.999


def test_contour_closes_at_the_volume_border_and_keeps_cavities_outward():
    mask = np.zeros((20, 20, 20), bool)
    mask[:, 5:15, 5:15] = True  # touches the first and last slice
    mask[8:12, 8:12, 8:12] = False  # an inner cavity: a second, inverted shell
    vol = Volume(np.zeros(mask.shape), [1, 1, 1], [0, 0, 0], np.eye(3))
    mesh = contour(mask, vol)
    q = mesh_quality(mesh)
    assert q["closed"] and q["components"] == 2
    # slab of 20 x 10 x 10 voxels (surface half a voxel out), minus the 4³ cavity
    assert q["volume_mm3"] == pytest.approx(20 * 100 - 64, rel=0.02)
    assert mesh.vertices[:, 2].min() == pytest.approx(-0.5, abs=1e-6)


def test_contour_float_level_and_errors():
    k, j, i = np.indices((30, 30, 30))
    field = np.sqrt((i - 15.0) ** 2 + (j - 15.0) ** 2 + (k - 15.0) ** 2)
    vol = Volume(np.zeros(field.shape), [2, 2, 2], [0, 0, 0], np.eye(3))
    mesh = contour(-field, vol, level=-8.0)  # inside = larger values
    r = np.linalg.norm(mesh.vertices - 30.0, axis=1)
    assert abs(r.mean() - 16.0) < 0.1  # 8 voxels of 2 mm
    assert contour(np.zeros((30, 30, 30), bool), vol).n_faces == 0
    with pytest.raises(InputError):
        contour(np.zeros((3, 3, 3), bool), vol)


def test_contour_box_offset_and_coarse_step():
    from craniosim.surface import contour_box

    mask = _ball((70, 70, 70), (35, 35, 35), 25.0)
    vol = Volume(np.zeros((100, 100, 100)), [0.5, 0.5, 0.5], [10, 20, 30], np.eye(3))
    fine = contour_box(mask, (5, 10, 15), vol)  # crop starts at voxel k=5, j=10, i=15
    centre = np.array([10 + 0.5 * 50, 20 + 0.5 * 45, 30 + 0.5 * 40])  # voxel (i, j, k) = (50, 45, 40)
    for mesh in (fine, contour_box(mask, (5, 10, 15), vol, step=2)):
        assert mesh_quality(mesh)["closed"]
        r = np.linalg.norm(mesh.vertices - centre, axis=1)
        assert abs(r.mean() - 12.5) < 0.15 and r.std() < 0.3
    coarse = contour_box(mask, (5, 10, 15), vol, step=2)
    assert coarse.n_faces < 0.35 * fine.n_faces


# --------------------------------------------------------------------------- mesh operations


@pytest.fixture(scope="module")
def sphere() -> Mesh:
    mask = _ball((70, 70, 70), (35, 35, 35), 30.0)
    return contour(mask, Volume(np.zeros(mask.shape), [1, 1, 1], [0, 0, 0], np.eye(3)))


@pytest.mark.parametrize("target", [500, 3000, 12000])
def test_decimate_hits_target(sphere, target):
    out = decimate(sphere, target)
    assert abs(out.n_faces - target) <= 0.03 * target
    q = mesh_quality(out)
    assert q["components"] == 1 and q["volume_mm3"] > 0
    r = np.linalg.norm(out.vertices - 35.0, axis=1)
    assert abs(r.mean() - 30.0) < 0.3
    assert decimate(sphere, None) is sphere and decimate(sphere, 0) is sphere
    assert decimate(sphere, 10**9) is sphere


def test_smooth_does_not_shrink(sphere):
    coarse = decimate(sphere, 4000)
    out = smooth(coarse, 30)
    assert out.n_faces == coarse.n_faces
    r0 = np.linalg.norm(coarse.vertices - 35.0, axis=1)
    r1 = np.linalg.norm(out.vertices - 35.0, axis=1)
    assert abs(r1.mean() - 30.0) < 0.1  # the radius stays (Laplacian smoothing shrinks)
    assert abs(r0.mean() - 30.0) < 0.2
    assert r1.std() < r0.std()  # the staircase is smoothed
    assert smooth(coarse, 0) is coarse


def test_largest_component_and_components():
    a = _ball((40, 80, 40), (20, 20, 20), 10.0)
    b = _ball((40, 80, 40), (20, 60, 20), 6.0)
    vol = Volume(np.zeros(a.shape), [1, 1, 1], [0, 0, 0], np.eye(3))
    mesh = contour(a | b, vol)
    n, labels = face_components(mesh)
    assert n == 2 and labels.shape == (mesh.n_faces,)
    big = largest_component(mesh)
    assert mesh_quality(big)["components"] == 1
    assert np.allclose(big.vertices.mean(axis=0), [20, 20, 20], atol=0.2)
    assert big.n_vertices == big.faces.max() + 1


def test_mesh_quality_counts():
    t = _tetra()
    q = mesh_quality(t)
    assert (q["vertices"], q["faces"], q["components"], q["boundary_edges"], q["non_manifold_edges"]) == (4, 4, 1, 0, 0)
    assert q["closed"] and q["euler"] == 2
    assert q["volume_mm3"] == pytest.approx(1 / 6)
    open_ = submesh(t, np.array([True, True, True, False]))
    q = mesh_quality(open_)
    assert q["boundary_edges"] == 3 and not q["closed"]
    fin = Mesh(np.vstack([t.vertices, [[1, 1, 1]]]), np.vstack([t.faces, [[1, 2, 4]]]))
    q = mesh_quality(fin)
    assert q["non_manifold_edges"] == 1 and q["boundary_edges"] == 2 and not q["closed"]
    assert mesh_quality(Mesh(np.zeros((0, 3)), np.zeros((0, 3))))["faces"] == 0


def test_fill_holes_and_repair(sphere):
    coarse = decimate(sphere, 2000)
    centre = coarse.vertices.mean(axis=0)
    cut = coarse.vertices[coarse.faces].mean(axis=1)[:, 2] < centre[2] + 25  # cap removed
    holed = submesh(coarse, cut)
    assert mesh_quality(holed)["boundary_edges"] > 0
    closed = fill_holes(holed)
    q = mesh_quality(closed)
    assert q["closed"] and q["volume_mm3"] > 0.97 * mesh_quality(coarse)["volume_mm3"]
    # a duplicated face and a fin make it non-manifold; repair restores a closed surface
    bad = Mesh(np.vstack([coarse.vertices, [centre + [0, 0, 40]]]),
               np.vstack([coarse.faces, coarse.faces[:1], [[coarse.faces[5, 0], coarse.faces[5, 1], coarse.n_vertices]]]))
    assert mesh_quality(bad)["non_manifold_edges"] > 0
    fixed = repair(bad)
    q = mesh_quality(fixed)
    assert q["closed"] and q["components"] == 1 and q["volume_mm3"] > 0


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj", ".vtp", ".vtk"])
def test_save_mesh_round_trip(sphere, tmp_path, suffix):
    mesh = decimate(sphere, 1000)
    mesh = Mesh(mesh.vertices + [-100.25, 20.5, 300.125], mesh.faces)
    thickness = np.linspace(0.0, 10.0, mesh.n_vertices)
    path = tmp_path / f"m{suffix}"
    save_mesh(mesh, path, point_data={"thickness": thickness})
    back = read_mesh(path)
    assert back.n_faces == mesh.n_faces
    tol = 1e-4 if suffix == ".stl" else 1e-6
    c0 = np.sort(mesh.vertices[mesh.faces].mean(axis=1).round(3), axis=0)
    c1 = np.sort(back.vertices[back.faces].mean(axis=1).round(3), axis=0)
    assert np.allclose(c0, c1, atol=1e-3 + tol)
    # orientation survives: same positive volume
    assert mesh_quality(back)["volume_mm3"] == pytest.approx(mesh_quality(mesh)["volume_mm3"], rel=1e-4)
    if suffix in (".vtp", ".vtk"):
        import pyvista as pv

        poly = pv.read(str(path))
        assert np.allclose(poly.point_data["thickness"], thickness)
    if suffix == ".ply":
        header = path.read_bytes()[:400].decode("ascii", "replace")
        assert "property float thickness" in header


def test_save_mesh_errors(sphere, tmp_path):
    with pytest.raises(CraniosimError):
        save_mesh(sphere, tmp_path / "m.xyz")
    with pytest.raises(InputError):
        save_mesh(sphere, tmp_path / "m.vtp", point_data={"bad": np.zeros(3)})
    with pytest.raises(InputError):
        read_mesh(tmp_path / "missing.ply")


def test_pyvista_round_trip(sphere):
    poly = to_pyvista(sphere, {"i": np.arange(sphere.n_vertices)})
    assert poly.n_cells == sphere.n_faces and poly.point_data["i"][-1] == sphere.n_vertices - 1
    back = from_pyvista(poly)
    assert np.array_equal(back.faces, sphere.faces) and np.allclose(back.vertices, sphere.vertices)


# --------------------------------------------------------------------------- phantom


@pytest.fixture(scope="module")
def fine_phantom_surfaces(phantom, phantom_seg):
    """Finer than the defaults (the session's phantom_surfaces), for the geometry checks."""
    return phantom, phantom_seg, extract_surfaces(phantom.volume, phantom_seg, skin_faces=40000, bone_faces=80000)


def _ray_distance(mesh: Mesh, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    loc, ray, _ = tm.ray.intersects_location(origins, directions, multiple_hits=False)
    out = np.full(origins.shape[0], np.nan)
    out[ray] = np.linalg.norm(loc - origins[ray], axis=1)
    return out


def test_phantom_skin_to_bone_matches_tissue_thickness(fine_phantom_surfaces):
    ph, _, surf = fine_phantom_surfaces
    skin = surf.skin
    normals = vertex_normals(skin)
    centre = skin.vertices.mean(axis=0)
    face = np.flatnonzero(skin.vertices[:, 1] < centre[1] - 30)[::9]  # anterior (face) vertices
    pts, rays = skin.vertices[face], -normals[face]
    truth = ph.tissue_thickness(pts, rays)
    measured = _ray_distance(surf.bone, pts, rays)
    ok = np.isfinite(truth) & np.isfinite(measured)
    assert ok.sum() > 0.9 * len(face) and len(face) > 300
    err = np.abs(measured[ok] - truth[ok])
    spacing = ph.volume.spacing.max()
    assert np.median(err) < 0.3 * spacing
    assert np.mean(err < spacing) > 0.85


def test_phantom_mandible_surface_near_mask(fine_phantom_surfaces):
    from scipy import ndimage as ndi

    ph, seg, surf = fine_phantom_surfaces
    mand = surf.piece(PIECE_MANDIBLE)
    assert mesh_quality(mand)["closed"]
    m = ph.mandible_mask
    k, j, i = np.nonzero(m)
    lo = np.array([k.min(), j.min(), i.min()]) - 10
    crop = m[lo[0] : k.max() + 11, lo[1] : j.max() + 11, lo[2] : i.max() + 11]
    # distance (voxels = mm) of each voxel to the mask boundary
    dist = np.where(crop, ndi.distance_transform_edt(crop), ndi.distance_transform_edt(~crop))
    ijk = np.rint(ph.volume.lps_to_index(mand.vertices)).astype(int)
    d = dist[ijk[:, 2] - lo[0], ijk[:, 1] - lo[1], ijk[:, 0] - lo[2]]
    assert np.percentile(d, 99) <= 1.5 and np.median(d) <= 1.0
    skull = surf.piece(PIECE_SKULL)
    ijk = np.rint(ph.volume.lps_to_index(skull.vertices)).astype(int)
    assert np.mean(m[ijk[:, 2], ijk[:, 1], ijk[:, 0]]) < 0.01  # skull is not on the mandible


def test_phantom_default_surfaces(tmp_path, phantom_surfaces):
    from craniosim.surface import save_surfaces, vertex_piece

    surf = phantom_surfaces
    written = save_surfaces(surf, tmp_path)
    assert sorted(p.name for p in written) == sorted(
        f"{n}.{s}" for n in ("skin", "bone", "skull", "mandible") for s in ("ply", "stl"))
    mand_file = read_mesh(tmp_path / "mandible.ply")
    assert mand_file.n_faces == np.count_nonzero(surf.bone_piece == PIECE_MANDIBLE)
    vp = vertex_piece(surf)
    assert np.array_equal(vp[surf.bone.faces[:, 0]], surf.bone_piece)
    assert abs(surf.skin.n_faces - 10000) <= 300
    assert abs(surf.bone.n_faces - 20000) <= 600
    assert surf.bone_piece.shape == (surf.bone.n_faces,)
    assert set(np.unique(surf.bone_piece)) == {PIECE_SKULL, PIECE_MANDIBLE}
    n_mand = np.count_nonzero(surf.bone_piece == PIECE_MANDIBLE)
    assert 0.15 * 20000 * 0.95 <= n_mand < 0.5 * 20000
    for q in [surf.info["skin"], *surf.info["bone"].values()]:
        assert q["closed"] and q["components"] == 1 and q["volume_mm3"] > 0
        assert q["non_manifold_edges"] == 0 and q["boundary_edges"] == 0


# --------------------------------------------------------------------------- real CTs


@pytest.fixture(scope="module")
def vhf(vhf_ct):
    return vhf_ct["volume"], vhf_ct["seg"], vhf_ct["surfaces"]


@pytest.fixture(scope="module")
def headsq(headsq_ct):
    return headsq_ct["volume"], headsq_ct["seg"], headsq_ct["surfaces"]


@pytest.mark.parametrize("case", ["vhf", "headsq"])
def test_real_ct_surfaces(case, request):
    vol, seg, surf = request.getfixturevalue(case)
    skin = surf.skin
    q = mesh_quality(skin)
    assert q["closed"] and q["components"] == 1 and q["volume_mm3"] > 1.5e6  # > 1.5 litre
    assert abs(skin.n_faces - 10000) <= 300
    mand, skull = surf.piece(PIECE_MANDIBLE), surf.piece(PIECE_SKULL)
    qm, qs = mesh_quality(mand), mesh_quality(skull)
    assert qm["closed"] and qs["closed"] and qm["components"] == 1 and qs["components"] == 1
    assert abs(surf.bone.n_faces - 20000) <= 600
    # a mandible of plausible size: 15 to 120 cm³, 70 to 130 mm wide
    assert 15e3 < qm["volume_mm3"] < 120e3
    width = np.ptp(mand.vertices[:, 0])
    assert 70 < width < 130
    # the face is in the skin: the nose tip is the most anterior skin point near the
    # mid-sagittal plane, in front of the chin, above the mandible's centroid
    mid_x = np.median(mand.vertices[:, 0])
    near_mid = np.abs(skin.vertices[:, 0] - mid_x) < 15
    tip = skin.vertices[near_mid][np.argmin(skin.vertices[near_mid, 1])]
    assert tip[1] <= skin.vertices[:, 1].min() + 25  # near the front of the whole head
    chin_y = mand.vertices[:, 1].min()
    assert tip[1] < chin_y - 5  # the nose is in front of the bony chin
    m_centroid = mand.vertices.mean(axis=0)
    assert m_centroid[2] < tip[2]
    # the mandible lies below the maxilla: below the skull's bone in front of the ramus
    front = skull.vertices[skull.vertices[:, 1] < chin_y + 20]
    assert np.median(front[:, 2]) > m_centroid[2]
    # skin encloses the bone
    assert skin.vertices[:, 2].min() <= surf.bone.vertices[:, 2].min() + 1
    assert seg.info["mandible"]["method"] == "auto" and seg.info["mandible"]["voxels"] > 0



def test_skin_surface_made_in_a_child_is_bit_identical(phantom, phantom_seg, phantom_surfaces, phantom_model):
    """build_model makes the skin surface in a forked child (start_skin_surface) while the
    bone is segmented; the session's fixtures made it in this process."""
    from craniosim import forked
    from craniosim.pipeline import phantom_model as pipeline_phantom_model
    from craniosim.surface import start_skin_surface

    box = tuple(slice(a, b) for a, b in phantom_seg.info["bbox_kji"])
    job = start_skin_surface(phantom.volume, phantom_seg.head[box], [s.start for s in box])
    assert job.forked == forked.fork_enabled()
    skin, timing = job.result()
    assert np.array_equal(skin.vertices, phantom_surfaces.skin.vertices)
    assert np.array_equal(skin.faces, phantom_surfaces.skin.faces)
    assert timing["contour_faces"] == phantom_surfaces.info["timing_s"]["skin_detail"]["contour_faces"]
    built = pipeline_phantom_model()  # build_model from the CT: the forked path
    # recorded (summary.json); which one depends on forking when it was built (test_forked checks each)
    assert built.info["surfaces"]["skull_decimated_in"] in ("skin's child", "child", "caller")
    for a, b in ((built.skin, phantom_model.skin), (built.bone, phantom_model.bone)):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(built.nodes, phantom_model.nodes)
    assert np.array_equal(built.springs, phantom_model.springs)


def _distance_to_mask_boundary(mask: np.ndarray, volume, points: np.ndarray) -> np.ndarray:
    """Distance (voxels) of each point's voxel to the boundary of a [k, j, i] mask."""
    from scipy import ndimage as ndi

    dist = np.where(mask, ndi.distance_transform_edt(mask), ndi.distance_transform_edt(~mask))
    ijk = np.rint(volume.lps_to_index(points)).astype(int)
    return dist[ijk[:, 2], ijk[:, 1], ijk[:, 0]]


def test_bone_step_contours_the_bone_on_blocks_and_leaves_the_skin(phantom, phantom_seg, phantom_surfaces):
    """``bone_step=2`` contours the bone pieces on 2x2x2 blocks: the same closed pieces and
    targets, on the phantom's analytic bone as closely as the voxel contour (2 mm blocks
    of a 1 mm scan; benchmarks/contour_step.py), and the skin untouched."""
    coarse = extract_surfaces(phantom.volume, phantom_seg, bone_step=2)
    assert np.array_equal(coarse.skin.vertices, phantom_surfaces.skin.vertices)
    assert np.array_equal(coarse.skin.faces, phantom_surfaces.skin.faces)
    assert abs(coarse.bone.n_faces - 20000) <= 600
    assert set(np.unique(coarse.bone_piece)) == {PIECE_SKULL, PIECE_MANDIBLE}
    for q in coarse.info["bone"].values():
        assert q["closed"] and q["components"] == 1 and q["boundary_edges"] == 0 and q["non_manifold_edges"] == 0
    assert not np.array_equal(coarse.bone.vertices, phantom_surfaces.bone.vertices)
    d = {name: _distance_to_mask_boundary(phantom.bone_mask, phantom.volume, s.bone.vertices)
         for name, s in (("voxels", phantom_surfaces), ("blocks", coarse))}
    # (whole voxels from a vertex's voxel to the mask's boundary: 1 on it; filled cavities lie farther)
    for name in d:
        assert np.median(d[name]) <= 1.0 and np.percentile(d[name], 95) <= 1.5, name
    assert np.mean(d["blocks"]) <= np.mean(d["voxels"]) + 0.1
    assert np.percentile(d["blocks"], 99) <= np.percentile(d["voxels"], 99) + 0.5


@pytest.mark.parametrize("name", ["bone_step", "skin_step"])
@pytest.mark.parametrize("step", [0, -1, 1.5, True, "2"])
def test_contour_steps_must_be_whole_numbers_of_voxels(phantom, phantom_seg, name, step):
    from craniosim.errors import ModelError

    with pytest.raises(ModelError, match=f"{name} must be a whole number of voxels >= 1"):
        extract_surfaces(phantom.volume, phantom_seg, **{name: step})


@pytest.mark.parametrize("make", ["skin_surface", "start_skin_surface"])
def test_skin_step_is_refused_before_any_work(phantom, phantom_seg, make):
    """A bad ``skin_step`` is refused where it is given: before a child is forked."""
    from craniosim import surface
    from craniosim.errors import ModelError

    with pytest.raises(ModelError, match="skin_step must be a whole number of voxels >= 1, got 0"):
        getattr(surface, make)(phantom.volume, phantom_seg.head, (0, 0, 0), skin_step=0)


def test_skin_step_contours_the_skin_on_blocks_and_leaves_the_bone(phantom, phantom_seg, phantom_surfaces):
    """``skin_step=2`` contours the head mask on 2x2x2 blocks: about a quarter of the
    triangles to decimate, the same closed skin of the same size, the bone untouched, and
    (on the phantom, whose skin is known exactly) the modelled face nearer its exact skin
    than the voxel contour's decimation (measured: 0.11 against 0.22 mm mean, 0.27
    against 0.62 mm 95th percentile; benchmarks/contour_step.py)."""
    from scripts import load_script

    coarse = extract_surfaces(phantom.volume, phantom_seg, skin_step=2)
    assert np.array_equal(coarse.bone.vertices, phantom_surfaces.bone.vertices)
    assert np.array_equal(coarse.bone.faces, phantom_surfaces.bone.faces)
    assert coarse.info["skin_step"] == 2 and phantom_surfaces.info["skin_step"] == 1
    raw = [s.info["timing_s"]["skin_detail"]["contour_faces"] for s in (phantom_surfaces, coarse)]
    assert 3.5 < raw[0] / raw[1] < 4.5  # (measured 366 784 / 92 420)
    q = coarse.info["skin"]
    assert q["closed"] and q["components"] == 1 and q["boundary_edges"] == 0 and q["non_manifold_edges"] == 0
    assert abs(coarse.skin.n_faces - 10000) <= 300
    assert abs(mesh_quality(coarse.skin)["volume_mm3"] / mesh_quality(phantom_surfaces.skin)["volume_mm3"] - 1) < 0.01
    study = load_script("contour_step")
    face = {}
    for name, s in (("voxels", phantom_surfaces), ("blocks", coarse)):
        v = s.skin.vertices
        sel = np.flatnonzero((v[:, 1] < -40) & (v[:, 2] > -110) & (v[:, 2] < 60))  # the face (anterior: -y)
        d = study.analytic_skin_distance(v[sel], vertex_normals(s.skin)[sel])
        assert np.isfinite(d).mean() > 0.99, name
        face[name] = d[np.isfinite(d)]
    assert np.mean(face["blocks"]) < 0.75 * np.mean(face["voxels"])
    assert np.percentile(face["blocks"], 95) < np.percentile(face["voxels"], 95)


def test_build_model_contours_the_skin_with_its_skin_step():
    """``build_model(skin_step=...)`` reaches the skin's forked child: its skin is the one
    ``extract_surfaces`` makes with that step, and not the voxel contour's."""
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model

    vol = make_phantom(spacing=2.0).volume
    seg = segment(vol)
    model = build_model(vol, skin_step=2, skin_faces=4000, cephalometry=False)
    blocks = extract_surfaces(vol, seg, skin_step=2, skin_faces=4000).skin
    voxels = extract_surfaces(vol, seg, skin_faces=4000).skin
    assert np.array_equal(model.skin.vertices, blocks.vertices) and np.array_equal(model.skin.faces, blocks.faces)
    assert voxels.n_vertices != blocks.n_vertices or not np.array_equal(voxels.vertices, blocks.vertices)


def test_contour_study_finds_the_phantoms_exact_skin(phantom_surfaces):
    """benchmarks/contour_step.py: its distance to the analytic skin is the nearest crossing
    from air to tissue along the normal, as a search on a fine grid finds it, and none (inf)
    for a point farther from the skin than it searches."""
    from craniosim.phantom import label_at
    from scripts import load_script

    study = load_script("contour_step")
    skin = phantom_surfaces.skin
    fore = np.flatnonzero((skin.vertices[:, 2] > 40) & (skin.vertices[:, 1] < -60) & (np.abs(skin.vertices[:, 0]) < 30))
    fore = fore[:: max(1, fore.size // 30)]
    nrm = vertex_normals(skin)[fore]
    shift = np.random.default_rng(3).uniform(-2.5, 2.5, fore.size)  # in and out of the skin
    pts = np.vstack([skin.vertices[fore] + shift[:, None] * nrm, skin.vertices[fore[:1]] + 12.0 * nrm[:1]])
    nrm = np.vstack([nrm, nrm[:1]])
    got = study.analytic_skin_distance(pts, nrm)
    t = np.linspace(-study.SKIN_SPAN_MM, study.SKIN_SPAN_MM, 16001)  # 0.0005 mm
    for p, n, g in zip(pts, nrm, got):
        air = label_at(p + t[:, None] * n) == 0
        cross = np.flatnonzero(air[1:] != air[:-1])
        if cross.size == 0:
            assert g == np.inf
        else:
            assert abs(g - np.abs(0.5 * (t[cross] + t[cross + 1])).min()) < 0.002
    assert np.isfinite(got[:-1]).all() and got[-1] == np.inf
    assert np.abs(got[:-1] - np.abs(shift)).max() < 0.8  # the vertices lie within a voxel of the skin


def test_cross3_is_numpys_cross_bit_for_bit():
    from craniosim.geometry import cross3

    rng = np.random.default_rng(4)
    a = rng.standard_normal((5000, 3)) * 1e3
    b = rng.standard_normal((5000, 3)) * 1e-2
    assert np.array_equal(cross3(a, b), np.cross(a, b))
    assert np.array_equal(cross3(a[:1], b), np.cross(a[:1], b))  # broadcast
    assert cross3(a, b).flags["C_CONTIGUOUS"]


def test_largest_component_ties_go_to_the_lowest_vertex():
    """Two components of equal size: the one with the lowest vertex wins (as with
    face_components' labels); a single component keeps every face; unused vertices go."""
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    v = np.random.default_rng(0).standard_normal((9, 3))
    mesh = Mesh(v, np.vstack([tet + 5, tet]))  # the second copy has the lowest vertex, 0
    big = largest_component(mesh)
    n, labels = face_components(mesh)
    ref = submesh(mesh, labels == np.argmax(np.bincount(labels)))
    assert n == 2 and np.array_equal(big.faces, ref.faces) and np.array_equal(big.vertices, ref.vertices)
    assert np.array_equal(big.vertices, v[:4])
    one = largest_component(Mesh(v, tet + 5))
    assert one.n_faces == 4 and np.array_equal(one.vertices, v[5:])


def test_mesh_quality_area_is_the_face_normals_sum_bit_for_bit():
    """The area is summed column by column: the same bits as half the sum of
    face_normals' lengths, at any scale and size."""
    from craniosim import surface
    from craniosim.geometry import Mesh, face_normals

    rng = np.random.default_rng(7)
    n_faces = (1 << 15) + 12345
    for scale in (1e-3, 1.0, 250.0):
        v = rng.standard_normal((20000, 3)) * scale + rng.uniform(-300, 300, 3)
        f = rng.integers(0, v.shape[0], (n_faces, 3))
        f[:50, 1] = f[:50, 0]  # degenerate triangles: zero area
        for faces in (f, f.astype(np.int32)):
            mesh = Mesh(v, faces)
            expect = float(0.5 * np.linalg.norm(face_normals(mesh, unit=False), axis=1).sum())
            assert surface.mesh_quality_area(mesh) == expect
    small = Mesh(v, f[:100])
    assert surface.mesh_quality_area(small) == float(0.5 * np.linalg.norm(face_normals(small, unit=False), axis=1).sum())


def test_bone_contour_study_measures_against_the_phantoms_exact_bone(phantom, phantom_seg, phantom_surfaces):
    """benchmarks/contour_step.py: its analytic first bone hit is the phantom's own
    skin-to-bone thickness where a ray crosses no cavity (the forehead), its voxel truth
    is the undecimated bone, and a bone surface measured against itself is off by 0."""
    from scripts import load_script

    study = load_script("contour_step")
    skin = phantom_surfaces.skin
    normals = vertex_normals(skin)
    fore = np.flatnonzero((skin.vertices[:, 2] > 40) & (skin.vertices[:, 1] < -60) & (np.abs(skin.vertices[:, 0]) < 30))
    assert fore.size > 20
    pts, rays = skin.vertices[fore], -normals[fore]
    exact = study.analytic_first_bone(pts, rays)
    thickness = phantom.tissue_thickness(pts, rays)  # labels 1-3 up to the first bone: no air on these rays
    ok = np.isfinite(thickness)
    assert ok.mean() > 0.95 and np.all(np.isfinite(exact[ok]))
    gap = exact[ok] - thickness[ok]  # the air between a skin vertex a little outside the skin and the skin
    assert gap.min() > -0.01 and np.median(gap) < 0.1 and gap.max() < 0.6  # (measured: -0.001, 0.04, 0.45)
    truth = study.truth_surfaces(phantom.volume, phantom_seg).bone
    assert mesh_quality(truth)["closed"] and truth.n_faces > 10 * phantom_surfaces.bone.n_faces

    class Model:  # what ray_errors reads of a model
        skin = phantom_surfaces.skin
        region_vertices = fore
        ray_dir = rays
        bone = truth

    own = study.ray_errors({1: Model}, truth)[1]
    assert own["rays"] > 20 and own["missed"] == 0 and own["error"].max() < 1e-3
