"""Export a tiny random model, check it in onnxruntime against torch, through the edge's loader."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import torch

from edge.inference import InferenceEngine
from edge.model_contract import INPUT_NAME, OUTPUT_NAMES, parse_metadata
from export.metadata import config_digest, read_metadata
from export.onnx_export import OPSET, gather_merge_levels, resize_nodes_on_input_path
from export.parity import BOX_ATOL_PX, MASK_ATOL, SCORE_ATOL, check_parity
from export.pipeline import onnx_runner, torch_runner
from export.scenes import parity_frames, scene_frame, to_input
from export.wrapper import EdgeExportModule


def test_every_parity_frame_matches_one_to_one(exported: Any) -> None:
    report = exported.parity
    assert report.ok, report.summary()
    names = [f.name for f in report.frames]
    assert len(names) >= 3 and any(n.startswith("noise") for n in names)
    assert any(n.startswith("scene") for n in names) and any(n.startswith("turf") for n in names)
    for f in report.frames:
        assert f.n_torch > 0, "a random model with score_thresh 0.05 should detect something to compare"
        assert f.matched + f.boundary_swaps >= f.n_torch
        assert f.max_box_diff_px <= BOX_ATOL_PX and f.max_score_diff <= SCORE_ATOL
        assert f.max_mask_diff <= MASK_ATOL


def test_the_graph_has_the_contract_names_and_a_fixed_input(exported: Any, tiny: Any) -> None:
    model = onnx.load(str(exported.path))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == [INPUT_NAME]
    dims = [d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    h, w = tiny.config.model.input_height_px, tiny.config.model.input_width_px
    assert dims == [1, 3, h, w]
    assert tuple(o.name for o in model.graph.output) == OUTPUT_NAMES
    assert {op.domain: op.version for op in model.opset_import}.get("") == OPSET
    assert resize_nodes_on_input_path(model) == []
    # FPN levels are merged by Gather, not torchvision's ScatterElements over [N, C, 7, 7]; the
    # one ScatterElements per pooler left builds the 1-D inverse permutation of N indices.
    inferred = onnx.shape_inference.infer_shapes(model).graph
    rank = {v.name: len(v.type.tensor_type.shape.dim) for v in [*inferred.value_info, *inferred.output]}
    scatters = [n.output[0] for n in inferred.node if n.op_type == "ScatterElements"]
    assert scatters and all(rank.get(out) == 1 for out in scatters), {o: rank.get(o) for o in scatters}
    assert sum(n.op_type == "RoiAlign" for n in model.graph.node) >= 2


def test_gather_merge_levels_puts_every_roi_back_in_its_place() -> None:
    from torchvision.ops.poolers import _onnx_merge_levels

    levels = torch.tensor([2, 0, 1, 0, 3, 2, 2])
    per_level = [torch.randn(int((levels == k).sum()), 4, 7, 7) for k in range(4)]
    got = gather_merge_levels(levels, per_level)
    assert torch.equal(got, _onnx_merge_levels(levels, per_level))
    assert torch.equal(got[4], per_level[3][0]) and torch.equal(got[5], per_level[2][1])
    empty = gather_merge_levels(torch.tensor([1, 1]), [torch.zeros(0, 4, 7, 7), torch.ones(2, 4, 7, 7)])
    assert empty.shape == (2, 4, 7, 7) and bool((empty == 1).all())


def test_resize_on_the_input_path_is_found() -> None:
    """The detector of the check itself: a graph that resizes its input before any Conv."""
    from onnx import TensorProto, helper

    nodes = [
        helper.make_node("Mul", [INPUT_NAME, "k"], ["scaled"]),
        helper.make_node("Resize", ["scaled", "", "scales"], ["small"], name="input_resize"),
        helper.make_node("Conv", ["small", "wt"], ["feat"]),
        helper.make_node("Resize", ["feat", "", "scales"], ["up"], name="fpn_upsample"),
    ]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, [1, 3, 8, 8])],
        [helper.make_tensor_value_info("up", TensorProto.FLOAT, None)],
    )
    assert resize_nodes_on_input_path(helper.make_model(graph)) == ["input_resize"]


def test_metadata_round_trips_through_the_edge_contract(exported: Any, tiny: Any) -> None:
    meta = read_metadata(exported.path)
    import onnx

    proto = onnx.load(str(exported.path), load_external_data=False)
    assert proto.model_version >= 20_000_101_000_000, proto.model_version  # YYYYMMDDHHMMSS of the export
    assert meta["nutsedge.version"] in proto.doc_string and "metadata_props" in proto.doc_string
    contract = parse_metadata(meta)
    assert contract == parse_metadata(
        exported.contract.to_metadata() | {"nutsedge.parity": meta["nutsedge.parity"]}
    )
    m = tiny.config.model
    assert contract.input_hw == (m.input_height_px, m.input_width_px)
    assert contract.class_names == ("background", "nutsedge")
    assert contract.opset == OPSET
    assert contract.config_digest == config_digest(tiny.config_dict)
    assert contract.evaluation["recall"] == 0.76
    assert contract.score_threshold == 0.4  # taken from the evaluation figures
    assert contract.sigma_px == pytest.approx(tiny.config.train.sigma_px * m.input_width_px / 1200)
    assert contract.version.endswith(contract.config_digest[:8])
    extra = contract.extra
    assert extra["nutsedge.backbone"] == "mobilenet_v3_large_fpn"
    assert extra["nutsedge.architecture"] == "mask_rcnn"
    assert int(extra["nutsedge.mask_resolution"]) == m.mask_resolution
    assert json.loads(extra["nutsedge.postprocess"])["mask_nms_iou"] == 0.5
    assert json.loads(extra["nutsedge.parity"])["tolerances"]["box_atol_px"] == BOX_ATOL_PX


def test_config_digest_changes_with_the_config(tiny: Any) -> None:
    other = json.loads(json.dumps(tiny.config_dict))
    other["model"]["box_nms_thresh"] = 0.31
    assert config_digest(other) != config_digest(tiny.config_dict)
    assert config_digest(json.loads(json.dumps(tiny.config_dict))) == config_digest(tiny.config_dict)


def test_wrapper_equals_the_trained_models_own_inference(tiny: Any) -> None:
    """No resize and the same normalisation/padding: boxes and scores equal model([image])."""
    model = tiny.model
    model.roi_heads.mask_nms_thresh = None
    wrapper = EdgeExportModule(model=model, input_hw=(128, 128))
    x = torch.from_numpy(to_input(scene_frame((128, 128), seed=5).rgb))
    with torch.no_grad():
        boxes, scores, labels, masks = wrapper(x)
        ref = model([x[0]])[0]
    model.roi_heads.mask_nms_thresh = tiny.config.model.mask_nms_thresh
    assert boxes.shape[0] > 0
    torch.testing.assert_close(boxes, ref["boxes"])
    torch.testing.assert_close(scores, ref["scores"])
    assert torch.equal(labels, ref["labels"])
    assert masks.shape == (boxes.shape[0], 1, 28, 28) and 0 <= float(masks.min()) <= float(masks.max()) <= 1


def test_inference_engine_runs_the_export_like_torch(exported: Any, tiny: Any) -> None:
    engine = InferenceEngine(model_path=exported.path, threads=1, score_threshold=0.0)
    frame = scene_frame((128, 128), seed=9)
    result = engine.infer(frame.rgb)
    wrapper = EdgeExportModule(model=tiny.model, input_hw=(128, 128))
    ref = torch_runner(wrapper)(to_input(frame.rgb))
    assert len(result.instances) == len(ref["scores"]) > 0
    got_scores = sorted(i.score for i in result.instances)
    np.testing.assert_allclose(got_scores, np.sort(ref["scores"]), atol=SCORE_ATOL)
    for inst in result.instances:
        assert inst.prob_box.dtype == np.float32 and inst.prob_box.ndim == 2


def test_parity_detects_a_changed_graph(exported: Any, tiny: Any, tmp_path: Path) -> None:
    """Parity can fail: shift the mask logits' bias by 0.02 (probabilities move by up to 0.005)."""
    model = onnx.load(str(exported.path))
    from onnx import numpy_helper

    (init,) = [t for t in model.graph.initializer if t.name.endswith("mask_fcn_logits.bias")]
    arr = numpy_helper.to_array(init) + np.float32(0.02)
    init.CopyFrom(numpy_helper.from_array(arr.astype(np.float32), init.name))
    bad = tmp_path / "bad.onnx"
    onnx.save(model, str(bad))
    engine = InferenceEngine(model_path=bad, threads=1)
    wrapper = EdgeExportModule(model=tiny.model, input_hw=(128, 128))
    report = check_parity(
        parity_frames((128, 128)),
        torch_run=torch_runner(wrapper),
        onnx_run=onnx_runner(engine, wrapper.output_names),
        score_thresh=0.05,
    )
    assert not report.ok, report.summary()
    assert all("mask probability differs" in f.failures[0] for f in report.frames), report.summary()


def test_the_efficientnet_lite0_backbone_exports_with_parity(tmp_path: Path, tiny: Any) -> None:
    """The pretrained cart backbone (TF-"same" padding computed from shapes) exports and agrees."""
    import dataclasses

    from export.pipeline import export_model
    from train.model.builders import build_model
    from train.model.efficientnet_lite import LITE_MEAN

    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = tiny.config
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, backbone="efficientnet_lite0_fpn"))
    report = export_model(
        model=build_model(cfg.model).eval(),
        config=cfg,
        config_dict=cfg.to_dict(),
        out=tmp_path / "lite0.onnx",
        evaluation={"recall": 0.5},
        code_version="test",
    )
    assert report.parity.ok, report.parity.summary()
    assert all(f.n_torch > 0 for f in report.parity.frames)
    assert read_metadata(report.path)["nutsedge.backbone"] == "efficientnet_lite0_fpn"
    # the Lite normalisation is inside the graph: the edge feeds it the same uint8-derived input
    assert tuple(build_model(cfg.model).transform.image_mean) == LITE_MEAN
