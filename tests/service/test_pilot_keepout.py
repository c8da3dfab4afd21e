"""The pilot never builds a goto target inside a keep-out (a footprint below its ceiling).

A stub controller stands in for the dispatcher (the :class:`~service.dispatch.pilot.Controller`
protocol): its fleet is a telemetry snapshot a test sets, its ``command`` runs the mission's
safety gate and records what would have been sent. The footprints are real (the mission's
gate and :class:`~service.dispatch.gate.Footprints`): a tower of unknown height (a keep-out at
every altitude) and a building whose ceiling lies between the two lowest transit layers.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any

import numpy as np

from fleet.manager import Fleet
from fleet.safety import SafetyGate, SafetyRule
from fleet.types import (
    CommandOutcome,
    GeoPosition,
    HealthState,
    Performance,
    Telemetry,
)
from service.dispatch import DispatchConfig
from service.dispatch.airspace import XYZ, Airspace
from service.dispatch.gate import Footprints, mission_gate
from service.dispatch.layers import mission_layers
from service.dispatch.pilot import FlightOrder, Pilot
from service.dispatch.transit_camera import WatchYaw
from service.frames import LocalFrame
from service.schemas import CommandResultPublic, MissionPublic

ORIGIN = (47.3977, 8.5456, 488.0)
FRAME = LocalFrame.at(*ORIGIN)
VID = "d1"
#: unknown height: a keep-out at every altitude
TOWER = [(40.0, 40.0), (80.0, 40.0), (80.0, 80.0), (40.0, 80.0)]
#: 38 m: ceiling 488 + 38 + 5 = 531 m AMSL, between layer 1 (528) and layer 2 (538)
ROOF = [(-80.0, 40.0), (-40.0, 40.0), (-40.0, 80.0), (-80.0, 80.0)]
FENCE = [(-200.0, -100.0), (200.0, -100.0), (200.0, 250.0), (-200.0, 250.0)]
PERF = Performance(
    cruise_m_s=10.0,
    climb_m_s=3.0,
    descent_m_s=2.0,
    accel_m_s2=3.0,
    accel_z_m_s2=2.0,
    takeoff_m_s=2.0,
)


def geo(east: float, north: float, alt: float) -> GeoPosition:
    lon, lat = FRAME.to_lonlat(np.array([[east, north]], dtype=float))[0]
    return GeoPosition(float(lat), float(lon), alt)


def ring(points: list[tuple[float, float]]) -> list[list[float]]:
    out: list[list[float]] = FRAME.to_lonlat(np.array([*points, points[0]], dtype=float)).tolist()
    return out


def mission() -> MissionPublic:
    def building(points: list[tuple[float, float]], props: dict[str, Any]) -> dict[str, Any]:
        return {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [ring(points)]},
            "properties": props,
        }

    return MissionPublic.model_validate(
        {
            "id": 1,
            "created_at": datetime.now(UTC),
            "name": "keep-out test",
            "origin": {"lat": ORIGIN[0], "lon": ORIGIN[1], "ground_alt_amsl_m": ORIGIN[2]},
            "buildings": {
                "type": "FeatureCollection",
                "features": [building(TOWER, {}), building(ROOF, {"height": 38.0})],
            },
            "geofence": {"type": "Polygon", "coordinates": [ring(FENCE)]},
            "vehicles": [VID, "d2"],
            "robots": 2,
            "candidates": 64,
            "camera": {"range_m": 100.0, "altitude_m": 30.0},
            "min_separation_m": 10.0,
            "clearance_m": 5.0,
        }
    )


MISSION = mission()
CONFIG = DispatchConfig(corner_lookahead_max_m=0.0, poll_s=0.01, airspace_wait_s=30.0)
GATE = mission_gate(MISSION, CONFIG)
FOOTPRINTS = Footprints(MISSION)
LAYERS = mission_layers(MISSION, CONFIG)
GUARD_ALT = LAYERS.guard_amsl_m
LAYER_1 = LAYERS.altitude(1)
LAYER_2 = LAYERS.altitude(2)


class StubFleet:
    """Telemetry a test sets; one vehicle of known performance."""

    def __init__(self, position: GeoPosition) -> None:
        self.position = position
        self.vehicle_ids = [VID]

    def telemetry(self, vehicle_id: str | None = None) -> dict[str, Telemetry]:
        t = Telemetry(VID, position=self.position, armed=True, in_air=True)
        return {VID: t}

    def performance(self, vehicle_id: str) -> Performance:
        return PERF

    def health(self, vehicle_id: str) -> HealthState:
        return HealthState.CONNECTED

    def current_targets(self) -> dict[str, tuple[GeoPosition, ...]]:
        return {}


class StubController:
    """What a pilot needs of its dispatcher; ``command`` runs the gate, records the gotos."""

    def __init__(self, position: GeoPosition) -> None:
        self.config = CONFIG
        self.airspace = Airspace()
        self.stub = StubFleet(position)
        self.fleet: Fleet = self.stub  # type: ignore[assignment]
        #: (where the vehicle was, the goto's payload, the gate's refusal or None)
        self.gotos: list[tuple[GeoPosition, dict[str, Any], str | None]] = []
        self.sent = asyncio.Event()
        self.watch_yaw: WatchYaw | None = None  # nobody watches: every goto its guard's yaw

    def live_positions(self, exclude: str | None = None) -> dict[str, XYZ]:
        return {}

    def vertical_destination(self, vehicle_id: str, here: GeoPosition) -> float | None:
        return None

    def waiting_for(self, vehicle_id: str) -> str | None:
        return None  # one vehicle: nobody to wait for

    def refused_for(self, vehicle_id: str) -> str | None:
        return None  # nor to be refused for

    async def command(
        self,
        order: FlightOrder,
        command: str,
        payload: dict[str, Any],
        send: Callable[[Fleet], Awaitable[CommandOutcome | dict[str, CommandOutcome]]],
        *,
        gate: SafetyGate | None = None,
    ) -> CommandOutcome:
        target = GeoPosition(payload["lat"], payload["lon"], payload["alt_amsl_m"])
        refusal = GATE.check(VID, target)
        self.gotos.append((self.stub.position, payload, None if refusal is None else str(refusal)))
        self.sent.set()
        if refusal is not None:
            return CommandOutcome(
                VID, command, ok=False, error=str(refusal), error_type="SafetyViolation"
            )
        return CommandOutcome(VID, command, ok=True)

    def publish_vehicle(
        self, order: FlightOrder, status: str, result: CommandResultPublic | None
    ) -> None:
        pass

    async def hold_after_failure(self, order: FlightOrder, result: CommandResultPublic) -> None:
        pass


def order(path: list[GeoPosition], layer_amsl_m: float) -> FlightOrder:
    loop = asyncio.get_running_loop()
    return FlightOrder(
        mission_id=1,
        seq=2,
        revision=0,
        vehicle_id=VID,
        path=path,
        yaw_deg=0.0,
        guard_amsl_m=GUARD_ALT,
        layer_amsl_m=layer_amsl_m,
        min_separation_m=10.0,
        gate=GATE,
        footprints=FOOTPRINTS,
        first=loop.create_future(),
    )


async def motions_from(
    here: GeoPosition, path: list[GeoPosition], layer_amsl_m: float
) -> list[Any]:
    """The motions a pilot builds from ``here`` for an order along ``path`` on that layer."""
    pilot = Pilot(StubController(here), VID)
    try:
        return pilot._motions(order(path, layer_amsl_m), here)
    finally:
        await pilot.close()


def keep_out_refusals(targets: list[GeoPosition]) -> list[str]:
    refusals = [GATE.check(VID, t) for t in targets]
    return [str(r) for r in refusals if r is not None and r.rule == SafetyRule.KEEP_OUT]


def test_the_scene_puts_the_roofs_ceiling_between_the_two_lowest_layers() -> None:
    # what the tests below rely on: over the roof, layer 2 is allowed and layer 1 is not
    assert LAYER_1 < ORIGIN[2] + 38.0 + 5.0 < LAYER_2
    assert not keep_out_refusals([geo(-60.0, 60.0, LAYER_2)])
    assert keep_out_refusals([geo(-60.0, 60.0, LAYER_1)])
    assert keep_out_refusals([geo(60.0, 60.0, LAYER_2)])  # the tower: every altitude


async def test_a_vehicle_over_a_roof_replanned_to_a_lower_layer_leaves_it_level_first() -> None:
    """Over the roof on layer 2 (above its ceiling), re-planned onto layer 1 (below it): the
    descent is not made where the vehicle is but at the path's first waypoint, north of the
    roof, after a level leg at the altitude it holds."""
    here = geo(-60.0, 60.0, LAYER_2)
    out = geo(-60.0, 100.0, GUARD_ALT)  # 20 m north of the roof
    guard = geo(-60.0, 130.0, GUARD_ALT)
    motions = await motions_from(here, [here, out, guard], LAYER_1)
    targets = [m.target for m in motions]
    assert keep_out_refusals(targets) == [], [(m.what, m.target) for m in motions]
    assert motions[0].what == "leg"
    assert math.isclose(motions[0].target.alt_amsl_m, LAYER_2)
    assert motions[1].what == "descent"
    assert math.isclose(motions[1].target.alt_amsl_m, LAYER_1)
    assert motions[1].target.lat == out.lat and motions[1].target.lon == out.lon
    assert motions[-1].final and motions[-1].target == guard


async def test_over_a_tower_of_unknown_height_even_a_climb_waits_for_the_first_waypoint() -> None:
    """A building of unknown height has no ceiling: no altitude over it is a target, so a
    vehicle that ended up over one changes altitude only once out of it."""
    here = geo(60.0, 60.0, LAYER_1)
    out = geo(60.0, 100.0, GUARD_ALT)
    guard = geo(60.0, 130.0, GUARD_ALT)
    motions = await motions_from(here, [here, out, guard], LAYER_2)
    assert keep_out_refusals([m.target for m in motions]) == []
    assert [m.what for m in motions[:2]] == ["leg", "climb"]


async def test_a_vehicle_a_hair_out_of_the_fence_changes_altitude_inside_it() -> None:
    """0.4 m north of the fence (a leg along its edge, overshot): a climb where it is would
    be refused (the 3-hour benchmark's order failed so); it goes level to the first waypoint,
    inside, and climbs there."""
    here = geo(0.0, 250.4, GUARD_ALT)
    inside = geo(0.0, 230.0, GUARD_ALT)
    guard = geo(30.0, 230.0, GUARD_ALT)
    assert GATE.check(VID, here) is not None
    motions = await motions_from(here, [here, inside, guard], LAYER_1)
    assert [GATE.check(VID, m.target) for m in motions] == [None] * len(motions)
    assert [m.what for m in motions[:2]] == ["leg", "climb"]
    assert (motions[1].target.lat, motions[1].target.lon) == (inside.lat, inside.lon)


async def test_a_vertical_move_clear_of_the_footprints_is_still_made_where_the_vehicle_is() -> None:
    # the usual case is unchanged: a climb at the vehicle's position, then the legs
    here = geo(0.0, 0.0, GUARD_ALT)
    guard = geo(0.0, 30.0, GUARD_ALT)
    motions = await motions_from(here, [here, guard], LAYER_1)
    assert motions[0].what == "climb"
    assert (motions[0].target.lat, motions[0].target.lon) == (here.lat, here.lon)


async def test_a_partial_goal_is_never_placed_inside_a_keep_out() -> None:
    """The clear part of a segment across the tower ends inside it (another vehicle holds
    near the far side): the partial goal backs off to a point the gate accepts, short of
    the tower, instead of one the gate refuses (which would fail the order)."""
    here = geo(20.0, 60.0, LAYER_1)
    target = geo(100.0, 60.0, LAYER_1)
    controller = StubController(here)
    blocker = controller.airspace.xyz(geo(80.0, 60.0, LAYER_1))
    controller.airspace.reserve("d2", blocker, blocker, "position")
    pilot = Pilot(controller, VID)
    try:
        goal, why = pilot._clear_goal(order([here, target], LAYER_1), here, target)
    finally:
        await pilot.close()
    assert why is not None  # the segment is not clear: a partial goal
    assert goal is not None and goal is not target
    assert GATE.check(VID, goal) is None, GATE.check(VID, goal)
    east, _ = FRAME.to_enu(np.array([goal.lon, goal.lat]))
    assert 20.0 < east < 40.0, east  # on the segment, short of the tower


async def test_a_vehicle_that_drifted_while_waiting_is_routed_again_from_where_it_is() -> None:
    """Re-planned at A, the vehicle's first leg A -> W1 is clear, but it cannot start (another
    vehicle holds next to A) and the vehicle flies on with its previous goto to B, from where
    B -> W1 would cut the tower. When the airspace clears, its goto is not B -> W1: the pilot
    routes again from B (back onto the path at its start), and every goto's straight leg
    from where the vehicle was keeps clear of the footprints."""
    a = geo(20.0, 100.0, LAYER_1)  # north of the tower
    w1 = geo(100.0, 100.0, GUARD_ALT)
    guard = geo(100.0, 130.0, GUARD_ALT)
    b = geo(20.0, 40.0, LAYER_1)  # west of the tower: B -> W1 crosses it
    assert FOOTPRINTS.leg_is_clear(a, w1) and not FOOTPRINTS.leg_is_clear(b, w1)
    controller = StubController(a)
    blocker = controller.airspace.xyz(geo(25.0, 100.0, LAYER_1))
    controller.airspace.reserve("d2", blocker, blocker, "position")
    pilot = Pilot(controller, VID)
    try:
        pilot.assign(order([a, w1, guard], LAYER_1))
        # not even a step of A -> W1 is clear: the pilot waits, no goto sent
        await asyncio.wait_for(_until(lambda: pilot._waiting is not None), 5.0)
        assert controller.gotos == []
        controller.stub.position = b
        controller.airspace.release("d2")
        await asyncio.wait_for(_until(lambda: _full_goto_after(controller, b)), 5.0)
    finally:
        await pilot.close()
    assert controller.gotos
    for where, payload, refusal in controller.gotos:
        goal = GeoPosition(payload["lat"], payload["lon"], payload["alt_amsl_m"])
        assert refusal is None, refusal
        assert FOOTPRINTS.leg_is_clear(where, goal), (where, payload)


def _full_goto_after(controller: StubController, where: GeoPosition) -> bool:
    return any(w == where and not p["partial"] for w, p, _ in controller.gotos)


async def _until(predicate: Callable[[], bool]) -> None:
    while not predicate():
        await asyncio.sleep(0.01)


async def test_the_way_back_onto_the_path_over_a_roof_keeps_the_altitude_it_holds() -> None:
    """Planned while over the roof on layer 2, the vehicle flew on south of it; re-planned
    onto layer 1, its way goes back onto the path at the path's start (the leg from here to
    the next waypoint crosses the roof), a spot inside the roof's keep-out on layer 1: it flies
    back at layer 2, the altitude it holds, and descends to layer 1 at the first waypoint
    north of the roof (a Munich run had a goto refused 1.6 m inside a keep-out)."""
    start = geo(-60.0, 60.0, LAYER_2)  # where it was when planned
    here = geo(-60.0, 28.0, LAYER_2)  # flown on south of the roof since
    out = geo(-60.0, 100.0, GUARD_ALT)
    guard = geo(-60.0, 130.0, GUARD_ALT)
    motions = await motions_from(here, [start, out, guard], LAYER_1)
    described = [(m.what, m.target) for m in motions]
    assert keep_out_refusals([m.target for m in motions]) == [], described
    assert [m.what for m in motions[:3]] == ["leg", "leg", "descent"], described
    assert all(math.isclose(m.target.alt_amsl_m, LAYER_2) for m in motions[:2])
    assert motions[1].target.lat == out.lat and motions[1].target.lon == out.lon
    assert math.isclose(motions[2].target.alt_amsl_m, LAYER_1)
    assert motions[-1].final and motions[-1].target == guard
