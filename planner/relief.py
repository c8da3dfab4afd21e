r"""Relief of tired guards: who relieves whom, when, from the fleet's state at any moment.

The service keeps ``S`` guards on station; the other vehicles are spares (on the ground,
charged, or hovering on airborne standby). :func:`plan_reliefs` takes each vehicle's state now
and returns the relief orders up to a horizon, re-computable at any moment: call it again
with the new state (a lower battery estimate, a spare that failed to take off marked
``unavailable``) and the orders adapt.

Model
-----
Times are seconds on one clock (the caller's, ``now_s`` included). A vehicle's *remaining*
time ``R`` is its usable airborne time until its battery is down to the **landing reserve**
(the margin it must still hold on touching down); this module takes off the flight home and
the landing itself. A vehicle on station at guard ``g`` must therefore leave by

.. math::

    L = t + R - h_{g} - t_\mathrm{land},

with :math:`h_g` its flight from ``g`` home. A relief for it must be *on station* by
:math:`L - o - m`, with ``o`` the handover overlap (both vehicles hold the guard, the
relief beside it, :func:`planner.handover.handover_spot`) and ``m`` a margin for flight-time
error; the tired vehicle leaves when the overlap is over, so it lands above its reserve even
when the relief comes as late as allowed. A vehicle from the ground takes ``t_takeoff + f``
to reach a guard (``f`` its flight), arrives with ``E - t_takeoff - f`` left (``E`` a fresh
battery's usable time), and once home and landed is ready again ``t_swap`` later with a fresh
battery. A standby vehicle flies ``f`` from where it hovers and burns its battery while it
waits.

Schedule
--------
Event-driven, earliest deadline first: the guard whose chain of vehicles runs out first is
served first, by the vehicle that can be on station earliest but not before it is needed
(launching as late as allowed saves the relief's battery), then the one with the most battery
left on arrival, then the one ready longest (it rotates the fleet), then by its place in
``vehicles``, so the result is deterministic. Each relief's own relief is planned in turn,
until ``until_s``; a guard whose vehicle can stay until then needs none. A relief that
cannot be on time still goes as early as it can; the tired vehicle leaves at ``L`` all the
same (its reserve is not traded for coverage) and the guard is uncovered in between, a
:class:`Gap`.

**Stagger.** All guards launched at once run out at once, and then need as many spares at
once. With ``stagger_s > 0`` the next reliefs due are spread: sorted by deadline, each one is
on station at least ``stagger_s`` before the next (a backward pass: the latest deadline keeps
its time, every earlier one is moved earlier when needed, never later), so the fleet cycles
through one rotation instead of in waves. :mod:`planner.endurance` finds the stagger for an
event and the number of spares it needs.

**Fewer guards.** When the fleet cannot keep ``S`` guards up, the plan says from when
(``short_from_s``) and how many it can keep to the horizon (``guards_kept``) if the guards
whose vehicles run out first are given up now and their vehicles sent home to become spares.

Assumptions: flights take the times the caller gives (straight legs on the deconflicted
paths' length, :func:`flight_times_s`); a flight home from guard ``g`` takes as long as the
flight out unless ``guard_to_home_s`` says otherwise; every vehicle swaps at its home, as
many at once as land (one battery set and charger per vehicle or crew).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.kinematics import travel_time_s

__all__ = [
    "VEHICLE_STATES",
    "FleetState",
    "Gap",
    "ReliefOrder",
    "ReliefPlan",
    "ReliefTimes",
    "Sortie",
    "VehicleState",
    "VehicleStatus",
    "flight_times_s",
    "plan_reliefs",
]

FloatArray = npt.NDArray[np.float64]
VehicleState = Literal[
    "on_station", "flying_out", "standby", "ready", "returning", "swapping", "unavailable"
]
VEHICLE_STATES: tuple[VehicleState, ...] = (
    "on_station",
    "flying_out",
    "standby",
    "ready",
    "returning",
    "swapping",
    "unavailable",
)
_AIRBORNE = frozenset({"on_station", "flying_out", "standby", "returning"})
#: Times closer than this are equal: float sums of a few hundred seconds, not clock jitter.
_EPS_S = 1e-6


def _finite_nonneg(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise PlannerInputError(name, f"must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class ReliefTimes:
    """Fleet-wide durations of a relief (seconds, all finite and ``>= 0``).

    Parameters
    ----------
    takeoff_s
        From the take-off command to leaving at transit height.
    landing_s
        From over home to landed (descent and touch-down).
    swap_s
        From landed to ready again: battery swap or charge, checks.
    overlap_s
        The handover: both vehicles hold the guard this long before the tired one leaves.
    margin_s
        A relief is planned on station this long before it is needed (flight-time error).
    stagger_s
        Least spacing between the next reliefs' arrivals (module docstring), ``0``: none.
    """

    takeoff_s: float = 30.0
    landing_s: float = 60.0
    swap_s: float = 600.0
    overlap_s: float = 30.0
    margin_s: float = 30.0
    stagger_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("takeoff_s", "landing_s", "swap_s", "overlap_s", "margin_s", "stagger_s"):
            _finite_nonneg(name, float(getattr(self, name)))


@dataclass(frozen=True)
class VehicleStatus:
    """One vehicle now.

    Parameters
    ----------
    vehicle
        Its id (unique in a :class:`FleetState`; ties are broken by it).
    state
        ``on_station`` (at ``guard``), ``flying_out`` (a relief on its way to ``guard``,
        on station at ``until_s``), ``standby`` (airborne, hovering, free), ``ready`` (on the
        ground, free), ``returning`` (flying home, it lands and swaps), ``swapping`` (on the
        ground until ``until_s``), ``unavailable`` (not to be used: failed take-off, fault,
        operator hold).
    endurance_s
        A fresh battery's usable time (take-off to the landing reserve), ``> 0``.
    remaining_s
        Airborne states and ``ready``: usable time left now (to the landing reserve). ``None``
        for ``ready`` means a fresh battery; ignored for ``returning`` and ``swapping`` (they
        come back with a fresh one) and ``unavailable``.
    guard, until_s
        As ``state`` says.
    """

    vehicle: str
    state: VehicleState
    endurance_s: float
    remaining_s: float | None = None
    guard: int | None = None
    until_s: float | None = None

    def __post_init__(self) -> None:
        if self.state not in VEHICLE_STATES:
            raise PlannerInputError("state", f"must be one of {VEHICLE_STATES}, got {self.state!r}")
        if not (math.isfinite(self.endurance_s) and self.endurance_s > 0):
            raise PlannerInputError(
                "endurance_s", f"must be finite and > 0, got {self.endurance_s}"
            )
        needs_remaining = self.state in ("on_station", "flying_out", "standby")
        if needs_remaining and self.remaining_s is None:
            raise PlannerInputError("remaining_s", f"is required for a vehicle {self.state}")
        if self.remaining_s is not None and not math.isfinite(self.remaining_s):
            raise PlannerInputError("remaining_s", f"must be finite, got {self.remaining_s}")
        if self.state in ("on_station", "flying_out") and (self.guard is None or self.guard < 0):
            raise PlannerInputError("guard", f"a vehicle {self.state} needs its guard (>= 0)")
        if self.state in ("flying_out", "swapping") and (
            self.until_s is None or not math.isfinite(self.until_s)
        ):
            raise PlannerInputError("until_s", f"a vehicle {self.state} needs a finite until_s")


@dataclass(frozen=True, eq=False)
class FleetState:
    """The fleet now, and the flight times the schedule needs.

    Parameters
    ----------
    now_s
        The clock now.
    until_s
        The horizon (the event's end, or ``now_s`` + a look-ahead), ``> now_s``.
    vehicles
        ``V`` vehicles.
    to_guard_s
        Shape ``(V, S)``: flight time from where each vehicle is now to each guard (no take-off;
        for a vehicle on the ground, from its home). ``S >= 1`` guards.
    home_to_guard_s
        Shape ``(V, S)``: flight time from each vehicle's home to each guard.
    to_home_s
        Shape ``(V,)``: flight time from where each vehicle is now to its home (``0`` on the
        ground).
    guard_to_home_s
        Shape ``(V, S)``: flight time from each guard home; ``None``: as ``home_to_guard_s``.
    times
        The fleet-wide durations.
    """

    now_s: float
    until_s: float
    vehicles: tuple[VehicleStatus, ...]
    to_guard_s: FloatArray
    home_to_guard_s: FloatArray
    to_home_s: FloatArray
    guard_to_home_s: FloatArray | None = None
    times: ReliefTimes = field(default_factory=ReliefTimes)

    def __post_init__(self) -> None:
        if not math.isfinite(self.now_s):
            raise PlannerInputError("now_s", f"must be finite, got {self.now_s}")
        if not (math.isfinite(self.until_s) and self.until_s > self.now_s):
            raise PlannerInputError("until_s", f"must be finite and > now_s, got {self.until_s}")
        vehicles = tuple(self.vehicles)
        ids = [v.vehicle for v in vehicles]
        if len(set(ids)) != len(ids):
            raise PlannerInputError("vehicles", "vehicle ids must be unique")
        n_v = len(vehicles)
        to_guard = _times("to_guard_s", self.to_guard_s, None)
        if to_guard.ndim != 2 or to_guard.shape[0] != n_v or to_guard.shape[1] < 1:
            raise PlannerInputError(
                "to_guard_s", f"must have shape (vehicles={n_v}, guards>=1), got {to_guard.shape}"
            )
        shape = to_guard.shape
        home_to_guard = _times("home_to_guard_s", self.home_to_guard_s, shape)
        to_home = _times("to_home_s", self.to_home_s, (n_v,))
        back = (
            home_to_guard
            if self.guard_to_home_s is None
            else _times("guard_to_home_s", self.guard_to_home_s, shape)
        )
        n_g = shape[1]
        on_station = [0] * n_g
        flying = [0] * n_g
        for v in vehicles:
            if v.guard is not None and v.state in ("on_station", "flying_out"):
                if v.guard >= n_g:
                    raise PlannerInputError(
                        "guard", f"{v.vehicle}: guard {v.guard} is not below {n_g} guards"
                    )
                counts = on_station if v.state == "on_station" else flying
                counts[v.guard] += 1
        for g in range(n_g):
            # Two on station is a handover in progress; a third, or two reliefs on the way to
            # one guard, is a caller's mistake the schedule could only guess around.
            if on_station[g] > 2 or flying[g] > 1:
                raise PlannerInputError(
                    "vehicles", f"guard {g}: {on_station[g]} on station, {flying[g]} flying out"
                )
        object.__setattr__(self, "vehicles", vehicles)
        object.__setattr__(self, "to_guard_s", to_guard)
        object.__setattr__(self, "home_to_guard_s", home_to_guard)
        object.__setattr__(self, "to_home_s", to_home)
        object.__setattr__(self, "guard_to_home_s", back)

    @property
    def guards(self) -> int:
        """``S``, the guards to keep."""
        return int(self.to_guard_s.shape[1])


def _times(name: str, value: npt.ArrayLike, shape: tuple[int, ...] | None) -> FloatArray:
    a = np.array(value, dtype=np.float64)
    if shape is not None and a.shape != shape:
        raise PlannerInputError(name, f"must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise PlannerInputError(name, "must be finite and >= 0")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ReliefOrder:
    """Send ``vehicle`` to ``guard`` to relieve ``relieves``.

    ``launch_s`` is when it takes off (a standby vehicle: leaves its standby point);
    ``arrival_s`` when it is on station. ``leave_by_s`` is the latest the relieved vehicle may
    leave the guard and still land above its reserve, reached at ``reserve_at_s``;
    ``margin_s = leave_by_s - overlap_s - arrival_s`` (``< 0``: late, a :class:`Gap`).
    ``relieves`` is ``None`` for a guard nobody holds (then ``leave_by_s`` is when the
    order was needed).
    """

    guard: int
    vehicle: str
    relieves: str | None
    launch_s: float
    arrival_s: float
    leave_by_s: float
    reserve_at_s: float
    margin_s: float
    from_standby: bool


@dataclass(frozen=True)
class Sortie:
    """One vehicle's stay at one guard: the dashboard's relief schedule and the proof of one.

    ``launch_s`` is ``None`` for a vehicle already airborne at ``now_s`` (then ``arrival_s`` is
    ``now_s`` for one already on station). ``departure_s`` is
    when it leaves the guard, ``landed_s`` when it is home, ``ready_s`` when it is a spare
    again; ``leave_by_s`` is the latest it could have left (its reserve).
    """

    vehicle: str
    guard: int
    launch_s: float | None
    arrival_s: float
    departure_s: float
    leave_by_s: float
    landed_s: float
    ready_s: float


@dataclass(frozen=True)
class Gap:
    """Guard ``guard`` is held by nobody from ``start_s`` to ``end_s``; ``filling``: from now
    until a relief already flying out to it is there (nobody left to hold it meanwhile) --
    no vehicle the fleet could send would end it sooner, so it is no shortfall."""

    guard: int
    start_s: float
    end_s: float
    filling: bool = False

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class ReliefPlan:
    """What :func:`plan_reliefs` decided, from ``now_s`` to ``until_s``.

    Attributes
    ----------
    orders
        Every relief, by launch time (then guard): the first ones are the orders to give.
    sorties
        Every stay at a guard the schedule implies, the current ones included.
    gaps
        Where a guard is held by nobody, by start.
    covered
        ``(t, k)`` change points: from ``t`` on, ``k`` guards are held (first ``t = now_s``).
    short_from_s
        When fewer than ``S`` guards are first held for want of a vehicle (not counting a
        :attr:`Gap.filling` one), ``None`` if never before ``until_s``.
    guards_kept
        How many guards the fleet can hold to ``until_s`` without a gap (``S`` when
        ``short_from_s`` is ``None``), giving up the others now.
    kept
        Which guards those are (indices into the caller's ``S``).
    leave_by_s
        Every vehicle on station now: the latest it may leave its guard and still land above
        its reserve (the guards given up included).
    standby_home_by_s
        For each standby vehicle no order uses: when it must head home (its reserve).
    late
        The orders that arrive after they were needed (``margin_s`` below the planned
        margin: the handover eats into the margin or the overlap) or fill an empty guard.
    """

    now_s: float
    until_s: float
    guards: int
    orders: tuple[ReliefOrder, ...]
    sorties: tuple[Sortie, ...]
    gaps: tuple[Gap, ...]
    covered: tuple[tuple[float, int], ...]
    short_from_s: float | None
    guards_kept: int
    kept: tuple[int, ...]
    standby_home_by_s: dict[str, float]
    late: tuple[ReliefOrder, ...] = ()
    #: every vehicle on station now: the latest it may leave its guard (kept or not: a guard
    #: given up still has to go home on time)
    leave_by_s: dict[str, float] = field(default_factory=dict)

    @property
    def on_time(self) -> bool:
        """Every guard held throughout, every relief with its full margin and overlap."""
        return not self.gaps and not self.late

    @property
    def lost_s(self) -> float:
        """Guard-seconds held by nobody."""
        return float(sum(g.duration_s for g in self.gaps))

    @property
    def all_held_fraction(self) -> float:
        """Share of ``[now_s, until_s]`` with all ``S`` guards held."""
        span = self.until_s - self.now_s
        ends = [*(t for t, _ in self.covered[1:]), self.until_s]
        full = sum(
            end - t for (t, k), end in zip(self.covered, ends, strict=True) if k == self.guards
        )
        return float(full / span)

    @property
    def held_fraction(self) -> float:
        """Share of the guard-seconds held."""
        return 1.0 - self.lost_s / (self.guards * (self.until_s - self.now_s))


def flight_times_s(
    from_en: npt.ArrayLike,
    to_en: npt.ArrayLike,
    *,
    speed_m_s: float,
    accel_m_s2: float = math.inf,
    detour: float = 1.0,
) -> FloatArray:
    """Flight times between points: ``(A, 2)`` and ``(B, 2)`` ENU east/north -> ``(A, B)``.

    A straight leg ``detour`` times longer than the distance (deconflicted paths bend; the
    caller's paths' length over the straight distance), flown rest to rest as in
    :func:`planner.kinematics.travel_time_s`. Height changes are the take-off's and landing's.
    """
    a = np.asarray(from_en, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(to_en, dtype=np.float64).reshape(-1, 2)
    if not (math.isfinite(detour) and detour >= 1.0):
        raise PlannerInputError("detour", f"must be finite and >= 1, got {detour}")
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2) * detour
    return travel_time_s(d, speed_m_s, accel_m_s2)


@dataclass
class _Unit:
    """One vehicle inside the simulation (mutable, private)."""

    index: int
    vid: str
    endurance_s: float
    free_at: float  # launchable from (math.inf: committed or unavailable)
    battery_s: float  # usable time at launch (ground) or now (standby)
    standby: bool  # airborne at now_s at its standby point, not used yet


@dataclass
class _Tail:
    """The vehicle a guard's chain ends with: the one that will need relieving next."""

    unit: _Unit
    arrival_s: float
    leave_by_s: float
    launch_s: float | None
    home_s: float  # its flight from this guard home


def plan_reliefs(state: FleetState) -> ReliefPlan:
    """The relief schedule from ``state.now_s`` to ``state.until_s`` (module docstring).

    Returns
    -------
    ReliefPlan
        Orders, sorties, gaps and, when the fleet cannot hold ``S`` guards, how many it can.
    """
    leave = {
        v.vehicle: _leave_by(state, v, i)
        for i, v in enumerate(state.vehicles)
        if v.state == "on_station" and v.guard is not None
    }
    plan = replace(_Simulation(state).run(), leave_by_s=leave)
    if plan.short_from_s is None:
        return plan
    kept_n: int = 0
    kept: tuple[int, ...] = ()
    order = _need_order(state)
    for k in range(state.guards - 1, 0, -1):
        keep = tuple(sorted(order[state.guards - k :]))
        reduced = _reduced(state, keep)
        # Fewer guards are relieved less often: the same stagger, and the same share of the
        # time between reliefs, are both tried.
        wider = replace(reduced.times, stagger_s=state.times.stagger_s * state.guards / k)
        tries = (reduced, replace(reduced, times=wider))
        if any(_Simulation(r).run().short_from_s is None for r in tries):
            kept_n, kept = k, keep
            break
    return replace(plan, guards_kept=kept_n, kept=kept)


def _leave_by(state: FleetState, v: VehicleStatus, idx: int) -> float:
    """When ``v`` (on station, or flying out to its guard) must leave its guard."""
    assert v.remaining_s is not None and v.guard is not None
    if v.state == "on_station":
        home = float(state.to_home_s[idx])
    else:
        assert state.guard_to_home_s is not None
        home = float(state.guard_to_home_s[idx, v.guard])
    return state.now_s + v.remaining_s - home - state.times.landing_s


def _need_order(state: FleetState) -> list[int]:
    """Guards by when their chain runs out (earliest first, ties by index)."""
    last = [state.now_s] * state.guards
    for i, v in enumerate(state.vehicles):
        if v.state in ("on_station", "flying_out"):
            assert v.guard is not None
            last[v.guard] = max(last[v.guard], _leave_by(state, v, i))
    return sorted(range(state.guards), key=lambda g: (last[g], g))


def _reduced(state: FleetState, keep: tuple[int, ...]) -> FleetState:
    """``state`` holding only ``keep``: the other guards' vehicles head home or stand by."""
    new_index = {g: j for j, g in enumerate(keep)}
    vehicles: list[VehicleStatus] = []
    for v in state.vehicles:
        held = v.state in ("on_station", "flying_out")
        if not held or v.guard in new_index:
            guard = new_index[v.guard] if held and v.guard is not None else v.guard
            vehicles.append(replace(v, guard=guard))
        elif v.state == "on_station":
            vehicles.append(VehicleStatus(v.vehicle, "returning", v.endurance_s))
        else:
            vehicles.append(VehicleStatus(v.vehicle, "standby", v.endurance_s, v.remaining_s))
    cols = list(keep)
    assert state.guard_to_home_s is not None
    return FleetState(
        now_s=state.now_s,
        until_s=state.until_s,
        vehicles=tuple(vehicles),
        to_guard_s=state.to_guard_s[:, cols],
        home_to_guard_s=state.home_to_guard_s[:, cols],
        to_home_s=state.to_home_s,
        guard_to_home_s=state.guard_to_home_s[:, cols],
        times=state.times,
    )


class _Simulation:
    """One event-driven run of the schedule over a :class:`FleetState` (module docstring)."""

    def __init__(self, state: FleetState) -> None:
        assert state.guard_to_home_s is not None
        self.state = state
        self.t = state.times
        self.now, self.until = state.now_s, state.until_s
        self.back: FloatArray = state.guard_to_home_s
        self.sorties: list[Sortie] = []
        self.gaps: list[Gap] = []
        self.orders: list[ReliefOrder] = []
        self.units: list[_Unit] = []
        self.tails: list[_Tail | None] = [None] * state.guards
        # Since when a guard nobody holds has been empty.
        self.empty_since: list[float] = [state.now_s] * state.guards

    def run(self) -> ReliefPlan:
        self._start()
        t, now, until = self.t, self.now, self.until
        heap: list[tuple[float, int]] = []
        for g, tail in enumerate(self.tails):
            if tail is None:
                heapq.heappush(heap, (now, g))
            elif tail.leave_by_s < until:
                heapq.heappush(heap, (tail.leave_by_s - t.overlap_s - t.margin_s, g))
        while heap:
            need, g = heapq.heappop(heap)
            target = _staggered(need, [n for n, _ in heap], t.stagger_s)
            leave_by = self._relieve(g, need, target)
            if leave_by is not None and leave_by < until:
                heapq.heappush(heap, (leave_by - t.overlap_s - t.margin_s, g))
        return self._finish()

    def _start(self) -> None:
        """Units and each guard's chain from the vehicles' states now."""
        state, t, now = self.state, self.t, self.now
        holders: dict[int, list[tuple[float, int]]] = {g: [] for g in range(state.guards)}
        incoming: dict[int, tuple[int, VehicleStatus]] = {}
        for i, v in enumerate(state.vehicles):
            free, battery = math.inf, v.endurance_s
            if v.state == "ready":
                free = now
                battery = v.endurance_s if v.remaining_s is None else v.remaining_s
            elif v.state == "standby":
                assert v.remaining_s is not None
                free, battery = now, v.remaining_s
            elif v.state == "returning":
                free = now + float(state.to_home_s[i]) + t.landing_s + t.swap_s
            elif v.state == "swapping":
                assert v.until_s is not None
                free = max(now, v.until_s)
            self.units.append(
                _Unit(i, v.vehicle, v.endurance_s, free, battery, v.state == "standby")
            )
            if v.state == "on_station":
                assert v.guard is not None
                holders[v.guard].append((_leave_by(state, v, i), i))
            elif v.state == "flying_out":
                assert v.guard is not None
                incoming[v.guard] = (i, v)
        for g in range(state.guards):
            pair = sorted(holders[g])
            # A second vehicle on station is a handover ending: the one with more left stays.
            for leave_by, i in pair[:-1]:
                tired = _Tail(self.units[i], now, leave_by, None, float(state.to_home_s[i]))
                self._hand_over(tired, g, now)
            current: _Tail | None = None
            if pair:
                leave_by, i = pair[-1]
                current = _Tail(self.units[i], now, leave_by, None, float(state.to_home_s[i]))
            if g in incoming:
                i, v = incoming[g]
                assert v.until_s is not None
                arrival = max(now, v.until_s)
                if current is not None:
                    self._hand_over(current, g, arrival)
                elif arrival > now:
                    self.gaps.append(Gap(g, now, arrival, filling=True))
                leave_by = _leave_by(state, v, i)
                current = _Tail(self.units[i], arrival, leave_by, None, float(self.back[i, g]))
            self.tails[g] = current

    def _go_home(self, tail: _Tail, guard: int, departure: float) -> None:
        landed = departure + tail.home_s + self.t.landing_s
        ready = landed + self.t.swap_s
        self.sorties.append(
            Sortie(
                tail.unit.vid,
                guard,
                tail.launch_s,
                tail.arrival_s,
                departure,
                tail.leave_by_s,
                landed,
                ready,
            )
        )
        u = tail.unit
        u.free_at, u.battery_s, u.standby = ready, u.endurance_s, False

    def _hand_over(self, tail: _Tail, guard: int, arrival: float) -> None:
        """The tired vehicle leaves after the overlap, or at its reserve if the relief is late."""
        departure = max(min(arrival + self.t.overlap_s, tail.leave_by_s), tail.arrival_s)
        if arrival > tail.leave_by_s:
            self.gaps.append(Gap(guard, tail.leave_by_s, min(arrival, self.until)))
        self._go_home(tail, guard, departure)

    def _candidate(self, g: int, target: float) -> tuple[_Unit, float, float, float] | None:
        """The best vehicle for guard ``g`` (module docstring): unit, launch, arrival, leave-by."""
        state, t, now = self.state, self.t, self.now
        best: tuple[tuple[float, float, float, int], _Unit, float, float, float] | None = None
        for u in self.units:
            if u.free_at == math.inf:
                continue
            if u.standby:
                flight, start = float(state.to_guard_s[u.index, g]), now
            else:
                flight = t.takeoff_s + float(state.home_to_guard_s[u.index, g])
                start = max(now, u.free_at)
            arrival = max(start + flight, target, now)
            left = u.battery_s - (arrival - now if u.standby else flight)
            leave_by = arrival + left - float(self.back[u.index, g]) - t.landing_s
            if leave_by - arrival <= t.overlap_s + t.margin_s:
                continue  # it would need relieving before it could hand over
            key = (_round(arrival), -_round(leave_by), u.free_at, u.index)
            if best is None or key < best[0]:
                best = (key, u, arrival - flight, arrival, leave_by)
        return None if best is None else best[1:]

    def _relieve(self, g: int, need: float, target: float) -> float | None:
        """Order the best relief for guard ``g``; its leave-by, ``None`` if nobody comes."""
        t, now = self.t, self.now
        tail = self.tails[g]
        best = self._candidate(g, target)
        if tail is not None and (best is None or best[2] > tail.leave_by_s):
            # Nobody can take over in time: the tired vehicle leaves at its reserve all the
            # same, and once swapped it may be the one that comes back.
            self.empty_since[g] = max(now, tail.leave_by_s)
            self._go_home(tail, g, max(self.empty_since[g], tail.arrival_s))
            self.tails[g] = tail = None
            best = self._candidate(g, target)
        if best is None or best[2] >= self.until:
            if tail is None:
                self.gaps.append(Gap(g, self.empty_since[g], self.until))
            return None
        u, launch, arrival, leave_by = best
        if tail is None:
            empty = self.empty_since[g]
            self.orders.append(
                ReliefOrder(
                    g, u.vid, None, launch, arrival, empty, math.nan, empty - arrival, u.standby
                )
            )
            self.gaps.append(Gap(g, empty, arrival))
        else:
            self.orders.append(
                ReliefOrder(
                    guard=g,
                    vehicle=u.vid,
                    relieves=tail.unit.vid,
                    launch_s=launch,
                    arrival_s=arrival,
                    leave_by_s=tail.leave_by_s,
                    reserve_at_s=tail.leave_by_s + tail.home_s + t.landing_s,
                    margin_s=tail.leave_by_s - t.overlap_s - arrival,
                    from_standby=u.standby,
                )
            )
            self._hand_over(tail, g, arrival)
        u.free_at, u.standby = math.inf, False
        self.tails[g] = _Tail(u, arrival, leave_by, launch, float(self.back[u.index, g]))
        return leave_by

    def _finish(self) -> ReliefPlan:
        state, t, now, until = self.state, self.t, self.now, self.until
        standby_home_by = {
            u.vid: now + u.battery_s - float(state.to_home_s[u.index]) - t.landing_s
            for u in self.units
            if u.standby
        }
        for g, tail in enumerate(self.tails):
            if tail is not None:
                # Every chain left can stay to the horizon (the others were relieved or dropped).
                self._go_home(tail, g, max(until, tail.arrival_s))
        gaps = sorted(
            (gp for gp in self.gaps if gp.end_s - gp.start_s > _EPS_S),
            key=lambda gp: (gp.start_s, gp.guard),
        )
        short = [gp for gp in gaps if not gp.filling]
        self.orders.sort(key=lambda o: (o.launch_s, o.guard))
        self.sorties.sort(key=lambda s: (s.arrival_s, s.guard, s.vehicle))
        n_g = state.guards
        return ReliefPlan(
            now_s=now,
            until_s=until,
            guards=n_g,
            orders=tuple(self.orders),
            sorties=tuple(self.sorties),
            gaps=tuple(gaps),
            covered=_covered(now, until, n_g, gaps),
            short_from_s=short[0].start_s if short else None,
            guards_kept=0 if short else n_g,
            kept=() if short else tuple(range(n_g)),
            standby_home_by_s=standby_home_by,
            # A guard filled with nobody to hand over from was empty, if only for an instant.
            late=tuple(
                o for o in self.orders if o.relieves is None or o.margin_s < t.margin_s - _EPS_S
            ),
        )


def _round(x: float) -> float:
    """Times equal to within ``_EPS_S`` compare equal, so ties go to the later keys."""
    return round(x / _EPS_S) * _EPS_S


def _staggered(need: float, others: Sequence[float], spacing: float) -> float:
    """Latest arrival for the earliest of the needs so that all are ``spacing`` apart."""
    if spacing <= 0 or not others:
        return need
    later = sorted(others)
    target = later[-1]
    for n in reversed(later[:-1]):
        target = min(n, target - spacing)
    return min(need, target - spacing)


def _covered(
    now: float, until: float, n_g: int, gaps: Sequence[Gap]
) -> tuple[tuple[float, int], ...]:
    events: dict[float, int] = {now: 0}
    for gp in gaps:
        start, end = max(now, gp.start_s), min(until, gp.end_s)
        if end <= start:
            continue
        events[start] = events.get(start, 0) - 1
        events[end] = events.get(end, 0) + 1
    out: list[tuple[float, int]] = []
    level = n_g
    for time in sorted(events):
        if time >= until:
            break
        level += events[time]
        if not out or out[-1][1] != level:
            out.append((time, level))
    return tuple(out)
