"""The lateral profile a surgeon reads: pre-operative and predicted outlines on the mid-sagittal section.

A 2-D drawing (Pillow), like a cephalometric tracing: the skin and bone surfaces cut by
the head's fitted mid-sagittal plane (:class:`craniosim.cephalometry.HeadFrame`), the
pre-operative outlines dashed, the predicted ones solid, the cephalometric landmarks
marked at their predicted place with an arrow from where they were and the change in
mm written beside them. The face looks to the right; a 10 mm scale bar and a legend are
drawn. :func:`side_by_side` puts pictures next to each other with captions.

Conventions: section coordinates ``u`` (anterior, mm) and ``v`` (superior, mm) of the
head frame; picture x grows with ``u``, picture y with ``-v``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .geometry import Mesh

#: Colours (RGB 0-255).
SKIN_PRE = (70, 110, 200)
SKIN_POST = (205, 45, 45)
BONE_PRE = (150, 150, 150)
BONE_POST = (40, 40, 40)
LANDMARK_RGB = (0, 120, 60)

#: Landmarks labelled on the profile (abbreviations as in cephalometry).
PROFILE_LANDMARKS = ("soft_nasion", "pronasale", "subnasale", "labrale_superius", "labrale_inferius", "soft_b",
                     "soft_pogonion", "soft_menton", "ans", "a_point", "upper_incisor", "lower_incisor", "b_point",
                     "pogonion", "menton")


def section_segments(mesh: Mesh, frame, *, width: float = 0.0) -> np.ndarray:
    """The line segments where a mesh crosses the mid-sagittal plane.

    Parameters
    ----------
    mesh : Mesh
        A surface (LPS mm).
    frame : HeadFrame
        The head frame (its plane is cut; ``width`` shifts it along the normal).
    width : float
        Signed distance of the cutting plane from the mid-sagittal plane (mm).

    Returns
    -------
    numpy.ndarray
        (S, 2, 2) segments as (u, v) end points (mm).

    Examples
    --------
    >>> from craniosim.cephalometry import head_frame
    >>> f = head_frame(np.zeros(3), [1.0, 0, 0])
    >>> m = Mesh([[-1, 0, 0], [1, 0, 0], [1, 0, 2]], [[0, 1, 2]])
    >>> (section_segments(m, f).round(3) + 0.0).tolist()
    [[[0.0, 0.0], [0.0, 1.0]]]
    """
    q = frame.to_frame(mesh.vertices)
    d = q[:, 0] - width
    f = mesh.faces
    s = np.sign(d[f])
    s[s == 0] = 1
    cross = ~((s == s[:, :1]).all(axis=1))
    f = f[cross]
    out = np.zeros((len(f), 2, 2))
    pts = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = f[:, i], f[:, j]
        da, db = d[a], d[b]
        hit = (np.sign(da) != np.sign(db)) & ((da != 0) | (db != 0))
        t = np.where(hit, da / np.where(hit, da - db, 1.0), 0.0)
        p = q[a, 1:] + t[:, None] * (q[b, 1:] - q[a, 1:])
        pts.append((hit, p))
    n = np.zeros(len(f), dtype=np.int64)
    for hit, p in pts:
        first = hit & (n == 0)
        second = hit & (n == 1)
        out[first, 0] = p[first]
        out[second, 1] = p[second]
        n += hit
    return out[n >= 2]


class _Canvas:
    """Section millimetres -> picture pixels, with Pillow drawing helpers."""

    def __init__(self, box: tuple[float, float, float, float], size: tuple[int, int], margin: int = 60):
        from PIL import Image, ImageDraw, ImageFont

        self.u0, self.v0, self.u1, self.v1 = box
        w, h = size
        self.scale = min((w - 2 * margin) / (self.u1 - self.u0), (h - 2 * margin) / (self.v1 - self.v0))
        self.ox = margin + 0.5 * ((w - 2 * margin) - self.scale * (self.u1 - self.u0))
        self.oy = margin + 0.5 * ((h - 2 * margin) - self.scale * (self.v1 - self.v0))
        self.image = Image.new("RGB", size, "white")
        self.draw = ImageDraw.Draw(self.image)
        try:
            self.font = ImageFont.load_default(size=max(12, size[1] // 55))
            self.small = ImageFont.load_default(size=max(10, size[1] // 70))
        except TypeError:  # Pillow without FreeType sizes
            self.font = self.small = ImageFont.load_default()

    def xy(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([self.ox + (uv[..., 0] - self.u0) * self.scale, self.oy + (self.v1 - uv[..., 1]) * self.scale], axis=-1)

    def lines(self, segs: np.ndarray, colour, width: int = 2, dash: bool = False) -> None:
        p = self.xy(segs)
        for (x0, y0), (x1, y1) in p:
            if dash:
                n = max(1, int(np.hypot(x1 - x0, y1 - y0) // 6))
                for k in range(0, n, 2):
                    a, b = k / n, min(1.0, (k + 1) / n)
                    self.draw.line([(x0 + a * (x1 - x0), y0 + a * (y1 - y0)), (x0 + b * (x1 - x0), y0 + b * (y1 - y0))],
                                   fill=colour, width=width)
            else:
                self.draw.line([(x0, y0), (x1, y1)], fill=colour, width=width)


def draw_profile(frame, skin_pre: Mesh, skin_post: Mesh, bone_pre: Mesh, bone_post: Mesh, path: str | Path, *,
                 landmarks: dict | None = None, title: str = "", size: tuple[int, int] = (900, 1000),
                 box: tuple[float, float, float, float] | None = None, width_mm: float = 0.0,
                 save: Callable | None = None) -> Path:
    """Draw the pre-operative and predicted mid-sagittal profile (soft tissue and bone).

    Parameters
    ----------
    frame : HeadFrame
        The head's mid-sagittal plane and axes.
    skin_pre, skin_post : Mesh
        The skin before and after (same faces).
    bone_pre, bone_post : Mesh
        The bone before and after (any faces).
    path : str or Path
        The PNG to write.
    landmarks : dict, optional
        Name -> ``{"before", "after", "change_mm", ...}`` as
        :func:`craniosim.validate.landmark_movements` gives (LPS mm); those of
        :data:`PROFILE_LANDMARKS` are marked and labelled with their change (mm).
    title : str
        Written at the top (the plan).
    size : tuple of int
        Picture size in pixels.
    box : tuple of float, optional
        ``(u0, v0, u1, v1)`` section window (mm); default: the face from above the soft
        nasion to below the chin.
    width_mm : float
        Section plane offset from the mid-sagittal plane (mm).
    save : callable, optional
        ``save(image, path, **options)`` writes the picture (e.g. a scene's background
        :meth:`craniosim.render.Scene.write`); default :func:`craniosim.render.write_png`.

    Returns
    -------
    Path
        ``path``.
    """
    from .cephalometry import LANDMARKS

    sk0, sk1 = section_segments(skin_pre, frame, width=width_mm), section_segments(skin_post, frame, width=width_mm)
    bn0, bn1 = section_segments(bone_pre, frame, width=width_mm), section_segments(bone_post, frame, width=width_mm)
    lms = landmarks or {}
    if box is None:
        pts = [frame.to_frame(np.asarray(m["before"])[None])[0, 1:] for m in lms.values()]
        if pts:
            pts = np.array(pts)
            v_top = pts[:, 1].max() + 15.0
            v_bot = pts[:, 1].min() - 20.0
            u_front = pts[:, 0].max() + 25.0
        else:
            allv = sk0.reshape(-1, 2)
            v_top, v_bot, u_front = allv[:, 1].max(), allv[:, 1].min(), allv[:, 0].max() + 10
        height = v_top - v_bot
        box = (u_front - 0.75 * height * size[0] / size[1], v_bot, u_front + 0.12 * height, v_top)
    cv = _Canvas(box, size)

    def inside(segs: np.ndarray) -> np.ndarray:
        c = segs.mean(axis=1)
        ok = (c[:, 0] >= box[0] - 5) & (c[:, 0] <= box[2] + 5) & (c[:, 1] >= box[1] - 5) & (c[:, 1] <= box[3] + 5)
        return segs[ok]

    cv.lines(inside(bn0), BONE_PRE, 2, dash=True)
    cv.lines(inside(bn1), BONE_POST, 2)
    cv.lines(inside(sk0), SKIN_PRE, 3, dash=True)
    cv.lines(inside(sk1), SKIN_POST, 3)
    d = cv.draw
    front = cv.xy(np.array([box[2], 0.0]))[0]
    skin_front = float(np.max(cv.xy(inside(sk0).reshape(-1, 2))[:, 0])) if len(inside(sk0)) else front
    col_x = min(skin_front + 0.04 * size[0], size[0] - 150)
    used_y: dict[str, list[float]] = {"soft": [], "hard": []}
    for name in PROFILE_LANDMARKS:
        m = lms.get(name)
        if m is None:
            continue
        b = cv.xy(frame.to_frame(np.asarray(m["before"])[None])[0, 1:])
        a = cv.xy(frame.to_frame(np.asarray(m["after"])[None])[0, 1:])
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            continue
        soft = LANDMARKS[name][1] == "soft"
        moved = m["change_mm"] >= 0.05
        col = (SKIN_POST if soft else BONE_POST) if moved else (150, 150, 150)
        r = 4
        d.ellipse([b[0] - r, b[1] - r, b[0] + r, b[1] + r], outline=SKIN_PRE if soft else BONE_PRE, width=2)
        if moved:
            d.line([tuple(b), tuple(a)], fill=LANDMARK_RGB, width=2)
        d.ellipse([a[0] - r, a[1] - r, a[0] + r, a[1] + r], fill=col)
        du, dv = m.get("sagittal_mm", 0.0), m.get("vertical_mm", 0.0)
        way = ("fwd" if du > 0 else "back") if abs(du) >= abs(dv) else ("up" if dv > 0 else "down")
        label = f"{LANDMARKS[name][0]} {m['change_mm']:.1f} mm" + (f" {way}" if moved else "")
        y = a[1] - 8
        side = "soft" if soft else "hard"
        for ty in sorted(used_y[side]):  # keep labels from overlapping
            if abs(ty - y) < 17:
                y = ty + 17
        used_y[side].append(y)
        if soft:  # a label column right of the profile, with a leader line
            x = col_x
            d.line([(a[0] + r, a[1]), (x - 4, y + 8)], fill=(190, 190, 190), width=1)
        else:
            x = min(a[0], b[0]) - 14 - cv.draw.textlength(label, font=cv.small)
            d.rectangle([x - 2, y, x + cv.draw.textlength(label, font=cv.small) + 2, y + 16], fill="white")
        d.text((x, y), label, fill=col, font=cv.small)
    # scale bar and legend
    w, h = cv.image.size
    x0, y0 = 30, h - 35
    d.line([(x0, y0), (x0 + 10 * cv.scale, y0)], fill="black", width=3)
    d.line([(x0, y0 - 5), (x0, y0 + 5)], fill="black", width=2)
    d.line([(x0 + 10 * cv.scale, y0 - 5), (x0 + 10 * cv.scale, y0 + 5)], fill="black", width=2)
    d.text((x0, y0 - 24), "10 mm", fill="black", font=cv.small)
    items = [("skin before", SKIN_PRE, True), ("skin predicted", SKIN_POST, False), ("bone before", BONE_PRE, True),
             ("bone after", BONE_POST, False)]
    lx, ly = 20, 48
    note = "landmark: open dot before, filled dot predicted; change in mm"
    d.rectangle([lx - 8, ly - 6, lx + 20 + cv.draw.textlength(note, font=cv.small), ly + 20 * len(items) + 26],
                fill="white", outline=(200, 200, 200))
    for text, col, dash in items:
        if dash:
            for k in range(0, 30, 8):
                d.line([(lx + k, ly + 8), (lx + min(k + 4, 30), ly + 8)], fill=col, width=3)
        else:
            d.line([(lx, ly + 8), (lx + 30, ly + 8)], fill=col, width=3)
        d.text((lx + 38, ly), text, fill="black", font=cv.small)
        ly += 20
    d.text((lx, ly + 2), note, fill=LANDMARK_RGB, font=cv.small)
    if title:
        d.text((20, 12), title, fill="black", font=cv.font)
    sub = "mid-sagittal section, face to the right"
    d.text((w - 12 - cv.draw.textlength(sub, font=cv.small), h - 30), sub, fill=(90, 90, 90), font=cv.small)
    from .render import PNG_DRAWING, write_png

    return (save or write_png)(cv.image, Path(path), **PNG_DRAWING)


def side_by_side(images: Sequence, captions: Sequence[str], path: str | Path, *,
                 title: str = "", save: Callable | None = None) -> Path:
    """Pictures next to each other, each with a caption above it, and a title.

    Parameters
    ----------
    images : sequence of str, Path or numpy.ndarray
        PNG files, or (height, width, 3) uint8 RGB pixels (same height recommended).
    captions : sequence of str
        One caption per picture.
    path : str or Path
        The PNG to write.
    title : str
        Written above everything.
    save : callable, optional
        ``save(image, path)`` writes the picture (e.g. a scene's background
        :meth:`craniosim.render.Scene.write`); default :func:`craniosim.render.write_png`.

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from PIL import Image
    >>> grey = np.full((40, 30, 3), 128, np.uint8)
    >>> p = side_by_side([grey, grey], ["a", "b"], pathlib.Path(tempfile.mkdtemp()) / "ab.png")
    >>> Image.open(p).size
    (70, 80)
    """
    from PIL import Image, ImageDraw, ImageFont

    from .render import write_png

    ims = [Image.fromarray(np.ascontiguousarray(p, dtype=np.uint8)) if isinstance(p, np.ndarray)
           else Image.open(p).convert("RGB") for p in images]
    h = max(im.height for im in ims)
    try:
        font = ImageFont.load_default(size=max(14, h // 35))
    except TypeError:
        font = ImageFont.load_default()
    top = 40 + (36 if title else 0)
    out = Image.new("RGB", (sum(im.width for im in ims) + 10 * (len(ims) - 1), h + top), "white")
    d = ImageDraw.Draw(out)
    if title:
        d.text((12, 8), title, fill="black", font=font)
    x = 0
    for im, cap in zip(ims, captions):
        out.paste(im, (x, top))
        d.text((x + 12, top - 32), cap, fill="black", font=font)
        x += im.width + 10
    return (save or write_png)(out, Path(path))
