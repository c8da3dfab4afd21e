"""The altitudes of a mission's flights: the guard altitude and the transit layers above it.

The mission has layers ``guard altitude + k * spacing``, ``k = 1 .. L``, ``spacing =
max(min_separation_m, 1 m)``, ``L`` as many as fit under ``max_alt_m``. The lowest is one
spacing *above* the guard altitude, so a transiting vehicle never meets one holding at its
guard. Which vehicle flies on which layer is chosen per dispatch
(:func:`planner.layers.plan_layers`; see ``docs/dispatch.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.dispatch.config import DispatchConfig
from service.schemas import MissionPublic

__all__ = ["TYPICAL_LAYERS", "Layers", "mission_layers", "return_altitudes", "transit_height_m"]


@dataclass(frozen=True)
class Layers:
    """The altitudes of a mission's flights, AMSL: the guard altitude (ground + camera
    altitude) and ``count`` transit layers ``spacing`` apart above it, the lowest one spacing
    above the guard altitude and the highest under the ceiling."""

    guard_amsl_m: float
    spacing_m: float
    count: int

    def nearest(self, alt_amsl_m: float) -> int | None:
        """The layer nearest to ``alt_amsl_m`` (``None`` without layers)."""
        if self.count < 1:
            return None
        k = round((alt_amsl_m - self.guard_amsl_m) / self.spacing_m)
        return int(min(max(k, 1), self.count))

    def altitude(self, layer: int) -> float:
        """AMSL of layer ``layer`` (1 = the lowest; 0 or no room: the guard altitude)."""
        if self.count < 1:
            return self.guard_amsl_m
        return self.guard_amsl_m + min(max(layer, 0), self.count) * self.spacing_m


def mission_layers(mission: MissionPublic, config: DispatchConfig) -> Layers:
    """The layers of ``mission`` (module docstring)."""
    ground = mission.origin.ground_alt_amsl_m
    guard = ground + mission.camera.altitude_m
    spacing = max(mission.min_separation_m, 1.0)
    room = ground + config.max_alt_m - guard
    return Layers(guard, spacing, max(math.floor(room / spacing + 1e-9), 0))


#: Transit layers counted on for a sortie's climb: :func:`planner.layers.plan_layers` puts a
#: vehicle on the lowest layer that keeps it clear of the others' tracks, mostly the first two,
#: and a relief's flight (:meth:`Dispatcher.fly`) never higher.
TYPICAL_LAYERS = 2


def transit_height_m(mission: MissionPublic, config: DispatchConfig) -> float:
    """Height above ground a vehicle typically transits at (:data:`TYPICAL_LAYERS` up, or the
    highest layer there is): what a take-off climbs to before it flies to its guard."""
    layers = mission_layers(mission, config)
    k = min(TYPICAL_LAYERS, layers.count)
    return layers.altitude(k) - mission.origin.ground_alt_amsl_m if k else mission.camera.altitude_m


def return_altitudes(mission: MissionPublic, config: DispatchConfig) -> dict[str, float]:
    """Each mission vehicle's return (RTL) altitude, AMSL: one separation apart in the order
    of ``mission.vehicles``, the lowest one spacing above both the tallest building of known
    height and the guard altitude, so that a fleet returning at once (a failsafe, an
    operator's RTL of all) does not meet on the way home; none above the ceiling (a large
    fleet under a low ceiling: the top ones share it)."""
    ground = mission.origin.ground_alt_amsl_m
    spacing = max(mission.min_separation_m, 1.0)
    heights = [h for h in mission.building_heights() if h is not None]
    base = max([*heights, mission.camera.altitude_m]) + spacing
    top = config.max_alt_m
    return {v: ground + min(base + k * spacing, top) for k, v in enumerate(mission.vehicles)}
