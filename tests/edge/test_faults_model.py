"""Model faults (issue 8): a missing, truncated or incompatible model stops the daemon at start
with a StartupError that says what is wrong, before the autopilot hears anything from it."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path

import onnx
import pytest
from _fault_rig import journal, make_daemon
from helpers.wait import wait_until

from edge.mavlink.sim_autopilot import SimAutopilot
from edge.parts import StartupError


def with_metadata(model: Path, out: Path, **changes: str | None) -> Path:
    """A copy of ``model`` whose metadata keys ``nutsedge_<name>`` are changed (None removes)."""
    proto = onnx.load(str(model))
    meta = {p.key: p.value for p in proto.metadata_props}
    for name, value in changes.items():
        key = "nutsedge." + name
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(out))
    return out


def truncated(model: Path, out: Path) -> Path:
    data = model.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    return out


def empty(model: Path, out: Path) -> Path:
    out.write_bytes(b"")
    return out


def a_folder(model: Path, out: Path) -> Path:
    out.mkdir()
    return out


MakeModel = Callable[[Path, Path], Path]
CASES: dict[str, tuple[MakeModel, str]] = {
    "missing": (lambda m, out: out, r"no such model file"),
    "a folder": (a_folder, r"no such model file"),
    "empty": (empty, r"not a loadable ONNX model"),
    "truncated": (truncated, r"not a loadable ONNX model"),
    "newer contract": (
        lambda m, out: with_metadata(m, out, contract="2"),
        r"model contract v2, this edge understands v1",
    ),
    "no input size": (
        lambda m, out: with_metadata(m, out, input_hw=None),
        r"metadata lacks nutsedge\.input_hw",
    ),
    "input size not the graph's": (
        lambda m, out: with_metadata(m, out, input_hw="[256, 320]"),
        r"does not match metadata input_hw",
    ),
    "score threshold out of range": (
        lambda m, out: with_metadata(m, out, score_threshold="1.5"),
        r"nutsedge\.score_threshold must be in \[0, 1\]",
    ),
    "one class": (lambda m, out: with_metadata(m, out, class_names='["nutsedge"]'), r"class_names must list"),
    "bad postprocess": (
        lambda m, out: with_metadata(m, out, postprocess=json.dumps({"mask_nms_iou": 7})),
        r"mask_nms_iou must be in \(0, 1\]",
    ),
    "bad graph score floor": (
        lambda m, out: with_metadata(m, out, postprocess=json.dumps({"box_score_thresh_in_graph": "high"})),
        r"box_score_thresh_in_graph must be in \[0, 1\]",
    ),
}


@pytest.fixture
def autopilot() -> Iterator[SimAutopilot]:
    """An autopilot outside the daemon, so the test sees what reached it even when start fails."""
    with SimAutopilot(heartbeat_rate_hz=10) as sim:
        yield sim


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_model_stops_the_start_before_anything_is_sent(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot, case: str
) -> None:
    make, message = CASES[case]
    bad = make(edge_model, tmp_path / "model.onnx")
    run_dir = tmp_path / "run"
    d = make_daemon(bad, run_dir, f'link.url="{autopilot.peer_url}"')
    with pytest.raises(StartupError, match=r"^model: .*" + message):
        d.run()
    assert d.parts.link is None and d.parts.grabber is None, (
        "the daemon went on starting after the model failed"
    )
    assert not wait_until(lambda: bool(autopilot.received()), timeout_s=0.3), autopilot.received()
    assert journal(run_dir).entries == []
    assert json.loads((run_dir / "summary.json").read_text())["targets_sent"] == 0


def test_the_good_model_starts_against_the_same_autopilot(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot
) -> None:
    """The control: the same set-up with the untouched model (and one whose metadata was
    rewritten without a change) reaches the autopilot, so the failures above are the model's."""
    same = with_metadata(edge_model, tmp_path / "same.onnx")
    for model, name in ((edge_model, "a"), (same, "b")):
        d = make_daemon(model, tmp_path / name, f'link.url="{autopilot.peer_url}"', "run.max_frames=2")
        summary = d.run()
        assert summary["frames"] == 2 and summary["targets_sent"] > 0, summary
    assert autopilot.received("TIMESYNC") and autopilot.received("NUTSEDGE_SPRAY_TARGET")


def test_a_score_threshold_under_the_graphs_own_floor_is_refused_with_what_to_do(
    edge_model: Path, tmp_path: Path, autopilot: SimAutopilot
) -> None:
    """A file exported with --box-score-thresh 0.6 drops weaker detections inside its graph: a cart
    set to 0.5 would believe it sprays plants of 0.5-0.6 that it never sees, so it does not start."""
    post = json.loads(
        {p.key: p.value for p in onnx.load(str(edge_model)).metadata_props}["nutsedge.postprocess"]
    )
    floored = with_metadata(
        edge_model,
        tmp_path / "floored.onnx",
        postprocess=json.dumps({**post, "box_score_thresh_in_graph": 0.6}),
    )
    d = make_daemon(
        floored, tmp_path / "low", f'link.url="{autopilot.peer_url}"', "model.score_threshold=0.5"
    )
    with pytest.raises(
        StartupError, match=r"model\.score_threshold = 0\.5 is below 0\.6.*--box-score-thresh 0\.5"
    ):
        d.run()
    assert d.parts.link is None and not wait_until(lambda: bool(autopilot.received()), timeout_s=0.3)
    d = make_daemon(
        floored,
        tmp_path / "at",
        f'link.url="{autopilot.peer_url}"',
        "model.score_threshold=0.6",
        "run.max_frames=2",
    )
    assert d.run()["frames"] == 2
