"""The weights of an exported nutsedge ONNX file, back as a state_dict (to train on from it).

``torch.onnx.export`` in eval mode keeps the heads' tensors under their torch names (FPN, RPN,
box, mask and centre heads) but folds each BatchNorm of the body into the convolution before it:
the graph holds W' = W·γ/√(σ²+ε) and b' = β − μ·γ/√(σ²+ε) under generated names, in the order
the convolutions run. So the body's convolutions get the folded (W', b') in order, and each
BatchNorm becomes the identity plus b' (γ = 1, β = b', μ = 0, σ² = 1 − ε): the same function
exactly, as long as that BatchNorm keeps these statistics, i.e. with ``[model] norm = "frozen"``
(trainable BatchNorm would train on batch statistics the file no longer holds).

The exporter stores equal tensors once, under one name (the zero biases of an untrained model):
a file whose tensors were never trained apart can miss names, which is an error here.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchvision.ops import FrozenBatchNorm2d

_NORMS = (nn.BatchNorm2d, FrozenBatchNorm2d)


class OnnxWeightsError(ValueError):
    """The ONNX file's weights do not fit the model (another architecture or an unknown graph)."""


def state_dict_from_onnx(
    model: nn.Module, onnx_path: str | Path, *, allow_missing: tuple[str, ...] = ()
) -> dict[str, torch.Tensor]:
    """``model``'s state_dict with every tensor taken from ``onnx_path`` (module docstring);
    raises OnnxWeightsError naming what does not fit. Keys starting with ``allow_missing`` may
    be absent from the file (layers new to the model): they are left out of the result."""
    import onnx
    from onnx import numpy_helper

    path = Path(onnx_path)
    if not path.is_file():
        raise OnnxWeightsError(f"{path}: no such ONNX file")
    try:
        graph = onnx.load(str(path)).graph
    except Exception as exc:  # protobuf errors have several types
        raise OnnxWeightsError(f"{path}: not a readable ONNX file ({exc})") from exc
    tensors = {t.name: torch.from_numpy(numpy_helper.to_array(t).copy()) for t in graph.initializer}
    dst = model.state_dict()
    out: dict[str, torch.Tensor] = {}
    for k, v in dst.items():
        if k in tensors:
            if tuple(tensors[k].shape) != tuple(v.shape):
                raise OnnxWeightsError(
                    f"{path}: {k} is {tuple(tensors[k].shape)} there, {tuple(v.shape)} in the model"
                )
            out[k] = tensors[k].to(v.dtype)
    body = getattr(getattr(model, "backbone", None), "body", None)
    if body is None:
        raise OnnxWeightsError("the model has no backbone.body to put the folded convolutions in")
    mods = list(body.named_modules())
    # Convolutions without a norm after them (squeeze-excitation, say) keep their names.
    convs = [
        (n, m) for n, m in mods if isinstance(m, nn.Conv2d) and f"backbone.body.{n}.weight" not in tensors
    ]
    norms = [(n, m) for n, m in mods if isinstance(m, _NORMS)]
    folded = [t for name, t in tensors.items() if name.startswith("onnx::")]
    if len(convs) != len(norms) or len(folded) != 2 * len(convs):
        raise OnnxWeightsError(
            f"{path}: {len(folded)} unnamed tensors for {len(convs)} body convolutions and {len(norms)} "
            "norms; expected a weight and a bias per convolution (a file exported from this architecture)"
        )
    for i, ((cname, conv), (nname, norm)) in enumerate(zip(convs, norms, strict=True)):
        w, b = folded[2 * i], folded[2 * i + 1]
        if tuple(w.shape) != tuple(conv.weight.shape) or b.shape != (conv.out_channels,):
            raise OnnxWeightsError(
                f"{path}: folded tensor pair {i} is {tuple(w.shape)} / {tuple(b.shape)}, the body's "
                f"convolution {cname} is {tuple(conv.weight.shape)}"
            )
        eps = float(norm.eps)
        out[f"backbone.body.{cname}.weight"] = w
        out[f"backbone.body.{nname}.weight"] = torch.ones_like(b)
        out[f"backbone.body.{nname}.bias"] = b
        out[f"backbone.body.{nname}.running_mean"] = torch.zeros_like(b)
        out[f"backbone.body.{nname}.running_var"] = torch.full_like(b, 1.0 - eps)
    missing = [
        k
        for k in dst
        if k not in out and not k.endswith("num_batches_tracked") and not k.startswith(allow_missing)
    ]
    if missing:
        shown = ", ".join(missing[:6]) + (f" (+{len(missing) - 6} more)" if len(missing) > 6 else "")
        raise OnnxWeightsError(f"{path}: no tensor for {shown}")
    for k in dst:
        if k.endswith("num_batches_tracked"):
            out[k] = dst[k]
    return out
