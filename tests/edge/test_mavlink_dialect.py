"""The dialect XML generates with mavgen into a cache, and every field survives a round trip."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from edge.mavlink.dialect import DIALECT_XML, SPRAY_TARGET_MSG_ID, dialect_key, load_dialect
from edge.mavlink.errors import DialectError


def test_target_message_is_in_the_free_range_and_carries_the_design_fields(
    mavlink_dialect_cache: Path,
) -> None:
    d = load_dialect(cache_dir=mavlink_dialect_cache)
    assert 52100 <= SPRAY_TARGET_MSG_ID <= 59999
    assert d.MAVLINK_MSG_ID_NUTSEDGE_SPRAY_TARGET == SPRAY_TARGET_MSG_ID
    cls = d.MAVLink_nutsedge_spray_target_message
    assert set(cls.fieldnames) >= {"time_capture_usec", "target_id", "x_m", "y_m", "radius_m", "confidence"}
    assert cls.fieldunits_by_name["time_capture_usec"] == "us"
    assert cls.fieldunits_by_name["x_m"] == "m"
    assert d.WIRE_PROTOCOL_VERSION == "2.0"
    assert hasattr(d, "MAVLink_timesync_message")  # the standard common set came along


def test_every_field_round_trips_through_the_wire_format(mavlink_dialect_cache: Path) -> None:
    d = load_dialect(cache_dir=mavlink_dialect_cache)
    sender = d.MAVLink(None, srcSystem=1, srcComponent=191)
    msg = d.MAVLink_nutsedge_spray_target_message(
        time_capture_usec=2**40 + 12345,
        target_id=2**32 - 2,
        x_m=0.6125,
        y_m=-0.2375,
        radius_m=0.045,
        confidence=0.875,
        target_system=7,
        target_component=1,
        flags=d.NUTSEDGE_TARGET_FLAGS_UPDATE,
    )
    frame = msg.pack(sender)
    assert frame[0] == 0xFD  # MAVLink 2
    got = d.MAVLink(None).parse_char(frame)
    assert got is not None and got.get_type() == "NUTSEDGE_SPRAY_TARGET"
    assert got.time_capture_usec == 2**40 + 12345
    assert got.target_id == 2**32 - 2
    for name, value in [("x_m", 0.6125), ("y_m", -0.2375), ("radius_m", 0.045), ("confidence", 0.875)]:
        assert getattr(got, name) == np.float32(value), name
    assert (got.target_system, got.target_component, got.flags) == (7, 1, 2)
    assert (got.get_srcSystem(), got.get_srcComponent()) == (1, 191)


def test_generated_once_then_reused_and_regenerated_when_the_xml_changes(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = load_dialect(cache_dir=cache)
    assert load_dialect(cache_dir=cache) is first
    assert [p.name for p in cache.iterdir()] == [dialect_key()]
    changed = tmp_path / "nutsedge.xml"
    text = DIALECT_XML.read_text(encoding="utf-8")
    changed.write_text(
        text.replace(
            '<field type="uint8_t" name="flags"',
            '<field type="uint16_t" name="nozzle_mask">Nozzles to use.</field>\n      <field type="uint8_t" name="flags"',
        ),
        encoding="utf-8",
    )
    second = load_dialect(xml_path=changed, cache_dir=cache)
    assert dialect_key(changed) != dialect_key()
    assert "nozzle_mask" in second.MAVLink_nutsedge_spray_target_message.fieldnames
    assert "nozzle_mask" not in first.MAVLink_nutsedge_spray_target_message.fieldnames
    assert len(list(cache.iterdir())) == 2


def test_a_broken_dialect_raises_a_dialect_error_that_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "nutsedge.xml"
    bad.write_text(
        re.sub(r'<message id="52100"', '<message id="not-a-number"', DIALECT_XML.read_text(encoding="utf-8")),
        encoding="utf-8",
    )
    with pytest.raises(DialectError, match=r"nutsedge\.xml"):
        load_dialect(xml_path=bad, cache_dir=tmp_path / "cache")


def test_no_generated_python_sits_in_the_source_tree() -> None:
    assert sorted(p.name for p in DIALECT_XML.parent.glob("*.xml")) == ["nutsedge.xml"]
    assert not (DIALECT_XML.parent / "nutsedge.py").exists()
