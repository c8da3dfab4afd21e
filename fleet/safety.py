"""Safety gate before any goto: geofence, keep-out zones, altitude band, separation.

Every rule refuses with a :class:`fleet.errors.SafetyViolation` saying by how much the target
misses the limit; nothing is ever clamped or moved.

Rules, checked in this order (a target reports the first rule it breaks):

``geofence``
    the target's horizontal position is inside the geofence polygon (its boundary counts as
    inside).
``keep_out``
    the target is not inside, nor on the edge of, any keep-out polygon (building footprints)
    below the keep-out's ceiling. A keep-out without a ceiling (a building of unknown height)
    is 2-D: a target above it is refused whatever its altitude; with a ceiling (a building's
    roof plus a clearance) a target above the ceiling is allowed, since a real city's low
    buildings are overflown on the way to a guard.
``min_altitude`` / ``max_altitude``
    the target's altitude **above the site's ground reference** ``ground_amsl_m`` (one AMSL
    altitude for the whole operating area, converted with :func:`fleet.altitude.
    relative_from_amsl`) is within ``[min_alt_m, max_alt_m]``. A fixed ground reference, not each
    vehicle's home, keeps the gate pure (no telemetry needed) and means the same ceiling for every
    vehicle; with homes at ground level it equals "relative to home".
``separation``
    the target is at least ``min_separation_m`` from every other vehicle's target, measured
    **horizontally** (vertical distance is ignored: GPS/barometric altitude error is several
    times the horizontal error, and a drone above another sits in its downwash). Targets
    compared are those of the other vehicles of the batch and the current targets of every
    vehicle not in the batch, or not moving because refused. With ``vertical_separation_m`` set
    (off by default), two targets at least that far apart in altitude are separated too: for a
    caller that flies vehicles on distinct altitude layers and keeps their moves apart itself,
    as the service's dispatcher does with its airspace reservations.

Geometry is done in metres in a :class:`fleet.altitude.LocalFrame` centred on the geofence, with
prepared shapely polygons, so a check is a few microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import shapely
from shapely.geometry import Point, Polygon

from fleet.altitude import LocalFrame, local_frame, relative_from_amsl
from fleet.errors import SafetyViolation
from fleet.types import GeoPosition, GotoTarget

__all__ = ["KeepOut", "SafetyConfig", "SafetyGate", "SafetyRule"]

LatLon = tuple[float, float]
_XY = Callable[[GeoPosition], tuple[float, float]]


class SafetyRule(StrEnum):
    """Name of a safety rule, as found in :attr:`fleet.errors.SafetyViolation.rule`."""

    GEOFENCE = "geofence"
    KEEP_OUT = "keep_out"
    MIN_ALTITUDE = "min_altitude"
    MAX_ALTITUDE = "max_altitude"
    SEPARATION = "separation"


def _check_ring(name: str, ring: Sequence[LatLon]) -> tuple[LatLon, ...]:
    points = tuple((float(lat), float(lon)) for lat, lon in ring)
    if len(points) < 3:
        raise ValueError(f"{name} needs at least 3 (lat, lon) vertices, got {len(points)}")
    for lat, lon in points:
        if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
            raise ValueError(f"{name}: lat must be in [-90, 90], got {lat}")
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(f"{name}: lon must be in [-180, 180], got {lon}")
    return points


@dataclass(frozen=True)
class KeepOut:
    """A named no-fly volume: a polygon, vertices as ``(lat, lon)`` degrees (e.g. a building
    footprint), from the ground up to ``ceiling_amsl_m`` (``None``: every altitude)."""

    name: str
    polygon: tuple[LatLon, ...]
    ceiling_amsl_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "polygon", _check_ring(f"keep-out {self.name!r}", self.polygon))
        c = self.ceiling_amsl_m
        if c is not None and not math.isfinite(c):
            raise ValueError(f"keep-out {self.name!r}: ceiling_amsl_m must be finite, got {c}")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety gate.

    Parameters
    ----------
    geofence
        The allowed area, vertices as ``(lat, lon)`` degrees, at least 3, not self-intersecting.
    ground_amsl_m
        AMSL altitude of the site's ground reference; the altitude limits are above it.
    min_alt_m, max_alt_m
        Allowed band of target altitude above ``ground_amsl_m``, ``min_alt_m < max_alt_m``.
    min_separation_m
        Minimum horizontal distance between two vehicles' targets (>= 0; 0 disables the rule).
    keep_outs
        No-fly polygons inside the geofence.
    vertical_separation_m
        If given (> 0), targets at least this far apart in altitude are separated whatever
        their horizontal distance; ``None`` (the default): horizontal distance only.
    """

    geofence: tuple[LatLon, ...]
    ground_amsl_m: float
    min_alt_m: float
    max_alt_m: float
    min_separation_m: float
    keep_outs: tuple[KeepOut, ...] = field(default_factory=tuple)
    vertical_separation_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "geofence", _check_ring("geofence", self.geofence))
        object.__setattr__(self, "keep_outs", tuple(self.keep_outs))
        for name in ("ground_amsl_m", "min_alt_m", "max_alt_m", "min_separation_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if not self.min_alt_m < self.max_alt_m:
            raise ValueError(
                f"min_alt_m must be below max_alt_m, got {self.min_alt_m} >= {self.max_alt_m}"
            )
        if self.min_separation_m < 0:
            raise ValueError(f"min_separation_m must be >= 0, got {self.min_separation_m}")
        v = self.vertical_separation_m
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"vertical_separation_m must be finite and > 0 or None, got {v}")
        names = [k.name for k in self.keep_outs]
        if len(set(names)) != len(names):
            raise ValueError(f"keep-out names must be unique, got {names}")


class SafetyGate:
    """The checks of a :class:`SafetyConfig`, with the polygons projected once.

    Raises
    ------
    ValueError
        If the geofence or a keep-out polygon is not a valid simple polygon.
    """

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        lats = [lat for lat, _ in config.geofence]
        lons = [lon for _, lon in config.geofence]
        self._frame: LocalFrame = local_frame(
            (min(lats) + max(lats)) / 2.0, (min(lons) + max(lons)) / 2.0
        )
        self._geofence = self._polygon("geofence", config.geofence)
        self._keep_outs = [
            self._polygon(f"keep-out {k.name!r}", k.polygon) for k in config.keep_outs
        ]
        for geometry in (self._geofence, *self._keep_outs):
            shapely.prepare(geometry)
        # a city has thousands of footprints: only those near a target are tested
        self._keep_out_index = shapely.STRtree(self._keep_outs)

    def _polygon(self, name: str, ring: Sequence[LatLon]) -> Polygon:
        polygon = Polygon([self._frame.to_local(lat, lon) for lat, lon in ring])
        if not polygon.is_valid or polygon.area <= 0.0:
            raise ValueError(f"{name} is not a valid polygon: {shapely.is_valid_reason(polygon)}")
        return polygon

    def local_xy(self, position: GeoPosition) -> tuple[float, float]:
        """``(east_m, north_m)`` of a position in the gate's local frame."""
        return self._frame.to_local(position.lat, position.lon)

    def check(self, vehicle_id: str, target: GotoTarget | GeoPosition) -> SafetyViolation | None:
        """The first static rule (geofence, keep-out, altitude) the target breaks, or ``None``."""
        position = target.position if isinstance(target, GotoTarget) else target
        point = Point(self.local_xy(position))
        if not self._geofence.covers(point):
            outside = self._geofence.exterior.distance(point)
            return SafetyViolation(
                vehicle_id,
                SafetyRule.GEOFENCE,
                f"target ({position.lat:.6f}, {position.lon:.6f}) is {outside:.1f} m outside "
                "the geofence",
            )
        for k in sorted(self._keep_out_index.query(point, predicate="intersects").tolist()):
            keep_out = self.config.keep_outs[k]
            ceiling = keep_out.ceiling_amsl_m
            if ceiling is not None and position.alt_amsl_m > ceiling:
                continue
            depth = self._keep_outs[k].exterior.distance(point)
            above = "" if ceiling is None else f" below its ceiling {ceiling:.1f} m AMSL"
            return SafetyViolation(
                vehicle_id,
                SafetyRule.KEEP_OUT,
                f"target ({position.lat:.6f}, {position.lon:.6f}) is {depth:.1f} m inside "
                f"keep-out {keep_out.name!r}{above}",
            )
        return self.check_altitude(vehicle_id, position.alt_amsl_m)

    def check_altitude(self, vehicle_id: str, alt_amsl_m: float) -> SafetyViolation | None:
        """The altitude rule alone (for takeoff altitudes), or ``None`` if inside the band."""
        cfg = self.config
        above_ground = relative_from_amsl(alt_amsl_m, cfg.ground_amsl_m)
        if above_ground < cfg.min_alt_m:
            return SafetyViolation(
                vehicle_id,
                SafetyRule.MIN_ALTITUDE,
                f"target {above_ground:.1f} m above ground ({alt_amsl_m:.1f} m AMSL) is "
                f"{cfg.min_alt_m - above_ground:.1f} m below the minimum of {cfg.min_alt_m:.1f} m",
            )
        if above_ground > cfg.max_alt_m:
            return SafetyViolation(
                vehicle_id,
                SafetyRule.MAX_ALTITUDE,
                f"target {above_ground:.1f} m above ground ({alt_amsl_m:.1f} m AMSL) is "
                f"{above_ground - cfg.max_alt_m:.1f} m above the maximum of {cfg.max_alt_m:.1f} m",
            )
        return None

    def check_batch(
        self,
        targets: Mapping[str, GotoTarget],
        current_targets: Mapping[str, GeoPosition | Sequence[GeoPosition]] | None = None,
    ) -> dict[str, SafetyViolation]:
        """Check a batch of gotos; return the refused ones (vehicles absent were accepted).

        Parameters
        ----------
        targets
            The batch, vehicle id -> new target, in priority order.
        current_targets
            Where every vehicle of the fleet is going or holding now (batch members included):
            a vehicle not in the batch keeps its current target, and so does a batch member
            whose new target is refused. A vehicle may claim several positions when it is
            unknown which one it is going to (a goto whose acknowledgement never came).

        Notes
        -----
        Separation is resolved greedily in batch order: a target conflicting only with a target
        earlier in the batch is the one refused, so the earlier vehicle keeps its slot. Refusing a
        vehicle leaves it at its current target, which can in turn conflict with a later-checked
        target; the check repeats until no new refusal appears (at most ``len(targets)`` rounds).
        """
        current: dict[str, tuple[GeoPosition, ...]] = {
            vid: (claim,) if isinstance(claim, GeoPosition) else tuple(claim)
            for vid, claim in (current_targets or {}).items()
        }
        refused: dict[str, SafetyViolation] = {}
        for vehicle_id, target in targets.items():
            violation = self.check(vehicle_id, target)
            if violation is not None:
                refused[vehicle_id] = violation
        if self.config.min_separation_m <= 0.0:
            return refused

        xy_cache: dict[GeoPosition, tuple[float, float]] = {}

        def xy(position: GeoPosition) -> tuple[float, float]:
            if position not in xy_cache:
                xy_cache[position] = self.local_xy(position)
            return xy_cache[position]

        changed = True
        while changed:
            changed = False
            fixed = {
                vid: pos for vid, pos in current.items() if vid not in targets or vid in refused
            }
            accepted: list[tuple[str, GeoPosition]] = []
            for vehicle_id, target in targets.items():
                if vehicle_id in refused:
                    continue
                violation = self._separation(vehicle_id, target.position, fixed, accepted, xy)
                if violation is not None:
                    refused[vehicle_id] = violation
                    changed = True
                    break
                accepted.append((vehicle_id, target.position))
        return refused

    def _separation(
        self,
        vehicle_id: str,
        position: GeoPosition,
        fixed: Mapping[str, tuple[GeoPosition, ...]],
        accepted: Sequence[tuple[str, GeoPosition]],
        xy: _XY,
    ) -> SafetyViolation | None:
        min_sep = self.config.min_separation_m
        vertical = self.config.vertical_separation_m
        east, north = xy(position)
        closest: tuple[float, str, str] | None = None
        others = [
            (vid, pos, "current target" if len(claims) == 1 else "possible current target")
            for vid, claims in fixed.items()
            for pos in claims
        ]
        others += [(vid, pos, "target in this batch") for vid, pos in accepted]
        for other_id, other, what in others:
            if other_id == vehicle_id:
                continue
            # on another altitude layer (to float precision: layers exactly that far apart)
            if (
                vertical is not None
                and abs(position.alt_amsl_m - other.alt_amsl_m) >= vertical - 1e-6
            ):
                continue
            o_east, o_north = xy(other)
            dist = math.hypot(east - o_east, north - o_north)
            if dist < min_sep and (closest is None or dist < closest[0]):
                closest = (dist, other_id, what)
        if closest is None:
            return None
        dist, other_id, what = closest
        return SafetyViolation(
            vehicle_id,
            SafetyRule.SEPARATION,
            f"target is {dist:.1f} m (horizontal) from {other_id}'s {what}, "
            f"{min_sep - dist:.1f} m short of the minimum separation of {min_sep:.1f} m",
            other=other_id,
        )
