"""TIMESYNC offset maths: exact with symmetric delays, least-uncertain sample wins, reboot resets."""

from __future__ import annotations

from edge.mavlink.timesync import TimesyncEstimator, timesync_sample

MS = 1_000_000


def _reply(offset_ns: int, sent_ns: int, up_ns: int, down_ns: int) -> tuple[int, int, int]:
    """(ts1, tc1, now) of a round trip with the given one-way delays."""
    tc1 = sent_ns + up_ns + offset_ns
    return sent_ns, tc1, sent_ns + up_ns + down_ns


def test_symmetric_delays_give_the_exact_offset() -> None:
    ts1, tc1, now = _reply(offset_ns=-5_000 * MS, sent_ns=10_000 * MS, up_ns=3 * MS, down_ns=3 * MS)
    s = timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now)
    assert s.offset_ns == -5_000 * MS
    assert s.rtt_ns == 6 * MS


def test_estimate_uses_the_smallest_round_trip_and_bounds_its_error() -> None:
    est = TimesyncEstimator()
    true_offset = 123 * MS
    for i, (up, down) in enumerate([(9 * MS, 1 * MS), (1 * MS, 1 * MS), (2 * MS, 8 * MS)]):
        ts1, tc1, now = _reply(true_offset, 1_000 * MS + i * 100 * MS, up, down)
        assert est.add(timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now))
    fix = est.fix(now)
    assert fix is not None
    assert fix.offset_ns == true_offset  # the 1 ms + 1 ms sample
    assert fix.uncertainty_ns == 1 * MS
    assert fix.to_autopilot_usec(2_000 * MS) == (2_000 * MS + true_offset) // 1000


def test_long_round_trips_are_rejected_and_a_stale_or_empty_estimate_is_no_fix() -> None:
    est = TimesyncEstimator(max_rtt_ns=50 * MS, max_age_ns=1_000 * MS)
    assert est.fix(0) is None
    ts1, tc1, now = _reply(0, 0, 40 * MS, 40 * MS)
    assert not est.add(timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now))
    assert est.rejected_rtt == 1 and est.fix(now) is None
    ts1, tc1, now = _reply(0, 0, 1 * MS, 1 * MS)
    assert est.add(timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now))
    assert est.fix(now + 999 * MS) is not None
    assert est.fix(now + 1_001 * MS) is None


def test_a_rebooted_autopilot_resets_the_estimate() -> None:
    est = TimesyncEstimator()
    ts1, tc1, now = _reply(10_000 * MS, 0, 1 * MS, 1 * MS)
    est.add(timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now))
    # After a reboot its clock restarts near zero: a later, worse sample must still win.
    ts1, tc1, now = _reply(-50 * MS, 500 * MS, 20 * MS, 20 * MS)
    est.add(timesync_sample(ts1_local_ns=ts1, tc1_remote_ns=tc1, now_local_ns=now))
    fix = est.fix(now)
    assert fix is not None and fix.offset_ns == -50 * MS and fix.samples == 1
    assert est.resets == 1
