"""Informal timing of the selection solvers on synthetic city instances (not part of make bench).

``python -m benchmarks.solver_timing [--n 4096] [--robots 12] [--points 60] [--seeds 5]
[--repeat 5] [--milp 0]`` prints, per seed, the median over ``--repeat`` runs of:

* ``l1 highs`` -- LP + weighted l1 on the hot-started HiGHS model (zero columns dropped);
* ``l1 cvxpy`` -- the same loop in cvxpy/Clarabel, compiled once (DPP parameters);
* ``naive`` -- the report as written: a fresh cvxpy problem every iteration, all ``n``
  columns, literal alpha = 1 (one run only: it is slow);
* ``solve`` -- the whole default ``solve(..., "l1+swap")`` and its local-search share;
* ``swap`` -- one best-improvement 1-swap search from the l1 selection;

and, with ``--milp SECONDS``, min coverage / MILP optimum for the default and plain l1.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np

from planner.instances import city_instance
from planner.l1 import L1Options
from planner.l1_cvxpy import l1_cvxpy
from planner.l1_highs import l1_highs
from planner.local_search import swap_search
from planner.rounding import round_selection
from planner.separation import conflict_graph
from planner.solve import solve


def _median_ms(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.solver_timing")
    p.add_argument("--n", type=int, default=4096)
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--points", type=int, default=60)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--milp", type=float, default=0.0, help="MILP seconds per seed (0: skip)")
    p.add_argument("--no-naive", action="store_true")
    args = p.parse_args(argv)
    s = args.robots
    cols = ["seed", "k", "l1 highs", "l1 cvxpy", "naive", "solve", "ls", "swap", "it"]
    print(" ".join(f"{c:>9}" for c in cols) + ("  default/opt plain/opt" if args.milp else ""))
    rows: list[list[float]] = []
    for seed in range(args.seeds):
        inst = city_instance(args.points, args.n, seed)
        full = conflict_graph(inst.guards, 10.0)
        keep = np.flatnonzero(inst.A.any(axis=0))
        A = np.ascontiguousarray(inst.A[:, keep])
        graph = full.subgraph(keep)
        opts = L1Options()
        solve(inst.A, s, guards=inst.guards)  # warm-up (imports, first HiGHS instance)
        t_h = _median_ms(lambda: l1_highs(A, s, graph, opts), args.repeat)  # noqa: B023
        t_c = _median_ms(lambda: l1_cvxpy(A, s, graph, opts), max(1, args.repeat // 2))  # noqa: B023
        t_n = float("nan")
        if not args.no_naive:
            naive = functools.partial(
                l1_cvxpy,
                inst.A,
                s,
                full,
                L1Options(scale_alpha=False),
                recompile_each_iteration=True,
            )
            t_n = _median_ms(naive, 1)
        runs = [solve(inst.A, s, guards=inst.guards) for _ in range(args.repeat)]
        t_s = 1e3 * statistics.median(r.seconds for r in runs)
        t_ls = 1e3 * statistics.median(r.seconds_local_search for r in runs)
        res = l1_highs(A, s, graph, opts)
        start = round_selection(res.x, A, graph, s)
        t_sw = _median_ms(lambda: swap_search(A, start, graph), args.repeat)  # noqa: B023
        row = [seed, keep.size, t_h, t_c, t_n, t_s, t_ls, t_sw, res.iterations]
        rows.append([float(v) for v in row])
        line = " ".join(f"{v:9.1f}" if isinstance(v, float) else f"{v:9d}" for v in row)
        if args.milp:
            exact = solve(inst.A, s, "milp", guards=inst.guards, time_limit_s=args.milp)
            plain = solve(
                inst.A, s, "l1", guards=inst.guards, l1_options=L1Options(scale_alpha=False)
            )
            opt = exact.min_coverage
            line += f"  {runs[0].min_coverage / opt:11.4f} {plain.min_coverage / opt:9.4f}"
            line += "" if exact.proven_optimal else " (MILP not proven)"
        print(line, flush=True)
    med = np.nanmedian(np.asarray(rows), axis=0)
    print("median " + " ".join(f"{v:9.1f}" for v in med[2:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
