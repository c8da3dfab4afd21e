"""The real city :mod:`benchmarks.sight` times: central Munich if its data is in the repository,
else a synthetic city of the same size.

Munich (``service/data/munich/``: the OpenStreetMap extract and the parade route; data
(c) OpenStreetMap contributors, ODbL 1.0) is read here with ``osmium`` (outlines tagged
``building``, courtyards as holes; height from ``height``, else ``building:levels`` x 3 m, else
unknown) and projected to ENU metres round the extract's centre. It is a benchmark's own
reading, kept independent of the service's importer.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.scene import Building, Scene

FloatArray = npt.NDArray[np.float64]

MUNICH = Path(__file__).resolve().parent.parent / "service" / "data" / "munich"
STOREY_M = 3.0


@dataclass(frozen=True)
class City:
    """A city to time: its scene, the parade route through its streets, where it came from."""

    name: str
    scene: Scene
    route: FloatArray


def real_city() -> City:
    """Munich when ``service/data/munich`` holds it (and ``osmium`` is installed), else the
    synthetic city."""
    pbf = MUNICH / "munich-altstadt-2020.osm.pbf"
    route = MUNICH / "parade-route.geojson"
    if pbf.is_file() and route.is_file():
        try:
            return _munich(pbf, route)
        except ImportError:
            pass
    return synthetic_city()


def _height(tags: dict[str, str]) -> float | None:
    for key in ("height", "building:height"):
        text = tags.get(key, "").removesuffix("m").strip()
        try:
            h = float(text)
        except ValueError:
            continue
        if math.isfinite(h) and h > 0:
            return h
    try:
        levels = float(tags.get("building:levels", ""))
    except ValueError:
        return None
    return levels * STOREY_M if math.isfinite(levels) and levels > 0 else None


def _munich(pbf: Path, route_file: Path) -> City:
    import osmium
    import pyproj

    rings: list[tuple[list[tuple[float, float]], list[list[tuple[float, float]]], float | None]]
    rings = []

    class Handler(osmium.SimpleHandler):
        def area(self, a: osmium.osm.Area) -> None:
            tags = {t.k: t.v for t in a.tags}
            if tags.get("building", "no") == "no":
                return
            h = _height(tags)
            for outer in a.outer_rings():
                holes = [[(n.lon, n.lat) for n in inner] for inner in a.inner_rings(outer)]
                rings.append(([(n.lon, n.lat) for n in outer], holes, h))

    Handler().apply_file(str(pbf), locations=True)
    lonlat = np.concatenate([np.asarray(r[0]) for r in rings])
    lon0, lat0 = (lonlat.min(axis=0) + lonlat.max(axis=0)) / 2
    enu = pyproj.Transformer.from_crs(
        "EPSG:4326",
        pyproj.CRS.from_proj4(f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +units=m"),
        always_xy=True,
    )

    def project(ring: list[tuple[float, float]]) -> FloatArray:
        arr = np.asarray(ring, dtype=np.float64)
        x, y = enu.transform(arr[:, 0], arr[:, 1])
        return np.stack([x, y], axis=1)

    buildings: list[Building] = []
    for outer, holes, h in rings:
        try:
            buildings.append(Building(project(outer), h, [project(r) for r in holes]))
        except PlannerInputError:  # an invalid ring: this reading skips it
            continue
    route = project(json.loads(route_file.read_text())["geometry"]["coordinates"])
    every = np.concatenate([b.vertices for b in buildings] + [route])
    lo, hi = every.min(axis=0) - 50.0, every.max(axis=0) + 50.0
    scene = Scene(tuple(buildings), (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    return City("munich", scene, route)


def _house(
    rng: np.random.Generator, x0: float, y0: float, x1: float, y1: float
) -> list[tuple[float, float]]:
    """A rectangle whose two street facades step in (eight vertices, like an OSM outline)."""
    s0, s1 = rng.uniform(0.3, 1.5, 2)
    xa, xb = rng.uniform(x0 + 0.25 * (x1 - x0), x0 + 0.75 * (x1 - x0), 2)
    south = [(x0, y0), (xa, y0), (xa, y0 + s0), (x1, y0 + s0)]
    north = [(x1, y1), (xb, y1), (xb, y1 - s1), (x0, y1 - s1)]
    return south + north


def synthetic_city(seed: int = 0) -> City:
    """About 2,400 buildings and 20,000 vertices on 1.9 x 1.8 km: 70 x 50 m blocks, 16 m
    streets, blocks of terraced houses or round a courtyard, a quarter of the heights known,
    and a 2.6 km route along the street centre lines."""
    rng = np.random.default_rng(seed)
    pitch_x, pitch_y, street = 86.0, 66.0, 16.0
    buildings: list[Building] = []

    def height() -> float | None:
        return float(rng.uniform(8.0, 30.0)) if rng.random() < 0.25 else None

    for bx in range(22):
        for by in range(27):
            x0, y0 = bx * pitch_x, by * pitch_y
            x1, y1 = x0 + pitch_x - street, y0 + pitch_y - street
            if rng.random() < 0.15:
                court = [(x0 + 14, y0 + 12), (x0 + 14, y1 - 12), (x1 - 14, y1 - 12)]
                court.append((x1 - 14, y0 + 12))  # clockwise
                ring = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
                buildings.append(Building(ring, height(), [court]))
                continue
            cuts = np.sort(rng.uniform(x0 + 8, x1 - 8, int(rng.integers(1, 3))))
            edges = [x0, *cuts.tolist(), x1]
            for a, b in itertools.pairwise(edges):
                # a house on each side of the block, a yard between them
                buildings.append(Building(_house(rng, a, y0, b, y0 + 20), height()))
                buildings.append(Building(_house(rng, a, y1 - 20, b, y1), height()))
    # the route: east and north along street centre lines, through the middle of the grid
    legs = [(4, 0), (0, 3), (5, 0), (0, 4), (4, 0), (0, 4), (3, 0), (0, 8)]
    x, y = 3 * pitch_x - street / 2, 3 * pitch_y - street / 2
    route = [(x, y)]
    for dx, dy in legs:
        x, y = x + dx * pitch_x, y + dy * pitch_y
        route.append((x, y))
    scene = Scene(tuple(buildings), (-100.0, -100.0, 22 * pitch_x + 100, 27 * pitch_y + 100))
    return City("synthetic", scene, np.asarray(route, dtype=np.float64))
