"""edge.journal: durable JSON lines; a SIGKILLed process loses no target it reported as sent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from edge.journal import JournalEntry, JournalError, TargetJournal, read_journal

REPO = Path(__file__).resolve().parents[2]


def entry(target_id: int, event: str = "sent", reason: str | None = None, **extra: object) -> JournalEntry:
    return JournalEntry(
        event=event,  # type: ignore[arg-type]
        target_id=target_id,
        x_cart_m=0.25 + target_id * 0.001,
        y_cart_m=-0.05,
        radius_m=0.03,
        confidence=0.9,
        frame_index=target_id // 3,
        capture_time_usec=1_700_000_000_000_000 + target_id,
        reason=reason,
        extra=extra,
    )


def test_lines_carry_every_field_in_order(tmp_path: Path) -> None:
    path = tmp_path / "j" / "targets.jsonl"
    with TargetJournal(path) as journal:
        assert journal.record([entry(1), entry(2, "dropped", "stale frame", latency_ms=812.5)]) == 2
        assert journal.record([entry(3, "cancelled", "link lost")]) == 1
        assert journal.record([]) == 0
    lines = path.read_text().splitlines()
    assert len(lines) == 3
    first = json.loads(lines[0])
    assert list(first) == [
        "seq",
        "t_wall",
        "t_mono_ns",
        "event",
        "target_id",
        "reason",
        "x_cart_m",
        "y_cart_m",
        "radius_m",
        "confidence",
        "frame_index",
        "capture_time_usec",
    ]
    assert first["event"] == "sent" and first["reason"] is None and first["x_cart_m"] == pytest.approx(0.251)
    assert first["t_wall"].endswith("+00:00")
    contents = read_journal(path)
    assert not contents.torn
    assert [e["seq"] for e in contents.entries] == [0, 1, 2]
    assert contents.entries[1]["latency_ms"] == 812.5 and contents.entries[1]["reason"] == "stale frame"
    assert contents.target_ids("sent") == [1]
    assert contents.target_ids("dropped") == [2]
    assert contents.target_ids("cancelled") == [3]


def test_write_ahead_keyword_api_and_unresolved_intents(tmp_path: Path) -> None:
    path = tmp_path / "wa.jsonl"
    base = {"x_cart_m": 0.3, "y_cart_m": 0.01, "radius_m": 0.03, "confidence": 0.8, "frame_index": 4}
    with TargetJournal(path) as journal:
        journal.intent(target_id=1, update=False, **base)
        journal.sent(target_id=1, update=False, capture_time_usec=123, **base)
        journal.intent(target_id=2, update=True, **base)
        journal.dropped(target_id=3, reason="out_of_reach", update=False, **base)
        journal.intent(target_id=4, **base)
        journal.cancelled(target_id=4, reason="link lost", **base)
        journal.intent(target_id=5, **base)  # "killed" before its sent line
    contents = read_journal(path)
    assert [e["event"] for e in contents.entries] == [
        "intent", "sent", "intent", "dropped", "intent", "cancelled", "intent"
    ]  # fmt: skip
    assert (
        contents.entries[0]["capture_time_usec"] is None and contents.entries[1]["capture_time_usec"] == 123
    )
    assert contents.entries[2]["update"] is True
    assert [e["target_id"] for e in contents.unresolved] == [2, 5]
    with pytest.raises(TypeError):
        TargetJournal(tmp_path / "x.jsonl").sent(x_cart_m=0.1)  # no target_id


def test_entries_are_validated() -> None:
    with pytest.raises(ValueError, match="needs a reason"):
        entry(1, "dropped")
    with pytest.raises(ValueError, match="event"):
        entry(1, "sprayed")
    with pytest.raises(ValueError, match="journal fields"):
        entry(1, seq=4)


def test_non_finite_numbers_become_null(tmp_path: Path) -> None:
    path = tmp_path / "t.jsonl"
    with TargetJournal(path, fsync=False) as journal:
        journal.record([JournalEntry(**{**entry(1).__dict__, "confidence": float("nan")})])
    assert read_journal(path).entries[0]["confidence"] is None  # strict JSON, no NaN token


def test_torn_last_line_is_reported_then_cut_on_reopen(tmp_path: Path) -> None:
    path = tmp_path / "t.jsonl"
    with TargetJournal(path) as journal:
        journal.record([entry(1), entry(2)])
    with path.open("ab") as f:
        f.write(b'{"seq":2,"t_wall":"2026-')  # a kill mid-write
    contents = read_journal(path)
    assert contents.torn and contents.torn_tail.startswith(b'{"seq":2')
    assert contents.target_ids() == [1, 2]
    with TargetJournal(path) as journal:
        assert journal.recovered_torn_bytes.startswith(b'{"seq":2')
        assert journal.lines_written == 2
        journal.record([entry(3)])
    contents = read_journal(path)
    assert not contents.torn
    assert [e["seq"] for e in contents.entries] == [0, 1, 2]
    assert contents.target_ids() == [1, 2, 3]


def test_a_bad_line_in_the_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "t.jsonl"
    path.write_text('{"seq":0}\nnot json\n{"seq":2}\n')
    with pytest.raises(JournalError, match="line 2"):
        read_journal(path)
    path.write_text('{"seq":0}\n{"seq":1,"t_w\n')  # unparsable *last* line: torn, not an error
    assert read_journal(path).torn_tail == b'{"seq":1,"t_w'


def test_unwritable_journal_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "dir").mkdir()
    with pytest.raises(JournalError, match="cannot open"):
        TargetJournal(tmp_path / "dir")
    journal = TargetJournal(tmp_path / "ok.jsonl")
    journal.close()
    with pytest.raises(JournalError, match="closed"):
        journal.record([entry(1)])


CHILD = textwrap.dedent(
    """
    import sys
    from edge.journal import JournalEntry, TargetJournal
    journal = TargetJournal(sys.argv[1])
    target = 0
    frame = 0
    while True:
        batch = []
        for _ in range(3):
            batch.append(JournalEntry(event="sent", target_id=target, x_cart_m=0.1, y_cart_m=0.0,
                                      radius_m=0.03, confidence=0.8, frame_index=frame,
                                      capture_time_usec=frame * 200000))
            target += 1
        journal.record(batch)  # durable first ...
        for e in batch:        # ... then reported
            print("sent", e.target_id, flush=True)
        frame += 1
    """
)


def test_sigkill_loses_no_target_reported_as_sent(tmp_path: Path) -> None:
    path = tmp_path / "targets.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    assert proc.stdout is not None
    reported: list[int] = []
    deadline = time.monotonic() + 30
    try:
        while len(reported) < 300 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            reported.append(int(line.split()[1]))
        os.kill(proc.pid, signal.SIGKILL)  # while it keeps writing
        rest, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    reported += [int(line.split()[1]) for line in rest.splitlines() if line.count(" ") == 1]
    assert proc.returncode == -signal.SIGKILL
    assert len(reported) >= 300, "the child did not report enough targets in 30 s"
    journalled = set(read_journal(path).target_ids("sent"))
    missing = sorted(set(reported) - journalled)
    assert not missing, f"reported as sent but not in the journal: {missing[:10]}"
