"""Safety gate: geofence, keep-out, altitude band and separation refusals, each with its reason."""

from __future__ import annotations

import math
import re
import time
from typing import Any

import pytest

from fleet.altitude import offset_position
from fleet.errors import FleetError, SafetyViolation
from fleet.safety import KeepOut, SafetyConfig, SafetyGate, SafetyRule
from fleet.types import GeoPosition, GotoTarget

GROUND = GeoPosition(lat=47.397742, lon=8.545594, alt_amsl_m=488.0)


def at(north_m: float, east_m: float, alt_above_ground_m: float = 30.0) -> GeoPosition:
    return offset_position(GROUND, north_m=north_m, east_m=east_m, up_m=alt_above_ground_m)


def goto(north_m: float, east_m: float, alt_above_ground_m: float = 30.0) -> GotoTarget:
    return GotoTarget(position=at(north_m, east_m, alt_above_ground_m), yaw_deg=90.0)


def square(center_n: float, center_e: float, half_m: float) -> tuple[tuple[float, float], ...]:
    corners = [(-1, -1), (-1, 1), (1, 1), (1, -1)]
    points = [at(center_n + dn * half_m, center_e + de * half_m) for dn, de in corners]
    return tuple((p.lat, p.lon) for p in points)


def config(**overrides: Any) -> SafetyConfig:
    fields: dict[str, Any] = {
        "geofence": square(0.0, 0.0, 200.0),
        "ground_amsl_m": GROUND.alt_amsl_m,
        "min_alt_m": 10.0,
        "max_alt_m": 120.0,
        "min_separation_m": 8.0,
        "keep_outs": (KeepOut("town-hall", square(60.0, 60.0, 20.0)),),
    }
    fields.update(overrides)
    return SafetyConfig(**fields)


GATE = SafetyGate(config())


def metres_in(reason: str, before: str) -> float:
    match = re.search(r"([0-9.]+) m " + re.escape(before), reason)
    assert match, f"no '<x> m {before}' in {reason!r}"
    return float(match.group(1))


@pytest.mark.parametrize(
    "target",
    [
        goto(0.0, 0.0),
        goto(199.0, -199.0),
        goto(60.0, 85.0),  # 5 m east of the keep-out's edge
        goto(0.0, 0.0, 10.0),  # exactly the minimum
        goto(0.0, 0.0, 120.0),  # exactly the maximum
    ],
)
def test_targets_within_every_limit_are_accepted(target: GotoTarget) -> None:
    """Inside the fence, outside keep-outs, within the altitude band: no violation."""
    assert GATE.check("d1", target) is None


@pytest.mark.parametrize(
    ("target", "rule", "phrase", "by_m"),
    [
        (goto(250.0, 0.0), SafetyRule.GEOFENCE, "outside the geofence", 50.0),
        (goto(0.0, -212.5), SafetyRule.GEOFENCE, "outside the geofence", 12.5),
        (goto(60.0, 60.0), SafetyRule.KEEP_OUT, "inside keep-out 'town-hall'", 20.0),
        (goto(45.0, 60.0), SafetyRule.KEEP_OUT, "inside keep-out 'town-hall'", 5.0),
        (goto(0.0, 0.0, 4.0), SafetyRule.MIN_ALTITUDE, "below the minimum of 10.0 m", 6.0),
        (goto(0.0, 0.0, -3.0), SafetyRule.MIN_ALTITUDE, "below the minimum of 10.0 m", 13.0),
        (goto(0.0, 0.0, 150.0), SafetyRule.MAX_ALTITUDE, "above the maximum of 120.0 m", 30.0),
        # several rules broken: the first in documented order is reported
        (goto(300.0, 0.0, 500.0), SafetyRule.GEOFENCE, "outside the geofence", 100.0),
        (goto(60.0, 60.0, 1.0), SafetyRule.KEEP_OUT, "inside keep-out 'town-hall'", 20.0),
    ],
)
def test_static_violations_are_refused_with_rule_and_margin(
    target: GotoTarget, rule: SafetyRule, phrase: str, by_m: float
) -> None:
    """Each broken rule is a SafetyViolation naming the rule and by how many metres."""
    violation = GATE.check("d4", target)
    assert isinstance(violation, SafetyViolation)
    assert isinstance(violation, FleetError)
    assert violation.vehicle_id == "d4"
    assert violation.rule == rule
    assert phrase in violation.reason
    assert metres_in(violation.reason, phrase) == pytest.approx(by_m, abs=0.1)
    assert str(violation).startswith(f"d4: goto refused by safety gate ({rule.value})")


def test_a_keep_out_with_a_ceiling_is_overflown_above_it_only() -> None:
    """A low building (ceiling 25 m above ground) may be overflown at 30 m, not at 20 m; a
    building without a ceiling is refused at any altitude; among thousands, the right one is
    named."""
    low = KeepOut("low", square(60.0, -60.0, 20.0), ceiling_amsl_m=GROUND.alt_amsl_m + 25.0)
    many = tuple(KeepOut(f"b{i}", square(-150.0 + 3.0 * i, -150.0, 1.0)) for i in range(2000))
    gate = SafetyGate(config(keep_outs=(KeepOut("tall", square(60.0, 60.0, 20.0)), low, *many)))
    assert gate.check("d1", goto(60.0, -60.0, 30.0)) is None
    refused = gate.check("d1", goto(60.0, -60.0, 20.0))
    assert refused is not None and refused.rule == SafetyRule.KEEP_OUT
    assert "keep-out 'low' below its ceiling" in refused.reason
    tall = gate.check("d1", goto(60.0, 60.0, 110.0))
    assert tall is not None and "keep-out 'tall'" in tall.reason
    far = gate.check("d1", goto(-150.0 + 3.0 * 1234, -150.0, 30.0))
    assert far is not None  # outside the geofence, past every keep-out
    inside = gate.check("d1", goto(-150.0 + 3.0 * 77, -150.0, 30.0))
    assert inside is not None and "keep-out 'b77'" in inside.reason


def test_altitude_limits_are_above_the_ground_reference_not_amsl() -> None:
    """30 m above a 488 m ground is 518 m AMSL: allowed, whereas 518 m above ground is not."""
    assert GATE.check_altitude("d1", 518.0) is None
    violation = GATE.check_altitude("d1", 488.0 + 518.0)
    assert violation is not None and violation.rule == SafetyRule.MAX_ALTITUDE
    assert "518.0 m above ground (1006.0 m AMSL)" in violation.reason


def test_batch_separation_refuses_the_later_of_two_close_targets() -> None:
    """Two batch targets 5 m apart: the first keeps its slot, the second is refused by 3 m."""
    refused = GATE.check_batch({"d1": goto(0.0, 0.0), "d2": goto(0.0, 5.0), "d3": goto(0.0, 20.0)})
    assert set(refused) == {"d2"}
    violation = refused["d2"]
    assert violation.rule == SafetyRule.SEPARATION
    assert "5.0 m (horizontal) from d1's target in this batch" in violation.reason
    assert "3.0 m short of the minimum separation of 8.0 m" in violation.reason
    assert violation.other == "d1"  # who it keeps d2 from: a pilot waits for that vehicle


def test_separation_is_horizontal_so_stacking_vertically_is_refused() -> None:
    """Same lat/lon, 50 m apart in height: still too close (the documented horizontal rule)."""
    refused = GATE.check_batch({"d1": goto(10.0, 10.0, 20.0), "d2": goto(10.0, 10.0, 70.0)})
    assert set(refused) == {"d2"}
    assert "0.0 m (horizontal)" in refused["d2"].reason


def test_with_vertical_separation_targets_on_other_layers_are_separated() -> None:
    """Opt-in layering: 10 m apart in height passes (to float precision), 9 m does not."""
    gate = SafetyGate(config(min_separation_m=10.0, vertical_separation_m=10.0))
    layered = {"d1": goto(10.0, 10.0, 30.0), "d2": goto(10.0, 10.0, 40.0), "d3": goto(10, 10, 50)}
    assert gate.check_batch(layered) == {}
    too_close = gate.check_batch({"d1": goto(10.0, 10.0, 30.0), "d2": goto(12.0, 10.0, 39.0)})
    assert set(too_close) == {"d2"}
    assert "2.0 m (horizontal)" in too_close["d2"].reason
    current = {"d4": at(10.0, 10.0, 40.0)}
    assert set(gate.check_batch({"d1": goto(10.0, 10.0, 40.0)}, current)) == {"d1"}


def test_batch_targets_are_checked_against_current_targets_outside_the_batch() -> None:
    """A vehicle not in the batch holds its current target; a new target next to it is refused."""
    refused = GATE.check_batch(
        {"d1": goto(100.0, 0.0), "d2": goto(-50.0, 0.0)},
        current_targets={"d5": at(102.0, 0.0), "d1": at(-150.0, 0.0)},
    )
    assert set(refused) == {"d1"}
    assert "2.0 m (horizontal) from d5's current target" in refused["d1"].reason


def test_a_vehicle_may_move_next_to_its_own_current_target() -> None:
    """The vehicle's own current target is not an obstacle to its new one."""
    assert GATE.check_batch({"d1": goto(1.0, 0.0)}, current_targets={"d1": at(0.0, 0.0)}) == {}


def test_refused_vehicle_keeps_its_current_target_which_then_blocks_others() -> None:
    """d1 is refused (keep-out), so it stays at its current target, which refuses d2 there."""
    refused = GATE.check_batch(
        {"d1": goto(60.0, 60.0), "d2": goto(-30.0, 3.0)},
        current_targets={"d1": at(-30.0, 0.0), "d2": at(150.0, 150.0)},
    )
    assert refused["d1"].rule == SafetyRule.KEEP_OUT
    assert refused["d2"].rule == SafetyRule.SEPARATION
    assert "from d1's current target" in refused["d2"].reason


def test_separation_refusal_cascades_until_stable() -> None:
    """d2 is refused for crowding d1; d2 staying put then crowds d3's new target."""
    refused = GATE.check_batch(
        {"d1": goto(0.0, 0.0), "d2": goto(0.0, 4.0), "d3": goto(80.0, 2.0)},
        current_targets={"d2": at(80.0, 0.0)},
    )
    assert set(refused) == {"d2", "d3"}
    assert "from d1's target in this batch" in refused["d2"].reason
    assert "from d2's current target" in refused["d3"].reason


def test_a_vehicle_with_two_possible_targets_blocks_both() -> None:
    """An unconfirmed goto leaves two claims; a new target near either one is refused."""
    claims = {"d9": (at(0.0, 0.0), at(100.0, 100.0))}
    refused = GATE.check_batch(
        {"d1": goto(3.0, 0.0), "d2": goto(100.0, 104.0), "d3": goto(-50.0, 50.0)},
        current_targets=claims,
    )
    assert set(refused) == {"d1", "d2"}
    assert "3.0 m (horizontal) from d9's possible current target" in refused["d1"].reason
    assert "4.0 m (horizontal) from d9's possible current target" in refused["d2"].reason


def test_zero_separation_disables_the_rule() -> None:
    """min_separation_m = 0 lets targets coincide."""
    gate = SafetyGate(config(min_separation_m=0.0))
    assert gate.check_batch({"d1": goto(0.0, 0.0), "d2": goto(0.0, 0.0)}) == {}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"geofence": square(0.0, 0.0, 50.0)[:2]}, "at least 3"),
        ({"geofence": ((95.0, 8.0), (47.0, 8.1), (47.1, 8.0))}, "lat must be in"),
        ({"min_alt_m": 50.0, "max_alt_m": 40.0}, "min_alt_m must be below max_alt_m"),
        ({"min_separation_m": -1.0}, "min_separation_m must be >= 0"),
        ({"vertical_separation_m": 0.0}, "vertical_separation_m must be finite and > 0"),
        ({"ground_amsl_m": math.nan}, "ground_amsl_m must be finite"),
        (
            {"keep_outs": (KeepOut("a", square(0, 0, 5)), KeepOut("a", square(50, 50, 5)))},
            "unique",
        ),
    ],
)
def test_config_refuses_bad_limits(overrides: dict[str, Any], message: str) -> None:
    """Each inconsistent limit is a ValueError naming it."""
    with pytest.raises(ValueError, match=message):
        config(**overrides)


def test_gate_refuses_a_self_intersecting_geofence() -> None:
    """A bow-tie geofence has no inside: building the gate fails, naming the polygon."""
    a, b, c, d = square(0.0, 0.0, 100.0)
    with pytest.raises(ValueError, match="geofence is not a valid polygon"):
        SafetyGate(config(geofence=(a, c, b, d), keep_outs=()))


def test_a_24_vehicle_batch_is_checked_quickly() -> None:
    """The gate is cheap enough to run before every batch (24 targets well under 100 ms)."""
    targets = {f"d{i}": goto(-150.0 + 12.0 * i, -100.0 + 3.0 * i) for i in range(24)}
    current = {f"d{i}": at(150.0, -150.0 + 10.0 * i) for i in range(24)}
    start = time.perf_counter()
    refused = GATE.check_batch(targets, current_targets=current)
    elapsed = time.perf_counter() - start
    assert refused == {}
    assert elapsed < 0.1
