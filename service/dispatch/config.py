"""Tolerances, deadlines and limits of dispatching: :class:`DispatchConfig`."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DispatchConfig"]


@dataclass(frozen=True)
class DispatchConfig:
    """Tolerances, deadlines and limits of dispatching.

    Parameters
    ----------
    arrive_tolerance_m, arrive_alt_tolerance_m
        A waypoint is reached within this horizontal / vertical distance.
    deadline_factor, deadline_margin_s
        A motion (a leg, a climb, a takeoff) is due ``factor * t + margin`` seconds after its
        goto, ``t`` its flight time at the vehicle's own speeds and accelerations
        (:func:`planner.kinematics.motion_time_s`, from the parameters read at connect).
    stall_s
        Past its due time a motion fails only when the vehicle has not come ``progress_m``
        closer to its target for this long: a vehicle still making progress is never put on
        hold for being slow.
    progress_m
        What counts as progress towards a target.
    corner_lookahead_max_m
        Smooth paths: a leg's next goto goes when the vehicle is within a lookahead of the
        corner (at most this, at most its stopping distance ``v^2 / 2a``, half of either leg,
        and only where the corner's triangle keeps half the clearance from the footprints);
        0 flies every corner stop-and-go.
    airspace_wait_s
        Longest wait for a clear segment or a goto the gate refuses for separation.
    first_command_wait_s
        How long a dispatch answer waits for a vehicle's first command before answering
        ``Pending`` for it (its outcome follows as an event).
    poll_s
        Telemetry polling period of the pilots.
    min_alt_m, max_alt_m
        The gate's altitude band above the mission's ground; transit layers stay below the top.
    fence_margin_m
        Without a mission geofence, the gate's fence is the bounding box of the buildings, the
        plan and the vehicles, grown by this.
    brake_speed_m_s, brake_reaction_s
        A vehicle given a new order while it flies at least ``brake_speed_m_s``
        horizontally checks the arc its momentum sweeps towards its first target, and brakes
        first when that is not clear (:meth:`service.dispatch.pilot.Pilot._brake_first`); it
        is taken to fly on ``brake_reaction_s`` at its speed before it decelerates (the
        command's way, the autopilot's jerk limit: PX4 SITL at 9.6 m/s stopped 24 m on, 15 m
        by ``v^2 / 2a`` alone).
    transit_watch_s, transit_turn_deg
        On its way, every ``transit_watch_s`` a vehicle's camera is turned to where it sees
        the parade from where it is (the dispatcher's ``watch_yaw``,
        :mod:`service.transit_yaw`) when that is at least ``transit_turn_deg`` from where
        it looks; on station its guard's yaw again. ``transit_watch_s`` 0: never (each goto
        carries its guard's yaw). Every 1 / 3 / 5 s in the planning loop: 0.816 / 0.802 /
        0.806 realized / best (``benchmarks.ahead_loop --transit-yaw watch``); 2 s keeps
        the turns a vehicle is sent to one every 2 s at most.
    stop_margin_m
        A goal short of a motion's target (the rest is not clear yet) keeps this much more than
        the separation from what it waits for: a vehicle stopping there overshoots it (on
        SITL, stopped at exactly the separation from a take-off's column: PX4 1.0-1.2 m,
        ArduCopter 0.5 m; the pair came 8.9-9.9 m apart for 3 s).
    launch_attempts, launch_retry_s
        An arming or take-off the vehicle refuses is tried this many times in all, this long
        apart: ArduCopter refuses its first arming until its EKF and pre-arm checks settle
        (seen on SITL right after boot and after a landing), and a guard left on the ground
        stays empty until the next route update.
    """

    arrive_tolerance_m: float = 2.0
    arrive_alt_tolerance_m: float = 1.5
    deadline_factor: float = 1.5
    deadline_margin_s: float = 10.0
    stall_s: float = 20.0
    progress_m: float = 1.0
    corner_lookahead_max_m: float = 20.0
    stop_margin_m: float = 2.0
    brake_speed_m_s: float = 2.0
    brake_reaction_s: float = 1.0
    transit_watch_s: float = 2.0
    transit_turn_deg: float = 10.0
    airspace_wait_s: float = 30.0
    first_command_wait_s: float = 10.0
    poll_s: float = 0.05
    min_alt_m: float = 5.0
    max_alt_m: float = 150.0
    fence_margin_m: float = 200.0
    launch_attempts: int = 3
    launch_retry_s: float = 3.0

    def __post_init__(self) -> None:
        if self.launch_attempts < 1:
            raise ValueError(f"launch_attempts must be >= 1, got {self.launch_attempts}")
        for name in (
            "arrive_tolerance_m",
            "arrive_alt_tolerance_m",
            "deadline_factor",
            "deadline_margin_s",
            "stall_s",
            "progress_m",
            "airspace_wait_s",
            "first_command_wait_s",
            "brake_speed_m_s",
            "brake_reaction_s",
            "poll_s",
            "fence_margin_m",
            "launch_retry_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        for name in ("stop_margin_m", "transit_watch_s", "transit_turn_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not (math.isfinite(self.corner_lookahead_max_m) and self.corner_lookahead_max_m >= 0):
            raise ValueError(
                f"corner_lookahead_max_m must be >= 0, got {self.corner_lookahead_max_m}"
            )
        if not self.min_alt_m < self.max_alt_m:
            raise ValueError("min_alt_m must be below max_alt_m")

    @property
    def min_step_m(self) -> float:
        """The shortest part of a move worth a goto of its own, and the step by which a goal
        the gate refuses is backed off (the arrival tolerance, at least 1 m)."""
        return max(self.arrive_tolerance_m, 1.0)
