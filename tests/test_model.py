"""ReluMLP: the hand-built robot net, torch and .npz round trips, interval bounds (sampled and exact)."""
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.io import load_model, load_model_with_extras
from rrtguard.model import ReluMLP, interval_affine, robot_net


def _rand_net(rng, sizes):
    return ReluMLP([(rng.normal(size=(sizes[i + 1], sizes[i])), rng.normal(size=sizes[i + 1]))
                    for i in range(len(sizes) - 1)])


def test_robot_net_is_x_plus_u_on_domain():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 10, size=(5000, 2))
    u = rng.uniform(-0.25, 0.25, size=(5000, 2))
    corners = np.array([[a, b] for a in (-1, 10) for b in (-1, 10)], float)
    x = np.r_[x, np.repeat(corners, 4, axis=0)]
    u = np.r_[u, np.tile(np.array([[a, b] for a in (-.25, .25) for b in (-.25, .25)]), (4, 1))]
    assert np.allclose(robot_net().step(x, u), x + u, rtol=0, atol=1e-12)
    # every hidden neuron is active over X x U: pre-activation 50 - z > 0
    lb = robot_net().interval_bounds([-1, -1, -0.25, -0.25], [10, 10, 0.25, 0.25], outward=True)
    assert np.all(lb.pre[0][0] > 0)


def test_torch_round_trip_exact():
    rng = np.random.default_rng(1)
    net = _rand_net(rng, [5, 8, 4, 3])
    back = ReluMLP.from_torch(net.to_torch())
    for (W, b), (W2, b2) in zip(net.layers, back.layers):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)
    import torch

    z = rng.normal(size=(100, 5))
    with torch.no_grad():
        t = net.to_torch()(torch.as_tensor(z)).numpy()
    assert np.allclose(t, net.forward(z), rtol=1e-12, atol=1e-12)


def test_npz_round_trip_exact(tmp_path):
    rng = np.random.default_rng(2)
    net = _rand_net(rng, [4, 6, 2])
    p = tmp_path / "m.npz"
    net.save(p, eps_x=np.array([0.1, 0.2]))
    back, extras = load_model_with_extras(p)
    assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(net.layers, back.layers))
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(net.layers, back.layers))
    assert np.array_equal(extras["eps_x"], [0.1, 0.2])


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="no such model file"):
        load_model(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, W0=np.ones((2, 2)))
    with pytest.raises(ValueError, match="bad.npz: missing array b0"):
        load_model(bad)
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        load_model(junk)


def test_shape_errors():
    with pytest.raises(ValueError, match="W1 takes 3 inputs"):
        ReluMLP([(np.ones((2, 4)), np.zeros(2)), (np.ones((1, 3)), np.zeros(1))])
    with pytest.raises(ValueError, match="network maps 4 inputs to 2 outputs"):
        robot_net().check_io(3, 2)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_interval_bounds_contain_samples(seed):
    rng = np.random.default_rng(seed)
    net = _rand_net(rng, [4, 7, 5, 3])
    lo = rng.uniform(-2, 1, 4)
    hi = lo + rng.uniform(0, 2, 4)
    z = rng.uniform(lo, hi, size=(2000, 4))
    z[:16] = np.array([[lo[j] if (k >> j) & 1 else hi[j] for j in range(4)] for k in range(16)])
    out = net.forward(z)
    for outward in (False, True):
        olo, ohi = net.output_bounds(lo, hi, outward=outward)
        assert np.all(out >= olo - (1e-12 if not outward else 0)) and np.all(out <= ohi + (1e-12 if not outward else 0))


def _exact_affine(W, b, lo, hi):
    out_lo, out_hi = [], []
    for j in range(W.shape[0]):
        sl = Fraction(b[j])
        sh = Fraction(b[j])
        for q in range(W.shape[1]):
            w = Fraction(W[j, q])
            sl += w * (Fraction(lo[q]) if w >= 0 else Fraction(hi[q]))
            sh += w * (Fraction(hi[q]) if w >= 0 else Fraction(lo[q]))
        out_lo.append(sl)
        out_hi.append(sh)
    return out_lo, out_hi


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), scale=st.sampled_from([1e-3, 1.0, 1e3]))
def test_outward_bounds_contain_exact_values(seed, scale):
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(4, 6)) * scale
    b = rng.normal(size=4) * scale
    lo = rng.normal(size=6) * scale
    hi = lo + rng.uniform(0, 1, 6) * scale
    flo, fhi = interval_affine(W, b, lo, hi, outward=True)
    elo, ehi = _exact_affine(W, b, lo, hi)
    for j in range(4):
        assert Fraction(flo[j]) <= elo[j] and Fraction(fhi[j]) >= ehi[j]
    # through a whole net: exact rational interval propagation stays inside the outward float one
    net = _rand_net(rng, [3, 5, 2])
    a = rng.normal(size=3)
    c = a + rng.uniform(0, 1, 3)
    lb = net.interval_bounds(a, c, outward=True)
    el, eh = list(map(Fraction, a)), list(map(Fraction, c))
    for i, (Wl, bl) in enumerate(net.layers):
        Wf = [[Fraction(x) for x in row] for row in Wl]
        nl, nh = [], []
        for j in range(Wl.shape[0]):
            sl = sh = Fraction(bl[j])
            for q in range(Wl.shape[1]):
                w = Wf[j][q]
                sl += w * (el[q] if w >= 0 else eh[q])
                sh += w * (eh[q] if w >= 0 else el[q])
            nl.append(sl)
            nh.append(sh)
        plo, phi = lb.pre[i]
        assert all(Fraction(plo[j]) <= nl[j] and Fraction(phi[j]) >= nh[j] for j in range(len(nl)))
        el, eh = [max(x, Fraction(0)) for x in nl], [max(x, Fraction(0)) for x in nh]
