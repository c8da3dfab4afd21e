"""Offline plans ahead: a fixed set of inputs to time and score :func:`plan_ahead` on.

A parade walking :data:`benchmarks.realized.PARADE_SPEED_M_S` along a city's route, updated
every :data:`benchmarks.realized.UPDATE_S` parade seconds with its timestamp, re-planned every
``replan_s`` between updates, 12 vehicles at their autopilots' default speeds (half PX4, half
ArduCopter), the clock at 1 (life): the service's :class:`service.anticipation.Anticipation`
says what each plan is for, exactly as :class:`service.mission_runtime.MissionRuntime` asks
it. Each plan's vehicles are taken to be on their guards at the next plan (the plans are 10 s
apart; most moves are short hops), so every case starts from a formation.

``generate`` plays the parade once (the code under test decides the formations the later
cases start from) and pickles each ahead plan's inputs; ``replay`` runs
:func:`service.planning_ahead.plan_ahead` on them again and reports each case's time
(``--profile``: where it goes); ``variants`` builds each case's relocation inputs
(:func:`service.planning_ahead.horizon`) once and runs the relocation on them with each of
:data:`VARIANTS` (seeds, options, the instances searched), scoring every variant's choice on
the whole horizon with the default options, so quality and time compare on the same inputs:

``python -m benchmarks.ahead_cases generate --city report --out out/ahead/report.pkl
[--minutes 5] [--candidates 2048] [--lead 60]``
``python -m benchmarks.ahead_cases replay out/ahead/report.pkl [--profile]``
``python -m benchmarks.ahead_cases variants out/ahead/report.pkl out/ahead/munich.pkl``
"""

from __future__ import annotations

import argparse
import cProfile
import pickle
import pstats
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.realized import CANDIDATES, SCENARIOS, UPDATE_S, Options, Parade, Setup
from planner.relocation import RelocationOptions
from planner.relocation import choice_score as choice_score_of
from service.anticipation import Anticipation, Target, flight_times_s
from service.anticipation_options import AnticipationOptions
from service.demo import home_points_enu
from service.errors import FieldError
from service.missions import DEFAULT_METHOD
from service.planning import PlanningState
from service.planning_ahead import Horizon, horizon, plan_ahead
from service.schemas import MissionCreate

FloatArray = npt.NDArray[np.float64]

VEHICLES = 12
#: Default autopilot speeds (cruise m/s, acceleration m/s²): PX4, ArduCopter, alternating.
SPEEDS = ((5.0, 3.0), (10.0, 2.5))
EPOCH = datetime(2025, 6, 1, 10, 0, tzinfo=UTC)


@dataclass(frozen=True, eq=False)
class AheadCase:
    """One plan ahead's inputs (``state`` the mission's planning state then)."""

    city: str
    parade_s: float
    #: how many of the parade's extension routes the state had taken in
    extended: int
    route: FloatArray  # (p, 2) the horizon's union, ENU
    offsets_s: tuple[float, ...]
    spans_m: tuple[tuple[float, float], ...]
    vehicles: tuple[str, ...]
    starts: FloatArray  # (V, 2)
    current: dict[str, int]
    speeds: FloatArray  # (V, 2)
    warm_start: npt.NDArray[np.int64] | None


@dataclass(frozen=True, eq=False)
class Cases:
    """A parade's ahead cases and what rebuilds their planning states (a state holds locks
    and caches: it is rebuilt, not pickled): the mission body, then every route the
    mission's state was extended with, in order."""

    body: dict[str, Any]
    extensions: tuple[FloatArray, ...]
    cases: tuple[AheadCase, ...]

    def states(self) -> list[PlanningState]:
        """Each case's planning state, rebuilt as the parade built it."""
        spec = MissionCreate.model_validate(self.body)
        assert spec.candidates is not None
        state = PlanningState(spec, spec.candidates)
        done = 0
        out = []
        for case in self.cases:
            for route in self.extensions[done : case.extended]:
                r, points = state.route_points(route)
                state = state.extended(r, points) or state
            done = case.extended
            out.append(state)
        return out


def _plan(case: AheadCase, state: PlanningState) -> Any:
    return plan_ahead(
        state,
        case.route,
        case.offsets_s,
        case.spans_m,
        list(case.vehicles),
        case.starts,
        VEHICLES,
        current=case.current,
        speeds=case.speeds,
        rate=1.0,
        warm_start=case.warm_start,
        method=DEFAULT_METHOD,
        time_limit_s=10.0,
    )


def generate(
    city: str, minutes: float, candidates: int | None = None, lead_s: float | None = None
) -> Cases:
    """Every ahead plan of ``minutes`` of parade (module docstring); ``lead_s`` fixes the
    mission's lead (a longer horizon: more instances)."""
    scenario = SCENARIOS[city]()
    parade = Parade.of(scenario, minutes)
    homes = home_points_enu(scenario, VEHICLES)
    setup = Setup(city, scenario, parade, VEHICLES, homes)
    body = setup.body("ahead", Options())
    if candidates is not None:
        body["candidates"] = candidates
    spec = MissionCreate.model_validate(body)
    assert spec.candidates is not None
    state = PlanningState(spec, spec.candidates)
    vehicles = setup.vehicle_ids
    speeds = np.array([SPEEDS[i % 2] for i in range(VEHICLES)], dtype=np.float64)
    options = AnticipationOptions(hold_s=20.0, replan_s=10.0, lead_s=lead_s)
    ahead = Anticipation.start(options, None)
    starts = homes.copy()
    current: dict[str, int] = {}
    selection: npt.NDArray[np.int64] | None = None
    cases: list[AheadCase] = []
    extensions: list[FloatArray] = []
    known = {v: (float(s[0]), float(s[1])) for v, s in zip(vehicles, speeds, strict=True)}
    t = 0.0
    next_update = 0.0
    while t <= parade.duration_s + 1e-9:
        posted = parade.instance(t)
        wall = EPOCH.timestamp() + t  # the clock at 1: wall seconds are parade seconds
        if t >= next_update - 1e-9:
            ahead = ahead.observe(EPOCH + timedelta(seconds=t), posted, wall)
            next_update += UPDATE_S
        target = ahead.target(posted, wall)
        try:
            route, points = state.route_points(target.route)
        except FieldError:  # a predicted stretch through a building: as posted (the service)
            target = Target.reactive(posted, t)
            route, points = state.route_points(target.route)
        state = state.extended(route, points) or state
        extensions.append(target.route)
        if target.mode == "ahead":
            case = AheadCase(
                city,
                t,
                len(extensions),
                route,
                target.offsets_s,
                target.spans_m,
                tuple(vehicles),
                starts.copy(),
                dict(current),
                speeds,
                selection,
            )
            cases.append(case)
            result = _plan(case, state)
        else:
            result = state.plan(
                route, vehicles, starts, VEHICLES, warm_start=selection, speeds=speeds
            )
        for v, pos, cand in zip(
            result.vehicles, result.positions, result.candidate_indices, strict=True
        ):
            starts[vehicles.index(v)] = pos
            current[v] = int(cand)
        selection = np.asarray(result.candidate_indices, dtype=np.int64)
        ahead = ahead.planned(wall, flight_times_s(result.vehicles, result.flight_m, known))
        t += options.replan_s
    return Cases(body, tuple(extensions), tuple(cases))


def replay(
    cases: Cases, repeat: int = 1, states: Sequence[PlanningState] | None = None
) -> list[dict[str, Any]]:
    """Each case planned ``repeat`` times: its median wall ms and its plan's score."""
    rows = []
    for case, state in zip(cases.cases, states or cases.states(), strict=True):
        times = []
        result = None
        for _ in range(repeat):
            t = time.perf_counter()
            result = _plan(case, state)
            times.append((time.perf_counter() - t) * 1e3)
        assert result is not None
        rows.append(
            {
                "parade_s": case.parade_s,
                "ms": statistics.median(times),
                "min_coverage": result.min_coverage,
                "guards": sorted(
                    zip(result.vehicles, result.candidate_indices.tolist(), strict=True)
                ),
            }
        )
    return rows


@dataclass(frozen=True)
class Variant:
    """A way to run the relocation: its options, which of the horizon's seeds it is given
    (indices), and at most how many instances it searches (None: all)."""

    options: RelocationOptions = field(default_factory=RelocationOptions)
    seeds: tuple[int, ...] = (0,)
    max_instances: int | None = None


VARIANTS: dict[str, Variant] = {
    "default": Variant(),
    "no greedy seed": Variant(RelocationOptions(greedy_seed=False)),
    "current targets only": Variant(RelocationOptions(greedy_seed=False), ()),
    "max 12 instances": Variant(max_instances=12),
    "max 8 instances": Variant(max_instances=8),
}


def choice_score(ahead: Horizon, guards: Sequence[tuple[int, int]], robots: int) -> float:
    """The default relocation's score of ``guards`` ((vehicle, pool column) each) on the
    horizon ``ahead`` (:func:`planner.relocation.choice_score`)."""
    return choice_score_of(
        ahead.coverage,
        ahead.masks,
        ahead.offsets_s,
        ahead.arrival_s,
        robots,
        ahead.conflicts,
        ahead.current,
        guards,
        allowed=ahead.allowed,
    )


def variants(cases: Cases, names: Sequence[str]) -> dict[str, dict[str, list[float]]]:
    """Each variant's relocation ms (the better of two runs) and score per case."""
    out: dict[str, dict[str, list[float]]] = {n: {"ms": [], "score": []} for n in names}
    for case, state in zip(cases.cases, cases.states(), strict=True):
        vehicles = list(case.vehicles)
        fresh = state.plan(
            case.route,
            vehicles,
            case.starts,
            VEHICLES,
            warm_start=case.warm_start,
            speeds=case.speeds,
        )
        whole: Horizon | None = None
        for name in names:
            v = VARIANTS[name]
            ahead = horizon(
                state,
                case.route,
                case.offsets_s,
                case.spans_m,
                vehicles,
                case.starts,
                fresh,
                current=case.current,
                speeds=case.speeds,
                rate=1.0,
                max_instances=v.max_instances or 10**6,
            )
            assert ahead is not None
            if whole is None and v.max_instances is None:
                whole = ahead  # every instance: what every variant is scored on
            ahead = replace(ahead, seeds=tuple(ahead.seeds[i] for i in v.seeds))
            times = []
            for _ in range(2):
                t = time.perf_counter()
                got = ahead.relocate(VEHICLES, v.options)
                times.append((time.perf_counter() - t) * 1e3)
            guards = list(zip(got.vehicles.tolist(), got.candidates.tolist(), strict=True))
            out[name]["ms"].append(min(times))
            assert whole is not None, "the first variant searches every instance"
            out[name]["score"].append(choice_score(whole, guards, VEHICLES))
    return out


def print_variants(result: dict[str, dict[str, list[float]]]) -> None:
    names = list(result)
    ref = np.array(result[names[0]]["score"])
    print(f"  {len(ref)} cases; scores on the whole horizon, against {names[0]!r}")
    print("  variant                   ms median    ms max  mean score  worst ratio  equal")
    for name in names:
        ms, score = result[name]["ms"], np.array(result[name]["score"])
        ratio = score / np.where(np.abs(ref) > 0, ref, 1.0)
        equal = int(np.sum(np.abs(score - ref) <= 1e-9))
        print(
            f"  {name:<24}{statistics.median(ms):10.1f}{max(ms):10.1f}{score.mean():12.4f}"
            f"{ratio.min():13.4f}{equal:5d}/{len(ref)}"
        )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ahead_cases")
    sub = parser.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--city", default="report", choices=sorted(SCENARIOS))
    g.add_argument("--minutes", type=float, default=5.0)
    g.add_argument("--candidates", type=int, default=None)
    g.add_argument("--lead", type=float, default=None, help="fixed lead_s (default: measured)")
    g.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("replay")
    r.add_argument("file", type=Path)
    r.add_argument("--repeat", type=int, default=1)
    r.add_argument("--profile", action="store_true")
    va = sub.add_parser("variants")
    va.add_argument("files", type=Path, nargs="+")
    va.add_argument("--only", default=None, help="comma-separated variant names")
    args = parser.parse_args(argv)
    if args.cmd == "variants":
        names = list(VARIANTS) if args.only is None else args.only.split(",")
        merged: dict[str, dict[str, list[float]]] = {n: {"ms": [], "score": []} for n in names}
        for path in args.files:
            print(f"  {path}")
            part = variants(pickle.loads(path.read_bytes()), names)
            print_variants(part)
            for n in names:
                for key in ("ms", "score"):
                    merged[n][key].extend(part[n][key])
        if len(args.files) > 1:
            print("  all files")
            print_variants(merged)
        return 0
    if args.cmd == "generate":
        cands = args.candidates if args.candidates is not None else CANDIDATES[args.city]
        cases = generate(args.city, args.minutes, cands, args.lead)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(pickle.dumps(cases))
        print(f"{len(cases.cases)} ahead cases ({args.city}, n={cands}) -> {args.out}")
        return 0
    cases = pickle.loads(args.file.read_bytes())
    states = cases.states()
    replay(cases, 1, states)  # the sight caches warm, as the service's are
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        rows = replay(cases, args.repeat, states)
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(45)
    else:
        rows = replay(cases, args.repeat, states)
    ms = [row["ms"] for row in rows]
    for row in rows:
        print(f"  t={row['parade_s']:6.0f}  {row['ms']:8.1f} ms  min {row['min_coverage']:.3f}")
    print(f"median {statistics.median(ms):.1f} ms, max {max(ms):.1f} ms over {len(ms)} cases")
    return 0


if __name__ == "__main__":
    # run as the importable module, so the pickled cases name ``benchmarks.ahead_cases``
    from benchmarks import ahead_cases

    sys.exit(ahead_cases.main())
