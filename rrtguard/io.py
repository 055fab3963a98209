"""Network files in and out: .npz, torch.save'd ``nn.Sequential`` (.pt/.pth) and ONNX (.onnx).

Every reader returns the paper's eq. (nn_structure) network as a ``ReluMLP`` (float64 affine layers with
ReLU between them) and turns any problem into one ValueError that names the file.  torch and onnx are
imported inside the functions only, so this module stays importable without them.

ONNX graphs are read as a single chain from the one graph input to the one graph output of
``Gemm`` / ``MatMul`` / ``Add`` (affine pieces; consecutive ones are composed into one layer), ``Relu``
(a layer boundary) and the shape no-ops exporters put around an MLP (``Identity``, ``Flatten``, ``Reshape``
to a flat vector).  Weights must be initializers or ``Constant`` nodes.  A ReLU on the input or on the
output is kept exactly by an identity layer (I z + 0 is exact in floating point), since ``ReluMLP``
starts and ends with an affine map.
"""
from __future__ import annotations

import re
import textwrap
import zipfile
from pathlib import Path

import numpy as np

from .boxes import Box, as_vector, check_eps_x
from .files import npy_header, regular_file
from .fit_range import RANGE_KEYS, model_range
from .model import ReluMLP

__all__ = ["load_model", "load_model_with_extras", "load_npz", "model_eps_x", "save_onnx", "SUFFIXES", "EXTRAS",
           "FIT_EXTRAS", "TEXT_EXTRAS", "MAX_ENTRIES"]

SUFFIXES = (".npz", ".pt", ".pth", ".onnx")
_ONNX_OPS = ("Gemm", "MatMul", "Add", "Relu", "Identity", "Flatten", "Reshape", "Constant")
#: what ``rrtguard fit`` writes besides W0, b0, ... and eps_x (``learning.fit.save_fit``): how eps_x was obtained
#: (its kind, "statistical" or "rigorous", and a one-line method), the order-statistic bound before the safety
#: factor with its alpha, delta, k and held-out count, the factor, the held-out and training maxima, the rigorous
#: bound (with ``--truth``) and the data's range of x and u (``fit_range``)
FIT_EXTRAS = ("eps_x_kind", "eps_x_method", "eps_x_quantile", "eps_x_alpha", "eps_x_delta", "eps_x_k",
              "eps_x_n_val", "eps_x_safety_factor", "eps_x_val_max", "eps_x_train_max", "eps_x_rigorous",
              "range_x_lower", "range_x_upper", "range_u_lower", "range_u_upper")
#: the arrays an .npz model file may hold besides W0, b0, W1, b1, ... (``save_car_model`` writes the first three)
EXTRAS = ("eps_x", "eps_x_empirical_train", "eps_x_empirical_test") + FIT_EXTRAS
#: extras that are text (one string of at most _MAX_TEXT bytes, 1024 characters), not numbers
TEXT_EXTRAS = ("eps_x_kind", "eps_x_method")
_MAX_TEXT = 4096
#: numbers an .npz model file may hold in all (its headers are read and checked before any array is
#: allocated): 5e7 float64 = 400 MB, some 7000 x 7000 weights, far beyond what the MILP guard can use
MAX_ENTRIES = 50_000_000
_LAYER = re.compile(r"([Wb])(0|[1-9][0-9]*)")


def load_model(path) -> ReluMLP:
    """The network in ``path`` (.npz, .pt/.pth or .onnx); see ``load_model_with_extras``."""
    return load_model_with_extras(path)[0]


def load_model_with_extras(path) -> tuple[ReluMLP, dict[str, np.ndarray]]:
    """(network, extras): extras are the .npz arrays besides W0, b0, ... (e.g. ``eps_x``); {} for torch and ONNX."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: unknown model file type {path.suffix or '(no suffix)'!r}; "
                         f"supported: {', '.join(SUFFIXES)}")
    _check_regular(path)
    if suffix == ".npz":
        return load_npz(path)
    if suffix == ".onnx":
        return load_onnx(path), {}
    return load_torch(path), {}


def _check_regular(path: Path) -> None:
    """stat before open: a FIFO, a device or a directory must not block or be read as a model."""
    regular_file(path, "model file", missing="no such model file")


def model_eps_x(path, extras: dict, state_box: Box) -> np.ndarray | None:
    """The model file's eps_x (None when it has none), or a ValueError naming the file and the field.

    Bound: eps_x[j] < width(X)[j] / 2 (``boxes.check_eps_x``): a larger one could never certify a control."""
    if "eps_x" not in extras:
        return None
    eps = as_vector(extras["eps_x"], f"{path}: eps_x", state_box.dim, nonneg=True)
    check_eps_x(eps, state_box, f"{path}: eps_x")
    return eps


def load_replacement(path, state_box: Box, n_u: int) -> tuple[ReluMLP, np.ndarray | None]:
    """A model file replacing a map's own network (``--model``): the network, its input and output sizes checked
    against the map's n_x + n_u -> n_x, and the file's eps_x (None when it has none); a ValueError naming the file."""
    model, extras = load_model_with_extras(path)
    model.check_io(state_box.dim, n_u, where=f"{path}")
    return model, model_eps_x(path, extras, state_box)


# -- .npz -----------------------------------------------------------------------------------------

def load_npz(path) -> tuple[ReluMLP, dict[str, np.ndarray]]:
    """(network, extras) from an .npz of ``W0, b0, W1, b1, ...`` and optionally the ``EXTRAS`` arrays.

    Every array's header is read first: only real numbers (no object, string, complex arrays), at most
    ``MAX_ENTRIES`` numbers in all; the layer names must run W0, b0 .. W{n-1}, b{n-1} without a gap and no
    other name may appear.  Any problem is one ValueError naming the file (and the array)."""
    path = Path(path)
    _check_regular(path)
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic == b"\x93NUMPY":
        raise ValueError(f"{path}: is a single .npy array renamed .npz; save the network with "
                         f"numpy.savez(path, W0=..., b0=..., ...) or ReluMLP.save")
    try:
        with zipfile.ZipFile(path) as zf:
            headers = _npz_headers(zf, path)
    except zipfile.BadZipFile:
        raise ValueError(f"{path}: not a readable .npz model file (not a zip archive)") from None
    except (OSError, EOFError, RuntimeError, NotImplementedError) as exc:  # truncated, encrypted, odd zip
        raise ValueError(f"{path}: not a readable .npz model file ({type(exc).__name__}: {_short(exc)})") from None
    names = set(headers)
    layers = sorted((int(m.group(2)), m.group(1)) for m in map(_LAYER.fullmatch, names) if m)
    n = 1 + max((i for i, _ in layers), default=-1)
    if n == 0:
        raise ValueError(f"{path}: no array W0 (expected W0, b0, W1, b1, ...)")
    missing = [f"{k}{i}" for i in range(n) for k in "Wb" if f"{k}{i}" not in names]
    if missing:
        raise ValueError(f"{path}: missing array{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                         f"(a model file holds W0, b0, ..., W{n - 1}, b{n - 1} without gaps)")
    unknown = sorted(names - {f"{k}{i}" for i in range(n) for k in "Wb"} - set(EXTRAS))
    if unknown:
        raise ValueError(f"{path}: unknown array{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} (a model "
                         f"file holds W0, b0, W1, b1, ... and optionally {', '.join(EXTRAS)})")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in names}
    except Exception as exc:  # a data block shorter than its header claims, a CRC error ...
        raise ValueError(f"{path}: not a readable .npz model file ({type(exc).__name__}: {_short(exc)})") from None
    extras = {k: arrays[k] for k in EXTRAS if k in arrays}
    net = ReluMLP([(arrays[f"W{i}"], arrays[f"b{i}"]) for i in range(n)], name=str(path))
    net.fit_range = _fit_range(path, net, extras)
    return net, extras


def _fit_range(path, net: ReluMLP, extras: dict):
    """The data range ``rrtguard fit`` recorded (``fit_range.model_range``: None when the file has none),
    for a net of (x, u) -> x; a ValueError naming the file and the array when it is malformed."""
    if not any(k in extras for k in RANGE_KEYS):
        return None
    if net.n_in <= net.n_out:
        raise ValueError(f"{path}: range_x_lower, ...: a data range belongs to a dynamics net (x, u) -> x, but this "
                         f"one maps {net.n_in} inputs to {net.n_out} outputs")
    return model_range(extras, net.n_out, net.n_in - net.n_out, str(path))


def _npz_headers(zf: zipfile.ZipFile, path: Path) -> dict[str, tuple]:
    """{array name: (shape, dtype)} from the .npy headers inside the archive, checked before any array is read."""
    out, total = {}, 0
    for info in zf.infolist():
        if not info.filename.endswith(".npy"):
            raise ValueError(f"{path}: holds {info.filename!r}, not an array (an .npz holds only .npy members)")
        name = info.filename[:-4]
        with zf.open(info) as f:
            try:
                shape, dtype = npy_header(f)
            except ValueError as exc:
                raise ValueError(f"{path}: array {name!r} has a malformed header ({_short(exc)})") from None
        n_chars = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if name in TEXT_EXTRAS and dtype.kind == "U" and n_chars <= _MAX_TEXT:
            out[name] = (shape, dtype)
            continue
        if dtype.kind not in "fiu" or dtype.fields is not None:
            what = {"c": "complex numbers (a network's weights are real)", "O": "Python objects",
                    "U": "text", "S": "bytes", "b": "booleans"}.get(dtype.kind, f"dtype {dtype}")
            raise ValueError(f"{path}: array {name!r} holds {what}, not real numbers")
        size = int(np.prod(shape, dtype=object))
        total += size
        if total > MAX_ENTRIES or info.file_size > 8 * MAX_ENTRIES + 4096:
            raise ValueError(f"{path}: array {name!r} claims shape {tuple(shape)}; a model file may hold at most "
                             f"{MAX_ENTRIES:,} numbers in all")
        out[name] = (shape, dtype)
    return out


def _short(exc: BaseException, width: int = 160) -> str:
    """An exception's text on one line, shortened at a word boundary (no ANSI colours)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    return textwrap.shorten(" ".join(text.split()), width, placeholder=" ...") or type(exc).__name__


# -- torch ----------------------------------------------------------------------------------------

def load_torch(path) -> ReluMLP:
    """A ``torch.save``d whole ``torch.nn.Sequential`` of Linear and ReLU layers (``ReluMLP.from_torch``)."""
    path = Path(path)
    import torch
    import torch.nn as nn

    _check_regular(path)
    if _is_torchscript(path):
        raise ValueError(f"{path}: is a TorchScript archive (torch.jit.save); rrtguard reads a whole "
                         f"torch.nn.Sequential saved with torch.save(model)")
    # weights_only: no arbitrary pickled code runs; the allow-list lets common non-ReLU layers load so
    # that from_torch can name them instead of failing inside the unpickler
    allowed = [nn.Sequential, nn.Linear, nn.ReLU, nn.Tanh, nn.Sigmoid, nn.LeakyReLU, nn.GELU, nn.ELU,
               nn.Softplus, nn.SiLU, nn.Identity, nn.Dropout, nn.Flatten]
    try:
        with torch.serialization.safe_globals(allowed):
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model file") from None
    except Exception as exc:  # UnpicklingError, RuntimeError (truncated zip), EOFError ...
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
        unknown = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
        blocked = re.search(r"unsupported GLOBAL ([\w.]+) whose module", text)
        cause = (f"it contains {unknown.group(1)}; only Linear and ReLU layers are supported" if unknown else
                 f"it would call {blocked.group(1)}, which the weights-only loader refuses" if blocked else
                 f"{type(exc).__name__}: {_short(exc)}")
        raise ValueError(f"{path}: not a torch.nn.Sequential of Linear and ReLU layers saved with torch.save "
                         f"({cause})") from None
    if not isinstance(obj, nn.Module):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, expected a whole torch.nn.Sequential "
                         f"(torch.save(model), not its state_dict)")
    try:
        return ReluMLP.from_torch(obj, name=str(path))
    except ValueError:
        raise
    except Exception as exc:  # a crafted module whose tensors do not convert
        raise ValueError(f"{path}: its layers do not convert to float64 arrays ({type(exc).__name__}: "
                         f"{_short(exc)})") from None


def _is_torchscript(path: Path) -> bool:
    """torch.jit.save archives hold code/ and constants.pkl; torch.save's hold data.pkl only."""
    try:
        with zipfile.ZipFile(path) as zf:
            return any(n.endswith("/constants.pkl") or n == "constants.pkl" for n in zf.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


# -- ONNX in --------------------------------------------------------------------------------------

def load_onnx(path) -> ReluMLP:
    """An ONNX feed-forward ReLU network (see the module docstring for the accepted graphs)."""
    path = Path(path)
    graph = _read_onnx_graph(path)
    consts = _onnx_constants(graph, path)
    x_name, width = _onnx_input(graph, consts, path)
    steps = _onnx_chain(graph, consts, x_name, path)
    return ReluMLP(_fold(steps, width, path), name=str(path))


def _read_onnx_graph(path: Path):
    try:
        import onnx
    except ImportError:
        raise ValueError(f"{path}: reading .onnx files needs the onnx package (pip install onnx)") from None
    if not path.is_file():
        raise ValueError(f"{path}: no such model file")
    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
    except Exception as exc:  # protobuf DecodeError, ValidationError, missing external data ...
        raise ValueError(f"{path}: not a readable ONNX model ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None
    return model.graph


def _node_label(node, k: int) -> str:
    return f"node {node.name!r} ({node.op_type})" if node.name else f"node #{k} ({node.op_type})"


def _onnx_constants(graph, path: Path) -> dict[str, np.ndarray]:
    """Initializers and ``Constant`` node outputs by tensor name (float weights as float64)."""
    from onnx import helper, numpy_helper

    consts = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    for k, node in enumerate(graph.node):
        if node.op_type not in _ONNX_OPS:
            raise ValueError(f"{path}: {_node_label(node, k)} is not supported; an MLP graph may only use "
                             f"{', '.join(_ONNX_OPS)} (ReLU is the only activation)")
        if node.op_type != "Constant":
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if len(attrs) != 1 or not attrs.keys() <= {"value", "value_float", "value_floats", "value_int",
                                                    "value_ints"}:
            raise ValueError(f"{path}: {_node_label(node, k)} holds {sorted(attrs)}; only a dense numeric "
                             f"tensor can be a weight")
        (key, val), = attrs.items()
        consts[node.output[0]] = numpy_helper.to_array(val) if key == "value" else np.asarray(val)
    for name, arr in consts.items():
        if arr.dtype.kind == "f":
            consts[name] = arr.astype(np.float64)
    return consts


def _onnx_input(graph, consts, path: Path) -> tuple[str, int | None]:
    """The one graph input (older exporters also list initializers as inputs) and its width, if static."""
    inputs = [v for v in graph.input if v.name not in consts]
    if len(inputs) != 1:
        raise ValueError(f"{path}: the graph has {len(inputs)} inputs ({', '.join(v.name for v in inputs)}); "
                         f"a network takes exactly one input vector")
    if len(graph.output) != 1:
        raise ValueError(f"{path}: the graph has {len(graph.output)} outputs; a network gives exactly one")
    dims = inputs[0].type.tensor_type.shape.dim
    width = dims[-1].dim_value if len(dims) and dims[-1].HasField("dim_value") else None
    return inputs[0].name, width


def _onnx_chain(graph, consts, x_name: str, path: Path) -> list[tuple]:
    """Walk input -> output; each node must take the previous tensor as its only computed input.

    Returns the steps ("affine", W, b, label) / ("add", c, label) / ("relu", label) / ("flat", shape, label).
    """
    nodes = [(k, n) for k, n in enumerate(graph.node) if n.op_type != "Constant"]
    consumers: dict[str, list] = {}
    for k, n in nodes:
        for name in n.input:
            if name and name not in consts:
                consumers.setdefault(name, []).append((k, n))
    out_name, cur, steps, seen = graph.output[0].name, x_name, [], set()
    while cur != out_name:
        users = consumers.get(cur, [])
        if len(users) != 1:
            what = ("is used by no node and is not the graph output" if not users else
                    "feeds " + ", ".join(_node_label(n, k) for k, n in users))
            raise ValueError(f"{path}: the graph is not a single chain from input to output: tensor {cur!r} {what}")
        k, node = users[0]
        label = _node_label(node, k)
        dynamic = [nm for nm in node.input if nm and nm not in consts]
        if dynamic != [cur] or len(node.output) != 1:
            other = [nm for nm in dynamic if nm != cur]
            raise ValueError(f"{path}: {label}: " + (f"its weight input {other[0]!r} is computed in the graph "
                             f"(a dynamic weight), not an initializer or Constant" if other else
                             "must take the previous tensor once and give one output"))
        steps.append(_onnx_step(node, consts, cur, label, path))
        seen.add(k)
        cur = node.output[0]
    left = [_node_label(n, k) for k, n in nodes if k not in seen]
    if left:
        raise ValueError(f"{path}: the graph is not a single chain: {', '.join(left)} not on the path "
                         f"from input to output")
    return steps


def _onnx_step(node, consts, cur: str, label: str, path: Path) -> tuple:
    """One chain node as a step; Gemm is Y = alpha A' B' + beta C (A' = A, B' = B or B^T by transB)."""
    from onnx import helper

    attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
    op, args = node.op_type, [consts.get(nm) for nm in node.input]
    if op == "Relu":
        return ("relu", label)
    if op in ("Identity", "Flatten"):
        return ("id", label)
    if op == "Reshape":
        if attrs.get("allowzero", 0) and 0 in args[1]:
            raise ValueError(f"{path}: {label}: allowzero with a 0 in the shape is not a flat reshape")
        return ("flat", np.asarray(args[1]).reshape(-1), label)
    if node.input[0] != cur and op != "Add":
        raise ValueError(f"{path}: {label}: the data must be the first operand (x W or x B^T + C), "
                         f"not a weight times the data")
    if op == "Add":
        return ("add", np.asarray(args[1] if node.input[0] == cur else args[0], dtype=np.float64), label)
    B = args[1]
    if B is None or B.ndim != 2:
        raise ValueError(f"{path}: {label}: the weight must be a matrix, got shape "
                         f"{None if B is None else B.shape}")
    if op == "MatMul":
        return ("affine", B.T, np.zeros(B.shape[1]), label)
    if attrs.get("transA", 0):
        raise ValueError(f"{path}: {label}: transA=1 transposes the data; not an MLP layer")
    W = B if attrs.get("transB", 0) else B.T  # (n_out, n_in)
    W = float(attrs.get("alpha", 1.0)) * W
    C = args[2] if len(args) > 2 and node.input[2] else np.zeros(1)
    b = float(attrs.get("beta", 1.0)) * np.asarray(C, dtype=np.float64)
    return ("affine", W, _bias(b, W.shape[0], label, path), label)


def _bias(c: np.ndarray, n: int, label: str, path: Path) -> np.ndarray:
    """A per-sample bias of n entries from a broadcastable constant (scalar, (n,), (1, n))."""
    if c.size == 1:
        return np.full(n, float(c.reshape(-1)[0]))
    if c.size != n or (c.ndim >= 2 and c.shape[-1] != n):
        raise ValueError(f"{path}: {label}: the added constant has shape {c.shape}, not a bias of {n} entries")
    return c.reshape(-1).astype(np.float64)


def _fold(steps: list[tuple], width: int | None, path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Compose the affine pieces between ReLUs into the (W, b) layers of eq. (nn_structure)."""
    layers, pend, last_relu = [], None, False
    for step in steps:
        kind, label = step[0], step[-1]
        if kind == "affine":
            W, b = step[1], step[2]
            if width is not None and W.shape[1] != width:
                raise ValueError(f"{path}: {label} takes {W.shape[1]} inputs but gets {width}")
            pend = (W, b) if pend is None else (W @ pend[0], W @ pend[1] + b)
            width = W.shape[0]
        elif kind == "add":
            c = step[1]
            if width is None:
                width = c.size
            c = _bias(c, width, label, path)
            pend = (np.eye(width), c) if pend is None else (pend[0], pend[1] + c)
        elif kind == "flat":
            shape = step[1]
            last_ok = shape.size >= 1 and (shape[-1] == -1 or width in (None, shape[-1]))
            if not (last_ok and np.all(np.isin(shape[:-1], (-1, 0, 1)))):
                raise ValueError(f"{path}: {label} reshapes to {shape.tolist()}; only a reshape to a flat "
                                 f"vector (e.g. [-1], [1, -1], [-1, n]) fits an MLP")
            if width is None and shape[-1] > 0:
                width = int(shape[-1])
        elif kind == "id":
            continue
        elif kind == "relu":
            if pend is None and last_relu:
                continue  # relu(relu(z)) = relu(z)
            if pend is None:
                pend = _identity(width, label, path)  # a ReLU on the input itself
            layers.append(pend)
            pend, last_relu = None, True
    if pend is None:
        if not layers:
            raise ValueError(f"{path}: the graph has no Gemm, MatMul or Add layer")
        pend = _identity(width, "the output ReLU", path)  # ReluMLP ends affine: relu(h) = I relu(h) + 0
    layers.append(pend)
    return layers


def _identity(width: int | None, label: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    if width is None:
        raise ValueError(f"{path}: {label}: the input width is unknown (give the graph input a static last "
                         f"dimension)")
    return np.eye(width), np.zeros(width)


# -- ONNX out -------------------------------------------------------------------------------------

def save_onnx(model: ReluMLP, path, dtype=np.float64, opset: int = 17) -> None:
    """Write ``model`` as an ONNX graph x -> Gemm (transB=1) -> Relu -> ... -> Gemm -> y, atomically.

    float64 (the default) round-trips exactly through ``load_onnx``; input "x" has shape (N, n_in).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    dtype = np.dtype(dtype)
    elem = {np.dtype(np.float64): TensorProto.DOUBLE, np.dtype(np.float32): TensorProto.FLOAT}.get(dtype)
    if elem is None:
        raise ValueError(f"save_onnx: dtype must be float64 or float32, got {dtype}")
    nodes, inits, cur = [], [], "x"
    for i, (W, b) in enumerate(model.layers):
        inits += [numpy_helper.from_array(np.asarray(W, dtype), f"W{i}"),
                  numpy_helper.from_array(np.asarray(b, dtype), f"b{i}")]
        nodes.append(helper.make_node("Gemm", [cur, f"W{i}", f"b{i}"], [f"h{i}"], name=f"layer{i}", transB=1))
        cur = f"h{i}"
        if i < len(model.layers) - 1:
            nodes.append(helper.make_node("Relu", [cur], [f"z{i + 1}"], name=f"relu{i + 1}"))
            cur = f"z{i + 1}"
    nodes[-1].output[0] = "y"
    graph = helper.make_graph(nodes, model.name, [helper.make_tensor_value_info("x", elem, ["N", model.n_in])],
                              [helper.make_tensor_value_info("y", elem, ["N", model.n_out])], initializer=inits)
    onx = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)], producer_name="rrtguard")
    onx.ir_version = min(onx.ir_version, 8)  # readable by older runtimes; opset 17 needs IR >= 8
    onnx.checker.check_model(onx)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.onnx")
    onnx.save(onx, str(tmp))
    tmp.replace(path)
