"""Tests of planner.prepared: the scene's geometry indexes queried from several threads."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import numpy as np
import shapely

from planner.prepared import PerThread, built_tree, prepared_copies, prepared_copy
from planner.scene import Building, Scene

# Eight threads query one scene's buildings for the first time at once (the service's
# planning, coverage and relief threads over one mission): with the buildings' polygons
# prepared in place, this crashed the interpreter (SIGSEGV) in every run tried.
STRESS = textwrap.dedent(
    """
    import threading
    import numpy as np
    import shapely
    from planner.pathgraph import LegTester
    from planner.route import validate_route
    from planner.errors import PlannerInputError
    from planner.scene import Building, Scene

    rng = np.random.default_rng(0)

    def scene():
        out = []
        for _ in range(3000):
            c, r = rng.uniform(0, 2000, 2), rng.uniform(5, 20)
            a = np.sort(rng.uniform(0, 2 * np.pi, 12))
            out.append(Building(np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a)], 10.0))
        return Scene(tuple(out), (-50.0, -50.0, 2050.0, 2050.0))

    for trial in range(15):
        s = scene()
        legs = LegTester(s.inflated(2.0), s.geofence_polygon)
        routes = [rng.uniform(0, 2000, (40, 2)) for _ in range(8)]
        ends = [rng.uniform(0, 2000, (200, 2)) for _ in range(16)]
        barrier = threading.Barrier(8)
        got = {}

        def work(i):
            barrier.wait()
            try:
                validate_route(routes[i], scene=s)
                through = None
            except PlannerInputError as exc:
                through = str(exc)
            got[i] = (through, legs.free(ends[2 * i], ends[2 * i + 1]).tolist())

        threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for i in range(8):  # the same answers as one thread alone
            try:
                validate_route(routes[i], scene=s)
                through = None
            except PlannerInputError as exc:
                through = str(exc)
            assert got[i] == (through, legs.free(ends[2 * i], ends[2 * i + 1]).tolist()), i
    print("ok")
    """
)


def test_threads_querying_one_scene_at_once_do_not_crash() -> None:
    """The route check and the leg test, from eight threads at once on fresh scenes, answer
    as one thread does and the interpreter survives (run in a child: a crash is a SIGSEGV)."""
    done = subprocess.run(
        [sys.executable, "-c", STRESS], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.strip() == "ok"


def _square(x: float) -> Building:
    return Building(np.array([[x, 0.0], [x + 10, 0.0], [x + 10, 10.0], [x, 10.0]]), 5.0)


def test_each_thread_queries_its_own_prepared_copies() -> None:
    """The scene's polygons stay unprepared; its building tree is per thread, over prepared
    copies equal to them, and a thread asking twice gets the same tree."""
    scene = Scene((_square(0.0), _square(30.0)), (-10.0, -10.0, 60.0, 30.0))
    assert not any(shapely.is_prepared(b.polygon) for b in scene.buildings)
    trees: list[shapely.STRtree] = []
    worker = threading.Thread(target=lambda: trees.append(scene.building_tree))
    worker.start()
    worker.join()
    mine = scene.building_tree
    assert mine is scene.building_tree
    assert trees[0] is not mine
    for tree in (mine, trees[0]):
        geoms = tree.geometries
        assert shapely.is_prepared(geoms).all()
        assert all(
            shapely.equals_exact(g, b.polygon, tolerance=0.0)
            for g, b in zip(geoms, scene.buildings, strict=True)
        )
        assert not any(g is b.polygon for g, b in zip(geoms, scene.buildings, strict=True))
    assert not any(shapely.is_prepared(b.polygon) for b in scene.buildings)


def test_per_thread_makes_once_per_thread() -> None:
    """``make`` runs once in each thread that asks, never again in that thread."""
    calls: list[int] = []

    def make() -> int:
        calls.append(threading.get_ident())
        return len(calls)

    value = PerThread(make)
    assert value.get() == 1 and value.get() == 1
    seen: list[int] = []
    worker = threading.Thread(target=lambda: seen.extend([value.get(), value.get()]))
    worker.start()
    worker.join()
    assert seen == [2, 2] and len(calls) == 2 and len(set(calls)) == 2


def test_copies_are_exact_and_prepared() -> None:
    """A prepared copy is a new, prepared geometry with the same coordinates (holes kept);
    the original is left unprepared."""
    holed = shapely.Polygon(
        [(0.1, 0.2), (10.3, 0.0), (10.0, 9.7), (0.0, 10.0)], [[(2, 2), (4, 2), (4, 4)]]
    )
    copy = prepared_copy(holed)
    assert copy is not holed and shapely.is_prepared(copy) and not shapely.is_prepared(holed)
    assert shapely.equals_exact(copy, holed, tolerance=0.0)
    many = prepared_copies([holed, shapely.box(0, 0, 1, 1)])
    assert many.shape == (2,) and shapely.is_prepared(many).all()
    assert shapely.equals_exact(many[1], shapely.box(0, 0, 1, 1), tolerance=0.0)
    tree = built_tree(many)
    assert sorted(tree.query(shapely.Point(0.5, 0.5)).tolist()) == [0, 1]
