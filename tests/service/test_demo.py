"""``paradeguard demo`` as a real subprocess: URL and tokens printed, mission and plans over
HTTP, vehicles airborne at their guards, SIGINT lands them and exits cleanly."""

from __future__ import annotations

import os
import queue
import re
import signal
import sqlite3
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import httpx
import pytest

from fleet.altitude import distance_m
from planner.scenarios import get_scenario
from service.demo import home_points_enu, step_interval_s

VEHICLES = 4
STEPS = 3


def _command() -> list[str]:
    script = Path(sys.executable).with_name("paradeguard")
    if script.exists():
        return [str(script), "demo"]
    return [sys.executable, "-m", "service.cli", "demo"]


class Lines:
    """The demo's stdout, line by line, read in a thread (so a hang cannot block the test)."""

    def __init__(self, stream: IO[str]) -> None:
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        regex = re.compile(pattern)
        for line in self.lines:
            if (found := regex.search(line)) is not None:
                return found
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                item = self._queue.get(timeout=left)
            except queue.Empty:
                break
            if item is None:
                break
            line = item
            self.lines.append(line)
            if (found := regex.search(line)) is not None:
                return found
        raise AssertionError(f"no line matching {pattern!r} in:\n" + "\n".join(self.lines))

    def rest(self, timeout_s: float = 5.0) -> list[str]:
        self._thread.join(timeout_s)
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return self.lines
            if item is not None:
                self.lines.append(item)


def guards(plan: dict[str, Any]) -> dict[str, list[float]]:
    return {
        f["properties"]["vehicle"]: f["geometry"]["coordinates"]
        for f in plan["features"]
        if f["properties"]["kind"] == "guard"
    }


@pytest.mark.slow
def test_demo_runs_flies_and_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    """The printed URL and token work, 3 plans arrive, 4 vehicles hover at their guards,
    SIGINT lands them (command log) and exits 0 with an intact database."""
    demo_dir = tmp_path / "demo"
    stderr_path = tmp_path / "stderr.txt"
    args = [
        *_command(),
        *("--vehicles", str(VEHICLES), "--steps", str(STEPS), "--speedup", "50"),
        *("--candidates", "256", "--port", "0", "--once", "--dir", str(demo_dir)),
    ]
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(
            args,
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    assert proc.stdout is not None
    out = Lines(proc.stdout)
    try:
        url = out.wait_for(r"dashboard:\s+(http://127\.0\.0\.1:\d+)/", 30.0).group(1)
        operator = out.wait_for(r"operator token:\s+([0-9a-f]{32})\b", 1.0).group(1)
        observer = out.wait_for(r"observer token:\s+([0-9a-f]{32})\b", 1.0).group(1)
        assert operator != observer
        out.wait_for(r"parade over", 45.0)
        op = {"Authorization": f"Bearer {operator}"}
        ob = {"Authorization": f"Bearer {observer}"}
        with httpx.Client(base_url=url, timeout=10.0) as client:
            assert client.get("/v1/missions").status_code == 401
            missions = client.get("/v1/missions", headers=ob).json()
            assert missions["count"] == 1
            mission = missions["data"][0]
            assert mission["auto_dispatch"] and mission["robots"] == VEHICLES
            assert mission["latest_seq"] == STEPS
            # the observer token reads but may not command
            r = client.post("/v1/fleet/d1/commands", json={"command": "hold"}, headers=ob)
            assert r.status_code == 403
            plans = client.get(f"/v1/missions/{mission['id']}/plans", headers=ob).json()
            assert [p["properties"]["seq"] for p in plans["data"]] == list(range(1, STEPS + 1))
            latest = client.get(f"/v1/missions/{mission['id']}/plans/latest", headers=op).json()
            targets = guards(latest)
            assert sorted(targets) == [f"d{i}" for i in range(1, VEHICLES + 1)]

            def misses() -> dict[str, Any]:
                fleet = client.get("/v1/fleet", headers=ob).json()["data"]
                bad: dict[str, Any] = {}
                for v in fleet:
                    lon, lat, alt = targets[v["id"]]
                    pos = v["position"]
                    off = distance_m(pos["lat"], pos["lon"], lat, lon) if pos else None
                    if not (
                        v["in_air"]
                        and off is not None
                        and off <= 3.0
                        and abs(pos["alt_amsl_m"] - alt) <= 2.0
                    ):
                        bad[v["id"]] = (v["in_air"], off, pos)
                return bad

            end = time.monotonic() + 30.0
            while (left := misses()) and time.monotonic() < end:
                time.sleep(0.25)
            assert not left, left
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=45.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
    lines = out.rest()
    text = "\n".join(lines)
    errors = stderr_path.read_text()
    assert code == 0, text + errors
    assert f"landed: {VEHICLES} of {VEHICLES} vehicles on the ground" in text, text
    assert "Traceback" not in text
    assert "Traceback" not in errors, errors
    # the database: intact, readable, the landing in its command log
    db = demo_dir / "paradeguard.sqlite"
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        # one plan per step; landing by hand adds re-plan revisions of the last step
        assert conn.execute("SELECT COUNT(DISTINCT seq) FROM plans").fetchone()[0] == STEPS
        landed = conn.execute(
            "SELECT vehicle FROM commands WHERE command = 'land' AND result = 'ok'"
        ).fetchall()
        assert sorted(v for (v,) in landed) == [f"d{i}" for i in range(1, VEHICLES + 1)]
        gotos = conn.execute("SELECT COUNT(*) FROM commands WHERE command = 'goto'").fetchone()
        assert gotos[0] >= VEHICLES
    finally:
        conn.close()
    tokens = demo_dir / "tokens.txt"
    assert stat.S_IMODE(tokens.stat().st_mode) == 0o600
    assert f"{operator} operator" in tokens.read_text()


@pytest.mark.parametrize("name", ["report", "rotated"])
def test_demo_pace_and_homes(name: str) -> None:
    """Steps come a few seconds apart at speed-up 10 and 5x faster at 50; 24 homes are
    15 m apart, inside the geofence and clear of every building."""
    from shapely.geometry import Point, Polygon, box

    scenario = get_scenario(name)
    assert 2.0 < step_interval_s(scenario, 10.0) < 8.0
    assert step_interval_s(scenario, 50.0) == pytest.approx(step_interval_s(scenario, 10.0) / 5)
    homes = home_points_enu(scenario, 24)
    assert homes.shape == (24, 2)
    gaps = [
        float(((homes[i] - homes[j]) ** 2).sum() ** 0.5)
        for i in range(len(homes))
        for j in range(i + 1, len(homes))
    ]
    assert min(gaps) >= 15.0 - 1e-9
    fence = Polygon(scenario.geofence) if scenario.geofence is not None else box(*scenario.bounds)
    for x, y in homes:
        point = Point(x, y)
        assert fence.contains(point)
        assert all(Polygon(b.footprint).distance(point) >= 10.0 for b in scenario.buildings)


def test_demo_port_taken_moves_to_the_next_free_one() -> None:
    """A busy --port makes the demo listen on the next free port, not fail."""
    from service.demo import bind_socket

    busy = bind_socket("127.0.0.1", 0)
    busy.listen()
    port = busy.getsockname()[1]
    try:
        if port >= 65_535:
            pytest.fail("the OS gave the last port; cannot test the next one")
        sock = bind_socket("127.0.0.1", port)
        try:
            assert sock.getsockname()[1] > port
        finally:
            sock.close()
    finally:
        busy.close()
