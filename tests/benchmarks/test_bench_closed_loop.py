"""The real-loop benchmark's sums over fields and repeats."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_closed_loop import goals_met, parse_groups, sums_per_detector, sums_per_field, sums_per_group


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


def _drive(field: str, speed: float, plants: int, hit: int, errors_cm: list[float], **kw: float) -> dict:
    return {
        "detector": "shipped",
        "speed_mps": speed,
        "field": field,
        "plants": plants,
        "hit": hit,
        "false_sprays": kw.get("false_sprays", 0),
        "targets": kw.get("targets", hit),
        "false_targets": 0,
        "herbicide_pct": kw.get("herbicide_pct", 5.0),
        "strip_m": kw.get("strip_m", 7.5),
        "pos_errors_cm": errors_cm,
    }


def test_pooled_rows_take_the_p95_over_every_repeat_of_a_field() -> None:
    # Each repeat alone has p95 ~1 cm or ~5 cm; pooled, the 5 cm target is 1 of 40.
    calm = [0.5] * 19 + [1.0]
    one_bad = [0.5] * 19 + [5.0]
    rows = [
        _drive("demo_field", 1.0, 20, 20, calm, herbicide_pct=4.0, strip_m=5.0),
        _drive("demo_field", 1.0, 20, 20, one_bad, herbicide_pct=6.0, strip_m=15.0),
        _drive("field-hard", 1.0, 40, 39, [1.0] * 39, false_sprays=6),
    ]
    pooled = {r["field"]: r for r in sums_per_field(rows)}
    demo = pooled["demo_field (pooled)"]
    assert (demo["runs"], demo["plants"], demo["hit"], demo["pos_err_n"]) == (2, 40, 40, 40)
    assert demo["pos_err_cm_p95"] == round(float(np.percentile(calm + one_bad, 95)), 2) < 2.0
    assert demo["herbicide_pct"] == round((4.0 * 5 + 6.0 * 15) / 20, 2)
    hard = pooled["field-hard (pooled)"]
    assert hard["false_sprays_per_10_plants"] == 1.5 and hard["hit_rate"] == round(39 / 40, 4)
    overall = sums_per_detector(rows)[0]
    assert overall["pos_err_n"] == 79 and overall["field"] == "all (sum)"


def test_goals_are_checked_per_field_on_the_pooled_rows() -> None:
    rows = [
        _drive("demo_field", 1.0, 100, 100, [0.5] * 100),
        _drive("demo_field", 2.0, 100, 94, [0.5] * 94),
        _drive("field-hard", 1.0, 100, 98, [3.0] * 98, false_sprays=11, targets=120, herbicide_pct=12.0),
    ]
    met = goals_met(sums_per_field(rows))
    assert all(met["demo_field (pooled)"][k] for k in met["demo_field (pooled)"] if k.endswith("_1mps"))
    assert met["demo_field (pooled)"]["hit_rate_2mps"] is False
    hard = met["field-hard (pooled)"]
    assert hard.pop("at_least_100_plants") is True
    assert not any(hard.values()) and len(hard) == 5
    few = goals_met(sums_per_field([_drive("demo_field", 1.0, 24, 24, [0.5] * 24)] * 5))
    assert few["demo_field (pooled)"]["at_least_100_plants"] is False  # 5 repeats of 24 plants


def test_targets_past_the_strip_side_are_no_targets_per_plant() -> None:
    row = {**_drive("field-hard", 1.0, 40, 40, [1.0] * 40, targets=46), "off_strip_targets": 4}
    (pooled,) = sums_per_field([row, row])
    assert (pooled["targets"], pooled["off_strip_targets"], pooled["plants_distinct"]) == (92, 8, 40)
    assert pooled["targets_per_plant_hit"] == round(84 / 80, 3)


def test_groups_pool_fields_of_one_kind_to_their_distinct_plants() -> None:
    rows = [
        _drive("demo_field", 1.0, 24, 24, [0.5] * 24),
        _drive("field-own", 1.0, 84, 84, [0.5] * 84),
        _drive("field-hard", 1.0, 42, 41, [1.0] * 41, false_sprays=2),
    ]
    groups = parse_groups(["own=demo_field,field-own"])
    (own,) = sums_per_group(rows, groups)
    assert (own["field"], own["plants_distinct"], own["hit"], own["pos_err_n"]) == (
        "own (group)",
        108,
        108,
        108,
    )
    assert goals_met([own])["own (group)"]["at_least_100_plants"] is True
    with pytest.raises(SystemExit, match="NAME=FIELD"):
        parse_groups(["own"])
