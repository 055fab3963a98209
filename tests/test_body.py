"""The car body and the heading-binned obstacle growth (rrtguard.body): soundness against shapely."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box as sbox

from rrtguard.body import CarBody, guard_obstacles, rotated_extent
from rrtguard.boxes import Box

X = Box([-50.0, -50.0, -np.pi], [50.0, 50.0, np.pi])


def test_outline_dimensions():
    body = CarBody()
    o = body.outline()
    assert o.shape == (4, 2)
    assert np.ptp(o[:, 0]) == pytest.approx(7.0) and np.ptp(o[:, 1]) == pytest.approx(2.0)
    assert body.polygon([3.0, -2.0, 0.7]).area == pytest.approx(14.0)
    # the rear-axle centre sits 1 m from the rear edge, on the centre line
    assert body.polygon([0.0, 0.0, 0.0]).bounds == pytest.approx((-1.0, -1.0, 6.0, 1.0))


@settings(max_examples=200, deadline=None)
@given(st.floats(-4.0, 4.0), st.floats(0.0, 2.0))
def test_rotated_extent_covers_sampled_headings(ta, width):
    body = CarBody()
    tb = ta + width
    lo, hi = rotated_extent(body.outline(), ta, tb)
    for th in np.linspace(ta, tb, 101):
        c, s = np.cos(th), np.sin(th)
        pts = body.outline() @ np.array([[c, -s], [s, c]]).T
        assert np.all(pts >= lo) and np.all(pts <= hi)
    # tight: the extent is attained up to the sampling of the headings (and the tiny outward pad)
    fine = np.linspace(ta, tb, 4001)
    allpts = np.concatenate([body.outline() @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T
                             for t in fine])
    assert np.allclose(allpts.min(axis=0), lo, atol=1e-4) and np.allclose(allpts.max(axis=0), hi, atol=1e-4)


def test_bad_input():
    with pytest.raises(ValueError, match="width"):
        CarBody(width=0.0)
    with pytest.raises(ValueError, match="n_bins"):
        guard_obstacles([], X, CarBody(), n_bins=0)
    with pytest.raises(ValueError, match="planar"):
        guard_obstacles([X], X, CarBody())


def test_growth_is_sound_random_boxes():
    """Random state boxes disjoint from every grown obstacle never hold a state whose body meets an obstacle."""
    rng = np.random.default_rng(1)
    body = CarBody()
    checked = 0
    for _ in range(60):
        obstacles = []
        for _ in range(3):
            c = rng.uniform(-40, 40, 2)
            h = rng.uniform(0.5, 6.0, 2)
            obstacles.append(Box(c - h, c + h))
        n_bins = int(rng.choice([1, 4, 12, 36]))
        grown = guard_obstacles(obstacles, X, body, n_bins=n_bins)
        shapes = [sbox(o.lower[0], o.lower[1], o.upper[0], o.upper[1]) for o in obstacles]
        for _ in range(40):
            c = np.r_[rng.uniform(-48, 48, 2), rng.uniform(-3.0, 3.0)]
            h = np.r_[rng.uniform(0, 1.5, 2), rng.uniform(0, 0.4)]
            b = Box(np.maximum(c - h, X.lower), np.minimum(c + h, X.upper))
            if not all(b.is_disjoint(g) for g in grown):
                continue
            checked += 1
            states = np.concatenate([b.sample(rng, 30), b.corners()])
            for s in states:
                poly = body.polygon(s)
                assert not any(poly.intersects(o) for o in shapes), (s, obstacles)
    assert checked > 200


def test_growth_is_not_vacuous():
    """States whose body touches the obstacle are always inside some grown box (and more bins are tighter)."""
    rng = np.random.default_rng(2)
    body = CarBody()
    o = Box([-3.0, -3.0], [3.0, 3.0])
    shape = sbox(-3, -3, 3, 3)
    g4 = guard_obstacles([o], X, body, n_bins=4)
    g36 = guard_obstacles([o], X, body, n_bins=36)
    vol = lambda boxes: sum(np.prod(b.width) for b in boxes)
    assert vol(g36) < vol(g4)
    hits = 0
    for s in np.c_[rng.uniform(-12, 12, (3000, 2)), rng.uniform(-np.pi, np.pi, 3000)]:
        if body.polygon(s).intersects(shape):
            hits += 1
            assert any(g.contains(s) for g in g36) and any(g.contains(s) for g in g4)
    assert hits > 100
