"""Buildings from OpenStreetMap data: ``paradeguard buildings FILE`` and :func:`read_buildings`.

Input is an ``.osm.pbf`` or ``.osm`` (XML) file, read with osmium (libosmium's area assembler
builds closed ways and multipolygon relations), or a GeoJSON FeatureCollection of building
polygons with the raw OSM tags in ``properties`` (as OSM export tools write it; this module's
own output reads back the same). Output is
the ``buildings`` FeatureCollection a mission takes: one Feature per building or building
part, ``Polygon`` or ``MultiPolygon`` in ``[lon, lat]`` rounded to 7 decimals, rings closed
and oriented as RFC 7946 asks, holes kept (a multipolygon's courtyard is free space).

Properties
----------
``height``
    Metres, only when known (:func:`service.heights.resolve_height`: ``height``, then
    ``building:height``, then levels x ``storey_m``); absent = unknown.
``height_source``
    ``height`` | ``building:height`` | ``levels`` | ``parts`` | ``unknown``.
``osm_id``
    ``way/123`` or ``relation/45`` (GeoJSON input: the feature's own id when it has one).
``part``
    ``true`` for a ``building:part``, ``false`` for a ``building`` outline.
``name``
    When tagged.

Building parts (Simple 3D Buildings)
------------------------------------
A part is a feature of its own with its own height: a tower taller than its outline occludes
with the tower's height, the rest of the outline with the outline's. An outline WITHOUT a
height of its own takes the tallest height among the parts whose representative point lies
inside it (source ``parts``): mappers who tag parts often leave the outline bare, and the
outline must then not be unknown (occluding everything) when its parts say how tall it is.
An outline's own height is never overridden by its parts. ``min_height`` is not used: every
footprint stands on the ground (a prism from 0), which occludes at least as much.

Below ground
------------
Underground and indoor mapping is left out (and counted): it is no obstacle to a drone or
a sight line. That is ``location=underground``, any ``tunnel`` or ``indoor`` tag but ``no``
(station concourses, shops in a passage, lift shafts), or only negative ``level`` values.

Bad data
--------
Never an exception. A ring that osmium's assembler refuses (self-intersecting, a bow tie)
is rebuilt from the way's nodes and repaired with :func:`shapely.make_valid`, keeping only
its polygonal parts of at least 1 m^2; a way with nodes missing from the file, a multipolygon
relation that does not assemble, or a GeoJSON feature that is not a polygon is skipped. Each
is a warning naming the OSM id; :attr:`BuildingsResult.counts` sums them up. A height tag
that is not a length is ignored (and reported) and the next source is tried.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.errors import ShapelyError
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from service.heights import STOREY_M, HeightSource, resolve_height
from service.osm_readers import RawBuilding, is_part, read_geojson_file, read_osm_file

__all__ = [
    "ATTRIBUTION",
    "BBox",
    "BuildingCounts",
    "BuildingsResult",
    "add_arguments",
    "dump_collection",
    "parse_bbox",
    "read_buildings",
    "run",
]

#: The attribution anything derived from OSM data must carry (ODbL 1.0).
ATTRIBUTION = "© OpenStreetMap contributors, ODbL 1.0"
#: ``(min_lon, min_lat, max_lon, max_lat)``, degrees.
BBox = tuple[float, float, float, float]

OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm")
GEOJSON_SUFFIXES = (".geojson", ".json")
#: Coordinates are rounded to this many decimals (1e-7 degree is ~1 cm).
DECIMALS = 7
#: Pieces of a repaired footprint smaller than this are dropped, m^2 (slivers of a bow tie).
MIN_PIECE_M2 = 1.0
#: Sources this module derives a ``height`` from: reading its output back keeps them.
_DERIVED = ("building:height", "levels", "parts")
_M_PER_DEG_LAT = 111_132.0
_M_PER_DEG_LON_EQUATOR = 111_320.0


@dataclass(frozen=True)
class BuildingCounts:
    """What :func:`read_buildings` did.

    Attributes
    ----------
    written
        Features in the collection (outlines and parts).
    parts
        Of those, ``building:part`` features.
    by_source
        Features per ``height_source``.
    repaired
        Footprints repaired with ``make_valid`` (and written).
    skipped
        Buildings not written because their geometry is missing or unusable.
    outside_bbox
        Buildings dropped by the ``bbox`` filter.
    below_ground
        Buildings and parts left out as underground or indoor (see the module docstring).
    vertices
        Distinct ring vertices written (a ring's closing repeat not counted).
    """

    written: int
    parts: int
    by_source: Mapping[str, int]
    repaired: int
    skipped: int
    outside_bbox: int
    below_ground: int
    vertices: int

    @property
    def with_height(self) -> int:
        """Features whose height is known."""
        return self.written - self.by_source.get("unknown", 0)


@dataclass(frozen=True)
class BuildingsResult:
    """The buildings FeatureCollection and how it was made.

    Attributes
    ----------
    collection
        A GeoJSON FeatureCollection (plain dicts, ready for :func:`json.dumps`).
    warnings
        One line per repaired / skipped building or ignored tag, naming its OSM id.
    counts
        The totals.
    """

    collection: dict[str, Any]
    warnings: tuple[str, ...]
    counts: BuildingCounts

    def summary(self) -> str:
        """One line: buildings written, heights by source, repaired, skipped, vertices."""
        c = self.counts
        sources = ", ".join(f"{k} {v}" for k, v in sorted(c.by_source.items()))
        return (
            f"{c.written} buildings written ({c.parts} parts); height from: {sources}; "
            f"{c.repaired} repaired, {c.skipped} skipped, {c.outside_bbox} outside the bbox, "
            f"{c.below_ground} below ground left out; "
            f"{c.vertices} vertices"
        )


# -- geometry -------------------------------------------------------------------------------


def _area_m2(geom: BaseGeometry) -> float:
    # an equirectangular scale at the footprint's latitude: exact enough for a 1 m^2 cut
    lat = geom.centroid.y if not geom.is_empty else 0.0
    scale = _M_PER_DEG_LAT * _M_PER_DEG_LON_EQUATOR * math.cos(math.radians(lat))
    return float(geom.area) * scale


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if hasattr(geom, "geoms"):  # Multi* and GeometryCollection
        return [p for g in geom.geoms for p in _polygons(g)]
    return []  # lines and points left over by make_valid


def _repair(geom: BaseGeometry) -> BaseGeometry | None:
    """Its polygonal parts of >= 1 m^2 after ``make_valid``, or ``None``."""
    try:
        fixed = shapely.make_valid(geom)
    except ShapelyError:
        return None
    pieces = [p for p in _polygons(fixed) if _area_m2(p) >= MIN_PIECE_M2]
    if not pieces:
        return None
    return pieces[0] if len(pieces) == 1 else MultiPolygon(pieces)


def _on_grid(geoms: npt.NDArray[np.object_]) -> npt.NDArray[np.object_]:
    snapped: npt.NDArray[np.object_] = shapely.transform(geoms, lambda xy: np.round(xy, DECIMALS))
    return snapped


def _orient(geoms: npt.NDArray[np.object_]) -> npt.NDArray[np.object_]:
    """Exteriors counter-clockwise, holes clockwise (RFC 7946)."""
    orient_all = getattr(shapely, "orient_polygons", None)  # shapely >= 2.1: vectorized
    if orient_all is not None:
        oriented: npt.NDArray[np.object_] = orient_all(geoms)
        return oriented
    return np.array(
        [
            orient(g) if isinstance(g, Polygon) else MultiPolygon([orient(p) for p in g.geoms])
            for g in geoms
        ],
        dtype=object,
    )


def _clean(raws: Sequence[RawBuilding], warnings: list[str]) -> tuple[list[RawBuilding], int, int]:
    """Valid footprints on the 7-decimal grid; how many were repaired and skipped."""
    geoms = np.array([r.geometry for r in raws] + [None], dtype=object)[:-1]
    ok = shapely.is_valid(geoms) & ~shapely.is_empty(geoms)
    repaired = np.zeros(len(raws), dtype=bool)
    for i in np.flatnonzero(~ok).tolist():
        reason = "empty" if geoms[i].is_empty else shapely.is_valid_reason(geoms[i])
        geoms[i] = _repair(geoms[i])
        if geoms[i] is None:
            warnings.append(f"{raws[i].osm_id}: skipped: no polygon of >= 1 m^2 ({reason})")
        else:
            repaired[i] = True
            warnings.append(f"{raws[i].osm_id}: repaired with make_valid ({reason})")
    snapped = _on_grid(geoms)
    # rounding can make a footprint with a near-touching vertex invalid: snap it with GEOS's
    # topology-preserving precision reduction instead, once more on the grid
    for i in np.flatnonzero(~shapely.is_valid(snapped) & (geoms != None)).tolist():  # noqa: E711
        fixed = _on_grid(np.array([shapely.set_precision(geoms[i], 10.0**-DECIMALS)]))[0]
        good = shapely.is_valid(fixed) and not shapely.is_empty(fixed)
        snapped[i] = fixed if good else None
        if not good:
            warnings.append(f"{raws[i].osm_id}: skipped: collapses at {DECIMALS} decimals")
    keep = np.flatnonzero(snapped != None)  # noqa: E711
    finished = _orient(snapped[keep])
    kept = [
        RawBuilding(raws[i].osm_id, raws[i].tags, g)
        for i, g in zip(keep.tolist(), finished, strict=True)
    ]
    return kept, int(repaired[keep].sum()), len(raws) - len(kept)


# -- the pipeline ---------------------------------------------------------------------------


def parse_bbox(text: str) -> BBox:
    """``"MINLON,MINLAT,MAXLON,MAXLAT"`` -> a :data:`BBox`.

    Raises
    ------
    ValueError
        Naming ``bbox``: not four numbers, out of range, or min >= max.
    """
    try:
        values = [float(p) for p in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise ValueError(f"bbox: expected four numbers MINLON,MINLAT,MAXLON,MAXLAT, got {text!r}")
    return _checked_bbox(values)


def _checked_bbox(bbox: Sequence[float]) -> BBox:
    if len(bbox) != 4:
        raise ValueError(f"bbox: expected (min_lon, min_lat, max_lon, max_lat), got {bbox!r}")
    min_lon, min_lat, max_lon, max_lat = (float(v) for v in bbox)
    # comparisons are False for NaN, so this also refuses non-finite values
    if not (-180.0 <= min_lon < max_lon <= 180.0 and -90.0 <= min_lat < max_lat <= 90.0):
        raise ValueError(
            "bbox: need -180 <= min_lon < max_lon <= 180 and -90 <= min_lat < max_lat <= 90,"
            f" got {tuple(bbox)!r}"
        )
    return min_lon, min_lat, max_lon, max_lat


def read_buildings(
    path: str | Path, bbox: Sequence[float] | None = None, storey_m: float = STOREY_M
) -> BuildingsResult:
    """The buildings of an OSM file (``.osm.pbf`` / ``.osm``) or a GeoJSON export.

    Parameters
    ----------
    path
        The file; its suffix says how to read it.
    bbox
        ``(min_lon, min_lat, max_lon, max_lat)``: keep only buildings whose footprint
        intersects it (they are not clipped). Heights from parts use every part in the file.
    storey_m
        Metres per level for ``building:levels`` (+ ``roof:levels``).

    Returns
    -------
    BuildingsResult
        The FeatureCollection (see the module docstring), warnings and counts.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        An unknown suffix, an unreadable file, a bad ``bbox`` or ``storey_m``.
    """
    path = Path(path)
    if not (math.isfinite(storey_m) and 0.0 < storey_m <= 20.0):
        raise ValueError(f"storey_m: must be > 0 and <= 20 m, got {storey_m!r}")
    box_filter = box(*_checked_bbox(bbox)) if bbox is not None else None
    name = path.name.lower()
    if not name.endswith(OSM_SUFFIXES + GEOJSON_SUFFIXES):
        raise ValueError(
            f"{path}: unknown file type; expected one of "
            f"{', '.join(OSM_SUFFIXES + GEOJSON_SUFFIXES)}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    warnings: list[str] = []
    reader = read_osm_file if name.endswith(OSM_SUFFIXES) else read_geojson_file
    raws, skipped, below_ground = reader(path, warnings)
    kept, repaired, dropped = _clean(raws, warnings)

    parts = [bool(is_part(r.tags)) for r in kept]
    heights: list[tuple[float | None, HeightSource]] = []
    for raw in kept:
        resolved = resolve_height(raw.tags, storey_m)
        warnings.extend(f"{raw.osm_id}: ignored {why}" for why in resolved.ignored)
        source = resolved.source
        if source == "height" and raw.tags.get("height_source") in _DERIVED:
            source = raw.tags["height_source"]  # type: ignore[assignment]  # our own output
        heights.append((resolved.height_m, source))
    heights = _heights_from_parts(kept, parts, heights)

    geoms = np.array([r.geometry for r in kept] + [None], dtype=object)[:-1]
    inside = (
        shapely.intersects(geoms, box_filter)
        if box_filter is not None
        else np.ones(len(kept), dtype=bool)
    )
    # GEOS writes each double in its shortest form: on the grid, at most 7 decimals
    texts = shapely.to_geojson(geoms[inside]) if inside.any() else []
    features: list[dict[str, Any]] = []
    by_source: Counter[str] = Counter()
    vertices = 0
    for i, text in zip(np.flatnonzero(inside), texts, strict=True):
        raw, (height, source) = kept[i], heights[i]
        props: dict[str, Any] = {} if height is None else {"height": round(height, 3)}
        props.update(height_source=source, osm_id=raw.osm_id, part=parts[i])
        if raw.tags.get("name"):
            props["name"] = raw.tags["name"]
        geometry = json.loads(text)
        polygons = geometry["coordinates"]
        if geometry["type"] == "Polygon":
            polygons = [polygons]
        vertices += sum(len(ring) - 1 for polygon in polygons for ring in polygon)
        features.append({"type": "Feature", "geometry": geometry, "properties": props})
        by_source[source] += 1
    counts = BuildingCounts(
        written=len(features),
        parts=sum(parts[i] for i in np.flatnonzero(inside)),
        by_source=dict(by_source),
        repaired=repaired,
        skipped=skipped + dropped,
        outside_bbox=int((~inside).sum()),
        below_ground=below_ground,
        vertices=vertices,
    )
    collection = {"type": "FeatureCollection", "features": features}
    return BuildingsResult(collection, tuple(warnings), counts)


def _heights_from_parts(
    kept: Sequence[RawBuilding],
    parts: Sequence[bool],
    heights: list[tuple[float | None, HeightSource]],
) -> list[tuple[float | None, HeightSource]]:
    """Outlines of unknown height take their tallest part's height (source ``parts``)."""
    known = [i for i, part in enumerate(parts) if part and heights[i][0] is not None]
    if not known:
        return heights
    points = shapely.point_on_surface([kept[i].geometry for i in known])
    tree = shapely.STRtree(points)
    out = list(heights)
    for i, raw in enumerate(kept):
        if parts[i] or heights[i][0] is not None:
            continue
        tallest = max(
            (heights[known[j]][0] or 0.0 for j in tree.query(raw.geometry, "intersects")),
            default=0.0,
        )
        if tallest > 0.0:
            out[i] = (tallest, "parts")
    return out


def dump_collection(collection: Mapping[str, Any]) -> str:
    """A FeatureCollection as JSON text, one feature per line (diffable, still small)."""
    features = collection.get("features", [])
    head = {k: v for k, v in collection.items() if k != "features"}
    body = ",\n".join(json.dumps(f, ensure_ascii=False, separators=(",", ":")) for f in features)
    opening = json.dumps(head, ensure_ascii=False, separators=(",", ":"))[:-1]
    return f'{opening},"features":[\n{body}\n]}}\n'


# -- the sub-command ------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``buildings`` sub-command's arguments."""
    parser.add_argument("file", metavar="FILE", help=".osm.pbf, .osm (XML) or .geojson/.json")
    parser.add_argument(
        "--bbox",
        metavar="MINLON,MINLAT,MAXLON,MAXLAT",
        help="keep only buildings intersecting this box (degrees; not clipped)",
    )
    parser.add_argument(
        "--storey-height",
        type=float,
        default=STOREY_M,
        metavar="M",
        help=f"metres per building:levels (default {STOREY_M:g})",
    )
    parser.add_argument("-o", "--output", metavar="OUT.geojson", help="write here, not stdout")


def run(args: argparse.Namespace) -> int:
    """Read ``args.file``, write the buildings FeatureCollection; 2 for bad input."""
    started = time.perf_counter()
    try:
        bbox = parse_bbox(args.bbox) if args.bbox else None
        result = read_buildings(args.file, bbox=bbox, storey_m=args.storey_height)
    except (OSError, ValueError) as exc:
        print(f"paradeguard buildings: {exc}", file=sys.stderr)
        return 2
    text = dump_collection(result.collection)
    if args.output:
        try:
            Path(args.output).write_text(text, encoding="utf-8")
        except OSError as exc:
            print(f"paradeguard buildings: cannot write {args.output}: {exc}", file=sys.stderr)
            return 2
    else:
        sys.stdout.write(text)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    elapsed = time.perf_counter() - started
    print(f"{result.summary()} ({elapsed:.2f} s)", file=sys.stderr)
    if str(args.file).lower().endswith(OSM_SUFFIXES):
        print(f"data {ATTRIBUTION}", file=sys.stderr)
    return 0
