"""``paradeguard spares`` through the installed console script: counts, JSON, option errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(sys.executable).parent / "paradeguard"


def spares(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(SCRIPT), "spares", *args], capture_output=True, text=True, timeout=120, check=False
    )


# The hand-computed case of tests/planner/test_endurance.py: one guard, one spare.
HAND = (
    "--guards", "1", "--event-min", "60", "--endurance-min", "25", "--reserve-pct", "0",
    "--swap-min", "10", "--transit-min", "2", "--takeoff-s", "30", "--landing-s", "30",
    "--overlap-s", "60", "--margin-s", "0",
)  # fmt: skip


def test_the_hand_computed_case_as_json() -> None:
    """One spare, the bound met, reliefs launched at 16.5, 35.5 and 54.5 min."""
    done = spares(*HAND, "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert (out["spares"], out["lower_bound"], out["optimal"]) == (1, 1, True)
    assert [o["launch_s"] / 60 for o in out["plan"]["orders"]] == pytest.approx([16.5, 35.5, 54.5])
    assert out["plan"]["all_held_fraction"] == 1.0
    assert out["fewer"]["lost_guard_s"] == pytest.approx(20 * 60)


def test_the_text_agrees_with_the_json_and_a_route_gives_the_duration() -> None:
    """The printed count is the JSON's; a 5.4 km route at 0.5 m/s is a 3 h event."""
    args = ("--guards", "6", "--route-km", "5.4", "--parade-speed", "0.5", "--reserve-pct", "20")
    text, data = spares(*args), spares(*args, "--json")
    assert text.returncode == 0 and data.returncode == 0, text.stderr + data.stderr
    out = json.loads(data.stdout)
    assert out["event_s"] == pytest.approx(3 * 3600)
    assert f"spares required: {out['spares']} " in text.stdout
    assert out["spares"] >= out["lower_bound"]
    # Only the first hour is printed: fewer order lines than the whole schedule has.
    printed = [line for line in text.stdout.splitlines() if re.search(r"\bv\d+ -> v\d+", line)]
    assert 0 < len(printed) < len(out["plan"]["orders"])
    assert all(o["launch_s"] <= 3600 for o in out["plan"]["orders"][: len(printed)])


def test_a_leg_from_distance_and_speed() -> None:
    """960 straight metres at 10 m/s are flown as the live schedule counts them: 1.25 x the
    distance, rest to rest at the PX4's 3 m/s^2: 1200 / 10 + 10 / 3 s; the same count and
    schedule as a --transit-min of that."""
    at = HAND.index("--transit-min")
    by_distance = spares(*HAND[:at], *HAND[at + 2 :], "--distance-m", "960", "--speed", "10",
                         "--json")  # fmt: skip
    assert by_distance.returncode == 0, by_distance.stderr
    out = json.loads(by_distance.stdout)
    leg_s = 1200.0 / 10.0 + 10.0 / 3.0
    assert out["transit_s"] == pytest.approx(leg_s)
    same = json.loads(spares(*HAND[:at], "--transit-min", str(leg_s / 60.0), *HAND[at + 2 :],
                             "--json").stdout)  # fmt: skip
    assert (out["spares"], out["lower_bound"]) == (same["spares"], same["lower_bound"])
    assert out["station_s"] == pytest.approx(same["station_s"])
    launches = [o["launch_s"] for o in out["plan"]["orders"]]
    assert launches == pytest.approx([o["launch_s"] for o in same["plan"]["orders"]])


def test_take_off_and_landing_come_from_the_heights_and_the_slowest_autopilot() -> None:
    """Without --takeoff-s / --landing-s: 5 s to arm + a climb to the 50 m transit layer at
    the take-off speed + the 20 m down onto the 30 m guard; the landing the 20 m back up and
    50 m down, + 5 s to touch down. PX4 (1.5 m/s up and down) is slower than ArduCopter
    (2.5 up, 1.5 down): a mixed fleet counts PX4's, and ArduPilot's 30 % reserve."""
    base = ("--event-min", "180", "--endurance-min", "25", "--distance-m", "400", "--json")
    px4 = json.loads(spares(*base).stdout)
    ardu = json.loads(spares(*base, "--autopilot", "ardupilot").stdout)
    mixed = json.loads(spares(*base, "--autopilot", "px4", "--autopilot", "ardupilot").stdout)
    up_px4, up_ardu = 5 + 50 / 1.5 + 20 / 1.5, 5 + 50 / 2.5 + 20 / 1.5
    down_px4, down_ardu = 5 + 20 / 1.5 + 50 / 1.5, 5 + 20 / 2.5 + 50 / 1.5
    usable = 25 * 60 * 0.8, 25 * 60 * 0.7  # 20 % reserve, ArduPilot's 30 %
    leg_px4 = 1.25 * 400 / 5 + 5 / 3  # 5 m/s at 3 m/s^2
    leg_ardu = 1.25 * 400 / 10 + 10 / 2.5  # 10 m/s at 2.5 m/s^2

    def station(usable_s: float, up: float, leg: float, down: float) -> float:
        return usable_s - up - 2 * leg - down

    assert px4["station_s"] == pytest.approx(station(usable[0], up_px4, leg_px4, down_px4))
    assert ardu["station_s"] == pytest.approx(station(usable[1], up_ardu, leg_ardu, down_ardu))
    # the mixed fleet: each figure at its slowest (PX4's speeds, the lower acceleration)
    leg_mixed = 1.25 * 400 / 5 + 5 / 2.5
    assert mixed["station_s"] == pytest.approx(station(usable[1], up_px4, leg_mixed, down_px4))
    assert mixed["spares"] >= max(px4["spares"], ardu["spares"])


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("--guards", "0", "--event-min", "60"), "--guards"),
        (("--event-min", "-5"), "--event-min"),
        (("--route-km", "5"), "--parade-speed"),
        (("--event-min", "60", "--endurance-min", "4"), "--endurance-min"),
        (("--event-min", "60", "--reserve-pct", "100"), "--reserve-pct"),
        (("--event-min", "60", "--speed", "5"), "--speed"),
        (("--event-min", "60", "--altitude-m", "40", "--transit-m", "35"), "--transit-m"),
        (("--event-min", "60", "--autopilot", "inav"), "--autopilot"),
        (("--event-min", "60", "--swap-min", "-1"), "--swap-min"),
        (
            (
                "--event-min",
                "sixty",
            ),
            "--event-min",
        ),
        ((), "--event-min"),
    ],
)
def test_bad_options_exit_2_naming_the_option(args: tuple[str, ...], option: str) -> None:
    """A bad or missing option exits 2 and names it."""
    done = spares(*args)
    assert done.returncode == 2
    assert option in done.stderr
