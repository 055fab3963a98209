"""rrtguard fit / rrtguard.fit (issue 17 item 3): the pass-through form, a measured eps_x, bad data as exit 2."""
from __future__ import annotations

import numpy as np
import pytest

import rrtguard
from rrtguard.boxes import Box
from rrtguard.cli import main
from rrtguard.io import load_model_with_extras

DT = 0.1
X = Box([-1.0, -1.0, -1.0, -1.0], [4.0, 1.5, 1.0, 1.0])
U = Box([-5.0, -5.0], [5.0, 5.0])


def drag_step(x, u):
    """A known system: the planar double integrator with quadratic drag a = u - 0.3 v |v|."""
    v = x[:, 2:]
    a = u - 0.3 * v * np.abs(v)
    return np.hstack([x[:, :2] + DT * v + DT * DT / 2 * a, v + DT * a])


def _data(n, seed=0, step=drag_step):
    rng = np.random.default_rng(seed)
    x, u = X.sample(rng, n), U.sample(rng, n)
    return x, u, step(x, u)


def test_fresh_error_below_the_written_eps_x_and_pass_through_exact():
    x, u, xn = _data(1500)
    model, eps_x = rrtguard.fit(x, u, xn, hidden=(8, 8), steps=300, seed=0)
    assert model.n_in == 6 and model.n_out == 4 and model.hidden_sizes == [14, 14]   # 8 learned + 6 pass-through
    xt, ut, xnt = _data(20_000, seed=1)                                 # fresh data from the same system
    err = np.abs(model.step(xt, ut) - xnt).max(axis=0)
    assert np.all(err <= eps_x), (err, eps_x)
    # the pass-through neurons are stable on the data's range: they cost the guard no binaries
    z = np.hstack([xt, ut])
    lo, hi = model.interval_bounds(z.min(axis=0), z.max(axis=0)).pre[0]
    assert np.all(lo[8:] > 0)


def test_an_affine_system_is_fitted_exactly():
    rng = np.random.default_rng(3)
    A, B, c = np.eye(4) + 0.1 * rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=4)
    x, u, xn = _data(300, step=lambda x, u: x @ A.T + u @ B.T + c)
    model, eps_x = rrtguard.fit(x, u, xn, hidden=(4,), steps=20)
    xt, ut, _ = _data(1000, seed=5)
    np.testing.assert_allclose(model.step(xt, ut), xt @ A.T + ut @ B.T + c, atol=1e-8)
    assert np.all(eps_x <= 1e-8)


def test_cli_fit_writes_the_model_with_eps_x_and_its_method(tmp_path, capsys):
    x, u, xn = _data(400)
    data = tmp_path / "d.npz"
    np.savez(data, x=x, u=u, x_next=xn)
    out = tmp_path / "m.npz"
    assert main(["--quiet", "fit", str(data), "--hidden", "6", "--out", str(out), "--val-frac", "0.25",
                 "--steps", "50"]) == 0
    model, extras = load_model_with_extras(out)
    assert model.n_in == 6 and model.n_out == 4
    assert extras["eps_x"].shape == (4,) and np.all(extras["eps_x"] > 0)
    np.testing.assert_allclose(extras["eps_x"], 2.0 * extras["eps_x_val_max"])
    assert "not a proof" in str(extras["eps_x_method"]) and "100 transitions" in str(extras["eps_x_method"])
    assert "eps_x" in capsys.readouterr().out


def _bad_cases(x, u, xn):
    nan = xn.copy()
    nan[7, 1] = np.nan
    return {
        "shape": (dict(x=x, u=u, x_next=xn[:, :3]), "x_next: expected 4 columns"),
        "rows": (dict(x=x, u=u[:-1], x_next=xn), "same number of rows"),
        "nan": (dict(x=x, u=u, x_next=nan), "x_next: row 7 is not finite"),
        "few": (dict(x=x[:50], u=u[:50], x_next=xn[:50]), "too few samples"),
        "missing": (dict(x=x, u=u), "missing array(s) x_next"),
    }


@pytest.mark.parametrize("case", ["shape", "rows", "nan", "few", "missing"])
def test_bad_data_is_one_line_exit_2_nothing_written(tmp_path, capsys, case):
    arrays, needle = _bad_cases(*_data(200))[case]
    data = tmp_path / "d.npz"
    np.savez(data, **arrays)
    out = tmp_path / "m.npz"
    assert main(["--quiet", "fit", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rrtguard: error: ") and str(data) in err, err
    assert needle in err, err
    assert not out.exists()
    if case != "missing":   # the Python API: the same message as a ValueError
        with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
            rrtguard.fit(arrays["x"], arrays["u"], arrays["x_next"])
