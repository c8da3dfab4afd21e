"""``kill -9`` of a real ``paradeguard serve`` while route updates are in flight: after each
restart on the same database every stored update has its plan, seqs increase, the update in
flight is wholly there (a re-post is a replay of its plan) or wholly absent (a re-post plans
it), and the service answers normally."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

KILLS = 5
#: The console script next to this interpreter: the command an operator runs.
PARADEGUARD = Path(sys.executable).with_name("paradeguard")
HOME = "48.8650,2.3200,35"  # the simulated vehicles stand at the start of the route
ROUTE = [[2.3200, 48.8650], [2.3210, 48.8652], [2.3230, 48.8655]]


def _route(route_body: Callable[..., dict[str, Any]], seq: int) -> dict[str, Any]:
    # the route moves east and back: some updates reach new ground (candidates appended)
    shift = 0.0003 * (seq % 5)
    return route_body(seq, [[lon + shift, lat] for lon, lat in ROUTE])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _environment() -> dict[str, str]:
    # nothing of the developer's PARADEGUARD_* reaches the service under test
    return {k: v for k, v in os.environ.items() if not k.startswith("PARADEGUARD_")}


@pytest.fixture
def fleet_file(tmp_path: Path) -> Iterator[Path]:
    """Three simulated vehicles on loopback (one process for the whole test: they outlive
    every service), as a fleet file."""
    sims = subprocess.Popen(
        [str(PARADEGUARD), "sim-fleet", "--vehicles", "3", "--base-port", "0", "--home", HOME],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=_environment(),
        start_new_session=True,
    )
    try:
        assert sims.stdout is not None
        urls = [sims.stdout.readline().split()[-1] for _ in range(3)]
        assert all(url.startswith("udpout://127.0.0.1:") for url in urls), urls
        path = tmp_path / "fleet.toml"
        tables = [f'[[vehicle]]\nid = "d{i + 1}"\nurl = "{url}"\n' for i, url in enumerate(urls)]
        path.write_text("\n".join(tables))
        yield path
    finally:
        sims.send_signal(signal.SIGINT)
        try:
            sims.wait(timeout=5)
        except subprocess.TimeoutExpired:
            sims.kill()
            sims.wait()


class Service:
    """One ``paradeguard serve`` process on the test's database (in its own session, so the
    kill takes anything it started with it)."""

    def __init__(self, db: Path, fleet: Path, log: Path) -> None:
        port = _free_port()
        self.url = f"http://127.0.0.1:{port}"
        self.log = log
        command = [str(PARADEGUARD), "serve", "--db", str(db), "--fleet", str(fleet)]
        with log.open("ab") as out:
            self.proc = subprocess.Popen(
                [*command, "--port", str(port), "--insecure-dev", "--log-level", "warning"],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=_environment(),
                start_new_session=True,
            )
        deadline = time.monotonic() + 20.0
        with httpx.Client(base_url=self.url, timeout=1.0) as client:
            while time.monotonic() < deadline:
                assert self.proc.poll() is None, f"serve exited:\n{self.tail()}"
                try:
                    if client.get("/healthz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.05)
        self.kill()
        raise AssertionError(f"serve did not answer /healthz in 20 s:\n{self.tail()}")

    def kill(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        return self.proc.wait(timeout=10)

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


class Poster(threading.Thread):
    """Posts route updates ``first, first + 1, ...`` one after the other until the service
    dies under it; records which seqs it sent and what each answered."""

    def __init__(self, url: str, mission: int, first: int, body: Callable[[int], Any]) -> None:
        super().__init__(daemon=True)
        self.url, self.mission, self.first, self.body = url, mission, first, body
        self.sent: list[int] = []
        self.answers: dict[int, dict[str, Any]] = {}
        self.refused: list[str] = []

    def run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=10.0) as client:
            seq = self.first
            while True:
                self.sent.append(seq)
                try:
                    answer = client.post(f"/v1/missions/{self.mission}/route", json=self.body(seq))
                except httpx.TransportError:
                    return  # killed
                if answer.status_code != 200:
                    self.refused.append(f"seq {seq}: {answer.status_code} {answer.text[:300]}")
                    return
                self.answers[seq] = answer.json()
                seq += 1

    @property
    def in_flight(self) -> int | None:
        """The seq sent without an answer (at most one: the poster waits for each)."""
        last = self.sent[-1] if self.sent else None
        return last if last is not None and last not in self.answers else None


def _on_disk(db: Path, mission: int) -> tuple[list[int], list[int], dict[int, str]]:
    """As the file is after the kill (read-only: no checkpoint, the restart recovers the WAL
    itself): seqs in insertion order, seqs that lack a revision-0 plan, revision-0 plans."""
    raw = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        seqs = [
            r[0]
            for r in raw.execute(
                "SELECT seq FROM route_updates WHERE mission_id = ? ORDER BY id", (mission,)
            )
        ]
        orphans = [
            r[0]
            for r in raw.execute(
                "SELECT r.seq FROM route_updates r LEFT JOIN plans p ON p.mission_id = r.mission_id"
                " AND p.seq = r.seq AND p.revision = 0 WHERE r.mission_id = ? AND p.id IS NULL",
                (mission,),
            )
        ]
        plans = {
            int(r[0]): str(r[1])
            for r in raw.execute(
                "SELECT seq, geojson FROM plans WHERE mission_id = ? AND revision = 0", (mission,)
            )
        }
    finally:
        raw.close()
    return seqs, orphans, plans


def test_kill_9_during_route_updates_loses_or_halves_nothing(
    tmp_path: Path,
    fleet_file: Path,
    mission_body: Callable[..., dict[str, Any]],
    route_body: Callable[..., dict[str, Any]],
) -> None:
    """Five SIGKILLs at random moments of a stream of route updates, each followed by a
    restart on the same file: stored = answered plus at most the one in flight, each with
    its plan; the in-flight one re-posted is replayed or planned; the service carries on."""
    started = time.monotonic()
    db, log = tmp_path / "paradeguard.db", tmp_path / "serve.log"
    rng = random.Random(15)
    service = Service(db, fleet_file, log)
    try:
        with httpx.Client(base_url=service.url, timeout=10.0) as client:
            created = client.post("/v1/missions", json=mission_body())
            assert created.status_code == 201, created.text
        mid = int(created.json()["id"])
        answered: dict[int, dict[str, Any]] = {}
        next_seq = 1
        replayed = planned = 0
        for kill in range(KILLS):
            poster = Poster(service.url, mid, next_seq, lambda s: _route(route_body, s))
            poster.start()
            while len(poster.answers) < 2 and poster.is_alive():  # kill mid-stream
                time.sleep(0.005)
            time.sleep(rng.uniform(0.0, 0.2))
            assert service.kill() == -signal.SIGKILL
            poster.join(timeout=15)
            assert not poster.is_alive() and poster.refused == [], poster.refused
            answered.update(poster.answers)
            flying = poster.in_flight

            seqs, orphans, plans = _on_disk(db, mid)
            assert orphans == [], f"kill {kill}: route updates without their plan: {orphans}"
            assert seqs == sorted(set(seqs)), f"kill {kill}: seqs do not increase: {seqs}"
            assert set(answered) <= set(seqs), "an answered update was lost"
            assert set(seqs) - set(answered) <= {flying}, (seqs, sorted(answered), flying)
            for seq, answer in poster.answers.items():
                stored = json.loads(plans[seq])["properties"]
                assert stored["min_coverage"] == answer["properties"]["min_coverage"]
                assert (stored["seq"], stored["revision"]) == (seq, 0)

            service = Service(db, fleet_file, log)
            with httpx.Client(base_url=service.url, timeout=10.0) as client:
                mission = client.get(f"/v1/missions/{mid}").json()
                assert mission["latest_seq"] == max(seqs)
                if flying is None:
                    next_seq = max(seqs) + 1
                    continue
                again = client.post(f"/v1/missions/{mid}/route", json=_route(route_body, flying))
                assert again.status_code == 200, again.text
                props = again.json()["properties"]
                assert (props["seq"], props["revision"]) == (flying, 0)
                if flying in seqs:  # it was committed before the kill: the stored plan back
                    replayed += 1
                    assert json.loads(plans[flying])["properties"] == props
                else:
                    planned += 1
                answered[flying] = again.json()
                next_seq = flying + 1

        with httpx.Client(base_url=service.url, timeout=10.0) as client:
            final = client.post(f"/v1/missions/{mid}/route", json=_route(route_body, next_seq))
            assert final.status_code == 200, final.text
            listed = client.get(f"/v1/missions/{mid}/plans", params={"limit": 1000}).json()
            assert [p["properties"]["seq"] for p in listed["data"]] == sorted({*answered, next_seq})
            assert client.get("/healthz").status_code == 200
        # the poster is between two POSTs for a few per cent of the time: a kill may land there
        assert replayed + planned >= 2, "the kills rarely caught an update in flight"
    finally:
        service.kill()
    assert time.monotonic() - started < 60.0
