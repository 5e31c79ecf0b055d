"""A UDP garbage flood at the daemon's MAVLink port: how many targets does it cost?

    .venv/bin/python benchmarks/bench_flood.py [--model edge/models/nutsedge_edge.onnx]
        [--rate 2000] [--seconds 10] [--burst 40000] [--after-s 6]

Runs ``edge.daemon.Daemon`` in this process over the demo field in real time (10 fps camera,
0.5 m/s, the strip driven again when it ends), with the simulated autopilot on loopback (1 Hz
heartbeat, like ArduPilot's default). After a quiet warm-up another process sends junk datagrams
(random bytes; half of them start with the MAVLink 2 magic 0xFD, the worst case for a parser) at
the daemon's own UDP port: ``--rate`` a second for ``--seconds``, and separately a burst of
``--burst`` as fast as it can. Each case runs twice in the same process: with the link's
datagram reader (``udp_datagrams=True``, the default) and with pymavlink's byte-stream reader
(the code before issue 13). Reported per run: targets the link refused from the flood's start
to ``--after-s`` after its end, those per second of flood, the seconds the link was unhealthy,
the longest stretch without a target going out, frames/s during the flood, and the link's
discard counters. Writes benchmarks/results/flood.json.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report

REPO = Path(__file__).resolve().parents[1]

FLOODER = r"""
import os, random, socket, sys, time
port, rate, seconds, count = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
rng = random.Random(0)
junk = [(b"\xfd" if k % 2 else b"") + os.urandom(rng.randint(40, 200)) for k in range(512)]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
n, t0 = 0, time.monotonic()
while (count and n < count) or (not count and time.monotonic() - t0 < seconds):
    try:
        sock.sendto(junk[n % len(junk)], ("127.0.0.1", port))
    except OSError:
        pass
    n += 1
    if rate and n % 20 == 0:
        delay = t0 + n / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
print(n, round(time.monotonic() - t0, 3))
"""


def run_case(
    *, model: Path, datagrams: bool, rate: float, seconds: float, burst: int, after_s: float
) -> dict[str, Any]:
    import edge.parts as parts_mod
    from edge.config import load_config
    from edge.daemon import Daemon
    from edge.mavlink.link import MavLink

    run_dir = Path(tempfile.mkdtemp(prefix="bench-flood-"))
    cfg = load_config(
        None,
        [
            f'model.path="{model}"',
            "camera.fps=10",
            "sim.speed_mps=0.5",
            "sim.laps=0",
            'rerun.spec="off"',
            "run.log_json=false",
        ],
    )
    # The one switch between the two readers; the daemon builds its link itself.
    parts_mod.MavLink = functools.partial(MavLink, udp_datagrams=datagrams)  # type: ignore[misc, assignment]
    d = Daemon(config=cfg, run_dir=run_dir)
    try:
        d.start()
        assert d.parts.link is not None
        link = d.parts.link
        port = link.local_port
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            d.step()
        refused_before = _refused(d)
        frames_before = d.stats.frames
        sent_times: list[float] = []
        unhealthy_s = 0.0
        flood = subprocess.Popen(
            [sys.executable, "-c", FLOODER, str(port), str(rate), str(seconds), str(burst)],
            stdout=subprocess.PIPE,
            text=True,
        )
        t_flood = time.monotonic()
        flood_done_at: float | None = None
        frames_flood = 0
        last = time.monotonic()
        sent_seen = d.stats.sent
        while True:
            d.step()
            now = time.monotonic()
            if not link.healthy:
                unhealthy_s += now - last
            last = now
            if d.stats.sent > sent_seen:
                sent_times.append(now)
                sent_seen = d.stats.sent
            if flood_done_at is None and flood.poll() is not None:
                flood_done_at = now
                frames_flood = d.stats.frames - frames_before
            if flood_done_at is not None and now - flood_done_at >= after_s:
                break
        out = (flood.stdout.read() if flood.stdout else "").split()
        datagrams_sent, flood_s = int(out[0]), float(out[1])
        refused = _refused(d) - refused_before
        rejects = link.rejects()
    finally:
        d.close()
        shutil.rmtree(run_dir, ignore_errors=True)  # the daemon's logs: not kept
    assert flood_done_at is not None
    gaps = [b - a for a, b in zip([t_flood, *sent_times], [*sent_times, last], strict=True)]
    return {
        "reader": "datagrams" if datagrams else "pymavlink stream",
        "flood": f"{rate:g}/s for {seconds:g} s" if not burst else f"burst of {burst}",
        "datagrams_sent": datagrams_sent,
        "flood_s": flood_s,
        "targets_refused_by_link": refused,
        "refused_per_flood_s": round(refused / max(flood_s, 1e-3), 2),
        "link_unhealthy_s": round(unhealthy_s, 2),
        "longest_without_target_s": round(max(gaps), 2),
        "fps_during_flood": round(frames_flood / max(flood_done_at - t_flood, 1e-3), 1),
        "garbage_discarded": rejects.garbage_datagrams,
        "bad_data": rejects.bad_data,
    }


def _refused(d: Any) -> int:
    return sum(v for k, v in d.stats.dropped.items() if k == "link")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=REPO / "edge" / "models" / "nutsedge_edge.onnx")
    p.add_argument("--rate", type=float, default=2000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--burst", type=int, default=40_000)
    p.add_argument("--after-s", type=float, default=6.0)
    a = p.parse_args()
    rows = []
    for datagrams in (False, True):
        rows.append(
            run_case(
                model=a.model, datagrams=datagrams, rate=a.rate, seconds=a.seconds, burst=0, after_s=a.after_s
            )
        )
        rows.append(
            run_case(
                model=a.model, datagrams=datagrams, rate=0.0, seconds=0.0, burst=a.burst, after_s=a.after_s
            )
        )
    report("flood", rows)


if __name__ == "__main__":
    main()
