"""The relief view's arithmetic: usable battery time to the landing reserve, the mapping of a
mission's vehicles to the planner's states, the schedule's orders, and what counts as news."""

from __future__ import annotations

import math
from dataclasses import replace
from datetime import timedelta

import numpy as np
import pytest

from fleet.altitude import offset_position
from fleet.types import GeoPosition, Telemetry, VehicleSpec
from planner.relief import ReliefPlan, flight_times_s
from service.endurance_view import BatteryModel, battery_model, usable_remaining
from service.frames import LocalFrame, Origin
from service.relief_monitor import MOVE_S, material_change
from service.relief_schemas import ReliefPublic
from service.relief_view import (
    ARM_S,
    DETOUR,
    TOUCHDOWN_S,
    ReliefMission,
    VehicleNow,
    relief_schedule,
)

HOME = GeoPosition(48.8656, 2.3212, 35.0)
MODEL = BatteryModel(endurance_min=25.0, reserve_percent=20.0)
NOW = 1_800_000_000.0


def _telemetry(percent: float | None, **kw: object) -> Telemetry:
    return Telemetry("d1", battery_percent=percent, **kw)  # type: ignore[arg-type]


def test_the_autopilots_time_remaining_is_scaled_to_the_reserve() -> None:
    """50 % with 1000 s to empty and a 20 % reserve: 600 s usable, from the autopilot."""
    got = usable_remaining(_telemetry(50.0, battery_time_remaining_s=1000.0), MODEL)
    assert got.source == "autopilot" and got.seconds == pytest.approx(600.0)


def test_an_estimate_is_scaled_alike_and_said_to_be_one() -> None:
    """The adapter's estimate (observed drain) counts the same way, marked ``estimate``."""
    t = _telemetry(40.0, battery_time_remaining_s=800.0, battery_time_remaining_estimated=True)
    got = usable_remaining(t, MODEL)
    assert got.source == "estimate" and got.seconds == pytest.approx(400.0)


def test_without_a_time_the_percentage_times_the_endurance() -> None:
    """50 % of a 25-minute battery with 20 % kept: 30 % of 1500 s."""
    got = usable_remaining(_telemetry(50.0), MODEL)
    assert got.source == "percent" and got.seconds == pytest.approx(450.0)


def test_at_or_below_the_reserve_nothing_is_usable_and_unknown_is_unknown() -> None:
    """15 % with a 20 % reserve: 0 s; no percentage: None."""
    assert usable_remaining(_telemetry(15.0, battery_time_remaining_s=300.0), MODEL).seconds == 0
    unknown = usable_remaining(_telemetry(None, battery_time_remaining_s=300.0), MODEL)
    assert unknown.seconds is None and unknown.source == "unknown"


def test_no_battery_is_worth_more_than_a_full_one_at_hover() -> None:
    """A draw measured idling on the ground promises hours: capped at a fresh battery."""
    got = usable_remaining(_telemetry(100.0, battery_time_remaining_s=50_000.0), MODEL)
    assert got.seconds == pytest.approx(MODEL.fresh_s) == pytest.approx(1200.0)


def test_the_fleet_files_figures_win_over_the_defaults() -> None:
    """endurance_min / reserve_percent from the fleet file, the service's where it has none."""
    spec = VehicleSpec("d1", "udp://:14540", endurance_min=40.0)
    got = battery_model(spec, endurance_min=25.0, reserve_percent=20.0)
    assert (got.endurance_min, got.reserve_percent) == (40.0, 20.0)
    spec = replace(spec, endurance_min=None, reserve_percent=10.0)
    got = battery_model(spec, endurance_min=25.0, reserve_percent=20.0)
    assert (got.endurance_min, got.reserve_percent) == (25.0, 10.0)


@pytest.mark.parametrize(
    ("endurance", "reserve", "field"),
    [
        (0.0, 20.0, "endurance_min"),
        (math.nan, 20.0, "endurance_min"),
        (25.0, 100.0, "reserve_percent"),
        (25.0, -1.0, "reserve_percent"),
    ],
)
def test_a_bad_battery_model_names_its_field(endurance: float, reserve: float, field: str) -> None:
    """ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        BatteryModel(endurance, reserve)


# -- the schedule -----------------------------------------------------------------------------

FRAME = LocalFrame(Origin(HOME.lat, HOME.lon, HOME.alt_amsl_m))
GUARDS = ((200.0, 0.0), (0.0, 200.0))  # east, north of the origin


def _mission(vehicles: tuple[str, ...]) -> ReliefMission:
    return ReliefMission(
        mission=1,
        seq=3,
        revision=0,
        frame=FRAME,
        vehicles=vehicles,
        robots=2,
        altitude_m=30.0,
        guards=(("d1", *GUARDS[0]), ("d2", *GUARDS[1])),
    )


def _vehicle(
    vid: str, percent: float, *, guard: int | None = None, held: str | None = None
) -> VehicleNow:
    home = offset_position(HOME, north_m=-10.0, east_m=10.0 * int(vid[1:]))
    if guard is None:
        where, in_air, dispatch = home, False, "idle"
    else:
        east, north = GUARDS[guard]
        where, in_air, dispatch = offset_position(HOME, north, east, 30.0), True, "arrived"
    t = Telemetry(vid, position=where, in_air=in_air, battery_percent=percent, home=home)
    return VehicleNow(vid, t, MODEL, 10.0, 3.0, 3.0, 2.0, home, dispatch=dispatch, held=held)


def _schedule(*vehicles: VehicleNow) -> tuple[ReliefPublic, ReliefPlan | None]:
    mission = _mission(tuple(v.vehicle for v in vehicles))
    return relief_schedule(
        mission, {v.vehicle: v for v in vehicles}, now_s=NOW, horizon_s=3600.0, swap_s=600.0
    )


def test_a_low_guard_is_relieved_by_a_spare_launched_before_its_reserve() -> None:
    """d1 on station at 30 % (10 % above its reserve: 150 s), d2 at 90 %, d3 and d4 ready:
    the first order sends a spare to d1's guard, launched before d1 is at its reserve, and
    d1's line says when that is."""
    public, plan = _schedule(
        _vehicle("d1", 30.0, guard=0), _vehicle("d2", 90.0, guard=1),
        _vehicle("d3", 100.0), _vehicle("d4", 100.0),
    )  # fmt: skip
    assert plan is not None
    states = {v.vehicle: v.state for v in public.vehicles}
    assert states == {"d1": "on_station", "d2": "on_station", "d3": "ready", "d4": "ready"}
    first = public.orders[0]
    assert (first.guard, first.relieves) == (0, "d1") and first.vehicle in ("d3", "d4")
    d1 = next(v for v in public.vehicles if v.vehicle == "d1")
    assert d1.remaining_s == pytest.approx(150.0) and d1.reserve_at is not None
    assert first.launch_at < first.arrival_at <= first.leave_by < d1.reserve_at
    assert d1.leave_by == first.leave_by
    assert public.guards_kept == 2 and not public.short


def test_a_vehicle_flying_out_is_no_shortfall_and_leaves_by_from_its_guard() -> None:
    """d1 half-way to its guard (dispatch flying): shown flying out, the schedule not short
    for it, and its leave-by counted with the flight home from its guard, not from here."""
    d1 = _vehicle("d1", 90.0, guard=0)
    halfway = offset_position(HOME, north_m=0.0, east_m=100.0, up_m=30.0)
    d1 = replace(d1, dispatch="flying", telemetry=replace(d1.telemetry, position=halfway))
    fleet = (d1, _vehicle("d2", 90.0, guard=1), _vehicle("d3", 100.0), _vehicle("d4", 100.0))
    public, plan = _schedule(*fleet)
    assert plan is not None and not public.short and public.guards_kept == 2
    line = next(v for v in public.vehicles if v.vehicle == "d1")
    assert line.state == "flying_out" and (line.note or "").startswith("on station in about")
    assert line.leave_by is not None and line.remaining_s is not None
    # 200 m east of the origin to d1's home 10 m east, 10 m south, at 10 m/s and 3 m/s^2, the
    # leg DETOUR times the straight line
    back = float(flight_times_s(np.array(GUARDS[0]), np.array([10.0, -10.0]),
                                speed_m_s=10.0, accel_m_s2=3.0, detour=DETOUR)[0, 0])  # fmt: skip
    landing = public.times.landing_s
    want = NOW + line.remaining_s - back - landing
    assert line.leave_by.timestamp() == pytest.approx(want, abs=1.0)


def test_a_lost_spare_gives_its_order_to_the_next() -> None:
    """The spare that had the order marked lost: unavailable, and another spare relieves d1."""
    fleet = [_vehicle("d1", 30.0, guard=0), _vehicle("d2", 90.0, guard=1)]
    public, _ = _schedule(*fleet, _vehicle("d3", 100.0), _vehicle("d4", 100.0))
    chosen = public.orders[0].vehicle
    spares = {"d3", "d4"}
    rest = [_vehicle(v, 100.0, held="lost" if v == chosen else None) for v in sorted(spares)]
    after, _ = _schedule(*fleet, *rest)
    first = after.orders[0]
    assert (first.relieves, first.vehicle) == ("d1", (spares - {chosen}).pop())
    line = next(v for v in after.vehicles if v.vehicle == chosen)
    assert (line.state, line.note) == ("unavailable", "lost")
    assert all(o.vehicle != chosen for o in after.orders)


def test_without_spares_the_schedule_says_it_is_short_and_from_when() -> None:
    """Two guards, two vehicles: when the first runs out nobody relieves it: short, fewer
    guards kept, a message naming the guards and the time."""
    public, plan = _schedule(_vehicle("d1", 30.0, guard=0), _vehicle("d2", 90.0, guard=1))
    assert plan is not None
    assert public.short and public.guards_kept < 2
    assert public.short_from is not None and public.gaps
    assert "cannot keep 2 guards up from" in (public.message or "")


def test_a_landed_vehicle_with_a_low_battery_is_being_swapped() -> None:
    """On the ground under half a fresh battery: swapping; an unknown battery: unavailable."""
    public, _ = _schedule(
        _vehicle("d1", 90.0, guard=0), _vehicle("d2", 90.0, guard=1),
        _vehicle("d3", 40.0), replace(_vehicle("d4", 100.0), telemetry=Telemetry("d4")),
    )  # fmt: skip
    lines = {v.vehicle: v for v in public.vehicles}
    assert lines["d3"].state == "swapping"
    assert (lines["d4"].state, lines["d4"].note) == ("unavailable", "battery unknown")


def test_only_material_changes_are_news() -> None:
    """The same schedule a second later is not news; the next launch moving by MOVE_S, or
    another vehicle in the first order, is."""
    fleet = [_vehicle("d1", 30.0, guard=0), _vehicle("d2", 90.0, guard=1), _vehicle("d3", 100.0)]
    public, _ = _schedule(*fleet)
    assert material_change(None, public)
    assert not material_change(public, public)
    first = public.orders[0]

    def shifted(seconds: float) -> ReliefPublic:
        moved = first.model_copy(update={"launch_at": first.launch_at + timedelta(seconds=seconds)})
        return public.model_copy(update={"orders": [moved, *public.orders[1:]]})

    assert not material_change(public, shifted(MOVE_S / 2))
    assert material_change(public, shifted(MOVE_S + 1))
    other = first.model_copy(update={"vehicle": "d9"})
    changed = public.model_copy(update={"orders": [other, *public.orders[1:]]})
    assert material_change(public, changed)


def test_take_off_and_landing_count_the_transit_climb() -> None:
    """Vehicles take off to a transit layer above the guards (50 m over a 30 m guard): the
    take-off is the climb there at 3 m/s, the descent onto the guard at 2 m/s and the arming;
    the landing the descent from the layer and the touch-down. Counted from the guard height
    alone, a relief came late on ArduCopter SITL."""
    vehicles = (_vehicle("d1", 90.0, guard=0), _vehicle("d2", 90.0, guard=1), _vehicle("d3", 100.0))
    mission = replace(_mission(("d1", "d2", "d3")), transit_m=50.0)
    public, _ = relief_schedule(
        mission, {v.vehicle: v for v in vehicles}, now_s=NOW, horizon_s=3600.0, swap_s=600.0
    )
    assert public.times.takeoff_s == pytest.approx(ARM_S + 50.0 / 3.0 + 20.0 / 2.0, abs=0.1)
    assert public.times.landing_s == pytest.approx(TOUCHDOWN_S + 20.0 / 3.0 + 50.0 / 2.0, abs=0.1)
    plain, _ = _schedule(*vehicles)
    assert plain.times.takeoff_s == pytest.approx(ARM_S + 30.0 / 3.0, abs=0.1)
