"""Optional speed-ups of an exported model, each to be adopted only if measured faster with
bounded drift (issue 5): onnxruntime graph optimisation levels, static (calibrated QDQ) int8
quantisation on representative synthetic frames, fp16 weight storage. Dynamic int8 was 3-4×
slower here (DESIGN.md) and is not offered.

Every variant keeps the contract (input/output names, metadata) so the edge loads it unchanged;
its drift is measured with export.parity against the fp32 file.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from edge.model_contract import INPUT_NAME
from export.metadata import read_metadata, write_metadata
from export.scenes import Frame, to_input

LEVELS = ("basic", "extended", "all")


def make_session(
    path: Path,
    *,
    threads: int = 2,
    level: str = "all",
    spinning: bool = True,
    profile_prefix: str | None = None,
) -> Any:
    """An onnxruntime CPU session with explicit threads and optimisation level.

    spinning=False sets ``session.intra_op.allow_spinning`` to 0: on a loaded 2-core machine the
    spinning worker threads steal the core the other one needs (measured: 127 -> 77 ms p50).
    """
    import onnxruntime as ort

    names = {
        "disabled": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = names[level]
    if not spinning:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if profile_prefix is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = profile_prefix
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def latency_ms(session: Any, x: np.ndarray, *, runs: int, warmup: int = 2) -> dict[str, float]:
    """p50 / p95 / min of ``session.run`` on one input, milliseconds."""
    for _ in range(warmup):
        session.run(None, {INPUT_NAME: x})
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        session.run(None, {INPUT_NAME: x})
        times.append((time.perf_counter() - t0) * 1e3)
    return percentiles(times)


def percentiles(times_ms: Sequence[float]) -> dict[str, float]:
    s = sorted(times_ms)
    if not s:
        return {"p50_ms": float("nan"), "p95_ms": float("nan"), "min_ms": float("nan")}
    p95 = s[min(len(s) - 1, int(round(0.95 * (len(s) - 1))))]
    return {"p50_ms": statistics.median(s), "p95_ms": p95, "min_ms": s[0]}


class _FrameReader:
    """onnxruntime.quantization CalibrationDataReader over synthetic frames."""

    def __init__(self, frames: Sequence[Frame]) -> None:
        self._items = iter([{INPUT_NAME: to_input(f.rgb)} for f in frames])

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._items, None)


def quantize_static_qdq(src: Path, dst: Path, *, frames: Sequence[Frame]) -> Path:
    """Static int8 (QDQ, per-channel weights, MinMax calibration over ``frames``) of Conv/Gemm/MatMul.

    The detection post-processing (NMS, RoiAlign, TopK) stays float. Metadata is carried over.
    """
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Reader(_FrameReader, CalibrationDataReader):  # onnxruntime is untyped: the base is Any
        pass

    quantize_static(
        str(src),
        str(dst),
        Reader(frames),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QInt8,
        weight_type=QuantType.QInt8,
        op_types_to_quantize=["Conv", "Gemm", "MatMul"],
    )
    write_metadata(dst, read_metadata(src))
    return dst


def fp16_weights(src: Path, dst: Path, *, min_elements: int = 1024) -> Path:
    """fp16 storage of the large float32 weights, each cast back to float32 by a Cast node in the
    graph (onnxruntime folds those at load): about half the file, the same float32 compute.

    (onnxruntime.transformers.float16.convert_float_to_float16 produced an invalid graph for this
    model: it does not follow names into the If subgraphs of the detection post-processing.)
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(src))
    graph = model.graph
    casts = []
    keep = []
    for init in graph.initializer:
        if init.data_type == TensorProto.FLOAT and int(np.prod(init.dims)) >= min_elements:
            half = numpy_helper.from_array(
                numpy_helper.to_array(init).astype(np.float16), init.name + "_fp16"
            )
            keep.append(half)
            casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT))
        else:
            keep.append(init)
    del graph.initializer[:]
    graph.initializer.extend(keep)
    nodes = list(graph.node)
    del graph.node[:]
    graph.node.extend(casts + nodes)
    onnx.save(model, str(dst))
    write_metadata(dst, read_metadata(src))
    return dst


def profile_by_op_type(
    path: Path, x: np.ndarray, *, threads: int = 2, runs: int = 5, prefix: str
) -> dict[str, float]:
    """onnxruntime's profiler: mean milliseconds per run spent in each op type, largest first."""
    import json

    sess = make_session(path, threads=threads, profile_prefix=prefix)
    sess.run(None, {INPUT_NAME: x})  # warm-up (profiled too; subtracted below by run count)
    for _ in range(runs):
        sess.run(None, {INPUT_NAME: x})
    trace = Path(sess.end_profiling())
    events = json.loads(trace.read_text())
    totals: dict[str, float] = {}
    for e in events:
        if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time"):
            op = e.get("args", {}).get("op_name", "?")
            totals[op] = totals.get(op, 0.0) + e["dur"] / 1e3
    trace.unlink(missing_ok=True)
    return dict(sorted(((k, v / (runs + 1)) for k, v in totals.items()), key=lambda kv: -kv[1]))
