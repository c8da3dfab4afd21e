"""The geometry of a vehicle's legs in latitude and longitude: distances, points along a
leg, a corner's depth and turn, the hop away from another vehicle, a leg's flight time.

Legs are short (a few hundred metres): a local plane is exact to well under a millimetre, and
the horizontal distance is geodesic (:func:`fleet.altitude.distance_m`) without building a
projection, so a pilot polling at 20 Hz computes them in microseconds.
"""

from __future__ import annotations

import math

from fleet.altitude import distance_m
from fleet.types import GeoPosition, Performance
from planner.kinematics import motion_time_s

__all__ = [
    "along",
    "corner_depth_m",
    "distance3_m",
    "flight_time_s",
    "horizontal_m",
    "step_away",
    "turn_cos",
]


def step_away(
    here: GeoPosition, there: GeoPosition, separation_m: float, margin_m: float
) -> GeoPosition | None:
    """Where a vehicle at ``here`` hops level, straight away from another at ``there``, to be
    ``separation_m + margin_m`` from it horizontally; ``None`` unless it is within the
    separation (beyond it a vertical move gets it out of the way; between the separation and
    the margin a hop of a metre or two would end within the arrival tolerance at once, and
    real SITL vehicles were given one every 25 ms), or when right above or below the other
    (no direction to tell)."""
    apart = horizontal_m(here, there)
    if apart >= separation_m or apart < 0.1:
        return None
    level = GeoPosition(there.lat, there.lon, here.alt_amsl_m)
    return along(level, here, (separation_m + margin_m) / apart)


def flight_time_s(perf: Performance, a: GeoPosition, b: GeoPosition) -> float:
    """A straight move ``a -> b`` at a vehicle's speeds and accelerations, seconds."""
    return motion_time_s(
        horizontal_m(a, b),
        b.alt_amsl_m - a.alt_amsl_m,
        cruise_m_s=perf.cruise_m_s,
        accel_m_s2=perf.accel_m_s2,
        climb_m_s=perf.climb_m_s,
        descent_m_s=perf.descent_m_s,
        accel_z_m_s2=perf.accel_z_m_s2,
    )


def turn_cos(a: GeoPosition, b: GeoPosition, c: GeoPosition) -> float:
    """Cosine of the heading change at ``b`` from ``a -> b`` to ``b -> c`` (1: straight on,
    0: a right angle, < 0: sharper), in a local plane."""
    k = math.cos(math.radians(b.lat))
    u = ((b.lon - a.lon) * k, b.lat - a.lat)
    v = ((c.lon - b.lon) * k, c.lat - b.lat)
    nu, nv = math.hypot(*u), math.hypot(*v)
    return (u[0] * v[0] + u[1] * v[1]) / (nu * nv) if nu * nv > 0 else 1.0


def corner_depth_m(entry: GeoPosition, corner: GeoPosition, after: GeoPosition) -> float:
    """How far the corner lies from the chord ``entry -> after``, metres: the most a vehicle
    turning inside the triangle strays from the straight line it reserves."""
    k = math.cos(math.radians(corner.lat))
    m = 111_320.0

    def xy(p: GeoPosition) -> tuple[float, float]:
        return ((p.lon - corner.lon) * k * m, (p.lat - corner.lat) * m)

    (x1, y1), (x2, y2) = xy(entry), xy(after)
    dx, dy = x2 - x1, y2 - y1
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, -(x1 * dx + y1 * dy) / length2))
    return math.hypot(x1 + t * dx, y1 + t * dy)


def along(a: GeoPosition, b: GeoPosition, f: float) -> GeoPosition:
    """The point a fraction ``f`` of the way from ``a`` to ``b`` (short legs: linear in
    lat/lon is exact to well under a millimetre)."""
    return GeoPosition(
        a.lat + (b.lat - a.lat) * f,
        a.lon + (b.lon - a.lon) * f,
        a.alt_amsl_m + (b.alt_amsl_m - a.alt_amsl_m) * f,
    )


def distance3_m(a: GeoPosition, b: GeoPosition) -> float:
    return math.hypot(horizontal_m(a, b), a.alt_amsl_m - b.alt_amsl_m)


def horizontal_m(a: GeoPosition, b: GeoPosition) -> float:
    """Geodesic horizontal distance, metres (a few microseconds; no projection built)."""
    return distance_m(a.lat, a.lon, b.lat, b.lon)
