"""Box: validation errors, containment, separation / disjointness, outward growth, brute-force checks."""
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box, as_vector


@pytest.mark.parametrize("lo, hi, match", [
    ([0, 2], [1, 1], "lower\\[1\\]"),
    ([0, np.nan], [1, 1], "finite"),
    ([0, 0], [1, 1, 1], "lower has 2"),
    ([], [], "at least one"),
    ("ab", [1], "box.lower"),
    ([[0, 1], [1, 2]], [[1, 1], [2, 2]], "flat"),
])
def test_validation(lo, hi, match):
    with pytest.raises(ValueError, match=match):
        Box(lo, hi)


def test_as_vector_names_field():
    with pytest.raises(ValueError, match="eps_y"):
        as_vector([-1.0], "eps_y", nonneg=True)
    with pytest.raises(ValueError, match="x_ref: expected 3"):
        as_vector([1, 2], "x_ref", 3)


def test_immutable():
    b = Box([0, 0], [1, 1])
    with pytest.raises(AttributeError):
        b.lower = np.zeros(2)
    with pytest.raises(ValueError):
        b.lower[0] = 5.0


def test_contains_and_contains_box():
    b = Box([0, 0], [1, 2])
    assert b.contains([0, 2]) and not b.contains([1.0000001, 1])
    assert list(b.contains(np.array([[0.5, 0.5], [2, 0]]))) == [True, False]
    assert b.contains_box(Box([0, 0], [1, 2]))
    assert not b.contains_box(Box([0, 0], [1, 2]), margin=1e-9)
    assert b.contains_box(Box([0.1, 0.1], [0.9, 1.9]), margin=0.1 - 1e-12)
    with pytest.raises(ValueError, match="dimensions differ"):
        b.contains_box(Box([0], [1]))


def test_touching_boxes_are_not_disjoint():
    a = Box([0, 0], [1, 1])
    assert not a.is_disjoint(Box([1, 0], [2, 1]))           # share a face
    assert not a.is_disjoint(Box([1, 1], [2, 2]))           # share a corner
    assert a.is_disjoint(Box([1 + 1e-12, 0], [2, 1]))
    assert not a.is_disjoint(Box([1.1, 0], [2, 1]), margin=0.1 + 1e-12)
    assert a.separation(Box([3, -5], [4, -4])) == pytest.approx(4.0)  # the larger per-axis gap
    assert a.intersect(Box([0.5, 0.5], [3, 3])) == Box([0.5, 0.5], [1, 1])
    assert a.intersect(Box([2, 2], [3, 3])) is None


coord = st.floats(-100, 100, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(coord, min_size=8, max_size=8), st.integers(0, 2**31))
def test_disjoint_matches_sampling(v, seed):
    a = Box(np.minimum(v[0:2], v[2:4]), np.maximum(v[0:2], v[2:4]))
    b = Box(np.minimum(v[4:6], v[6:8]), np.maximum(v[4:6], v[6:8]))
    inter = a.intersect(b)
    assert (inter is None) == a.is_disjoint(b)
    if inter is not None:
        pts = inter.sample(np.random.default_rng(seed), 20)
        assert np.all(a.contains(pts)) and np.all(b.contains(pts))


@settings(max_examples=200, deadline=None)
@given(st.lists(coord, min_size=4, max_size=4), st.lists(st.floats(0, 10), min_size=2, max_size=2))
def test_grow_is_outward(v, eps):
    b = Box(np.minimum(v[:2], v[2:]), np.maximum(v[:2], v[2:]))
    g = b.grow(eps)
    for j in range(2):  # exact rational comparison: the float box holds the real Minkowski sum
        assert Fraction(g.lower[j]) <= Fraction(b.lower[j]) - Fraction(eps[j])
        assert Fraction(g.upper[j]) >= Fraction(b.upper[j]) + Fraction(eps[j])
    assert g.contains_box(b)
    with pytest.raises(ValueError, match="eps"):
        b.grow([-1, 0])


@settings(max_examples=100, deadline=None)
@given(st.lists(coord, min_size=4, max_size=4), st.lists(coord, min_size=2, max_size=2))
def test_max_distance_is_attained_at_a_corner(v, p):
    b = Box(np.minimum(v[:2], v[2:]), np.maximum(v[:2], v[2:]))
    brute = np.abs(b.corners() - np.asarray(p)).sum(axis=1).max()
    assert b.max_distance_l1(p) == pytest.approx(brute, rel=1e-12, abs=1e-12)
    assert b.distance_l1(p) <= b.max_distance_l1(p)
