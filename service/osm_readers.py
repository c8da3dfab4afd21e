"""Reading buildings from OSM files (osmium's area assembler) and GeoJSON exports, as they are:
ids, tags and possibly invalid geometry. :mod:`service.osm` cleans, resolves heights and writes
the mission's ``buildings``; see its docstring for the rules.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import shapely
from shapely.errors import ShapelyError
from shapely.geometry import MultiPolygon, Polygon, shape
from shapely.geometry.base import BaseGeometry

__all__ = ["RawBuilding", "is_part", "read_geojson_file", "read_osm_file"]

#: Tags as read: a dict, or osmium's own tag list (read in place, not copied).
_Tags = Mapping[str, Any] | osmium.osm.TagList


@dataclass(frozen=True)
class RawBuilding:
    """One building as read: its id, tags and (possibly invalid) geometry."""

    osm_id: str
    tags: Mapping[str, str]
    geometry: BaseGeometry


def is_part(tags: _Tags) -> bool | None:
    """``False`` for a building, ``True`` for a building part, ``None`` for neither."""
    if tags.get("building") not in (None, "no"):
        return False
    if tags.get("building:part") not in (None, "no"):
        return True
    return None


def _below_ground(tags: _Tags) -> bool:
    """Underground or indoor mapping (station halls, shops in a passage): no obstacle.

    ``layer`` alone does not count: it orders drawing, it does not place a building.
    """
    if tags.get("location") in ("underground", "underwater"):
        return True
    if tags.get("tunnel") not in (None, "no") or tags.get("indoor") not in (None, "no"):
        return True
    try:
        levels = [float(v) for v in str(tags.get("level", "")).split(";") if v.strip()]
    except ValueError:
        return False
    return bool(levels) and max(levels) < 0


def _kind(tags: _Tags) -> bool | None:
    """:func:`is_part`, except ``None`` below ground."""
    return None if _below_ground(tags) else is_part(tags)


# -- OSM files ------------------------------------------------------------------------------


#: One polygon as read: its exterior ring and its holes, ``(lon, lat)`` pairs.
_Shape = tuple[list[tuple[float, float]], list[list[tuple[float, float]]]]


class _OsmCollector(osmium.SimpleHandler):
    """Collects building areas, and the raw closed ways and relations they should come from.

    The assembler silently drops what it cannot build (missing nodes or members) and emits a
    ring-less area for a self-intersecting way; the raw ways and relations say what is missing.
    """

    def __init__(self) -> None:
        super().__init__()
        self.areas: dict[str, list[_Shape]] = {}
        self.ways: dict[int, tuple[dict[str, str], list[tuple[float, float]] | None]] = {}
        self.open_ways: list[int] = []
        self.below_ground = 0
        self.relations: dict[int, dict[str, str]] = {}
        self.bad_areas: dict[str, str] = {}

    def way(self, w: osmium.osm.Way) -> None:
        if _kind(w.tags) is None:
            self.below_ground += is_part(w.tags) is not None
            return
        if not w.is_closed():
            self.open_ways.append(w.id)
            return
        try:
            coords: list[tuple[float, float]] | None = [(n.lon, n.lat) for n in w.nodes]
        except osmium.InvalidLocationError:
            coords = None
        self.ways[w.id] = (dict(w.tags), coords)

    def relation(self, r: osmium.osm.Relation) -> None:
        # the assembler builds these two types (tags on the relation: new-style multipolygons)
        if r.tags.get("type") in ("multipolygon", "boundary") and is_part(r.tags) is not None:
            if _below_ground(r.tags):
                self.below_ground += 1
            else:
                self.relations[r.id] = dict(r.tags)

    def area(self, a: osmium.osm.Area) -> None:
        if _kind(a.tags) is None:
            return
        osm_id = f"{'way' if a.from_way() else 'relation'}/{a.orig_id()}"
        try:
            shapes = [
                (_ring(outer), [_ring(inner) for inner in a.inner_rings(outer)])
                for outer in a.outer_rings()
            ]
        except osmium.InvalidLocationError:
            self.bad_areas[osm_id] = "a node has no location"
            return
        if shapes:  # else the assembler's empty area: the raw way/relation decides below
            self.areas[osm_id] = shapes


def _ring(ring: Iterable[osmium.osm.NodeRef]) -> list[tuple[float, float]]:
    return [(n.lon, n.lat) for n in ring]


def read_osm_file(path: Path, warnings: list[str]) -> tuple[list[RawBuilding], int, int]:
    """Buildings of an OSM file; how many were skipped, and how many are below ground."""
    handler = _OsmCollector()
    try:
        # the filter only spares Python callbacks: the area assembler still sees every way
        building_tags = osmium.filter.KeyFilter("building", "building:part")
        handler.apply_file(str(path), locations=True, filters=[building_tags])
    except RuntimeError as exc:  # libosmium's I/O and format errors
        raise ValueError(f"{path}: not a readable OSM file: {exc}") from None
    found: list[tuple[str, Mapping[str, str], list[_Shape]]] = []
    skipped = 0
    for way_id, (tags, coords) in handler.ways.items():
        osm_id = f"way/{way_id}"
        if osm_id in handler.areas:
            found.append((osm_id, tags, handler.areas[osm_id]))
        elif coords is None or osm_id in handler.bad_areas:
            warnings.append(f"{osm_id}: skipped: nodes missing from the file")
            skipped += 1
        elif len(coords) < 4:
            warnings.append(f"{osm_id}: skipped: a ring needs 3 distinct nodes")
            skipped += 1
        else:
            # refused by the assembler although every node is there: a self-intersecting
            # ring, repaired later from the way's own nodes
            found.append((osm_id, tags, [(coords, [])]))
    for way_id in handler.open_ways:
        warnings.append(f"way/{way_id}: skipped: the way is not closed")
        skipped += 1
    for rel_id, tags in handler.relations.items():
        osm_id = f"relation/{rel_id}"
        if osm_id in handler.areas:
            found.append((osm_id, tags, handler.areas[osm_id]))
        else:
            why = handler.bad_areas.get(osm_id, "missing members or nodes, or rings not closed")
            warnings.append(f"{osm_id}: skipped: multipolygon did not assemble ({why})")
            skipped += 1
    raws: list[RawBuilding] = []
    for (found_id, found_tags, _), geom in zip(found, _build([s for *_, s in found]), strict=True):
        if geom is None:
            warnings.append(f"{found_id}: skipped: a ring needs 3 distinct nodes")
            skipped += 1
        else:
            raws.append(RawBuilding(found_id, found_tags, geom))
    return raws, skipped, handler.below_ground


def _build(objects: Sequence[Sequence[_Shape]]) -> list[BaseGeometry | None]:
    """Shapely geometries (``None`` where the rings are unusable), in order; the simple
    polygons (nearly all) built in one vectorized call."""
    out: list[BaseGeometry | None] = [None] * len(objects)
    simple = [i for i, shapes in enumerate(objects) if len(shapes) == 1 and not shapes[0][1]]
    try:
        rings = [objects[i][0][0] for i in simple]
        coords = np.concatenate([np.asarray(r, dtype=np.float64) for r in rings])
        index = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
        built = shapely.polygons(shapely.linearrings(coords, indices=index))
        out = [None] * len(objects)
        for i, geom in zip(simple, built, strict=True):
            out[i] = geom
        rest = [i for i in range(len(objects)) if out[i] is None]
    except (ValueError, ShapelyError):  # a degenerate ring among them: one by one
        rest = list(range(len(objects)))
    for i in rest:
        try:
            polygons = [Polygon(shell, holes) for shell, holes in objects[i]]
        except (ValueError, ShapelyError):
            continue
        out[i] = polygons[0] if len(polygons) == 1 else MultiPolygon(polygons)
    return out


# -- GeoJSON files --------------------------------------------------------------------------


def _feature_id(feature: Mapping[str, Any], props: Mapping[str, Any], index: int) -> str:
    for value in (props.get("osm_id"), feature.get("id"), props.get("@id"), props.get("id")):
        if isinstance(value, str) and "/" in value:
            return value
    if props.get("type") in ("way", "relation") and isinstance(props.get("id"), int):
        return f"{props['type']}/{props['id']}"  # osmtogeojson's older layout
    return f"features/{index}"


def read_geojson_file(path: Path, warnings: list[str]) -> tuple[list[RawBuilding], int, int]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not JSON: {exc}") from None
    # every feature is a building (the file is a buildings collection) unless tagged
    # building=no; a part when tagged building:part, or ``"part": true`` as written here
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise ValueError(f"{path}: type: expected a GeoJSON FeatureCollection")
    features = data.get("features")
    if not isinstance(features, list):
        raise ValueError(f"{path}: features: expected a list")
    raws: list[RawBuilding] = []
    skipped = below_ground = 0
    for index, feature in enumerate(features):
        props = feature.get("properties") if isinstance(feature, dict) else None
        props = props if isinstance(props, dict) else {}
        osm_id = _feature_id(feature if isinstance(feature, dict) else {}, props, index)
        nested = props.get("tags")
        raw_tags = nested if isinstance(nested, dict) else props
        tags = {str(k): str(v) for k, v in raw_tags.items() if v is not None}
        if tags.get("building") == "no":
            warnings.append(f"{osm_id}: skipped: tagged building=no")
            skipped += 1
            continue
        if props.get("part") is True and is_part(tags) is None:
            tags["building:part"] = "yes"  # this module's own output, read back
        if _below_ground(tags):
            below_ground += 1
            continue
        geometry = feature.get("geometry") if isinstance(feature, dict) else None
        if not isinstance(geometry, dict) or geometry.get("type") not in (
            "Polygon",
            "MultiPolygon",
        ):
            kind = geometry.get("type") if isinstance(geometry, dict) else None
            warnings.append(f"{osm_id}: skipped: geometry is {kind}, not a polygon")
            skipped += 1
            continue
        try:
            geom = shapely.force_2d(shape(geometry))
            if not np.isfinite(shapely.get_coordinates(geom)).all():
                raise ValueError("not finite numbers")
        except (ValueError, TypeError, LookupError, AttributeError, ShapelyError) as exc:
            warnings.append(f"{osm_id}: skipped: malformed coordinates ({exc})")
            skipped += 1
            continue
        raws.append(RawBuilding(osm_id, tags, geom))
    return raws, skipped, below_ground
