"""rrtguard.io: .npz / .pt / .onnx networks in, ONNX out; every bad file is one ValueError naming it."""
import warnings

import numpy as np
import pytest

from rrtguard.io import load_model, load_model_with_extras, save_onnx
from rrtguard.model import ReluMLP, robot_net

onnx = pytest.importorskip("onnx")
torch = pytest.importorskip("torch")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402
from onnx.reference import ReferenceEvaluator  # noqa: E402


def _torch_mlp(seed=0, sizes=(5, 16, 8, 3)):
    torch.manual_seed(seed)
    mods = []
    for i in range(len(sizes) - 1):
        mods += [torch.nn.Linear(sizes[i], sizes[i + 1]), torch.nn.ReLU()]
    return torch.nn.Sequential(*mods[:-1]).eval()


def _export(seq, path, sample):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(seq, (sample,), str(path), dynamo=False)
    return path


def _ops(path):
    return [n.op_type for n in onnx.load(str(path)).graph.node]


def _graph(path, nodes, inits=(), n_in=3, n_out=2, inputs=None, elem=TensorProto.FLOAT):
    """Write a hand-built graph x -> ... -> y with float32 initializers."""
    inputs = inputs or [helper.make_tensor_value_info("x", elem, ["N", n_in])]
    g = helper.make_graph(nodes, "g", inputs, [helper.make_tensor_value_info("y", elem, ["N", n_out])],
                          initializer=[numpy_helper.from_array(np.asarray(a, np.float32), k) for k, a in inits])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def _matches_torch(model, seq, n_in, rng):
    z = rng.normal(size=(200, n_in))
    with torch.no_grad():
        ref = seq(torch.as_tensor(z, dtype=torch.float32)).double().numpy()
    # float32 torch vs float64 of the same (float32) weights: agreement to float32 rounding
    assert np.max(np.abs(model.forward(z) - ref)) < 1e-5 * max(1.0, np.max(np.abs(ref)))
    # and exact-to-1e-6 against torch in float64 with those very weights
    with torch.no_grad():
        ref64 = seq.double()(torch.as_tensor(z)).numpy()
    seq.float()
    assert np.allclose(model.forward(z), ref64, rtol=0, atol=1e-6)


def test_torch_export_gemm_and_matmul_add_match_torch(tmp_path):
    rng = np.random.default_rng(0)
    seq = _torch_mlp()
    gemm = _export(seq, tmp_path / "gemm.onnx", torch.zeros(1, 5))
    mm = _export(seq, tmp_path / "mm.onnx", torch.zeros(5))  # a 1-D sample: MatMul + Add(bias, .)
    assert set(_ops(gemm)) == {"Gemm", "Relu"}
    assert set(_ops(mm)) == {"MatMul", "Add", "Relu"}
    for p in (gemm, mm):
        model = load_model(p)
        assert model.hidden_sizes == [16, 8] and model.n_in == 5 and model.n_out == 3
        assert model.layers[0][0].dtype == np.float64
        _matches_torch(model, seq, 5, rng)
        back = ReluMLP.from_torch(seq)
        assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(model.layers, back.layers))


def test_hand_built_graph_with_constants_and_shape_noops(tmp_path):
    """MatMul + Add (constant first and second), Gemm with transB=0, alpha, beta; Constant-node weights;
    the Identity / Flatten / Reshape exporters put around an MLP.  Checked against onnx's reference runtime."""
    rng = np.random.default_rng(1)
    W0, b0 = rng.normal(size=(3, 4)), rng.normal(size=4)      # x W0 + b0 (MatMul layout)
    B1, c1 = rng.normal(size=(4, 2)), rng.normal(size=(1, 2))  # Gemm transB=0
    wconst = helper.make_node("Constant", [], ["W0"], value=numpy_helper.from_array(W0.astype(np.float32)))
    nodes = [helper.make_node("Flatten", ["x"], ["f"]), wconst,
             helper.make_node("MatMul", ["f", "W0"], ["m"], name="mm0"),
             helper.make_node("Add", ["b0", "m"], ["a"]),  # constant first, as torch writes it
             helper.make_node("Relu", ["a"], ["r"]),
             helper.make_node("Reshape", ["r", "shape"], ["r2"]),
             helper.make_node("Gemm", ["r2", "B1", "c1"], ["g"], alpha=0.5, beta=2.0, transB=0),
             helper.make_node("Add", ["g", "d"], ["i"]),  # constant second: folded into the same layer
             helper.make_node("Identity", ["i"], ["y"])]
    inits = [("b0", b0), ("B1", B1), ("c1", c1), ("d", np.float32(0.25) * np.ones(2))]
    p = _graph(tmp_path / "hand.onnx", nodes, inits)
    m = onnx.load(str(p))
    m.graph.initializer.append(numpy_helper.from_array(np.array([-1, 4], np.int64), "shape"))
    onnx.save(m, str(p))
    model = load_model(p)
    assert [W.shape for W, _ in model.layers] == [(4, 3), (2, 4)]
    z = rng.normal(size=(50, 3)).astype(np.float32)
    ref = ReferenceEvaluator(str(p)).run(None, {"x": z})[0]
    assert np.allclose(model.forward(z.astype(np.float64)), ref, rtol=0, atol=1e-5)
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    exact = 0.5 * (np.maximum(z @ f32(W0) + f32(b0), 0) @ f32(B1)) + 2.0 * f32(c1) + 0.25
    assert np.allclose(model.forward(z.astype(np.float64)), exact, rtol=0, atol=1e-12)


def test_gemm_trans_b_and_relu_on_input_and_output_are_exact(tmp_path):
    rng = np.random.default_rng(2)
    W = rng.normal(size=(2, 3)).astype(np.float32)
    nodes = [helper.make_node("Relu", ["x"], ["r"]),
             helper.make_node("Gemm", ["r", "W"], ["g"], transB=1),  # no C: a zero bias
             helper.make_node("Relu", ["g"], ["y"])]
    p = _graph(tmp_path / "relus.onnx", nodes, [("W", W)])
    model = load_model(p)
    z = rng.normal(size=(40, 3))
    want = np.maximum(np.maximum(z, 0) @ W.astype(np.float64).T, 0)
    assert np.array_equal(model.forward(z), want)  # identity layers are exact
    assert model.hidden_sizes == [3, 2]


def test_save_onnx_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    net = ReluMLP([(rng.normal(size=(6, 4)), rng.normal(size=6)), (rng.normal(size=(5, 6)), rng.normal(size=5)),
                   (rng.normal(size=(2, 5)), rng.normal(size=2))])
    p = tmp_path / "net.onnx"
    save_onnx(net, p)
    back = load_model(p)
    assert all(np.array_equal(W, W2) and np.array_equal(b, b2) for (W, b), (W2, b2) in zip(net.layers, back.layers))
    z = rng.normal(size=(30, 4))
    assert np.allclose(ReferenceEvaluator(str(p)).run(None, {"x": z})[0], net.forward(z), rtol=0, atol=1e-12)
    save_onnx(robot_net(), p, dtype=np.float32)  # robot weights are exact in float32
    assert np.array_equal(load_model(p).forward(np.ones((3, 4))), robot_net().forward(np.ones((3, 4))))
    assert not list(tmp_path.glob("*.tmp*"))


def test_pt_and_npz_round_trips(tmp_path):
    seq = robot_net().to_torch()
    torch.save(seq, tmp_path / "robot.pt")
    torch.save(seq, tmp_path / "robot.PTH")
    z = np.random.default_rng(4).uniform(-1, 10, size=(50, 4))
    for name in ("robot.pt", "robot.PTH"):
        model, extras = load_model_with_extras(tmp_path / name)
        assert extras == {}
        assert np.array_equal(model.forward(z), seq(torch.as_tensor(z)).detach().numpy())
    robot_net().save(tmp_path / "robot.npz", eps_x=np.array([0.1, 0.2]))
    model, extras = load_model_with_extras(tmp_path / "robot.npz")
    assert np.array_equal(model.forward(z), robot_net().forward(z))
    assert list(extras) == ["eps_x"] and np.array_equal(extras["eps_x"], [0.1, 0.2])
    assert np.array_equal(load_model(tmp_path / "robot.npz").forward(z), robot_net().forward(z))


def _mlp_nodes(act):
    return [helper.make_node("Gemm", ["x", "W0", "b0"], ["h"], name="fc0", transB=1),
            helper.make_node(act, ["h"], ["a"], name="act"),
            helper.make_node("Gemm", ["a", "W1", "b1"], ["y"], transB=1)]


_INITS = [("W0", np.ones((4, 3))), ("b0", np.zeros(4)), ("W1", np.ones((2, 4))), ("b1", np.zeros(2))]


def _bad_files(d):
    torch.save(torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Tanh(), torch.nn.Linear(4, 2)), d / "tanh.pt")
    (d / "corrupt.onnx").write_bytes(b"\x08\x07garbage that is not a protobuf \xff\xfe")
    good = _graph(d / "good.onnx", _mlp_nodes("Relu"), _INITS).read_bytes()
    (d / "trunc.onnx").write_bytes(good[: len(good) // 2])
    (d / "model.h5").write_bytes(b"x")
    conv = [helper.make_node("Conv", ["x", "W0"], ["y"])]
    two_in = [helper.make_tensor_value_info(k, TensorProto.FLOAT, ["N", 3]) for k in ("x", "x2")]
    branch = [helper.make_node("Relu", ["x"], ["r"]), helper.make_node("Relu", ["x"], ["s"]),
              helper.make_node("Add", ["r", "s"], ["y"])]
    dyn = [helper.make_node("Relu", ["W0"], ["r"]), helper.make_node("MatMul", ["x", "r"], ["y"])]  # W = relu(W0)
    return {
        "missing onnx": (d / "missing.onnx", "no such model file"),
        "missing pt": (d / "missing.pt", "no such model file"),
        "missing npz": (d / "missing.npz", "no such model file"),
        "corrupt onnx": (d / "corrupt.onnx", "not a readable ONNX model"),
        "truncated onnx": (d / "trunc.onnx", "not a readable ONNX model"),
        "unknown suffix": (d / "model.h5", r"unknown model file type '.h5'; supported: .npz, .pt, .pth, .onnx"),
        "tanh onnx": (_graph(d / "tanh.onnx", _mlp_nodes("Tanh"), _INITS), r"node 'act' \(Tanh\) is not supported"),
        "sigmoid onnx": (_graph(d / "sig.onnx", _mlp_nodes("Sigmoid"), _INITS), r"'act' \(Sigmoid\)"),
        "conv onnx": (_graph(d / "conv.onnx", conv, _INITS[:1]), r"node #0 \(Conv\) is not supported"),
        "two inputs": (_graph(d / "two.onnx", _mlp_nodes("Relu"), _INITS, inputs=two_in), "2 inputs"),
        "branch": (_graph(d / "branch.onnx", branch, n_out=3), "not a single chain"),
        "dynamic weight": (_graph(d / "dyn.onnx", dyn, [("W0", np.ones((3, 4)))], n_out=4), "'r' is computed"),
        "tanh pt": (d / "tanh.pt", "Tanh; only Linear and ReLU"),
    }


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    return _bad_files(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize("case", ["missing onnx", "missing pt", "missing npz", "corrupt onnx", "truncated onnx",
                                  "unknown suffix", "tanh onnx", "sigmoid onnx", "conv onnx", "two inputs",
                                  "branch", "dynamic weight", "tanh pt"])
def test_bad_files_are_one_value_error_naming_the_file(case, bad_files):
    path, needle = bad_files[case]
    with pytest.raises(ValueError, match=needle) as info:
        load_model_with_extras(path)
    assert str(info.value).startswith(f"{path}: ")
    # no chained traceback from the parser: one error
    assert info.value.__cause__ is None and (info.value.__context__ is None or info.value.__suppress_context__)


def test_onnx_shape_errors_name_the_node(tmp_path):
    nodes = [helper.make_node("Reshape", ["x", "s"], ["r"], name="rs"),
             helper.make_node("Gemm", ["r", "W0", "b0"], ["h"], transB=1),
             helper.make_node("Gemm", ["h", "W1", "b1"], ["y"], transB=1)]
    p = _graph(tmp_path / "rs.onnx", nodes, _INITS)
    m = onnx.load(str(p))
    m.graph.initializer.append(numpy_helper.from_array(np.array([3, 1], np.int64), "s"))
    onnx.save(m, str(p))
    with pytest.raises(ValueError, match=r"rs.onnx: node 'rs' \(Reshape\) reshapes to \[3, 1\]"):
        load_model(p)
    wide = [("W0", np.ones((4, 5)))] + _INITS[1:]
    with pytest.raises(ValueError, match=r"fc0' \(Gemm\) takes 5 inputs but gets 3"):
        load_model(_graph(tmp_path / "wide.onnx", _mlp_nodes("Relu"), wide))
