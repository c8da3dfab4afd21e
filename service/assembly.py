"""The production app: :func:`build_app` mounts every router and runs every extension.

Extensions, in lifespan order (each entered after the store is open, exited in reverse):

1. :func:`service.token_reload.token_reload_extension` -- the bearer tokens re-read on SIGHUP
   and when the tokens file changes (first in, last out: tokens outlive the fleet);
2. :func:`service.fleet_link.fleet_extension` -- the fleet (fleet file, MAVSDK, watchdog),
   the dispatcher and the event bus;
3. :func:`service.missions.mission_extension` -- the mission service, with the fleet as its
   vehicle directory;
4. :func:`service.fleet_link.coupling_extension` -- plans become events and (auto-)dispatches,
   lost and returned vehicles re-plan.

Routers: missions (always, from :func:`service.app.create_app`), route updates and plans,
dispatch, fleet, events.
"""

from __future__ import annotations

from fastapi import FastAPI

from service.api import dashboard, dispatch, events, fleet
from service.api.plans import mission_routers
from service.app import create_app
from service.fleet_link import FleetOptions, coupling_extension, fleet_extension, link_of
from service.missions import mission_extension
from service.settings import Settings
from service.token_reload import token_reload_extension


def build_app(settings: Settings, *, fleet_options: FleetOptions | None = None) -> FastAPI:
    """The service with everything: what ``paradeguard serve`` runs.

    ``fleet_options`` tunes the watchdog, dispatch tolerances and timeouts (tests use fast
    simulated vehicles); the defaults suit real ones.

    Raises
    ------
    service.errors.ConfigError
        As :func:`service.app.create_app` (tokens).
    """
    return create_app(
        settings,
        routers=[
            *mission_routers(),
            dispatch.router,
            fleet.router,
            events.router,
            dashboard.router,
        ],
        extensions=[
            token_reload_extension,
            fleet_extension(fleet_options),
            mission_extension(lambda app: link_of(app).directory),
            coupling_extension,
        ],
    )
