"""Pictures: one reused off-screen scene draws what separate windows draw, without pyvista."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from craniosim.geometry import Mesh
from craniosim.render import (
    PRE_RGB,
    Scene,
    mesh_bounds,
    render_animation,
    render_bone,
    render_displacement,
    render_mesh,
    render_pre_views,
    render_result_views,
    viridis,
)

SIZE = (200, 200)


def _read(path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB")).astype(int)


@pytest.fixture(scope="module")
def skin(phantom_model):
    return phantom_model.skin


def _bulge(skin: Mesh, mm: float = 6.0) -> tuple[Mesh, np.ndarray]:
    """The skin with its chin pushed forward (-y) by up to ``mm``, and that displacement."""
    v = skin.vertices
    low = (v[:, 2] < np.percentile(v[:, 2], 30)) & (v[:, 1] < np.median(v[:, 1]))
    disp = np.zeros_like(v)
    disp[low, 1] = -mm
    return Mesh(v + disp, skin.faces), disp


def test_reused_scene_draws_what_a_new_window_draws(skin, tmp_path):
    post, disp = _bulge(skin)
    box = mesh_bounds(skin, post)
    alone = render_mesh(post, tmp_path / "alone.png", view="profile", size=SIZE, bounds=box)
    with Scene(SIZE) as scene:  # other pictures first, in the same window
        render_displacement(post, disp, tmp_path / "d.png", view="front", size=SIZE, bounds=box, scene=scene)
        render_mesh(skin, tmp_path / "x.png", view="front", size=SIZE, overlay=post, bounds=box, scene=scene)
        shared = render_mesh(post, tmp_path / "shared.png", view="profile", size=SIZE, bounds=box, scene=scene)
    assert np.array_equal(_read(alone), _read(shared))


def test_result_views_match_the_single_pictures(skin, tmp_path):
    """The set built once (actors shown and hidden per picture) equals picture-by-picture rendering."""
    post, disp = _bulge(skin)
    box = mesh_bounds(skin, post)
    pics = render_result_views(skin, post, disp, tmp_path / "set", size=SIZE, bounds=box)
    assert sorted(pics) == sorted(f"{k}_{v}" for k in ("pre", "post", "superimposed", "displacement")
                                  for v in ("front", "profile"))
    for view in ("front", "profile"):
        pre = render_mesh(skin, tmp_path / f"pre_{view}.png", view=view, size=SIZE, bounds=box)
        assert np.array_equal(_read(pre), _read(pics[f"pre_{view}"])), view
        col = render_displacement(post, disp, tmp_path / f"d_{view}.png", view=view, size=SIZE, bounds=box)
        assert np.array_equal(_read(col), _read(pics[f"displacement_{view}"])), view
    # the superimposed picture shows the pre-operative skin in translucent blue where it moved
    sup, plain = _read(pics["superimposed_profile"]), _read(pics["post_profile"])
    changed = np.abs(sup - plain).max(axis=2) > 30
    assert 0.005 < changed.mean() < 0.5
    blue = sup[changed]
    assert np.mean(blue[:, 2] > blue[:, 0]) > 0.5, "the overlay should tint toward blue"


def test_displacement_colours_follow_viridis(skin, tmp_path):
    post, disp = _bulge(skin)
    path = render_displacement(post, disp, tmp_path / "d.png", view="front", size=(300, 300))
    img = _read(path)
    lo, hi = (np.round(255 * viridis(256)[[0, -1]])).astype(int)
    # unmoved skin is drawn in the low colour (shaded), moved in the high one; the bar shows both
    near = lambda c: (np.abs(img - c).sum(axis=2) < 90).mean()  # noqa: E731
    assert near(lo) > 0.005 and near(hi) > 0.0005


def test_animation_moves_the_actor_in_place(skin, tmp_path):
    post, _ = _bulge(skin)
    frames = [skin, Mesh(0.5 * (skin.vertices + post.vertices), skin.faces), post]
    gif = render_animation(frames, tmp_path / "a.gif", size=SIZE, frame_dir=tmp_path / "frames")
    assert gif.stat().st_size > 1000
    last = _read(tmp_path / "frames" / "frame_002.png")
    alone = render_mesh(post, tmp_path / "last.png", view="profile", size=SIZE, bounds=mesh_bounds(*frames))
    # same geometry, same camera: the moved actor draws as a fresh one (shading within a few levels)
    assert np.abs(last - _read(alone)).max(axis=2).mean() < 2.0


def test_bone_picture_colours_segments(phantom_model, tmp_path):
    bone = phantom_model.bone
    seg = (np.asarray(phantom_model.bone_piece) == 2).astype(np.int64)
    moved = seg == 1
    in_mandible = np.zeros(bone.n_vertices, dtype=bool)
    in_mandible[bone.faces[moved].ravel()] = True
    shifted = Mesh(bone.vertices + np.where(in_mandible[:, None], [0.0, 6.0, 0.0], 0.0), bone.faces)
    img = _read(render_bone(bone, shifted, seg, tmp_path / "b.png", size=SIZE, moved_faces=moved))
    green = (np.abs(img - np.array([0.55, 0.80, 0.55]) * 255).sum(axis=2) < 120).mean()
    assert green > 0.001 and (img != 255).any(axis=2).mean() > 0.05
    assert np.allclose(PRE_RGB, (0.25, 0.45, 0.85))


def test_pictures_load_vtk_rendering_only(tmp_path):
    """The pictures import VTK's rendering modules, not pyvista's plotting or matplotlib."""
    code = (
        "import sys, json, numpy as np\n"
        "from craniosim.geometry import Mesh\n"
        "from craniosim.render import render_result_views\n"
        "m = Mesh([[0, 0, 0], [10, 0, 0], [0, 0, 10], [0, 5, 5]], [[0, 1, 2], [0, 2, 3]])\n"
        f"render_result_views(m, m, np.ones(4), {str(tmp_path)!r}, size=(64, 64))\n"
        "print(json.dumps([k for k in ('pyvista', 'matplotlib') if k in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
    assert len(list(tmp_path.glob("*.png"))) == 8


def test_in_memory_scene_keeps_the_bytes_a_window_writes(skin, tmp_path):
    """A scene with ``in_memory`` writes nothing and keeps the very bytes a scene writes to
    disk, pictures and animation; a scene prepared ahead (:meth:`Scene.prepare`) draws the
    same pictures as one that was not."""
    post, disp = _bulge(skin)
    frames = [skin, post]
    with Scene(SIZE) as sc:
        disk = render_result_views(skin, post, disp, tmp_path / "disk", size=SIZE, scene=sc)
        render_animation(frames, tmp_path / "disk" / "a.gif", size=SIZE, frame_dir=tmp_path / "disk" / "frames", scene=sc)
    with Scene(SIZE, in_memory=True) as sc:
        sc.prepare()
        mem = render_result_views(skin, post, disp, tmp_path / "mem", size=SIZE, scene=sc)
        render_animation(frames, tmp_path / "mem" / "a.gif", size=SIZE, frame_dir=tmp_path / "mem" / "frames", scene=sc)
        sc.flush()
        kept = {p.relative_to(tmp_path / "mem").as_posix(): data for p, data in sc.files.items()}
    assert not (tmp_path / "mem").exists()
    written = {p.relative_to(tmp_path / "disk").as_posix(): p.read_bytes() for p in (tmp_path / "disk").rglob("*")
               if p.is_file()}
    assert len(written) == 8 + 1 + 2 and sorted(kept) == sorted(written)
    assert all(kept[k] == written[k] for k in written)
    assert sorted(mem) == sorted(disk)


def test_png_encoding_is_lossless(skin, tmp_path):
    """The pictures' PNG encoder gives back the very pixels (a rendered picture, random
    noise, a single row) with either option set, read by Pillow."""
    import io

    from PIL import Image

    from craniosim.render import PNG_DRAWING, PNG_RENDERED, encode_png, write_png

    rendered = _read(render_mesh(skin, tmp_path / "s.png", size=SIZE)).astype(np.uint8)
    noise = np.random.default_rng(1).integers(0, 256, (37, 53, 3), dtype=np.uint8)
    for pixels in (rendered, noise, noise[:1]):
        for options in (PNG_RENDERED, PNG_DRAWING):
            back = np.asarray(Image.open(io.BytesIO(encode_png(pixels, **options))).convert("RGB"))
            assert np.array_equal(back, pixels)
    assert np.array_equal(_read(write_png(Image.fromarray(noise), tmp_path / "n.png")), noise)
    with pytest.raises(ValueError, match="RGB"):
        encode_png(np.zeros((4, 4), np.uint8))


def test_pre_views_drawn_first_are_the_sets_and_move_to_their_folder(skin, tmp_path):
    """The pre-operative pictures drawn before the prediction (under another folder, then
    moved) are byte for byte those of the whole set, which draws only the others when given
    them; pictures dropped with :meth:`Scene.discard` are gone."""
    from craniosim.geometry import closed_outward

    post, disp = _bulge(skin)
    box = mesh_bounds(skin, post)
    with Scene(SIZE, in_memory=True) as sc:
        whole = render_result_views(skin, post, disp, tmp_path / "a", size=SIZE, bounds=box, scene=sc)
        sc.flush()
        ref = {p.relative_to(tmp_path / "a").as_posix(): d for p, d in sc.files.items()}
    cull = closed_outward(skin) and closed_outward(post)
    with Scene(SIZE, in_memory=True) as sc:
        sc.prepare()
        early = render_pre_views(skin, tmp_path / "early", bounds=box, cull=cull, size=SIZE, scene=sc)
        render_mesh(post, tmp_path / "gone" / "x.png", size=SIZE, scene=sc)
        sc.discard(tmp_path / "gone")
        sc.rebase(tmp_path / "early", tmp_path / "b")
        drawn = {k: tmp_path / "b" / p.relative_to(tmp_path / "early") for k, p in early.items()}
        rest = render_result_views(skin, post, disp, tmp_path / "b", size=SIZE, bounds=box, scene=sc, drawn=drawn)
        assert np.array_equal(sc.picture(rest["pre_front"]), sc.picture(drawn["pre_front"]))
        sc.flush()
        got = {p.relative_to(tmp_path / "b").as_posix(): d for p, d in sc.files.items()}
    assert sorted(early) == ["pre_front", "pre_profile"]
    assert list(rest) == list(whole)  # the same names in the same order
    assert sorted(got) == sorted(ref) and all(got[k] == ref[k] for k in ref)
