"""Line of sight at city scale: the edge-indexed kernel (:mod:`planner.sightlines`) against the
dense one it replaced (:mod:`benchmarks.sight_dense`), in one process, on the same inputs.

Cases: the real city of :mod:`benchmarks.sight_city` (Munich when its data is in the
repository, else a synthetic city of its size) with candidates sampled in its free space, and
the report's small cities with the timeline's candidates. Camera altitude 30 m, range 150 m
(horizontal reach about 147 m), n = 4096.

* **full**: ``line_of_sight`` of every route point (every 10 m) to every candidate within reach
  -- what a sight cache's prewarm or a mission's creation pays;
* **step**: a :class:`~planner.visibility.SightCache` fed the parade's route points as it would
  be: in the city two new points at a time, in the report's cities each instance's points
  (about six new a step); the two kernels' caches are fed alternately, step by step, so both
  sample the same load of the machine; the dense cache's guard-side setup (its first call) is
  timed apart;
* **extend**: :meth:`~planner.visibility.SightCache.extend` by 256 candidates with the whole
  route cached.

Both kernels are exact, so their matrices must be equal (``agree``); ``exact pairs`` counts the
sight lines the new kernel sent to shapely.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks import sight_dense
from benchmarks.common import BenchContext, stats_ms, table
from benchmarks.sight_city import real_city
from planner import sightlines
from planner.camera import Camera
from planner.candidates import sample_candidates
from planner.route import RouteGrid, discretize_route
from planner.scenarios import get_scenario
from planner.scene import Scene
from planner.timeline import ParadeTimeline, TimelineOptions, scene_from_scenario
from planner.visibility import SightCache, line_of_sight

NAME = "sight"
DESCRIPTION = "line of sight: edge-indexed kernel vs the dense one, a real city and the report's"

TARGET_FULL_S = 0.5
TARGET_STEP_MS = 5.0
CANDIDATES = 4096
CAMERA = Camera(altitude_m=30.0, range_m=150.0)

FloatArray = npt.NDArray[np.float64]


def _timed(f: Callable[[], Any], repeats: int) -> tuple[Any, list[float]]:
    seconds, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        seconds.append(time.perf_counter() - t0)
    return out, seconds


class _ExactCount:
    """Counts the sight lines :mod:`planner.sightlines` sends to its exact fallback."""

    def __init__(self) -> None:
        self.pairs = 0
        self._real = sightlines.exact_blocked

    def __enter__(self) -> _ExactCount:
        def counting(*args: Any) -> Any:
            self.pairs += len(args[1])
            return self._real(*args)

        sightlines.exact_blocked = counting  # type: ignore[assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        sightlines.exact_blocked = self._real


def _case(
    name: str,
    scene: Scene,
    points: FloatArray,
    candidates: FloatArray,
    steps: list[FloatArray],
    repeats: int,
    step_repeats: int,
    dense_every: int = 1,
) -> dict[str, Any]:
    """Time one case with both kernels (see the module docstring); the dense full matrix is
    taken for every ``dense_every``-th point only (and compared on those); the parade's steps
    are played ``step_repeats`` times with fresh caches."""
    h, reach = CAMERA.altitude_m, CAMERA.reach_m
    _ = scene.edge_tree, scene.building_tree  # the scene's R-trees: once per scene, untimed

    def ours_full(pts: FloatArray) -> Any:
        return line_of_sight(scene, pts, candidates, h, max_distance_m=reach)

    with _ExactCount() as count:
        new, new_s = _timed(lambda: ours_full(points), repeats)
    sub = points[::dense_every]
    old, old_s = _timed(
        lambda: sight_dense.line_of_sight(scene, sub, candidates, h, max_distance_m=reach), 1
    )
    new_sub_s = new_s if dense_every == 1 else _timed(lambda: ours_full(sub), repeats)[1]
    entry: dict[str, Any] = {
        "case": name,
        "buildings": len(scene.buildings),
        "edges": len(scene.edges[0]),
        "points": len(points),
        "candidates": len(candidates),
        "pairs_in_reach": int(sightlines.pairs_within(points, candidates, reach)[1].i.size),
        "visible_pairs": int(new.sum()),
        "exact_pairs": count.pairs // repeats,
        "full_s": float(np.median(new_s)),
        "dense_full_points": len(sub),
        "dense_full_s": old_s[0],
        "full_ratio": old_s[0] / float(np.median(new_sub_s)),
        "agree": bool(np.array_equal(old, new[::dense_every])),
    }

    ours_s = np.zeros((step_repeats, len(steps)))
    dense_s = np.zeros((step_repeats, len(steps)))
    setup_s, agree = [], True
    for r in range(step_repeats):
        ours = SightCache(scene, candidates, h, max_distance_m=reach)
        dense = sight_dense.SightCache(scene, candidates, h, max_distance_m=reach)
        t0 = time.perf_counter()
        dense.visible(candidates[:1])  # its guard-side setup, on a point off the route
        setup_s.append(time.perf_counter() - t0)
        for k, pts in enumerate(steps):
            t0 = time.perf_counter()
            mine = ours.visible(pts)
            ours_s[r, k] = time.perf_counter() - t0
            t0 = time.perf_counter()
            theirs = dense.visible(pts)
            dense_s[r, k] = time.perf_counter() - t0
            agree &= bool(np.array_equal(mine, theirs))
    # each step's time: its median over the repeats
    entry["step"] = {
        **stats_ms(np.median(ours_s, axis=0)),
        "new_points_median": float(np.median([len(s) for s in steps])),
        "repeats": step_repeats,
    }
    entry["dense_step"] = stats_ms(np.median(dense_s, axis=0))
    entry["dense_setup_s"] = float(np.median(setup_s))
    entry["step_ratio"] = entry["dense_step"]["median_ms"] / entry["step"]["median_ms"]
    entry["step_agree"] = agree

    more = sample_candidates(scene, 256, seed=99)
    t0 = time.perf_counter()
    ours.extend(more)
    entry["extend_256_ms"] = 1e3 * (time.perf_counter() - t0)
    return entry


def _city_case(ctx: BenchContext) -> dict[str, Any]:
    city = real_city()
    points = discretize_route(city.route, 10.0)
    candidates = sample_candidates(city.scene, CANDIDATES, route=city.route, seed=ctx.seed)
    # the parade reveals its route two points at a time
    steps = [points[i : i + 2] for i in range(0, len(points), 2)]
    if ctx.quick:  # a stretch of the parade; the dense full matrix on every 8th point
        return _case(city.name, city.scene, points, candidates, steps[:40], 1, 1, 8)
    return _case(city.name, city.scene, points, candidates, steps, 5, 2)


def _report_case(name: str, ctx: BenchContext) -> dict[str, Any]:
    sc = get_scenario(name)
    scene = scene_from_scenario(sc)
    options = TimelineOptions(candidates=CANDIDATES, seed=ctx.seed, prewarm=False)
    timeline = ParadeTimeline(scene, options, camera=CAMERA, route=sc.route)
    points = RouteGrid(sc.route, options.spacing_m, scene=scene).points
    steps = [timeline.route_points(inst) for inst in sc.instances]
    repeats = 3 if ctx.quick else 9
    return _case(name, scene, points, timeline.candidates, steps, repeats, repeats)


def run(ctx: BenchContext) -> dict[str, Any]:
    """Time every case; print the table; return the numbers."""
    cases = [_city_case(ctx)] + [_report_case(n, ctx) for n in ("report", "rotated")]
    rows = [
        [
            c["case"],
            c["buildings"],
            c["edges"],
            f"{c['points']}x{c['candidates']}",
            c["pairs_in_reach"],
            c["exact_pairs"],
            1e3 * c["full_s"],
            1e3 * c["dense_full_s"],
            f"{c['full_ratio']:.1f}x",
            c["step"]["median_ms"],
            c["step"]["max_ms"],
            c["dense_step"]["median_ms"],
            f"{c['step_ratio']:.1f}x",
            c["extend_256_ms"],
            "yes" if c["agree"] and c["step_agree"] else "NO",
        ]
        for c in cases
    ]
    print(
        table(
            [
                "case",
                "bldgs",
                "edges",
                "m x n",
                "pairs",
                "exact",
                "full ms",
                "dense ms",
                "ratio",
                "step med ms",
                "step max ms",
                "dense med ms",
                "ratio",
                "extend ms",
                "agree",
            ],
            rows,
        )
    )
    city = cases[0]
    print(
        f"  {city['case']}: dense setup (guard side) {city['dense_setup_s']:.2f} s, not in its"
        f" steps; steps = {city['step']['new_points_median']:.0f} new points (city) or one"
        " instance (report's cities); full = median of repeats, dense full = one run."
    )
    targets = {
        "case": city["case"],
        "full_s": city["full_s"],
        "full_ok": city["full_s"] <= TARGET_FULL_S,
        "step_median_ms": city["step"]["median_ms"],
        "step_ok": city["step"]["median_ms"] <= TARGET_STEP_MS,
        "report_not_slower": all(
            c["full_ratio"] >= 1.0 and c["step_ratio"] >= 1.0 for c in cases[1:]
        ),
        "agree": all(c["agree"] and c["step_agree"] for c in cases),
    }
    print(
        f"  targets ({city['case']}): full {city['full_s']:.3f} s (<= {TARGET_FULL_S}:"
        f" {'PASS' if targets['full_ok'] else 'FAIL'}), step median"
        f" {city['step']['median_ms']:.2f} ms (<= {TARGET_STEP_MS:.0f}:"
        f" {'PASS' if targets['step_ok'] else 'FAIL'}); report's cities not slower:"
        f" {'PASS' if targets['report_not_slower'] else 'FAIL'}; kernels agree:"
        f" {'PASS' if targets['agree'] else 'FAIL'}"
    )
    return {"cases": cases, "targets": targets}
