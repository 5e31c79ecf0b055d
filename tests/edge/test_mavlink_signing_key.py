"""The signing key file: 32 raw bytes, owner-only, refused otherwise with a fix in the message."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge.mavlink.errors import SigningKeyError
from edge.mavlink.link import MavLink
from edge.mavlink.signing import KEY_LEN_BYTES, load_signing_key


def test_owner_only_32_byte_key_loads(mavlink_key: tuple[Path, bytes]) -> None:
    path, key = mavlink_key
    assert path.stat().st_mode & 0o777 == 0o600
    assert load_signing_key(path) == key
    assert len(key) == KEY_LEN_BYTES


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644])
def test_key_readable_by_others_is_refused_with_chmod_hint(
    mavlink_key: tuple[Path, bytes], mode: int
) -> None:
    path, _ = mavlink_key
    path.chmod(mode)
    with pytest.raises(SigningKeyError, match=r"chmod 600"):
        load_signing_key(path)


@pytest.mark.parametrize("content", [b"", b"x" * 31, b"x" * 33, b"ab" * 32])
def test_key_of_wrong_length_is_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "k"
    path.write_bytes(content)
    path.chmod(0o600)
    with pytest.raises(SigningKeyError, match=rf"holds {len(content)} bytes"):
        load_signing_key(path)


def test_missing_key_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match="No such file"):
        load_signing_key(tmp_path / "absent.key")


def test_link_refuses_a_bad_key_before_opening_anything(tmp_path: Path, mavlink_dialect_cache: Path) -> None:
    path = tmp_path / "k"
    path.write_bytes(b"k" * 32)
    path.chmod(0o644)
    with pytest.raises(SigningKeyError):
        MavLink(url="udpout:127.0.0.1:9", signing_key_path=path, dialect_cache_dir=mavlink_dialect_cache)
