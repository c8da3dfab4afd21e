r"""How many spares an event needs to keep ``S`` guards on station throughout (issue #14).

Model
-----
At ``t = 0`` the ``S`` guards are on station (they took off just before, with full
batteries) and the ``N`` spares are on the ground, charged; the event ends at ``T``. Every
vehicle has the same usable endurance ``E`` (take-off to the landing reserve), and a sortie is

.. math::

    t_\mathrm{takeoff} + t_\mathrm{out} + \underbrace{t_\mathrm{on}}_{\text{on station}}
    + t_\mathrm{back} + t_\mathrm{land} \le E,

so a fresh vehicle can stay :math:`t_\mathrm{on} = E - t_\mathrm{takeoff} - t_\mathrm{out} -
t_\mathrm{back} - t_\mathrm{land}`. Its relief must be on station ``o + m`` before it has to
leave (``o`` the handover overlap, ``m`` a margin), so a guard is relieved every
:math:`D = t_\mathrm{on} - o - m`; the tired vehicle leaves after the overlap, lands, and is
ready again ``t_swap`` later. From one arrival at a guard to its next possible arrival a
vehicle needs the *cycle* :math:`P = E + t_\mathrm{swap} - m`.

Counts
------
* **Steady state, staggered**: a relief somewhere every :math:`D / S`, each vehicle back
  ``P`` after its last arrival, so :math:`N + S \ge \lceil S P / D \rceil`.
* **Steady state, unstaggered**: all guards relieved together, in waves ``D`` apart, each
  vehicle back in the wave after ``P``: :math:`N = S (\lceil P / D \rceil - 1)`. All ``S``
  start full at once, so without early reliefs the fleet stays in waves; sending the first
  reliefs early (the *stagger*, :mod:`planner.relief`) costs a little battery once and saves
  up to ``S - 1`` spares for good. Both counts are reported.
* **Lower bound** for this event, any schedule (:func:`spares_lower_bound`): every guard
  needs :math:`k = 1 + \lceil (T - t_\mathrm{on}) / D \rceil` stays (``1`` if
  :math:`T \le t_\mathrm{on}`), so ``k - 1`` handovers of ``o`` each, all inside
  :math:`[0, T]`; the fleet's station time must reach :math:`S T + S (k - 1) o`. A vehicle
  with ``j`` stays in :math:`[0, T]`, each at most :math:`t_\mathrm{on}`, separated by at
  least :math:`G = t_\mathrm{back} + t_\mathrm{land} + t_\mathrm{swap} + t_\mathrm{takeoff}
  + t_\mathrm{out}`, is on station at most :math:`\max_j \min(j t_\mathrm{on},
  T - p - (j - 1) G)` of it, ``p = 0`` for a guard, :math:`t_\mathrm{takeoff} +
  t_\mathrm{out}` for a spare (it starts on the ground). The least ``N`` whose total
  reaches the need is the bound.
* **Exact check** (:func:`spares_required`): from the bound up, the event is simulated with
  :func:`planner.relief.plan_reliefs` (the schedule the service runs) for a few staggers
  (``0``, a quarter, a half, three quarters, all of :math:`D / S`); the first ``N`` with a
  stagger that holds every guard the whole event is the answer, and its plan, every sortie
  through the states ready / flying out / on station / flying home / swapping
  (:func:`vehicle_timeline`), is the proof. ``N`` equal to the bound is optimal; above it,
  optimal for this schedule. The plan with one spare fewer shows where coverage is lost.

Assumptions: every guard is the same flight away (a typical leg, timed by the caller: the
service times it as its live schedule does); as many vehicles swap at once as land; nothing
fails (a failure is the live schedule's business).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import PlannerInputError
from planner.relief import FleetState, ReliefPlan, ReliefTimes, VehicleStatus, plan_reliefs

__all__ = [
    "STAGGER_FRACTIONS",
    "SparesProblem",
    "SparesResult",
    "simulate_event",
    "spares_lower_bound",
    "spares_required",
    "vehicle_timeline",
]

#: Staggers tried, as fractions of the steady spacing ``D / S``.
STAGGER_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)
_EPS = 1e-9


@dataclass(frozen=True)
class SparesProblem:
    """An event to cover.

    Parameters
    ----------
    guards
        ``S >= 1``, guards to keep on station.
    event_s
        ``T > 0``, how long.
    endurance_s
        ``E``, a fresh battery's usable flight time: take-off to the landing reserve.
    swap_s
        Landed to ready again (battery swap or charge).
    out_s
        Home to station, flight only.
    back_s
        Station to home, flight only; ``None``: as ``out_s``.
    takeoff_s, landing_s
        Take-off to transit height; over home to landed.
    overlap_s, margin_s
        The handover and the relief's margin (:class:`planner.relief.ReliefTimes`).
    """

    guards: int
    event_s: float
    endurance_s: float
    swap_s: float
    out_s: float
    back_s: float | None = None
    takeoff_s: float = 30.0
    landing_s: float = 60.0
    overlap_s: float = 30.0
    margin_s: float = 30.0

    def __post_init__(self) -> None:
        if isinstance(self.guards, bool) or not isinstance(self.guards, int) or self.guards < 1:
            raise PlannerInputError("guards", f"must be an integer >= 1, got {self.guards!r}")
        for name in ("event_s", "endurance_s"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise PlannerInputError(name, f"must be finite and > 0, got {value}")
        names = ("swap_s", "out_s", "back_s", "takeoff_s", "landing_s", "overlap_s", "margin_s")
        for name in names:
            raw = getattr(self, name)
            if raw is not None and not (math.isfinite(float(raw)) and float(raw) >= 0):
                raise PlannerInputError(name, f"must be finite and >= 0, got {raw}")
        if self.relief_every_s <= 0:
            raise PlannerInputError(
                "endurance_s",
                f"leaves {self.station_s:.0f} s on station, not more than the overlap and "
                f"margin ({self.overlap_s + self.margin_s:.0f} s)",
            )
        if self.event_s > self.station_s and self.relief_every_s < self.takeoff_s + self.out_s:
            raise PlannerInputError(
                "endurance_s",
                f"the first reliefs are needed {self.relief_every_s:.0f} s in, before a spare "
                f"can take off and get there ({self.takeoff_s + self.out_s:.0f} s)",
            )

    @property
    def back(self) -> float:
        return self.out_s if self.back_s is None else float(self.back_s)

    @property
    def station_s(self) -> float:
        """:math:`t_\\mathrm{on}`, a fresh vehicle's time on station."""
        return self.endurance_s - self.takeoff_s - self.out_s - self.back - self.landing_s

    @property
    def relief_every_s(self) -> float:
        """``D``: a guard on a fresh battery is relieved this long after it arrived."""
        return self.station_s - self.overlap_s - self.margin_s

    @property
    def cycle_s(self) -> float:
        """``P``: from one arrival at a guard to the same vehicle's next possible one."""
        return self.endurance_s + self.swap_s - self.margin_s

    @property
    def turnaround_s(self) -> float:
        """``G``: from leaving a guard to being on station again, at the least."""
        return self.back + self.landing_s + self.swap_s + self.takeoff_s + self.out_s

    @property
    def stays_per_guard(self) -> int:
        """``k``: stays a guard needs over the event."""
        if self.event_s <= self.station_s:
            return 1
        return 1 + math.ceil((self.event_s - self.station_s) / self.relief_every_s - _EPS)

    @property
    def steady_staggered(self) -> int:
        """Spares in the steady state with staggered reliefs (module docstring)."""
        ratio = self.guards * self.cycle_s / self.relief_every_s
        return max(0, math.ceil(ratio - _EPS) - self.guards)

    @property
    def steady_unstaggered(self) -> int:
        """Spares in the steady state when all guards are relieved together."""
        return self.guards * (math.ceil(self.cycle_s / self.relief_every_s - _EPS) - 1)

    def times(self, stagger_s: float = 0.0) -> ReliefTimes:
        return ReliefTimes(
            takeoff_s=self.takeoff_s,
            landing_s=self.landing_s,
            swap_s=self.swap_s,
            overlap_s=self.overlap_s,
            margin_s=self.margin_s,
            stagger_s=stagger_s,
        )


def _station_capacity(problem: SparesProblem, pre_s: float) -> float:
    """Most station time one vehicle can give in ``[0, T]`` after ``pre_s`` to get there."""
    t_on, gap, horizon = problem.station_s, problem.turnaround_s, problem.event_s - pre_s
    best = 0.0
    for j in range(1, problem.stays_per_guard + 2):
        best = max(best, min(j * t_on, horizon - (j - 1) * gap))
    return best


def spares_lower_bound(problem: SparesProblem) -> int:
    """No schedule holds every guard the whole event with fewer spares (module docstring)."""
    s = problem.guards
    handovers = s * (problem.stays_per_guard - 1)
    need = s * problem.event_s + handovers * problem.overlap_s
    deficit = need - s * _station_capacity(problem, 0.0)
    if deficit <= _EPS:
        return 0
    spare = _station_capacity(problem, problem.takeoff_s + problem.out_s)
    # __post_init__ keeps the first relief reachable, so a spare can always give some time.
    assert spare > 0
    return math.ceil(deficit / spare - _EPS)


def simulate_event(problem: SparesProblem, spares: int, stagger_s: float = 0.0) -> ReliefPlan:
    """The event flown by the live schedule with ``spares`` spares (module docstring).

    Vehicles are ``v01``... (zero-padded to sort): the first ``S`` start on station at guards
    ``0..S-1``, the rest on the ground.
    """
    if isinstance(spares, bool) or not isinstance(spares, int) or spares < 0:
        raise PlannerInputError("spares", f"must be an integer >= 0, got {spares!r}")
    s, n = problem.guards, problem.guards + spares
    width = len(str(n))
    on_arrival = problem.endurance_s - problem.takeoff_s - problem.out_s
    vehicles = tuple(
        VehicleStatus(f"v{i + 1:0{width}d}", "on_station", problem.endurance_s, on_arrival, i)
        if i < s
        else VehicleStatus(f"v{i + 1:0{width}d}", "ready", problem.endurance_s)
        for i in range(n)
    )
    to_home = np.array([problem.back if i < s else 0.0 for i in range(n)])
    state = FleetState(
        now_s=0.0,
        until_s=problem.event_s,
        vehicles=vehicles,
        to_guard_s=np.full((n, s), problem.out_s),
        home_to_guard_s=np.full((n, s), problem.out_s),
        to_home_s=to_home,
        guard_to_home_s=np.full((n, s), problem.back),
        times=problem.times(stagger_s),
    )
    return plan_reliefs(state)


@dataclass(frozen=True)
class SparesResult:
    """What :func:`spares_required` found.

    Attributes
    ----------
    spares
        The least spares the schedule needs to hold every guard the whole event.
    lower_bound
        No schedule can do with fewer (:func:`spares_lower_bound`).
    unstaggered
        The least spares without early reliefs (stagger ``0``).
    stagger_s
        The stagger the service should run with (:class:`planner.relief.ReliefTimes`).
    plan
        The event flown with ``spares`` and ``stagger_s``: the proof.
    fewer
        The event flown with one spare fewer (its best stagger), ``None`` if ``spares == 0``.
    """

    problem: SparesProblem
    spares: int
    lower_bound: int
    unstaggered: int
    stagger_s: float
    plan: ReliefPlan
    fewer: ReliefPlan | None

    @property
    def vehicles(self) -> int:
        return self.problem.guards + self.spares

    @property
    def optimal(self) -> bool:
        """The count meets the lower bound: no schedule needs fewer."""
        return self.spares == self.lower_bound


def _slack(plan: ReliefPlan) -> float:
    """Least time any relief's vehicle was ready before its launch: room for a slow swap."""
    least = math.inf
    ready: dict[str, float] = {}
    for s in sorted(plan.sorties, key=lambda s: s.arrival_s):
        if s.launch_s is not None:
            least = min(least, s.launch_s - ready.get(s.vehicle, plan.now_s))
        ready[s.vehicle] = s.ready_s
    return least


def spares_required(problem: SparesProblem) -> SparesResult:
    """The least spares for ``problem`` and the schedule that proves it (module docstring)."""
    bound = spares_lower_bound(problem)
    most = problem.guards * (problem.stays_per_guard - 1)  # one fresh vehicle per stay
    spacing = problem.relief_every_s / problem.guards
    staggers = [f * spacing for f in STAGGER_FRACTIONS] if problem.guards > 1 else [0.0]
    for spares in range(bound, most + 1):
        held = [
            (plan, stagger)
            for stagger in staggers
            if (plan := simulate_event(problem, spares, stagger)).on_time
        ]
        if held:
            # The stagger that leaves the most room; a tie goes to the earlier (smaller) one.
            plan, stagger = max(held, key=lambda p: _slack(p[0]))
            break
    else:  # pragma: no cover - a fresh vehicle for every stay always holds (__post_init__)
        raise AssertionError("no schedule held the event with a fresh vehicle per stay")
    unstaggered = spares
    while not simulate_event(problem, unstaggered, 0.0).on_time:
        unstaggered += 1
    fewer = None
    if spares > 0:
        fewer = min(
            (simulate_event(problem, spares - 1, stagger) for stagger in staggers),
            key=lambda p: (p.lost_s, len(p.late)),
        )
    return SparesResult(problem, spares, bound, unstaggered, stagger, plan, fewer)


def vehicle_timeline(plan: ReliefPlan) -> dict[str, list[tuple[float, float, str]]]:
    """Each vehicle's ``(start, end, state)`` spans in ``[now_s, until_s]`` from the sorties.

    States: ``ready``, ``flying_out``, ``on_station``, ``flying_home``, ``swapping``.
    """
    spans: dict[str, list[tuple[float, float, str]]] = {}
    vehicles = sorted({s.vehicle for s in plan.sorties} | {o.vehicle for o in plan.orders})
    for vid in vehicles:
        out: list[tuple[float, float, str]] = []
        t = plan.now_s
        for s in sorted((s for s in plan.sorties if s.vehicle == vid), key=lambda s: s.arrival_s):
            launch = s.arrival_s if s.launch_s is None else s.launch_s
            for start, end, what in (
                (t, launch, "ready"),
                (launch, s.arrival_s, "flying_out"),
                (s.arrival_s, s.departure_s, "on_station"),
                (s.departure_s, s.landed_s, "flying_home"),
                (s.landed_s, s.ready_s, "swapping"),
            ):
                lo, hi = max(start, plan.now_s), min(end, plan.until_s)
                if hi > lo:
                    out.append((lo, hi, what))
            t = s.ready_s
        if t < plan.until_s:
            out.append((max(t, plan.now_s), plan.until_s, "ready"))
        spans[vid] = out
    return spans
