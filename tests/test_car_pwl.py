"""The hand-built car net (rrtguard.learning.car_pwl): its error against the docstring's bound and the rigorous
eps_x, on the paper's car and on others (wheelbase, dt, steps); its form is the one ``bound_eps_x`` accepts."""
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.io import load_model_with_extras
from rrtguard.learning import bound_eps_x, car_domain, empirical_error, shipped_car_eps_x
from rrtguard.learning.car_pwl import a_priori_error, car_pwl_net
from rrtguard.systems import CarKinematics

CAR = CarKinematics()


@dataclass
class Car:
    wheelbase: float
    dt: float

    def step(self, x, u):
        return CarKinematics(wheelbase=self.wheelbase, dt=self.dt).step(x, u)


def test_default_net_is_much_tighter_than_the_trained_one():
    """Sampled error within the a-priori bound, which is itself far below the shipped 8-4 net's eps_x."""
    net = car_pwl_net(CAR)
    err = empirical_error(net, CAR, 100_000, np.random.default_rng(0))
    bound = a_priori_error(CAR)
    assert np.all(err <= bound)
    assert np.all(bound < shipped_car_eps_x() / 5)
    assert np.all(err > bound / 20)       # the bound is not vacuous: the net really approximates to this order


@settings(max_examples=12, deadline=None)
@given(st.floats(1.0, 8.0), st.floats(0.02, 0.3), st.floats(0.05, 0.6), st.floats(0.05, 0.4), st.floats(0.2, 1.5),
       st.integers(0, 2**31 - 1))
def test_error_within_the_a_priori_bound_on_other_cars(wheelbase, dt, h_angle, h_delta, h_square, seed):
    car = Car(wheelbase=wheelbase, dt=dt)
    net = car_pwl_net(car, h_angle, h_delta, h_square)
    X, U = car_domain()
    rng = np.random.default_rng(seed)
    x, u = X.sample(rng, 20_000), U.sample(rng, 20_000)
    # the corners of U too: v and delta at their extremes put v +- c at the squares' node ranges' ends
    u[:4] = [[U.lower[0], U.lower[1]], [U.lower[0], U.upper[1]], [U.upper[0], U.lower[1]], [U.upper[0], U.upper[1]]]
    err = np.abs(car.step(x, u) - net.step(x, u)).max(axis=0)
    assert np.all(err <= a_priori_error(car, h_angle, h_delta, h_square) * (1 + 1e-9) + 1e-12)


def test_rigorous_bound_holds():
    """bound_eps_x takes the net (pass-through form) and bounds every sampled error; even this coarse net's bound
    is under half the trained net's."""
    h = (0.4, 0.3, 1.0)                   # coarse steps: a small net, a quick bound
    net = car_pwl_net(CAR, *h)
    eps, info = bound_eps_x(net, CAR, grid=(64, 4, 16), max_depth=1)
    err = empirical_error(net, CAR, 100_000, np.random.default_rng(1))
    assert np.all(err <= eps)
    assert np.all(info["vertex_max"] <= eps)
    assert np.all(eps < shipped_car_eps_x() / 2)


def test_pass_through_neurons_keep_position_exact(tmp_path):
    """px, py enter only through the exact pass-through: f(x + (a, b, 0), u) - f(x, u) = (a, b, 0) exactly on X."""
    net = car_pwl_net(CAR, 0.3, 0.3, 0.8)
    X, U = car_domain()
    rng = np.random.default_rng(2)
    x, u = X.sample(rng, 500), U.sample(rng, 500)
    shift = np.zeros_like(x)
    shift[:, :2] = 0.5
    x = np.clip(x, X.lower + 1, X.upper - 1)
    np.testing.assert_allclose(net.step(x + shift, u) - net.step(x, u), shift, atol=1e-12)
    path = tmp_path / "pwl.npz"
    net.save(path, eps_x=np.ones(3))
    back, extras = load_model_with_extras(path)
    np.testing.assert_array_equal(back.step(x, u), net.step(x, u))


@pytest.mark.parametrize("field,value", [("h_angle", 0.0), ("h_delta", -1.0), ("h_square", float("nan"))])
def test_bad_steps_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        car_pwl_net(CAR, **{field: value})
