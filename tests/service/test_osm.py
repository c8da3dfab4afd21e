"""Buildings from OpenStreetMap data and a parade route along real streets.

Each OSM edge case is a small ``.osm`` XML file written in ``tmp_path``, laid out in metres
east/north of a point in Munich and read back through :func:`service.osm.read_buildings`; the
Munich extract (``service/data/munich``) is read once per module.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, shape

from service.cli import main
from service.frames import LocalFrame
from service.osm import BuildingsResult, parse_bbox, read_buildings
from service.streets import (
    MUNICH_PBF,
    MUNICH_ROUTE,
    MUNICH_VIA,
    munich_route_feature,
    parade_route,
    route_length_m,
    street_network,
)

LAT0, LON0 = 48.137, 11.575
FRAME = LocalFrame.at(LAT0, LON0)

# -- a tiny OSM writer --------------------------------------------------------------------


@dataclass
class Osm:
    """An OSM XML document built from rectangles and rings laid out in metres."""

    nodes: dict[int, tuple[float, float]] = field(default_factory=dict)
    ways: list[tuple[int, list[int], dict[str, str]]] = field(default_factory=list)
    relations: list[tuple[int, list[tuple[str, int, str]], dict[str, str]]] = field(
        default_factory=list
    )
    _next: int = 1

    def node(self, east: float, north: float) -> int:
        lon, lat = FRAME.to_lonlat(np.array([east, north]))
        self.nodes[self._next] = (round(float(lon), 7), round(float(lat), 7))
        self._next += 1
        return self._next - 1

    def way(self, way_id: int, points: Iterable[tuple[float, float]], **tags: str) -> int:
        refs = [self.node(e, n) for e, n in points]
        return self.way_of(way_id, refs, **tags)

    def way_of(self, way_id: int, refs: list[int], **tags: str) -> int:
        self.ways.append((way_id, refs, {k.replace("__", ":"): v for k, v in tags.items()}))
        return way_id

    def ring(self, way_id: int, points: Sequence[tuple[float, float]], **tags: str) -> int:
        """A closed way through ``points`` (the last node is the first)."""
        refs = [self.node(e, n) for e, n in points]
        return self.way_of(way_id, [*refs, refs[0]], **tags)

    def rect(self, way_id: int, e0: float, n0: float, e1: float, n1: float, **tags: str) -> int:
        return self.ring(way_id, [(e0, n0), (e1, n0), (e1, n1), (e0, n1)], **tags)

    def relation(self, rel_id: int, members: list[tuple[str, int, str]], **tags: str) -> None:
        self.relations.append((rel_id, members, {k.replace("__", ":"): v for k, v in tags.items()}))

    def write(self, path: Path) -> Path:
        def tags_xml(tags: dict[str, str]) -> str:
            return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())

        lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
        lines += [
            f'<node id="{i}" lon="{lon}" lat="{lat}"/>' for i, (lon, lat) in self.nodes.items()
        ]
        for way_id, refs, tags in self.ways:
            nds = "".join(f'<nd ref="{r}"/>' for r in refs)
            lines.append(f'<way id="{way_id}">{nds}{tags_xml(tags)}</way>')
        for rel_id, members, tags in self.relations:
            mem = "".join(f'<member type="{t}" ref="{r}" role="{role}"/>' for t, r, role in members)
            lines.append(f'<relation id="{rel_id}">{mem}{tags_xml(tags)}</relation>')
        lines.append("</osm>")
        path.write_text("\n".join(lines), encoding="utf-8")
        return path


def lonlat(east: float, north: float) -> tuple[float, float]:
    lon, lat = FRAME.to_lonlat(np.array([east, north]))
    return float(lon), float(lat)


def by_id(result: BuildingsResult) -> dict[str, dict[str, Any]]:
    return {f["properties"]["osm_id"]: f for f in result.collection["features"]}


def read_one(osm: Osm, tmp_path: Path, **kwargs: Any) -> BuildingsResult:
    return read_buildings(osm.write(tmp_path / "city.osm"), **kwargs)


# -- geometry -----------------------------------------------------------------------------


def test_multipolygon_courtyard_is_a_hole(tmp_path: Path) -> None:
    osm = Osm()
    outer = osm.rect(10, 0, 0, 40, 40)
    inner = osm.rect(11, 15, 15, 25, 25)
    osm.relation(
        20,
        [("way", outer, "outer"), ("way", inner, "inner")],
        type="multipolygon",
        building="yes",
        height="20",
        name="Hof",
    )
    result = read_one(osm, tmp_path)

    assert result.counts.written == 1
    feature = by_id(result)["relation/20"]
    assert feature["geometry"]["type"] == "Polygon"
    rings = feature["geometry"]["coordinates"]
    assert len(rings) == 2  # exterior + the courtyard
    assert all(ring[0] == ring[-1] for ring in rings)
    footprint = shape(feature["geometry"])
    assert not footprint.contains(Point(lonlat(20, 20)))  # the courtyard is free space
    assert footprint.contains(Point(lonlat(5, 5)))
    assert footprint.exterior.is_ccw and not footprint.interiors[0].is_ccw  # RFC 7946
    assert feature["properties"] == {
        "height": 20.0,
        "height_source": "height",
        "osm_id": "relation/20",
        "part": False,
        "name": "Hof",
    }


def test_building_part_taller_than_its_outline_keeps_its_own_height(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 30, 30, building="church", height="10")
    osm.rect(2, 0, 0, 8, 8, building__part="yes", height="60", name="Turm")
    features = by_id(read_one(osm, tmp_path))

    assert set(features) == {"way/1", "way/2"}
    assert features["way/1"]["properties"]["height"] == 10.0
    assert features["way/1"]["properties"]["part"] is False
    tower = features["way/2"]["properties"]
    assert (tower["height"], tower["height_source"], tower["part"]) == (60.0, "height", True)
    assert tower["name"] == "Turm"


def test_outline_without_height_takes_its_tallest_part(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 30, 30, building="yes")  # bare outline, two parts inside
    osm.rect(2, 0, 0, 10, 30, building__part="yes", height="18")
    osm.rect(3, 10, 0, 30, 30, building__part="yes", building__levels="8")
    osm.rect(4, 100, 0, 130, 30, building="yes")  # bare outline, a bare part
    osm.rect(5, 100, 0, 110, 10, building__part="yes")
    osm.rect(6, 50, 0, 60, 10, building="yes", height="5")  # own height beats a part's
    osm.rect(7, 52, 2, 58, 8, building__part="yes", height="9")
    osm.rect(8, 200, 0, 210, 10, building__part="yes", height="70")  # nobody's part
    features = by_id(read_one(osm, tmp_path))

    outline = features["way/1"]["properties"]
    assert (outline["height"], outline["height_source"]) == (24.0, "parts")  # 8 levels
    assert "height" not in features["way/4"]["properties"]
    assert features["way/4"]["properties"]["height_source"] == "unknown"
    assert features["way/6"]["properties"]["height"] == 5.0
    assert features["way/6"]["properties"]["height_source"] == "height"


@pytest.mark.parametrize(
    ("tags", "height", "source"),
    [
        ({"height": "12 m"}, 12.0, "height"),
        ({"height": "40 ft"}, 12.192, "height"),
        ({"height": "12,5"}, 12.5, "height"),
        ({"building:height": "15"}, 15.0, "building:height"),
        ({"building:levels": "4"}, 12.0, "levels"),
        ({"building:levels": "4", "roof:levels": "1"}, 15.0, "levels"),
        ({"height": "tall", "building:levels": "2"}, 6.0, "levels"),
        ({}, None, "unknown"),
        ({"roof:levels": "2"}, None, "unknown"),
    ],
)
def test_heights_from_tags(
    tmp_path: Path, tags: dict[str, str], height: float | None, source: str
) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes", **{k.replace(":", "__"): v for k, v in tags.items()})
    props = by_id(read_one(osm, tmp_path))["way/1"]["properties"]
    assert props["height_source"] == source
    if height is None:
        assert "height" not in props  # unknown is absent, never a guess
    else:
        assert props["height"] == pytest.approx(height)


def test_storey_height_is_a_parameter(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes", building__levels="4")
    assert by_id(read_one(osm, tmp_path, storey_m=3.5))["way/1"]["properties"]["height"] == 14.0
    with pytest.raises(ValueError, match="storey_m"):
        read_one(osm, tmp_path, storey_m=0.0)


def test_a_bad_height_tag_is_reported_with_the_id(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(7, 0, 0, 10, 10, building="yes", height="very", building__levels="3")
    result = read_one(osm, tmp_path)
    assert by_id(result)["way/7"]["properties"]["height"] == 9.0
    assert any(w.startswith("way/7: ignored height:") for w in result.warnings)


def test_bow_tie_is_repaired_with_a_warning(tmp_path: Path) -> None:
    osm = Osm()
    osm.ring(5, [(0, 0), (20, 0), (0, 20), (20, 20)], building="yes", height="9")  # a bow tie
    osm.rect(6, 50, 0, 60, 10, building="yes")
    result = read_one(osm, tmp_path)

    assert result.counts.repaired == 1
    assert result.counts.skipped == 0
    assert any(w.startswith("way/5: repaired") for w in result.warnings)
    feature = by_id(result)["way/5"]
    geom = shape(feature["geometry"])
    assert geom.is_valid
    assert feature["geometry"]["type"] == "MultiPolygon"
    assert len(feature["geometry"]["coordinates"]) == 2  # the two triangles
    assert feature["properties"]["height"] == 9.0
    # both triangles, ~100 m^2 each, are kept (nothing under 1 m^2 to drop)
    area = shapely.transform(geom, FRAME.to_enu).area
    assert area == pytest.approx(200.0, rel=0.01)


def test_a_sliver_left_by_the_repair_is_dropped(tmp_path: Path) -> None:
    osm = Osm()
    # a 20 x 20 m square with a 0.5 x 0.5 m bow-tie loop at one corner
    osm.ring(
        5,
        [(0, 0), (20, 0), (20, 20), (0, 20), (0, 0.5), (-0.5, 0), (-0.5, 0.5), (0, 0)],
        building="yes",
    )
    result = read_one(osm, tmp_path)
    geom = shape(by_id(result)["way/5"]["geometry"])
    assert geom.geom_type == "Polygon"  # the < 1 m^2 loop is gone
    assert shapely.transform(geom, FRAME.to_enu).area == pytest.approx(400.0, rel=0.01)
    assert result.counts.repaired == 1


def test_way_with_missing_nodes_is_skipped_and_the_rest_written(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes")
    refs = [osm.node(20, 0), osm.node(30, 0), 99_999, osm.node(20, 10)]  # 99999 is not there
    osm.way_of(2, [*refs, refs[0]], building="yes")
    result = read_one(osm, tmp_path)

    assert set(by_id(result)) == {"way/1"}
    assert result.counts.skipped == 1
    assert [w for w in result.warnings if w.startswith("way/2:")] == [
        "way/2: skipped: nodes missing from the file"
    ]


def test_broken_multipolygon_and_open_way_are_skipped(tmp_path: Path) -> None:
    osm = Osm()
    outer = osm.rect(10, 0, 0, 40, 40)
    osm.relation(
        20, [("way", outer, "outer"), ("way", 77, "inner")], type="multipolygon", building="yes"
    )  # member way 77 is not in the file
    osm.way(30, [(50, 0), (60, 0), (60, 10)], building="yes")  # not closed
    osm.rect(40, 100, 0, 110, 10, building="yes")
    result = read_one(osm, tmp_path)

    assert set(by_id(result)) == {"way/40"}
    assert result.counts.skipped == 2
    assert any(w.startswith("relation/20: skipped: multipolygon") for w in result.warnings)
    assert "way/30: skipped: the way is not closed" in result.warnings


def test_underground_and_indoor_mapping_is_left_out(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 50, 50, building="yes")
    osm.rect(2, 5, 5, 40, 40, building__part="yes", location="underground")
    osm.rect(3, 5, 5, 10, 10, building__part="yes", indoor="room", level="0")
    osm.rect(4, 10, 10, 20, 20, building="yes", level="-1;-2")
    osm.rect(5, 20, 20, 30, 30, building__part="yes", tunnel="yes")
    osm.rect(6, 30, 30, 35, 35, building__part="yes", level="0;-1", height="4")  # partly up
    osm.rect(7, 60, 0, 70, 10, building="yes", layer="-1")  # layer alone: still a building
    result = read_one(osm, tmp_path)
    assert set(by_id(result)) == {"way/1", "way/6", "way/7"}
    assert result.counts.below_ground == 4


def test_bbox_keeps_intersecting_buildings_unclipped(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 20, 20, building="yes")
    osm.rect(2, 500, 500, 520, 520, building="yes")
    path = osm.write(tmp_path / "two.osm")
    everything = by_id(read_buildings(path))
    (w, s), (e, n) = lonlat(10, 10), lonlat(100, 100)  # covers half of way/1 only
    result = read_buildings(path, bbox=(w, s, e, n))

    assert set(by_id(result)) == {"way/1"}
    assert by_id(result)["way/1"] == everything["way/1"]  # not clipped
    assert result.counts.outside_bbox == 1
    assert parse_bbox(f"{w},{s},{e},{n}") == (w, s, e, n)


@pytest.mark.parametrize("text", ["1,2,3", "a,b,c,d", "11.6,48.1,11.5,48.2", "0,0,200,10"])
def test_bad_bbox_is_a_value_error(text: str) -> None:
    with pytest.raises(ValueError, match="bbox"):
        parse_bbox(text)


def test_coordinates_are_rounded_to_7_decimals(tmp_path: Path) -> None:
    path = tmp_path / "fine.geojson"
    ring = [
        [11.575000012345, 48.137000098765],
        [11.5751, 48.137],
        [11.5751, 48.1371],
        [11.575, 48.1371],
        [11.575000012345, 48.137000098765],
    ]
    feature = {
        "type": "Feature",
        "geometry": {"type": "Polygon", "coordinates": [ring]},
        "properties": {"building": "yes"},
    }
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    out = read_buildings(path).collection["features"][0]["geometry"]["coordinates"][0]
    assert [11.575, 48.1370001] in out
    assert all(round(c, 7) == c for point in out for c in point)


# -- GeoJSON input ------------------------------------------------------------------------


def test_geojson_input_with_raw_osm_tags(tmp_path: Path) -> None:
    def square(e: float, n: float) -> dict[str, Any]:
        ring = [lonlat(e, n), lonlat(e + 10, n), lonlat(e + 10, n + 10), lonlat(e, n + 10)]
        return {"type": "Polygon", "coordinates": [[*map(list, ring), list(ring[0])]]}

    features = [
        # overpass-turbo / osmtogeojson: the id as "way/5", the tags flat in properties
        {
            "type": "Feature",
            "id": "way/5",
            "geometry": square(0, 0),
            "properties": {"@id": "way/5", "building": "yes", "height": "12 m", "name": "A"},
        },
        # the older layout: tags nested, type and id apart
        {
            "type": "Feature",
            "geometry": square(20, 0),
            "properties": {
                "type": "way",
                "id": 6,
                "tags": {"building:part": "yes", "building:levels": "2"},
            },
        },
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [11.5, 48.1]},
            "properties": {"building": "yes", "@id": "node/7"},
        },
        {
            "type": "Feature",
            "geometry": square(40, 0),
            "properties": {"@id": "way/8", "building": "no"},
        },
        {"type": "Feature", "geometry": square(60, 0), "properties": {}},  # untagged
    ]
    path = tmp_path / "export.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    result = read_buildings(path)
    got = by_id(result)

    assert set(got) == {"way/5", "way/6", "features/4"}
    assert got["way/5"]["properties"] == {
        "height": 12.0,
        "height_source": "height",
        "osm_id": "way/5",
        "part": False,
        "name": "A",
    }
    assert got["way/6"]["properties"]["part"] is True
    assert got["way/6"]["properties"]["height"] == 6.0
    assert got["features/4"]["properties"]["height_source"] == "unknown"
    assert result.counts.skipped == 2
    assert any(w.startswith("node/7: skipped: geometry is Point") for w in result.warnings)
    assert any(w.startswith("way/8: skipped") for w in result.warnings)


def test_own_output_reads_back_the_same(tmp_path: Path) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 30, 30, building="yes")
    osm.rect(2, 0, 0, 10, 30, building__part="yes", building__levels="6")
    outer = osm.rect(10, 100, 0, 140, 40)
    inner = osm.rect(11, 115, 15, 125, 25)
    osm.relation(
        20,
        [("way", outer, "outer"), ("way", inner, "inner")],
        type="multipolygon",
        building="yes",
        building__height="16",
    )
    first = read_one(osm, tmp_path)
    path = tmp_path / "out.geojson"
    path.write_text(json.dumps(first.collection))
    assert read_buildings(path).collection == first.collection


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "not JSON"),
        ('{"type": "Feature"}', "FeatureCollection"),
        ('{"type": "FeatureCollection", "features": 3}', "features"),
    ],
)
def test_bad_geojson_file_is_a_value_error(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_buildings(path)


@pytest.mark.parametrize(
    "coordinates",
    [
        [[[11.5, 48.1], [11.6, 48.1]]],  # too few positions
        [[["a", "b"], ["c", "d"], ["e", "f"], ["a", "b"]]],
        [[[math.nan, 48.1], [11.6, 48.1], [11.6, 48.2], [math.nan, 48.1]]],
        [[[math.inf, 48.1], [11.6, 48.1], [11.6, 48.2], [math.inf, 48.1]]],
        [11.5, 48.1],
        [],
        [[[11.5, 48.1], [11.6, 48.1], [11.7, 48.1], [11.5, 48.1]]],  # no area
    ],
)
def test_malformed_geojson_polygon_is_skipped(tmp_path: Path, coordinates: Any) -> None:
    bad = {
        "type": "Feature",
        "properties": {"@id": "way/3"},
        "geometry": {"type": "Polygon", "coordinates": coordinates},
    }
    path = tmp_path / "bad.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [bad, "junk"]}))
    result = read_buildings(path)
    assert result.counts.written == 0
    assert result.counts.skipped == 2
    assert sum(w.startswith("way/3: skipped") for w in result.warnings) == 1


def test_geojson_heights_in_z_are_dropped(tmp_path: Path) -> None:
    ring = [[11.5, 48.1, 7.0], [11.501, 48.1, 7.0], [11.501, 48.101, 7.0], [11.5, 48.1, 7.0]]
    feature = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]}}
    path = tmp_path / "z.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    (out,) = read_buildings(path).collection["features"]
    assert all(len(p) == 2 for p in out["geometry"]["coordinates"][0])
    assert out["properties"]["height_source"] == "unknown"  # a z is not a height tag


# -- the command --------------------------------------------------------------------------


def test_cli_writes_the_collection_and_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes", building__levels="4")
    osm.ring(2, [(50, 0), (70, 0), (50, 20), (70, 20)], building="yes")  # a bow tie
    osm.rect(3, 500, 500, 510, 510, building="yes", height="30")
    path = osm.write(tmp_path / "city.osm")
    out = tmp_path / "buildings.geojson"
    w, s = lonlat(-10, -10)
    e, n = lonlat(100, 100)
    code = main(
        [
            "buildings",
            str(path),
            "--bbox",
            f"{w},{s},{e},{n}",
            "--storey-height",
            "3.5",
            "-o",
            str(out),
        ]
    )

    assert code == 0
    written = json.loads(out.read_text())
    assert written == read_buildings(path, bbox=(w, s, e, n), storey_m=3.5).collection
    assert [f["properties"]["osm_id"] for f in written["features"]] == ["way/1", "way/2"]
    assert written["features"][0]["properties"]["height"] == 14.0
    err = capsys.readouterr().err
    assert "warning: way/2: repaired with make_valid" in err
    assert "2 buildings written" in err
    assert "levels 1" in err and "unknown 1" in err
    assert "1 repaired, 0 skipped, 1 outside the bbox" in err
    assert "OpenStreetMap contributors" in err


def test_cli_writes_to_stdout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes")
    assert main(["buildings", str(osm.write(tmp_path / "a.osm"))]) == 0
    collection = json.loads(capsys.readouterr().out)
    assert [f["properties"]["osm_id"] for f in collection["features"]] == ["way/1"]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("missing.osm.pbf", None, "no such file"),
        ("city.shp", b"", "unknown file type"),
        ("broken.osm.pbf", b"not a pbf at all" * 10, "not a readable OSM file"),
        ("broken.osm", b"<osm><node id=", "not a readable OSM file"),
    ],
)
def test_cli_bad_input_is_exit_2_without_a_traceback(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    content: bytes | None,
    message: str,
) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert main(["buildings", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert str(path) in err
    assert "Traceback" not in err


def test_cli_bad_bbox_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    osm = Osm()
    osm.rect(1, 0, 0, 10, 10, building="yes")
    assert main(["buildings", str(osm.write(tmp_path / "a.osm")), "--bbox", "1,2,3"]) == 2
    assert "bbox" in capsys.readouterr().err


# -- street routes on a small town --------------------------------------------------------


def small_town(tmp_path: Path) -> Path:
    """An L of streets round a building's corner, a footway shortcut, a street through a
    building and a straight avenue of many collinear nodes."""
    osm = Osm()
    corner = [
        osm.node(0, 0),
        osm.node(50, 0),
        osm.node(100, 0),
        osm.node(100, 50),
        osm.node(100, 100),
    ]
    osm.way_of(1, corner[:3], highway="residential", name="Südstraße")
    osm.way_of(2, corner[2:], highway="residential", name="Oststraße")
    osm.way_of(3, [corner[1], corner[3]], highway="footway")  # a shortcut nobody parades
    osm.rect(4, 40, 5, 95, 90, building="yes")  # inside the L, 5 m from both streets
    through = [osm.node(0, 0), osm.node(0, 60), osm.node(0, 100)]
    osm.way_of(5, through, highway="service")  # runs through the next building
    osm.rect(6, -10, 40, 10, 80, building="yes")
    osm.way_of(
        7,
        [corner[4], *(osm.node(100 + 10 * k, 100) for k in range(1, 11))],
        highway="pedestrian",
        name="Allee",
    )
    return osm.write(tmp_path / "town.osm")


def test_route_follows_streets_and_keeps_corners_clear(tmp_path: Path) -> None:
    town = small_town(tmp_path)
    route = parade_route(town, [lonlat(0, 0), "Allee"], tolerance_m=200.0)
    xy = FRAME.to_enu(np.array(route))
    # a 200 m tolerance would cut straight across the building: the corner is kept
    assert any(np.allclose(p, (100, 0), atol=0.05) for p in xy)
    assert not any(np.allclose(p, (50, 50), atol=1.0) for p in xy)  # no footway
    footprint = shapely.box(40, 5, 95, 90)
    assert LineString(xy).distance(footprint) >= 2.0
    # with a small tolerance: the streets exactly, their collinear nodes simplified away
    route = parade_route(town, [lonlat(0, 0), "Allee"], tolerance_m=1.0)
    xy = FRAME.to_enu(np.array(route))
    assert np.allclose(xy, [(0, 0), (100, 0), (100, 100), (150, 100)], atol=0.05)
    assert route_length_m(route) == pytest.approx(250.0, abs=0.1)
    assert len(parade_route(town, [lonlat(0, 0), "Allee"], tolerance_m=0.0)) == 5 + 5


def test_street_through_a_building_is_not_a_route(tmp_path: Path) -> None:
    network = street_network(small_town(tmp_path))
    xy = {n: network.graph.nodes[n]["xy"] for n in network.graph.nodes}
    # the service way through the building at x = 0 is left out: only the L and the avenue
    assert all(abs(x) > 1 or y < 1 for x, y in xy.values())
    with pytest.raises(ValueError, match=r"via\.1: no street named 'Nordstraße'"):
        parade_route(small_town(tmp_path), ["Allee", "Nordstraße"], network=network)
    with pytest.raises(ValueError, match=r"via\.0: .* m from the nearest street"):
        parade_route(small_town(tmp_path), [lonlat(-500, -500), "Allee"], network=network)
    with pytest.raises(ValueError, match="via: at least two"):
        parade_route(small_town(tmp_path), ["Allee"], network=network)


# -- the Munich extract -------------------------------------------------------------------


@pytest.fixture(scope="module")
def munich() -> BuildingsResult:
    return read_buildings(MUNICH_PBF)


def test_munich_buildings_match_the_readme(munich: BuildingsResult) -> None:
    counts = munich.counts
    features = munich.collection["features"]
    outlines = [f for f in features if not f["properties"]["part"]]
    # service/data/munich/README.md: 2,405 outlines + 252 parts, 22,378 vertices, 96 below
    # ground, 635 outlines (~26 %) with a known height
    assert 2_350 <= len(outlines) <= 2_450
    assert 230 <= counts.parts <= 270
    assert counts.written == len(features) == len(outlines) + counts.parts
    assert 21_500 <= counts.vertices <= 23_000
    assert 80 <= counts.below_ground <= 110
    share = sum("height" in f["properties"] for f in outlines) / len(outlines)
    assert 0.22 <= share <= 0.30  # about a quarter
    assert counts.by_source["height"] + counts.by_source["levels"] > 800
    assert counts.by_source.get("parts", 0) >= 5
    assert counts.repaired == counts.skipped == 0
    assert sum(counts.by_source.values()) == counts.written


def test_munich_geometry_is_valid_and_ids_unique(munich: BuildingsResult) -> None:
    features = munich.collection["features"]
    geoms = [shape(f["geometry"]) for f in features]
    assert all(shapely.is_valid(geoms))
    assert len({f["properties"]["osm_id"] for f in features}) == len(features)
    holes = sum(len(g.interiors) for g in geoms if g.geom_type == "Polygon")
    assert holes > 50  # the courtyards of the Residenz and the old town blocks
    rathaus = next(f for f in features if f["properties"].get("name") == "Altes Rathaus")
    assert rathaus["properties"]["height"] == 25.0


def test_munich_route_file_is_derived_from_the_extract() -> None:
    stored = json.loads(MUNICH_ROUTE.read_text(encoding="utf-8"))
    derived = munich_route_feature(MUNICH_PBF)
    assert stored == derived
    props = stored["properties"]
    assert props["via"] == [w if isinstance(w, str) else list(w) for w in MUNICH_VIA]
    assert "OpenStreetMap contributors" in props["attribution"]


def test_munich_route_is_a_procession_clear_of_every_footprint(munich: BuildingsResult) -> None:
    route = json.loads(MUNICH_ROUTE.read_text(encoding="utf-8"))["geometry"]["coordinates"]
    frame = LocalFrame.at(route[0][1], route[0][0])
    xy = frame.to_enu(np.array(route))
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    assert 2_500 <= length <= 3_000
    assert all(route[i] != route[i + 1] for i in range(len(route) - 1))
    footprints = shapely.transform(
        np.array([shape(f["geometry"]) for f in munich.collection["features"]]), frame.to_enu
    )
    tree = shapely.STRtree(footprints)
    segments = shapely.linestrings(np.stack([xy[:-1], xy[1:]], axis=1))
    near = tree.query(segments, predicate="dwithin", distance=2.0)
    assert near.size == 0, f"segments {sorted(set(near[0].tolist()))} within 2 m of a building"
    # along real streets: every vertex is a node of the street graph
    network = street_network(MUNICH_PBF, buildings=munich.collection)
    nodes = {network.graph.nodes[n]["lonlat"] for n in network.graph.nodes}
    assert all(tuple(p) in nodes for p in route)
    assert len(route) >= 30  # the streets' bends are kept, not cut
