"""Autopilot flavours: a small registry chosen from the HEARTBEAT's ``autopilot`` field.

Code that talks to a vehicle asks a :class:`Flavour` what the autopilot *can do*
(``reposition_honours_yaw``, ``needs_stream_requests`` ...) instead of asking "is this PX4".
The custom-mode encodings (PX4 main/sub mode, ArduCopter mode numbers) live here too, so the
adapter that decodes a HEARTBEAT and the simulator that builds one share one table.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleet.types import Autopilot, Performance

# MAV_AUTOPILOT values (common.xml) that matter here.
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12

# --- PX4 custom mode: custom_mode = (sub_mode << 24) | (main_mode << 16) -------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

_PX4_MAIN_NAMES = {
    PX4_MAIN_MANUAL: "manual",
    PX4_MAIN_ALTCTL: "altctl",
    PX4_MAIN_POSCTL: "posctl",
    PX4_MAIN_ACRO: "acro",
    PX4_MAIN_OFFBOARD: "offboard",
    PX4_MAIN_STABILIZED: "stabilized",
}
_PX4_AUTO_NAMES = {
    PX4_SUB_AUTO_READY: "ready",
    PX4_SUB_AUTO_TAKEOFF: "takeoff",
    PX4_SUB_AUTO_LOITER: "hold",
    PX4_SUB_AUTO_MISSION: "mission",
    PX4_SUB_AUTO_RTL: "rtl",
    PX4_SUB_AUTO_LAND: "land",
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """The HEARTBEAT ``custom_mode`` of a PX4 main/sub mode pair."""
    return ((sub_mode & 0xFF) << 24) | ((main_mode & 0xFF) << 16)


def px4_decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` of a PX4 HEARTBEAT ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


#: What a mode number no flavour names is called: ``mode.<number>``.
UNNAMED = "mode."


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_decode_custom_mode(custom_mode)
    if main == PX4_MAIN_AUTO:
        return _PX4_AUTO_NAMES.get(sub, f"auto.{sub}")
    return _PX4_MAIN_NAMES.get(main, f"{UNNAMED}{main}")


# --- ArduCopter flight modes (custom_mode is the mode number) ------------------------------
COPTER_MODES: dict[int, str] = {
    0: "stabilize",
    1: "acro",
    2: "alt_hold",
    3: "auto",
    4: "guided",
    5: "loiter",
    6: "rtl",
    7: "circle",
    9: "land",
    16: "poshold",
    17: "brake",
    21: "smart_rtl",
}
COPTER_MODE_NUMBERS: dict[str, int] = {name: number for number, name in COPTER_MODES.items()}
#: ArduCopter modes that refuse arming ("Arm: BRAKE mode not armable": ArduCopter/mode.h
#: ``allows_arming``; AUTO only with an AUTO_OPTIONS bit, not by default).
COPTER_NOT_ARMABLE = frozenset({"auto", "rtl", "circle", "land", "brake", "smart_rtl"})


def copter_mode_name(custom_mode: int) -> str:
    return COPTER_MODES.get(custom_mode, f"{UNNAMED}{custom_mode}")


#: PX4's defaults (see PX4 below), also what an unknown autopilot is assumed to fly like.
PX4_PERFORMANCE = Performance(5.0, 3.0, 1.5, 3.0, 3.0, 1.5)


@dataclass(frozen=True)
class Flavour:
    """What one autopilot family does differently, as capabilities.

    Attributes
    ----------
    reposition_honours_yaw
        DO_REPOSITION's param4 (yaw, radians) is applied. PX4: yes. ArduCopter: ignored, so
        the heading needs its own MAV_CMD_CONDITION_YAW after the reposition.
    needs_stream_requests
        The autopilot sends only HEARTBEAT until streams are requested (ArduPilot); MAVSDK 4.1
        does not ask for SYS_STATUS and friends itself, so the adapter must.
    takeoff_altitude_is_param
        MAVSDK's takeoff altitude is a vehicle parameter (PX4 ``MIS_TAKEOFF_ALT``); otherwise it
        is client-side state in MAVSDK, sent as NAV_TAKEOFF param7 (ArduPilot).
    takeoff_needs_guided
        NAV_TAKEOFF is only accepted in the guided mode while armed (ArduCopter); MAVSDK's
        ``takeoff()`` switches to GUIDED first on ArduPilot.
    supports_condition_yaw
        MAV_CMD_CONDITION_YAW sets a fixed heading (ArduCopter in GUIDED).
    guided_position_target
        SET_POSITION_TARGET_GLOBAL_INT (position + yaw) is obeyed in the guided mode without
        any stream of setpoints (ArduCopter GUIDED). Never acknowledged: confirm by telemetry.
        PX4 needs OFFBOARD and a continuous setpoint stream for it, so not there.
    client_modes
        The flight modes this client's own gotos, takeoffs and holds leave the vehicle in
        (PX4: Hold, Takeoff; ArduCopter: GUIDED, BRAKE). Any other mode of a flying vehicle
        was chosen by someone else: a pilot, another ground station, a failsafe.
    default_performance
        The autopilot's own defaults of the speeds and accelerations (from its sources).
    performance_params
        ``(Performance field, parameter name, scale to SI)`` read at connect.
    rtl_alt_param
        ``(name, units per metre, integer)`` of the return altitude above home (PX4
        ``RTL_RETURN_ALT`` m, float; ArduCopter ``RTL_ALT`` cm, int32); empty: unknown.
    max_speed
        ``(parameter, fallback m/s)``: the fastest cruise speed the autopilot accepts (PX4
        ``MPC_XY_VEL_MAX``; ArduCopter's ``WPNAV_SPEED`` range ends at 20 m/s).
    fence_ceiling_param
        The parameter of the fence's ceiling above home, metres (PX4 ``GF_MAX_VER_DIST``,
        ArduCopter ``FENCE_ALT_MAX``).
    streams_current_mode
        The autopilot sends CURRENT_MODE (PX4 since 1.15). ArduCopter 4.6 SITL refuses a rate
        for it (DENIED) and never sends one, so a CURRENT_MODE on an ArduCopter's sysid is
        another system's and must not be taken for its mode.
    fence_enable_params
        ``(name, on, off)`` integer parameters that switch the uploaded fence on and off
        (ArduCopter: ``FENCE_TYPE`` 5 = ceiling + polygon, not its 150 m circle round home;
        ``FENCE_ENABLE``); PX4 needs none (an uploaded fence is active, GF_ACTION acts).
    """

    autopilot: Autopilot
    reposition_honours_yaw: bool
    needs_stream_requests: bool
    takeoff_altitude_is_param: bool
    takeoff_needs_guided: bool
    supports_condition_yaw: bool
    guided_position_target: bool = False
    client_modes: frozenset[str] = frozenset()
    default_performance: Performance = PX4_PERFORMANCE
    performance_params: tuple[tuple[str, str, float], ...] = ()
    rtl_alt_param: tuple[str, float, bool] | None = None
    max_speed: tuple[str | None, float] = (None, 20.0)
    fence_ceiling_param: str | None = None
    fence_enable_params: tuple[tuple[str, int, int], ...] = ()
    streams_current_mode: bool = True

    def mode_name(self, custom_mode: int) -> str:
        """Lower-case native flight-mode name of a HEARTBEAT ``custom_mode``."""
        if self.autopilot is Autopilot.PX4:
            return px4_mode_name(custom_mode)
        if self.autopilot is Autopilot.ARDUPILOT:
            return copter_mode_name(custom_mode)
        return f"{UNNAMED}{custom_mode}"


# PX4 main (src/modules/mc_pos_control/*_params.c): a goto (DO_REPOSITION in Hold) flies at
# MPC_XY_CRUISE, climbs at MPC_Z_V_AUTO_UP, descends at MPC_Z_V_AUTO_DN, accelerates at
# MPC_ACC_HOR (vertically MPC_ACC_DOWN_MAX 3 / MPC_ACC_UP_MAX 4: the lower one counts);
# a takeoff climbs at MPC_TKO_SPEED.
PX4 = Flavour(
    autopilot=Autopilot.PX4,
    reposition_honours_yaw=True,
    needs_stream_requests=False,
    takeoff_altitude_is_param=True,
    takeoff_needs_guided=False,
    supports_condition_yaw=False,
    client_modes=frozenset({"hold", "takeoff"}),
    default_performance=PX4_PERFORMANCE,
    performance_params=(
        ("cruise_m_s", "MPC_XY_CRUISE", 1.0),
        ("climb_m_s", "MPC_Z_V_AUTO_UP", 1.0),
        ("descent_m_s", "MPC_Z_V_AUTO_DN", 1.0),
        ("accel_m_s2", "MPC_ACC_HOR", 1.0),
        ("accel_z_m_s2", "MPC_ACC_DOWN_MAX", 1.0),
        ("takeoff_m_s", "MPC_TKO_SPEED", 1.0),
    ),
    rtl_alt_param=("RTL_RETURN_ALT", 1.0, False),
    fence_ceiling_param="GF_MAX_VER_DIST",
    max_speed=("MPC_XY_VEL_MAX", 12.0),
)
# ArduCopter 4.x (libraries/AC_WPNav/AC_WPNav.cpp): GUIDED position targets fly the waypoint
# controller, WPNAV_SPEED / _SPEED_UP / _SPEED_DN cm/s, WPNAV_ACCEL / _ACCEL_Z cm/s/s; its
# takeoff climbs at WPNAV_SPEED_UP.
ARDUPILOT = Flavour(
    autopilot=Autopilot.ARDUPILOT,
    reposition_honours_yaw=False,
    needs_stream_requests=True,
    takeoff_altitude_is_param=False,
    takeoff_needs_guided=True,
    supports_condition_yaw=True,
    guided_position_target=True,
    client_modes=frozenset({"guided", "brake"}),
    default_performance=Performance(10.0, 2.5, 1.5, 2.5, 1.0, 2.5),
    performance_params=(
        ("cruise_m_s", "WPNAV_SPEED", 0.01),
        ("climb_m_s", "WPNAV_SPEED_UP", 0.01),
        ("descent_m_s", "WPNAV_SPEED_DN", 0.01),
        ("accel_m_s2", "WPNAV_ACCEL", 0.01),
        ("accel_z_m_s2", "WPNAV_ACCEL_Z", 0.01),
        ("takeoff_m_s", "WPNAV_SPEED_UP", 0.01),
    ),
    rtl_alt_param=("RTL_ALT", 100.0, True),
    fence_ceiling_param="FENCE_ALT_MAX",
    fence_enable_params=(("FENCE_TYPE", 5, 5), ("FENCE_ENABLE", 1, 0)),
    streams_current_mode=False,
)
# Anything else: assume the MAVLink standard (PX4-like) and request streams to be safe.
GENERIC = Flavour(
    autopilot=Autopilot.UNKNOWN,
    reposition_honours_yaw=True,
    needs_stream_requests=True,
    takeoff_altitude_is_param=True,
    takeoff_needs_guided=False,
    supports_condition_yaw=False,
    # mode names unknown: no takeover can be told from the mode (client_modes empty)
)

_REGISTRY: dict[int, Flavour] = {
    MAV_AUTOPILOT_PX4: PX4,
    MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT,
}
_BY_AUTOPILOT: dict[Autopilot, Flavour] = {
    Autopilot.PX4: PX4,
    Autopilot.ARDUPILOT: ARDUPILOT,
    Autopilot.UNKNOWN: GENERIC,
}


def flavour_for_heartbeat(mav_autopilot: int) -> Flavour:
    """The flavour of a HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT)."""
    return _REGISTRY.get(mav_autopilot, GENERIC)


def flavour_for(autopilot: Autopilot) -> Flavour:
    return _BY_AUTOPILOT[autopilot]


def mav_autopilot_of(autopilot: Autopilot) -> int:
    """The HEARTBEAT ``autopilot`` value a flavour announces (the simulator uses it)."""
    if autopilot is Autopilot.PX4:
        return MAV_AUTOPILOT_PX4
    if autopilot is Autopilot.ARDUPILOT:
        return MAV_AUTOPILOT_ARDUPILOTMEGA
    return MAV_AUTOPILOT_GENERIC
