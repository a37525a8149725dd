"""keep_pairs and the mid-sagittal fit that uses it: the same bits as numpy's selection."""

from __future__ import annotations

import numpy as np

from craniosim.cephalometry import _kabsch_step, _symmetry_plane, fit_midsagittal_plane, head_frame
from craniosim.nearest import WarmNearest, keep_pairs


def test_keep_pairs_is_numpy_selection():
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 20, (700, 3))
    moved = pts[rng.permutation(700)[:500]] + rng.normal(0, 1, (500, 3))
    dist, idx = WarmNearest(pts).query(moved)
    limit = np.quantile(dist, 0.7)
    src, dst, res = np.full((900, 3), np.nan), np.full((900, 3), np.nan), np.full(900, np.nan)
    end = keep_pairs(moved, pts, idx, dist, limit, src, dst, res, 100)
    sel = dist <= limit
    assert end == 100 + sel.sum()
    assert np.array_equal(src[100:end], moved[sel]) and np.array_equal(dst[100:end], pts[idx[sel]])
    assert np.array_equal(res[100:end], dist[sel]) and np.isnan(res[:100]).all() and np.isnan(res[end:]).all()


def _reference_fit(point_sets, initial_x, keep=0.7, iterations=60, max_points=6000, restarts=6):
    """The fit as it was written before keep_pairs (numpy selection, vstack per iteration;
    the registration step and the plane's update are the fit's own helpers)."""
    sets = []
    for p in point_sets:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] > max_points:
            p = p[np.linspace(0, p.shape[0] - 1, max_points).astype(np.int64)]
        sets.append(p)
    trees = [WarmNearest(p) for p in sets]
    allp = np.vstack(sets)
    n, d, rr = np.array([1.0, 0.0, 0.0]), float(initial_x), np.zeros(1)
    for _ in range(restarts):
        mirror = np.eye(3) - 2.0 * np.outer(n, n)
        shift = 2.0 * d * n
        rot, tr = np.eye(3), np.zeros(3)
        mirrored = [p @ mirror.T + shift for p in sets]
        for _ in range(iterations):
            got = []
            for p, pm, tree in zip(sets, mirrored, trees):
                m = pm @ rot.T + tr
                dist, j = tree.query(m)
                sel = dist <= np.quantile(dist, keep)
                got.append((m[sel], p[j[sel]], dist[sel]))
            a, b = np.vstack([g[0] for g in got]), np.vstack([g[1] for g in got])
            rr = np.concatenate([g[2] for g in got])
            rot, tr, moved = _kabsch_step(a, b, rot, tr)  # the fit's own step, shared
            if moved < 1e-4:
                break
        n, d, change = _symmetry_plane(allp, (allp @ mirror.T + shift) @ rot.T + tr, n, d)
        if change < 0.01:
            break
    return head_frame(d * n, n, float(np.sqrt(np.mean(rr**2))), int(rr.size))


def test_fit_is_bit_identical_to_the_numpy_selection():
    rng = np.random.default_rng(11)
    for _ in range(3):
        t, c = rng.uniform(0, 2 * np.pi, 7000), rng.uniform(-1, 1, 7000)
        s = np.sqrt(1 - c**2)
        egg = np.stack([60 * s * np.cos(t), 80 * s * np.sin(t) + 10 * c**2, 70 * c], 1) + rng.normal(0, 1.5, (7000, 3))
        inner = egg[::3] * 0.6 + rng.normal(0, 2, (egg[::3].shape[0], 3)) + [4.0, 0, 0]
        x0 = float(rng.uniform(-6, 6))
        got, want = fit_midsagittal_plane([egg, inner], initial_x=x0), _reference_fit([egg, inner], x0)
        assert np.array_equal(got.point, want.point) and np.array_equal(got.normal, want.normal)
        assert got.rms_mm == want.rms_mm and got.pairs == want.pairs
