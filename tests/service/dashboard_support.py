"""Helpers of the dashboard's browser tests: a restartable uvicorn in a thread, Chromium.

* :class:`ServerThread` -- the production app (:func:`service.assembly.build_app`, fast
  simulated-vehicle options) behind a real uvicorn on a fixed loopback port, in its own thread
  and event loop; :meth:`~ServerThread.stop` and a new :meth:`~ServerThread.start` on the same
  port and database is a service restart.
* :func:`launch_chromium` -- Debian's headless Chromium through Playwright (Playwright's own
  browser download cannot work here); a missing browser is a clear failure, not a skip.
* :func:`synthetic_city` -- thousands of building footprints around a scenario's city, with
  heights of every class (and unknown ones), courtyards and multi-part buildings.
* :class:`TileServer` -- a basemap's tile server on loopback: one PNG for every tile, and the
  paths it was asked for.
* :class:`FrameProbe` -- frame times (``requestAnimationFrame``) and the renderer's CPU time
  of a page during a scripted gesture.
"""

from __future__ import annotations

import http.server
import math
import random
import shutil
import socket
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import uvicorn

from planner.scenarios import ParadeScenario
from service.assembly import build_app
from service.scenario_geojson import scenario_frame
from service.settings import Settings
from tests.service.fleet_support import FAST

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "artifacts" / "screenshots"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class ServerThread:
    """uvicorn serving ``build_app(settings)`` on ``127.0.0.1:port`` in a background thread."""

    def __init__(self, settings: Settings, port: int) -> None:
        self.settings = settings
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    def start(self, timeout_s: float = 30.0) -> None:
        app = build_app(self.settings, fleet_options=FAST)
        config = uvicorn.Config(
            app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on"
        )
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, name=f"uvicorn-{self.port}", daemon=True)
        self._server, self._thread = server, thread
        thread.start()
        end = time.monotonic() + timeout_s
        while not server.started:
            assert thread.is_alive(), "uvicorn stopped during startup (see the log above)"
            assert time.monotonic() < end, f"uvicorn did not start within {timeout_s} s"
            time.sleep(0.05)

    def stop(self, timeout_s: float = 30.0) -> None:
        if self._server is None or self._thread is None:
            return
        self._server.should_exit = True
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "uvicorn did not stop"
        self._server = self._thread = None


def wait_for(predicate: Any, timeout_s: float, what: str, poll_s: float = 0.1) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail naming ``what``."""
    end = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < end:
        last = predicate()
        if last:
            return last
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")


def fleet_ready(client: httpx.Client, headers: dict[str, str], count: int) -> bool:
    data = client.get("/v1/fleet", headers=headers).json()["data"]
    return len(data) == count and all(v["health"] == "connected" and v["position"] for v in data)


def launch_chromium(playwright: Any) -> Any:
    """Debian's Chromium, headless; fails (not skips) when it is not installed."""
    assert Path(CHROMIUM).exists() or shutil.which("chromium"), (
        f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium; "
        "`make test` does it) -- the dashboard's browser tests need it"
    )
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


# -- a big city ---------------------------------------------------------------------------

#: Heights (m) drawn for the synthetic city's buildings: one range per height class of the
#: dashboard's legend (under 10, 10-20, 20-30, 30-50, 50 and over), with their weights; the
#: rest have no height.
_HEIGHT_RANGES = [((3.0, 9.5), 0.2), ((10.5, 19.5), 0.35), ((20.5, 29.5), 0.25)]
_HEIGHT_RANGES += [((30.5, 49.5), 0.12), ((50.5, 90.0), 0.08)]
_UNKNOWN_SHARE = 0.35


@dataclass
class City:
    """A FeatureCollection of buildings (lon/lat), and what the dashboard should draw of it."""

    buildings: dict[str, Any]
    heights: list[float | None]
    polygons: int  # footprints: Polygons, and each part of a MultiPolygon
    vertices: int
    #: feature index -> an interior point (lon, lat) of a plain rectangular building, at
    #: least 7 m from its walls
    probes: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: the city's bounds as a closed ring (lon, lat)
    box: list[list[float]] = field(default_factory=list)


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def synthetic_city(scenario: ParadeScenario, count: int, seed: int = 11) -> City:
    """``count`` buildings on a street grid round ``scenario``'s city (its bounds and 30 m
    around them stay free), the nearest lots first, so the city is about round.

    Blocks of 64 x 44 m between 14 m streets hold 3 x 2 lots; a lot's building (1.5 m inside
    it) is a rectangle, an L, a T, a chamfered rectangle, a rectangle with a courtyard (a
    hole) or two parts (a MultiPolygon). Heights: one of :data:`_HEIGHT_RANGES` per block;
    about :data:`_UNKNOWN_SHARE` of the buildings have none (most of some blocks').
    """
    rng = random.Random(seed)
    x0, y0, x1, y1 = scenario.bounds
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    keep_out = (x0 - 30.0, y0 - 30.0, x1 + 30.0, y1 + 30.0)
    block_w, block_h, street = 64.0, 44.0, 14.0
    lots: list[tuple[float, float, float, float]] = []
    span = int(math.sqrt(count / 6.0)) + 8
    for i in range(-span, span):
        for j in range(-span, span):
            bx, by = cx + i * (block_w + street), cy + j * (block_h + street)
            inside_x = bx < keep_out[2] and bx + block_w > keep_out[0]
            if inside_x and by < keep_out[3] and by + block_h > keep_out[1]:
                continue
            # a block's buildings are alike (one height class; mapped with heights or not)
            block = rng.choices(range(len(_HEIGHT_RANGES)), [w for _, w in _HEIGHT_RANGES])[0]
            mapped = 0.95 if rng.random() >= _UNKNOWN_SHARE else 0.1
            for a in range(3):
                for b in range(2):
                    lx, ly = bx + a * block_w / 3, by + b * block_h / 2
                    lots.append((lx, ly, lx + block_w / 3, ly + block_h / 2, block, mapped))
    lots.sort(key=lambda r: math.hypot((r[0] + r[2]) / 2 - cx, (r[1] + r[3]) / 2 - cy))
    frame = scenario_frame(scenario)
    features: list[dict[str, Any]] = []
    heights: list[float | None] = []
    probes: dict[int, tuple[float, float]] = {}
    polygons = vertices = 0

    def lonlat(ring: list[tuple[float, float]]) -> list[list[float]]:
        closed = np.array([*ring, ring[0]], dtype=np.float64)
        out: list[list[float]] = frame.to_lonlat(closed).round(8).tolist()
        return out

    for k, (lx0, ly0, lx1, ly1, block, mapped) in enumerate(lots[:count]):
        a0, b0, a1, b1 = lx0 + 1.5, ly0 + 1.5, lx1 - 1.5, ly1 - 1.5
        w, h = a1 - a0, b1 - b0
        kind = rng.randrange(6)
        parts: list[list[list[tuple[float, float]]]]
        if kind == 0:
            parts = [[_rect(a0, b0, a1, b1)]]
            lon, lat = frame.to_lonlat(np.array([(a0 + a1) / 2, (b0 + b1) / 2])).tolist()
            probes[k] = (lon, lat)
        elif kind == 1:  # L
            parts = [[[(a0, b0), (a1, b0), (a1, b0 + h / 2), (a0 + w / 2, b0 + h / 2),
                       (a0 + w / 2, b1), (a0, b1)]]]  # fmt: skip
        elif kind == 2:  # T
            parts = [[[(a0, b0), (a1, b0), (a1, b0 + h / 3), (a0 + 2 * w / 3, b0 + h / 3),
                       (a0 + 2 * w / 3, b1), (a0 + w / 3, b1), (a0 + w / 3, b0 + h / 3),
                       (a0, b0 + h / 3)]]]  # fmt: skip
        elif kind == 3:  # chamfered
            c = min(w, h) / 4
            parts = [[[(a0 + c, b0), (a1 - c, b0), (a1, b0 + c), (a1, b1 - c), (a1 - c, b1),
                       (a0 + c, b1), (a0, b1 - c), (a0, b0 + c)]]]  # fmt: skip
        elif kind == 4:  # a courtyard
            parts = [[_rect(a0, b0, a1, b1), _rect(a0 + w / 3, b0 + h / 3, a1 - w / 3, b1 - h / 3)]]
        else:  # two parts
            parts = [[_rect(a0, b0, a0 + w * 0.45, b1)], [_rect(a0 + w * 0.55, b0, a1, b1)]]
        rings = [[lonlat(ring) for ring in part] for part in parts]
        geometry: dict[str, Any] = (
            {"type": "Polygon", "coordinates": rings[0]}
            if len(rings) == 1
            else {"type": "MultiPolygon", "coordinates": rings}
        )
        height: float | None = None
        if rng.random() < mapped:
            (low, high), _ = _HEIGHT_RANGES[block]
            height = round(rng.uniform(low, high), 1)
        properties: dict[str, Any] = {"name": f"synthetic {k}"}
        if height is not None:
            properties["height"] = height
        features.append({"type": "Feature", "geometry": geometry, "properties": properties})
        heights.append(height)
        polygons += len(rings)
        vertices += sum(len(r) for part in rings for r in part)
    xs = [p[0] for f in features for part in _parts(f) for r in part for p in r]
    ys = [p[1] for f in features for part in _parts(f) for r in part for p in r]
    lo_x, hi_x, lo_y, hi_y = min(xs), max(xs), min(ys), max(ys)
    box = [[lo_x, lo_y], [hi_x, lo_y], [hi_x, hi_y], [lo_x, hi_y], [lo_x, lo_y]]
    collection = {"type": "FeatureCollection", "features": features}
    return City(collection, heights, polygons, vertices, probes, box)


def _parts(feature: dict[str, Any]) -> list[Any]:
    g = feature["geometry"]
    return [g["coordinates"]] if g["type"] == "Polygon" else list(g["coordinates"])


def web_mercator_px(lon: float, lat: float, zoom: float) -> tuple[float, float]:
    """Leaflet's pixel coordinates (EPSG:3857) of a point at a zoom level."""
    scale = 256.0 * 2.0**zoom
    x = scale * (lon / 360.0 + 0.5)
    y = scale * (0.5 - math.log(math.tan(math.pi / 4 + math.radians(lat) / 2)) / (2 * math.pi))
    return x, y


# -- a basemap ----------------------------------------------------------------------------


def png(width: int, height: int, rgb: tuple[int, int, int], border: tuple[int, int, int]) -> bytes:
    """A PNG of one colour with a 2-pixel border of another."""
    rows = []
    for y in range(height):
        edge_row = y < 2 or y >= height - 2
        row = bytearray([0])
        for x in range(width):
            row += bytes(border if edge_row or x < 2 or x >= width - 2 else rgb)
        rows.append(bytes(row))

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"".join(rows)))
        + chunk(b"IEND", b"")
    )


#: The test basemap's tile: light grey with a darker frame (a tile grid on the map).
TILE_RGB = (214, 220, 226)
TILE_PNG = png(256, 256, TILE_RGB, (120, 130, 140))


class TileServer:
    """``GET /tiles/{z}/{x}/{y}.png`` on ``127.0.0.1``: :data:`TILE_PNG`, every request kept."""

    def __init__(self) -> None:
        self.requests: list[str] = []
        owner = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                owner.requests.append(self.path)
                parts = self.path.split("/")
                if len(parts) == 5 and parts[1] == "tiles" and parts[4].endswith(".png"):
                    self.send_response(200)
                    self.send_header("Content-Type", "image/png")
                    self.send_header("Content-Length", str(len(TILE_PNG)))
                    self.end_headers()
                    self.wfile.write(TILE_PNG)
                else:
                    self.send_error(404)

            def log_message(self, *args: Any) -> None:
                pass

        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        self.template = self.url + "/tiles/{z}/{x}/{y}.png"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()


# -- frame times --------------------------------------------------------------------------

_FRAMES_START = """() => {
  window.__frames = []; window.__framesOn = true; let last = performance.now();
  const loop = (t) => {
    window.__frames.push(t - last); last = t;
    if (window.__framesOn) requestAnimationFrame(loop);
  };
  requestAnimationFrame(loop);
}"""
_FRAMES_STOP = "() => { window.__framesOn = false; return window.__frames.slice(1); }"


@dataclass
class Frames:
    """Frame intervals (ms) of a gesture and the renderer's CPU time meanwhile."""

    intervals: list[float]
    cpu_ms: float
    wall_s: float

    def quantile(self, q: float) -> float:
        ordered = sorted(self.intervals)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))]

    def summary(self) -> str:
        return (
            f"{len(self.intervals)} frames in {self.wall_s:.2f} s: median "
            f"{self.quantile(0.5):.1f} ms, p90 {self.quantile(0.9):.1f} ms, max "
            f"{max(self.intervals):.1f} ms, {sum(f > 50 for f in self.intervals)} over 50 ms; "
            f"renderer CPU {self.cpu_ms:.0f} ms"
        )


class FrameProbe:
    """Measures a page's frames (``requestAnimationFrame`` intervals) and its renderer
    process's CPU time (DevTools ``Performance.getMetrics`` ``ProcessTime``) around a gesture."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.cdp = page.context.new_cdp_session(page)
        self.cdp.send("Performance.enable")

    def _cpu_s(self) -> float:
        metrics = self.cdp.send("Performance.getMetrics")["metrics"]
        return float(next(m["value"] for m in metrics if m["name"] == "ProcessTime"))

    def measure(self, gesture: Any) -> Frames:
        cpu0 = self._cpu_s()
        self.page.evaluate(_FRAMES_START)
        t0 = time.perf_counter()
        gesture()
        wall = time.perf_counter() - t0
        intervals: list[float] = self.page.evaluate(_FRAMES_STOP)
        return Frames(intervals, 1000.0 * (self._cpu_s() - cpu0), wall)
