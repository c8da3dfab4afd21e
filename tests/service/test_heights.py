"""Building heights from OSM tags: lengths with units, the order of sources, bad values."""

from __future__ import annotations

import math
import typing

import pytest

from service.heights import (
    MAX_HEIGHT_M,
    STOREY_M,
    HeightSource,
    parse_length_m,
    resolve_height,
)


@pytest.mark.parametrize(
    ("value", "metres"),
    [
        (12, 12.0),
        (12.5, 12.5),
        ("12", 12.0),
        ("12 m", 12.0),
        ("12.5m", 12.5),
        ("12,5", 12.5),  # decimal comma
        (" 7 metres ", 7.0),
        ("40 ft", 40 * 0.3048),
        ("40'", 40 * 0.3048),
        ("12'6\"", 12 * 0.3048 + 6 * 0.0254),
        ("350 cm", 3.5),
        (".5", 0.5),
    ],
)
def test_lengths_in_metres(value: object, metres: float) -> None:
    assert parse_length_m(value) == pytest.approx(metres, abs=1e-9)


@pytest.mark.parametrize(
    "value",
    [
        "tall",
        "12 furlongs",
        "12 m 3",
        "",
        "-3",
        "0",
        "nan",
        "inf",
        math.inf,
        math.nan,
        -1.0,
        MAX_HEIGHT_M + 1,
        "2 km",  # a length, but taller than any building
        True,
        None,
        [12],
    ],
)
def test_not_a_height_is_a_value_error(value: object) -> None:
    with pytest.raises(ValueError, match=r"length"):
        parse_length_m(value)


def test_height_comes_first_then_building_height_then_levels() -> None:
    tags = {"height": "20", "building:height": "30", "building:levels": "4"}
    assert resolve_height(tags) == resolve_height({"height": "20"})
    assert resolve_height(tags).height_m == 20.0
    assert resolve_height(tags).source == "height"
    older = resolve_height({"building:height": "30 m", "building:levels": "4"})
    assert (older.height_m, older.source) == (30.0, "building:height")


def test_levels_times_the_storey_height_roof_levels_added() -> None:
    assert resolve_height({"building:levels": "4"}).height_m == 4 * STOREY_M
    assert resolve_height({"building:levels": "4"}).source == "levels"
    with_roof = resolve_height({"building:levels": "4", "roof:levels": "1"})
    assert with_roof.height_m == 5 * STOREY_M
    assert resolve_height({"building:levels": "4"}, storey_m=3.5).height_m == 14.0
    # roof levels alone say nothing about the walls below
    assert resolve_height({"roof:levels": "2"}).source == "unknown"


def test_no_height_tags_is_unknown_with_nothing_ignored() -> None:
    resolved = resolve_height({"building": "yes", "name": "Altes Rathaus"})
    assert resolved.height_m is None
    assert resolved.source == "unknown"
    assert resolved.ignored == ()


def test_a_bad_height_is_ignored_reported_and_the_next_source_used() -> None:
    resolved = resolve_height({"height": "tall", "building:levels": "3"})
    assert (resolved.height_m, resolved.source) == (9.0, "levels")
    assert len(resolved.ignored) == 1
    assert resolved.ignored[0].startswith("height: ")
    assert "'tall'" in resolved.ignored[0]


def test_every_bad_source_is_reported() -> None:
    resolved = resolve_height(
        {"height": "-2", "building:height": "x", "building:levels": "7;5", "roof:levels": "1"}
    )
    assert resolved.height_m is None
    assert resolved.source == "unknown"
    assert [why.split(":")[0] for why in resolved.ignored] == ["height", "building", "building"]
    assert "building:levels" in resolved.ignored[2]
    assert "'7;5'" in resolved.ignored[2]


def test_zero_levels_is_not_a_height() -> None:
    resolved = resolve_height({"building:levels": "0"})
    assert resolved.source == "unknown"
    assert resolved.ignored == ("building:levels: 0 levels",)


def test_bad_roof_levels_spoil_the_levels() -> None:
    resolved = resolve_height({"building:levels": "3", "roof:levels": "many"})
    assert resolved.source == "unknown"
    assert "'many'" in resolved.ignored[0]


def test_parts_is_a_height_source_for_the_importer() -> None:
    # resolve_height never says "parts"; service.osm gives it to outlines its parts measure
    assert "parts" in typing.get_args(HeightSource)
