"""Planning ahead of the parade: which stretch of route a mission's next plan is for.

The model
---------
The parade's progress comes from its route updates: each one's ``properties.timestamp`` (the
parade clock, when the route was observed) and its polyline (tail to head) feed a
:class:`planner.prediction.ParadeTrack` (along the mission's ``planned_route`` when there is
one, else straight on from the head). The service maps its own clock onto the parade's with
the updates it received: ``parade_now = t_last + rate x (wall_now - wall_last)``, ``rate`` the
slope of the updates' timestamps over their arrival times (1 in real life; a simulation run
faster than life is followed), taken as exactly 1 within 20 %, as 1 when the arrivals span
under 2 s (a backlog posted at once), and at most 20.

A plan made at parade time ``T`` serves until the vehicles of the next one are on station: it
maximises the least coverage over the **union of the instances from T to T + lead + hold**
(from the tail now to the head then): ``lead`` is the vehicles' flight time to their guards
(the mission's ``anticipation.lead_s``, or the median flight time of the previous plan,
``DEFAULT_LEAD_S`` before the first), ``hold`` how long it must serve once they are there
(``hold_s``). Between updates the service re-plans every ``replan_s`` of parade time
(trigger ``predicted``) from the prediction, so the guards move ahead of the head in small
steps instead of jumping at each update. The plan says which stretch it is for
(``properties.planned_for``: parade times from/until, the mode, the lead, the speed).

Falls back to the route as posted (today's reactive plan): ``mode: reactive``, an update
without a timestamp, the first update, a parade standing still, or a predicted stretch the
planner refuses (through a building, say). ``ParadeTrack`` documents its own limits (without a
planned route it cannot know a turn ahead of the head).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.kinematics import travel_time_s
from planner.prediction import ParadeTrack
from service.anticipation_options import AnticipationOptions

FloatArray = npt.NDArray[np.float64]

#: Seconds assumed for the vehicles' flight to their guards before any plan measured it.
DEFAULT_LEAD_S = 10.0
#: Unless the mission fixes ``lead_s``, the horizon looks at least this far ahead before its
#: ``hold_s`` (parade seconds): a horizon that ends before a move's arrival cannot value the
#: move, and the flight times measured are those of the drones that moved.
MIN_LOOKAHEAD_S = 30.0
#: Parade seconds between the instances of a horizon (at most: the horizon is cut evenly).
INSTANCE_STEP_S = 5.0
#: Cruise speed assumed for a vehicle whose speeds the fleet does not know, m/s.
FALLBACK_SPEED_M_S = 5.0
#: Arrival pairs kept for the clock's rate.
CLOCK_SAMPLES = 6
#: A fitted rate within this of 1 is taken as 1 (arrival jitter).
RATE_SNAP = 0.2
#: Wall seconds the arrivals must span before a rate other than 1 is fitted, and the
#: largest rate believed (a backlog of updates posted at once is not a fast parade).
MIN_RATE_SPAN_S = 2.0
MAX_RATE = 20.0


@dataclass(frozen=True)
class Target:
    """The stretch of route a plan is for, in ENU, and when (parade seconds)."""

    route: FloatArray  # (p, 2)
    from_t: float | None
    until_t: float | None
    mode: str  # "ahead" or "reactive"
    lead_s: float | None
    speed_m_s: float | None
    #: the instances inside ``route`` (ahead only): parade seconds after ``from_t``, and
    #: the stretch (metres along ``route`` from its start) the parade occupies then
    offsets_s: tuple[float, ...] = ()
    spans_m: tuple[tuple[float, float], ...] = ()

    @classmethod
    def reactive(cls, posted: FloatArray, at: float | None = None) -> Target:
        """The route as posted (observed at parade time ``at``, when known)."""
        return cls(posted, at, None, "reactive", None, None)

    def on_station_at(self, arrival_s: FloatArray | None) -> list[str | None] | None:
        """Per guard, when its vehicle is on station (ISO, parade clock) for a plan that
        counted arrivals ``arrival_s`` (parade seconds from ``from_t``), else None."""
        if arrival_s is None or self.from_t is None:
            return None
        return [_iso(self.from_t + float(a)) for a in arrival_s]

    def public(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "from": _iso(self.from_t),
            "until": _iso(self.until_t),
            "lead_s": None if self.lead_s is None else round(self.lead_s, 3),
            "speed_m_s": None if self.speed_m_s is None else round(self.speed_m_s, 3),
        }


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, UTC).isoformat()


@dataclass(frozen=True)
class Anticipation:
    """One mission's view of its parade (immutable: :meth:`observe` returns a new one, so a
    route update whose plan is not stored leaves it as it was)."""

    options: AnticipationOptions
    track: ParadeTrack
    arrivals: tuple[tuple[float, float], ...] = ()  # (wall s, parade s) of the updates
    lead_s: float = DEFAULT_LEAD_S
    last_plan_wall_s: float | None = None

    @classmethod
    def start(cls, options: AnticipationOptions, planned_route: FloatArray | None) -> Anticipation:
        route = None if planned_route is None or len(planned_route) < 2 else planned_route
        lead = options.lead_s if options.lead_s is not None else DEFAULT_LEAD_S
        return cls(options=options, track=ParadeTrack(route), lead_s=lead)

    def observe(
        self, timestamp: datetime | None, route_enu: FloatArray, wall_s: float
    ) -> Anticipation:
        """The view after a route update observed at ``timestamp`` and received at ``wall_s``
        (epoch seconds); a timestamp that does not increase starts the track again."""
        t = None if timestamp is None else timestamp.timestamp()
        try:
            track = self.track.observe(t, route_enu)
        except PlannerInputError:
            track = ParadeTrack(self.track.route, self.track.options).observe(t, route_enu)
        arrivals = () if t is None else (*self.arrivals, (wall_s, t))[-CLOCK_SAMPLES:]
        return replace(self, track=track, arrivals=arrivals)

    @property
    def rate(self) -> float:
        """Parade seconds per wall second."""
        if len(self.arrivals) < 2:
            return 1.0
        walls = np.array([a[0] for a in self.arrivals])
        times = np.array([a[1] for a in self.arrivals])
        if walls[-1] - walls[0] < MIN_RATE_SPAN_S:
            return 1.0  # a backlog posted at once says nothing of the clock
        slope = float(np.polyfit(walls, times, 1)[0])
        if not np.isfinite(slope) or slope <= 0:
            return 1.0
        if abs(slope - 1.0) <= RATE_SNAP:
            return 1.0
        return min(max(slope, 1.0 / MAX_RATE), MAX_RATE)

    def parade_now(self, wall_s: float) -> float | None:
        """The parade clock at ``wall_s`` (None without timed updates)."""
        if not self.arrivals:
            return None
        wall, t = self.arrivals[-1]
        return t + self.rate * max(0.0, wall_s - wall)

    def now_route(self, wall_s: float) -> FloatArray | None:
        """Where the parade is at ``wall_s``: the track's instance at the parade clock then
        (:meth:`planner.prediction.ParadeTrack.predict`: along the planned route or straight
        on, the latest route as observed when the track cannot predict or the parade stands
        still), whatever the planning mode; None without timed updates."""
        now = self.parade_now(wall_s)
        if now is None:
            return None
        try:
            return np.asarray(self.track.predict(now), dtype=np.float64)
        except PlannerInputError:
            return None

    @property
    def predictive(self) -> bool:
        return (
            self.options.mode == "ahead"
            and self.track.predictive
            and not self.track.stopped
            and bool(self.arrivals)
        )

    def target(self, posted: FloatArray, wall_s: float) -> Target:
        """What to plan at ``wall_s``: the union ahead, or ``posted`` as it is."""
        now = self.parade_now(wall_s)
        if not self.predictive or now is None:
            return Target.reactive(posted, self.track.latest_time if self.arrivals else None)
        lead = self.lead_s if self.options.lead_s is not None else max(self.lead_s, MIN_LOOKAHEAD_S)
        until = now + lead + self.options.hold_s
        union = np.asarray(self.track.union(now, until), dtype=np.float64)
        steps = max(1, math.ceil((until - now) / INSTANCE_STEP_S))
        offsets = tuple(float(o) for o in np.linspace(0.0, until - now, steps + 1))
        origin = self.track.ends_m(now)[0]
        spans = tuple(
            (tail - origin, head - origin)
            for tail, head in (self.track.ends_m(now + o) for o in offsets)
        )
        return Target(union, now, until, "ahead", lead, self.track.speed_m_s, offsets, spans)

    def planned(self, wall_s: float, flight_times_s: Sequence[float]) -> Anticipation:
        """The view after a plan was made at ``wall_s`` whose vehicles fly ``flight_times_s``
        (wall seconds) to their guards: the next lead, when ``lead_s`` is not fixed."""
        lead = self.lead_s
        moving = [t for t in flight_times_s if t > 0]
        if self.options.lead_s is None and moving:
            lead = float(statistics.median(moving)) * self.rate
        return replace(self, lead_s=lead, last_plan_wall_s=wall_s)

    def replan_due(self, wall_s: float) -> bool:
        """Whether a predicted re-plan is due at ``wall_s`` (``replan_s`` parade seconds since
        the last plan)."""
        if not self.predictive or self.options.replan_s <= 0 or self.last_plan_wall_s is None:
            return False
        return (wall_s - self.last_plan_wall_s) * self.rate >= self.options.replan_s


def flight_times_s(
    vehicles: Sequence[str],
    flight_m: FloatArray,
    speeds: Mapping[str, tuple[float, float]],
) -> list[float]:
    """Each planned vehicle's flight time to its guard, wall seconds: its path length at its
    own cruise speed and acceleration (:func:`planner.kinematics.travel_time_s`), or at
    :data:`FALLBACK_SPEED_M_S` when the fleet does not know them."""
    out: list[float] = []
    for vehicle, distance in zip(vehicles, np.asarray(flight_m, dtype=np.float64), strict=True):
        speed, accel = speeds.get(vehicle, (FALLBACK_SPEED_M_S, math.inf))
        out.append(float(travel_time_s(distance, speed, accel)))
    return out
