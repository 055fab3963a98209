"""The car's learned 8-4 net (rrtguard.learning): training end to end, folding, and the rigorous eps_x bound."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.io import load_model_with_extras
from rrtguard.learning import (
    bound_eps_x,
    car_domain,
    empirical_error,
    load_car_model,
    load_shipped_car_model,
    save_car_model,
    shipped_car_eps_x,
    train_car_model,
)
from rrtguard.learning.car_model import _PASS_OFFSET, _fold
from rrtguard.model import ReluMLP
from rrtguard.systems import CarKinematics

CAR = CarKinematics()
X_PAPER = Box([-50.0, -50.0, -np.pi], [50.0, 50.0, np.pi])
U_PAPER = Box([2.0, -0.6], [5.0, 0.6])


@pytest.fixture(scope="module")
def tiny():
    return train_car_model(CAR, n_train=2000, epochs=2, restarts=1, n_test=20_000, bound_grid=(16, 2, 8),
                           progress=False, seed=3)


def test_tiny_training_writes_a_loadable_model(tiny, tmp_path):
    path = tmp_path / "car.npz"
    save_car_model(tiny, path)
    model, eps = load_car_model(path)
    assert model.hidden_sizes == [8 + 5, 4 + 5]          # 8-4 learned neurons + 5 exact pass-through
    np.testing.assert_array_equal(eps, tiny.eps_x)
    rng = np.random.default_rng(0)
    x, u = X_PAPER.sample(rng, 500), U_PAPER.sample(rng, 500)
    np.testing.assert_array_equal(model.step(x, u), tiny.model.step(x, u))
    _, extras = load_model_with_extras(path)
    assert {"eps_x_empirical_test", "eps_x_empirical_train"} <= set(extras)
    # the rigorous bound dominates both sample maxima
    assert np.all(tiny.eps_x >= tiny.eps_x_test) and np.all(tiny.eps_x >= tiny.eps_x_train)


def test_fold_matches_the_normalised_network():
    rng = np.random.default_rng(1)
    A1, c1 = rng.normal(size=(8, 3)), rng.normal(size=8)
    A2, c2 = rng.normal(size=(4, 8)), rng.normal(size=4)
    A3, c3, B = rng.normal(size=(3, 4)), rng.normal(size=3), rng.normal(size=(3, 3))
    m, sc, osc = np.array([0.0, 3.5, 0.0]), np.array([np.pi, 1.5, 0.6]), np.array([0.5, 0.5, 0.6])
    net = _fold(A1, c1, A2, c2, A3, c3, B, m, sc, osc)
    x, u = X_PAPER.sample(rng, 300), U_PAPER.sample(rng, 300)
    s = (np.c_[x[:, 2:], u] - m) / sc
    h2 = np.maximum(np.maximum(s @ A1.T + c1, 0) @ A2.T + c2, 0)
    expect = x + osc * (h2 @ A3.T + c3 + s @ B.T)
    np.testing.assert_allclose(net.step(x, u), expect, atol=1e-9)


def test_error_is_translation_invariant():
    model = load_shipped_car_model()
    rng = np.random.default_rng(2)
    x, u = X_PAPER.sample(rng, 2000), U_PAPER.sample(rng, 2000)
    x0 = x.copy()
    x0[:, :2] = 0.0
    e = CAR.step(x, u) - model.step(x, u)
    e0 = CAR.step(x0, u) - model.step(x0, u)
    np.testing.assert_allclose(e, e0, atol=1e-12)


def test_shipped_eps_x_covers_100k_fresh_samples():
    model = load_shipped_car_model()
    eps = shipped_car_eps_x()
    rng = np.random.default_rng(12345)
    err = empirical_error(model, CAR, 100_000, rng, X=X_PAPER, U=U_PAPER)
    assert np.all(err <= eps), (err, eps)
    # ... and on the control box grown by eps_u (the actual control may leave U by the actuator noise)
    err_grown = empirical_error(model, CAR, 100_000, rng)
    assert np.all(err_grown <= eps), (err_grown, eps)


def test_shipped_pass_through_neurons_are_exact_on_the_domain():
    model = load_shipped_car_model()
    X, U = car_domain()
    b = model.interval_bounds(np.r_[X.lower, U.lower], np.r_[X.upper, U.upper], outward=True)
    npt = _PASS_OFFSET.size
    assert np.all(b.pre[0][0][-npt:] > 0) and np.all(b.pre[1][0][-npt:] > 0)   # always active: identity


@settings(max_examples=12, deadline=None)
@given(st.floats(-np.pi, np.pi - 0.3), st.floats(0.02, 0.3), st.floats(2.0, 4.5), st.floats(0.05, 0.5),
       st.floats(-0.6, 0.4), st.floats(0.02, 0.2))
def test_bound_dominates_brute_force_on_sub_boxes(t0, tw, v0, vw, d0, dw):
    """On random sub-boxes of Z the bound is >= the largest error over dense samples, and not far above it."""
    model = load_shipped_car_model()
    X = Box([-50.0, -50.0, t0], [50.0, 50.0, t0 + tw])
    U = Box([v0, d0], [v0 + vw, d0 + dw])
    eps, info = bound_eps_x(model, CAR, grid=(8, 4, 8), max_depth=2, X=X, U=U)
    rng = np.random.default_rng(0)
    err = empirical_error(model, CAR, 20_000, rng, X=X, U=U)
    assert np.all(err <= eps)
    assert np.all(info["vertex_max"] <= eps)
    assert np.all(eps - err < 0.01 + 0.05 * err)   # tight enough to be useful


def test_bad_inputs(tmp_path):
    p = tmp_path / "no_eps.npz"
    load_shipped_car_model().save(p)
    with pytest.raises(ValueError, match="no_eps.npz.*eps_x"):
        load_car_model(p)
    with pytest.raises(ValueError, match="pass-through"):
        bound_eps_x(ReluMLP([(np.ones((4, 5)), np.zeros(4)), (np.ones((4, 4)), np.zeros(4)),
                             (np.ones((3, 4)), np.zeros(3))]), CAR)
    with pytest.raises(ValueError, match="no such model file"):
        load_car_model(tmp_path / "missing.npz")


def test_learning_imports_no_system_and_no_torch():
    """rrtguard.learning stands below the systems, the loop, the planner and the guard; torch only when training."""
    import subprocess
    import sys

    code = ("import sys, rrtguard.learning\n"
            "bad = [m for m in sys.modules if m == 'torch' or m.split('.')[:2] in (['rrtguard', 'systems'], "
            "['rrtguard', 'tracking'], ['rrtguard', 'planning'], ['rrtguard', 'control'])]\n"
            "print(bad)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_kinematics_must_look_like_the_car():
    model = load_shipped_car_model()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="kinematics"):
        empirical_error(model, None, 10, rng)
    with pytest.raises(ValueError, match="kinematics.wheelbase"):
        bound_eps_x(model, type("K", (), {"step": CAR.step, "dt": 0.1, "wheelbase": 0.0})())
    with pytest.raises(ValueError, match="kinematics.dt"):
        train_car_model(type("K", (), {"step": CAR.step, "wheelbase": 5.0})(), n_train=10, progress=False)
