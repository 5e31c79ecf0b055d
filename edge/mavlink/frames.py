"""Pure functions the link applies to what comes in and goes out; no connection, no state.

Incoming: split a UDP datagram into whole MAVLink 1/2 frames and peek at a frame's message id
(``reader.FrameReader``), read ground speed and heading from a decoded message. Outgoing: check a
``SprayTarget`` fits NUTSEDGE_SPRAY_TARGET before sending, and key a refusal reason so each is
logged once (``link.MavLink``).
"""

from __future__ import annotations

import math
import re
from typing import Any

from edge.mavlink.link_types import Motion, SprayTarget

UINT32_MAX = 2**32 - 1


def split_datagram(data: bytes, *, max_frames: int) -> tuple[list[bytes], int]:
    """The whole MAVLink 1/2 frames a UDP datagram starts with (at most ``max_frames``), and 1
    when anything else is left over (noise: it is discarded, not searched), else 0."""
    frames: list[bytes] = []
    i, n = 0, len(data)
    while i < n and len(frames) < max_frames:
        magic = data[i]
        if magic == 0xFD and n - i >= 12:
            length = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and n - i >= 8:
            length = 8 + data[i + 1]
        else:
            break
        if i + length > n:
            break
        frames.append(data[i : i + length])
        i += length
    return frames, int(i < n)


def frame_msg_id(frame: bytes) -> int:
    """The message id in a MAVLink 2 (24 bits at bytes 7-9) or MAVLink 1 (byte 5) frame."""
    return int.from_bytes(frame[7:10], "little") if frame[0] == 0xFD else frame[5]


def refusal_key(reason: str) -> str:
    """A refusal reason without its numbers: "heartbeat lost (3.2 s ago)" and "(3.4 s ago)" are one."""
    return re.sub(r"[-+]?\d+(\.\d+)?", "#", reason)


def invalid_target(t: SprayTarget) -> str:
    """Why ``t`` cannot go into NUTSEDGE_SPRAY_TARGET (a non-finite or out-of-range field), or ""."""
    floats = {
        "x_cart_m": t.x_cart_m,
        "y_cart_m": t.y_cart_m,
        "radius_m": t.radius_m,
        "confidence": t.confidence,
    }
    for name, value in floats.items():
        if not math.isfinite(value):
            return f"{name} is not finite ({value})"
    if not 0 <= t.target_id <= UINT32_MAX:
        return f"target_id {t.target_id} does not fit uint32"
    if t.radius_m <= 0:
        return f"radius_m must be > 0, got {t.radius_m}"
    if not 0 <= t.confidence <= 1:
        return f"confidence must be in [0, 1], got {t.confidence}"
    if not 0 <= t.flags <= 255:
        return f"flags {t.flags} does not fit uint8"
    return ""


def motion_from(msg: Any, now: int) -> Motion:
    """Ground speed (m/s) and heading (deg) from VFR_HUD, GLOBAL_POSITION_INT or LOCAL_POSITION_NED."""
    mtype = msg.get_type()
    if mtype == "VFR_HUD":
        return Motion(float(msg.groundspeed), float(msg.heading), mtype, now)
    if mtype == "GLOBAL_POSITION_INT":  # cm/s, heading in cdeg with UINT16_MAX for unknown
        speed = math.hypot(msg.vx, msg.vy) / 100.0
        heading = None if msg.hdg == 65535 else msg.hdg / 100.0
        return Motion(speed, heading, mtype, now)
    speed = math.hypot(msg.vx, msg.vy)  # LOCAL_POSITION_NED, m/s
    heading = math.degrees(math.atan2(msg.vy, msg.vx)) % 360.0 if speed > 0 else None
    return Motion(speed, heading, mtype, now)
