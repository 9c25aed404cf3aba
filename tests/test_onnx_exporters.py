"""Both torch ONNX exporters give the same model: the dynamo graph of a model equals the torchscript one within
the shipped models' parity bound (docs/onnx.md says why torchscript stays the default)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from followme_core.errors import MissingDependencyError, OptionError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.parametrize("predictor", ["kalman", "stgcnn@stgcnn-default-3s"])
def test_the_dynamo_graph_equals_the_torchscript_graph(predictor, tmp_path):
    pytest.importorskip("onnx", reason="export needs the train extra")
    pytest.importorskip("onnxscript", reason="the dynamo exporter needs onnxscript")
    from followme_core.api import create_predictor
    from followme_core.runtime import OnnxPredictor
    from followme_core.runtime.export import export_onnx
    from followme_core.testing import example_batch

    name, _, shipped = predictor.partition("@")
    model = create_predictor(name, ROOT / "models_onnx" / "checkpoints" / shipped if shipped else None)
    batch = example_batch(6, pred_len=30, seed=2)
    outputs = {}
    for exporter in ("torchscript", "dynamo"):
        card = export_onnx(model, tmp_path / f"{exporter}.onnx", f"{batch.pred_len / 10:g}s", 10, batch.pred_len, 10.0, exporter=exporter)
        assert card["exported_with"]["exporter"] == exporter
        outputs[exporter] = OnnxPredictor(tmp_path / f"{exporter}.onnx").predict(batch, num_samples=5, seed=1)
    scale = np.abs(outputs["torchscript"]).max()
    np.testing.assert_allclose(outputs["dynamo"], outputs["torchscript"], rtol=0, atol=1e-4 + 1e-6 * scale)


def test_an_unknown_exporter_or_a_missing_onnxscript_is_one_line(monkeypatch, tmp_path):
    pytest.importorskip("torch", reason="export needs the train extra")
    from followme_core.api import create_predictor
    from followme_core.runtime.export import export_onnx

    with pytest.raises(OptionError, match="exporter: 'jit' is not one of torchscript, dynamo"):
        export_onnx(create_predictor("kalman"), tmp_path / "m.onnx", "3s", 10, 30, 10.0, exporter="jit")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnxscript" else real(name, *a))
    with pytest.raises(MissingDependencyError, match="needs onnxscript"):
        export_onnx(create_predictor("kalman"), tmp_path / "m.onnx", "3s", 10, 30, 10.0, exporter="dynamo")
