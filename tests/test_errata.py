"""The paper's errata, each built in its corrected form (README, 'Errata in the paper')."""
import numpy as np
from conftest import ROBOT_MAZE

from rrtguard import Box, ReluMLP, SafetyGuard
from rrtguard.model import robot_net
from rrtguard.systems import CarKinematics, load_scenario

X = Box([-1, -1], [10, 10])
U = Box([-0.25, -0.25], [0.25, 0.25])
EPS = [0.05, 0.05]


def test_robot_control_box_is_symmetric():
    sc = load_scenario(str(ROBOT_MAZE))
    assert np.array_equal(sc.control_box.lower, [-0.25, -0.25]) and np.array_equal(sc.control_box.upper, [0.25, 0.25])


def test_printed_robot_net_is_constant_but_the_corrected_one_is_x_plus_u():
    rng = np.random.default_rng(0)
    z = np.hstack([rng.uniform(-1, 10, (500, 2)), rng.uniform(-0.25, 0.25, (500, 2))])
    printed = ReluMLP([(np.eye(4), -50 * np.ones(4)), (np.hstack([-np.eye(2), -np.eye(2)]), 100 * np.ones(2))])
    assert np.allclose(printed(z), 100.0)                       # as printed: everything maps to 100
    assert np.allclose(robot_net()(z), z[:, :2] + z[:, 2:], atol=1e-12)


def test_car_row_two_uses_py():
    car = CarKinematics()
    rng = np.random.default_rng(1)
    for _ in range(100):
        x = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi)])
        u = np.array([rng.uniform(2, 5), rng.uniform(-0.6, 0.6)])
        nxt = car.step(x, u)
        assert np.isclose(nxt[1], x[1] + u[0] * 0.1 * np.sin(x[2]) * np.cos(u[1]))
        assert np.isclose(nxt[0], x[0] + u[0] * 0.1 * np.cos(x[2]) * np.cos(u[1]))
        assert np.isclose(nxt[2], x[2] + u[0] * 0.1 / 5.0 * np.sin(u[1]))


def test_stable_neurons_need_no_binaries_and_paper_counts_three():
    obstacles = [Box([4, 4], [5, 5]), Box([7, 0], [8, 3])]
    fast = SafetyGuard(robot_net(), state_box=X, control_box=U, eps_x=EPS, eps_u=EPS, obstacles=obstacles)
    paper = SafetyGuard(robot_net(), state_box=X, control_box=U, eps_x=EPS, eps_u=EPS, obstacles=obstacles,
                        encoding="paper", prefilter=False)  # the paper's MILP has every obstacle in it
    y, ref = np.array([4.5, 3.6]), np.array([4.5, 3.0])
    rf, rp = fast.solve(y, EPS, ref), paper.solve(y, EPS, ref)
    assert rf.status == rp.status == "optimal"
    assert abs(rf.objective - rp.objective) < 1e-6
    # paper: 3 per hidden neuron (4), 2 per control dim (delta_a, delta_b), 2 per state dim per obstacle
    assert rp.n_binaries == 3 * 4 + 2 * 2 + 2 * 2 * len(obstacles)
    # fast: every neuron of the robot net is stable, so at most the clipping and the nearby obstacle's binaries
    assert rf.n_binaries <= 2 * 2 + 2 * 2 * rf.n_obstacles < rp.n_binaries


def test_state_box_enforced_with_obstacles_present():
    # a reference far outside X on a map with obstacles: the box must still stay inside X
    obstacles = [Box([2, 2], [3, 3])]
    for enc in ("fast", "paper"):
        g = SafetyGuard(robot_net(), state_box=X, control_box=U, eps_x=EPS, eps_u=EPS, obstacles=obstacles,
                        encoding=enc)
        r = g.solve([9.8, 9.8], EPS, [14.0, 14.0])
        assert r.status == "optimal"
        assert X.contains_box(r.box) and r.box.upper.max() <= 10.0
        assert np.all(r.box.upper > 9.8)  # it did move toward the reference, up to the edge
