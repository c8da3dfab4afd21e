"""Spares for an event (planner.endurance): hand-computed cases, bounds, the schedule as proof."""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.endurance import (
    SparesProblem,
    simulate_event,
    spares_lower_bound,
    spares_required,
    vehicle_timeline,
)
from planner.errors import PlannerInputError
from planner.relief import ReliefPlan

MIN = 60.0


def check_proof(problem: SparesProblem, plan: ReliefPlan) -> None:
    """An oracle apart from the schedule: the sorties hold every guard, on batteries they have.

    Every guard's stays cover [0, T] with each handover's overlap; every vehicle flies one
    sortie at a time, launched only once ready, and lands within its usable endurance (above
    its reserve); every relief is on station its margin and overlap before the tired one must
    leave.
    """
    t_end = problem.event_s
    by_guard: dict[int, list[tuple[float, float]]] = defaultdict(list)
    by_vehicle = defaultdict(list)
    for s in plan.sorties:
        by_guard[s.guard].append((s.arrival_s, s.departure_s))
        by_vehicle[s.vehicle].append(s)
        launch = -(problem.takeoff_s + problem.out_s) if s.launch_s is None else s.launch_s
        # The ones still up at the end land after it, still above their reserve.
        assert s.landed_s - launch <= problem.endurance_s + 1e-6, s
        assert s.departure_s <= s.leave_by_s + 1e-6, s
        assert s.ready_s - s.landed_s == pytest.approx(problem.swap_s)
    for g in range(problem.guards):
        stays = sorted(by_guard[g])
        assert stays[0][0] <= 0.0
        held_to = stays[0][1]
        for arrival, departure in stays[1:]:
            # The next one is there the overlap before the one it relieves leaves.
            assert arrival <= held_to - problem.overlap_s + 1e-6
            held_to = departure
        assert held_to >= t_end - 1e-6
    for sorties in by_vehicle.values():
        sorties.sort(key=lambda s: s.arrival_s)
        for before, after in itertools.pairwise(sorties):
            assert after.launch_s is not None and after.launch_s >= before.ready_s - 1e-6
    for order in plan.orders:
        assert order.margin_s >= problem.margin_s - 1e-6
        assert order.arrival_s - order.launch_s == pytest.approx(problem.takeoff_s + problem.out_s)
        assert order.launch_s >= -1e-9


def test_hand_computed_one_guard_one_spare() -> None:
    """S=1, 25 min batteries, 2 min each way, 10 min swap, 60 min event: one spare.

    Take-off and landing 0.5 min, overlap 1 min, no margin. On station a sortie:
    25 - 0.5 - 2 - 2 - 0.5 = 20 min; a guard is relieved every 20 - 1 = 19 min.

    - A holds from 0 and must leave by 20. B launches 16.5, on station 19; A leaves 20, is
      home 22, landed 22.5, ready 32.5.
    - B must leave by 19 + 20 = 39: A launches 35.5 (ready since 32.5), on station 38; B
      lands 41.5, ready 51.5.
    - A must leave by 58 < 60: B launches 54.5, on station 57, may stay to 77 > 60. Done.

    Two vehicles, so one spare. The bound agrees: a guard needs 1 + ceil(40 / 19) = 4 stays,
    3 overlaps, so 63 station-minutes; a vehicle gives at most 40 of them in the hour (two
    20-minute stays 15 minutes apart; three do not fit), so two are needed.

    With no spare: A leaves at 20, is back on station at 32.5 + 2.5 = 35 (15 min empty), must
    leave by 55, and is back only at 70: 20 of 60 minutes without a guard.
    """
    problem = SparesProblem(
        guards=1,
        event_s=60 * MIN,
        endurance_s=25 * MIN,
        swap_s=10 * MIN,
        out_s=2 * MIN,
        takeoff_s=0.5 * MIN,
        landing_s=0.5 * MIN,
        overlap_s=1 * MIN,
        margin_s=0.0,
    )
    result = spares_required(problem)
    assert result.spares == 1 and result.lower_bound == 1 and result.optimal
    orders = [
        (o.vehicle, o.relieves, o.launch_s / MIN, o.arrival_s / MIN) for o in result.plan.orders
    ]
    assert orders == [
        ("v2", "v1", pytest.approx(16.5), pytest.approx(19.0)),
        ("v1", "v2", pytest.approx(35.5), pytest.approx(38.0)),
        ("v2", "v1", pytest.approx(54.5), pytest.approx(57.0)),
    ]
    check_proof(problem, result.plan)
    assert result.fewer is not None
    gaps = [(g.start_s / MIN, g.end_s / MIN) for g in result.fewer.gaps]
    assert gaps == [(pytest.approx(20.0), pytest.approx(35.0)), (pytest.approx(55.0), 60.0)]
    assert result.fewer.lost_s == pytest.approx(20 * MIN)


def test_hand_computed_long_swap_needs_two_spares() -> None:
    """S=1, 25 min, 2 min each way, 30 min swap, 90 min event, no take-off/landing time.

    On station 21 min, relieved every 20 (overlap 1). A leaves 21, ready 21 + 2 + 30 = 53.
    B arrives 20, must be relieved by 40: A is not ready, so C (a second spare) arrives 40;
    A arrives 60 (ready 53), B again at 80 (ready 41 + 32 = 73) and stays to 101 > 90.
    Bound: 5 stays, 4 overlaps: 94 station-minutes; a vehicle gives at most 42 (two stays,
    34 min apart), so three vehicles. Steady state: ceil(55 / 20) = 3 vehicles per guard.
    """
    problem = SparesProblem(
        guards=1,
        event_s=90 * MIN,
        endurance_s=25 * MIN,
        swap_s=30 * MIN,
        out_s=2 * MIN,
        takeoff_s=0.0,
        landing_s=0.0,
        overlap_s=1 * MIN,
        margin_s=0.0,
    )
    assert spares_lower_bound(problem) == 2
    assert problem.steady_staggered == problem.steady_unstaggered == 2
    result = spares_required(problem)
    assert result.spares == 2
    arrivals = [(o.vehicle, o.arrival_s / MIN) for o in result.plan.orders]
    assert arrivals == [("v2", 20.0), ("v3", 40.0), ("v1", 60.0), ("v2", 80.0)]
    check_proof(problem, result.plan)


def report_problem(swap_min: float = 10.0) -> SparesProblem:
    """The issue's target: 3 h, 6 guards, 25 min batteries (10 % reserve), 2 min legs."""
    return SparesProblem(
        guards=6,
        event_s=180 * MIN,
        endurance_s=25 * MIN * 0.9,
        swap_s=swap_min * MIN,
        out_s=2 * MIN,
    )


def test_report_event_holds_with_the_count_and_not_with_one_fewer() -> None:
    """The count holds all six guards the whole 3 h; one spare fewer costs margins or guards."""
    problem = report_problem()
    result = spares_required(problem)
    check_proof(problem, result.plan)
    assert result.plan.all_held_fraction == 1.0 and result.plan.on_time
    assert result.spares >= result.lower_bound
    assert result.fewer is not None and not result.fewer.on_time


def test_stagger_beats_waves() -> None:
    """Spreading reliefs needs ceil(S P / D) vehicles, waves S ceil(P / D); the event flown
    with the staggered count and no stagger runs short."""
    problem = SparesProblem(
        guards=6, event_s=180 * MIN, endurance_s=20 * MIN, swap_s=600, out_s=120
    )
    p, d, s = problem.cycle_s, problem.relief_every_s, problem.guards
    assert problem.steady_staggered == math.ceil(s * p / d) - s
    assert problem.steady_unstaggered == s * (math.ceil(p / d) - 1)
    assert problem.steady_staggered < problem.steady_unstaggered
    result = spares_required(problem)
    assert result.stagger_s > 0
    assert result.spares < result.unstaggered
    assert not simulate_event(problem, result.spares, 0.0).on_time
    assert simulate_event(problem, result.unstaggered, 0.0).on_time


def test_a_long_event_needs_the_steady_state_count() -> None:
    """Over 12 h the finite-event count settles at the steady-state staggered one."""
    problem = SparesProblem(
        guards=3, event_s=720 * MIN, endurance_s=20 * MIN, swap_s=600, out_s=120
    )
    result = spares_required(problem)
    assert result.spares == problem.steady_staggered
    check_proof(problem, result.plan)


def _feasible(fields: dict[str, Any]) -> bool:
    """Whether the constructor takes ``fields``: some draws need the first relief before a
    spare can get there, which it refuses (tested above), and those are no event to plan."""
    try:
        SparesProblem(**fields)
    except PlannerInputError:
        return False
    return True


problems = (
    st.fixed_dictionaries(
        {
            "guards": st.integers(1, 6),
            "event_s": st.floats(10 * MIN, 240 * MIN),
            "endurance_s": st.floats(15 * MIN, 40 * MIN),
            "swap_s": st.floats(0, 40 * MIN),
            "out_s": st.floats(0, 4 * MIN),
            "back_s": st.one_of(st.none(), st.floats(0, 4 * MIN)),
            "takeoff_s": st.floats(0, 60),
            "landing_s": st.floats(0, 90),
            "overlap_s": st.floats(0, 60),
            "margin_s": st.floats(0, 60),
        }
    )
    .filter(_feasible)
    .map(lambda fields: SparesProblem(**fields))
)


@settings(max_examples=40, deadline=None)
@given(problems)
def test_any_event_the_plan_proves_the_count_and_the_bound_holds(problem: SparesProblem) -> None:
    """For any event: the plan passes the oracle, the count is at least the bound, and one
    spare fewer fails (so the count is the least the schedule can do, and below the bound
    the schedule indeed fails)."""
    result = spares_required(problem)
    check_proof(problem, result.plan)
    assert result.lower_bound <= result.spares <= result.unstaggered
    if result.fewer is not None:
        assert not result.fewer.on_time
    if result.spares == 0:
        assert problem.event_s <= problem.station_s + 1e-6


@settings(max_examples=25, deadline=None)
@given(problems)
def test_every_vehicle_is_in_one_state_at_a_time(problem: SparesProblem) -> None:
    """The timeline's spans of each vehicle tile [0, T] without overlaps."""
    plan = spares_required(problem).plan
    for spans in vehicle_timeline(plan).values():
        assert spans[0][0] == pytest.approx(0.0)
        assert spans[-1][1] == pytest.approx(problem.event_s)
        for (_, end, _), (start, _, _) in itertools.pairwise(spans):
            assert start == pytest.approx(end)
        assert {what for _, _, what in spans} <= {
            "ready",
            "flying_out",
            "on_station",
            "flying_home",
            "swapping",
        }


def test_a_short_event_needs_no_spare() -> None:
    """An event shorter than one stay is held by the first guards alone."""
    problem = SparesProblem(guards=4, event_s=10 * MIN, endurance_s=25 * MIN, swap_s=600, out_s=120)
    result = spares_required(problem)
    assert result.spares == 0 and result.lower_bound == 0 and result.fewer is None
    assert result.plan.orders == ()


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"guards": 0}, "guards"),
        ({"guards": 1.5}, "guards"),
        ({"event_s": 0.0}, "event_s"),
        ({"endurance_s": math.nan}, "endurance_s"),
        ({"swap_s": -1.0}, "swap_s"),
        ({"out_s": math.inf}, "out_s"),
        ({"back_s": -5.0}, "back_s"),
        ({"endurance_s": 5 * MIN}, "endurance_s"),  # no time left on station
        ({"out_s": 9.5 * MIN}, "endurance_s"),  # the first reliefs cannot get there in time
    ],
)
def test_bad_input_names_the_field(changes: dict[str, float], field: str) -> None:
    """Bad parameters are refused with the field at fault."""
    base = {
        "guards": 2,
        "event_s": 3600.0,
        "endurance_s": 25 * MIN,
        "swap_s": 600.0,
        "out_s": 120.0,
    }
    with pytest.raises(PlannerInputError) as err:
        SparesProblem(**{**base, **changes})  # type: ignore[arg-type]
    assert err.value.field == field


def test_spares_must_be_a_count() -> None:
    """A negative number of spares is refused."""
    with pytest.raises(PlannerInputError, match="spares"):
        simulate_event(report_problem(), -1)
