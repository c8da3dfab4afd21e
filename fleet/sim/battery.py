"""The battery of one simulated multicopter: charge drained by flight phase, what the
autopilot's battery monitor reports, and its battery failsafe at the default parameters.

Energy: a full battery hovers ``endurance_min`` minutes (:class:`fleet.endurance.DrainRates`
gives the other phases as multiples of hover). ``time_scale`` is the speed-up of a simulation
run faster than life (:func:`benchmarks.sim_service.scale_to_speedup` sets it with the speeds):
a 25-minute battery empties in 25/X wall minutes, and the autopilots' own time constants (PX4's
current averaging, ArduPilot's low-voltage timer) shrink alike.

What the two autopilots send (sources read for this):

* PX4 (``src/lib/battery/battery.cpp``, ``src/modules/mavlink/streams/BATTERY_STATUS.hpp``):
  ``battery_remaining`` rounded, ``current_battery`` the filtered current in cA,
  ``current_consumed`` the integrated mAh, ``energy_consumed`` -1, cell voltages (the pack
  voltage split over ``BAT1_N_CELLS``), ``time_remaining`` = remaining mAh / a 50 s average of
  the current while armed (at least 1; 0 when unknown: PX4 needs ``BAT1_CAPACITY``, default -1,
  which the simulated PX4 is taken to have set), ``charge_state`` from the warning level.
  Warning levels (``battery_params_common.c``): ``BAT_LOW_THR`` 0.15, ``BAT_CRIT_THR`` 0.07,
  ``BAT_EMERGEN_THR`` 0.05 of charge. The failsafe (``commander/failsafe/failsafe.cpp``
  ``fromBatteryWarningActParam``) acts by ``COM_LOW_BAT_ACT``, default 0 = warning only (1
  Return, 2 Land, 3 Return at critical and Land at emergency); only while armed and only for a
  level worse than at arming. PX4 sends its failsafe sentences as EVENTs
  (``framework.cpp`` ``notifyUser``); the simulator sends the same sentences as STATUSTEXTs.
* ArduCopter (``libraries/GCS_MAVLink/GCS_Common.cpp`` ``send_battery_status``,
  ``libraries/AP_BattMonitor``): the pack voltage in the first cell (an analog monitor has no
  cells), current in cA, consumed mAh and hJ, percent from ``BATT_CAPACITY`` (3300 mAh)
  truncated, ``time_remaining`` 0 (only smart batteries report one), ``charge_state`` from the
  failsafe state. Failsafe (``AP_BattMonitor_Backend::update_failsafes``, defaults in
  ``AP_BattMonitor_Params.cpp``): low below ``BATT_LOW_VOLT`` 10.5 V (Copter) for
  ``BATT_LOW_TIMER`` 10 s, ``BATT_LOW_MAH``/``BATT_CRT_VOLT``/``BATT_CRT_MAH`` 0 = off;
  actions ``BATT_FS_LOW_ACT``/``BATT_FS_CRT_ACT`` default 0 = none; checked only while armed;
  texts "Battery 1 is low 10.49V used 2489 mAh" (``check_failsafes``) then "Battery
  Failsafe", or on the ground "Battery Failsafe - Disarming" and a disarm
  (``ArduCopter/events.cpp`` ``handle_battery_failsafe``). Arming is refused below the low
  voltage ("Battery 1 low voltage failsafe", ``arming_checks``). The voltage follows the
  3S LiPo resting curve of ArduPilot's SITL (``libraries/SITL/SIM_Battery.cpp``, 12.6 V full),
  on which 10.5 V is about 24.5 % charge.

Voltage sag under load is not simulated (the ArduPilot timer exists to ride it out).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from fleet.endurance import DrainRates, hover_drain_pct_s

if TYPE_CHECKING:
    from fleet.sim.vehicle import SimConfig

# MAVLink MAV_SEVERITY and MAV_BATTERY_CHARGE_STATE values used here
EMERGENCY, CRITICAL, WARNING = 0, 2, 4
CHARGE_OK, CHARGE_LOW, CHARGE_CRITICAL, CHARGE_EMERGENCY = 1, 2, 3, 4
INT16_MAX = 32767
UINT16_MAX = 65535

#: Warning levels (PX4 battery_status warning; ArduPilot uses the first three)
NONE, LOW, CRIT, EMERG = 0, 1, 2, 3
LEVEL_NAMES = {LOW: "low", CRIT: "critical", EMERG: "emergency"}

#: ArduPilot SITL's LiPo cell resting voltage over charge, a subset of SIM_Battery.cpp's table
#: (percent, volts per cell, 4.173 V = full), enough to place the failsafe voltages.
_LIPO_CURVE = (
    (100.0, 4.173),
    (80.77, 3.987),
    (61.54, 3.833),
    (50.0, 3.742),
    (38.46, 3.636),
    (30.77, 3.543),
    (23.08, 3.462),
    (15.38, 3.296),
    (7.69, 3.165),
    (2.0, 2.977),
    (0.0, 2.0),
)


@dataclass(frozen=True)
class Px4Battery:
    """PX4's battery parameters (defaults: PX4's, capacity a typical 4S pack's)."""

    low_thr: float = 0.15  # BAT_LOW_THR
    crit_thr: float = 0.07  # BAT_CRIT_THR
    emergen_thr: float = 0.05  # BAT_EMERGEN_THR
    low_bat_act: int = 0  # COM_LOW_BAT_ACT: 0 warn, 1 Return, 2 Land, 3 Return then Land
    n_cells: int = 4  # BAT1_N_CELLS
    v_empty: float = 3.6  # BAT1_V_EMPTY
    v_charged: float = 4.05  # BAT1_V_CHARGED
    capacity_mah: float = 5000.0  # BAT1_CAPACITY (PX4's default -1 disables time_remaining)
    average_tau_s: float = 50.0  # battery.cpp _current_average_filter_a

    def __post_init__(self) -> None:
        if not 0.0 < self.emergen_thr < self.crit_thr < self.low_thr < 1.0:
            raise ValueError("need 0 < BAT_EMERGEN_THR < BAT_CRIT_THR < BAT_LOW_THR < 1")
        if self.low_bat_act not in (0, 1, 2, 3):
            raise ValueError(f"COM_LOW_BAT_ACT must be 0..3, got {self.low_bat_act}")
        if not (self.n_cells >= 1 and 0.0 < self.v_empty < self.v_charged):
            raise ValueError("need BAT1_N_CELLS >= 1 and 0 < BAT1_V_EMPTY < BAT1_V_CHARGED")
        if not self.capacity_mah > 0.0:
            raise ValueError(f"capacity_mah must be > 0, got {self.capacity_mah}")


@dataclass(frozen=True)
class ArduPilotBattery:
    """ArduCopter's battery monitor parameters (its defaults; SITL's 3S 12.6 V pack)."""

    capacity_mah: float = 3300.0  # BATT_CAPACITY
    low_volt: float = 10.5  # BATT_LOW_VOLT (Copter's default)
    low_timer_s: float = 10.0  # BATT_LOW_TIMER
    low_mah: float = 0.0  # BATT_LOW_MAH (0: off)
    crt_volt: float = 0.0  # BATT_CRT_VOLT (0: off)
    crt_mah: float = 0.0  # BATT_CRT_MAH (0: off)
    fs_low_act: int = 0  # BATT_FS_LOW_ACT: 0 none, 1 Land, 2 RTL, 3 SmartRTL/RTL, 4 SmartRTL/Land
    fs_crt_act: int = 0  # BATT_FS_CRT_ACT, same values
    max_voltage: float = 12.6  # SIM_BATT_VOLTAGE

    def __post_init__(self) -> None:
        for name in ("low_volt", "low_timer_s", "low_mah", "crt_volt", "crt_mah"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("fs_low_act", "fs_crt_act"):
            if getattr(self, name) not in _ARDU_ACTIONS:
                raise ValueError(f"{name} must be one of {sorted(_ARDU_ACTIONS)}")
        if not (self.capacity_mah > 0.0 and self.max_voltage > 0.0):
            raise ValueError("capacity_mah and max_voltage must be > 0")


#: BATT_FS_*_ACT -> the mode it takes (None: no action); SmartRTL flies the RTL path here.
_ARDU_ACTIONS: dict[int, str | None] = {
    0: None,
    1: "land",
    2: "rtl",
    3: "smart_rtl",
    4: "smart_rtl",
}

BatteryParams = Px4Battery | ArduPilotBattery


@dataclass(frozen=True)
class Reaction:
    """What the autopilot does about its battery this step: texts to send, a mode, a disarm."""

    texts: tuple[tuple[int, str], ...] = ()
    mode: str | None = None
    disarm: bool = False


def phase_multiplier(
    rates: DrainRates, h_speed: float, v_speed: float, cruise: float, climb: float, descent: float
) -> float:
    """Drain in flight as a multiple of hover: each phase's extra blends in with the speed as a
    share of its full rate (ignoring the first tenth: a vehicle settling on a hold point)."""

    def share(speed: float, full: float) -> float:
        return min(1.0, max(0.0, (speed / full - 0.1) / 0.9)) if full > 0 else 0.0

    m = 1.0 + (rates.forward - 1.0) * share(h_speed, cruise)
    if v_speed > 0.0:
        m += (rates.climb - 1.0) * share(v_speed, climb)
    elif v_speed < 0.0:
        m += (rates.descent - 1.0) * share(-v_speed, descent)
    return max(0.0, m)


@dataclass
class SimBattery:
    """The battery's state (``percent``) and the monitor/failsafe state of its autopilot."""

    params: BatteryParams
    hover_pct_s: float
    idle_pct_s: float
    rates: DrainRates = field(default_factory=DrainRates)
    time_scale: float = 1.0
    percent: float = 100.0
    drain_pct_s: float = 0.0
    average_pct_s: float = 0.0
    consumed_wh: float = 0.0
    warning: int = NONE
    warning_at_arming: int = NONE
    low_voltage_since_s: float | None = None
    #: every failsafe level reached, in order (benchmarks check that none ever was)
    triggered: list[str] = field(default_factory=list)
    _clock_s: float = 0.0

    def __post_init__(self) -> None:
        self.average_pct_s = self.hover_pct_s  # PX4 starts from BAT_AVRG_CURRENT, ~hover

    @classmethod
    def create(
        cls,
        params: BatteryParams,
        *,
        endurance_min: float,
        time_scale: float,
        rates: DrainRates,
        percent: float,
        hover_override_pct_s: float | None = None,
        idle_override_pct_s: float | None = None,
    ) -> SimBattery:
        """From a vehicle's config; the overrides are fixed %/s on the simulator's clock."""
        if not (math.isfinite(time_scale) and time_scale > 0.0):
            raise ValueError(f"battery_time_scale must be > 0, got {time_scale}")
        hover = hover_drain_pct_s(endurance_min) * time_scale
        for name, value in (("flying", hover_override_pct_s), ("armed", idle_override_pct_s)):
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"battery_drain_pct_s_{name} must be >= 0, got {value}")
        if hover_override_pct_s is not None:
            hover = hover_override_pct_s
        idle = hover * rates.idle if idle_override_pct_s is None else idle_override_pct_s
        return cls(params, hover, idle, rates, time_scale, percent=percent)

    @property
    def is_px4(self) -> bool:
        return isinstance(self.params, Px4Battery)

    # ---- what the monitor measures ------------------------------------------------------
    def voltage(self) -> float:
        p = self.params
        soc = max(0.0, min(100.0, self.percent))
        if isinstance(p, Px4Battery):
            # the inverse of PX4's voltage-based estimate, so both estimates agree
            return p.n_cells * (p.v_empty + (p.v_charged - p.v_empty) * soc / 100.0)
        for (hi_pct, hi_v), (lo_pct, lo_v) in itertools.pairwise(_LIPO_CURVE):
            if soc >= lo_pct:
                cell = lo_v + (soc - lo_pct) / (hi_pct - lo_pct) * (hi_v - lo_v)
                return cell / _LIPO_CURVE[0][1] * p.max_voltage
        return 0.0

    def current_a(self) -> float:
        return self.drain_pct_s / 100.0 * self.params.capacity_mah / 1000.0 * 3600.0

    def consumed_mah(self) -> float:
        return (100.0 - self.percent) / 100.0 * self.params.capacity_mah

    def remaining_reported(self) -> int:
        """BATTERY_STATUS/SYS_STATUS battery_remaining: PX4 rounds, ArduPilot truncates."""
        soc = max(0.0, min(100.0, self.percent))
        return round(soc) if self.is_px4 else int(soc)

    def time_remaining_s(self) -> int:
        """BATTERY_STATUS.time_remaining: PX4's estimate (>= 1), 0 = not reported."""
        if not self.is_px4 or self.average_pct_s <= 0.0:
            return 0
        return max(int(self.percent / self.average_pct_s), 1)

    def charge_state(self) -> int:
        return {NONE: CHARGE_OK, LOW: CHARGE_LOW, CRIT: CHARGE_CRITICAL}.get(
            self.warning, CHARGE_EMERGENCY
        )

    def battery_status_args(self) -> tuple[object, ...]:
        """Positional arguments of pymavlink's ``battery_status_encode``, as each sends them."""
        mv = round(self.voltage() * 1000.0)
        current = min(INT16_MAX, round(self.current_a() * 100.0))
        consumed = round(self.consumed_mah())
        if isinstance(self.params, Px4Battery):
            n = self.params.n_cells
            cells = [mv // n] * min(n, 10) + [UINT16_MAX] * (10 - min(n, 10))
            return (0, 1, 1, INT16_MAX, cells, current, consumed, -1,
                    self.remaining_reported(), self.time_remaining_s(), self.charge_state(),
                    [0, 0, 0, 0], 0, 0)  # fmt: skip
        cells = [min(mv, UINT16_MAX - 1)] + [UINT16_MAX] * 9
        return (0, 0, 0, INT16_MAX, cells, current, consumed, round(self.consumed_wh * 36.0),
                self.remaining_reported(), 0, self.charge_state(), [0, 0, 0, 0], 0, 0)  # fmt: skip

    # ---- the autopilot's rules ----------------------------------------------------------
    def arming_refusal(self) -> str | None:
        """ArduPilot refuses to arm below its low-voltage threshold (no timer there)."""
        p = self.params
        if isinstance(p, ArduPilotBattery) and p.low_volt > 0 and self.voltage() < p.low_volt:
            return "PreArm: Battery 1 low voltage failsafe"
        return None

    def on_arm(self) -> None:
        self.warning_at_arming = self.warning

    def swap(self) -> None:
        """A fresh, full battery: the monitor and failsafe state start over."""
        self.percent = 100.0
        self.consumed_wh = 0.0
        self.warning = self.warning_at_arming = NONE
        self.low_voltage_since_s = None
        self.average_pct_s = self.hover_pct_s

    def step(
        self,
        dt: float,
        *,
        armed: bool,
        in_air: bool,
        multiplier: float,
    ) -> Reaction:
        """Drain for ``dt`` seconds (``multiplier`` x hover in the air) and run the failsafe."""
        self._clock_s += dt
        if in_air:
            self.drain_pct_s = self.hover_pct_s * multiplier
        else:
            self.drain_pct_s = self.idle_pct_s if armed else 0.0
        volts = self.voltage()
        self.percent = max(0.0, self.percent - self.drain_pct_s * dt)
        self.consumed_wh += volts * self.current_a() * dt / 3600.0
        if armed:
            # PX4's average current for time_remaining, updated only while armed
            p = self.params
            tau = p.average_tau_s / self.time_scale if isinstance(p, Px4Battery) else 1.0
            self.average_pct_s += (self.drain_pct_s - self.average_pct_s) * dt / (tau + dt)
        if isinstance(self.params, Px4Battery):
            return self._px4_failsafe(self.params, armed, in_air)
        return self._ardupilot_failsafe(self.params, armed, in_air)

    def _px4_failsafe(self, p: Px4Battery, armed: bool, in_air: bool) -> Reaction:
        soc = self.percent / 100.0
        level = (
            EMERG
            if soc < p.emergen_thr
            else CRIT
            if soc < p.crit_thr
            else LOW
            if soc < p.low_thr
            else NONE
        )
        if level <= self.warning:
            return Reaction()  # the warning only rises until a fresh battery
        self.warning = level
        if not armed:
            return Reaction()  # the failsafe state machine acts on armed vehicles only
        self.triggered.append(LEVEL_NAMES[level])
        act = p.low_bat_act if level > self.warning_at_arming else 0
        mode = None
        if level == CRIT and act in (1, 3):
            mode = "rtl"
        elif level == CRIT and act == 2:
            mode = "land"
        elif level == EMERG and act == 1:
            mode = "rtl"
        elif level == EMERG and act in (2, 3):
            mode = "land"
        if mode is None or not in_air:
            warn = {
                LOW: (WARNING, "Low battery level, return advised"),
                CRIT: (CRITICAL, "Critical battery level, land now"),
                EMERG: (EMERGENCY, "Emergency battery level, land immediately"),
            }[level]
            return Reaction((warn,))
        action = "Return" if mode == "rtl" else "Land"
        text = f"Failsafe activated: battery {LEVEL_NAMES[level]}, {action}"
        return Reaction(((CRITICAL, text),), mode=mode)

    def _ardupilot_failsafe(self, p: ArduPilotBattery, armed: bool, in_air: bool) -> Reaction:
        if not armed:
            self.low_voltage_since_s = None
            return Reaction()  # AP_BattMonitor::check_failsafes runs only when armed
        volts = self.voltage()
        left_mah = p.capacity_mah - self.consumed_mah()
        timer = p.low_timer_s / self.time_scale
        low_v = p.low_volt > 0 and volts < p.low_volt
        crit_v = p.crt_volt > 0 and volts < p.crt_volt
        if low_v or crit_v:
            if self.low_voltage_since_s is None:
                self.low_voltage_since_s = self._clock_s
        else:
            self.low_voltage_since_s = None
        held = (
            self.low_voltage_since_s is not None
            and timer > 0
            and self._clock_s - self.low_voltage_since_s > timer
        )
        level = NONE
        if (crit_v and held) or (p.crt_mah > 0 and left_mah < p.crt_mah):
            level = CRIT
        elif (low_v and held) or (p.low_mah > 0 and left_mah < p.low_mah):
            level = LOW
        if level <= self.warning:
            return Reaction()
        self.warning = level
        self.triggered.append(LEVEL_NAMES[level])
        name = LEVEL_NAMES[level]
        texts = [(WARNING, f"Battery 1 is {name} {volts:.2f}V used {self.consumed_mah():.0f} mAh")]
        if not in_air:
            texts.append((WARNING, "Battery Failsafe - Disarming"))
            return Reaction(tuple(texts), disarm=True)
        texts.append((WARNING, "Battery Failsafe"))
        mode = _ARDU_ACTIONS[p.fs_crt_act if level == CRIT else p.fs_low_act]
        return Reaction(tuple(texts), mode=mode)


def default_params(is_px4: bool) -> BatteryParams:
    return Px4Battery() if is_px4 else ArduPilotBattery()


def battery_for(config: SimConfig, percent: float | None = None) -> SimBattery:
    """A vehicle's battery as configured, at ``percent`` (default ``battery_percent``)."""
    assert config.battery is not None
    return SimBattery.create(
        config.battery,
        endurance_min=config.endurance_min,
        time_scale=config.battery_time_scale,
        rates=config.drain_rates,
        percent=config.battery_percent if percent is None else percent,
        hover_override_pct_s=config.battery_drain_pct_s_flying,
        idle_override_pct_s=config.battery_drain_pct_s_armed,
    )
