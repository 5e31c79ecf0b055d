"""A model with the centre map exports it as a fixed-size output named in the contract; the edge
reads it, finds its peaks, and refuses a file whose graph and metadata disagree about it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from helpers.tiny_model import tiny_config

from edge.centre_map import centre_map_peaks
from edge.inference import InferenceEngine, ModelError
from export.checkpoint_io import LoadedModel
from export.pipeline import export_model
from train.model.builders import build_model
from train.training.config import RunConfig


def _map_config(**model_changes: object) -> RunConfig:
    """The tiny test model on the d8 backbone (frozen norms, as the cart's) with the centre head
    and the centre map, then ``model_changes``."""
    cfg = tiny_config(centre_head=True, centre_map=True, **model_changes)
    return dataclasses.replace(
        cfg, model=dataclasses.replace(cfg.model, backbone="efficientnet_lite0_fpn_s16_d8", norm="frozen")
    )


def _loaded(cfg: RunConfig, model: torch.nn.Module, source: Path) -> LoadedModel:
    """``model`` (built from ``cfg``) as ``export.checkpoint_io.load_trained`` would give it."""
    return LoadedModel(
        model=model, config=cfg, config_dict=cfg.to_dict(), code_version="test", evaluation={}, source=source
    )


@pytest.fixture(scope="module")
def exported_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = _map_config(detections_per_img=10, mask_nms_thresh=0.5, centre_map_peak_threshold=0.3)
    model = build_model(cfg.model).eval()
    with torch.no_grad():  # a map with peaks: raise the prior so some cells pass 0.3
        model.roi_heads.centre_map_head.logits.bias.fill_(0.0)
    out = tmp_path_factory.mktemp("cmap") / "cmap.onnx"
    result = export_model(
        model=model, config=cfg, config_dict=cfg.to_dict(), out=out, evaluation={}, code_version="test"
    )
    assert result.parity.ok, result.parity.summary()
    diffs = [f.max_centre_map_diff for f in result.parity.frames]
    assert all(d is not None and d <= 1e-3 for d in diffs), diffs  # the map was compared, and agrees
    assert "|Δcentre map|" in result.parity.summary()
    return out


def test_the_graph_gives_the_map_and_the_contract_names_its_stride_and_threshold(exported_map: Path) -> None:
    proto = onnx.load(str(exported_map))
    assert [o.name for o in proto.graph.output][-1] == "centre_map"
    eng = InferenceEngine(model_path=exported_map, threads=1)
    out = eng.run(np.zeros((1, 3, 128, 128), np.float32))
    assert out["centre_map"].shape == (1, 128 // 8, 128 // 8)  # the whole image, not per detection
    meta = {p.key: p.value for p in proto.metadata_props}
    assert json.loads(meta["nutsedge.postprocess"])["centre_map"] == {"stride_px": 8, "peak_threshold": 0.3}


def test_the_engine_reads_the_map_and_reports_its_peaks(exported_map: Path) -> None:
    eng = InferenceEngine(model_path=exported_map, threads=1)
    assert eng.centre_map is not None and eng.centre_map.peak_threshold == 0.3
    frame = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)  # input 128: scale 2
    res = eng.infer(frame)
    assert res.peaks_uv_px is not None and len(res.peaks_uv_px) > 0
    x, s = eng.prepare(frame)
    raw = eng.run(x)["centre_map"][0]
    want, _ = centre_map_peaks(raw, threshold=0.3, stride_px=8, scale=s)
    np.testing.assert_allclose(res.peaks_uv_px, want)
    assert s == 2.0 and (res.peaks_uv_px <= 64).all()  # frame px: input px / 2


def test_the_cli_sets_the_peak_threshold_in_the_contract(tmp_path: Path) -> None:
    from export.cli import with_peak_threshold

    torch.manual_seed(0)
    cfg = _map_config()
    loaded = _loaded(cfg, build_model(cfg.model).eval(), tmp_path / "x.pt")
    changed = with_peak_threshold(loaded, 0.55)
    assert changed.config.model.centre_map_peak_threshold == 0.55
    assert changed.config_dict["model"]["centre_map_peak_threshold"] == 0.55
    assert with_peak_threshold(loaded, None) is loaded
    with pytest.raises(ValueError, match=r"in \(0, 1\)"):
        with_peak_threshold(loaded, 1.0)


def test_a_file_whose_metadata_and_graph_disagree_is_refused(exported_map: Path, tmp_path: Path) -> None:
    proto = onnx.load(str(exported_map))
    for p in proto.metadata_props:
        if p.key == "nutsedge.postprocess":
            doc = json.loads(p.value)
            doc.pop("centre_map")
            p.value = json.dumps(doc)
    path = tmp_path / "no_spec.onnx"
    onnx.save(proto, str(path))
    with pytest.raises(ModelError, match="centre_map"):
        InferenceEngine(model_path=path, threads=1)
    for p in proto.metadata_props:
        if p.key == "nutsedge.postprocess":
            p.value = json.dumps({**json.loads(p.value), "centre_map": {"stride_px": 8, "peak_threshold": 2}})
    onnx.save(proto, str(path))
    with pytest.raises(ModelError, match="peak_threshold"):
        InferenceEngine(model_path=path, threads=1)


def test_the_map_follows_an_input_that_is_no_multiple_of_32(tmp_path: Path) -> None:
    """The transform pads the input to a multiple of 32; the map's padding cells are cut off, so
    a 100 x 100 input gives a 13 x 13 map (ceil(100 / 8)) that the edge accepts."""
    torch.manual_seed(0)
    cfg = _map_config(detections_per_img=10, input_width_px=100, input_height_px=100)
    out = tmp_path / "odd.onnx"
    result = export_model(
        model=build_model(cfg.model).eval(),
        config=cfg,
        config_dict=cfg.to_dict(),
        out=out,
        code_version="test",
    )
    assert result.parity.ok, result.parity.summary()
    eng = InferenceEngine(model_path=out, threads=1)
    assert eng.run(np.zeros((1, 3, 100, 100), np.float32))["centre_map"].shape == (1, 13, 13)
    frame = np.zeros((100, 100, 3), np.uint8)
    assert eng.infer(frame).peaks_uv_px is not None


def test_seed_proposals_export_and_the_cli_sets_them_and_the_box_nms(tmp_path: Path) -> None:
    """A graph with seed proposals agrees with torch (parity over the seeded boxes); the CLI's
    helpers change the seeds and the box NMS in the model, its config and the recorded config."""
    from export.cli import with_inference_limits, with_seed_peaks

    torch.manual_seed(0)
    cfg = _map_config(detections_per_img=10)
    model = build_model(cfg.model).eval()
    with torch.no_grad():
        model.roi_heads.centre_map_head.logits.bias.fill_(0.0)
    loaded = _loaded(cfg, model, tmp_path / "x.pt")
    seeded = with_inference_limits(with_seed_peaks(loaded, 6, 0.3), None, None, 0.8)
    assert model.roi_heads.seed_count == 6 and model.roi_heads.seed_threshold == 0.3
    assert model.roi_heads.nms_thresh == 0.8
    assert seeded.config.model.centre_map_seeds == 6 and seeded.config_dict["model"]["centre_map_seeds"] == 6
    assert seeded.config_dict["model"]["box_nms_thresh"] == 0.8
    assert with_seed_peaks(loaded, None, None) is loaded
    with pytest.raises(ValueError, match="--seed-threshold: needs --seed-peaks"):
        with_seed_peaks(loaded, None, 0.3)  # the model's own centre_map_seeds is 0
    with pytest.raises(ValueError, match="--seed-peaks"):
        with_seed_peaks(loaded, 201, None)
    with pytest.raises(ValueError, match="--box-nms-thresh"):
        with_inference_limits(loaded, None, None, 0.0)
    out = tmp_path / "seeded.onnx"
    result = export_model(
        model=seeded.model, config=seeded.config, config_dict=seeded.config_dict, out=out, code_version="test"
    )
    assert result.parity.ok, result.parity.summary()
    digest = {p.key: p.value for p in onnx.load(str(out)).metadata_props}["nutsedge.config_digest"]
    out0 = tmp_path / "unseeded.onnx"
    model.roi_heads.seed_count, model.roi_heads.nms_thresh = 0, cfg.model.box_nms_thresh
    export_model(model=loaded.model, config=cfg, config_dict=cfg.to_dict(), out=out0, code_version="test")
    assert {p.key: p.value for p in onnx.load(str(out0)).metadata_props}["nutsedge.config_digest"] != digest

    def max_pools(path: Path) -> int:  # the seeds' 3 x 3 peak test is one more MaxPool in the graph
        return sum(n.op_type == "MaxPool" for n in onnx.load(str(path)).graph.node)

    assert max_pools(out) == max_pools(out0) + 1
    model.roi_heads.seed_count, model.roi_heads.seed_threshold = 6, 0.999  # no peak is that high
    none = export_model(
        model=model, config=cfg, config_dict=cfg.to_dict(), out=tmp_path / "none.onnx", code_version="test"
    )
    assert none.parity.ok, none.parity.summary()  # zero seeds: an empty concatenation in the graph
    trained = dataclasses.replace(
        cfg, model=dataclasses.replace(cfg.model, centre_map_seeds=6, centre_map_seeds_in_training=True)
    )
    unseeded = with_seed_peaks(_loaded(trained, model, tmp_path / "z.pt"), 0, None)  # trained with seeds
    assert (
        unseeded.config.model.centre_map_seeds == 0 and not unseeded.config.model.centre_map_seeds_in_training
    )
    assert model.roi_heads.seed_count == 0
    no_map = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, centre_map=False))
    plain = _loaded(no_map, build_model(no_map.model).eval(), tmp_path / "y.pt")
    with pytest.raises(ValueError, match="no centre map"):
        with_seed_peaks(plain, 4, None)
