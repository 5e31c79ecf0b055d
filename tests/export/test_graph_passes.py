from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper
from torch import nn

from export.graph_passes import fold_pads_into_convs
from train.model.efficientnet_lite import SameConv2d


def _run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return np.asarray(sess.run(None, {sess.get_inputs()[0].name: x})[0])


def test_same_padding_folds_into_the_convs_with_identical_output(tmp_path: Path) -> None:
    """Lite0's TF-"same" convolutions (strided: asymmetric pads; depthwise 5x5) export with a
    Pad each; folded into the Conv, the graph has none left and gives the same numbers."""
    torch.manual_seed(0)
    net = nn.Sequential(
        SameConv2d(3, 8, 3, 2, bias=False),
        nn.ReLU6(),
        SameConv2d(8, 8, 5, 2, groups=8, bias=False),
        SameConv2d(8, 8, 3, 1, groups=8, bias=False),
    ).eval()
    x = torch.rand(1, 3, 64, 90)
    path = tmp_path / "same.onnx"
    torch.onnx.export(net, (x,), str(path), dynamo=False, opset_version=17, input_names=["x"])
    model = onnx.load(str(path))
    assert sum(n.op_type == "Pad" for n in model.graph.node) == 3
    before = _run(model, x.numpy())
    assert fold_pads_into_convs(model) == 3
    assert not [n for n in model.graph.node if n.op_type == "Pad"]
    onnx.checker.check_model(model)
    after = _run(model, x.numpy())
    np.testing.assert_allclose(after, before, atol=1e-6)
    np.testing.assert_allclose(after, net(x).detach().numpy(), atol=1e-5)


@pytest.mark.parametrize(
    "mode, value",
    [("reflect", 0.0), ("constant", 1.0)],
)
def test_pads_that_are_not_zero_padding_stay(mode: str, value: float) -> None:
    pads = helper.make_tensor("pads", TensorProto.INT64, [8], [0, 0, 1, 1, 0, 0, 1, 1])
    fill = helper.make_tensor("fill", TensorProto.FLOAT, [], [value])
    w = helper.make_tensor("w", TensorProto.FLOAT, [1, 1, 3, 3], np.ones(9, np.float32).tolist())
    graph = helper.make_graph(
        [
            helper.make_node("Pad", ["x", "pads", "fill"], ["p"], mode=mode),
            helper.make_node("Conv", ["p", "w"], ["y"]),
        ],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 1, 5, 5])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1, 5, 5])],
        initializer=[pads, fill, w],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    x = np.random.default_rng(0).random((1, 1, 5, 5), dtype=np.float32)
    before = _run(model, x)
    assert fold_pads_into_convs(model) == 0
    np.testing.assert_allclose(_run(model, x), before)
