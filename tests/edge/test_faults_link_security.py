"""Visible security (issue 13): rejected link frames (unsigned, bad signature, replayed, unknown)
reach the log (rate-limited), summary.json and the recording, and a key mismatch says so
(before: only "no autopilot heartbeat yet"). A refused target is logged once per reason, not
once per target (before: the reason carried a changing age, 158 lines in 70 s)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _fault_rig import make_daemon, step_for
from helpers.wait import wait_until

from edge.mavlink.frames import refusal_key
from edge.mavlink.link import MavLink
from edge.mavlink.link_types import SprayTarget
from edge.mavlink.signing import write_signing_key
from edge.mavlink.sim_autopilot import SimAutopilot


def test_a_signing_key_mismatch_is_named_and_counted(
    edge_model: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    ours, theirs = tmp_path / "ours.key", tmp_path / "theirs.key"
    write_signing_key(ours)
    their_key = write_signing_key(theirs)
    run_dir = tmp_path / "run"
    caplog.set_level(logging.WARNING)
    with SimAutopilot(heartbeat_rate_hz=10, signing_key=their_key) as sim:
        d = make_daemon(
            edge_model, run_dir, f'link.url="{sim.peer_url}"', f'link.signing_key="{ours}"', "sim.laps=0"
        )
        try:
            d.start()
            assert d.parts.link is not None
            link = d.parts.link
            assert not link.healthy
            reasons = "; ".join(link.health().reasons)
            step_for(d, 1.0)
            received = sim.received("NUTSEDGE_SPRAY_TARGET")
        finally:
            summary = d.close()
    assert "link frames are being rejected (bad signature" in reasons and "signing key mismatch?" in reasons
    assert received == []
    assert summary["link_rejects"]["bad_signature"] > 0, summary["link_rejects"]
    assert json.loads((run_dir / "summary.json").read_text())["link_rejects"]["bad_signature"] > 0
    lines = [
        r.getMessage()
        for r in caplog.records
        if r.getMessage().startswith("link frames rejected since start")
    ]
    assert len(lines) == 1 and "signing key mismatch?" in lines[0], lines
    not_ready = [r.getMessage() for r in caplog.records if r.getMessage().startswith("link not healthy yet")]
    assert not_ready and "signing key mismatch?" in not_ready[0]
    assert summary["frames"] > 0, "no frame was processed, so none was recorded"
    printed = subprocess.run(
        [str(Path(sys.executable).parent / "rerun"), "rrd", "print", *summary["recording"]],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "/metrics/drops/link_rejected_bad_signature" in printed.stdout, printed.stdout[-2000:]


def test_the_same_key_is_no_mismatch(edge_model: Path, tmp_path: Path) -> None:
    """The control: the same key on both ends: healthy, nothing rejected, no mismatch reason."""
    key_path = tmp_path / "k.key"
    key = write_signing_key(key_path)
    with SimAutopilot(heartbeat_rate_hz=10, signing_key=key) as sim:
        d = make_daemon(
            edge_model, tmp_path / "run", f'link.url="{sim.peer_url}"', f'link.signing_key="{key_path}"'
        )
        try:
            d.start()
            assert d.parts.link is not None and d.parts.link.healthy, (
                d.parts.link.health() if d.parts.link else None
            )
        finally:
            summary = d.close()
    assert summary["link_rejects"]["bad_signature"] == 0 and summary["link_rejects"]["unsigned"] == 0


def test_a_refused_target_is_logged_once_per_reason(caplog: pytest.LogCaptureFixture) -> None:
    sim = SimAutopilot(heartbeat_rate_hz=10).start()
    link = MavLink(url=sim.peer_url, heartbeat_timeout_s=0.3).start()
    try:
        link.set_pipeline_healthy(True)
        assert wait_until(lambda: link.healthy, timeout_s=5), link.health()
        sim.close()  # the autopilot goes away: "heartbeat lost (X s ago, ...)", X growing
        assert wait_until(lambda: not link.healthy, timeout_s=3)
        caplog.set_level(logging.WARNING, logger="edge.mavlink.link")
        reasons = set()
        for k in range(40):
            link.set_pipeline_healthy(True)
            result = link.send_target(
                SprayTarget(
                    target_id=k,
                    x_cart_m=0.1,
                    y_cart_m=0.0,
                    radius_m=0.03,
                    confidence=0.9,
                    captured_local_ns=time.monotonic_ns(),
                )
            )
            assert not result.sent
            reasons.add(result.reason)
            time.sleep(0.05)
    finally:
        link.close()
    assert len(reasons) > 1, "the reasons did not change: the test shows nothing"
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("spray target not sent")]
    # One line per reason without its numbers. On a loaded machine the loop can outlast the time
    # fix, so a second reason ("no time fix") may join the first: it gets its one line too.
    keys = {refusal_key(r) for r in reasons}
    assert len(lines) == len(keys) < len(reasons), (lines, keys)
    assert {refusal_key(m.removeprefix("spray target not sent: ")) for m in lines} == keys, lines
