"""planner.relocation: which drones move for a horizon, each guard counted from its arrival."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from planner.errors import PlannerInputError
from planner.relocation import (
    RelocationOptions,
    _Search,
    choice_score,
    horizon_value,
    relocate,
)
from planner.separation import ConflictGraph, conflict_graph

INF = np.inf


def _score_of(
    coverage: np.ndarray,
    instances: np.ndarray,
    offsets: np.ndarray,
    arrival: np.ndarray,
    current: np.ndarray,
    guards: list[tuple[int, int]],
    options: RelocationOptions,
    price: float = 0.0,
) -> float:
    """The module docstring's score with ``price`` per move, written out plainly (the
    oracle)."""
    mus, values = [], []
    smallest = int(instances.sum(axis=1).min())
    count = min(smallest, max(2, int(np.ceil(options.low_share * smallest))))
    # the horizon's instances, then the settled formation: the last one, everybody there
    settled = np.vstack([instances, instances[-1:]])
    at = np.append(offsets, np.inf)
    for k, rows in enumerate(settled):
        total = np.zeros(len(coverage))
        for v, j in guards:
            if arrival[v, j] <= at[k]:
                total += coverage[:, j]
            elif current[v] >= 0 and arrival[v, current[v]] == 0:
                total += np.minimum(coverage[:, j], coverage[:, current[v]])
        seen = np.sort(total[rows])
        low = seen[:count].mean()
        mus.append(seen[0])
        values.append(seen[0] + options.low_weight * low)
    moved = sum(current[v] != j for v, j in guards)
    w = options.settled_weight
    value = (1 - w) * np.mean(values[:-1]) + w * values[-1]
    return float(value + options.worst_weight * min(mus) - price * moved)


def test_the_middle_guard_slides_to_see_the_head_and_is_counted_on_its_way() -> None:
    """Hand case: the parade moves from p0-p1 to p1-p2; the tail's guard stays, the middle's
    slides to a spot seeing p1 and p2, counted in transit for what both of its ends see."""
    instances = np.array([[1, 1, 0], [0, 1, 1]], dtype=bool)
    offsets = np.array([0.0, 10.0])
    # c0 sees p0, c1 sees p1, c2 sees p2, c3 sees p1 and p2 at 0.5
    coverage = np.array(
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.5],
            [0.0, 0.0, 1.0, 0.5],
        ]
    )
    # drone 0 is on c0, drone 1 on c1; drone 1 reaches c2 in 30 s (too late), c3 in 4 s
    arrival = np.array([[0.0, 8.0, 6.0, 5.0], [8.0, 0.0, 30.0, 4.0]])
    current = np.array([0, 1])
    opts = RelocationOptions()
    got = relocate(coverage, instances, offsets, arrival, 2, ConflictGraph.empty(4), current)
    # each instance's value: its least plus half the mean of its two points; the settled
    # formation (instance 1, everybody there) weighs as much as the horizon's two
    # staying: inst 0 (1, 1) -> 1.5, inst 1 (1, 0) -> 0.25, settled 0.25; value
    # 0.5 x (1.5 + 0.25) / 2 + 0.5 x 0.25 + min mu 0 = 0.5625, so a move costs 0.02 x 0.5625;
    # drone 0 to c2 (its ends see nothing in common): (0.25, 1.5, 1.5) -> 1.1875 - price;
    # drone 1 to c3, p1 keeping min(1, 0.5) in transit: (0.875, 0.75, 0.75), min mu 0.5 ->
    # 0.78125 + 0.5 - price
    assert got.price == pytest.approx(0.02 * 0.5625)
    assert dict(zip(got.vehicles.tolist(), got.candidates.tolist(), strict=True)) == {0: 0, 1: 3}
    assert got.instance_min.tolist() == [0.5, 0.5]
    assert got.score == pytest.approx(1.28125 - 0.02 * 0.5625)
    assert got.moved == 1
    for other in ([(0, 0), (1, 1)], [(0, 2), (1, 1)]):
        assert got.score > _score_of(
            coverage, instances, offsets, arrival, current, other, opts, got.price
        )


def test_a_guard_counts_only_from_its_arrival() -> None:
    """Two candidates see the head equally: the one an idle drone reaches before the
    instance wins, and the arrival reported is its flight time."""
    instances = np.array([[1, 0], [1, 1]], dtype=bool)
    offsets = np.array([0.0, 10.0])
    coverage = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    # drone 0 holds p0 (c0); drone 1 is idle far away: c1 takes it 20 s, c2 8 s
    arrival = np.array([[0.0, 9.0, 9.0], [INF, 20.0, 8.0]])
    current = np.array([0, -1])
    got = relocate(coverage, instances, offsets, arrival, 2, ConflictGraph.empty(3), current)
    assert dict(zip(got.vehicles.tolist(), got.candidates.tolist(), strict=True)) == {0: 0, 1: 2}
    assert got.arrival_s.tolist() == [0.0, 8.0]
    assert got.instance_min.tolist() == [1.0, 1.0]
    assert got.moved == 1


def test_a_small_gain_does_not_move_a_drone() -> None:
    """The move cost keeps a drone where it is for a gain below it, and lets it go above."""
    instances = np.array([[1]], dtype=bool)
    offsets = np.array([0.0])
    coverage = np.array([[0.80, 0.805, 0.9]])
    arrival = np.array([[0.0, 0.0, 0.0]])  # everything reachable at once: only the cost counts
    current = np.array([0])
    opts = RelocationOptions(move_cost=0.02)
    small = relocate(
        coverage[:, :2],
        instances,
        offsets,
        arrival[:, :2],
        1,
        ConflictGraph.empty(2),
        current,
        options=opts,
    )
    assert small.candidates.tolist() == [0] and small.moved == 0
    big = relocate(
        coverage, instances, offsets, arrival, 1, ConflictGraph.empty(3), current, options=opts
    )
    assert big.candidates.tolist() == [2] and big.moved == 1


@pytest.mark.parametrize("seed", range(12))
def test_random_horizons_keep_every_rule_and_beat_their_seeds(seed: int) -> None:
    """Random horizons: guards distinct, allowed, separated, reachable; the score is the
    oracle's and at least every seed's (the drones' current targets and a given one)."""
    rng = np.random.default_rng(seed)
    m, n, v, robots = 14, 30, 5, 3
    coverage = rng.random((m, n)) * (rng.random((m, n)) < 0.3)
    k = 4
    instances = np.zeros((k, m), dtype=bool)
    for i in range(k):
        instances[i, 2 * i : 2 * i + 8] = True
    offsets = np.arange(k) * 5.0
    arrival = rng.random((v, n)) * 20.0
    arrival[rng.random((v, n)) < 0.1] = INF
    where = rng.random((n, 2)) * 100.0
    conflicts = conflict_graph(where, 15.0)
    allowed = rng.random(n) < 0.8
    current = np.full(v, -1)
    taken: list[int] = []
    for d in range(v - 1):
        options = [
            j
            for j in range(n)
            if allowed[j]
            and np.isfinite(arrival[d, j])
            and all(np.linalg.norm(where[j] - where[t]) >= 15.0 for t in taken)
        ]
        if options:
            j = int(rng.choice(options))
            current[d] = j
            taken.append(j)
            arrival[d, j] = 0.0
    opts = RelocationOptions()
    # a seed: any separated, allowed choice with distinct drones
    seed_guards: list[tuple[int, int]] = []
    used: list[int] = []
    for d in range(v):
        for j in rng.permutation(n):
            ok = allowed[j] and np.isfinite(arrival[d, j])
            if ok and all(np.linalg.norm(where[j] - where[t]) >= 15.0 for t in used):
                seed_guards.append((d, int(j)))
                used.append(int(j))
                break
        if len(seed_guards) == robots:
            break
    got = relocate(
        coverage,
        instances,
        offsets,
        arrival,
        robots,
        conflicts,
        current,
        allowed=allowed,
        seeds=[seed_guards],
        options=opts,
    )
    guards = list(zip(got.vehicles.tolist(), got.candidates.tolist(), strict=True))
    assert len(guards) == robots
    assert len(set(got.vehicles.tolist())) == robots
    assert len(set(got.candidates.tolist())) == robots
    assert allowed[got.candidates].all()
    assert conflicts.is_separated(got.candidates)
    assert np.isfinite(got.arrival_s).all()
    price = got.price
    assert got.score == pytest.approx(
        _score_of(coverage, instances, offsets, arrival, current, guards, opts, price)
    )
    if len(seed_guards) == robots:
        seeded = _score_of(coverage, instances, offsets, arrival, current, seed_guards, opts, price)
        assert got.score >= seeded - 1e-9
    kept = [(d, int(j)) for d, j in enumerate(current) if j >= 0 and allowed[j]][:robots]
    if len(kept) == robots:
        stay = _score_of(coverage, instances, offsets, arrival, current, kept, opts)
        assert price == pytest.approx(opts.move_cost * max(stay, 0.0))
        assert got.score >= stay - 1e-9


def test_the_search_finds_the_optimum_of_small_cases_often() -> None:
    """Against exhaustive search over every choice on tiny horizons: never above it (it is
    the optimum), equal to it in most cases and close on average (a local search, not an
    exact method: 29 of these 30 found)."""
    rng = np.random.default_rng(7)
    hits = 0
    trials = 30
    shares = []
    opts = RelocationOptions()
    for _ in range(trials):
        m, n, v, robots = 6, 7, 3, 2
        coverage = rng.random((m, n)) * (rng.random((m, n)) < 0.5)
        instances = np.array([[1, 1, 1, 1, 0, 0], [0, 0, 1, 1, 1, 1]], dtype=bool)
        offsets = np.array([0.0, 10.0])
        arrival = rng.random((v, n)) * 15.0
        current = np.array([0, 1, -1])
        arrival[0, 0] = arrival[1, 1] = 0.0
        case = (coverage, instances, offsets, arrival, current)
        # the price the search charges: a share of the current targets' value (topped up
        # with drone 2's best addition: found by the same exhaustive search, priceless)
        held = max(_score_of(*case, [(0, 0), (1, 1)], opts) if robots == 2 else 0.0, 0.0)
        price = opts.move_cost * held
        best = -np.inf
        for drones in itertools.combinations(range(v), robots):
            for cands in itertools.permutations(range(n), robots):
                guards = list(zip(drones, cands, strict=True))
                best = max(best, _score_of(*case, guards, opts, price))
        got = relocate(
            coverage,
            instances,
            offsets,
            arrival,
            robots,
            ConflictGraph.empty(n),
            current,
            options=opts,
        )
        assert got.score <= best + 1e-9
        hits += got.score >= best - 1e-9
        if best > 0:
            shares.append(got.score / best)
    assert hits >= 0.7 * trials
    assert np.mean(shares) >= 0.95, np.mean(shares)


def test_score_weights() -> None:
    """horizon_value: each instance's least plus half its low share, the horizon's mean and
    the settled formation (the last entry) weighed by settled_weight, plus the worst."""
    opts = RelocationOptions(worst_weight=2.0, low_weight=0.5, settled_weight=0.25)
    got = horizon_value(np.array([1.0, 0.5, 0.8]), np.array([2.0, 1.0, 1.0]), opts)
    # values 2.0, 1.0 (horizon), 1.3 (settled): 0.75 x 1.5 + 0.25 x 1.3 + 2 x 0.5
    assert got == pytest.approx(0.75 * 1.5 + 0.25 * 1.3 + 1.0)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"instances": np.zeros((2, 3), dtype=bool)}, "instances"),
        ({"offsets_s": np.array([0.0, -1.0])}, "offsets_s"),
        ({"arrival_s": np.full((2, 4), np.nan)}, "arrival_s"),
        ({"robots": 3}, "robots"),
        ({"current": np.array([0, 9])}, "current"),
        ({"coverage": np.full((3, 4), np.inf)}, "coverage"),
    ],
)
def test_bad_input_names_the_argument(change: dict[str, object], field: str) -> None:
    """Each inconsistent argument is refused with its name."""
    args: dict[str, object] = {
        "coverage": np.ones((3, 4)),
        "instances": np.ones((2, 3), dtype=bool),
        "offsets_s": np.array([0.0, 5.0]),
        "arrival_s": np.zeros((2, 4)),
        "robots": 2,
        "conflicts": ConflictGraph.empty(4),
        "current": np.array([0, 1]),
    }
    args.update(change)
    with pytest.raises(PlannerInputError) as info:
        relocate(**args)  # type: ignore[arg-type]
    assert info.value.field == field


@pytest.mark.parametrize("name", ["worst_weight", "low_weight", "low_share", "move_cost", "tol"])
def test_options_refuse_negative_weights(name: str) -> None:
    """Options: a negative weight or tolerance is refused, naming it."""
    bad: dict[str, Any] = {name: -1.0}  # one float field; mypy cannot tell which
    with pytest.raises(PlannerInputError) as info:
        RelocationOptions(**bad)
    assert info.value.field == name


def _random_search(seed: int) -> tuple[_Search, int]:
    """A search over a random horizon (the private class: its bounds and its pruned scoring
    are what makes a change cheap, and must not change which change wins)."""
    rng = np.random.default_rng(seed)
    m, n, v, k = 16, 40, 5, 4
    coverage = rng.random((m, n)) * (rng.random((m, n)) < 0.4)
    instances = np.zeros((k, m), dtype=bool)
    for i in range(k):
        instances[i, 2 * i : 2 * i + 9 + i % 2] = True  # sizes differ: padding is exercised
    arrival = rng.random((v, n)) * 20.0
    arrival[rng.random((v, n)) < 0.1] = INF
    current = np.array([3, 7, -1, 12, -1])
    for d, j in enumerate(current):
        if j >= 0:
            arrival[d, j] = 0.0
    search = _Search(
        coverage,
        instances,
        np.arange(k, dtype=np.float64) * 5.0,
        arrival,
        current,
        np.ones(n, dtype=bool),
        ConflictGraph.empty(n),
        RelocationOptions(),
    )
    return search, n


@pytest.mark.parametrize("seed", range(8))
def test_bounds_are_above_the_scores_and_best_first_finds_the_best(seed: int) -> None:
    """The cheap bound of every candidate's score is at least its exact score, and the
    best-first scoring's best is the best of scoring every candidate exactly."""
    search, n = _random_search(seed)
    rng = np.random.default_rng(100 + seed)
    guards = [(0, 3), (1, 7), (3, 12)]
    totals = search.totals(guards)
    bases = np.stack([totals - search.contribution(d, j) for d, j in guards])
    pairs = [
        (s, u, np.sort(rng.choice(n, size=25, replace=False)))
        for s in range(3)
        for u in (guards[s][0], 2, 4)
    ]
    bounds = search.bounds(bases, pairs)
    exact = [search.exact(bases, np.full(len(c), b), np.full(len(c), u), c) for b, u, c in pairs]
    for bound, value in zip(bounds, exact, strict=True):
        assert np.all(bound >= value)
    offsets = [0.01 * (search.current[u] != c) for _, u, c in pairs]
    scored = search.best_first(bases, pairs, offsets, -np.inf, 0.0)
    brute = max(float((e - o).max()) for e, o in zip(exact, offsets, strict=True))
    found = max(float(s.max()) for s in scored)
    assert found == pytest.approx(brute, abs=1e-12)
    # every candidate scored is scored exactly; every one left out is below the best
    for s, e, o, bound in zip(scored, exact, offsets, bounds, strict=True):
        done = np.isfinite(s)
        assert np.allclose(s[done], (e - o)[done], atol=1e-12)
        assert np.all((bound - o)[~done] < found)


@pytest.mark.parametrize("seed", range(4))
def test_choice_score_is_the_searchs_score_of_a_choice(seed: int) -> None:
    """choice_score gives relocate's own choice relocate's score, and any other choice the
    oracle's score at relocate's price."""
    rng = np.random.default_rng(50 + seed)
    m, n, v, robots = 10, 20, 4, 2
    coverage = rng.random((m, n)) * (rng.random((m, n)) < 0.4)
    instances = np.zeros((3, m), dtype=bool)
    for i in range(3):
        instances[i, 2 * i : 2 * i + 6] = True
    offsets = np.array([0.0, 5.0, 10.0])
    arrival = rng.random((v, n)) * 15.0
    current = np.array([1, 4, -1, -1])
    arrival[0, 1] = arrival[1, 4] = 0.0
    args = (coverage, instances, offsets, arrival, robots, ConflictGraph.empty(n), current)
    got = relocate(*args)
    chosen = list(zip(got.vehicles.tolist(), got.candidates.tolist(), strict=True))
    assert choice_score(*args, chosen) == pytest.approx(got.score)
    other = [(2, 7), (3, 9)]
    oracle = _score_of(
        coverage, instances, offsets, arrival, current, other, RelocationOptions(), got.price
    )
    assert choice_score(*args, other) == pytest.approx(oracle)
