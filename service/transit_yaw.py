"""Where a vehicle on its way looks: its camera re-aimed at the parade from where it is.

A goto carries its guard's yaw, the heading the guard holds on station. On the way there --
often minutes at a transit layer, while the parade walks on -- a camera aimed where the
guard will look sees little of the parade. The dispatcher's pilots ask, every
:attr:`service.dispatch.config.DispatchConfig.transit_watch_s` of a flight, for the heading
the planner's own camera rule gives a camera where the vehicle is now, at its height
(:func:`planner.realized.watch_headings`), over the stretch of the parade the coverage
monitor watches (:meth:`service.mission_runtime.MissionRuntime.coverage_view`: where the
parade is now when its updates are timed), and turn to it; on station the guard's yaw again.
Measured in the planning loop before it was built (``python -m benchmarks.ahead_loop
--transit-yaw watch``, the report's city, 6 vehicles): realized / best 0.753 -> 0.816.
"""

from __future__ import annotations

import numpy as np

from planner.camera import heading_to_yaw_deg
from planner.realized import watch_headings
from service.coverage_monitor import CoverageView
from service.errors import FieldError

__all__ = ["watch_yaw_deg"]


def watch_yaw_deg(view: CoverageView, lon: float, lat: float, alt_amsl_m: float) -> float | None:
    """The compass yaw (degrees) for a camera there watching ``view``'s route points; None
    when it sees none of them from there (any yaw is as good) or the place is outside the
    mission's frame."""
    if not len(view.points):
        return None
    try:
        where = view.frame.to_enu(np.array([[lon, lat]]), field="position")
    except FieldError:
        return None
    height = alt_amsl_m - view.ground_amsl_m
    heading = watch_headings(view.scene, view.points, where, [height], view.camera)[0]
    if np.isnan(heading):
        return None
    return float(heading_to_yaw_deg(heading))
