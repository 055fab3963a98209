"""Set-theoretic beacon localization (rrtguard.localization.BeaconLocalizer): containment of the true state."""
import numpy as np
import pytest
from shapely.geometry import Point

from rrtguard.boxes import Box
from rrtguard.localization import BeaconLocalizer, BoxSensor
from rrtguard.systems import draw_disturbance


def _draw(mode):
    return lambda rng, eps: draw_disturbance(rng, eps, mode)


@pytest.mark.parametrize("mode", ["uniform", "corners"])
def test_polygon_and_interval_contain_truth(mode):
    rng = np.random.default_rng(0 if mode == "uniform" else 1)
    loc = BeaconLocalizer(BeaconLocalizer.default_beacons())
    for i in range(600):
        # stay off +-pi by the bearing noise: headings are real numbers in X's range, never wrapped
        x = np.r_[rng.uniform(-50, 50, 2), rng.uniform(-np.pi + 0.05, np.pi - 0.05)]
        prior = None
        if i % 3 == 0:   # a prior box that holds the truth (as the previous certified box does)
            h = rng.uniform(0.05, 2.0, 3)
            prior = Box(x - h * rng.uniform(0, 1, 3), x + h * rng.uniform(0, 1, 3))
        m = loc.measure(x, rng, _draw(mode), prior=prior)
        poly = m.info["polygon"]
        assert poly.covers(Point(x[:2])), (i, x)
        lo, hi = m.info["theta"]
        assert lo <= x[2] <= hi
        assert np.all(m.eps_y >= 0) and np.all(np.abs(x - m.y) <= m.eps_y)
        if prior is not None:   # the prior only ever shrinks the set
            assert np.all(m.y - m.eps_y >= prior.lower - 1e-6) and np.all(m.y + m.eps_y <= prior.upper + 1e-6)


def test_heading_near_pi_is_still_contained():
    rng = np.random.default_rng(3)
    loc = BeaconLocalizer(BeaconLocalizer.default_beacons())
    for th in [np.pi, -np.pi, np.pi - 1e-3, -np.pi + 1e-3]:
        x = np.array([5.0, -7.0, th])
        m = loc.measure(x, rng, _draw("corners"))
        lo, hi = m.info["theta"]
        assert lo <= x[2] <= hi


def test_bound_changes_with_geometry():
    """eps_y is per step: more beacons (or closer ones) give a smaller box; one exact check of sizes' sanity."""
    rng = np.random.default_rng(4)
    few = BeaconLocalizer(BeaconLocalizer.default_beacons(n=3))
    many = BeaconLocalizer(BeaconLocalizer.default_beacons(n=12))
    e_few, e_many = [], []
    for _ in range(50):
        x = np.r_[rng.uniform(-40, 40, 2), rng.uniform(-3, 3)]
        e_few.append(few.measure(x, rng, _draw("uniform")).eps_y)
        e_many.append(many.measure(x, rng, _draw("uniform")).eps_y)
    assert np.median(np.array(e_many)[:, 0]) < np.median(np.array(e_few)[:, 0])
    # positions are pinned to within the range noise scale, headings to within the bearing noise scale
    assert np.max(np.array(e_many)[:, :2]) < 0.5 and np.max(np.array(e_many)[:, 2]) <= np.deg2rad(1.0) + 1e-6


def test_noise_is_clipped_to_its_bound():
    """A draw that exceeds the stated bound is clipped, so containment cannot be broken by the caller."""
    loc = BeaconLocalizer(BeaconLocalizer.default_beacons())
    x = np.array([1.0, 2.0, 0.3])
    m = loc.measure(x, np.random.default_rng(0), lambda rng, eps: 5 * eps)
    assert m.info["polygon"].covers(Point(x[:2]))


def test_bad_input():
    with pytest.raises(ValueError, match="beacons"):
        BeaconLocalizer([[0.0, 1.0]])
    with pytest.raises(ValueError, match="range_noise"):
        BeaconLocalizer([[0, 0], [1, 1]], range_noise=-1)


def test_box_sensor_kept():
    m = BoxSensor([0.1, 0.1]).measure(np.zeros(2), np.random.default_rng(0), _draw("corners"))
    assert np.all(np.abs(m.y) == 0.1)
