"""State, kinematics and autopilot rules of one simulated multicopter (no I/O here).

Positions are kept in metres east/north/up of the vehicle's power-on position (its first
home); latitude/longitude come from a local tangent-plane approximation, which is exact to
millimetres over the few kilometres a simulated fleet covers.

Two flavours differ where the real autopilots differ (see issue 3, observed on SITL):

* PX4: streams from power-on, GPS/position at once, starts in Hold; DO_REPOSITION (COMMAND_INT
  or COMMAND_LONG) takes the altitude as AMSL whatever the frame and honours yaw (param4,
  radians); takeoff altitude from ``MIS_TAKEOFF_ALT``; CONDITION_YAW unsupported.
* ArduCopter: only HEARTBEAT until streams are requested (see protocol.py); GPS fix, EKF origin
  and EKF-using-GPS come after start-up delays; starts in STABILIZE; GUIDED refused before the
  EKF origin, arming refused ("PreArm: Need Position Estimate") before EKF uses GPS; NAV_TAKEOFF
  only in GUIDED and armed (param7 relative; COMMAND_INT needs a relative-altitude frame);
  COMMAND_LONG DO_REPOSITION unsupported, COMMAND_INT DO_REPOSITION honours the frame and ignores
  yaw (the nose follows the track); CONDITION_YAW sets a fixed heading;
  SET_POSITION_TARGET_GLOBAL_INT only in GUIDED and armed, never acknowledged; LAND stays LAND.
* PX4 ACKs a DO_REPOSITION on the ground (switching to Hold) and ignores its position until
  armed and flying; the ArduPilot flavour refuses it (FAILED) unless flying.
* Both: disarm themselves ``auto_disarm_s`` after arming without a takeoff, refuse arming and
  takeoff without a GPS fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from fleet import autopilots as ap
from fleet.endurance import DEFAULT_ENDURANCE_MIN, DrainRates
from fleet.sim.battery import (
    BatteryParams,
    SimBattery,
    battery_for,
    default_params,
    phase_multiplier,
)
from fleet.types import Autopilot, GeoPosition

EARTH_RADIUS_M = 6_378_137.0

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4

# MAV_FRAME values accepted for global positions.
FRAMES_AMSL = (0, 5)  # GLOBAL, GLOBAL_INT
FRAMES_RELATIVE = (3, 6)  # GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT
FRAMES_TERRAIN = (10, 11)  # GLOBAL_TERRAIN_ALT(_INT): flat terrain, same as relative here


class Nav(Enum):
    """What the vehicle's position controller is doing."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    GOTO = "goto"
    HOLD = "hold"
    RTL = "rtl"
    LAND = "land"


def _kinematics(flavour: ap.Flavour, yaw_rate_deg_s: float, rtl_alt_m: float) -> dict[str, float]:
    """The SimConfig fields of a flavour's default performance (one table: the adapter's)."""
    perf = flavour.default_performance
    return {
        "max_speed_m_s": perf.cruise_m_s,
        "climb_rate_m_s": perf.climb_m_s,
        "descent_rate_m_s": perf.descent_m_s,
        "accel_m_s2": perf.accel_m_s2,
        "accel_z_m_s2": perf.accel_z_m_s2,
        "takeoff_rate_m_s": perf.takeoff_m_s,
        "yaw_rate_deg_s": yaw_rate_deg_s,
        "rtl_alt_m": rtl_alt_m,
    }


#: Per-flavour defaults of the fields left ``None``: the autopilots' own parameter defaults
#: (:mod:`fleet.autopilots`), and PX4's MPC_YAWRAUTO_MAX and RTL_RETURN_ALT, ArduCopter's
#: yaw slew and RTL_ALT.
FLAVOUR_DEFAULTS: dict[Autopilot, dict[str, float]] = {
    Autopilot.PX4: _kinematics(ap.PX4, 60.0, 60.0),
    Autopilot.ARDUPILOT: _kinematics(ap.ARDUPILOT, 60.0, 15.0),
}


#: Failsafe kind -> per flavour, the mode its action takes and the STATUSTEXT it sends.
FAILSAFES: dict[str, dict[Autopilot, tuple[str, str]]] = {
    "battery": {
        Autopilot.PX4: ("rtl", "Failsafe activated: battery critical, Return"),
        Autopilot.ARDUPILOT: ("rtl", "Battery Failsafe - RTL"),
    },
    "geofence": {
        Autopilot.PX4: ("rtl", "Failsafe activated: geofence breached, Return"),
        Autopilot.ARDUPILOT: ("rtl", "Fence Breached"),
    },
    "link": {
        Autopilot.PX4: ("rtl", "Failsafe activated: no connection to ground control, Return"),
        Autopilot.ARDUPILOT: ("rtl", "GCS Failsafe - RTL"),
    },
    "ekf": {
        Autopilot.PX4: ("land", "Failsafe activated: no valid local position, Land"),
        Autopilot.ARDUPILOT: ("land", "EKF variance"),
    },
}


@dataclass
class SimConfig:
    """One simulated vehicle.

    Speeds and accelerations left ``None`` take the real autopilot's defaults
    (:data:`FLAVOUR_DEFAULTS`); tests that must run fast give their own
    (:data:`fleet.sim.runner.FAST_OVERRIDES`). ``math.inf`` acceleration means none (the
    velocity changes at once, as the fast preset wants).

    Battery (:mod:`fleet.sim.battery`): ``endurance_min`` of hover on a full charge, the other
    phases by ``drain_rates``; ``battery_time_scale`` X drains it X times faster (a simulation
    X times faster than life); ``battery`` the autopilot's battery parameters (``None``: its
    defaults). ``battery_drain_pct_s_flying`` / ``_armed``, when given, fix the hover / armed
    idle drain in %/s instead; ``battery_critical_percent`` refuses arming at or below it.
    """

    sysid: int
    autopilot: Autopilot
    home: GeoPosition
    max_speed_m_s: float | None = None
    climb_rate_m_s: float | None = None
    descent_rate_m_s: float | None = None
    accel_m_s2: float | None = None
    accel_z_m_s2: float | None = None
    takeoff_rate_m_s: float | None = None
    yaw_rate_deg_s: float | None = None
    heading_deg: float = 0.0
    takeoff_alt_m: float = 2.5
    rtl_alt_m: float | None = None
    auto_disarm_s: float = 10.0
    # Start-up delays (ArduCopter on SITL: ~10 s GPS, ~20 s EKF origin, ~40 s EKF uses GPS).
    gps_fix_delay_s: float | None = None
    ekf_origin_delay_s: float | None = None
    ekf_gps_delay_s: float | None = None
    has_gps: bool = True
    battery_percent: float = 100.0
    endurance_min: float = DEFAULT_ENDURANCE_MIN
    battery_time_scale: float = 1.0
    drain_rates: DrainRates = field(default_factory=DrainRates)
    battery: BatteryParams | None = None
    battery_drain_pct_s_flying: float | None = None
    battery_drain_pct_s_armed: float | None = None
    battery_critical_percent: float = 10.0
    heartbeat_hz: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 254:
            raise ValueError(f"sysid must be in [1, 254], got {self.sysid}")
        if self.autopilot is Autopilot.UNKNOWN:
            raise ValueError("autopilot must be px4 or ardupilot")
        for name, value in FLAVOUR_DEFAULTS[self.autopilot].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        for name in (
            "max_speed_m_s",
            "climb_rate_m_s",
            "descent_rate_m_s",
            "accel_m_s2",
            "accel_z_m_s2",
            "takeoff_rate_m_s",
            "yaw_rate_deg_s",
            "heartbeat_hz",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        ardu = self.autopilot is Autopilot.ARDUPILOT
        if self.gps_fix_delay_s is None:
            self.gps_fix_delay_s = 10.0 if ardu else 0.0
        if self.ekf_origin_delay_s is None:
            self.ekf_origin_delay_s = 20.0 if ardu else 0.0
        if self.ekf_gps_delay_s is None:
            self.ekf_gps_delay_s = 40.0 if ardu else 0.0
        if not 0.0 <= self.battery_percent <= 100.0:
            raise ValueError(f"battery_percent must be in [0, 100], got {self.battery_percent}")
        if self.battery is None:
            self.battery = default_params(self.autopilot is Autopilot.PX4)
        battery_for(self)  # the battery checks its own numbers


@dataclass
class Outcome:
    """Result of a command: the MAV_RESULT and, for refusals, the STATUSTEXT a real one sends."""

    result: int
    text: str = ""


@dataclass
class SimVehicle:
    """One vehicle's state; :meth:`step` advances it, the ``cmd_*`` methods are its rules."""

    config: SimConfig
    boot_s: float
    east_m: float = 0.0
    north_m: float = 0.0
    up_m: float = 0.0
    vel_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    armed: bool = False
    nav: Nav = Nav.GROUND
    custom_mode: int = 0
    battery: SimBattery = field(init=False)
    home_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_enu: tuple[float, float, float] | None = None
    yaw_target_deg: float | None = None
    yaw_follows_track: bool = False
    armed_idle_since_s: float | None = None
    #: STATUSTEXTs (severity, text) the vehicle raised on its own (a failsafe, a pilot taking
    #: over), sent by the link at its next tick
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    #: the fence uploaded to the vehicle ((lat, lon) vertices, an inclusion polygon), its
    #: ceiling above home (0: none) and, ArduCopter, FENCE_ENABLE (PX4: active once uploaded)
    fence: list[tuple[float, float]] | None = None
    fence_ceiling_m: float = 0.0
    fence_enabled: bool = False
    fence_breached: bool = False

    def __post_init__(self) -> None:
        self.heading_deg = self.config.heading_deg % 360.0
        self.battery = battery_for(self.config)
        if self.is_px4:
            self.custom_mode = ap.px4_custom_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_LOITER)
        else:
            self.custom_mode = ap.COPTER_MODE_NUMBERS["stabilize"]

    # ---- derived state ------------------------------------------------------------------
    @property
    def battery_percent(self) -> float:
        return self.battery.percent

    @battery_percent.setter
    def battery_percent(self, percent: float) -> None:
        self.battery.percent = max(0.0, min(100.0, percent))

    @property
    def is_px4(self) -> bool:
        return self.config.autopilot is Autopilot.PX4

    @property
    def sysid(self) -> int:
        return self.config.sysid

    def uptime_s(self, now_s: float) -> float:
        return max(0.0, now_s - self.boot_s)

    def gps_fix(self, now_s: float) -> bool:
        delay = self.config.gps_fix_delay_s or 0.0
        return self.config.has_gps and self.uptime_s(now_s) >= delay

    def ekf_origin(self, now_s: float) -> bool:
        delay = self.config.ekf_origin_delay_s or 0.0
        return self.gps_fix(now_s) and self.uptime_s(now_s) >= delay

    def ekf_uses_gps(self, now_s: float) -> bool:
        delay = self.config.ekf_gps_delay_s or 0.0
        return self.ekf_origin(now_s) and self.uptime_s(now_s) >= delay

    @property
    def in_air(self) -> bool:
        return self.nav is not Nav.GROUND

    @property
    def mode_name(self) -> str:
        return (ap.PX4 if self.is_px4 else ap.ARDUPILOT).mode_name(self.custom_mode)

    def position(self) -> GeoPosition:
        """Current position (AMSL)."""
        return self.enu_to_geo(self.east_m, self.north_m, self.up_m)

    def home_position(self) -> GeoPosition:
        return self.enu_to_geo(*self.home_enu)

    def enu_to_geo(self, east: float, north: float, up: float) -> GeoPosition:
        home = self.config.home
        lat = home.lat + math.degrees(north / EARTH_RADIUS_M)
        lon = home.lon + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(home.lat))))
        return GeoPosition(lat, lon, home.alt_amsl_m + up)

    def geo_to_en(self, lat: float, lon: float) -> tuple[float, float]:
        home = self.config.home
        north = math.radians(lat - home.lat) * EARTH_RADIUS_M
        east = math.radians(lon - home.lon) * EARTH_RADIUS_M * math.cos(math.radians(home.lat))
        return east, north

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        if self.nav is Nav.GROUND:
            return 1
        if self.nav is Nav.TAKEOFF:
            return 3
        if self.nav is Nav.LAND:
            return 4
        return 2

    # ---- modes --------------------------------------------------------------------------
    def _set_px4_mode(self, sub: int) -> None:
        self.custom_mode = ap.px4_custom_mode(ap.PX4_MAIN_AUTO, sub)

    def _set_copter_mode(self, name: str) -> None:
        self.custom_mode = ap.COPTER_MODE_NUMBERS[name]

    def _hold_here(self) -> None:
        if self.in_air:
            self.nav = Nav.HOLD
            self.target_enu = (self.east_m, self.north_m, self.up_m)

    def _start_rtl(self) -> None:
        if self.in_air:
            self.nav = Nav.RTL
            self.target_enu = None

    def _start_land(self) -> None:
        if self.in_air:
            self.nav = Nav.LAND
            self.target_enu = (self.east_m, self.north_m, 0.0)

    def cmd_set_mode(self, custom_mode: int, px4_sub_mode: int, now_s: float) -> Outcome:
        """MAV_CMD_DO_SET_MODE / SET_MODE. PX4: param2 main, param3 sub; ArduPilot: param2."""
        if self.is_px4:
            main = custom_mode
            if main == ap.PX4_MAIN_AUTO:
                if px4_sub_mode == ap.PX4_SUB_AUTO_LOITER:
                    self._set_px4_mode(px4_sub_mode)
                    self._hold_here()
                    return Outcome(ACCEPTED)
                if px4_sub_mode == ap.PX4_SUB_AUTO_RTL:
                    if not self.gps_fix(now_s):
                        return Outcome(DENIED, "RTL: no global position")
                    self._set_px4_mode(px4_sub_mode)
                    self._start_rtl()
                    return Outcome(ACCEPTED)
                if px4_sub_mode == ap.PX4_SUB_AUTO_LAND:
                    self._set_px4_mode(px4_sub_mode)
                    self._start_land()
                    return Outcome(ACCEPTED)
                if px4_sub_mode == ap.PX4_SUB_AUTO_TAKEOFF:
                    return self.cmd_takeoff(None, relative=True, now_s=now_s)
                return Outcome(DENIED, "Mode not available")
            if main in (ap.PX4_MAIN_POSCTL, ap.PX4_MAIN_ALTCTL):
                self.custom_mode = ap.px4_custom_mode(main, 0)
                self._hold_here()
                return Outcome(ACCEPTED)
            # OFFBOARD needs a setpoint stream, MANUAL/STABILIZED/ACRO an RC: not simulated.
            return Outcome(DENIED, "Mode not available")

        name = ap.COPTER_MODES.get(custom_mode)
        if name is None or name in ("acro", "circle", "smart_rtl", "auto"):
            return Outcome(FAILED, "Mode change failed")
        needs_position = name in ("guided", "loiter", "rtl", "poshold", "brake")
        if needs_position and not self.ekf_origin(now_s):
            return Outcome(FAILED, f"Mode change to {name.upper()} failed: requires position")
        self._set_copter_mode(name)
        if name in ("guided", "loiter", "poshold", "brake", "alt_hold", "stabilize"):
            # STABILIZE/ALT_HOLD without an RC: the sim just hovers in place.
            self._hold_here()
            if name == "guided":
                self.yaw_target_deg = None
        elif name == "rtl":
            self._start_rtl()
        elif name == "land":
            self._start_land()
        return Outcome(ACCEPTED)

    # ---- arming -------------------------------------------------------------------------
    def cmd_arm(self, arm: bool, force: bool, now_s: float) -> Outcome:
        if not arm:
            if self.in_air and not force:
                return Outcome(FAILED if not self.is_px4 else DENIED, "Disarm denied: in air")
            self._disarm()
            return Outcome(ACCEPTED)
        if self.armed:
            return Outcome(ACCEPTED)
        if not force:
            if self.is_px4:
                if not self.gps_fix(now_s):
                    return Outcome(DENIED, "Preflight Fail: No valid global position")
                # MAVSDK switches PX4 to Hold before arming from Mission or Return.
                if self.custom_mode == ap.px4_custom_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_RTL):
                    return Outcome(DENIED, "Arming denied: not in an armable mode")
            else:
                if not self.ekf_uses_gps(now_s):
                    return Outcome(FAILED, "PreArm: Need Position Estimate")
                if self.mode_name in ap.COPTER_NOT_ARMABLE:
                    # MAVSDK's arm() moves a vehicle in AUTO, RTL or LAND to BRAKE first: refused
                    # too, as ArduCopter does (its mode.h allows_arming)
                    return Outcome(FAILED, f"Arm: {self.mode_name.upper()} mode not armable")
            if self.battery_percent <= self.config.battery_critical_percent:
                return Outcome(FAILED if not self.is_px4 else DENIED, "PreArm: Battery low")
            if refusal := self.battery.arming_refusal():
                return Outcome(FAILED, refusal)
        self.armed = True
        self.battery.on_arm()
        self.armed_idle_since_s = now_s
        self.home_enu = (self.east_m, self.north_m, self.up_m)
        return Outcome(ACCEPTED)

    def _disarm(self) -> None:
        self.armed = False
        self.armed_idle_since_s = None
        self.nav = Nav.GROUND
        self.target_enu = None
        self.vel_enu = (0.0, 0.0, 0.0)

    # ---- takeoff / land / rtl -----------------------------------------------------------
    def cmd_takeoff(self, alt_m: float | None, relative: bool, now_s: float) -> Outcome:
        """NAV_TAKEOFF. ``alt_m`` is relative to home if ``relative``, else AMSL; ``None``=NaN."""
        if not self.gps_fix(now_s):
            return Outcome(DENIED if self.is_px4 else FAILED, "Takeoff denied: no GPS fix")
        if self.is_px4:
            if not self.armed:
                return Outcome(DENIED, "Takeoff denied: disarmed")
            if alt_m is None:
                target_up = self.home_enu[2] + self.config.takeoff_alt_m
            elif relative:
                target_up = self.home_enu[2] + alt_m
            else:
                target_up = alt_m - self.config.home.alt_amsl_m  # PX4's param7 is AMSL
            self._set_px4_mode(ap.PX4_SUB_AUTO_TAKEOFF)
        else:
            if self.mode_name != "guided" or not self.armed:
                return Outcome(FAILED, "Takeoff: needs GUIDED and armed")
            if self.in_air:
                return Outcome(FAILED, "Takeoff: already flying")
            target_up = self.home_enu[2] + (0.0 if alt_m is None else alt_m)
        target_up = max(target_up, self.home_enu[2] + 1.0)
        self.nav = Nav.TAKEOFF
        self.target_enu = (self.east_m, self.north_m, target_up)
        self.armed_idle_since_s = None
        return Outcome(ACCEPTED)

    def cmd_land(self) -> Outcome:
        if self.is_px4:
            self._set_px4_mode(ap.PX4_SUB_AUTO_LAND)
        else:
            self._set_copter_mode("land")
        self._start_land()
        return Outcome(ACCEPTED)

    def cmd_rtl(self, now_s: float) -> Outcome:
        if self.is_px4:
            return self.cmd_set_mode(ap.PX4_MAIN_AUTO, ap.PX4_SUB_AUTO_RTL, now_s)
        return self.cmd_set_mode(ap.COPTER_MODE_NUMBERS["rtl"], 0, now_s)

    # ---- goto ---------------------------------------------------------------------------
    def _alt_to_up(self, alt: float, frame: int) -> float | None:
        """Up (m above the power-on point) of an altitude in a MAV_FRAME; None if unsupported."""
        if frame in FRAMES_AMSL:
            return alt - self.config.home.alt_amsl_m
        if frame in FRAMES_RELATIVE or frame in FRAMES_TERRAIN:
            return self.home_enu[2] + alt
        return None

    def cmd_reposition(
        self,
        lat: float | None,
        lon: float | None,
        alt: float | None,
        yaw_rad: float | None,
        frame: int,
        via_command_int: bool,
    ) -> Outcome:
        """MAV_CMD_DO_REPOSITION. ``None`` stands for "unchanged" (NaN / INT32_MAX)."""
        if self.is_px4:
            # PX4 takes z as AMSL whatever the frame says.
            up = None if alt is None else alt - self.config.home.alt_amsl_m
        else:
            if not via_command_int:
                return Outcome(UNSUPPORTED)
            if alt is None:
                up = None
            else:
                up = self._alt_to_up(alt, frame)
                if up is None:
                    return Outcome(DENIED, "Reposition: unsupported frame")
        if not (self.armed and self.in_air):
            if self.is_px4:
                # PX4's commander switches to Hold and ACKs; its navigator ignores the
                # position while disarmed (issue 3: "acts only when armed").
                self._set_px4_mode(ap.PX4_SUB_AUTO_LOITER)
                return Outcome(ACCEPTED)
            return Outcome(FAILED, "Reposition: not flying")
        east, north = (self.east_m, self.north_m)
        if lat is not None and lon is not None:
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return Outcome(DENIED, "Reposition: invalid position")
            east, north = self.geo_to_en(lat, lon)
        self.target_enu = (east, north, self.up_m if up is None else up)
        self.nav = Nav.GOTO
        if self.is_px4:
            self._set_px4_mode(ap.PX4_SUB_AUTO_LOITER)
            if yaw_rad is not None:
                self.yaw_target_deg = math.degrees(yaw_rad) % 360.0
                self.yaw_follows_track = False
        else:
            # ArduCopter: DO_REPOSITION's yaw is ignored; the nose follows the track, then
            # holds. A CONDITION_YAW sent afterwards overrides it.
            self._set_copter_mode("guided")
            self.yaw_target_deg = None
            self.yaw_follows_track = True
        return Outcome(ACCEPTED)

    def cmd_condition_yaw(self, angle_deg: float, direction: float, relative: bool) -> Outcome:
        if self.is_px4:
            return Outcome(UNSUPPORTED)
        if not (0.0 <= angle_deg <= 360.0) or direction not in (-1.0, 0.0, 1.0):
            return Outcome(FAILED)
        target = (self.heading_deg + direction * angle_deg if relative else angle_deg) % 360.0
        self.yaw_target_deg = target
        self.yaw_follows_track = False
        return Outcome(ACCEPTED)

    def position_target(
        self,
        lat: float | None,
        lon: float | None,
        alt: float | None,
        frame: int,
        yaw_rad: float | None,
    ) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT (ArduCopter): applied only in GUIDED and armed."""
        if self.is_px4 or self.mode_name != "guided" or not self.armed or not self.in_air:
            return False
        east, north, up = self.east_m, self.north_m, self.up_m
        if lat is not None and lon is not None:
            east, north = self.geo_to_en(lat, lon)
        if alt is not None:
            new_up = self._alt_to_up(alt, frame)
            if new_up is None:
                return False
            up = new_up
        self.target_enu = (east, north, up)
        self.nav = Nav.GOTO
        if yaw_rad is not None:
            self.yaw_target_deg = math.degrees(yaw_rad) % 360.0
            self.yaw_follows_track = False
        else:
            self.yaw_follows_track = True
        return True

    # ---- physics ------------------------------------------------------------------------
    def step(self, dt: float, now_s: float) -> None:
        """Advance by ``dt`` seconds."""
        cfg = self.config
        if self.armed and self.nav is Nav.GROUND:
            if self.armed_idle_since_s is None:
                self.armed_idle_since_s = now_s
            elif now_s - self.armed_idle_since_s >= cfg.auto_disarm_s:
                self._disarm()
        if self.nav is Nav.GROUND:
            self.vel_enu = (0.0, 0.0, 0.0)
            self.fence_breached = False
            self._battery_step(dt)
            return
        self._check_fence()
        te, tn, tu = self._current_target()
        de, dn, du = te - self.east_m, tn - self.north_m, tu - self.up_m
        dist_h = math.hypot(de, dn)
        ve, vn, vu = self.vel_enu
        # Horizontal: head for the target at the cruise speed, brake in time to stop on it
        # (v^2 = 2 a d), never change velocity faster than the acceleration: a new target at
        # an angle to the current velocity makes the vehicle turn in an arc, overshooting the
        # straight line the way a real position controller does.
        accel = cfg.accel_m_s2 or math.inf
        speed = min(cfg.max_speed_m_s or 0.0, _braking(accel, dist_h), dist_h / dt)
        want_e, want_n = (de / dist_h * speed, dn / dist_h * speed) if dist_h > 1e-9 else (0, 0)
        ve, vn = _limited((ve, vn), (want_e, want_n), accel * dt)
        # Vertical: the same with the climb (takeoff) / descent rate and vertical acceleration.
        up_rate = cfg.takeoff_rate_m_s if self.nav is Nav.TAKEOFF else cfg.climb_rate_m_s
        rate = (up_rate if du > 0 else cfg.descent_rate_m_s) or 0.0
        accel_z = cfg.accel_z_m_s2 or math.inf
        want_u = math.copysign(min(rate, _braking(accel_z, abs(du)), abs(du) / dt), du)
        (vu,) = _limited((vu,), (want_u,), accel_z * dt)
        self.east_m += ve * dt
        self.north_m += vn * dt
        self.up_m += vu * dt
        self.vel_enu = (ve, vn, vu)
        self._yaw_step(dt, ve, vn)
        left_h = math.hypot(te - self.east_m, tn - self.north_m)
        self._nav_transitions(left_h, abs(tu - self.up_m))
        self._battery_step(dt)

    def _battery_step(self, dt: float) -> None:
        """Drain at the phase's rate (this step's velocity) and let the autopilot's
        battery failsafe react: its texts, its mode (unless already in it), a disarm."""
        cfg = self.config
        ve, vn, vu = self.vel_enu
        multiplier = phase_multiplier(
            cfg.drain_rates,
            math.hypot(ve, vn),
            vu,
            cfg.max_speed_m_s or 0.0,
            cfg.climb_rate_m_s or 0.0,
            cfg.descent_rate_m_s or 0.0,
        )
        reaction = self.battery.step(
            dt, armed=self.armed, in_air=self.in_air, multiplier=multiplier
        )
        self.statustexts.extend(reaction.texts)
        if reaction.disarm:
            self._disarm()
        elif reaction.mode is not None and reaction.mode != self.mode_name:
            self.take_over(reaction.mode)

    def swap_battery(self) -> bool:
        """A fresh battery, only for a vehicle on the ground and disarmed (else nothing)."""
        if self.armed or self.in_air:
            return False
        self.battery.swap()
        return True

    def _current_target(self) -> tuple[float, float, float]:
        if self.nav is Nav.RTL:
            he, hn, hu = self.home_enu
            rtl_up = max(self.up_m, hu + (self.config.rtl_alt_m or 0.0))
            if math.hypot(he - self.east_m, hn - self.north_m) > 0.5:
                if self.up_m < rtl_up - 0.5:
                    return (self.east_m, self.north_m, rtl_up)
                return (he, hn, self.up_m)
            return (he, hn, hu)
        if self.nav is Nav.LAND:
            return (self.east_m, self.north_m, self.home_enu[2] - 1.0)
        return self.target_enu or (self.east_m, self.north_m, self.up_m)

    def _yaw_step(self, dt: float, ve: float, vn: float) -> None:
        target = self.yaw_target_deg
        if self.yaw_follows_track and math.hypot(ve, vn) > 0.5:
            target = math.degrees(math.atan2(ve, vn)) % 360.0
        if target is None:
            return
        diff = (target - self.heading_deg + 540.0) % 360.0 - 180.0
        max_step = (self.config.yaw_rate_deg_s or 0.0) * dt
        self.heading_deg = (self.heading_deg + max(-max_step, min(max_step, diff))) % 360.0

    def _nav_transitions(self, dist_h: float, dist_v: float) -> None:
        ground = self.home_enu[2]
        if (
            self.nav in (Nav.LAND, Nav.RTL)
            and self.up_m <= ground + 0.05
            and (self.nav is Nav.LAND or dist_h < 0.5)
        ):
            self.up_m = ground
            self._disarm()  # the mode stays RTL / LAND until changed
            return
        if self.nav is Nav.TAKEOFF and dist_v < 0.05:
            self.nav = Nav.HOLD
            if self.is_px4:
                self._set_px4_mode(ap.PX4_SUB_AUTO_LOITER)

    def fence_active(self) -> bool:
        return self.fence is not None and (self.is_px4 or self.fence_enabled)

    def _check_fence(self) -> None:
        """Outside its fence polygon or above its ceiling, the autopilot's fence failsafe
        returns it home (once per flight, as both autopilots do by default)."""
        if self.fence_breached or not self.fence_active() or self.nav in (Nav.RTL, Nav.LAND):
            return
        pos = self.position()
        above = self.fence_ceiling_m > 0 and self.up_m - self.home_enu[2] > self.fence_ceiling_m
        assert self.fence is not None
        if above or not _inside(pos.lat, pos.lon, self.fence):
            self.fence_breached = True
            self.failsafe("geofence")

    # ---- someone else flies it ----------------------------------------------------------
    def take_over(self, mode: str, text: str = "", severity: int = 4) -> None:
        """Another pilot (an RC mode switch, sticks moved) or the autopilot itself (a
        failsafe) puts the vehicle in ``mode``: no command, no ACK, only the new mode in the
        next HEARTBEAT and, when ``text`` is given, a STATUSTEXT as the real one sends.

        PX4 names: ``posctl``, ``altctl``, ``manual``, ``stabilized``, ``hold``, ``rtl``,
        ``land``, ``mission``; ArduCopter: any of :data:`fleet.autopilots.COPTER_MODES`. The
        simulated vehicle holds where it is in the modes a pilot flies by hand (no sticks are
        simulated), returns in RTL / SMART_RTL and lands in LAND.
        """
        if self.is_px4:
            manual = {"manual": 1, "altctl": 2, "posctl": 3, "stabilized": 7}
            auto = {"hold": 3, "mission": 4, "rtl": 5, "land": 6}
            if mode in manual:
                self.custom_mode = ap.px4_custom_mode(manual[mode], 0)
            elif mode in auto:
                self._set_px4_mode(auto[mode])
            else:
                raise ValueError(f"unknown PX4 mode {mode!r}")
        else:
            if mode not in ap.COPTER_MODE_NUMBERS:
                raise ValueError(f"unknown ArduCopter mode {mode!r}")
            self._set_copter_mode(mode)
        if mode in ("rtl", "smart_rtl"):
            self._start_rtl()
        elif mode == "land":
            self._start_land()
        else:
            self._hold_here()
        if text:
            self.statustexts.append((severity, text))

    def rc_override(self) -> None:
        """A pilot moves the sticks. PX4 (COM_RC_OVERRIDE) leaves an auto mode for Position
        and says so; ArduCopter ignores sticks in GUIDED, so its pilot flips the mode switch
        to LOITER (no STATUSTEXT)."""
        if self.is_px4:
            self.take_over("posctl", "Pilot took over using sticks", severity=6)
        else:
            self.take_over("loiter")

    def failsafe(self, kind: str) -> None:
        """The autopilot's own failsafe ``kind`` (``battery``, ``geofence``, ``link``,
        ``ekf``) triggers: the mode its failsafe action puts it in (when enabled) and the
        STATUSTEXT it sends (PX4 commander's failsafe framework, ArduCopter events.cpp /
        ekf_check.cpp)."""
        if kind not in FAILSAFES:
            raise ValueError(f"failsafe kind must be one of {sorted(FAILSAFES)}, got {kind!r}")
        mode, text = FAILSAFES[kind][self.config.autopilot]
        self.take_over(mode, text, severity=2)

    # ---- reboot -------------------------------------------------------------------------
    def reboot(self, now_s: float) -> None:
        """Power-cycle: back on the ground where it is, disarmed, start-up delays again."""
        self.boot_s = now_s
        self._disarm()
        self.up_m = self.home_enu[2]
        self.yaw_target_deg = None
        self.yaw_follows_track = False
        if self.is_px4:
            self._set_px4_mode(ap.PX4_SUB_AUTO_LOITER)
        else:
            self._set_copter_mode("stabilize")


def _inside(lat: float, lon: float, ring: list[tuple[float, float]]) -> bool:
    """Whether ``(lat, lon)`` is inside the polygon ``ring`` (ray casting)."""
    inside = False
    j = len(ring) - 1
    for i, (yi, xi) in enumerate(ring):
        yj, xj = ring[j]
        if (yi > lat) != (yj > lat) and lon < (xj - xi) * (lat - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


def _braking(accel: float, distance: float) -> float:
    """The highest speed from which ``accel`` still stops within ``distance``."""
    return math.sqrt(2.0 * accel * distance) if math.isfinite(accel) else math.inf


def _limited(
    current: tuple[float, ...], wanted: tuple[float, ...], max_change: float
) -> tuple[float, ...]:
    """``wanted``, or the step from ``current`` towards it of length ``max_change``."""
    change = [w - c for c, w in zip(current, wanted, strict=True)]
    size = math.hypot(*change)
    if size <= max_change:
        return wanted
    return tuple(c + d * max_change / size for c, d in zip(current, change, strict=True))
