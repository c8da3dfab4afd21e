"""``/v1/fleet``: the vehicles with telemetry and health, and per-vehicle commands.

Commands (operator only) are ``hold``, ``return_to_launch``, ``land`` and ``takeoff``
(``alt_rel_m`` above home, default :data:`DEFAULT_TAKEOFF_ALT_M`; the vehicle is armed first
if needed), ``resume`` and ``ready``. Any command but ``resume`` and ``ready`` puts the
vehicle under manual control:
its pilot stops, and plans, dispatches and a failed re-plan's hold leave it alone until an
operator sends ``resume``, which hands it back to the planner. Both re-plan the missions that
use the vehicle (trigger ``manual``), so the others cover the gap or make room for it. The
answer is the command's result as a value (``ok`` false with the reason when the vehicle or
the altitude band refused it); an unknown vehicle is a 404. Every command is written to the
command log.

``ready`` tells the service that a vehicle landed after a relief has a fresh battery (or a
spare whose order failed can fly again): it is a spare again (:mod:`service.relief_flights`);
``ok`` false when the vehicle is in no such state.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request

from fleet.manager import Fleet
from fleet.types import CommandOutcome
from service.deps import AUTH_RESPONSES, ObserverDep, OperatorDep
from service.errors import NotFoundError
from service.fleet_link import FleetLink, link_of
from service.relief_flights import ATTR as FLIGHTS_ATTR
from service.relief_flights import ReliefFlights
from service.schemas import (
    CommandIn,
    CommandResultPublic,
    ErrorBody,
    FleetPublic,
    VehicleCommand,
    VehicleId,
    VehiclePublic,
)

router = APIRouter(prefix="/v1/fleet", tags=["fleet"], responses=AUTH_RESPONSES)

#: Take-off height above home when a takeoff command gives none, metres.
DEFAULT_TAKEOFF_ALT_M = 10.0

_NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "no such vehicle in the fleet"}
}

VehiclePath = Annotated[VehicleId, Path(description="vehicle id of the fleet file")]


def _link(request: Request) -> FleetLink:
    return link_of(request.app)


def _require(link: FleetLink, vehicle: str) -> None:
    if vehicle not in link.fleet.specs:
        raise NotFoundError("path.vehicle", f"no vehicle {vehicle!r} in the fleet")


@router.get("", summary="the vehicles, with telemetry and health")
def list_vehicles(_: ObserverDep, request: Request) -> FleetPublic:
    vehicles = _link(request).vehicles()
    return FleetPublic(data=vehicles, count=len(vehicles))


@router.get("/{vehicle}", summary="one vehicle", responses=_NOT_FOUND)
def read_vehicle(_: ObserverDep, vehicle: VehiclePath, request: Request) -> VehiclePublic:
    link = _link(request)
    _require(link, vehicle)
    telemetry = link.fleet.telemetry(vehicle)[vehicle]
    return VehiclePublic.from_telemetry(telemetry, link.fleet.adapter(vehicle).autopilot)


@router.post(
    "/{vehicle}/commands",
    summary="command one vehicle: hold, return to launch, land, take off, resume, ready",
    responses=_NOT_FOUND,
)
async def command_vehicle(
    _: OperatorDep, vehicle: VehiclePath, body: CommandIn, request: Request
) -> CommandResultPublic:
    """Send one command; the result says whether the vehicle accepted it (a value, not 4xx)."""
    link = _link(request)
    _require(link, vehicle)
    dispatcher = link.dispatcher
    command = body.command
    payload: dict[str, Any] = {"source": "api"}
    if command is VehicleCommand.RESUME:
        dispatcher.resume(vehicle)

        async def resumed(f: Fleet) -> CommandOutcome:
            return CommandOutcome(vehicle, "resume", ok=True)  # logged like any command

        outcome = await dispatcher.command(None, "resume", payload, resumed, vehicle_id=vehicle)
        link.spawn(link.vehicle_changed(vehicle, "manual"), f"replan-resume-{vehicle}")
        return CommandResultPublic.from_outcome(outcome)
    if command is VehicleCommand.READY:
        flights = getattr(request.app.state, FLIGHTS_ATTR, None)
        marked = isinstance(flights, ReliefFlights) and flights.mark_ready(vehicle)

        async def ready(f: Fleet) -> CommandOutcome:
            if marked:
                return CommandOutcome(vehicle, "ready", ok=True)
            return CommandOutcome(
                vehicle,
                "ready",
                ok=False,
                error=f"{vehicle}: not landed after a relief nor failed: nothing to mark ready",
                error_type="NotResting",
            )

        outcome = await dispatcher.command(None, "ready", payload, ready, vehicle_id=vehicle)
        return CommandResultPublic.from_outcome(outcome)
    taken_over = vehicle not in dispatcher.manual
    dispatcher.release(vehicle)
    if taken_over:
        link.spawn(link.vehicle_changed(vehicle, "manual"), f"replan-manual-{vehicle}")
    if command is VehicleCommand.TAKEOFF:
        alt = body.alt_rel_m if body.alt_rel_m is not None else DEFAULT_TAKEOFF_ALT_M
        payload["alt_rel_m"] = alt
        cfg = dispatcher.config
        if not cfg.min_alt_m <= alt <= cfg.max_alt_m:
            reason = (
                f"takeoff to {alt:.1f} m is outside the altitude band "
                f"[{cfg.min_alt_m:.1f}, {cfg.max_alt_m:.1f}] m"
            )
            outcome = CommandOutcome(
                vehicle, "takeoff", ok=False, error=reason, error_type="SafetyViolation"
            )

            async def refuse(f: Fleet) -> CommandOutcome:
                return outcome  # logged, counted and published like any refusal

            refused = await dispatcher.command(None, "takeoff", payload, refuse, vehicle_id=vehicle)
            return CommandResultPublic.from_outcome(refused)
        if not link.fleet.telemetry(vehicle)[vehicle].armed:
            armed = await dispatcher.command(
                None, "arm", payload, lambda f: f.arm(vehicle), vehicle_id=vehicle
            )
            if not armed.ok:
                return CommandResultPublic.from_outcome(armed)

        async def send(f: Fleet) -> dict[str, CommandOutcome]:
            return await f.takeoff(alt, vehicle)

    elif command is VehicleCommand.HOLD:

        async def send(f: Fleet) -> dict[str, CommandOutcome]:
            return await f.hold(vehicle)

    elif command is VehicleCommand.RETURN_TO_LAUNCH:

        async def send(f: Fleet) -> dict[str, CommandOutcome]:
            return await f.return_to_launch(vehicle)

    else:

        async def send(f: Fleet) -> dict[str, CommandOutcome]:
            return await f.land(vehicle)

    outcome = await dispatcher.command(None, command.value, payload, send, vehicle_id=vehicle)
    return CommandResultPublic.from_outcome(outcome)
