"""Soak: the whole service under an event's load for minutes, nothing lost, nothing growing.

The production app (:func:`service.assembly.build_app`) runs behind a real uvicorn on
loopback, with SQLite on a temporary file, the planner, the dispatcher and MAVSDK over UDP to
simulated vehicles (fast flavour, in a thread of the same process) and one auto-dispatched
mission on the report's city. The load comes from two other processes, as it would from
other machines (in this one it would be the service's own loop doing the clients' work):

* the **poster** (event control): route updates at 5/s, the parade's route moving step by
  step forward then back, ``seq`` counting up, each ``POST .../route`` answering its plan.
  It is alone in its process, so its timings are the service's;
* the **crowd**: 50 WebSocket clients on ``GET /v1/events`` (observer token, half as the
  first message as the dashboard does, half as the ``bearer.`` subprotocol; ``filtered`` of
  them ask for ``?types=plan,dispatch``), each checking every event as it comes: ids one by
  one, or each type's ``type_seq`` one by one for a filtered client, from what its hello
  announced; ``pollers`` dashboards doing what ``service/static/app.js`` does (the latest
  plan at each plan event, one request at a time) and reading the missions and the fleet
  every ``poll_every_s``; a fleet command every ``command_every_s`` (``hold``, then
  ``resume``, of the last vehicle: each re-plans the mission, a new revision).

Measured: route POST -> plan answer latency, median and p95, **unloaded** (the same mission
at the same rate before the crowd connects and after it left) and **loaded** (after the
warm-up), and their ratio; **events lost** (a gap in a client's ids, or events it never got
by the end), out of order, clients dropped; **RSS** and **open file descriptors** of the
service's process (``/proc/self``) sampled every second, growth after the warm-up; the
**store** checked at the end (:func:`store_issues`); every HTTP status, and every limit hit
(413, 429, 503 answers, stream close codes). Poster, crowd and service share this machine's
cores.

Targets: loaded median and p95 no worse than 1.5x unloaded, 0 events lost, RSS growth
< 10 %. ``python -m benchmarks.soak [--quick] [--duration S]`` runs it alone; ``run(ctx)``
is the hook of ``python -m benchmarks``; :func:`run_soak` is the load on a running service
(``tests/service/test_soak.py`` drives it for half a minute).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import copy
import itertools
import json
import os
import re
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import AsyncIterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn
import websockets
from fastapi import FastAPI
from websockets.exceptions import ConnectionClosed

from benchmarks.common import table
from benchmarks.sim_service import BENCH_OPTIONS, sims_ready, sims_settings
from fleet.sim import FAST_OVERRIDES, SimFleetThread, fleet_configs
from fleet.types import GeoPosition
from planner.scenarios import report_city
from service.assembly import build_app
from service.events import EventBus, EventKind
from service.fleet_link import link_of
from service.scenario_geojson import scenario_frame, scenario_mission_body, scenario_route_bodies
from service.store import Store

NAME = "soak"
DESCRIPTION = (
    "50 event clients, route updates at 5/s, fleet commands, dashboard polling: route -> plan"
    " latency unloaded vs loaded, events lost, RSS growth"
)

TARGET_RATIO = 1.5
TARGET_RSS_GROWTH = 0.10
#: Kinds a filtered client asks for.
FILTERED_KINDS = (EventKind.PLAN, EventKind.DISPATCH)
#: Statuses the API documents for what the load sends (anything else is a failure).
DOCUMENTED = {
    "route": {200, 409, 422, 503},
    "command": {200, 404, 503},
    "poll": {200, 404},
}
#: Answers that mean a limit of the service was hit (the others are the request's own).
LIMIT_STATUSES = {413, 429, 503}
#: Seconds a load process may take to answer the service's process.
CHILD_TIMEOUT_S = 120.0

OPERATOR = "soak-operator-7d1c2b9e8f4a6c3d"
OBSERVER = "soak-observer-4e8a1c7d2b9f0e6a"
VEHICLES = 6
_FAST_SIM: dict[str, float] = {**FAST_OVERRIDES, "auto_disarm_s": 600.0}
_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class SoakConfig:
    """The load and its length (see the module docstring).

    Parameters
    ----------
    duration_s
        The loaded phase, warm-up included, seconds.
    warmup_s
        Of the loaded phase, before the RSS and descriptor baseline and the latency samples.
    clients
        WebSocket clients on the event stream.
    filtered
        Of ``clients``, those asking for :data:`FILTERED_KINDS` only.
    route_hz
        Route updates per second.
    unloaded_updates
        Route updates timed before the load starts, and as many after it ends (0: no
        unloaded phase).
    command_every_s
        Seconds between two fleet commands (hold, then resume, of the last vehicle).
    pollers
        Dashboard pollers.
    poll_every_s
        Seconds between two rounds of one poller.
    settle_s
        How long the end waits for every client to have every event.
    """

    duration_s: float = 120.0
    warmup_s: float = 15.0
    clients: int = 50
    filtered: int = 10
    route_hz: float = 5.0
    unloaded_updates: int = 50
    command_every_s: float = 6.0
    pollers: int = 2
    poll_every_s: float = 1.0
    settle_s: float = 20.0

    def __post_init__(self) -> None:
        if not 0 <= self.warmup_s < self.duration_s:
            raise ValueError("warmup_s must be in [0, duration_s)")
        if self.clients < 1 or not 0 <= self.filtered <= self.clients:
            raise ValueError("clients must be >= 1 and filtered in [0, clients]")
        if self.route_hz <= 0 or self.command_every_s <= 0 or self.poll_every_s <= 0:
            raise ValueError("route_hz, command_every_s and poll_every_s must be > 0")
        if self.unloaded_updates < 0 or self.pollers < 0 or self.settle_s <= 0:
            raise ValueError("unloaded_updates, pollers >= 0 and settle_s > 0 required")


@dataclass
class SoakReport:
    """What :func:`run_soak` measured; :meth:`failures` lists the broken promises."""

    config: dict[str, Any]
    unloaded_ms: list[float] = field(default_factory=list)
    loaded_ms: list[float] = field(default_factory=list)
    route_updates: int = 0
    route_updates_per_s: float = 0.0
    events_published: int = 0
    events_delivered: int = 0
    events_lost: int = 0
    out_of_order: int = 0
    clients_alive: int = 0
    clients_dropped: dict[str, int] = field(default_factory=dict)
    statuses: dict[str, dict[str, int]] = field(default_factory=dict)
    undocumented: list[str] = field(default_factory=list)
    limits_hit: list[str] = field(default_factory=list)
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # (t s, RSS kB, fds)
    rss_baseline_kb: int = 0
    rss_max_kb: int = 0
    rss_end_kb: int = 0
    fds_baseline: int = 0
    fds_max: int = 0
    fds_before_load: int = 0
    fds_after_close: int = 0
    store_issues: list[str] = field(default_factory=list)
    stored_updates: int = 0
    stored_plans: int = 0

    @property
    def rss_growth(self) -> float:
        """Largest RSS after the warm-up over the baseline, as a fraction of it."""
        base = self.rss_baseline_kb
        return (self.rss_max_kb - base) / base if base else float("nan")

    @property
    def rss_slope_mb_per_min(self) -> float:
        """Least-squares slope of RSS after the warm-up, MB per minute: what a growth of a
        few per cent in minutes would come to over an event's hours."""
        after = [(t, rss) for t, rss, _ in self.samples if t >= self.config["warmup_s"]]
        if len(after) < 2:
            return float("nan")
        ts = [t for t, _ in after]
        mean_t = statistics.fmean(ts)
        mean_r = statistics.fmean(rss for _, rss in after)
        var = sum((t - mean_t) ** 2 for t in ts)
        cov = sum((t - mean_t) * (rss - mean_r) for t, rss in after)
        return cov / var / 1024.0 * 60.0 if var else float("nan")

    def stats(self, which: str) -> tuple[float, float]:
        """Median and p95 of ``unloaded`` or ``loaded`` latencies, ms."""
        values = self.unloaded_ms if which == "unloaded" else self.loaded_ms
        return _median(values), _percentile(values, 0.95)

    def ratios(self) -> tuple[float, float]:
        """Loaded over unloaded, median and p95."""
        (um, up), (lm, lp) = self.stats("unloaded"), self.stats("loaded")
        return (lm / um if um else float("nan"), lp / up if up else float("nan"))

    def failures(self) -> list[str]:
        """Promises of the service broken in this run (the latency target is apart)."""
        out = []
        if self.events_lost or self.out_of_order:
            out.append(f"{self.events_lost} events lost, {self.out_of_order} out of order")
        if self.clients_alive != self.config["clients"] or self.clients_dropped:
            out.append(f"{self.clients_alive} clients alive, dropped {self.clients_dropped}")
        out.extend(self.undocumented)
        out.extend(self.store_issues)
        return out

    def to_json(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["samples"] = [[round(t, 1), rss, fds] for t, rss, fds in self.samples]
        (um, up), (lm, lp) = self.stats("unloaded"), self.stats("loaded")
        rm, rp = self.ratios()
        doc.update(
            unloaded_median_ms=um,
            unloaded_p95_ms=up,
            loaded_median_ms=lm,
            loaded_p95_ms=lp,
            ratio_median=rm,
            ratio_p95=rp,
            rss_growth=self.rss_growth,
            rss_slope_mb_per_min=self.rss_slope_mb_per_min,
            failures=self.failures(),
        )
        doc["meets_targets"] = bool(
            not doc["failures"]
            and rm <= TARGET_RATIO
            and rp <= TARGET_RATIO
            and self.rss_growth < TARGET_RSS_GROWTH
        )
        doc.pop("unloaded_ms")
        doc.pop("loaded_ms")
        return doc


def _median(values: Sequence[float]) -> float:
    return statistics.median(values) if values else float("nan")


def _percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = (len(ordered) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def process_rss_kb() -> int:
    """This process's resident set, kB (``VmRSS`` of ``/proc/self/status``)."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def open_fds() -> int:
    """File descriptors open in this process."""
    return len(os.listdir("/proc/self/fd"))


# -- the service's side --------------------------------------------------------------------


class _Child:
    """A load process (``python -m benchmarks.soak --load ROLE``): one JSON object a line on
    its stdin and stdout, its stderr shared."""

    def __init__(self, role: str, proc: asyncio.subprocess.Process) -> None:
        self.role = role
        self.proc = proc

    @classmethod
    async def start(cls, role: str, setup: dict[str, Any]) -> _Child:
        path = os.environ.get("PYTHONPATH")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(_ROOT), path) if p)}
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "benchmarks.soak",
            "--load",
            role,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            cwd=_ROOT,
            env=env,
            limit=2**24,
        )
        child = cls(role, proc)
        child.send(setup)
        return child

    def send(self, message: dict[str, Any]) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(message).encode() + b"\n")

    async def recv(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = await asyncio.wait_for(self.proc.stdout.readline(), CHILD_TIMEOUT_S)
        if not line:
            code = await self.proc.wait()
            raise RuntimeError(f"the {self.role} load process ended (exit {code})")
        message: dict[str, Any] = json.loads(line)
        return message

    async def ask(self, message: dict[str, Any]) -> dict[str, Any]:
        self.send(message)
        return await self.recv()

    async def close(self) -> None:
        if self.proc.returncode is None:
            with contextlib.suppress(Exception):
                self.send({"op": "exit"})
            try:
                await asyncio.wait_for(self.proc.wait(), 30.0)
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()


async def run_soak(
    app: FastAPI,
    where: str,
    *,
    operator: str,
    observer: str,
    mission_id: int,
    routes: Sequence[dict[str, Any]],
    vehicles: Sequence[str],
    config: SoakConfig,
) -> SoakReport:
    """Load the running service at ``where`` (``app`` is it: its bus and store are read).

    ``routes`` are route update bodies for ``mission_id`` (their seqs are replaced, counting
    up from above any stored); ``vehicles`` the mission's (the last one is held and resumed).
    The mission should be auto-dispatched and the fleet ready.
    """
    bus = app.state.events
    store = app.state.store
    assert isinstance(bus, EventBus) and isinstance(store, Store)
    report = SoakReport(config=asdict(config))
    setup = {
        "where": where,
        "operator": operator,
        "observer": observer,
        "mission_id": mission_id,
        "vehicles": list(vehicles),
        "config": asdict(config),
    }
    first_seq = (store.latest_seq(mission_id) or 0) + 1
    poster = await _Child.start("poster", {**setup, "routes": list(routes), "first_seq": first_seq})
    crowd = await _Child.start("crowd", setup)
    try:
        for child in (poster, crowd):
            if (await child.recv()) != {"ready": True}:
                raise RuntimeError(f"the {child.role} load process did not start")
        # unloaded: the same mission at the same rate, no clients, no polling, no commands
        answered: set[int] = set()
        statuses: dict[str, Counter[int]] = {k: Counter() for k in DOCUMENTED}
        if config.unloaded_updates:
            sent = await poster.ask(
                {"op": "routes", "count": config.unloaded_updates, "duration_s": None}
            )
            unloaded = _route_results(sent, answered, statuses)
            skip = min(3, len(unloaded) // 4)  # a mission's first updates warm caches up
            report.unloaded_ms = [ms for _, ms in unloaded[skip:]]
        else:
            unloaded = []

        report.fds_before_load = open_fds()
        connected = await crowd.ask({"op": "connect"})
        first_id = int(connected["first_id"])
        started = time.monotonic()
        op = {"op": "routes", "count": None, "duration_s": config.duration_s}
        poster.send(op)
        crowd.send({"op": "run", "duration_s": config.duration_s})
        while time.monotonic() - started < config.duration_s:
            report.samples.append((time.monotonic() - started, process_rss_kb(), open_fds()))
            await asyncio.sleep(1.0)
        loaded = _route_results(await poster.recv(), answered, statuses)
        ran = await crowd.recv()
        for kind, counts in ran["statuses"].items():
            statuses[kind].update({int(code): n for code, n in counts.items()})
        report.loaded_ms = [ms for at, ms in loaded if at >= config.warmup_s]
        report.route_updates = len(unloaded) + len(loaded)
        report.route_updates_per_s = len(loaded) / config.duration_s

        # the end: every client must get every event published until now
        await asyncio.sleep(0.5)
        final_id = bus.next_id - 1
        final_seqs = {k.value: bus.next_type_seq(k) - 1 for k in EventKind}
        end = await crowd.ask({"op": "final", "final_id": final_id, "final_seqs": final_seqs})
        clients = end["clients"]
        report.events_published = final_id - first_id + 1
        report.events_delivered = sum(c["received"] for c in clients)
        report.events_lost = sum(c["lost"] + c["missing"] for c in clients)
        report.out_of_order = sum(c["out_of_order"] for c in clients)
        report.clients_alive = sum(1 for c in clients if c["alive"])
        report.clients_dropped = dict(
            Counter(str(c["close_code"]) for c in clients if not c["alive"])
        )
        report.limits_hit.extend(
            f"stream closed: {c['error'].get('reason')}" for c in clients if c["error"]
        )
        await asyncio.sleep(0.5)  # the service's side of the sockets closes too
        report.fds_after_close = open_fds()

        # unloaded again: drifts of the machine's own load (other processes) weigh on both
        if config.unloaded_updates:
            sent = await poster.ask(
                {"op": "routes", "count": config.unloaded_updates, "duration_s": None}
            )
            after_load = _route_results(sent, answered, statuses)
            report.unloaded_ms += [ms for _, ms in after_load]
            report.route_updates += len(after_load)
    finally:
        await poster.close()
        await crowd.close()

    report.statuses = {
        kind: {str(code): n for code, n in sorted(counts.items())}
        for kind, counts in statuses.items()
    }
    for kind, counts in statuses.items():
        for code, n in counts.items():
            if code not in DOCUMENTED[kind]:
                report.undocumented.append(f"{kind}: {n} answered {code}")
            elif code in LIMIT_STATUSES:
                report.limits_hit.append(f"{kind}: {n} answered {code}")
    after = [(rss, fds) for t, rss, fds in report.samples if t >= config.warmup_s]
    if after:
        report.rss_baseline_kb, report.fds_baseline = after[0]
        report.rss_max_kb = max(rss for rss, _ in after)
        report.rss_end_kb = after[-1][0]
        report.fds_max = max(fds for _, fds in after)
    report.store_issues = store_issues(store, mission_id, answered, first_seq)
    report.stored_updates = len(store.route_updates(mission_id, after_seq=first_seq - 1))
    report.stored_plans = len(store.plans_after(mission_id, first_seq - 1, limit=1_000_000))
    return report


def _route_results(
    message: dict[str, Any], answered: set[int], statuses: dict[str, Counter[int]]
) -> list[tuple[float, float]]:
    """(seconds into the phase, answer ms) of each 200 the poster got."""
    out = []
    for at, ms, status, seq in message["sent"]:
        statuses["route"][int(status)] += 1
        if status == 200:
            answered.add(int(seq))
            out.append((float(at), float(ms)))
    return out


def store_issues(store: Store, mission_id: int, answered: set[int], first_seq: int) -> list[str]:
    """What is wrong with the mission's stored route updates and plans, if anything.

    From ``first_seq`` on: every update answered 200 is stored, and nothing else; seqs
    increase in the order stored; every update has its plan (revision 0) and its revisions
    count 0, 1, ... without a gap; every plan belongs to a stored update and says so in its
    properties.
    """
    issues: list[str] = []
    updates = store.route_updates(mission_id, after_seq=first_seq - 1)
    seqs = [u.seq for u in sorted(updates, key=lambda u: u.id)]
    if any(b <= a for a, b in itertools.pairwise(seqs)):
        issues.append("route update seqs do not increase in the order they were stored")
    stored = set(seqs)
    if answered - stored:
        issues.append(f"answered 200 but not stored: seqs {sorted(answered - stored)[:10]}")
    if stored - answered:
        issues.append(f"stored but never answered 200: seqs {sorted(stored - answered)[:10]}")
    revisions: dict[int, list[int]] = {}
    for plan in store.plans_after(mission_id, first_seq - 1, limit=1_000_000):
        props = json.loads(plan.geojson).get("properties", {})
        said = (props.get("mission"), props.get("seq"), props.get("revision"))
        if said != (mission_id, plan.seq, plan.revision):
            issues.append(f"plan {plan.id} ({plan.seq}/{plan.revision}) says {said}")
        if plan.seq not in stored:
            issues.append(f"plan {plan.id} answers no stored update (seq {plan.seq})")
        revisions.setdefault(plan.seq, []).append(plan.revision)
    for seq in sorted(stored):
        got = sorted(revisions.get(seq, []))
        if not got or got != list(range(len(got))):
            issues.append(f"seq {seq}: plan revisions {got} (expected 0, 1, ...)")
    return issues


@contextlib.asynccontextmanager
async def serve(app: FastAPI) -> AsyncIterator[str]:
    """``app`` behind a real uvicorn on a free loopback port; yields ``host:port``."""
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    task = asyncio.get_running_loop().create_task(server.serve())
    try:
        end = time.monotonic() + 60.0
        while not server.started:
            if task.done() or time.monotonic() > end:
                raise RuntimeError("uvicorn did not start")
            await asyncio.sleep(0.05)
        port = server.servers[0].sockets[0].getsockname()[1]
        yield f"127.0.0.1:{port}"
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 60.0)


async def _measure(config: SoakConfig) -> SoakReport:
    scenario = report_city()
    frame = scenario_frame(scenario)
    lon, lat = frame.to_lonlat([20.0, 15.0]).tolist()
    home = GeoPosition(lat, lon, scenario.geodetic_origin[2])
    # the overrides are SimConfig float fields; mypy cannot tell them from first_sysid: int
    configs = fleet_configs(VEHICLES, "mixed", home, spacing_m=15.0, **_FAST_SIM)  # type: ignore[arg-type]
    runner = SimFleetThread(configs)
    sims = runner.start()
    try:
        with tempfile.TemporaryDirectory(prefix="pg-soak-") as tmp:
            settings = sims_settings(
                Path(tmp), sims, f"{OPERATOR}:operator,{OBSERVER}:observer", "soak.db"
            )
            app = build_app(settings, fleet_options=BENCH_OPTIONS)
            async with serve(app) as where:
                fleet = link_of(app).fleet
                end = time.monotonic() + 30.0
                while not sims_ready(sims, fleet):
                    if time.monotonic() > end:
                        raise RuntimeError("the simulated fleet did not come up")
                    await asyncio.sleep(0.05)
                vehicles = [f"d{i}" for i in range(1, VEHICLES + 1)]
                body = scenario_mission_body(
                    scenario,
                    vehicles=vehicles,
                    robots=VEHICLES,
                    candidates=512,
                    auto_dispatch=True,
                    name="soak",
                )
                async with httpx.AsyncClient(base_url=f"http://{where}", timeout=60.0) as c:
                    r = await c.post(
                        "/v1/missions", json=body, headers={"Authorization": f"Bearer {OPERATOR}"}
                    )
                    r.raise_for_status()
                    mission = int(r.json()["id"])
                return await run_soak(
                    app,
                    where,
                    operator=OPERATOR,
                    observer=OBSERVER,
                    mission_id=mission,
                    routes=scenario_route_bodies(scenario),
                    vehicles=vehicles,
                    config=config,
                )
    finally:
        runner.stop()


# -- the load processes --------------------------------------------------------------------

# the stream's JSON starts with id, type and type_seq (Event's field order): reading those
# three spares the crowd a full parse of every message, 50 times over
_HEAD = re.compile(r'^\{"id":(\d+),"type":"([a-z_]+)","type_seq":(\d+)')


class StreamClient:
    """One event-stream client that checks, as events come, that none is missing.

    Parameters
    ----------
    where
        ``host:port`` of the service.
    token
        Its (observer) token.
    kinds
        The kinds it asks for (None: all).
    by_subprotocol
        The token as the ``bearer.`` subprotocol (else as the first message).
    """

    def __init__(
        self, where: str, token: str, kinds: Sequence[str] | None, by_subprotocol: bool
    ) -> None:
        self.where = where
        self.token = token
        self.kinds = None if kinds is None else tuple(kinds)
        self.by_subprotocol = by_subprotocol
        self.hello: dict[str, Any] = {}
        self.next_id = 0
        self.next_seq: dict[str, int] = {}
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.last_id = 0
        self.error: dict[str, Any] | None = None
        self.close_code: int | None = None
        #: Set at each plan event (a dashboard then fetches the latest plan).
        self.plan_seen = asyncio.Event()
        self._ws: Any = None
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        query = "" if self.kinds is None else "?types=" + ",".join(self.kinds)
        url = f"ws://{self.where}/v1/events{query}"
        if self.by_subprotocol:
            self._ws = await websockets.connect(
                url,
                subprotocols=[f"bearer.{self.token}"],  # type: ignore[list-item]
                ping_interval=None,
            )
        else:
            self._ws = await websockets.connect(url, ping_interval=None)
            await self._ws.send(json.dumps({"token": self.token}))
        hello = json.loads(await asyncio.wait_for(self._ws.recv(), 30.0))
        if hello.get("type") != "hello":
            raise RuntimeError(f"the stream refused a client: {hello}")
        self.hello = hello
        self.next_id = int(hello["next_id"])
        self.next_seq = {k: int(v) for k, v in hello["next_type_seq"].items()}
        self._task = asyncio.get_running_loop().create_task(self._read())

    async def _read(self) -> None:
        try:
            async for text in self._ws:
                head = _HEAD.match(text)
                if head is None:
                    message = json.loads(text)
                    if message.get("type") == "error":
                        self.error = message
                        continue
                    event_id, kind, type_seq = message["id"], message["type"], message["type_seq"]
                else:
                    event_id, kind, type_seq = int(head[1]), head[2], int(head[3])
                self._check(int(event_id), str(kind), int(type_seq))
        except ConnectionClosed as closed:
            self.close_code = None if closed.rcvd is None else closed.rcvd.code
        else:
            self.close_code = self._ws.close_code

    def _check(self, event_id: int, kind: str, type_seq: int) -> None:
        self.received += 1
        if kind == "plan":
            self.plan_seen.set()
        if event_id <= self.last_id:
            self.out_of_order += 1
        self.last_id = max(self.last_id, event_id)
        if self.kinds is None:
            expected, got = self.next_id, event_id
            self.next_id = max(self.next_id, event_id + 1)
        else:
            expected, got = self.next_seq.get(kind, 1), type_seq
            self.next_seq[kind] = max(expected, type_seq + 1)
        if got > expected:
            self.lost += got - expected

    @property
    def alive(self) -> bool:
        return self._task is not None and not self._task.done()

    def missing(self, final_id: int, final_seqs: dict[str, int]) -> int:
        """Events published up to ``final_id`` (``final_seqs`` per kind) not received yet."""
        if self.kinds is None:
            return max(0, final_id + 1 - self.next_id)
        return sum(max(0, final_seqs[k] + 1 - self.next_seq[k]) for k in self.kinds)

    def summary(self, final_id: int, final_seqs: dict[str, int]) -> dict[str, Any]:
        return {
            "received": self.received,
            "lost": self.lost,
            "missing": self.missing(final_id, final_seqs),
            "out_of_order": self.out_of_order,
            "alive": self.alive,
            "close_code": self.close_code,
            "error": self.error,
        }

    async def close(self) -> None:
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._ws.close(), 10.0)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task


async def _until(end: float, seconds: float) -> None:
    """Sleep ``seconds``, or less if ``end`` (monotonic) comes first."""
    await asyncio.sleep(max(0.0, min(seconds, end - time.monotonic())))


async def _poster(setup: dict[str, Any], recv: Any, send: Any) -> None:
    """Route updates at ``route_hz``, one at a time; answers (at, ms, status, seq) each."""
    config = SoakConfig(**setup["config"])
    routes = setup["routes"]
    cycle = [*routes, *reversed(routes[1:-1])]  # the route moves forward, then back
    headers = {"Authorization": f"Bearer {setup['operator']}"}
    url = f"/v1/missions/{setup['mission_id']}/route"
    seq = int(setup["first_seq"]) - 1
    step = 0
    async with httpx.AsyncClient(base_url=f"http://{setup['where']}", timeout=60.0) as client:
        send({"ready": True})
        while (op := await recv())["op"] == "routes":
            started = time.monotonic()
            end = started + (op["duration_s"] or float("inf"))
            sent: list[tuple[float, float, int, int]] = []
            due = started
            while time.monotonic() < end and (op["count"] is None or len(sent) < op["count"]):
                body = copy.deepcopy(cycle[step % len(cycle)])
                step += 1
                seq += 1
                body["properties"]["seq"] = seq
                at = time.monotonic()
                r = await client.post(url, json=body, headers=headers)
                sent.append((at - started, (time.monotonic() - at) * 1000.0, r.status_code, seq))
                due = max(due + 1.0 / config.route_hz, time.monotonic() - 1.0 / config.route_hz)
                await _until(end, due - time.monotonic())  # late: no burst to catch up
            send({"sent": sent})


class _Crowd:
    """The stream clients, the dashboards and the fleet commands of one load process."""

    def __init__(self, setup: dict[str, Any]) -> None:
        self.config = SoakConfig(**setup["config"])
        self.where = setup["where"]
        self.operator = {"Authorization": f"Bearer {setup['operator']}"}
        self.observer = {"Authorization": f"Bearer {setup['observer']}"}
        self.mission = int(setup["mission_id"])
        self.vehicle = setup["vehicles"][-1]
        cfg = self.config
        self.clients = [
            StreamClient(
                self.where,
                setup["observer"],
                [k.value for k in FILTERED_KINDS] if i < cfg.filtered else None,
                by_subprotocol=i % 2 == 1,
            )
            for i in range(cfg.clients)
        ]
        self.statuses: dict[str, Counter[int]] = {k: Counter() for k in DOCUMENTED}
        self.held = False

    async def command(self, client: httpx.AsyncClient) -> None:
        """Hold the vehicle, or resume it when held."""
        r = await client.post(
            f"/v1/fleet/{self.vehicle}/commands",
            json={"command": "resume" if self.held else "hold"},
            headers=self.operator,
        )
        self.statuses["command"][r.status_code] += 1
        if r.status_code == 200:
            self.held = not self.held

    async def commands(self, client: httpx.AsyncClient, end: float) -> None:
        while time.monotonic() < end:
            await _until(end, self.config.command_every_s)
            if time.monotonic() < end:
                await self.command(client)
        if self.held:
            await self.command(client)  # the vehicle back with the planner, as found

    async def get(self, client: httpx.AsyncClient, path: str) -> None:
        r = await client.get(path, headers=self.observer)
        self.statuses["poll"][r.status_code] += 1

    async def dashboard_plans(
        self, client: httpx.AsyncClient, stream: StreamClient, end: float
    ) -> None:
        # app.js fetches the latest plan at each plan event, one request at a time
        while time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stream.plan_seen.wait(), max(0.01, end - time.monotonic()))
            if stream.plan_seen.is_set():
                stream.plan_seen.clear()
                await self.get(client, f"/v1/missions/{self.mission}/plans/latest")

    async def dashboard_state(self, client: httpx.AsyncClient, end: float) -> None:
        while time.monotonic() < end:
            await self.get(client, "/v1/missions?limit=1000&offset=0")
            await self.get(client, "/v1/fleet")
            await _until(end, self.config.poll_every_s)

    async def run(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        async with contextlib.AsyncExitStack() as stack:

            async def http() -> httpx.AsyncClient:
                return await stack.enter_async_context(
                    httpx.AsyncClient(base_url=f"http://{self.where}", timeout=60.0)
                )

            tasks = [self.commands(await http(), end)]
            # the dashboards watch unfiltered streams (their own, as the page's)
            streams = self.clients[self.config.filtered :]
            for k in range(self.config.pollers):
                client = await http()
                tasks.append(self.dashboard_plans(client, streams[k % len(streams)], end))
                tasks.append(self.dashboard_state(client, end))
            await asyncio.gather(*tasks)


async def _crowd(setup: dict[str, Any], recv: Any, send: Any) -> None:
    crowd = _Crowd(setup)
    send({"ready": True})
    while (op := await recv())["op"] != "exit":
        if op["op"] == "connect":
            for c in crowd.clients:
                await c.start()
            first = min(int(c.hello["next_id"]) for c in crowd.clients)
            send({"connected": len(crowd.clients), "first_id": first})
        elif op["op"] == "run":
            await crowd.run(float(op["duration_s"]))
            statuses = {k: {str(c): n for c, n in v.items()} for k, v in crowd.statuses.items()}
            send({"statuses": statuses})
        elif op["op"] == "final":
            final_id, final_seqs = int(op["final_id"]), op["final_seqs"]
            end = time.monotonic() + crowd.config.settle_s
            while time.monotonic() < end and any(
                c.alive and c.missing(final_id, final_seqs) for c in crowd.clients
            ):
                await asyncio.sleep(0.05)
            summaries = [c.summary(final_id, final_seqs) for c in crowd.clients]
            for c in crowd.clients:
                await c.close()
            send({"clients": summaries})


async def _child(role: str) -> int:
    """A load process's main: the setup, then the service's requests, on stdin."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=2**24)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)

    async def recv() -> dict[str, Any]:
        line = await reader.readline()
        if not line:
            return {"op": "exit"}  # the service's process went away
        message: dict[str, Any] = json.loads(line)
        return message

    def send(message: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(message) + "\n")
        sys.stdout.flush()

    setup = await recv()
    await (_poster if role == "poster" else _crowd)(setup, recv, send)
    return 0


# -- the benchmark -------------------------------------------------------------------------


def measure(quick: bool = False, duration_s: float | None = None) -> dict[str, Any]:
    """Run the soak (``quick``: 25 s loaded, 20 unloaded updates) and return its numbers."""
    if quick:
        config = SoakConfig(duration_s=duration_s or 25.0, warmup_s=8.0, unloaded_updates=20)
    else:
        config = SoakConfig(duration_s=duration_s or SoakConfig.duration_s)
    report = asyncio.run(_measure(config))
    result = report.to_json()
    result["quick"] = quick
    return result


def _print(result: dict[str, Any]) -> None:
    cfg = result["config"]
    print(
        f"  {cfg['clients']} event clients ({cfg['filtered']} filtered), route updates at"
        f" {cfg['route_hz']:.0f}/s (got {result['route_updates_per_s']:.1f}/s), a fleet"
        f" command every {cfg['command_every_s']:.0f} s, {cfg['pollers']} dashboards,"
        f" {cfg['duration_s']:.0f} s ({cfg['warmup_s']:.0f} s warm-up)"
        + (" (quick)" if result["quick"] else "")
    )
    print(
        table(
            ["route POST -> plan", "median ms", "p95 ms", "target"],
            [
                ["unloaded", result["unloaded_median_ms"], result["unloaded_p95_ms"], ""],
                ["under the soak load", result["loaded_median_ms"], result["loaded_p95_ms"], ""],
                ["ratio", result["ratio_median"], result["ratio_p95"], f"<= {TARGET_RATIO}"],
            ],
        )
    )
    mb = 1024.0
    print(
        table(
            ["soak", "value", "target"],
            [
                ["events published", result["events_published"], ""],
                ["events delivered (all clients)", result["events_delivered"], ""],
                ["events lost", result["events_lost"], "0"],
                ["events out of order", result["out_of_order"], "0"],
                ["clients alive at the end", result["clients_alive"], cfg["clients"]],
                [
                    "RSS after warm-up / max / end, MB",
                    f"{result['rss_baseline_kb'] / mb:.0f} / {result['rss_max_kb'] / mb:.0f}"
                    f" / {result['rss_end_kb'] / mb:.0f}",
                    "",
                ],
                ["RSS growth after warm-up", f"{result['rss_growth'] * 100:.1f} %", "< 10 %"],
                ["RSS slope after warm-up", f"{result['rss_slope_mb_per_min']:.1f} MB/min", ""],
                [
                    "open fds after warm-up / max",
                    f"{result['fds_baseline']} / {result['fds_max']}",
                    "flat",
                ],
                [
                    "open fds before clients / after they left",
                    f"{result['fds_before_load']} / {result['fds_after_close']}",
                    "equal",
                ],
                [
                    "route updates / plans stored",
                    f"{result['stored_updates']} / {result['stored_plans']}",
                    "",
                ],
            ],
        )
    )
    print(f"  HTTP statuses: {result['statuses']}")
    print(f"  limits hit: {', '.join(result['limits_hit']) or 'none'}")
    if result["failures"]:
        print(f"  FAILURES: {'; '.join(result['failures'])}")
    print(f"  targets met: {result['meets_targets']}")


def run(ctx: Any) -> dict[str, Any]:
    """The ``python -m benchmarks`` hook: ``ctx.quick`` picks the quick mode."""
    result = measure(bool(getattr(ctx, "quick", False)))
    _print(result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak")
    parser.add_argument("--quick", action="store_true", help="25 s loaded, 20 unloaded updates")
    parser.add_argument("--duration", type=float, default=None, help="loaded seconds (120)")
    parser.add_argument("--json", type=Path, default=None, help="also write the result here")
    parser.add_argument("--load", choices=["poster", "crowd"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.load:
        return asyncio.run(_child(args.load))
    print(f"== {NAME}: {DESCRIPTION}")
    result = measure(args.quick, args.duration)
    _print(result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return 0 if not result["failures"] else 1


if __name__ == "__main__":
    sys.exit(main())
