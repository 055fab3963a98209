"""The car's k-step set with the increment table (issue 23): the hand-built car net passes the state through, the
search and the certificate use the table's boxes, and the theorem holds by sampling on the true kinematic car.

A 40 m square with a 4 m post, the heading wrapped; the car cannot stop (v >= 2 m/s) and turns on a 7.3 m radius
at full lock, so it must circle for ever inside C."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from invariant_rollouts import rollouts

import rrtguard.control.increments as increments
from rrtguard.boxes import Box
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.control.invariant_image import Images
from rrtguard.learning.car_pwl import car_pwl_net
from rrtguard.systems import CarKinematics

CAR = CarKinematics()
NET = car_pwl_net(CAR)
X = Box([-20.0, -20.0, -np.pi], [20.0, 20.0, np.pi])
U = Box([2.0, -0.6], [5.0, 0.6])
EPS_X = np.array([0.0036, 0.0037, 0.0009])   # above the net's rigorous bound (0.0035, 0.0036, 0.0009)
EPS_U = np.array([0.01, np.deg2rad(0.5)])
EPS_Y = np.array([0.02, 0.02, 0.002])
POST = Box([-2.0, -2.0, -np.pi], [2.0, 2.0, np.pi])


@pytest.fixture(scope="module")
def C():
    old = increments.DEFAULT_BINS
    increments.DEFAULT_BINS = 256      # a coarser table: the test's set in half a minute
    try:
        yield InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(24, 24, 24), controls=3, steps=10,
                                   periodic=(2,), progress=False)
    finally:
        increments.DEFAULT_BINS = old


def wrap(x):
    x = np.array(x, float)
    x[2] = -np.pi + np.mod(x[2] + np.pi, 2 * np.pi)
    return x


def test_the_set_uses_the_table_and_holds_half_the_square(C):
    img = Images(NET, X, U, EPS_X, EPS_U, (2,))
    img.use_grid(C.controls)
    assert img.table is not None and img.table.T == (0, 1)
    assert C.volume_fraction > 0.4
    assert C.contains([-15.0, 0.0, np.pi / 2]) and not C.contains([0.0, 0.0, 0.0])
    assert C.verify(NET, U, EPS_X, EPS_U, [POST]) == []


@pytest.mark.parametrize("mode", ["uniform", "corners"])
def test_the_theorem_on_the_true_car(C, mode):
    """States sampled in C, measurements anywhere within eps_y, the true kinematic car (its gap to the net is within
    eps_x): never out of certified controls, never unsafe, inside every certified box, back in C within k steps,
    for 300 steps (60 m, several laps)."""
    rng = np.random.default_rng(3 if mode == "uniform" else 4)
    truth = lambda x, u, wx: CAR.step(x, u)   # noqa: E731
    out = rollouts(C, NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], rng, 6, 300, mode=mode, truth=truth, wrap=wrap)
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
    assert out["steps"] == 6 * 300 and out["witness"] > 0


def test_a_guard_that_does_not_wrap_refuses_a_set_that_does(C):
    """Online the guard's boxes do not wrap the heading, so a witness across the seam would not certify there: the
    guard says so when it is built, instead of a run stuck at theta = pi."""
    with pytest.raises(ValueError, match="wraps state dims"):
        SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)


def test_plan_and_track_refuses_a_wrapping_set_before_planning(C, tmp_path, capsys):
    """A map whose [guard] invariant wraps the heading: exit 2, one line naming the file and field, nothing written."""
    from rrtguard.cli import main

    C.save(tmp_path / "C.npz")
    text = (Path(__file__).resolve().parents[1] / "maps" / "car_maze_wrapped.toml").read_text()
    (tmp_path / "map.toml").write_text(text + '\n[guard]\ninvariant = "C.npz"\n')
    out = tmp_path / "run"
    assert main(["plan-and-track", str(tmp_path / "map.toml"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "C.npz: [guard] invariant: the set wraps state dims [2]" in err[0]
    assert not out.exists()
