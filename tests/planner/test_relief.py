"""The live relief schedule (planner.relief): timing, adaptation, failures, handover, shortage."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import PlannerInputError
from planner.handover import handover_spot
from planner.relief import (
    FleetState,
    ReliefTimes,
    VehicleStatus,
    flight_times_s,
    plan_reliefs,
)

E = 1500.0  # a fresh battery's usable seconds
TIMES = ReliefTimes(takeoff_s=30, landing_s=60, swap_s=600, overlap_s=30, margin_s=30)


def fleet(
    vehicles: list[VehicleStatus],
    guards: int = 1,
    *,
    leg: float = 120.0,
    now: float = 0.0,
    until: float = 3600.0,
    times: ReliefTimes = TIMES,
    to_guard: np.ndarray | None = None,
) -> FleetState:
    """Every guard ``leg`` seconds from every home; airborne vehicles ``leg`` from home too."""
    n = len(vehicles)
    to_home = np.array([leg if v.state in ("on_station", "returning") else 0.0 for v in vehicles])
    return FleetState(
        now_s=now,
        until_s=until,
        vehicles=tuple(vehicles),
        to_guard_s=np.full((n, guards), leg) if to_guard is None else to_guard,
        home_to_guard_s=np.full((n, guards), leg),
        to_home_s=to_home,
        times=times,
    )


def on_station(vid: str, remaining: float, guard: int = 0) -> VehicleStatus:
    return VehicleStatus(vid, "on_station", E, remaining, guard)


def ready(vid: str) -> VehicleStatus:
    return VehicleStatus(vid, "ready", E)


def test_the_relief_arrives_before_the_reserve() -> None:
    """On station the margin and overlap before the tired vehicle must leave; it lands with
    its reserve intact."""
    plan = plan_reliefs(fleet([on_station("a", 1200.0), ready("b")], until=1500.0))
    (order,) = plan.orders
    assert (order.guard, order.vehicle, order.relieves) == (0, "b", "a")
    # a must leave by 0 + 1200 - 120 (home) - 60 (landing) = 1020
    assert order.leave_by_s == pytest.approx(1020.0)
    assert order.reserve_at_s == pytest.approx(1200.0)
    assert order.arrival_s == pytest.approx(1020.0 - 30 - 30)
    assert order.arrival_s - order.launch_s == pytest.approx(30 + 120)
    assert order.margin_s == pytest.approx(TIMES.margin_s)
    tired = next(s for s in plan.sorties if s.vehicle == "a")
    assert tired.departure_s == pytest.approx(order.arrival_s + TIMES.overlap_s)
    assert tired.landed_s <= order.reserve_at_s
    assert plan.on_time and plan.guards_kept == 1


@settings(max_examples=60, deadline=None)
@given(st.floats(200.0, 1400.0), st.floats(1.0, 600.0), st.floats(0.0, 1200.0))
def test_a_lower_estimate_moves_the_launch_earlier(high: float, drop: float, now: float) -> None:
    """The same state with less battery left: the launch moves earlier by as much (until it
    is now), and a relief that cannot make it is reported, never hidden."""
    low = max(high - drop, 100.0)

    def first(remaining: float) -> float:
        plan = plan_reliefs(
            fleet([on_station("a", remaining), ready("b")], now=now, until=now + 2000.0)
        )
        return plan.orders[0].launch_s

    early, late = first(low), first(high)
    assert early <= late
    if early > now + 1e-6:
        assert late - early == pytest.approx(high - low)


def test_a_battery_draining_faster_than_predicted() -> None:
    """Ten minutes on, a reads 100 s less than predicted: the order moves 100 s earlier; a
    drop too big to make up is a gap from a's reserve to the relief's arrival."""
    first = plan_reliefs(fleet([on_station("a", 1200.0), ready("b")], until=2400.0)).orders[0]
    later = plan_reliefs(
        fleet([on_station("a", 1200.0 - 600 - 100), ready("b")], now=600.0, until=2400.0)
    ).orders[0]
    assert later.launch_s == pytest.approx(first.launch_s - 100.0)
    # Only 250 s left: a must leave by 600 + 250 - 180 = 670, b cannot be there before 750.
    plan = plan_reliefs(fleet([on_station("a", 250.0), ready("b")], now=600.0, until=2400.0))
    order = plan.orders[0]
    assert order.launch_s == pytest.approx(600.0) and order.arrival_s == pytest.approx(750.0)
    assert order.margin_s < 0 and order in plan.late
    (gap,) = plan.gaps
    assert (gap.start_s, gap.end_s) == (pytest.approx(670.0), pytest.approx(750.0))
    assert plan.short_from_s == pytest.approx(670.0)


def test_a_spare_that_fails_to_take_off_passes_the_order_on() -> None:
    """b gets the order; once b is marked unavailable, c gets it for the same time."""
    vehicles = [on_station("a", 1200.0), ready("b"), ready("c")]
    first = plan_reliefs(fleet(vehicles, until=1500.0)).orders[0]
    assert first.vehicle == "b"
    # At the launch b's take-off fails; a has flown on meanwhile.
    vehicles[0] = on_station("a", 1200.0 - first.launch_s)
    vehicles[1] = VehicleStatus("b", "unavailable", E)
    again = plan_reliefs(fleet(vehicles, now=first.launch_s, until=1500.0)).orders[0]
    assert again.vehicle == "c"
    assert again.arrival_s == pytest.approx(first.arrival_s)


def test_the_plan_is_deterministic_and_rotates_the_fleet() -> None:
    """Same state, same plan; among ready spares the one ready longest goes first."""
    vehicles = [
        on_station("a", 1200.0),
        VehicleStatus("b", "swapping", E, until_s=300.0),
        VehicleStatus("c", "swapping", E, until_s=100.0),
    ]
    state = fleet(vehicles, now=50.0, until=1500.0)
    assert plan_reliefs(state) == plan_reliefs(state)
    assert plan_reliefs(state).orders[0].vehicle == "c"


def test_a_standby_vehicle_goes_when_only_it_can_be_in_time() -> None:
    """Airborne standby 20 s from the guard beats a spare on the ground that would be late."""
    vehicles = [on_station("a", 300.0), ready("b"), VehicleStatus("s", "standby", E, 900.0)]
    to_guard = np.array([[0.0], [120.0], [20.0]])
    plan = plan_reliefs(fleet(vehicles, to_guard=to_guard, until=900.0))
    order = plan.orders[0]
    assert order.vehicle == "s" and order.from_standby
    assert order.arrival_s - order.launch_s == pytest.approx(20.0)
    assert order.margin_s >= TIMES.margin_s - 1e-9


def test_a_relief_already_on_its_way_is_kept() -> None:
    """A vehicle flying out to guard 0 is its next holder: no new order for it, and the one
    on station leaves the overlap after it arrives."""
    vehicles = [
        on_station("a", 600.0),
        VehicleStatus("b", "flying_out", E, 1300.0, guard=0, until_s=200.0),
        ready("c"),
    ]
    # b must leave by 1300 - 120 - 60 = 1120: past the horizon, so nobody else goes.
    plan = plan_reliefs(fleet(vehicles, until=1100.0))
    assert plan.orders == ()
    a = next(s for s in plan.sorties if s.vehicle == "a")
    assert a.departure_s == pytest.approx(230.0)
    assert plan.on_time


def test_too_few_vehicles_says_how_many_guards_and_from_when() -> None:
    """Three guards, one spare, a long horizon: the plan is short, says from when, and the
    guards it keeps are held without a gap when the others are given up now."""
    vehicles = [on_station(f"g{i}", 1000.0 + 100 * i, i) for i in range(3)] + [ready("s")]
    state = fleet(vehicles, guards=3, until=5400.0)
    plan = plan_reliefs(state)
    assert plan.short_from_s is not None and plan.gaps
    assert 1 <= plan.guards_kept < 3 and len(plan.kept) == plan.guards_kept
    assert min(k for _, k in plan.covered) < 3
    # Built by hand: the kept guards renumbered, the given-up guards' vehicles sent home.
    kept = list(plan.kept)
    mine = []
    for v in vehicles:
        if v.state == "on_station" and v.guard not in kept:
            mine.append(VehicleStatus(v.vehicle, "returning", E))
        elif v.state == "on_station":
            mine.append(on_station(v.vehicle, v.remaining_s or 0.0, kept.index(v.guard or 0)))
        else:
            mine.append(v)
    fewer = plan_reliefs(fleet(mine, guards=len(kept), until=5400.0))
    assert not fewer.gaps


def test_a_guard_nobody_holds_is_filled_at_once() -> None:
    """An empty guard gets the first spare that can get there, and is a gap until then."""
    plan = plan_reliefs(fleet([ready("b")], until=900.0))
    (order,) = plan.orders
    assert order.relieves is None and order.launch_s == 0.0
    assert order.arrival_s == pytest.approx(150.0)
    assert [(g.start_s, g.end_s) for g in plan.gaps] == [(0.0, pytest.approx(150.0))]


def separated_guards(n: int, spacing: float, seed: int) -> np.ndarray:
    """``n`` guards on a jittered grid, every pair at least ``spacing`` apart horizontally."""
    rng = np.random.default_rng(seed)
    cells = rng.choice(100, size=n, replace=False)
    xy = np.stack([cells % 10, cells // 10], axis=1) * 2.0 * spacing
    xy = xy + rng.uniform(0.0, 0.5 * spacing, size=xy.shape)
    z = rng.uniform(30.0, 60.0, size=(n, 1))
    return np.hstack([xy, z])


@settings(max_examples=50, deadline=None)
@given(st.integers(2, 12), st.floats(5.0, 30.0), st.integers(0, 10_000), st.data())
def test_a_handover_keeps_separation(n: int, sep: float, seed: int, data: st.DataObject) -> None:
    """Every relief waits in free space, at least the separation from its guard (the tired
    vehicle), from every other guard and from every other relief waiting at the same time."""
    guards = separated_guards(n, sep, seed)[:, :2]
    hole = shapely.Point(guards[0]).buffer(sep * data.draw(st.floats(0.0, 1.5)))
    free = shapely.box(-1e4, -1e4, 1e4, 1e4).difference(hole)
    spots: list[np.ndarray] = []
    for i, g in enumerate(guards):
        others = np.vstack([np.delete(guards, i, axis=0), *spots])
        try:
            spot = handover_spot(g, g + np.array([100.0, 0.0]), others, sep, free)
        except PlannerInputError:
            continue  # crowded: the caller waits; a spot it gives must be right
        assert np.linalg.norm(spot - g) >= sep
        assert free.contains(shapely.Point(spot))
        assert np.all(np.linalg.norm(others - spot, axis=1) >= sep - 1e-9)
        spots.append(spot[None, :])


def test_a_relief_waits_on_the_side_it_comes_from() -> None:
    """Coming from the east it waits east of the guard, 1.25 separations away; with the east
    blocked by a building, the nearest free direction."""
    free = shapely.box(-500, -500, 500, 500)
    spot = handover_spot([0.0, 0.0], [300.0, 0.0], np.zeros((0, 2)), 10.0, free)
    assert spot == pytest.approx([12.5, 0.0])
    blocked = free.difference(shapely.box(5.0, -20.0, 40.0, 20.0))
    spot = handover_spot([0.0, 0.0], [300.0, 0.0], np.zeros((0, 2)), 10.0, blocked)
    assert blocked.contains(shapely.Point(spot)) and np.linalg.norm(spot) >= 10.0
    assert spot[0] > -1e-9  # still on the approach's half: it did not cross the guard


def test_a_relief_waits_clear_of_the_tired_vehicles_way_home() -> None:
    """Both homes east: without the tired vehicle's home the relief waits due east, on its
    way home (the tired one would pass over it one layer up, exactly the separation); with
    it, the nearest spot toward the approach a separation off the line guard -> home; and
    where only the line is free, on it all the same."""
    free = shapely.box(-500, -500, 500, 500)
    none = np.zeros((0, 2))
    on_way = handover_spot([0.0, 0.0], [300.0, 20.0], none, 10.0, free)
    line = shapely.LineString([(0.0, 0.0), (300.0, 0.0)])
    assert line.distance(shapely.Point(on_way)) < 10.0
    spot = handover_spot([0.0, 0.0], [300.0, 20.0], none, 10.0, free, leaving_to=[300.0, 0.0])
    assert line.distance(shapely.Point(spot)) >= 10.0
    assert spot[0] > 0.0 and np.linalg.norm(spot) == pytest.approx(12.5)  # still its side
    corridor = shapely.box(-500, -3.0, 500, 3.0).union(shapely.Point(0, 0).buffer(2.0))
    forced = handover_spot([0.0, 0.0], [300.0, 0.0], none, 10.0, corridor, leaving_to=[300, 0])
    assert corridor.contains(shapely.Point(forced))


def test_no_room_for_a_handover_is_refused() -> None:
    """Walled in: no spot, and the error names the guard."""
    free = shapely.box(-5.0, -5.0, 5.0, 5.0)
    with pytest.raises(PlannerInputError) as err:
        handover_spot([0.0, 0.0], [1.0, 0.0], np.zeros((0, 2)), 10.0, free)
    assert err.value.field == "guard_en"


def test_flight_times_use_the_kinematics() -> None:
    """Straight legs times the detour, rest to rest."""
    t = flight_times_s([[0.0, 0.0]], [[300.0, 400.0], [0.0, 0.0]], speed_m_s=10.0, detour=1.2)
    assert t.shape == (1, 2)
    assert t[0, 0] == pytest.approx(60.0) and t[0, 1] == 0.0


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: VehicleStatus("a", "on_station", E, None, 0), "remaining_s"),
        (lambda: VehicleStatus("a", "on_station", E, 100.0), "guard"),
        (lambda: VehicleStatus("a", "swapping", E), "until_s"),
        (lambda: VehicleStatus("a", "parked", E), "state"),  # type: ignore[arg-type]
        (lambda: VehicleStatus("a", "ready", 0.0), "endurance_s"),
        (lambda: ReliefTimes(swap_s=-1.0), "swap_s"),
        (lambda: fleet([ready("a"), ready("a")]), "vehicles"),
        (lambda: fleet([on_station("a", 100.0, guard=3)]), "guard"),
        (lambda: fleet([ready("a")], until=0.0), "until_s"),
        (lambda: fleet([ready("a")], to_guard=np.array([[-1.0]])), "to_guard_s"),
        (lambda: fleet([ready("a")], to_guard=np.array([[1.0, 2.0]]), guards=1), "home_to_guard_s"),
        (
            lambda: fleet([VehicleStatus(v, "flying_out", E, 900.0, 0, 100.0) for v in "ab"]),
            "vehicles",
        ),
    ],
)
def test_bad_input_names_the_field(build: object, field: str) -> None:
    """Bad states and shapes are refused with the field at fault."""
    with pytest.raises(PlannerInputError) as err:
        build()  # type: ignore[operator]
    assert err.value.field == field


def test_a_guard_empty_until_its_relief_arrives_is_a_gap_but_no_shortfall() -> None:
    """Guard 0's tired vehicle left at its reserve before its relief b got there (b flying out,
    on station in 40 s); guard 1 is held for the hour. The 40 s are a gap (nobody can fill it
    sooner), but no shortfall of the fleet: nothing is said short, both guards are kept. (The
    3-hour benchmark's schedule read "cannot keep 6 guards up ...: 0 can be kept" each time.)
    A guard nobody flies to is still a shortfall."""
    flying_out = VehicleStatus("b", "flying_out", E, 1400.0, guard=0, until_s=40.0)
    plan = plan_reliefs(fleet([flying_out, on_station("c", 1400.0, guard=1)], 2, until=600.0))
    assert [(g.guard, g.start_s, g.end_s, g.filling) for g in plan.gaps] == [(0, 0.0, 40.0, True)]
    assert plan.short_from_s is None
    assert plan.guards_kept == 2 and plan.kept == (0, 1)
    assert plan.lost_s == pytest.approx(40.0)  # the empty time still counts as lost
    nobody = plan_reliefs(fleet([on_station("c", 1400.0, guard=1)], 2, until=600.0))
    assert nobody.short_from_s == 0.0
    assert nobody.guards_kept == 1
