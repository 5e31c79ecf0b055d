"""Exact rewrites of an exported graph that onnxruntime does not do for itself.

``fold_pads_into_convs``: EfficientNet-Lite0's TensorFlow "same" padding exports as a zero
``Pad`` before each strided or depthwise ``Conv`` (its pads a Constant through a Cast, so
onnxruntime's own Pad fusion does not fire). Each such Pad costs a copy of the map and, worse,
breaks onnxruntime's blocked-layout (NCHWc) chain with a reorder on each side: at 640 × 427,
2 threads, 12 ms of Pad and 15 ms of reorders out of ~100 ms (ORT profile, load ~4). ONNX's
Conv takes asymmetric ``pads`` itself, so the Pad folds into it with the same result.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from onnx import numpy_helper

SHAPE_OPS = frozenset(
    {"ConstantOfShape", "Cast", "Reshape", "Transpose", "Slice", "Concat", "Unsqueeze", "Squeeze", "Gather"}
)
"""Ops the legacy exporter uses to lay out F.pad's pads; folded here when their inputs are constant."""
SMALL_ELEMENTS = 64
"""Only small tensors are evaluated (pads, shapes), never weights."""


def _constant_values(model: Any) -> dict[str, np.ndarray]:
    """Tensor name → value of every small tensor computable from constants alone: initializers,
    Constant nodes and the shape ops of :data:`SHAPE_OPS` on those (evaluated one node at a time
    by ONNX's reference implementation, in the graph's topological order)."""
    from onnx import helper
    from onnx.reference import ReferenceEvaluator

    values = {
        init.name: numpy_helper.to_array(init)
        for init in model.graph.initializer
        if int(np.prod(init.dims)) <= SMALL_ELEMENTS
    }
    for node in model.graph.node:
        if node.op_type == "Constant":
            for attr in node.attribute:
                if attr.name == "value" and int(np.prod(attr.t.dims)) <= SMALL_ELEMENTS:
                    values[node.output[0]] = numpy_helper.to_array(attr.t)
        elif node.op_type in SHAPE_OPS and all(not i or i in values for i in node.input):
            if node.op_type == "ConstantOfShape" and np.prod(values[node.input[0]]) > SMALL_ELEMENTS:
                continue
            inputs = [i for i in node.input if i]
            single = helper.make_graph(
                [node],
                "fold",
                [
                    helper.make_tensor_value_info(i, helper.np_dtype_to_tensor_dtype(values[i].dtype), None)
                    for i in inputs
                ],
                [helper.make_tensor_value_info(o, 0, None) for o in node.output],
            )
            opset = [
                helper.make_opsetid(
                    "", next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
                )
            ]
            result = ReferenceEvaluator(helper.make_model(single, opset_imports=opset)).run(
                None, {i: values[i] for i in inputs}
            )
            values.update(zip(node.output, (np.asarray(r) for r in result), strict=True))
    return values


def fold_pads_into_convs(model: Any) -> int:
    """Fold each constant zero ``Pad`` of spatial dims whose only consumer is an unpadded ``Conv``
    into that Conv's ``pads``; returns how many were folded. Rewrites ``model`` in place."""
    values = _constant_values(model)
    graph = model.graph
    consumers: dict[str, list[Any]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    outputs = {o.name for o in graph.output}
    folded: list[Any] = []
    for pad in graph.node:
        if pad.op_type != "Pad" or pad.input[1] not in values:
            continue
        mode = next((a.s.decode() for a in pad.attribute if a.name == "mode"), "constant")
        fill = values.get(pad.input[2]) if len(pad.input) > 2 and pad.input[2] else np.zeros(1)
        users = consumers.get(pad.output[0], [])
        if mode != "constant" or fill is None or np.any(fill != 0) or pad.output[0] in outputs:
            continue
        if len(users) != 1 or users[0].op_type != "Conv" or users[0].input[0] != pad.output[0]:
            continue
        conv = users[0]
        pads = [int(v) for v in values[pad.input[1]].reshape(-1)]
        if len(pads) != 8 or any(v < 0 for v in pads) or any(pads[i] for i in (0, 1, 4, 5)):
            continue  # only H / W of an NCHW map
        attrs = {a.name: a for a in conv.attribute}
        if "auto_pad" in attrs and attrs["auto_pad"].s not in (b"", b"NOTSET"):
            continue
        if "pads" in attrs and any(attrs["pads"].ints):
            continue
        new_pads = [pads[2], pads[3], pads[6], pads[7]]  # [top, left, bottom, right]
        if "pads" in attrs:
            del attrs["pads"].ints[:]
            attrs["pads"].ints.extend(new_pads)
        else:
            from onnx import helper

            conv.attribute.append(helper.make_attribute("pads", new_pads))
        conv.input[0] = pad.input[0]
        folded.append(pad)
    for pad in folded:
        graph.node.remove(pad)
    return len(folded)
