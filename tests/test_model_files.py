"""Bad model files (issue 15, items 4, 5, 6, 8): each row writes one crafted file and expects one ValueError that
starts with the file's path and names the field; nothing is allocated for absurd headers, nothing blocks on a FIFO."""
import io
import os
import warnings
import zipfile

import numpy as np
import pytest

from rrtguard.boxes import Box
from rrtguard.io import MAX_ENTRIES, load_model, load_model_with_extras, model_eps_x
from rrtguard.model import ReluMLP, robot_net

torch = pytest.importorskip("torch")
nn = torch.nn


def _layers(**over):
    """The arrays of a 3-4-2 net, with entries replaced (None drops one)."""
    rng = np.random.default_rng(0)
    a = {"W0": rng.normal(size=(4, 3)), "b0": rng.normal(size=4), "W1": rng.normal(size=(2, 4)),
         "b1": rng.normal(size=2)}
    a.update(over)
    return {k: v for k, v in a.items() if v is not None}


def _npz(p, **over):
    np.savez(p, **_layers(**over))
    return p


def _npy_bytes(header_shape, dtype="<f8", data=b"\0" * 64):
    """An .npy member whose header claims ``header_shape`` but holds only ``data``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": header_shape})
    return buf.getvalue() + data


def _huge_npz(p):
    with zipfile.ZipFile(p, "w") as zf:   # W0 claims 10^7 x 10^7 float64 = 728 TiB
        zf.writestr("W0.npy", _npy_bytes((10**7, 10**7)))
        zf.writestr("b0.npy", _npy_bytes((10**7,)))
    return p


def _seq():
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2))


def _param(t):
    return nn.Parameter(t, requires_grad=False)


def _pt(p, layer, key, value):
    s = _seq()
    s[layer]._parameters[key] = value
    torch.save(s, p)
    return p


def _renamed_npy(p):
    np.save(p.with_suffix(".npy"), np.ones(3))
    os.rename(p.with_suffix(".npy"), p)
    return p


def _script(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit's deprecation notice
        torch.jit.save(torch.jit.script(_seq()), p)
    return p


def _write(data: bytes):
    def write(p):
        p.write_bytes(data)
        return p
    return write


def _fifo(p):
    os.mkfifo(p)
    return p


# name -> (file name, writer(path) -> path, regex the message must match after "<path>: ")
CASES = {
    "npy renamed npz": ("a.npz", _renamed_npy, r"single \.npy array renamed \.npz"),
    "not a zip": ("a.npz", _write(b"PK junk"), r"not a readable \.npz"),
    "728 TiB header": ("a.npz", _huge_npz, r"array 'W0' claims shape \(10000000, 10000000\).*at most"),
    "complex npz": ("a.npz", lambda p: _npz(p, W1=np.ones((2, 4)) * (1 + 1j)), r"'W1' holds complex numbers"),
    "object npz": ("a.npz", lambda p: _npz(p, b0=np.array([1, "a", None, 2], dtype=object)), r"'b0' holds Python"),
    "string npz": ("a.npz", lambda p: _npz(p, b1=np.array(["1", "2"])), r"'b1' holds text"),
    "bool npz": ("a.npz", lambda p: _npz(p, b1=np.array([True, False])), r"'b1' holds booleans"),
    "W1 missing": ("a.npz", lambda p: _npz(p, W1=None), r"missing array W1 "),
    "W2 missing": ("a.npz", lambda p: _npz(p, W3=np.ones((2, 2)), b3=np.ones(2)), r"missing arrays W2, b2"),
    "b0 missing": ("a.npz", lambda p: _npz(p, b0=None), r"missing array b0"),
    "no W0": ("a.npz", lambda p: np.savez(p, eps_x=np.ones(2)) or p, r"no array W0"),
    "unknown array": ("a.npz", lambda p: _npz(p, eps=np.ones(2)), r"unknown array eps \("),
    "2-D bias": ("a.npz", lambda p: _npz(p, b1=np.ones((2, 2))), r"b1 must be a vector of 2 entries, got shape"),
    "bias length": ("a.npz", lambda p: _npz(p, b0=np.ones(3)), r"b0 has 3 entries but W0 has 4 rows"),
    "NaN weight": ("a.npz", lambda p: _npz(p, W0=np.full((4, 3), np.nan)), r"W0 or b0 has a NaN"),
    "directory": ("a.npz", lambda p: p.mkdir() or p, r"not a regular file"),
    "FIFO npz": ("a.npz", _fifo, r"not a regular file"),
    "FIFO pt": ("a.pt", _fifo, r"not a regular file"),
    "FIFO onnx": ("a.onnx", _fifo, r"not a regular file"),
    "int weight pt": None,  # loads: integers convert to float64 exactly (test_int_weights_load_exactly)
    "str bias pt": ("a.pt", lambda p: _pt(p, 0, "bias", "abcd"), r"layer 0 bias: is a str, not a tensor"),
    "sparse pt": ("a.pt", lambda p: _pt(p, 2, "weight", _param(torch.ones(2, 4).to_sparse())),
                  r"layer 2 weight: .*sparse"),
    "complex pt": ("a.pt", lambda p: _pt(p, 0, "weight", nn.Parameter(torch.ones(4, 3, dtype=torch.complex128))),
                   r"layer 0 weight: must hold real numbers, got torch.complex128"),
    "2-D bias pt": ("a.pt", lambda p: _pt(p, 0, "bias", nn.Parameter(torch.ones(4, 1))), r"b0 must be a vector"),
    "TorchScript": ("a.pt", _script, r"TorchScript archive \(torch.jit.save\); .* torch.save\(model\)$"),
    "state_dict": ("a.pt", lambda p: torch.save(_seq().state_dict(), p) or p, r"holds a OrderedDict"),
}


@pytest.mark.parametrize("case", [k for k, v in CASES.items() if v is not None])
def test_bad_model_file_is_one_value_error_naming_file_and_field(case, tmp_path):
    name, write, needle = CASES[case]
    p = write(tmp_path / name)
    with pytest.raises(ValueError) as info:
        load_model_with_extras(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}: "), msg
    assert __import__("re").search(needle, msg[len(str(p)) + 2:]), msg
    assert "\n" not in msg
    assert info.value.__cause__ is None and (info.value.__context__ is None or info.value.__suppress_context__)


def test_the_header_check_refuses_before_allocating(tmp_path, monkeypatch):
    """The 728 TiB file is refused from its header: np.load (which would allocate) is never reached."""
    p = _huge_npz(tmp_path / "h.npz")
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("np.load was called"))
    with pytest.raises(ValueError, match="claims shape"):
        load_model(p)
    # the limit is on the sum over arrays: two arrays each under it but together over it are refused too
    n = MAX_ENTRIES // 2 + 1
    with zipfile.ZipFile(tmp_path / "two.npz", "w") as zf:
        zf.writestr("W0.npy", _npy_bytes((n,)))
        zf.writestr("b0.npy", _npy_bytes((n,)))
    with pytest.raises(ValueError, match="array 'b0' claims shape"):
        load_model(tmp_path / "two.npz")


def test_int_weights_load_exactly(tmp_path):
    s = _seq()
    s[0]._parameters["weight"] = nn.Parameter(torch.arange(12, dtype=torch.int64).reshape(4, 3), requires_grad=False)
    torch.save(s, tmp_path / "int.pt")
    np.savez(tmp_path / "int.npz", **_layers(W0=np.arange(12).reshape(4, 3)))
    for f in ("int.pt", "int.npz"):
        m = load_model(tmp_path / f)
        assert m.layers[0][0].dtype == np.float64 and np.array_equal(m.layers[0][0], np.arange(12).reshape(4, 3))


def test_pt_loads_with_weights_only(tmp_path):
    """A pickle that would run code when unpickled is refused by the weights-only unpickler: nothing runs."""
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"model": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match=r"evil.pt: not a torch.nn.Sequential .*posix.system"):
        load_model(tmp_path / "evil.pt")
    assert not marker.exists()


def test_the_torch_error_is_cut_at_a_word(tmp_path):
    (tmp_path / "t.pt").write_bytes(b"PK\x03\x04" + b"x" * 300)  # a broken zip: torch's long message
    with pytest.raises(ValueError) as info:
        load_model(tmp_path / "t.pt")
    cause = str(info.value).split("(", 1)[1]
    assert cause.endswith(")") and (cause.endswith(" ...)") or len(cause) < 170)


X = Box([0, 0], [10, 4])


@pytest.mark.parametrize("eps, needle", [
    ([1e300, 0.1], r"eps_x\[0\] = 1e\+300 is at least half the width of X in dimension 0 \(10\)"),
    ([0.1, 2.0], r"eps_x\[1\] = 2 is at least half the width"),
    ([-0.1, 0.1], r"eps_x: must be >= 0"),
    ([np.nan, 0.1], r"eps_x: every number must be finite"),
    ([np.inf, 0.1], r"eps_x: every number must be finite"),
    ([0.1, 0.1, 0.1], r"eps_x: expected 2 numbers, got 3"),
    (0.1, r"eps_x: expected 2 numbers, got a scalar"),
    (np.ones((2, 2)), r"eps_x: expected a flat list of numbers"),
    (np.array([1 + 1j, 0]), r"eps_x.* holds complex numbers"),
])
def test_bad_eps_x_in_a_model_file(eps, needle, tmp_path):
    p = tmp_path / "m.npz"
    robot_net().save(p, eps_x=eps)
    with pytest.raises(ValueError, match=needle) as info:
        _, extras = load_model_with_extras(p)
        model_eps_x(p, extras, X)
    assert str(info.value).startswith(f"{p}: ")


def test_good_eps_x_and_round_trip(tmp_path):
    p = tmp_path / "m.npz"
    robot_net().save(p, eps_x=[0.1, 1.9])
    model, extras = load_model_with_extras(p)
    assert np.array_equal(model_eps_x(p, extras, X), [0.1, 1.9])
    assert model_eps_x(p, {}, X) is None
    assert isinstance(model, ReluMLP) and np.array_equal(model.layers[1][0], robot_net().layers[1][0])


@pytest.mark.parametrize("case", ["728 TiB header", "W2 missing", "FIFO npz", "complex pt", "TorchScript",
                                  "eps_x 1e300", "map eps_x 1e300", "campaign map eps_x 1e300"])
def test_bad_model_files_on_the_command_line(case, tmp_path, capsys):
    """Exit 2, one line naming the file, nothing written."""
    from conftest import ROBOT_MAZE
    from test_fuzz_inputs import assert_bad_input, run_cli

    argv = ["plan-and-track", ROBOT_MAZE]
    if case == "eps_x 1e300":
        p = tmp_path / "m.npz"
        robot_net().save(p, eps_x=[1e300, 0.05])
    elif case in ("map eps_x 1e300", "campaign map eps_x 1e300"):
        p = tmp_path / "map.toml"
        p.write_text(ROBOT_MAZE.read_text().replace("eps_x = [0.05, 0.05]", "eps_x = [1e300, 0.05]"))
        argv = ["plan-and-track" if case.startswith("map") else "campaign", p]
    else:
        name, write, _ = CASES[case]
        p = write(tmp_path / name)
    if "map eps_x" not in case:
        argv += ["--model", p]
    rc, _, err = run_cli(argv + ["--out", tmp_path / "out"], capsys)
    assert_bad_input(rc, err, str(p))
    assert not (tmp_path / "out").exists()
