"""The reachability-guided RRT and Dijkstra: feasible edges, safe nodes, the goal reached, shortest paths."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import CAR_MAZE, ROBOT_MAZE, map_text
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.model import robot_net
from rrtguard.planning import PlanningError, PlanResult, dijkstra_path, edge_weights_l1, tree_path
from rrtguard.planning.rrt import ReachTree, SafeSet, control_grid
from rrtguard.systems import CarPlatform, load_scenario, make_platform


def plan(sc, model, seed=0, **kw):
    """Plan through the scenario's platform (its planner defaults and body filter), with ``model``."""
    return make_platform(sc, model).plan(seed=seed, **kw)
MAZE = ROBOT_MAZE

SMALL = map_text("small_square.toml")


def check_tree(sc, model, r: PlanResult, clearance: float, goal_tol: float):
    """Every edge dynamically feasible, every node safe, the path from start to the goal node."""
    U, X = sc.control_box, sc.state_box
    assert r.n_nodes == len(r.nodes) and r.n_edges == len(r.edges) == r.n_nodes - 1
    assert np.all(U.contains(r.controls))
    pred = model.step(r.nodes[r.edges[:, 0]], r.controls)
    np.testing.assert_allclose(pred, r.nodes[r.edges[:, 1]], atol=1e-9, rtol=0)
    # safe set, checked with Box rather than the planner's SafeSet: in X, outside every closed obstacle
    assert np.all(X.contains(r.nodes))
    for o in sc.obstacles:
        assert not np.any(o.contains(r.nodes[:, :2]))
    # the clearance holds for every node but the start (given) and the goal node (the goal itself)
    inner = [k for k in range(1, r.n_nodes) if k != r.path[-1]]
    shrunk = Box(X.lower[:2] + clearance, X.upper[:2] - clearance)
    assert np.all(shrunk.contains(r.nodes[inner, :2]))
    for o in sc.obstacles:
        assert not np.any(o.grow([clearance] * 2).contains(r.nodes[inner, :2]))
    # the path: start ... goal node along tree edges; reference = waypoints after the start
    assert r.path[0] == 0
    np.testing.assert_array_equal(r.nodes[0], sc.start)
    edge_set = set(map(tuple, r.edges.tolist()))
    assert all((a, b) in edge_set for a, b in zip(r.path[:-1], r.path[1:]))
    np.testing.assert_array_equal(r.reference, r.nodes[r.path[1:]])
    g = r.nodes[r.path[-1]]
    assert np.abs(g[:2] - sc.goal).sum() <= goal_tol
    # the goal is in the reachable set of the last tree node before it (interval box of f~({x}, U))
    x = r.nodes[r.path[-2]]
    lo, hi = model.interval_bounds(np.r_[x, U.lower], np.r_[x, U.upper], outward=True).output
    assert np.all(lo[:2] <= g[:2]) and np.all(g[:2] <= hi[:2])


@pytest.fixture(scope="module")
def maze():
    return load_scenario(MAZE)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_robot_maze_plans(maze, seed):
    model = robot_net()
    r = plan(maze, model, seed=seed, time_limit=60)
    assert r.solved
    check_tree(maze, model, r, clearance=0.2, goal_tol=1e-9)
    # the goal is reached exactly for the robot (f~ = x + u)
    np.testing.assert_allclose(r.nodes[r.path[-1]], maze.goal, atol=1e-12)
    # Dijkstra's path is the tree's unique route (walk the parents), and its cost is the stated length
    assert list(r.path) == tree_path(r.parents, int(r.path[-1]))
    w = edge_weights_l1(r.nodes, r.edges)
    on_path = {(a, b) for a, b in zip(r.path[:-1], r.path[1:])}
    cost = sum(wk for (a, b), wk in zip(r.edges.tolist(), w) if (a, b) in on_path)
    assert r.path_length_l1 == pytest.approx(cost, abs=1e-9)


def test_seeded_runs_reproducible(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    sc = load_scenario(p)
    a, b, c = (plan(sc, robot_net(), seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a.nodes, b.nodes)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.n_nodes != c.n_nodes or not np.array_equal(a.nodes, c.nodes)


@pytest.mark.parametrize("seed", [0, 1])
def test_grid_steering_on_small_map(tmp_path, seed):
    """The general (car) steering mode -- nearest sampled reachable point -- also gives a feasible tree."""
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    sc = load_scenario(p)
    model = robot_net()
    r = plan(sc, model, seed=seed, steer="grid", goal_tolerance=0.3, clearance=0.1)
    check_tree(sc, model, r, clearance=0.1, goal_tol=0.3)
    # every edge's control is one of the grid controls
    G = control_grid(sc.control_box, 5)
    assert all(np.any(np.all(G == u, axis=1)) for u in r.controls)


def test_closed_route_raises_planning_error(tmp_path):
    text = (SMALL + "[[obstacles]]\nlower = [-1.0, 0.7]\nupper = [0.7, 0.9]\n"
            "[[obstacles]]\nlower = [0.7, -1.0]\nupper = [0.9, 0.9]\n")
    p = tmp_path / "closed.toml"
    p.write_text(text)
    sc = load_scenario(p)
    with pytest.raises(PlanningError, match="no path to the goal") as ei:
        plan(sc, robot_net(), seed=0, time_limit=20, max_nodes=800)
    part = ei.value.partial
    assert part is not None and not part.solved and part.n_nodes >= 800 and list(part.path) == [0]
    # no node got inside the walled-off corner
    assert not np.any((part.nodes[:, 0] < 0.7) & (part.nodes[:, 1] < 0.7))


def test_clearance_too_large_is_an_error(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    with pytest.raises(PlanningError, match="clearance"):
        plan(load_scenario(p), robot_net(), clearance=4.0)


def test_plan_json_round_trip_and_plot(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    sc = load_scenario(p)
    r = plan(sc, robot_net(), seed=3)
    d = json.loads(json.dumps(r.to_json()))
    for k in ("nodes", "edges", "controls", "path", "reference"):
        assert k in d
    back = PlanResult.from_json(d)
    np.testing.assert_array_equal(back.nodes, r.nodes)
    np.testing.assert_array_equal(back.parents, r.parents)
    np.testing.assert_array_equal(back.reference, r.reference)
    from rrtguard.plotting import plot_plan

    out = plot_plan(make_platform(sc), r, tmp_path / "plan.png")
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- the OMPL planner reads its query from the problem definition -------------------------------------------------

def _ompl_setup(X: Box, U: Box, obstacles):
    """A bare oc.SimpleSetup for the robot net, as plan() builds it, and its ReachTree."""
    from ompl import base as ob
    from ompl import control as oc

    model = robot_net()
    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    b.low, b.high = X.lower.tolist(), X.upper.tolist()
    space.setBounds(b)
    cspace = oc.RealVectorControlSpace(space, 2)
    cb = ob.RealVectorBounds(2)
    cb.low, cb.high = U.lower.tolist(), U.upper.tolist()
    cspace.setBounds(cb)
    ss = oc.SimpleSetup(cspace)
    safe = SafeSet(X, obstacles, 0.1)
    ss.setStateValidityChecker(lambda s: bool(SafeSet(X, obstacles).contains_point([s[0], s[1]])))

    def propagate(s, u, duration, result):   # f~ = x + u
        result[0], result[1] = s[0] + u[0], s[1] + u[1]

    ss.setStatePropagator(propagate)
    si = ss.getSpaceInformation()
    si.setPropagationStepSize(1.0)
    si.setMinMaxControlDuration(1, 1)
    tree = ReachTree(model, U, safe, SafeSet(X, obstacles), control_grid(U, 5), steer="clip")
    return ss, si, tree


def test_ompl_planner_reads_start_and_goal_from_the_problem_definition():
    from ompl import base as ob

    from rrtguard.planning.ompl_planner import ReachabilityGuidedRRT

    X, U = Box([-1.0, -1.0], [6.0, 6.0]), Box([-0.25, -0.25], [0.25, 0.25])
    ss, si, tree = _ompl_setup(X, U, [Box([1.0, 1.0], [4.0, 4.0])])
    start, goal = si.allocState(), si.allocState()
    start[0], start[1], goal[0], goal[1] = 5.5, 0.5, 0.5, 5.0     # not the SMALL map's start and goal
    ss.setStartAndGoalStates(start, goal, 1e-6)
    planner = ReachabilityGuidedRRT(si, tree, np.random.default_rng(0), goal_bias=0.1, extend=10, max_nodes=20_000)
    ss.setPlanner(planner)
    status = ss.solve(30.0)
    assert status == ob.PlannerStatus.EXACT_SOLUTION and planner.goal_node >= 0
    np.testing.assert_array_equal(tree.X[0], [5.5, 0.5])                  # the root is the pdef's start
    np.testing.assert_allclose(tree.X[planner.goal_node], [0.5, 5.0], atol=1e-12)
    path = ss.getSolutionPath()                                            # published back into the pdef
    states = path.getStates()
    assert [states[0][0], states[0][1]] == [5.5, 0.5]
    np.testing.assert_allclose([states[-1][0], states[-1][1]], [0.5, 5.0], atol=1e-12)
    assert len(path.getControls()) == len(states) - 1


def test_ompl_planner_parameters_are_checked():
    from rrtguard.planning.ompl_planner import ReachabilityGuidedRRT

    ss, si, tree = _ompl_setup(Box([-1.0, -1.0], [6.0, 6.0]), Box([-0.25, -0.25], [0.25, 0.25]), [])
    planner = ReachabilityGuidedRRT(si, tree, np.random.default_rng(0))
    planner.goal_bias, planner.extend, planner.max_nodes = 0.5, 3, 100
    assert (planner.goal_bias, planner.extend, planner.max_nodes) == (0.5, 3, 100)
    np.testing.assert_array_equal(planner.sample_box.lower, [-1.0, -1.0])   # from the state space's bounds
    with pytest.raises(ValueError, match="goal_bias"):
        planner.goal_bias = 1.5
    with pytest.raises(ValueError, match="extend"):
        planner.extend = 0
    with pytest.raises(ValueError, match="max_nodes"):
        planner.max_nodes = 2.5


def test_start_inside_the_clearance_still_plans(tmp_path):
    """The start is exempt from the planner's clearance (OMPL's checker is X minus the obstacles only)."""
    p = tmp_path / "tight.toml"
    p.write_text(SMALL.replace("start = [5.0, 5.0]", "start = [4.05, 4.05]"))
    sc = load_scenario(p)
    r = plan(sc, robot_net(), seed=0, time_limit=30)
    np.testing.assert_array_equal(r.nodes[0], [4.05, 4.05])
    check_tree(sc, robot_net(), r, clearance=0.2, goal_tol=1e-9)


# -- Shkolnik's selection rule against a direct computation --------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_selection_rule_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    U = Box([-0.25, -0.25], [0.25, 0.25])
    X = Box([-1, -1], [10, 10])
    obs = [Box([3, 3], [4, 6])]
    safe = SafeSet(X, obs, 0.0)
    tree = ReachTree(robot_net(), U, safe, safe, control_grid(U, 5), steer="clip")
    pts = rng.uniform(-1, 10, size=(rng.integers(1, 30), 2))
    for p in pts[safe.contains(pts)]:
        tree.add(p, -1, None)
    if tree.n == 0:
        return
    q = rng.uniform(-1, 10, size=2)
    i, d_reach, d_node = tree.select(q)
    P = tree.X[: tree.n]
    dn = np.abs(P - q).sum(axis=1)
    dr = np.array([Box(x + U.lower, x + U.upper).distance_l1(q) for x in P])
    ok = dr < dn          # every robot node here has some safe grid point (obstacle is small)
    if not ok.any():
        assert i == -1
    else:
        assert ok[i] and dr[i] == pytest.approx(dr[ok].min(), abs=1e-12)
        # the steered node is the exact nearest point of the reachable box and is f~(x_i, u)
        new = tree.steer_from(i, q, d_node)
        if new is not None and safe.contains(np.clip(q, P[i] + U.lower, P[i] + U.upper)):
            np.testing.assert_allclose(new[0], np.clip(q, P[i] + U.lower, P[i] + U.upper), atol=1e-12)
            np.testing.assert_allclose(new[0], P[i] + new[1], atol=1e-12)


# -- Dijkstra against brute force on small graphs with shortcuts ---------------------------------------------------

def brute_force(n, edges, w, s, t):
    best = np.inf
    adj = {}
    for (a, b), c in zip(edges, w):
        adj.setdefault(a, []).append((b, c))

    def dfs(v, seen, cost):
        nonlocal best
        if v == t:
            best = min(best, cost)
            return
        for b, c in adj.get(v, []):
            if b not in seen:
                dfs(b, seen | {b}, cost + c)

    dfs(s, {s}, 0.0)
    return best


def test_dijkstra_takes_the_shortcut():
    # 0 -> 1 -> 2 -> 3 costs 3; the shortcut 0 -> 2 (1.5) makes 0 -> 2 -> 3 cost 2.5; 0 -> 3 direct costs 4
    edges = np.array([[0, 1], [1, 2], [2, 3], [0, 2], [0, 3]])
    w = np.array([1.0, 1.0, 1.0, 1.5, 4.0])
    path, cost = dijkstra_path(4, edges, w, 0, 3)
    assert path == [0, 2, 3] and cost == pytest.approx(2.5)
    with pytest.raises(ValueError, match="cannot be reached"):
        dijkstra_path(4, edges, w, 3, 0)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_dijkstra_matches_brute_force(data):
    n = data.draw(st.integers(2, 7))
    pairs = [(a, b) for a, b in itertools.product(range(n), repeat=2) if a != b]
    chosen = data.draw(st.lists(st.sampled_from(pairs), max_size=18))   # duplicates = parallel edges
    w = data.draw(st.lists(st.floats(0.0, 10.0), min_size=len(chosen), max_size=len(chosen)))
    s, t = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, n - 1))
    edges = np.array(chosen, dtype=np.int64).reshape(-1, 2)
    ref = 0.0 if s == t else brute_force(n, chosen, w, s, t)
    if not np.isfinite(ref):
        with pytest.raises(ValueError):
            dijkstra_path(n, edges, np.array(w), s, t)
        return
    path, cost = dijkstra_path(n, edges, np.array(w), s, t)
    assert cost == pytest.approx(ref, abs=1e-9)
    assert path[0] == s and path[-1] == t
    # the returned path is made of edges whose weights add up to the cost
    best = {}
    for (a, b), c in zip(chosen, w):
        best[(a, b)] = min(best.get((a, b), np.inf), c)
    assert sum(best[(a, b)] for a, b in zip(path[:-1], path[1:])) == pytest.approx(cost, abs=1e-9)


def test_edge_weights_are_l1_over_positions():
    nodes = np.array([[0.0, 0.0, 5.0], [1.0, -2.0, -5.0]])
    np.testing.assert_allclose(edge_weights_l1(nodes, np.array([[0, 1]])), [3.0])


# -- the car: heading metric, grid steering, whole-body clearance -------------------------------------------------

CAR_SMALL = map_text("car_small.toml")


class TrueCar:
    """The car's true kinematics behind the planner's model interface (step + interval_bounds): lets the car
    planning path be tested without a trained net (the planner uses only the reachable points for the car)."""

    name, n_in, n_out = "true car", 5, 3

    def __init__(self):
        from rrtguard.systems import CarKinematics

        self.car = CarKinematics()

    def check_io(self, n_x, n_u, where=""):
        assert (n_x, n_u) == (3, 2)

    def step(self, x, u):
        return self.car.step(x, u)

    def interval_bounds(self, lo, hi, outward=False):
        from rrtguard.model import LayerBounds

        return LayerBounds(pre=[(lo[:3] - 1.0, hi[:3] + 1.0)])


def check_car_tree(sc, model, r, clearance, tol):
    from shapely.geometry import box as sbox

    from rrtguard.body import CarBody

    U, X = sc.control_box, sc.state_box
    assert r.solved and np.abs(r.nodes[r.path[-1], :2] - sc.goal).sum() <= tol
    assert np.all(U.contains(r.controls))
    np.testing.assert_allclose(model.step(r.nodes[r.edges[:, 0]], r.controls), r.nodes[r.edges[:, 1]],
                               atol=1e-9, rtol=0)
    assert np.all(X.contains(r.nodes))
    import shapely

    # every node's whole body (rotated here, measured by shapely) keeps the clearance from every obstacle
    P = r.nodes[1:]
    c, s_ = np.cos(P[:, 2]), np.sin(P[:, 2])
    q = CarBody().outline()                                        # (4, 2) in the car frame
    corners = np.stack([P[:, None, 0] + c[:, None] * q[:, 0] - s_[:, None] * q[:, 1],
                        P[:, None, 1] + s_[:, None] * q[:, 0] + c[:, None] * q[:, 1]], axis=-1)
    bodies = shapely.polygons(corners)
    for o in sc.obstacles:
        d = shapely.distance(bodies, sbox(o.lower[0], o.lower[1], o.upper[0], o.upper[1]))
        assert np.all(d >= clearance - 1e-9), (o, d.min())
    assert r.path[0] == 0 and list(r.path) == tree_path(r.parents, int(r.path[-1]))


def test_car_planning_with_body_clearance(tmp_path):
    p = tmp_path / "car.toml"
    p.write_text(CAR_SMALL)
    sc = load_scenario(p)
    model = TrueCar()
    r = CarPlatform(sc, model, eps_x=np.zeros(3)).plan(seed=0, time_limit=60)
    check_car_tree(sc, model, r, clearance=0.5, tol=1.5)
    # the route must go round the wall's open end (y > 10), so the path climbs past it
    assert r.nodes[r.path, 1].max() > 10


# -- the car maze, with the shipped car model ----------------------------------------------------------------------

def _car_model():
    try:
        from rrtguard.learning import load_shipped_car_model

        return load_shipped_car_model()
    except Exception as exc:   # not trained / shipped yet
        pytest.skip(f"no shipped car model ({exc})")


@pytest.mark.skipif(not CAR_MAZE.exists(), reason="maps/car_maze.toml not written yet")
@pytest.mark.parametrize("seed", [0, 1])
def test_car_maze_plans(seed):
    sc = load_scenario(CAR_MAZE)
    _car_model()
    platform = make_platform(sc)
    model = platform.model
    r = platform.plan(seed=seed)
    clearance = platform.planner_settings.clearance
    tol = platform.planner_settings.goal_tolerance
    check_car_tree(sc, model, r, clearance, tol)


def test_state_filter_is_enforced_on_every_node(tmp_path):
    """An extra validity test (e.g. the car's body) narrows the safe set: here the left corridor is banned."""
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    sc = load_scenario(p)
    banned = lambda P: ~((P[:, 0] < 0.8) & (P[:, 1] > 0.8))   # noqa: E731
    from rrtguard.planning.rrt import plan as rrt_plan
    from rrtguard.systems import RobotPlatform

    r = rrt_plan(sc, robot_net(), RobotPlatform.planner_defaults.resolve(sc.planner), seed=0, state_filter=banned)
    assert np.all(banned(r.nodes[1:]))
    check_tree(sc, robot_net(), r, clearance=0.2, goal_tol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_nodes=st.integers(1, 400), pos_only=st.booleans())
def test_grid_selection_matches_brute_force_on_random_nets(seed, n_nodes, pos_only):
    # a random 4-2 ReLU net, a random metric and a tree of up to 400 nodes, some reachable points spent: select
    # (bounding-box pruning, chunked exact distances) gives the brute-force Shkolnik choice over every node
    from rrtguard.model import ReluMLP

    rng = np.random.default_rng(seed)
    n_x, n_u, h = 4, 2, 8
    net = ReluMLP([(rng.normal(size=(h, n_x + n_u)), rng.normal(size=h)),
                   (np.hstack([np.eye(n_x), np.zeros((n_x, h - n_x))]) + 0.1 * rng.normal(size=(n_x, h)),
                    np.zeros(n_x))])
    X, U = Box([-3] * n_x, [3] * n_x), Box([-1] * n_u, [1] * n_u)
    safe = SafeSet(X, [Box([-0.5, -0.5], [0.5, 0.5])], 0.0)
    w = (1.0, 1.0) + tuple(rng.uniform(0, 3, 2))
    tree = ReachTree(net, U, safe, safe, control_grid(U, 3), steer="grid", weights=w, capacity=8)
    for p in X.sample(rng, n_nodes):
        tree.add(p, -1, None)
    spent = rng.random(tree.valid[: tree.n].shape) < 0.3
    for i in np.flatnonzero(spent.any(axis=1)):
        tree.valid[i] &= ~spent[i]
        tree.alive[i] = tree.valid[i].any()
        tree._bound(i)
    m = 2 if pos_only else 4
    for q in X.sample(rng, 5):
        qz = tree.scale(q)
        i, d_reach, d_node = tree.select(qz, pos_only)
        Z = tree.X[: tree.n][:, tree.dims] * tree.w
        R = net.step(np.repeat(tree.X[: tree.n], tree.K, axis=0), np.tile(tree.grid, (tree.n, 1)))
        RZ = (R[:, tree.dims] * tree.w).reshape(tree.n, tree.K, 4)
        dn = np.abs(Z[:, :m] - qz[:m]).sum(axis=1)
        dr = np.where(tree.valid[: tree.n], np.abs(RZ[:, :, :m] - qz[:m]).sum(axis=2), np.inf).min(axis=1)
        ok = dr < dn
        if not ok.any():
            assert i == -1
            continue
        assert ok[i] and d_reach == pytest.approx(dr[ok].min(), abs=1e-9)
        assert d_node == pytest.approx(dn[i], abs=1e-12)
        ties = ok & (np.abs(dr - dr[ok].min()) <= 1e-9)
        assert dn[i] == pytest.approx(dn[ties].min(), abs=1e-9)   # a tie in d_reach goes to the nearer node
