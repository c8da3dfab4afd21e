"""The airspace reservations: what lies behind a flying vehicle is free, clear parts of moves."""

from __future__ import annotations

import math

import pytest

from service.dispatch import PREFIX_BISECTIONS, Airspace

SEP = 10.0


def test_a_leg_being_flown_frees_the_airspace_behind_the_vehicle() -> None:
    """B flies east along y = 0 and is at x = 60: a climb at x = 20 is clear, at x = 80 not;
    without B's live position the whole leg counts."""
    air = Airspace()
    air.reserve("b", (0.0, 0.0, 50.0), (100.0, 0.0, 50.0), "leg")
    behind = ((20.0, 0.0, 30.0), (20.0, 0.0, 60.0))
    ahead = ((80.0, 0.0, 30.0), (80.0, 0.0, 60.0))
    live = {"b": (60.0, 0.0, 50.0)}
    assert air.conflict("a", *behind, SEP, live) is None
    why = air.conflict("a", *ahead, SEP, live)
    assert why is not None and "b's leg" in str(why) and why.vehicle_id == "b"
    assert air.conflict("a", *behind, SEP, {}) is not None


def test_the_live_position_still_counts_behind_the_leg() -> None:
    """A vehicle off its segment is avoided where it is, even if the rest of its leg is clear."""
    air = Airspace()
    air.reserve("b", (0.0, 0.0, 50.0), (100.0, 0.0, 50.0), "leg")
    live = {"b": (60.0, 8.0, 50.0)}
    why = air.conflict("a", (60.0, 30.0, 50.0), (60.0, 12.0, 50.0), SEP, live)
    assert why is not None


def test_clear_fraction_stops_one_separation_short_of_a_reserved_point() -> None:
    """A 100 m leg towards a vehicle holding at x = 100: clear up to x = 90 (to the bisection's
    resolution), never past it; fully clear is 1; from inside the separation, a move closer
    is not clear at all (0)."""
    air = Airspace()
    air.reserve("b", (100.0, 0.0, 50.0), (100.0, 0.0, 50.0), "position")
    f = air.clear_fraction("a", (0.0, 0.0, 50.0), (100.0, 0.0, 50.0), SEP, {})
    assert f is not None
    reach = 100.0 * f
    assert reach <= 90.0
    assert reach >= 90.0 - 100.0 * 2.0**-PREFIX_BISECTIONS
    assert air.clear_fraction("a", (0.0, 0.0, 50.0), (0.0, 50.0, 50.0), SEP, {}) == 1.0
    assert air.clear_fraction("a", (95.0, 0.0, 50.0), (99.0, 0.0, 50.0), SEP, {}) == 0.0


def test_two_vehicles_closer_than_the_separation_may_move_apart_but_not_closer() -> None:
    """Two vehicles 9.99 m apart (targets one separation apart, held within the tolerance):
    each may move away from the other, or descend, but not towards it -- they would otherwise
    each wait for the other for ever. The same holds against a reserved point."""
    air = Airspace()
    b = (10.0, 0.0, 50.0)
    a = (0.01, 0.0, 50.0)
    live = {"b": b}
    assert air.conflict("a", a, (-40.0, 0.0, 50.0), SEP, live) is None
    assert air.conflict("a", a, (0.01, 0.0, 0.0), SEP, live) is None
    assert air.conflict("a", a, (0.01, 30.0, 50.0), SEP, live) is None
    assert air.conflict("a", a, (5.0, 0.0, 50.0), SEP, live) is not None
    assert air.conflict("a", a, (0.01, 30.0, 50.0), SEP, {}) is None
    air.reserve("b", b, b, "position")
    assert air.conflict("a", a, (0.01, 0.0, 0.0), SEP, {}) is None
    assert air.conflict("a", a, (20.0, 1.0, 50.0), SEP, {}) is not None


@pytest.mark.parametrize("other_alt", [60.0, 59.0])
def test_layers_one_separation_apart_are_clear(other_alt: float) -> None:
    """Crossing legs exactly one separation apart vertically are clear; 9 m apart they are not."""
    air = Airspace()
    air.reserve("b", (50.0, -50.0, other_alt), (50.0, 50.0, other_alt), "leg")
    why = air.conflict("a", (0.0, 0.0, 50.0), (100.0, 0.0, 50.0), SEP, {})
    assert (why is None) is math.isclose(other_alt, 60.0)


def test_restore_puts_back_the_move_a_refused_goto_did_not_replace() -> None:
    """A pilot reserves its next move before the goto; the gate refuses it: the vehicle still
    flies its previous move, so that is what the others must keep clear of again."""
    air = Airspace()
    leg = ((0.0, 0.0, 50.0), (100.0, 0.0, 50.0))
    air.reserve("b", *leg, "leg")
    flying = air.reservation("b")
    air.reserve("b", (0.0, 0.0, 50.0), (0.0, 100.0, 50.0), "leg")
    crossing = ((50.0, -20.0, 50.0), (50.0, 20.0, 50.0))
    assert air.conflict("a", *crossing, SEP, {}) is None
    air.restore("b", flying)
    assert air.reservation("b") == flying
    why = air.conflict("a", *crossing, SEP, {})
    assert why is not None and "b's leg" in str(why) and why.vehicle_id == "b"
    air.restore("b", None)
    assert air.reservation("b") is None
