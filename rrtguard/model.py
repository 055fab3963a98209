"""The ReLU network model x+ ~ f~(x, u) of the paper's eq. (nn_structure), in plain float64 numpy.

``ReluMLP([(W1, b1), ..., (Wl, bl)])``: every layer but the last is followed by ReLU, the last is
linear.  The input is z0 = [x; u].  Interval bound propagation (the interval arithmetic the paper
uses for its pre-bounds, and the certificate uses to recheck a control) lives here too; with
``outward=True`` every bound is widened by a rigorous bound on float64 rounding error, so the
returned interval contains the exact real-number image.  torch is imported only inside the
conversion functions.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["ReluMLP", "LayerBounds", "interval_affine", "robot_net", "double_integrator_net", "double_integrator_axes"]

_U = np.finfo(np.float64).eps / 2  # unit roundoff 2^-53


def _gamma(k: int) -> float:
    """Higham's gamma_k = k u / (1 - k u): |fl(sum of k products) - exact| <= gamma_k * sum |terms|."""
    return k * _U / (1.0 - k * _U)


def interval_affine(W: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    outward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of W z + b over z in [lo, hi] (the paper's eq. mip_struct_linear, S_i picks a or b by sign of w).

    ``outward=True`` adds the a-priori float error bound gamma_{n+2} (|W| max(|lo|,|hi|) + |b|)
    (one more term for the bias and one for the centre/radius split, Higham Thm. 3.5, valid for any
    summation order and with FMA) and then steps one ulp outward for the subtraction itself.
    Works on a batch: lo, hi of shape (..., n_in) give (..., n_out).
    """
    Wp = np.maximum(W, 0.0)
    Wn = np.minimum(W, 0.0)
    out_lo = lo @ Wp.T + hi @ Wn.T + b
    out_hi = hi @ Wp.T + lo @ Wn.T + b
    if outward:
        mag = np.maximum(np.abs(lo), np.abs(hi)) @ np.abs(W).T + np.abs(b)
        err = _gamma(W.shape[1] + 2) * mag * (1.0 + 4 * _U) + np.finfo(np.float64).tiny
        out_lo = np.nextafter(out_lo - err, -np.inf)
        out_hi = np.nextafter(out_hi + err, np.inf)
    return out_lo, out_hi


@dataclass(frozen=True)
class LayerBounds:
    """Interval bounds of one propagation: ``pre[i]`` = (lo, hi) of hat z_{i+1} (pre-activation of layer
    i+1; the last entry is the network output)."""

    pre: list[tuple[np.ndarray, np.ndarray]]

    @property
    def output(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pre[-1]


def _real_array(a, what: str) -> np.ndarray:
    """A float64 copy of real numbers (int, uint or float); complex, object, text, bool: a ValueError naming
    ``what`` (a complex weight cast to float would silently lose its imaginary part)."""
    try:
        arr = np.asarray(a)
    except Exception as exc:
        raise ValueError(f"{what}: not an array of numbers ({type(exc).__name__})") from None
    if arr.dtype.kind not in "fiu" or arr.dtype.fields is not None:
        kind = {"c": "complex", "O": "Python objects", "U": "text", "S": "bytes", "b": "booleans"}
        raise ValueError(f"{what}: must hold real numbers, got {kind.get(arr.dtype.kind, f'dtype {arr.dtype}')}")
    return np.array(arr, dtype=np.float64)


def _torch_array(t, what: str) -> np.ndarray:
    """A torch parameter as a float64 array: dense, real, on any device; else a ValueError naming ``what``."""
    import torch

    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{what}: is a {type(t).__name__}, not a tensor")
    if t.layout != torch.strided:
        raise ValueError(f"{what}: is a {t.layout} tensor; only dense tensors are supported")
    if t.is_complex() or not (t.is_floating_point() or t.dtype in (torch.int8, torch.int16, torch.int32,
                                                                    torch.int64, torch.uint8)):
        raise ValueError(f"{what}: must hold real numbers, got {t.dtype}")
    return t.detach().cpu().double().numpy()


class ReluMLP:
    """Fully connected ReLU network; ``layers`` is a list of (W, b), W of shape (n_out, n_in)."""

    def __init__(self, layers: Sequence[tuple[np.ndarray, np.ndarray]], name: str = "model"):
        if len(layers) == 0:
            raise ValueError(f"{name}: a network needs at least one layer")
        clean = []
        prev = None
        for i, layer in enumerate(layers):
            try:
                W, b = layer
            except (TypeError, ValueError):
                raise ValueError(f"{name}: layer {i} must be a pair (W, b)") from None
            W, b = _real_array(W, f"{name}: W{i}"), _real_array(b, f"{name}: b{i}")
            if W.ndim != 2:
                raise ValueError(f"{name}: W{i} must be a matrix, got shape {W.shape}")
            if b.ndim != 1:  # never flattened: a (2, 2) bias is a wrong file, not 4 biases
                raise ValueError(f"{name}: b{i} must be a vector of {W.shape[0]} entries, got shape {b.shape}")
            if b.shape[0] != W.shape[0]:
                raise ValueError(f"{name}: b{i} has {b.shape[0]} entries but W{i} has {W.shape[0]} rows")
            if prev is not None and W.shape[1] != prev:
                raise ValueError(f"{name}: W{i} takes {W.shape[1]} inputs but layer {i - 1} gives {prev}")
            if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
                raise ValueError(f"{name}: W{i} or b{i} has a NaN or infinite entry")
            W.setflags(write=False)
            b.setflags(write=False)
            clean.append((W, b))
            prev = W.shape[0]
        self.layers: list[tuple[np.ndarray, np.ndarray]] = clean
        self.name = name
        #: (state range, control range) of the data the net was fitted on, as ``Box`` es, when its model file
        #: records one (``rrtguard fit`` does; ``io.load_npz`` sets it), else None: a platform whose X x U leaves
        #: it warns (``fit_range.range_warning``)
        self.fit_range = None

    # -- shape ------------------------------------------------------------------------------
    @property
    def n_in(self) -> int:
        return self.layers[0][0].shape[1]

    @property
    def n_out(self) -> int:
        return self.layers[-1][0].shape[0]

    @property
    def hidden_sizes(self) -> list[int]:
        return [W.shape[0] for W, _ in self.layers[:-1]]

    def check_io(self, n_x: int, n_u: int, where: str = "model") -> None:
        """Raise a ValueError unless the net maps R^(n_x+n_u) to R^n_x."""
        if self.n_in != n_x + n_u or self.n_out != n_x:
            raise ValueError(f"{where}: the network maps {self.n_in} inputs to {self.n_out} outputs, "
                             f"but this system needs {n_x + n_u} inputs (state {n_x} + control {n_u}) "
                             f"and {n_x} outputs")

    # -- evaluation -------------------------------------------------------------------------
    def forward(self, z) -> np.ndarray:
        """f~(z) for z of shape (n_in,) or (N, n_in)."""
        h = np.asarray(z, dtype=np.float64)
        for W, b in self.layers[:-1]:
            h = np.maximum(h @ W.T + b, 0.0)
        W, b = self.layers[-1]
        return h @ W.T + b

    __call__ = forward

    def step(self, x, u) -> np.ndarray:
        """f~(x, u) with x and u given apart (batched along the first axis)."""
        return self.forward(np.concatenate([np.asarray(x, float), np.asarray(u, float)], axis=-1))

    def interval_bounds(self, lo, hi, outward: bool = False) -> LayerBounds:
        """Interval bound propagation of the input box [lo, hi] through every layer (Prop. 2 with fixed a_0, b_0)."""
        a = np.asarray(lo, dtype=np.float64)
        b_ = np.asarray(hi, dtype=np.float64)
        if a.shape[-1] != self.n_in or b_.shape != a.shape:
            raise ValueError(f"{self.name}: input box must have {self.n_in} entries, got {a.shape} and {b_.shape}")
        pre = []
        for i, (W, b) in enumerate(self.layers):
            pl, ph = interval_affine(W, b, a, b_, outward=outward)
            pre.append((pl, ph))
            if i < len(self.layers) - 1:
                a, b_ = np.maximum(pl, 0.0), np.maximum(ph, 0.0)
        return LayerBounds(pre=pre)

    def output_bounds(self, lo, hi, outward: bool = False) -> tuple[np.ndarray, np.ndarray]:
        return self.interval_bounds(lo, hi, outward=outward).output

    # -- files --------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for i, (W, b) in enumerate(self.layers):
            out[f"W{i}"] = np.array(W)
            out[f"b{i}"] = np.array(b)
        return out

    def save(self, path, **extra) -> None:
        """Write ``W0, b0, W1, b1, ...`` (plus any ``extra`` arrays, e.g. eps_x) to an .npz file, atomically.

        ``rrtguard.io.load_model`` reads it back (and .pt/.pth and ONNX files by suffix)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **self.arrays(), **{k: np.asarray(v) for k, v in extra.items()})
        tmp.replace(path)

    # -- torch ----------------------------------------------------------------------------
    @classmethod
    def from_torch(cls, seq, name: str = "torch model") -> ReluMLP:
        """From a ``torch.nn.Sequential`` of Linear and ReLU layers (Linear, ReLU, ..., Linear)."""
        import torch.nn as nn

        if not isinstance(seq, nn.Sequential):
            raise ValueError(f"{name}: expected torch.nn.Sequential, got {type(seq).__name__}")
        mods = list(seq)
        layers = []
        expect_linear = True
        for k, m in enumerate(mods):
            if isinstance(m, nn.Linear):
                if not expect_linear:
                    raise ValueError(f"{name}: layer {k} is Linear right after Linear; put a ReLU between them")
                W = _torch_array(m.weight, f"{name}: layer {k} weight")
                b = _torch_array(m.bias, f"{name}: layer {k} bias") if m.bias is not None else np.zeros(W.shape[0])
                layers.append((W, b))
                expect_linear = False
            elif isinstance(m, nn.ReLU):
                if expect_linear:
                    raise ValueError(f"{name}: layer {k} is a ReLU that does not follow a Linear layer")
                expect_linear = True
            else:
                raise ValueError(f"{name}: layer {k} is {type(m).__name__}; only Linear and ReLU are supported")
        if not layers or expect_linear:
            raise ValueError(f"{name}: must end with a Linear layer")
        return cls(layers, name=name)

    def to_torch(self, dtype=None):
        """A ``torch.nn.Sequential`` computing the same function (float64 by default, exact round trip)."""
        import torch
        import torch.nn as nn

        dtype = dtype or torch.float64
        mods = []
        for i, (W, b) in enumerate(self.layers):
            lin = nn.Linear(W.shape[1], W.shape[0]).to(dtype)
            with torch.no_grad():
                lin.weight.copy_(torch.as_tensor(np.array(W), dtype=dtype))  # a writable copy: no torch warning
                lin.bias.copy_(torch.as_tensor(np.array(b), dtype=dtype))
            mods.append(lin)
            if i < len(self.layers) - 1:
                mods.append(nn.ReLU())
        return nn.Sequential(*mods)

    def __repr__(self) -> str:
        sizes = [self.n_in] + [W.shape[0] for W, _ in self.layers]
        return f"ReluMLP({'-'.join(map(str, sizes))})"


def robot_net() -> ReluMLP:
    """The omnidirectional robot's hand-built net, in the authors' corrected form (errata).

    W1 = -I4, b1 = 50*1, W2 = [-I2, -I2], b2 = 100*1:  -(50 - x) - (50 - u) + 100 = x + u
    whenever x, u <= 50 (all of X x U), i.e. f~(x, u) = x + u on the domain.  Every hidden neuron
    is stable there (pre-activation 50 - z > 0), so the fast encoding needs no binary for them.
    """
    W1 = -np.eye(4)
    b1 = 50.0 * np.ones(4)
    W2 = np.hstack([-np.eye(2), -np.eye(2)])
    b2 = 100.0 * np.ones(2)
    return ReluMLP([(W1, b1), (W2, b2)], name="robot net")


def double_integrator_net(dt: float = 0.1, v_max: float = 1.0, offset: float = 50.0) -> ReluMLP:
    """A 1-D double integrator with real inertia, exactly, as a 3-2-2-2 ReLU net: x = (p, v), u = a,

        v+ = clip(v + dt a, -v_max, v_max) = v_max - ReLU(2 v_max - ReLU(v + dt a + v_max)),   p+ = p + dt v+.

    p passes through as ReLU(ReLU(p + offset)) - offset (stable while |p| < offset).  Written this way v+ is a
    monotone chain in the one number v + dt a, so its interval bounds are exact (the form z - ReLU(z - v_max)
    + ReLU(-z - v_max) would double the width of every interval at the speed limit)."""
    c, vm = float(offset), float(v_max)
    W1 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, dt]])
    b1 = np.array([c, vm])
    W2 = np.array([[1.0, 0.0], [0.0, -1.0]])
    b2 = np.array([0.0, 2 * vm])
    W3 = np.array([[1.0, -dt], [0.0, -1.0]])
    b3 = np.array([-c + dt * vm, vm])
    return ReluMLP([(W1, b1), (W2, b2), (W3, b3)], name="double integrator net")


def double_integrator_axes(n_axes: int, dt: float = 0.1, v_max: float = 1.0, name: str | None = None) -> ReluMLP:
    """``n_axes`` decoupled copies of ``double_integrator_net``, exactly, block-diagonal, with states and controls
    ordered by type: x = (p_1 .. p_n, v_1 .. v_n), u = (a_1 .. a_n)."""
    n = int(n_axes)
    layers = [(np.kron(np.eye(n), W), np.tile(b, n)) for W, b in double_integrator_net(dt=dt, v_max=v_max).layers]
    axis_major_in = [c * n + a for a in range(n) for c in range(3)]   # (p1 v1 a1 p2 ...) <- (p1 .. v1 .. a1 ..)
    W0, b0 = layers[0]
    out = [2 * a + c for c in range(2) for a in range(n)]              # (p1 v1 p2 v2 ...) -> (p1 .. v1 ..)
    WL, bL = layers[-1]
    return ReluMLP([(W0[:, np.argsort(axis_major_in)], b0), *layers[1:-1], (WL[out], bL[out])],
                   name=name or f"{n}-axis double integrator net")
