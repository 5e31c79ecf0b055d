"""MAVLink 2 signing: the key file, and a signature check that a forged frame cannot poison.

Key file format: exactly 32 raw bytes (the MAVLink 2 secret key, as SETUP_SIGNING carries it),
readable by its owner only (``chmod 600 FILE``). ``write_signing_key`` makes one.

pymavlink's own ``MAVLink.check_signature`` records a frame's timestamp *before* it checks the
signature, so one forged frame with a timestamp far in the future makes every later genuine
frame of that stream look replayed. ``StrictSignatureCheck`` checks the signature first, then
the timestamp, and counts bad signatures and replays apart.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge.mavlink.errors import SigningKeyError

KEY_LEN_BYTES = 32
NEW_STREAM_MAX_AGE_10US = 6000 * 1000
"""A stream never seen before may start at most one minute behind our clock (pymavlink's rule)."""


def load_signing_key(path: Path) -> bytes:
    """Read a 32-byte raw key file, refusing one that group or others may read or that is not 32 bytes."""
    try:
        st = path.stat()
    except OSError as err:
        raise SigningKeyError(
            f"signing key file {path}: {err.strerror}", "create it with `nutsedge` or pass the right path"
        ) from err
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key {path} is not a regular file", "point to the 32-byte key file")
    if st.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key file {path} is readable by group or others (mode {stat.S_IMODE(st.st_mode):o})",
            f"run `chmod 600 {path}`",
        )
    try:
        key = path.read_bytes()
    except OSError as err:
        raise SigningKeyError(
            f"cannot read signing key file {path}: {err.strerror}", "check its owner"
        ) from err
    if len(key) != KEY_LEN_BYTES:
        raise SigningKeyError(
            f"signing key file {path} holds {len(key)} bytes, expected exactly {KEY_LEN_BYTES} raw bytes",
            f"write a new key: head -c {KEY_LEN_BYTES} /dev/urandom > {path} && chmod 600 {path}",
        )
    return key


def write_signing_key(path: Path, key: bytes | None = None) -> bytes:
    """Write ``key`` (random when None) to a new file with mode 0600 and return it."""
    key = secrets.token_bytes(KEY_LEN_BYTES) if key is None else key
    if len(key) != KEY_LEN_BYTES:
        raise SigningKeyError(f"key has {len(key)} bytes", f"pass exactly {KEY_LEN_BYTES} bytes")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    return key


@dataclass
class SignatureCounts:
    """Incoming signed frames the strict check refused, by cause (mutated by the reader thread only)."""

    bad_signature: int = 0
    replayed: int = 0


class StrictSignatureCheck:
    """Drop-in for ``MAVLink.check_signature``: signature first, then the per-stream timestamp.

    Install with ``mav.check_signature = StrictSignatureCheck(mav)``. Streams are keyed by
    (link id, system id, component id) as in the MAVLink 2 signing spec.
    """

    def __init__(self, mav: Any) -> None:
        self._mav = mav
        self.counts = SignatureCounts()

    def __call__(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        signing = self._mav.signing
        key: bytes | None = signing.secret_key
        if key is None:
            return False
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self.counts.bad_signature += 1
            return False
        timestamp_10us = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if (last is not None and timestamp_10us <= last) or (
            last is None and timestamp_10us + NEW_STREAM_MAX_AGE_10US < signing.timestamp
        ):
            self.counts.replayed += 1
            return False
        signing.stream_timestamps[stream] = timestamp_10us
        signing.timestamp = max(signing.timestamp, timestamp_10us)
        return True


__all__ = [
    "KEY_LEN_BYTES",
    "SignatureCounts",
    "StrictSignatureCheck",
    "load_signing_key",
    "write_signing_key",
]


def attach_dialect(
    conn: Any, dialect: Any, *, system_id: int, component_id: int, key: bytes | None
) -> tuple[Any, StrictSignatureCheck | None]:
    """Give a pymavlink connection its own MAVLink 2 parser from ``dialect`` (not mavutil's
    global one) and, with ``key``, sign everything sent and accept only correctly signed,
    fresh frames (StrictSignatureCheck; unsigned frames refused). Returns (parser, check)."""
    mav = dialect.MAVLink(conn, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    conn.mav = mav
    conn.first_byte = False  # no auto-switch back to mavutil's global dialect
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    if key is None:
        return mav, None
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned)
    check = StrictSignatureCheck(mav)
    mav.check_signature = check
    return mav, check


def _refuse_unsigned(mav: Any, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback: with a key, no unsigned frame is accepted."""
    return False
