"""The car's learned dynamics net (paper section 5): its layout, the car's true increment, and its model file.

Architecture (a plain ``ReluMLP`` on raw z = [px, py, theta, v, delta]):

* hidden layer 1 = 8 learned neurons that see only (theta, v, delta) + 5 exact pass-through neurons
  ReLU(z_j + offset_j), offsets (100, 100, 2 pi, 10, 2) (``_PASS_OFFSET``): active on a wide margin around
  X x U, so they are the identity there, like the robot net's neurons (which pass x and u through too);
* hidden layer 2 = 4 learned neurons (fed by the 8 learned ones) + the 5 pass-through neurons copied;
* output = (px, py, theta) from the pass-through minus offsets + a linear read-out of the 4 learned
  neurons + a linear term in (theta, v, delta) read from the pass-through neurons.

The pass-through neurons are stable on the whole domain, so the guard's MILP needs no binaries for them.
The car is translation-invariant in (px, py) (x+ - x depends only on theta, v, delta), so the learned part
fits g(theta, v, delta) = x+ - x (``true_increment``), and the error f - f~ is independent of (px, py).
Input/output normalisation is folded into the weights (``_fold``).

The car's true kinematics come in as an argument (``kinematics``: any object with ``.step(x, u)``,
``.wheelbase`` and ``.dt``, e.g. ``rrtguard.systems.CarKinematics()``), so this package imports no system.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from ..boxes import Box
from ..io import load_npz
from ..model import ReluMLP

__all__ = ["SHIPPED_MODEL", "car_domain", "true_increment", "check_kinematics", "save_car_model", "load_car_model",
           "load_shipped_car_model", "shipped_car_eps_x"]

SHIPPED_MODEL = "car_8_4.npz"
#: pass-through neuron biases for (px, py, theta, v, delta): each ReLU(z_j + offset_j) is exactly z_j + offset_j
#: for z_j > -offset_j, a wide margin around X x U
_PASS_OFFSET = np.array([100.0, 100.0, 2.0 * np.pi, 10.0, 2.0])
_N_LEARNED = (8, 4)


_CAR_EPS_U = (0.01, float(np.deg2rad(0.5)))   # the paper's actuator bound: 0.01 m/s, 0.5 deg


def car_domain(eps_u=_CAR_EPS_U) -> tuple[Box, Box]:
    """(X, U (+) W_u) of section 5: the state box, and the control box grown by the actuator bound.

    The actual control u~ + w_u may leave U by eps_u (the guard clips U_k to U, but a simulator that
    does not clip would still be covered), so training and the eps_x bound use the grown box.
    """
    X = Box([-50.0, -50.0, -np.pi], [50.0, 50.0, np.pi])
    U = Box([2.0, -0.6], [5.0, 0.6]).grow(np.asarray(eps_u, dtype=np.float64))
    return X, U


def check_kinematics(kinematics) -> None:
    """ValueError unless ``kinematics`` looks like the car: ``.step(x, u)`` and positive ``.wheelbase``, ``.dt``."""
    if not callable(getattr(kinematics, "step", None)):
        raise ValueError(f"kinematics: need an object with .step(x, u), .wheelbase and .dt "
                         f"(e.g. rrtguard.systems.CarKinematics()), got {kinematics!r}")
    for name in ("wheelbase", "dt"):
        value = getattr(kinematics, name, None)
        if not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"kinematics.{name} must be a number > 0, got {value!r}")


def true_increment(kinematics, tvd: np.ndarray) -> np.ndarray:
    """g(theta, v, delta) = x+ - x of the kinematic bicycle (eq. car model, section 5), shape (N, 3).

    Written out from ``kinematics.dt`` and ``.wheelbase`` rather than as step(x, u) - x, so theta's
    increment carries no cancellation error."""
    th, v, d = tvd[:, 0], tvd[:, 1], tvd[:, 2]
    ds = v * kinematics.dt * np.cos(d)
    return np.stack([ds * np.cos(th), ds * np.sin(th), v * kinematics.dt / kinematics.wheelbase * np.sin(d)], axis=-1)


def full_input(tvd: np.ndarray) -> np.ndarray:
    """z = [px, py, theta, v, delta] with px = py = 0."""
    return np.concatenate([np.zeros((tvd.shape[0], 2)), tvd], axis=1)


def _fold(A1, c1, A2, c2, A3, c3, B, in_mean, in_scale, out_scale) -> ReluMLP:
    """Fold normalisation and the pass-through neurons into one raw-input ReluMLP (see module docstring).

    Learned part in normalised units: s = (tvd - in_mean) / in_scale, h1 = relu(A1 s + c1),
    h2 = relu(A2 h1 + c2), g = out_scale * (A3 h2 + c3 + B s); B s is read from the pass-through neurons.
    """
    n1, n2, npt = A1.shape[0], A2.shape[0], _PASS_OFFSET.size
    W1 = np.zeros((n1 + npt, 5))
    W1[:n1, 2:5] = A1 / in_scale
    b1 = np.zeros(n1 + npt)
    b1[:n1] = c1 - (A1 / in_scale) @ in_mean
    W1[n1:, :] = np.eye(npt)
    b1[n1:] = _PASS_OFFSET
    W2 = np.zeros((n2 + npt, n1 + npt))
    W2[:n2, :n1] = A2
    b2 = np.zeros(n2 + npt)
    b2[:n2] = c2
    W2[n2:, n1:] = np.eye(npt)
    W3 = np.zeros((3, n2 + npt))
    W3[:, :n2] = out_scale[:, None] * A3
    W3[:, n2:n2 + 3] = np.eye(3)
    # s_j = (h_j - offset_j - in_mean_j) / in_scale_j on the pass-through neurons of theta, v, delta
    W3[:, n2 + 2:] += out_scale[:, None] * B / in_scale[None, :]
    b3 = (out_scale * c3 - _PASS_OFFSET[:3]
          - out_scale * (B @ ((_PASS_OFFSET[2:] + in_mean) / in_scale)))
    return ReluMLP([(W1, b1), (W2, b2), (W3, b3)], name="car 8-4 net")


# -- files ----------------------------------------------------------------------------------------------

def save_car_model(result, path) -> None:
    """Write a ``TrainResult``'s net (W0, b0, ...) plus eps_x (the rigorous bound) and the empirical maxima."""
    result.model.save(path, eps_x=result.eps_x, eps_x_empirical_train=result.eps_x_train,
                      eps_x_empirical_test=result.eps_x_test)


def load_car_model(path) -> tuple[ReluMLP, np.ndarray]:
    """(model, eps_x) from a car model file; a ValueError names the file when eps_x is missing or bad."""
    model, extras = load_npz(path)
    model.check_io(3, 2, where=str(path))
    if "eps_x" not in extras:
        raise ValueError(f"{path}: no array eps_x (the model error bound) in the car model file")
    eps = np.asarray(extras["eps_x"], dtype=np.float64).reshape(-1)
    if eps.shape != (3,) or not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError(f"{path}: eps_x must be 3 finite numbers >= 0, got {eps.tolist()}")
    return model, eps


def _shipped_path() -> Path:
    return Path(str(resources.files("rrtguard") / "data" / SHIPPED_MODEL))


def load_shipped_car_model() -> ReluMLP:
    """The trained 8-4 car net shipped in ``rrtguard/data/car_8_4.npz`` (made by ``scripts/train_car.py``)."""
    return load_car_model(_shipped_path())[0]


def shipped_car_eps_x() -> np.ndarray:
    """The rigorous eps_x stored with the shipped car net."""
    return load_car_model(_shipped_path())[1]
