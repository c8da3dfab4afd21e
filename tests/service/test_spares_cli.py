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
    """1200 m at 10 m/s is a 2-minute leg: the same count and schedule as --transit-min 2."""
    at = HAND.index("--transit-min")
    by_distance = spares(*HAND[:at], *HAND[at + 2 :], "--distance-m", "1200", "--speed", "10",
                         "--json")  # fmt: skip
    out = json.loads(by_distance.stdout)
    assert out["transit_s"] == pytest.approx(120.0)
    assert out == json.loads(spares(*HAND, "--json").stdout)


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("--guards", "0", "--event-min", "60"), "--guards"),
        (("--event-min", "-5"), "--event-min"),
        (("--route-km", "5"), "--parade-speed"),
        (("--event-min", "60", "--endurance-min", "4"), "--endurance-min"),
        (("--event-min", "60", "--reserve-pct", "100"), "--reserve-pct"),
        (("--event-min", "60", "--distance-m", "300"), "--speed"),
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
