"""``POST /v1/missions/{id}/dispatch``: fly the mission's latest plan (operator only).

The answer has a result per vehicle of the plan: the outcome of its first command (takeoff or
first goto), failures as values ("4 of 6 accepted"); how the vehicles fly their paths and
stay apart is described in ``docs/dispatch.md``. A mission without a plan is a 409.
"""

from __future__ import annotations

from fastapi import APIRouter, Request

from service.deps import AUTH_RESPONSES, MissionDep, OperatorDep
from service.errors import ConflictError
from service.fleet_link import link_of
from service.missions import mission_public
from service.schemas import DispatchPublic, ErrorBody

router = APIRouter(prefix="/v1/missions", tags=["dispatch"], responses=AUTH_RESPONSES)


@router.post(
    "/{mission_id}/dispatch",
    summary="send the latest plan to the vehicles; a result per vehicle",
    responses={
        404: {"model": ErrorBody, "description": "no such mission"},
        409: {"model": ErrorBody, "description": "the mission has no plan yet"},
    },
)
async def dispatch_mission(_: OperatorDep, mission: MissionDep, request: Request) -> DispatchPublic:
    """Send the latest plan: a result per vehicle (its first command: takeoff or goto).

    Vehicles of the mission that an operator took under manual control (any per-vehicle
    command) are handed back first, and the latest route is re-planned with them.

    Each vehicle takes off if it is on the ground, then flies its plan path one goto at a
    time (the next once the last waypoint is reached within 2 m), so no leg cuts a building;
    the last goto sets the camera yaw. **Deconfliction**: vehicle number *r* of the mission
    transits at `guard altitude + (r + 1) * min_separation_m` (its own layer, kept from plan
    to plan; wrapped below the 150 m ceiling), climbing at its start and descending at its
    guard; every move (climb, leg, descent, takeoff) starts only when its segment stays
    `min_separation_m` from every other vehicle's reserved move or hold point, and a single
    short hop at the guard altitude is flown directly when clear. Every goto passes the
    safety gate: the mission's geofence, the buildings as keep-outs, 5 to 150 m above the
    ground, the minimum separation between targets. Later progress and refusals come as
    `dispatch_vehicle` / `command_refused` events on `GET /v1/events`; every command is in
    the command log.
    """
    answer = await link_of(request.app).dispatch_latest(mission_public(mission))
    if answer is None:
        raise ConflictError("path.mission_id", f"mission {mission.id} has no plan to dispatch")
    return answer
