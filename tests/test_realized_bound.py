"""The realized bound's flown measure (:func:`benchmarks.realized_bound.flown`): window
formations flown one after the other with perfect timing."""

from __future__ import annotations

from dataclasses import replace

import pytest

from benchmarks import realized_bound as rb
from fleet.types import Performance


def _short(minutes: float) -> rb._Bound:
    b = rb._Bound.of("report", 6)
    parade = replace(b.setup.parade, duration_s=60.0 * minutes)
    return replace(b, setup=replace(b.setup, parade=parade))


def test_flown_windows_lose_to_flight_and_only_to_flight(monkeypatch: pytest.MonkeyPatch) -> None:
    """At the autopilots' speeds a drone in flight is counted seeing and blind, so blind is
    below seeing; with flights of no time (1 km/s, no overhead) no drone is in flight at a
    sample and the two agree, above what the real speeds realize."""
    b = _short(2.0)
    real = rb.flown(b, 20.0)
    assert real["flown_km"] is not None and real["flown_km"] > 0
    assert real["seeing"] is not None and real["blind"] is not None
    assert 0.0 <= real["blind"] < real["seeing"] <= 1.0
    assert real["unseen_pct_blind"] is not None and 0.0 <= real["unseen_pct_blind"] <= 100.0
    fast = Performance(1000.0, 10.0, 10.0, 1e6, 10.0, 10.0)
    monkeypatch.setattr(rb, "FLEET_PERFORMANCE", (fast, fast))
    monkeypatch.setattr(rb, "MOVE_OVERHEAD_S", 0.0)
    instant = rb.flown(b, 20.0)
    assert instant["seeing"] == pytest.approx(instant["blind"], abs=1e-12)
    assert instant["seeing"] is not None and instant["seeing"] > real["seeing"]
    assert instant["unseen_pct_blind"] == 0.0
