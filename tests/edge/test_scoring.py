import json
from pathlib import Path

import pytest

from edge.field import load_field
from edge.scoring import score_targets


def _field(tmp_path: Path) -> Path:
    plants = [
        {"id": i, "center_m": c, "radius_m": 0.05}
        for i, c in enumerate([[1.0, 0.0], [1.5, 0.1], [2.0, -0.1], [5.0, 0.0]])
    ]
    doc = {
        "format": "nutsedge-field",
        "version": 1,
        "image": "f.jpg",
        "px_per_m": 100,
        "length_m": 6,
        "width_m": 0.6,
        "plants": plants,
    }
    (tmp_path / "field.json").write_text(json.dumps(doc))
    return tmp_path / "field.json"


def test_hits_misses_duplicates_and_false_targets(tmp_path: Path) -> None:
    field = load_field(_field(tmp_path))
    # Cart at x = 0.1 * frame; targets in cart coordinates at their frame.
    sent = [
        {"target_id": 1, "frame_index": 5, "x_cart_m": 0.51, "y_cart_m": 0.0},  # plant 0, 1 cm off
        {"target_id": 1, "frame_index": 6, "x_cart_m": 0.40, "y_cart_m": 0.0},  # an update: ignored
        {"target_id": 2, "frame_index": 10, "x_cart_m": 0.5, "y_cart_m": 0.12},  # plant 1, 2 cm off
        {"target_id": 3, "frame_index": 11, "x_cart_m": 0.4, "y_cart_m": 0.1},  # plant 1 again: duplicate
        {"target_id": 4, "frame_index": 12, "x_cart_m": 0.3, "y_cart_m": 0.25},  # nothing there
    ]
    s = score_targets(
        sent, field, cart_x_of_frame=lambda k: 0.1 * k, seen_x_range_m=(0.0, 3.0), footprint_y_m=(-0.3, 0.3)
    )
    assert (s.plants_seen, s.hit, s.missed, s.duplicated, s.false_targets, s.targets) == (3, 2, 1, 1, 1, 4)
    assert s.hit_rate == pytest.approx(2 / 3)
    assert s.position_error_m_p50 == pytest.approx(0.01, abs=1e-6)
    empty = score_targets(
        [], field, cart_x_of_frame=lambda k: 0.0, seen_x_range_m=(0, 1), footprint_y_m=(-1, 1)
    )
    assert empty.hit == 0 and empty.position_error_m_p50 is None and empty.plants_seen == 1
