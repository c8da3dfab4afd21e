"""No token value in any log line, error body, header or metric of a full run.

A real ``paradeguard serve`` (debug log level, access log captured) with a fleet of simulated
vehicles is driven through everything that handles a token: mission, route updates, dispatch,
vehicle commands, the event stream by subprotocol, by first message and (refused) by URL,
wrong and near-miss tokens, an observer's write, input echoed in a 422, the failed-auth limit, a
token added by SIGHUP. Then every captured line and every answer is searched for each token.
"""

from __future__ import annotations

import asyncio
import json
import signal
from pathlib import Path
from typing import Any

import httpx
import websockets

from planner.scenarios import report_city
from service.scenario_geojson import scenario_mission_body, scenario_route_bodies
from service.tokens import hash_token
from tests.service.fleet_support import scenario_home, start_sims, write_fleet_file
from tests.service.test_serve import ServeProcess, write_tokens

OPERATOR = "Op3rator-Secret-7d1c2b9e8f4a6c3d"
OBSERVER = "0bserver-Secret-4e8a1c7d2b9f0e6a"  # stored hashed
LATER = "Later-Secret-9a8b7c6d5e4f3a2b1c"  # added while running
NEAR_MISS = OPERATOR[:-1] + "X"  # a guess one character off
TOKENS = (OPERATOR, OBSERVER, LATER, NEAR_MISS)


async def _drive(url: str, tokens_file: Path, proc: ServeProcess) -> list[str]:
    """Exercise the service; every answer's status line, headers and body, as text."""
    seen: list[str] = []
    op = {"Authorization": f"Bearer {OPERATOR}"}
    ob = {"Authorization": f"Bearer {OBSERVER}"}

    def keep(r: httpx.Response) -> httpx.Response:
        seen.append(f"{r.status_code} {dict(r.headers)} {r.text}")
        return r

    scenario = report_city()
    ws_url = url.replace("http://", "ws://") + "/v1/events"
    async with httpx.AsyncClient(base_url=url, timeout=60.0) as client:
        for _ in range(100):  # the fleet connects
            fleet = keep(await client.get("/v1/fleet", headers=ob)).json()
            if fleet["count"] == 2 and all(v["health"] == "connected" for v in fleet["data"]):
                break
            await asyncio.sleep(0.2)
        protocols: Any = [f"bearer.{OBSERVER}"]
        async with (
            websockets.connect(ws_url, subprotocols=protocols) as by_proto,
            websockets.connect(ws_url) as by_message,
        ):
            await by_message.send(json.dumps({"token": OPERATOR}))
            seen.append(str(await by_message.recv()))
            seen.append(str(await by_proto.recv()))
            body = scenario_mission_body(
                scenario, vehicles=["d1", "d2"], robots=2, candidates=256, auto_dispatch=True
            )
            mission = keep(await client.post("/v1/missions", json=body, headers=op)).json()
            for route in scenario_route_bodies(scenario, steps=range(3)):
                r = keep(
                    await client.post(f"/v1/missions/{mission['id']}/route", json=route, headers=op)
                )
                assert r.status_code == 200, r.text
            keep(await client.post(f"/v1/missions/{mission['id']}/dispatch", headers=op))
            keep(await client.post("/v1/fleet/d1/commands", json={"command": "hold"}, headers=op))
            keep(await client.get(f"/v1/missions/{mission['id']}/commands", headers=ob))
            keep(await client.get(f"/v1/missions/{mission['id']}/plans/latest", headers=ob))
            for _ in range(20):
                seen.append(str(await asyncio.wait_for(by_proto.recv(), 10.0)))
                seen.append(str(await asyncio.wait_for(by_message.recv(), 10.0)))
        # refusals: a token in the URL, a near miss, no scheme, an observer's write, a bad
        # route whose 422 echoes its input
        async with websockets.connect(f"{ws_url}?token={OPERATOR}") as in_url:
            seen.append(str(await in_url.recv()))
        async with websockets.connect(ws_url) as wrong:
            await wrong.send(json.dumps({"token": NEAR_MISS}))
            seen.append(str(await wrong.recv()))
        keep(await client.get("/v1/missions", headers={"Authorization": f"Bearer {NEAR_MISS}"}))
        keep(await client.get("/v1/missions", headers={"Authorization": OPERATOR}))
        keep(await client.post("/v1/missions", json={"name": "x"}, headers=ob))
        keep(
            await client.post(
                f"/v1/missions/{mission['id']}/route",
                json={"type": "Feature", "properties": {"seq": OPERATOR}, "geometry": None},
                headers=op,
            )
        )
        # a token added while running, by SIGHUP
        write_tokens(
            tokens_file,
            tokens_file.read_text() + f"{LATER} operator later-desk\n",
        )
        proc.proc.send_signal(signal.SIGHUP)
        for _ in range(50):
            r = keep(await client.get("/v1/missions", headers={"Authorization": f"Bearer {LATER}"}))
            if r.status_code == 200:
                break
            await asyncio.sleep(0.1)
        assert r.status_code == 200
        # the failed-auth limit: guesses until 429
        for _ in range(25):
            r = keep(
                await client.get("/v1/fleet", headers={"Authorization": f"Bearer {NEAR_MISS}"})
            )
        assert r.status_code == 429
        keep(await client.get("/metrics"))
    return seen


def test_no_token_in_any_log_line_answer_or_metric(tmp_path: Path) -> None:
    scenario = report_city()
    sims = start_sims(2, scenario_home(scenario.geodetic_origin, 30.0, 15.0), spacing_m=15.0)
    tokens_file = tmp_path / "tokens.txt"
    write_tokens(
        tokens_file,
        f"{OPERATOR} operator ops-desk\n{hash_token(OBSERVER)} observer wall-screen\n",
    )
    try:
        fleet = write_fleet_file(tmp_path / "fleet.toml", sims)
        with ServeProcess(
            "--tokens",
            str(tokens_file),
            "--fleet",
            str(fleet),
            "--db",
            str(tmp_path / "pg.db"),
            "--log-level",
            "debug",
            cwd=tmp_path,
            access_log=True,
        ) as proc:
            seen = asyncio.run(_drive(proc.url, tokens_file, proc))
        lines = proc.lines
    finally:
        sims.stop()
    captured = "\n".join(lines)
    # the capture works: the access log, the audit lines with names, the reload, the refusals
    assert '"POST /v1/missions HTTP/1.1" 201' in captured
    assert "POST /v1/missions -> 201 by ops-desk (operator)" in captured
    assert "tokens reloaded (SIGHUP)" in captured
    assert "refusing it with 429" in captured
    assert any(s.startswith("422") for s in seen) and any(s.startswith("403") for s in seen)
    assert any(s.startswith("429") for s in seen)
    leaks: dict[str, list[str]] = {}
    for token in TOKENS:
        found = [line for line in lines if token in line]
        found += [s[:300] for s in seen if token in s]
        if found:
            leaks[token[:6]] = found[:5]
    assert leaks == {}, leaks
    # and nothing of the database either (the store keeps names, never tokens)
    db = b"".join(p.read_bytes() for p in tmp_path.glob("pg.db*"))
    for token in TOKENS:
        assert token.encode() not in db
    assert b"ops-desk" in db
