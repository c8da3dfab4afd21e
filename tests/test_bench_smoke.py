"""Smoke test of ``make bench``: ``python -m benchmarks --quick`` on a shrunk configuration
runs every benchmark and writes the JSON the README table is made from."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import benchmarks.common
import benchmarks.quality
from benchmarks.__main__ import main
from benchmarks.markdown import render


def test_quick_bench_writes_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Both benchmarks run and report a baseline ratio and quality ratios that make sense."""
    monkeypatch.setattr(benchmarks.common, "QUICK_CONFIGS", ((2, 64),))
    monkeypatch.setattr(benchmarks.quality, "QUICK_CONFIGS", ((2, 64),))
    out = tmp_path / "results.json"
    argv = ["--quick", "--only", "step_time,quality", "--milp-time-limit", "2"]
    assert main([*argv, "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["mode"] == "quick"
    assert set(doc["benchmarks"]) == {"step_time", "quality"}
    timing = doc["benchmarks"]["step_time"]["configs"][0]
    assert (timing["robots"], timing["candidates"]) == (2, 64)
    assert timing["ours"]["steps"] == 37
    assert 0 < timing["ours"]["median_ms"] <= timing["ours"]["max_ms"]
    assert timing["speedup_median"] > 0
    assert len(timing["baseline"]["steps"]) >= 1
    quality = doc["benchmarks"]["quality"]["configs"][0]
    assert quality["evaluated"] == 6
    for step in quality["steps"]:
        if step["proven"]:
            for key in ("default", "default_cold", "plain_l1"):
                assert step[key] <= step["milp"] + 1e-6
    tables = render(doc)
    assert "| 2 | 64 |" in tables  # one row per configuration in each table
    assert tables.count("| 2 | 64 |") == 2


def test_unknown_benchmark_is_refused(tmp_path: Path) -> None:
    """``--only`` with an unknown name fails without running anything."""
    assert main(["--only", "nope", "--json", str(tmp_path / "r.json")]) == 2
    assert not (tmp_path / "r.json").exists()


def test_endurance_asks_the_spares_cli_and_restores_the_service_constants(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The endurance benchmark's count is ``paradeguard spares``'s for the same event, and the
    service constants it scales for its speed-up are back to life's after the block (the
    flights themselves take minutes: ``python -m benchmarks.endurance --quick``)."""
    import argparse

    import service.relief_view
    import service.spares
    from benchmarks import endurance
    from benchmarks.sim_service import BENCH_OPTIONS, scaled_fleet_options
    from service.dispatch import DispatchConfig

    parser = argparse.ArgumentParser()
    service.spares.add_arguments(parser)
    reserve = str(endurance.RESERVE_PERCENT)
    argv = ["--event-min", "180", "--distance-m", "462", "--speed", "5", "--reserve-pct", reserve,
            "--autopilot", "px4", "--autopilot", "ardupilot"]  # fmt: skip
    assert service.spares.run(parser.parse_args([*argv, "--json"])) == 0
    cli = json.loads(capsys.readouterr().out)
    ours = endurance.spares_for(3.0, 462.0, 5.0)
    assert ours.spares == cli["spares"] and ours.vehicles == cli["vehicles"]
    life = service.relief_view.ARM_S
    with endurance.scaled_constants(10.0) as scaled:
        during = service.relief_view.ARM_S
        assert scaled["service.relief_view.ARM_S"] == (life, life / 10.0)
    after = service.relief_view.ARM_S
    assert during == life / 10.0 and after == life
    # the dispatcher's flight durations are life's / X too, its own waits and latencies not
    options = scaled_fleet_options(10.0)
    assert options.dispatch.airspace_wait_s == DispatchConfig().airspace_wait_s / 10.0
    assert options.dispatch.launch_retry_s == DispatchConfig().launch_retry_s / 10.0
    assert options.dispatch.stall_s == BENCH_OPTIONS.dispatch.stall_s  # telemetry's, not flight's
    assert options.dispatch.first_command_wait_s == BENCH_OPTIONS.dispatch.first_command_wait_s


def test_endurance_logs_the_commands_of_a_long_gaps_vehicles_and_their_reliefs() -> None:
    """A 20 s gap of d1 with d2 relieving it: d1's and d2's commands from 120 s before the gap
    to its end are logged (parade time at 10x), d3's and those outside the window are not; a
    5 s gap logs nothing."""
    from datetime import UTC, datetime, timedelta

    from benchmarks.endurance import Gap, gap_commands
    from service.store_records import CommandRecord

    t0 = datetime(2026, 12, 18, tzinfo=UTC)

    def sent(vehicle: str, parade_s: float) -> CommandRecord:
        at = t0 + timedelta(seconds=parade_s / 10.0)
        return CommandRecord(0, 1, vehicle, "goto", "{}", at, "ok", None, at)

    gaps = [Gap(600.0, 620.0, 5, 6, unheld={"d1"}), Gap(900.0, 905.0, 5, 6, unheld={"d3"})]
    events = [{"t_min": 9.5, "vehicle": "d2", "action": "launched", "relieves": "d1"}]
    commands = [sent("d1", 470.0), sent("d1", 490.0), sent("d2", 610.0), sent("d1", 630.0)]
    commands += [sent("d3", 610.0), sent("d3", 902.0)]
    logged = gap_commands(gaps, events, commands, t0, 10.0)
    assert [g["vehicles"] for g in logged] == [["d1", "d2"]]
    rows = [(c["vehicle"], c["t_min"]) for c in logged[0]["commands"]]
    assert rows == [("d1", round(490.0 / 60, 3)), ("d2", round(610.0 / 60, 3))]
