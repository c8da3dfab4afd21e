"""``python -m benchmarks`` (``make bench``): the report's studies, timed and checked.

``--quick`` runs a smoke version (two configurations, three baseline steps, a 5 s MILP
limit); the default runs every study of the report. ``--only step_time,quality`` picks
benchmarks by name. A benchmark that raises is reported and the others still run (exit 1).
Results print as tables and are written as JSON (``--json``, default
``out/bench/results.json``) for the README table (``python -m benchmarks.markdown``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from benchmarks.common import BenchContext, machine

#: Benchmark modules, in run order. Each has NAME, DESCRIPTION and run(ctx) -> dict.
BENCHMARKS: tuple[str, ...] = (
    "benchmarks.step_time",
    "benchmarks.quality",
    "benchmarks.service_latency",
    "benchmarks.real_speeds",
    "benchmarks.real_city",
    "benchmarks.realized",
    "benchmarks.ahead_loop",
    "benchmarks.sight",
    "benchmarks.paths",
    "benchmarks.soak",
    "benchmarks.endurance",
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    p.add_argument("--quick", action="store_true", help="smoke run: fewer configs and steps")
    p.add_argument("--only", default=None, help="comma-separated benchmark names (default: all)")
    p.add_argument("--json", type=Path, default=Path("out/bench/results.json"))
    p.add_argument("--milp-time-limit", type=float, default=None, help="seconds (60; quick 5)")
    p.add_argument(
        "--baseline-budget",
        type=float,
        default=None,
        help="seconds of naive baseline per configuration (90; quick 20)",
    )
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    ctx = BenchContext(
        quick=args.quick,
        seed=args.seed,
        milp_time_limit_s=args.milp_time_limit or (5.0 if args.quick else 60.0),
        baseline_budget_s=args.baseline_budget or (20.0 if args.quick else 90.0),
    )
    modules = [importlib.import_module(m) for m in BENCHMARKS]
    if args.only:
        wanted = {s.strip() for s in args.only.split(",")}
        unknown = wanted - {m.NAME for m in modules}
        if unknown:
            print(f"unknown benchmark(s): {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        modules = [m for m in modules if m.NAME in wanted]
    info = machine()
    print(
        f"parade-guard bench ({'quick' if ctx.quick else 'full'}), scenario {ctx.scenario_name}"
        f" ({ctx.scenario.steps} steps), {info['cpus']} CPUs, Python {info['python']},"
        f" OPENBLAS_CORETYPE={info['OPENBLAS_CORETYPE']}"
    )
    out: dict[str, Any] = {
        "when": datetime.now(UTC).isoformat(timespec="seconds"),
        "mode": "quick" if ctx.quick else "full",
        "scenario": ctx.scenario_name,
        "seed": ctx.seed,
        "machine": info,
        "benchmarks": {},
    }
    failed: list[str] = []
    for module in modules:
        print(f"\n== {module.NAME}: {module.DESCRIPTION}", flush=True)
        start = time.perf_counter()
        try:
            result = module.run(ctx)
        except Exception as exc:  # one broken benchmark must not lose the others' numbers
            traceback.print_exc()
            result = {"error": f"{type(exc).__name__}: {exc}"}
            failed.append(module.NAME)
        result["seconds"] = time.perf_counter() - start
        out["benchmarks"][module.NAME] = result
        print(f"  ({result['seconds']:.0f} s)", flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.json}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
