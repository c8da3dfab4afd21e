"""Fly a plan: per vehicle, take off if needed, then its planner path one goto at a time.

How a dispatch works and how the vehicles keep apart (transit layers, airspace reservations,
the safety gate) is told in ``docs/dispatch.md``. One module per idea, each importing only
those listed after it:

* :mod:`service.dispatch.dispatcher` -- :class:`Dispatcher`: a pilot per vehicle, the airspace
  they share, the command log;
* :mod:`service.dispatch.takeover_watch` -- :class:`~service.dispatch.takeover_watch.TakeoverWatch`:
  who else flies a vehicle (the rule: :mod:`service.dispatch.takeover`);
* :mod:`service.dispatch.limits` -- :class:`~service.dispatch.limits.VehicleLimits`: the
  fence, return altitude and speed a mission sets on each vehicle;
* :mod:`service.dispatch.pilot` -- :class:`FlightOrder` and the :class:`Pilot` flying it
  (what it needs from its dispatcher is the :class:`~service.dispatch.pilot.Controller`
  protocol);
* :mod:`service.dispatch.gate` -- :func:`mission_gate` and the footprint check;
* :mod:`service.dispatch.layers` -- the mission's transit :class:`Layers`;
* :mod:`service.dispatch.airspace` -- :class:`Airspace` reservations (pure geometry);
* :mod:`service.dispatch.config` -- :class:`DispatchConfig`.
"""

from service.dispatch.airspace import PREFIX_BISECTIONS, Airspace
from service.dispatch.config import DispatchConfig
from service.dispatch.dispatcher import Dispatcher
from service.dispatch.gate import mission_gate
from service.dispatch.layers import Layers, mission_layers
from service.dispatch.pilot import DispatchRecord, FlightOrder, Pilot

__all__ = [
    "PREFIX_BISECTIONS",
    "Airspace",
    "DispatchConfig",
    "DispatchRecord",
    "Dispatcher",
    "FlightOrder",
    "Layers",
    "Pilot",
    "mission_gate",
    "mission_layers",
]
