"""GeoJSON at the API edge: checked positions, polygons and lines, and a mission's buildings.

Coordinates are WGS84 in GeoJSON order, ``(lon, lat)`` or ``(lon, lat, alt)``, degrees.
Validation errors are :class:`service.errors.FieldError` whose ``field`` is relative to the
validator's location (see :func:`service.schemas.error_details`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Self

import numpy as np
import shapely
from geojson_pydantic import Feature, FeatureCollection, LineString, MultiPolygon, Polygon
from geojson_pydantic.types import Position
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator
from shapely.validation import explain_validity

from service.errors import FieldError
from service.frames import FloatArray
from service.heights import parse_length_m, resolve_height

# -- limits ---------------------------------------------------------------------------------

#: Most vertices in one route LineString.
MAX_ROUTE_POINTS = 10_000
#: Most building features in one mission (an OSM city centre has a few thousand).
MAX_BUILDINGS = 20_000
#: Most footprint vertices of all the buildings of one mission (the flight planner and the
#: sight lines are built for 50,000).
MAX_BUILDING_VERTICES = 100_000
#: Most vertices in one polygon ring (buildings, geofence).
MAX_RING_POINTS = 2_000


# -- geometry checks ------------------------------------------------------------------------


def _check_positions(positions: Sequence[Position], field: str) -> None:
    """Finite numbers, lon in [-180, 180], lat in [-90, 90]; ``field`` gets the index."""
    try:  # one vectorized test for the usual, valid ring (a city has tens of thousands)
        xy = np.array([(p[0], p[1]) for p in positions], dtype=np.float64).reshape(-1, 2)
        if (
            all(len(p) == 2 or math.isfinite(p[2]) for p in positions)
            and np.isfinite(xy).all()
            and (np.abs(xy[:, 0]) <= 180.0).all()
            and (np.abs(xy[:, 1]) <= 90.0).all()
        ):
            return
    except (TypeError, ValueError, IndexError):
        pass
    for i, position in enumerate(positions):
        if not all(math.isfinite(v) for v in position):
            raise FieldError(f"{field}.{i}", "coordinates must be finite numbers")
        lon, lat = position[0], position[1]
        if not -180.0 <= lon <= 180.0:
            raise FieldError(f"{field}.{i}.0", f"longitude {lon} is outside [-180, 180]")
        if not -90.0 <= lat <= 90.0:
            raise FieldError(f"{field}.{i}.1", f"latitude {lat} is outside [-90, 90]")


def _valid_rings(rings: Sequence[Sequence[Position]], field: str) -> shapely.Polygon:
    """Rings (exterior, then holes) of at most MAX_RING_POINTS positions in range, forming a
    valid polygon of non-zero area; ``field`` prefixes the error."""
    if not rings:
        raise FieldError(field, "a polygon needs an exterior ring")
    for r, ring in enumerate(rings):
        if len(ring) > MAX_RING_POINTS:
            raise FieldError(
                f"{field}.{r}", f"at most {MAX_RING_POINTS} positions, got {len(ring)}"
            )
        _check_positions(ring, f"{field}.{r}")
    shape = shapely.Polygon(
        [(p[0], p[1]) for p in rings[0]], [[(p[0], p[1]) for p in ring] for ring in rings[1:]]
    )
    if not shape.is_valid:
        raise FieldError(field, f"invalid polygon: {explain_validity(shape)}")
    if shape.area <= 0.0:
        raise FieldError(field, "polygon has zero area")
    return shape


def _valid_polygon(polygon: Polygon) -> Polygon:
    """A valid polygon, holes (courtyards) allowed, lon/lat in range."""
    _valid_rings(polygon.coordinates, "coordinates")
    return polygon


def _valid_multipolygon(multi: MultiPolygon) -> MultiPolygon:
    """Every polygon of a MultiPolygon valid, as :func:`_valid_polygon`."""
    if not multi.coordinates:
        raise FieldError("coordinates", "a MultiPolygon needs at least one polygon")
    for i, rings in enumerate(multi.coordinates):
        _valid_rings(rings, f"coordinates.{i}")
    return multi


def _simple_polygon(polygon: Polygon) -> Polygon:
    """A valid polygon without holes (a geofence is one area)."""
    if len(polygon.coordinates) > 1:
        raise FieldError(
            "coordinates",
            f"a geofence has no holes ({len(polygon.coordinates) - 1} interior rings);"
            " give the outer ring and put the no-fly areas in buildings",
        )
    return _valid_polygon(polygon)


def _valid_route_line(line: LineString) -> LineString:
    """At most MAX_ROUTE_POINTS positions, lon/lat in range, at least two distinct points."""
    coords = line.coordinates
    if len(coords) > MAX_ROUTE_POINTS:
        raise FieldError("coordinates", f"at most {MAX_ROUTE_POINTS} positions, got {len(coords)}")
    _check_positions(coords, "coordinates")
    first = (coords[0][0], coords[0][1])
    if all((p[0], p[1]) == first for p in coords):
        raise FieldError("coordinates", "a route needs at least two distinct positions")
    return line


ValidPolygon = Annotated[Polygon, AfterValidator(_valid_polygon)]
ValidMultiPolygon = Annotated[MultiPolygon, AfterValidator(_valid_multipolygon)]
FencePolygon = Annotated[Polygon, AfterValidator(_simple_polygon)]
RouteLine = Annotated[LineString, AfterValidator(_valid_route_line)]


# -- buildings ----------------------------------------------------------------------------


class BuildingProperties(BaseModel):
    """A footprint's properties; other members (OSM tags, names) are kept as they are.

    ``height`` may be a number (metres) or a length as OSM writes it (``"12 m"``, ``"40 ft"``,
    ``"12,5"``); it is stored as metres. Without it, ``building:height`` is read the same way,
    then ``building:levels`` (+ ``roof:levels``) x the mission's ``storey_height_m``
    (:func:`service.heights.resolve_height`). A tag it would use that is not a height is
    refused, naming it (clean a raw export with ``paradeguard buildings``, which drops such
    values with a warning). Still unknown: the mission's ``unknown_height_m`` policy applies.
    """

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    height: float | None = Field(
        default=None,
        gt=0.0,
        le=1_000.0,
        description="height above ground, m (a number, or a length with a unit: '12 m', "
        "'40 ft'); absent = from building:height / building:levels, else unknown",
    )

    @field_validator("height", mode="before")
    @classmethod
    def _length(cls, value: Any) -> Any:
        if isinstance(value, str):
            try:
                return parse_length_m(value)
            except ValueError as exc:
                raise FieldError("", str(exc)) from None
        return value

    @model_validator(mode="after")
    def _other_tags(self) -> Self:
        if self.height is None:
            # the tags resolve_height would use must be heights: refuse, do not guess
            ignored = resolve_height(self.model_extra or {}).ignored
            if ignored:
                key, reason = ignored[0].split(": ", 1)
                raise FieldError(key, reason)
        return self

    def resolved_height_m(self, storey_m: float) -> float | None:
        """``height``, else from the other tags, else ``None`` (unknown)."""
        if self.height is not None:
            return self.height
        return resolve_height(self.model_extra or {}, storey_m).height_m


BuildingGeometry = Annotated[ValidPolygon | ValidMultiPolygon, Field(discriminator="type")]


class BuildingFeature(Feature[BuildingGeometry, BuildingProperties]):
    """One building (or building part): a GeoJSON Feature with a valid Polygon or
    MultiPolygon; holes are courtyards (free space)."""

    geometry: BuildingGeometry
    properties: BuildingProperties | None = None

    def polygons(self) -> list[list[list[Position]]]:
        """The feature's polygons, each its rings (exterior first)."""
        if isinstance(self.geometry, MultiPolygon):
            return [list(p) for p in self.geometry.coordinates]
        return [list(self.geometry.coordinates)]


class BuildingCollection(FeatureCollection[BuildingFeature]):
    """Buildings as a GeoJSON FeatureCollection of Polygon / MultiPolygon features."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    features: list[BuildingFeature] = Field(default_factory=list, max_length=MAX_BUILDINGS)

    @field_validator("features", mode="before")
    @classmethod
    def _not_too_many(cls, features: Any) -> Any:
        # before validation: a huge collection is refused without validating every polygon
        if isinstance(features, list) and len(features) > MAX_BUILDINGS:
            raise FieldError("", f"at most {MAX_BUILDINGS} buildings, got {len(features)}")
        if isinstance(features, list):
            vertices = sum(_count_positions(f) for f in features)
            if vertices > MAX_BUILDING_VERTICES:
                raise FieldError(
                    "",
                    f"{vertices} footprint vertices; at most {MAX_BUILDING_VERTICES} per "
                    "mission (split the area, or keep the buildings near the route: "
                    "paradeguard buildings --bbox)",
                )
        return features


def _count_positions(feature: Any) -> int:
    """Positions in a raw feature's rings, 0 when it is not shaped like one."""
    try:
        geometry = feature["geometry"]
        coords = geometry["coordinates"]
        if geometry["type"] == "Polygon":
            return sum(len(r) for r in coords)
        if geometry["type"] == "MultiPolygon":
            return sum(len(r) for p in coords for r in p)
    except (KeyError, TypeError):
        pass
    return 0


@dataclass(frozen=True)
class FootprintEnu:
    """One polygon of a mission's building, in ENU metres (see :meth:`MissionBase.footprints`).

    Attributes
    ----------
    feature
        Index of the building feature it belongs to.
    exterior
        ``(k, 2)`` closed exterior ring.
    holes
        ``(k_i, 2)`` closed rings of its courtyards.
    height_m
        Height above ground: the feature's, or the mission's ``unknown_height_m``; ``None``
        when unknown (occludes every sight line and is never overflown).
    """

    feature: int
    exterior: FloatArray
    holes: tuple[FloatArray, ...]
    height_m: float | None
