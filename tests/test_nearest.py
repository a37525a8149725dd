"""craniosim.nearest: warm-started nearest neighbours, bit-identical to scipy's k-d tree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from craniosim.nearest import WarmNearest


def _sphere(n: int, rng) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return 80.0 * v / np.linalg.norm(v, axis=1, keepdims=True) + [10.0, -20.0, 30.0]


@pytest.mark.parametrize("cell_mm", [1.0, 8.0, 50.0])
def test_moving_queries_match_the_kd_tree_bit_for_bit(cell_mm):
    """An ICP-like sequence: the queries drift, jump and leave the points' box; every answer
    equals cKDTree's (distances to the last bit, the same neighbour)."""
    rng = np.random.default_rng(3)
    pts = _sphere(3000, rng)
    tree = cKDTree(pts)
    nn = WarmNearest(pts, cell_mm=cell_mm)
    q = pts[rng.permutation(3000)[:2000]] * [-1.0, 1.0, 1.0] + rng.normal(0, 2.0, (2000, 3))
    for step in range(12):
        if step == 6:
            q = q + [0.0, 0.0, 200.0]  # far outside the grid: the ball reaches back into it
        elif step == 8:
            q = rng.uniform(-150, 150, q.shape)  # a jump: the last answers are poor guesses
        else:
            q = q + rng.normal(0, 0.5, q.shape)
        d, j = nn.query(q)
        d_ref, j_ref = tree.query(q)
        assert np.array_equal(d, d_ref) and np.array_equal(j, j_ref), step


def test_flat_and_single_point_sets():
    rng = np.random.default_rng(4)
    flat = np.c_[rng.uniform(0, 40, (500, 2)), np.zeros(500)]  # a zero-thickness box axis
    one = np.array([[1.0, 2.0, 3.0]])
    for pts in (flat, one):
        nn, tree = WarmNearest(pts), cKDTree(pts)
        q = rng.uniform(-10, 50, (200, 3))
        for _ in range(3):
            q = q + 0.3
            d, j = nn.query(q)
            d_ref, j_ref = tree.query(q)
            assert np.array_equal(d, d_ref) and np.array_equal(j, j_ref)


def test_duplicate_points_give_the_same_position():
    """Points at one position tie: either index is the same partner."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 30, (300, 3))
    pts = np.vstack([pts, pts[:100]])
    nn, tree = WarmNearest(pts), cKDTree(pts)
    q = rng.uniform(0, 30, (400, 3))
    nn.query(q)
    d, j = nn.query(q + 0.2)
    d_ref, j_ref = tree.query(q + 0.2)
    assert np.array_equal(d, d_ref) and np.array_equal(pts[j], pts[j_ref])


def test_empty_set_is_refused():
    with pytest.raises(ValueError, match="at least one point"):
        WarmNearest(np.zeros((0, 3)))
