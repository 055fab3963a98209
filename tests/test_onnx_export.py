"""The rrtguard[onnx] extra: torch.onnx.export (default exporter, needs onnxscript) gives a file load_model reads."""
from __future__ import annotations

import numpy as np
import pytest

from rrtguard.io import load_model_with_extras


def test_torch_onnx_export_round_trips(tmp_path):
    pytest.importorskip("onnxscript")
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    seq = torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.ReLU(), torch.nn.Linear(8, 4))
    f = tmp_path / "net.onnx"
    torch.onnx.export(seq, (torch.zeros(1, 6),), str(f), input_names=["x"], output_names=["y"],
                      dynamic_axes={"x": {0: "N"}})
    model, _ = load_model_with_extras(f)
    z = np.random.default_rng(0).normal(size=(16, 6))
    want = seq(torch.as_tensor(z, dtype=torch.float32)).detach().numpy()
    np.testing.assert_allclose(model.forward(z), want, atol=1e-5)
