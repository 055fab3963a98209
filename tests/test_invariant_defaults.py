"""The defaults' second try (``invariant_defaults.compute(retry=True)``, what ``rrtguard invariant`` does without
--cells): a set under half of X is computed again with twice the cells in the dims the obstacles end in."""
from __future__ import annotations

import numpy as np

from rrtguard.boxes import Box
from rrtguard.control import invariant_defaults as dflt
from rrtguard.model import double_integrator_axes

NET = double_integrator_axes(2)   # (p_x, p_y, v_x, v_y), (a_x, a_y)
X = Box([0.0, 0.0, -1.0, -1.0], [6.0, 6.0, 1.0, 1.0])
U = Box([-1.0, -1.0], [1.0, 1.0])
EX, EU, EY = np.full(4, 0.002), np.full(2, 0.01), np.full(4, 0.005)
PILLAR = Box([2.5, 2.5, -1.0, -1.0], [3.5, 3.5, 1.0, 1.0])


def test_the_obstacles_dims_are_those_an_obstacle_ends_in():
    assert dflt.obstacle_dims(X, [PILLAR]) == [0, 1]
    assert dflt.obstacle_dims(X, [Box([0.0, 2.0, -1.0, -1.0], [6.0, 3.0, 1.0, 1.0])]) == [1]
    assert dflt.obstacle_dims(X, [Box(X.lower, X.upper)]) == [] == dflt.obstacle_dims(X, [])


def _run(retry, cells=(12, 12, 4, 4), start=(1.0, 1.0, 0.0, 0.0)):
    return dflt.compute(NET, X, U, EX, EU, EY, [PILLAR], cells=list(cells), controls=[3, 3], levels=0,
                        start=np.array(start), progress=False, time_limit=300, retry=retry)


def test_a_useless_set_is_computed_again_with_finer_cells_where_the_obstacles_are():
    # 12 cells of 0.5 m: the pillar's cells are 2 m wide, and C erodes from them to nothing (measured: 0)
    first = _run(False)
    assert list(first.cells.base) == [12, 12, 4, 4] and not dflt.useful(first, np.array([1.0, 1.0, 0.0, 0.0]))
    C = _run(True)
    assert list(C.cells.base) == [24, 24, 4, 4]          # only the pillar's dims, twice
    assert dflt.useful(C, np.array([1.0, 1.0, 0.0, 0.0])) and C.volume_fraction > first.volume_fraction
    assert C.verify(NET, U, EX, EU, [PILLAR]) == []
    assert C.seconds >= first.seconds                    # both runs counted
    assert C.second_try["kept"] and C.second_try["cells"] == [24, 24, 4, 4] and C.second_try["cut"] == 0


def test_a_useful_set_is_not_computed_again():
    C = _run(True, cells=(24, 24, 4, 4))
    assert list(C.cells.base) == [24, 24, 4, 4] and dflt.useful(C, np.array([1.0, 1.0, 0.0, 0.0]))
    assert C.second_try is None


def test_the_cli_says_what_the_second_try_gave(capsys):
    from types import SimpleNamespace

    from rrtguard.cli import _say_retry
    sc = SimpleNamespace(state_box=X, model={"state_names": ["p_x", "p_y", "v_x", "v_y"]})
    said = []
    for tried in (None, {"cells": [24, 24, 4, 4], "volume_fraction": 0.61, "kept": True, "why": None},
                  {"cells": [24, 24, 4, 4], "volume_fraction": 0.01, "kept": False, "why": None, "cut": 1200},
                  {"cells": [24, 24, 4, 4], "volume_fraction": None, "kept": False, "why": "past --max-cells"}):
        _say_retry(SimpleNamespace(second_try=tried), [12, 12, 4, 4], sc)
        said.append(capsys.readouterr().out)
    assert said[0] == ""
    assert all(s.count("\n") == 1 and "12 x 12 x 4 x 4" in s and "(p_x, p_y)" in s for s in said[1:])
    assert "kept" in said[1] and "0.010 (1,200 cells cut at the time limit), no more" in said[2]
    assert "past --max-cells" in said[3]


def test_the_control_grid_counts_what_u_moves_not_its_interval_image():
    """``control_spread`` is ``control_authority`` for a net affine in u (the double integrator), and far below it for
    the hand-built car net, whose interval image over U is loose: the car's default grid is then 3 x 3 at its default
    cells (the set of the car maze was found with 3 x 3; 5 x 5 would cost the family (25 / 9)^2 times as much)."""
    from rrtguard.learning.car_pwl import car_pwl_net
    from rrtguard.step_scales import control_authority, control_spread
    from rrtguard.systems import CarKinematics

    assert np.allclose(control_spread(NET, X, U), control_authority(NET, X, U))
    car = car_pwl_net(CarKinematics())
    Xc, Uc = Box([-50.0, -50.0, -np.pi], [50.0, 50.0, np.pi]), Box([2.0, -0.6], [5.0, 0.6])
    spread, auth = control_spread(car, Xc, Uc), control_authority(car, Xc, Uc)
    assert np.all(spread < 0.5 * auth) and np.all(spread > 0)
    cells = dflt.default_cells(car, Xc, Uc)
    assert 200_000 < np.prod(cells) < 1.15 * dflt.BUDGET[3]
    assert dflt.default_controls(car, Xc, Uc, cells) == [3, 3]
