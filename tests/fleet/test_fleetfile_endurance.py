"""Fleet-file endurance fields: endurance_min and reserve_percent per vehicle."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.errors import FleetFileError
from fleet.fleetfile import dump_fleet, load_fleet_file, parse_fleet


def entry(extra: str) -> str:
    return f'[[vehicle]]\nid = "d1"\nurl = "udpout://127.0.0.1:14600"\n{extra}\n'


def test_endurance_fields_parse_and_round_trip() -> None:
    specs = parse_fleet(entry("endurance_min = 25\nreserve_percent = 12.5"))
    assert (specs[0].endurance_min, specs[0].reserve_percent) == (25.0, 12.5)
    assert parse_fleet(dump_fleet(specs)) == specs
    bare = parse_fleet(entry(""))
    assert (bare[0].endurance_min, bare[0].reserve_percent) == (None, None)
    assert "endurance_min" not in dump_fleet(bare)


@pytest.mark.parametrize(
    ("extra", "where", "reason"),
    [
        ("endurance_min = 0", "vehicle[1].endurance_min", "must be minutes of hover in (0, 600]"),
        ("endurance_min = 900.0", "vehicle[1].endurance_min", "got 900"),
        ('endurance_min = "25"', "vehicle[1].endurance_min", "must be a number, got '25'"),
        ("endurance_min = true", "vehicle[1].endurance_min", "must be a number"),
        ("endurance_min = nan", "vehicle[1].endurance_min", "must be finite"),
        ("reserve_percent = 100", "vehicle[1].reserve_percent", "in [0, 100), got 100"),
        ("reserve_percent = -5", "vehicle[1].reserve_percent", "in [0, 100), got -5"),
        ("endurance = 20", "vehicle[1].endurance", "unknown key"),
    ],
)
def test_bad_endurance_fields_name_the_field_and_the_reason(
    tmp_path: Path, extra: str, where: str, reason: str
) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(entry(extra), encoding="utf-8")
    with pytest.raises(FleetFileError) as info:
        load_fleet_file(path)
    assert where in info.value.where
    assert reason in info.value.reason
    assert "line 4" in info.value.where
