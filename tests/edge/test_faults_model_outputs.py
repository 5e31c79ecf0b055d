"""Hostile model outputs (issue 13): a graph that meets the contract but outputs NaN, absurd
boxes or masks of the wrong shape. Each such frame is dropped and counted, the log says so at
a bounded rate, a model that keeps doing it is declared unhealthy (no heartbeat, no target),
and ``nutsedge doctor`` calls it a FAIL. The models are the test's real exported model with one
node appended to an output, run in onnxruntime."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx
import pytest
from _fault_rig import make_daemon, step_until
from helpers.wait import wait_until
from onnx import helper, numpy_helper

from edge.cli_run import doctor_main
from edge.inference import ModelOutputError, check_outputs
from edge.mavlink.sim_autopilot import SimAutopilot
from edge.skeleton import box_map_from_roi


def with_output_op(model: Path, out: Path, output: str, op: str, value: float | None = None) -> Path:
    """A copy of ``model`` whose graph output ``output`` passes through one more node:
    ``Mul`` / ``Add`` by ``value``, or ``DropLast`` (a Slice that drops the last row on axis 0)."""
    proto = onnx.load(str(model))
    graph = proto.graph
    raw = f"{output}_raw"
    for node in graph.node:
        node.output[:] = [raw if o == output else o for o in node.output]
        node.input[:] = [raw if i == output else i for i in node.input]
    if op in ("Mul", "Add"):
        assert value is not None
        const = numpy_helper.from_array(np.array(value, np.float32), name=f"{output}_const")
        graph.initializer.append(const)
        graph.node.append(helper.make_node(op, [raw, const.name], [output]))
    else:
        for name, v in (("starts", 0), ("ends", -1), ("axes", 0)):
            graph.initializer.append(
                numpy_helper.from_array(np.array([v], np.int64), name=f"{output}_{name}")
            )
        graph.node.append(
            helper.make_node("Slice", [raw, f"{output}_starts", f"{output}_ends", f"{output}_axes"], [output])
        )
    for o in graph.output:  # the output's length may change: leave its shape to the runtime
        if o.name == output:
            o.type.tensor_type.ClearField("shape")
    onnx.save(proto, str(out))
    return out


HOSTILE = {
    "nan boxes": (("boxes", "Mul", float("nan")), "non_finite"),
    "inf scores": (("scores", "Add", float("inf")), "non_finite"),
    "1e9 px boxes": (("boxes", "Mul", 1e7), "absurd_box"),
    "masks of the wrong count": (("mask_probs", "DropLast", None), "wrong_shape"),
}


@pytest.fixture
def autopilot() -> Iterator[SimAutopilot]:
    with SimAutopilot(heartbeat_rate_hz=10) as sim:
        yield sim


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_model_with_hostile_outputs_is_dropped_counted_and_declared_unhealthy(
    edge_model: Path,
    tmp_path: Path,
    autopilot: SimAutopilot,
    case: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    (output, op, value), reason = HOSTILE[case]
    bad = with_output_op(edge_model, tmp_path / "bad.onnx", output, op, value)
    run_dir = tmp_path / "run"
    d = make_daemon(bad, run_dir, f'link.url="{autopilot.peer_url}"', "sim.laps=0")
    caplog.set_level(logging.WARNING, logger="nutsedge.daemon")
    try:
        d.start()
        assert step_until(d, lambda: sum(d.stats.model_output_dropped.values()) >= 30, timeout_s=60)
        assert not d.model_health.healthy
    finally:
        summary = d.close()
    assert summary["model_output_dropped"].get(reason, 0) >= 30, summary["model_output_dropped"]
    assert summary["model_healthy"] is False
    assert summary["targets_sent"] == 0 and summary["frames"] == 0
    assert autopilot.received("NUTSEDGE_SPRAY_TARGET") == []
    dropped_lines = [r for r in caplog.records if "dropped: model output" in r.getMessage()]
    assert 1 <= len(dropped_lines) <= 2, [r.getMessage() for r in dropped_lines]
    assert any("model declared unhealthy" in r.getMessage() for r in caplog.records)
    assert json.loads((run_dir / "summary.json").read_text())["model_output_dropped"][reason] >= 30


def test_an_unhealthy_model_stops_the_heartbeat(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot
) -> None:
    """Fail closed at the autopilot too: once the model is declared unhealthy the daemon no
    longer heartbeats (the autopilot sees the companion as gone)."""
    bad = with_output_op(edge_model, tmp_path / "bad.onnx", "boxes", "Mul", float("nan"))
    d = make_daemon(bad, tmp_path / "run", f'link.url="{autopilot.peer_url}"', "sim.laps=0")
    try:
        d.start()
        assert wait_until(lambda: bool(autopilot.received("HEARTBEAT")), timeout_s=5.0)
        assert step_until(d, lambda: not d.model_health.healthy, timeout_s=60)
        count = len(autopilot.received("HEARTBEAT"))
        step_until(d, lambda: False, timeout_s=4.0)  # the link heartbeats at 1 Hz when allowed
        later = len(autopilot.received("HEARTBEAT"))
    finally:
        d.close()
    assert later - count <= 1, f"{later - count} heartbeats while the model was unhealthy"


def test_a_good_model_stays_healthy_through_one_bad_frame() -> None:
    """One broken frame is dropped; a model is declared unhealthy only when it keeps doing it."""
    from edge.inference import ModelHealth

    h = ModelHealth(window=20, max_bad=5)
    changes = [h.add(bad=k == 3) for k in range(30)]
    assert h.healthy and not any(changes)
    for _ in range(5):
        h.add(bad=True)
    assert not h.healthy
    for _ in range(19):
        h.add(bad=False)
    assert not h.healthy, "healthy again before a full window of good frames"
    assert h.add(bad=False) and h.healthy


def test_doctor_fails_a_model_whose_outputs_are_nan(
    edge_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = with_output_op(edge_model, tmp_path / "bad.onnx", "boxes", "Mul", float("nan"))
    size = ["--set", "camera.width_px=480", "--set", "camera.height_px=320"]
    assert doctor_main(["--set", f'model.path="{bad}"', *size]) == 1
    out = capsys.readouterr().out
    assert "FAIL model outputs: model output non_finite" in out, out
    assert doctor_main(["--set", f'model.path="{edge_model}"', *size]) == 0, capsys.readouterr().out
    assert "ok   model outputs: 5 detections on the shipped test frame" in capsys.readouterr().out


# ----------------------------------------------------------------------------- the boundary


def test_check_outputs_names_what_is_wrong() -> None:
    good = {
        "boxes": np.array([[10, 10, 50, 40]], np.float32),
        "scores": np.array([0.9], np.float32),
        "mask_probs": np.zeros((1, 1, 28, 28), np.float32),
    }
    boxes, scores, masks = check_outputs(good, frame_wh=(200, 100), scale=0.5)
    assert scores.tolist() == [np.float32(0.9)]
    assert boxes.tolist() == [[20, 20, 100, 80]] and masks is not None and masks.shape == (1, 28, 28)
    cases = {
        "non_finite": {**good, "mask_probs": np.full((1, 1, 28, 28), np.nan, np.float32)},
        "wrong_shape": {**good, "mask_probs": np.zeros((1, 28), np.float32)},
        "wrong_shape ": {**good, "mask_probs": np.zeros((1, 1, 28, 14), np.float32)},  # not square
        "bad_score": {**good, "scores": np.array([3.0], np.float32)},
        "absurd_box": {**good, "boxes": np.array([[10, 10, 5, 40]], np.float32)},  # inverted
    }
    for reason, out in cases.items():
        with pytest.raises(ModelOutputError) as err:
            check_outputs(out, frame_wh=(200, 100), scale=0.5)
        assert err.value.reason == reason.strip(), (reason, str(err.value))
    empty = {"boxes": np.zeros((0, 4), np.float32), "scores": np.zeros(0, np.float32)}
    b, s, m = check_outputs(empty, frame_wh=(200, 100), scale=1.0)
    assert b.shape == (0, 4) and s.shape == (0,) and m is None


def test_a_box_far_outside_the_frame_is_clipped_before_the_mask_is_resized() -> None:
    """Only the visible part is computed: a 1e9 px box costs what the frame costs (the old
    code resized the whole box first: OpenCV tried to allocate exabytes)."""
    roi = np.random.default_rng(0).random((28, 28), dtype=np.float32)
    m, off = box_map_from_roi(roi, (-1e9, -1e9, 1e9, 1e9), (80, 120))
    assert m.shape == (80, 120) and off == (0, 0)
    # Where a box is partly outside, the cut equals the part of the full resize (old way).
    import cv2

    box = (-30.0, 10.0, 70.0, 60.0)
    full = cv2.resize(roi, (100, 50), interpolation=cv2.INTER_LINEAR)
    cut, off = box_map_from_roi(roi, box, (80, 120))
    assert off == (0, 10) and cut.shape == (50, 70)
    np.testing.assert_allclose(cut, full[:, 30:], atol=1e-5)
