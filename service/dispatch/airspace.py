"""Airspace reservations: the 3-D segment each vehicle may occupy, and what keeps clear of them.

Every motion of a vehicle -- a climb, a leg, a descent, a hop, the takeoff -- is a segment in
one local frame (metres east, north, AMSL). A pilot reserves the part of its motion that is at
least the minimum separation from every other vehicle's reservation (the part still ahead of
it) and live position (:meth:`Airspace.conflict`, :meth:`Airspace.clear_fraction`); the rest
waits until it clears. Pure geometry: no asyncio, no vehicles. The whole scheme is in
``docs/dispatch.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet.altitude import local_frame
from fleet.types import GeoPosition

__all__ = ["PREFIX_BISECTIONS", "XYZ", "Airspace", "Conflict", "Reservation"]

XYZ = tuple[float, float, float]

#: Bisection steps finding the clear part of a segment (1/1024 of it: a few cm).
PREFIX_BISECTIONS = 10
#: Rounding slack of the airspace check: two layers exactly one separation apart are clear.
SEPARATION_EPS_M = 1e-3


def _closest_segment_distance(p1: XYZ, q1: XYZ, p2: XYZ, q2: XYZ) -> float:
    """Least 3-D distance between segments ``p1 q1`` and ``p2 q2`` (points allowed)."""
    d1 = [q1[i] - p1[i] for i in range(3)]
    d2 = [q2[i] - p2[i] for i in range(3)]
    r = [p1[i] - p2[i] for i in range(3)]
    a = sum(v * v for v in d1)
    e = sum(v * v for v in d2)
    f = sum(d2[i] * r[i] for i in range(3))
    eps = 1e-12
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, min(1.0, max(0.0, f / e))
    else:
        c = sum(d1[i] * r[i] for i in range(3))
        if e <= eps:
            s, t = min(1.0, max(0.0, -c / a)), 0.0
        else:
            b = sum(d1[i] * d2[i] for i in range(3))
            denom = a * e - b * b
            s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(1.0, max(0.0, -c / a)), 0.0
            elif t > 1.0:
                s, t = min(1.0, max(0.0, (b - c) / a)), 1.0
    c1 = [p1[i] + d1[i] * s for i in range(3)]
    c2 = [p2[i] + d2[i] * t for i in range(3)]
    return math.dist(c1, c2)


def _approach(start: XYZ, end: XYZ, p: XYZ, q: XYZ, min_separation_m: float) -> float | None:
    """How close segment ``start -> end`` comes to segment ``p q`` if that breaks the
    separation, else ``None``. Closer than the separation already at ``start`` is allowed when
    the segment gets no closer (the distance along it is convex: least at ``start``)."""
    dist = _closest_segment_distance(start, end, p, q)
    if dist >= min_separation_m - SEPARATION_EPS_M:
        return None
    if dist >= _closest_segment_distance(start, start, p, q) - SEPARATION_EPS_M:
        return None
    return dist


def _remaining_start(res: Reservation, position: XYZ | None) -> XYZ:
    """Where the rest of ``res`` starts for a vehicle at ``position``: the point of the
    segment nearest to it (the segment's start without a position)."""
    if position is None or res.start == res.end:
        return res.start
    d = [res.end[i] - res.start[i] for i in range(3)]
    length2 = sum(v * v for v in d)
    s = sum((position[i] - res.start[i]) * d[i] for i in range(3)) / length2
    s = min(1.0, max(0.0, s))
    return (res.start[0] + d[0] * s, res.start[1] + d[1] * s, res.start[2] + d[2] * s)


@dataclass(frozen=True)
class Conflict:
    """Why a motion is not clear: it comes ``distance_m`` from ``vehicle_id``'s ``what`` (its
    reservation's kind, or ``position``)."""

    vehicle_id: str
    what: str
    distance_m: float

    def __str__(self) -> str:
        return f"{self.distance_m:.1f} m from {self.vehicle_id}'s {self.what}"


@dataclass(frozen=True)
class Reservation:
    """The airspace one vehicle may occupy: segment ``start -> end`` (equal: a point)."""

    vehicle_id: str
    start: XYZ
    end: XYZ
    what: str
    #: how far the vehicle may stray from the segment (a corner it cuts): others keep the
    #: separation plus this
    margin_m: float = 0.0


class Airspace:
    """Reservations of the vehicles, in one local frame (metres east, north, AMSL)."""

    def __init__(self) -> None:
        self._reservations: dict[str, Reservation] = {}
        self._frame_origin: tuple[float, float] | None = None

    def xyz(self, position: GeoPosition) -> XYZ:
        if self._frame_origin is None:
            self._frame_origin = (position.lat, position.lon)
        east, north = local_frame(*self._frame_origin).to_local(position.lat, position.lon)
        return (east, north, position.alt_amsl_m)

    def reservation(self, vehicle_id: str) -> Reservation | None:
        return self._reservations.get(vehicle_id)

    def longest_m(self) -> float:
        """The length of the longest reservation (0 with none): how far the vehicle that
        holds it may still fly before the airspace it blocks is free."""
        return max((math.dist(r.start, r.end) for r in self._reservations.values()), default=0.0)

    def reserve(
        self, vehicle_id: str, start: XYZ, end: XYZ, what: str, margin_m: float = 0.0
    ) -> None:
        self._reservations[vehicle_id] = Reservation(vehicle_id, start, end, what, margin_m)

    def release(self, vehicle_id: str) -> None:
        self._reservations.pop(vehicle_id, None)

    def restore(self, vehicle_id: str, reservation: Reservation | None) -> None:
        """Put back what :meth:`reservation` answered before a goto that did not go out."""
        if reservation is None:
            self.release(vehicle_id)
        else:
            self._reservations[vehicle_id] = reservation

    def conflict(
        self,
        vehicle_id: str,
        start: XYZ,
        end: XYZ,
        min_separation_m: float,
        live: dict[str, XYZ],
    ) -> Conflict | None:
        """Why segment ``start -> end`` of ``vehicle_id`` is not clear, or ``None``.

        ``live`` holds the positions of the other airborne vehicles; a vehicle with a
        reservation is checked against both its reservation and its live position. Of a
        reservation being flown only what lies ahead of the vehicle counts: it flies towards
        the segment's end and does not come back, so the airspace behind it is free again.

        A vehicle that is already closer than the separation to another (two targets exactly
        one separation apart, held within the position tolerance) may still move if the move
        takes it no closer: otherwise each would wait for the other to leave, for ever.
        """
        for other, res in self._reservations.items():
            if other == vehicle_id:
                continue
            ahead = _remaining_start(res, live.get(other))
            dist = _approach(start, end, ahead, res.end, min_separation_m + res.margin_m)
            if dist is not None:
                return Conflict(other, res.what, dist)
        for other, pos in live.items():
            if other == vehicle_id:
                continue
            dist = _approach(start, end, pos, pos, min_separation_m)
            if dist is not None:
                return Conflict(other, "position", dist)
        return None

    def clear_fraction(
        self,
        vehicle_id: str,
        start: XYZ,
        end: XYZ,
        min_separation_m: float,
        live: dict[str, XYZ],
    ) -> float:
        """The largest ``f`` in [0, 1] (to ``2**-PREFIX_BISECTIONS``) for which the segment
        from ``start`` a fraction ``f`` towards ``end`` is clear (:meth:`conflict`; 0: not
        even a step). A longer part is never clearer than a shorter one (the distance from a
        point moving on a line to a segment is convex), so a bisection finds it."""
        if self.conflict(vehicle_id, start, end, min_separation_m, live) is None:
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(PREFIX_BISECTIONS):
            mid = (lo + hi) / 2.0
            point = (
                start[0] + (end[0] - start[0]) * mid,
                start[1] + (end[1] - start[1]) * mid,
                start[2] + (end[2] - start[2]) * mid,
            )
            if self.conflict(vehicle_id, start, point, min_separation_m, live) is None:
                lo = mid
            else:
                hi = mid
        return lo
