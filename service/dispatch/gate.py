"""A mission's safety gate, and the footprint check of a shortcut leg.

Every goto and takeoff passes the fleet's safety gate, configured per mission
(:func:`mission_gate`): geofence = the mission's geofence, keep-outs = the building
footprints, altitude band ``[min_alt_m, max_alt_m]`` above the mission's ground, minimum
separation = the mission's. :class:`Footprints` tells a pilot re-planned mid-leg whether the
straight leg to the new path cuts a footprint (see ``docs/dispatch.md``).
"""

from __future__ import annotations

from collections.abc import Sequence

import shapely
from shapely.geometry import LineString, Polygon

from fleet.altitude import local_frame
from fleet.safety import KeepOut, SafetyConfig, SafetyGate
from fleet.types import GeoPosition
from service.dispatch.config import DispatchConfig
from service.schemas import MissionPublic

__all__ = ["Footprints", "mission_gate", "vehicle_fence"]


def mission_gate(
    mission: MissionPublic,
    config: DispatchConfig,
    extra_points: Sequence[GeoPosition] = (),
) -> SafetyGate:
    """The safety gate of a mission (module docstring); ``extra_points`` (plan, vehicles)
    widen the default fence when the mission has no geofence."""
    ground = mission.origin.ground_alt_amsl_m
    keep_outs: list[KeepOut] = []
    for i, (feature, height) in enumerate(
        zip(mission.buildings.features, mission.building_heights(), strict=True)
    ):
        polygons = feature.polygons()
        # a building of known height is a volume: overflown a clearance above its roof
        ceiling = None if height is None else ground + height + mission.clearance_m
        for k, rings in enumerate(polygons):
            name = f"building {i}" if len(polygons) == 1 else f"building {i}.{k}"
            keep_outs.append(KeepOut(name, tuple((p[1], p[0]) for p in rings[0]), ceiling))
    if mission.geofence is not None:
        fence = tuple((p[1], p[0]) for p in mission.geofence.coordinates[0])
    else:
        frame = local_frame(mission.origin.lat, mission.origin.lon)
        xs: list[float] = [0.0]
        ys: list[float] = [0.0]
        for keep_out in keep_outs:
            for lat, lon in keep_out.polygon:
                east, north = frame.to_local(lat, lon)
                xs.append(east)
                ys.append(north)
        for point in extra_points:
            east, north = frame.to_local(point.lat, point.lon)
            xs.append(east)
            ys.append(north)
        m = config.fence_margin_m
        corners = [
            (min(xs) - m, min(ys) - m),
            (max(xs) + m, min(ys) - m),
            (max(xs) + m, max(ys) + m),
            (min(xs) - m, max(ys) + m),
        ]
        fence = tuple(frame.to_geo(e, n) for e, n in corners)
    return SafetyGate(
        SafetyConfig(
            geofence=fence,
            ground_amsl_m=mission.origin.ground_alt_amsl_m,
            min_alt_m=config.min_alt_m,
            max_alt_m=config.max_alt_m,
            min_separation_m=mission.min_separation_m,
            keep_outs=tuple(keep_outs),
            # transit layers are min_separation_m apart and every move is reserved in 3-D
            # (Airspace), so a target on another layer is not a conflict
            vertical_separation_m=mission.min_separation_m if mission.min_separation_m else None,
        )
    )


def vehicle_fence(
    fence: Sequence[tuple[float, float]], margin_m: float
) -> list[tuple[float, float]]:
    """The fence uploaded to each vehicle, a second line behind the gate: the gate's
    ``(lat, lon)`` ring grown by ``margin_m`` (mitred, so a square stays a square), so that
    tracking errors near the gate's edge do not trip the autopilot's fence failsafe."""
    lat0, lon0 = fence[0]
    frame = local_frame(lat0, lon0)
    grown = Polygon([frame.to_local(lat, lon) for lat, lon in fence]).buffer(
        margin_m, join_style="mitre"
    )
    ring = list(grown.exterior.coords)[:-1]
    return [frame.to_geo(x, y) for x, y in ring]


class Footprints:
    """The footprints a vehicle at the guard altitude does not clear (the flight planner's
    obstacles: taller than that altitude less the clearance, or of unknown height), grown by
    half the clearance, to test a shortcut leg."""

    def __init__(self, mission: MissionPublic) -> None:
        self._frame = local_frame(mission.origin.lat, mission.origin.lon)
        lowest = mission.camera.altitude_m - mission.clearance_m
        polygons = [
            Polygon([self._frame.to_local(p[1], p[0]) for p in rings[0]])
            for f, h in zip(mission.buildings.features, mission.building_heights(), strict=True)
            if h is None or h > lowest
            for rings in f.polygons()
        ]
        grown = shapely.union_all(polygons).buffer(mission.clearance_m / 2.0) if polygons else None
        if grown is not None:
            shapely.prepare(grown)
        self._grown = grown

    def corner_is_clear(self, p: GeoPosition, c: GeoPosition, w: GeoPosition) -> bool:
        """Whether the triangle ``p c w`` keeps half the clearance from every footprint: a
        vehicle at ``p`` on its way to corner ``c``, sent on to ``w``, turns inside it."""
        if self._grown is None:
            return True
        ring = [self._frame.to_local(x.lat, x.lon) for x in (p, c, w)]
        triangle = Polygon(ring)
        if triangle.area < 1e-6:  # collinear: the legs themselves
            return not bool(self._grown.intersects(LineString(ring)))
        return not bool(self._grown.intersects(triangle))

    def leg_is_clear(self, a: GeoPosition, b: GeoPosition) -> bool:
        if self._grown is None:
            return True
        line = LineString([self._frame.to_local(a.lat, a.lon), self._frame.to_local(b.lat, b.lon)])
        return not bool(self._grown.intersects(line))
