"""What MAVSDK's telemetry getters hold, as the fleet's own values.

:meth:`fleet.mavsdk_adapter.MavsdkVehicle.telemetry` reads MAVSDK's cached values on demand
(:func:`cached_values`, about 2 us each: subscribing to every stream instead costs ~700
Python callbacks a second at 24 vehicles) and converts them here: NaN and ArduPilot's
lat = lon = 0 before its EKF origin are "unknown", not values.
"""

from __future__ import annotations

import math
from typing import Any

from mavsdk.plugins.telemetry import FixType

from fleet.types import GeoPosition, GpsFix

__all__ = ["cached_values", "distance_m", "finite_or_none", "geo_position", "gps_fix"]

FIX_TYPES = {
    FixType.FIX_2D: GpsFix.FIX_2D,
    FixType.FIX_3D: GpsFix.FIX_3D,
    FixType.FIX_DGPS: GpsFix.DGPS,
    FixType.RTK_FLOAT: GpsFix.RTK,
    FixType.RTK_FIXED: GpsFix.RTK,
}


def cached_values(tel: Any | None) -> dict[str, Any]:
    """MAVSDK's latest telemetry values of the plugin ``tel`` (its getters return the cached
    value at once); none for a plugin not there or destroyed under the call."""
    if tel is None:
        return {}
    getters = {
        "position": tel.position,
        "home": tel.home,
        "armed": tel.armed,
        "in_air": tel.in_air,
        "velocity": tel.velocity_ned,
        "heading": tel.heading,
        "gps": tel.gps_info,
        "battery": tel.battery,
    }
    values: dict[str, Any] = {}
    for key, getter in getters.items():
        try:
            values[key] = getter()
        except Exception:  # plugin destroyed under us (close() racing): no value
            values[key] = None
    return values


def gps_fix(gps: Any | None) -> GpsFix:
    """The fix of a MAVSDK ``GpsInfo`` (none without one)."""
    return GpsFix.NONE if gps is None else FIX_TYPES.get(gps.fix_type, GpsFix.NONE)


def distance_m(a: GeoPosition, b: GeoPosition) -> float:
    """3-D distance, local flat-earth approximation (metres; fine below ~10 km)."""
    north = math.radians(b.lat - a.lat) * 6_371_008.8
    east = math.radians(b.lon - a.lon) * 6_371_008.8 * math.cos(math.radians((a.lat + b.lat) / 2))
    return math.sqrt(north * north + east * east + (b.alt_amsl_m - a.alt_amsl_m) ** 2)


def finite_or_none(value: float) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def geo_position(value: Any) -> GeoPosition | None:
    """A GeoPosition from a MAVSDK position or home (AMSL), ``None`` if unknown.

    ArduPilot reports lat = lon = 0 until its EKF has an origin: that is "unknown", not the
    Gulf of Guinea.
    """
    if value is None:
        return None
    lat, lon, alt = value.latitude_deg, value.longitude_deg, value.absolute_altitude_m
    if not all(math.isfinite(x) for x in (lat, lon, alt)) or (lat == 0.0 and lon == 0.0):
        return None
    try:
        return GeoPosition(lat, lon, alt)
    except ValueError:
        return None
