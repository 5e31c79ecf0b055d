"""The real-loop benchmark's sums over fields and repeats."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_closed_loop import sums_per_detector


def test_sums_add_every_field_and_repeat_of_one_detector_and_speed() -> None:
    rows = [
        {
            "detector": "shipped",
            "speed_mps": 1.0,
            "plants": 24,
            "hit": 24,
            "false_sprays": 0,
            "targets": 25,
            "false_targets": 1,
        },
        {
            "detector": "shipped",
            "speed_mps": 1.0,
            "plants": 42,
            "hit": 40,
            "false_sprays": 3,
            "targets": 44,
            "false_targets": 2,
        },
        {
            "detector": "shipped",
            "speed_mps": 2.0,
            "plants": 42,
            "hit": 38,
            "false_sprays": 1,
            "targets": 39,
            "false_targets": 0,
        },
        {
            "detector": "green",
            "speed_mps": 1.0,
            "plants": 58,
            "hit": 0,
            "false_sprays": 0,
            "targets": 0,
            "false_targets": None,
        },
    ]
    sums = {(r["detector"], r["speed_mps"]): r for r in sums_per_detector(rows)}
    one = sums[("shipped", 1.0)]
    assert (one["runs"], one["plants"], one["hit"], one["false_sprays"], one["targets"]) == (2, 66, 64, 3, 69)
    assert one["hit_rate"] == round(64 / 66, 4) and one["targets_per_plant_hit"] == round(69 / 64, 3)
    assert sums[("shipped", 2.0)]["plants"] == 42
    green = sums[("green", 1.0)]
    assert green["hit_rate"] == 0 and green["targets_per_plant_hit"] is None and green["false_targets"] == 0
