"""Flight paths at city scale: :class:`planner.paths.FlightGraph` build and ``table`` times.

Scenes (5 m clearance, every building an obstacle):

* ``report`` -- the report's city (:func:`planner.scenarios.report_city`);
* ``munich crop`` -- the buildings of a 320 m square of the Munich extract, small enough for
  the all-pairs graph this planner replaced (``tests/planner/paths_oracle.py``), which runs
  beside it in the same process for the speed ratio;
* ``munich`` -- every building of the Munich extract (``service/data/munich``, read with
  :func:`service.osm.read_buildings`);
* ``jagged 50k`` -- a synthetic city of 50,000 footprint vertices (:func:`jagged_city`).

Per scene: the build (the inflated obstacles are made first, outside the timing: the
candidates need them anyway), then ``table(12 starts, 12 goals)`` over 4,096 candidates
sampled in the free space, the starts a few metres off candidates (vehicles on the way,
never cached), in three regimes: ``warm`` (the 12 goals already cached), ``churn`` (3 of the
12 goals new at each update, as the guards move on with the parade) and ``cold`` (every goal
new). Targets on Munich: build <= 1.5 s, warm ``table`` median <= 10 ms.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.common import BenchContext, table
from planner.candidates import sample_candidates
from planner.paths import FlightGraph
from planner.scenarios import report_city
from planner.scene import Building, Scene
from planner.timeline import scene_from_scenario

NAME = "paths"
DESCRIPTION = "flight paths at city scale: graph build and table(12x12), vs the all-pairs graph"

TARGET_BUILD_S = 1.5
TARGET_TABLE_MS = 10.0
CLEARANCE_M = 5.0
CANDIDATES = 4096
VEHICLES = 12

FloatArray = npt.NDArray[np.float64]

#: The Munich extract the repository ships (© OpenStreetMap contributors, ODbL 1.0).
MUNICH_PBF = (
    Path(__file__).resolve().parent.parent / "service/data/munich/munich-altstadt-2020.osm.pbf"
)


def jagged_city(
    blocks: tuple[int, int] = (25, 25),
    per_side: int = 5,
    *,
    block_m: float = 70.0,
    street_m: float = 18.0,
    courtyard_every: int = 7,
    seed: int = 0,
) -> Scene:
    """A street grid of blocks, each four jagged, concave buildings that touch or overlap.

    Every building is a square whose sides are cut by ``per_side - 1`` points pushed up to
    6 m inwards (a saw-tooth facade, less where the teeth are close), coordinates jittered
    by 1 mm (general position); every ``courtyard_every``-th block is one building with a
    courtyard instead. 30 % of the heights are unknown. The default: about 2,200 buildings,
    50,000 footprint vertices.
    """
    rng = np.random.default_rng(seed)
    out: list[Building] = []
    half = block_m / 2
    nx, ny = blocks
    for i in range(nx):
        for j in range(ny):
            x0, y0 = i * (block_m + street_m), j * (block_m + street_m)
            height = None if rng.random() < 0.3 else float(rng.uniform(6.0, 40.0))
            if courtyard_every and (i * ny + j) % courtyard_every == courtyard_every - 1:
                ring = _jagged((x0, y0), block_m, 4 * per_side, rng)
                hole = np.array([[12.0, 12.0], [58.0, 12.0], [58.0, 58.0], [12.0, 58.0]])
                hole = hole * (block_m / 70.0) + [x0, y0]
                out.append(Building(ring, height, (hole,)))
                continue
            for a in range(2):
                for b in range(2):
                    size = half + float(rng.uniform(-1.0, 1.0))  # overlap a little, or a gap
                    ring = _jagged((x0 + a * half, y0 + b * half), size, per_side, rng)
                    h = None if rng.random() < 0.3 else float(rng.uniform(6.0, 40.0))
                    out.append(Building(ring, h))
    width, depth = nx * (block_m + street_m), ny * (block_m + street_m)
    return Scene(tuple(out), (-street_m, -street_m, width, depth))


def _jagged(
    corner: tuple[float, float], size: float, per_side: int, rng: np.random.Generator
) -> FloatArray:
    """``(4 per_side, 2)`` counter-clockwise saw-tooth square."""
    x, y = corner
    sq = np.array([[x, y], [x + size, y], [x + size, y + size], [x, y + size]])
    ring: list[FloatArray] = []
    for k in range(4):
        p, q = sq[k], sq[(k + 1) % 4]
        d = q - p
        inward = np.array([-d[1], d[0]]) / np.hypot(*d)
        ring.append(p)
        for t in np.linspace(0.0, 1.0, per_side + 1)[1:-1]:
            # deep enough to be concave, shallow enough not to cross the next side's teeth
            ring.append(p + t * d + inward * rng.uniform(0.0, min(6.0, 0.8 * size / per_side)))
    arr = np.array(ring)
    return arr + rng.uniform(-1e-3, 1e-3, arr.shape)


def munich_scene(crop_m: float | None = None) -> Scene:
    """Every building of the Munich extract in local metres (origin at its centre); with
    ``crop_m``, only those inside the square of that side round the centre."""
    import shapely

    # the service's OSM reader, imported here: the other scenes need no osmium
    from service.frames import LocalFrame
    from service.osm import read_buildings

    collection = read_buildings(MUNICH_PBF).collection
    rings: list[tuple[list[FloatArray], float | None]] = []
    for feature in collection["features"]:
        geom = feature["geometry"]
        polys = [geom["coordinates"]] if geom["type"] == "Polygon" else geom["coordinates"]
        for poly in polys:
            rings.append(
                ([np.asarray(r)[:, :2] for r in poly], feature["properties"].get("height"))
            )
    allpts = np.concatenate([r[0] for r, _ in rings])
    lon0, lat0 = (allpts.min(axis=0) + allpts.max(axis=0)) / 2
    frame = LocalFrame.at(float(lat0), float(lon0))
    buildings: list[Building] = []
    box = None if crop_m is None else shapely.box(-crop_m / 2, -crop_m / 2, crop_m / 2, crop_m / 2)
    for poly, height in rings:
        enu = [frame.to_enu(r) for r in poly]
        b = Building(enu[0], height, tuple(enu[1:]))
        if box is None or box.contains(b.polygon):
            buildings.append(b)
    xy = np.concatenate([b.vertices for b in buildings])
    lo, hi = xy.min(axis=0) - 20.0, xy.max(axis=0) + 20.0
    return Scene(tuple(buildings), (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))


def _median_ms(samples: list[float]) -> float:
    return float(1e3 * np.median(samples))


def _queries(
    graph: Any, cand: FloatArray, rng: np.random.Generator, updates: int, new_per_update: int
) -> list[float]:
    """Times of ``table`` over a sequence of updates: each keeps the previous goals but
    ``new_per_update`` (drawn from the candidates), starts 2-10 m off the previous goals."""
    goals = cand[rng.choice(len(cand), VEHICLES, replace=False)]
    graph.table(goals + 5.0, goals)  # the first goals cached (for warm and churn)
    times: list[float] = []
    for _ in range(updates):
        starts = goals + rng.uniform(-10.0, 10.0, goals.shape)
        goals = goals.copy()
        swap = rng.choice(VEHICLES, new_per_update, replace=False)
        goals[swap] = cand[rng.choice(len(cand), new_per_update, replace=False)]
        t0 = time.perf_counter()
        graph.table(starts, goals)
        times.append(time.perf_counter() - t0)
    return times


def _timed(make: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = make()
    return out, time.perf_counter() - t0


def _scene_row(
    name: str, scene: Scene, ctx: BenchContext, *, oracle: bool, updates: int
) -> dict[str, Any]:
    scene.inflated(CLEARANCE_M)  # made (and memoized) outside the timings
    cand = sample_candidates(scene, CANDIDATES, None, clearance_m=CLEARANCE_M, seed=ctx.seed)
    builds = [_timed(lambda: FlightGraph(scene, CLEARANCE_M)) for _ in range(2 if ctx.quick else 3)]
    graph = builds[-1][0]
    build_s = float(np.median([b for _, b in builds]))
    rng = np.random.default_rng(ctx.seed)
    warm = _queries(graph, cand, rng, updates, 0)
    churn = _queries(FlightGraph(scene, CLEARANCE_M), cand, rng, updates, 3)
    cold = _queries(FlightGraph(scene, CLEARANCE_M), cand, rng, max(3, updates // 4), VEHICLES)
    vertices = sum(sum(len(r) for r in b.rings) for b in scene.buildings)
    row: dict[str, Any] = {
        "scene": name,
        "buildings": len(scene.buildings),
        "vertices": vertices,
        "nodes": len(graph.nodes),
        "edges": len(graph.edges),
        "build_s": build_s,
        "warm_ms": _median_ms(warm),
        "warm_max_ms": float(1e3 * max(warm)),
        "churn_ms": _median_ms(churn),
        "cold_ms": _median_ms(cold),
    }
    if oracle:
        from tests.planner.paths_oracle import AllPairsFlightGraph

        old, old_build = _timed(lambda: AllPairsFlightGraph(scene, CLEARANCE_M))
        rng = np.random.default_rng(ctx.seed)
        old_warm = _queries(old, cand, rng, updates, 0)
        row["old_build_s"] = old_build
        row["old_table_ms"] = _median_ms(old_warm)
        row["build_speedup"] = old_build / build_s
        row["table_speedup"] = row["old_table_ms"] / row["warm_ms"]
        s, g = cand[:VEHICLES] + 3.0, cand[VEHICLES : 2 * VEHICLES]
        new_len, old_len = graph.distances(s, g), old.distances(s, g)
        fin = np.isfinite(old_len)
        row["same_lengths"] = bool(
            np.array_equal(fin, np.isfinite(new_len))
            and np.allclose(new_len[fin], old_len[fin], rtol=1e-9)
        )
    return row


def run(ctx: BenchContext) -> dict[str, Any]:
    """Time every scene; print the table; return the numbers."""
    updates = 20 if ctx.quick else 60
    scenes: list[tuple[str, Callable[[], Scene], bool]] = [
        ("report", lambda: scene_from_scenario(report_city()), True),
        ("munich crop", lambda: munich_scene(320.0), True),
        ("munich", munich_scene, False),
        ("jagged 50k", jagged_city, False),
    ]
    rows: list[dict[str, Any]] = []
    for name, make, oracle in scenes:
        try:
            scene = make()
        except (ImportError, FileNotFoundError) as exc:  # no OSM reader or extract here
            print(f"  {name}: skipped ({exc})", flush=True)
            continue
        rows.append(_scene_row(name, scene, ctx, oracle=oracle, updates=updates))
        print(f"  {name}: done", flush=True)

    def opt(r: dict[str, Any], key: str, fmt: str) -> str:
        return format(r[key], fmt) if key in r else "-"

    print(
        table(
            [
                "scene",
                "bldgs",
                "vertices",
                "nodes",
                "edges",
                "build s",
                "warm ms",
                "churn ms",
                "cold ms",
                "old build s",
                "old table ms",
                "speed-up build/table",
            ],
            [
                [
                    r["scene"],
                    r["buildings"],
                    r["vertices"],
                    r["nodes"],
                    r["edges"],
                    f"{r['build_s']:.3f}",
                    f"{r['warm_ms']:.2f}",
                    f"{r['churn_ms']:.2f}",
                    f"{r['cold_ms']:.2f}",
                    opt(r, "old_build_s", ".3f"),
                    opt(r, "old_table_ms", ".2f"),
                    (
                        f"{r['build_speedup']:.0f}x/{r['table_speedup']:.1f}x"
                        if "build_speedup" in r
                        else "-"
                    ),
                ]
                for r in rows
            ],
        )
    )
    print(
        f"  table({VEHICLES} starts, {VEHICLES} goals) medians over {updates} updates, goals"
        f" among {CANDIDATES} free-space candidates, starts off them (never cached); warm:"
        " goals cached; churn: 3 new goals an update; cold: all new. Build: median of"
        " repeats, inflated obstacles made beforehand. old = the all-pairs graph"
        " (tests/planner/paths_oracle.py) in the same process."
    )
    targets: dict[str, Any] = {}
    munich = next((r for r in rows if r["scene"] == "munich"), None)
    if munich is not None:
        targets = {
            "build_s": munich["build_s"],
            "build_ok": munich["build_s"] <= TARGET_BUILD_S,
            "table_ms": munich["warm_ms"],
            "table_ok": munich["warm_ms"] <= TARGET_TABLE_MS,
        }
        print(
            f"  target munich: build {munich['build_s']:.2f} s (<= {TARGET_BUILD_S}:"
            f" {'PASS' if targets['build_ok'] else 'FAIL'}), table median"
            f" {munich['warm_ms']:.1f} ms (<= {TARGET_TABLE_MS:.0f}:"
            f" {'PASS' if targets['table_ok'] else 'FAIL'})"
        )
    return {"scenes": rows, "targets": targets}
