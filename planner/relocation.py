r"""Which drones to move, and where, so the parade is covered *while* they fly.

A plan made for the parade a little later (:mod:`service.anticipation`) still has to be flown
to: a drone that leaves its spot stops covering what it saw there, and sees less on its way.
Choosing the max-min selection of the whole horizon and then assigning drones to it moves
every guard at every re-plan (the selection is not unique, and a fresh one lies anywhere).
This module chooses the drones' new targets instead, counting each guard's coverage from the
moment its drone is there.

The model
---------
The horizon is ``K`` instances of the parade at offsets :math:`\tau_k \ge 0` seconds from now
(:math:`\tau_0 = 0`: the parade as it is). Their points are rows of one coverage matrix
:math:`A` (``(m, n)``, route points x candidates: the union of the instances, discretized once)
and instance :math:`k` is the row subset :math:`I_k`. Drone :math:`v` takes :math:`t_{vj}`
seconds to reach candidate :math:`j` from where it is (0 when it is there; the caller's flight
times, at its speed). A choice gives ``S`` guards, each a (drone, candidate) pair; a guard
counts in instance :math:`k` fully once its drone has arrived, and before that, for a drone
leaving its station (its current candidate :math:`h_v`, arrival 0), for what both ends of its
move see:

.. math::

    c_k(p) = \sum_{(v, j)} \begin{cases} A_{pj} & t_{vj} \le \tau_k \\
    \min(A_{p h_v}, A_{pj}) & \text{else, } v \text{ on station} \\
    0 & \text{else} \end{cases}, \qquad
    \mu_k = \min_{p \in I_k} c_k(p).

(Measured on the simulated fleet, a moving drone adds half a stationary one's coverage in the
report's city and 88 % in Munich -- a transit layer sees over the roofs -- so counting a
transit as blind kept stale formations too long.) The choice's score is
:math:`(1 - \sigma) \frac1K \sum_k v_k + \sigma v_\infty + w\,\min_k \mu_k - \epsilon \cdot
\text{moves}`, :math:`v_k = \mu_k + \beta \lambda_k`, with :math:`v_\infty` the **settled**
formation's value (the last instance with every guard there: the horizon ends, the formation
stays -- without it a move whose flight takes most of the horizon never pays, and the
formations decayed over a whole parade to half of what the planner could reach, realized /
best 0.35 in Munich against the union's 0.40): the horizon's time-averaged least coverage
(what the parade gets; weighing the near instances
more, :math:`e^{-\tau/20\,\mathrm{s}}`, did no better: 0.72 against 0.77 of best in the
report's city, 0.54 against 0.65 in Munich, single runs), with :math:`\lambda_k` the mean of
instance :math:`k`'s lowest coverages -- as many as ``q`` of the smallest instance's points,
two at least (a least coverage alone is flat wherever two points are at it, so a search that
changes one guard at a time would stall there: :math:`\lambda_k` rewards the change that
lifts one of them), the worst instance (an uncovered moment is what an operator sees), and a
price per drone whose target changes: ``move_cost`` times the value (the score without
prices) of the drones' current targets, so it scales with the city's coverage levels -- what
a move costs beyond its flight time (turns, command round trips, a climb to a transit layer)
and the model's own error; it keeps a drone where it is for a marginal gain, and costs
nothing when the current targets see nothing. A drone that keeps its target keeps its arrival
time, so the parade is never "paid" twice for the same flight.

The search
----------
Local search over single-guard changes from each seed (the drones' current targets, a greedy
choice -- the best addition to the guards before, ``robots`` times -- and the caller's fresh
selections -- e.g. the max-min selection of the horizon assigned by flight
time): a guard goes to another candidate, flown by its drone or by an idle one, when that
raises the score by more than ``tol``; best change first, at most ``max_changes`` per seed.
The candidate of a change must be allowed, unused, and ``conflicts``-free with every other
guard, so the result keeps the separation of the solver's selections. The best seed's result
wins (ties: the first seed). Deterministic.

Each change is scored best bound first. Every (slot, drone, candidate) of a change gets a
cheap upper bound of its score, all in one array: each instance scored on the ``low_count``
points its base (the other guards' coverage) sees least -- the least and the lowest share of
all the points are never above those of a subset, and no partition is needed when the subset
is the lowest share's size. Then candidates are scored exactly (every instance's points,
``(K, C, M)``, a minimum and a partition) in order of their bounds, a chunk at a time, until
no bound is left above the best score found: the same choice as scoring every candidate (the
tests check it against exhaustive scoring), for ~5 % of the exact scores (a greedy seed's
additions, from an empty formation whose bounds are loose: ~20 %). About 25 ms of CPU a plan
for 12 drones over the report's pool of ~165 candidates and 12 instances from the drones'
current targets and one fresh seed, ~60 ms with the greedy seed too (2.9x less than scoring
every candidate of every change).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.separation import ConflictGraph

__all__ = ["Relocation", "RelocationOptions", "choice_score", "horizon_value", "relocate"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Added to every bound of a candidate's score: above the rounding of sums taken in another
#: order (scores are ~10; a double's rounding there is ~1e-15).
BOUND_MARGIN = 1e-9
#: Candidates scored exactly at a time, best bound first.
EXACT_CHUNK = 32


@dataclass(frozen=True)
class RelocationOptions:
    r"""The score's weights and the search's limits (module docstring).

    Attributes
    ----------
    worst_weight
        ``w``: weight of the worst instance's least coverage beside the time average.
    low_weight, low_share
        ``beta`` and ``q``: each instance's value is its least coverage plus ``beta`` times
        the mean of its lowest ``q`` share of points.
    move_cost
        ``epsilon``: the price of a drone whose target changes, as a share of the current
        targets' value.
    settled_weight
        ``sigma``: the settled formation's share of the time average.
    max_changes
        Single-guard changes tried per seed, at most.
    tol
        A change must raise the score by more than this.
    greedy_seed
        Whether the search also starts from the greedy choice (module docstring).
    """

    worst_weight: float = 1.0
    low_weight: float = 0.5
    low_share: float = 0.2
    move_cost: float = 0.02
    settled_weight: float = 0.5
    max_changes: int = 24
    tol: float = 1e-9
    greedy_seed: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.low_share <= 1:
            raise PlannerInputError("low_share", f"must be in (0, 1], got {self.low_share}")
        if not 0 <= self.settled_weight <= 1:
            raise PlannerInputError(
                "settled_weight", f"must be in [0, 1], got {self.settled_weight}"
            )
        for name in ("worst_weight", "low_weight", "move_cost", "tol"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value >= 0):
                raise PlannerInputError(name, f"must be finite and >= 0, got {value}")
        if self.max_changes < 0:
            raise PlannerInputError("max_changes", f"must be >= 0, got {self.max_changes}")


@dataclass(frozen=True)
class Relocation:
    r"""Result of :func:`relocate`.

    Attributes
    ----------
    vehicles
        ``(S,)`` drone index of each guard, ascending.
    candidates
        ``(S,)`` candidate of each guard.
    arrival_s
        ``(S,)`` each guard's arrival, seconds from now (0: there already).
    instance_min
        ``(K,)`` :math:`\mu_k`, arrivals counted.
    score
        The module docstring's score (prices included).
    moved
        Guards whose drone's target changed (a drone that had none counts as moved).
    price
        What each of them cost in the score (``move_cost`` times the current targets' value).
    """

    vehicles: IntArray
    candidates: IntArray
    arrival_s: FloatArray
    instance_min: FloatArray
    score: float
    moved: int
    price: float


def _check(
    coverage: FloatArray,
    instances: BoolArray,
    offsets_s: FloatArray,
    arrival_s: FloatArray,
    robots: int,
    current: IntArray,
    allowed: BoolArray,
    conflicts: ConflictGraph,
) -> None:
    m, n = coverage.shape
    if instances.ndim != 2 or instances.shape[1] != m or len(instances) == 0:
        raise PlannerInputError(
            "instances", f"must be (K >= 1, {m}) booleans, got {instances.shape}"
        )
    if not instances.any(axis=1).all():
        raise PlannerInputError("instances", "every instance needs at least one point")
    if offsets_s.shape != (len(instances),) or not np.isfinite(offsets_s).all():
        raise PlannerInputError("offsets_s", f"must be ({len(instances)},) finite seconds")
    if np.any(offsets_s < 0):
        raise PlannerInputError("offsets_s", "must be >= 0")
    if arrival_s.ndim != 2 or arrival_s.shape[1] != n:
        raise PlannerInputError("arrival_s", f"must be (V, {n}), got {arrival_s.shape}")
    if np.any(np.isnan(arrival_s)) or np.any(arrival_s < 0):
        raise PlannerInputError("arrival_s", "must be >= 0 (inf: unreachable)")
    v = len(arrival_s)
    if not 0 <= robots <= v:
        raise PlannerInputError("robots", f"must be in [0, {v}] (the drones), got {robots}")
    if current.shape != (v,) or np.any(current < -1) or np.any(current >= n):
        raise PlannerInputError("current", f"must be ({v},) candidates or -1")
    if allowed.shape != (n,):
        raise PlannerInputError("allowed", f"must be ({n},) booleans")
    if conflicts.n != n:
        raise PlannerInputError("conflicts", f"must be over {n} candidates, got {conflicts.n}")


def horizon_value(
    instance_min: FloatArray,
    instance_low: FloatArray,
    options: RelocationOptions,
) -> float:
    """The score without prices of a choice whose instances' least coverages are
    ``instance_min`` ``(K + 1,)`` and their lowest shares' means ``instance_low``
    ``(K + 1,)``, the last of each the settled formation's (module docstring)."""
    mu = np.asarray(instance_min, dtype=np.float64)
    low = np.asarray(instance_low, dtype=np.float64)
    o = options
    each = mu + o.low_weight * low
    settled = o.settled_weight * each[-1] + (1.0 - o.settled_weight) * each[:-1].mean()
    return float(settled + o.worst_weight * mu.min())


class _Search:
    """The coverage of a choice per instance, and the score of every single-guard change.

    The instances' points are one ``(K, n, M)`` block (``M`` the largest instance, shorter
    ones padded; points last, so the lowest share is a partition of contiguous rows):
    coverages of padding points are ``+inf``, so no minimum or lowest share sees them, and
    every instance is scored in one array operation.
    """

    def __init__(
        self,
        coverage: FloatArray,
        instances: BoolArray,
        offsets_s: FloatArray,
        arrival_s: FloatArray,
        current: IntArray,
        allowed: BoolArray,
        conflicts: ConflictGraph,
        options: RelocationOptions,
    ) -> None:
        # the settled formation: the last instance with every guard there
        instances = np.vstack([instances, instances[-1:]])
        offsets_s = np.append(offsets_s, np.inf)
        self.horizon = len(instances) - 1
        sizes = instances.sum(axis=1)
        k_count, m_max = len(instances), int(sizes.max())
        self.block = np.zeros((k_count, coverage.shape[1], m_max))
        self.pad = np.ones((k_count, m_max), dtype=bool)
        for k, mask in enumerate(instances):
            rows = np.flatnonzero(mask)
            self.block[k, :, : len(rows)] = coverage[rows].T
            self.pad[k, : len(rows)] = False
        # one count for every instance (they differ by a point or two; one partition then
        # serves them all), at least two: the least alone is what the lowest share must see
        # past
        smallest = int(sizes.min())
        self.low_count = min(smallest, max(2, math.ceil(options.low_share * smallest)))
        self.arrival = arrival_s
        # (V, K, n): drone v at candidate j is counted in instance k
        self.on_time = (arrival_s[:, None, :] <= offsets_s[None, :, None] + 1e-9) & np.isfinite(
            arrival_s
        )[:, None, :]
        self.current = current
        self.on_station = (current >= 0) & (
            arrival_s[np.arange(len(current)), np.maximum(current, 0)] <= 1e-9
        )
        self.allowed = allowed
        self.conflicts = conflicts
        self.options = options
        self.price = 0.0  # per move, set once the current targets' value is known
        # (V, K, M, n): each drone's contribution at every candidate, the same for every
        # change the search scores, so built once (12 drones over Munich's ~170-candidate
        # pool and 12 instances: ~10 MB); candidates last, so the bounds' gather of a few
        # points takes whole rows
        self.drones = np.ascontiguousarray(
            np.stack([self.contribution(v, slice(None)) for v in range(len(arrival_s))])
            .reshape(len(arrival_s), *self.block.shape)
            .transpose(0, 1, 3, 2)
        )

    def contribution(self, drone: int, cand: int | slice) -> FloatArray:
        """What ``drone`` flying to ``cand`` adds to each instance's points: the
        candidate's coverage once there, the lesser of its two ends' in transit from its
        station, nothing in transit from elsewhere; ``(K, M)`` or ``(K, len(cand), M)``."""
        there = self.block[:, cand]
        on_time = self.on_time[drone, :, cand]  # (K,) or (K, n)
        if self.on_station[drone]:
            held = self.block[:, self.current[drone]]
            transit = np.minimum(there, held if there.ndim == 2 else held[:, None, :])
        else:
            transit = np.zeros_like(there)
        return np.asarray(np.where(on_time[..., None], there, transit), dtype=np.float64)

    def totals(self, guards: Sequence[tuple[int, int]]) -> FloatArray:
        """``(K, M)`` the coverage of each instance's points (padding ``+inf``)."""
        out = np.where(self.pad, np.inf, 0.0)
        for v, j in guards:
            out += self.contribution(v, j)
        return out

    def moved(self, guards: Sequence[tuple[int, int]]) -> int:
        return sum(int(self.current[v] != j) for v, j in guards)

    def _values(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """For coverages ``x`` ``(K, M)`` or ``(K, n, M)``: the score without prices (scalar
        or ``(n,)``) and the instances' minima (``(K,)`` or ``(K, n)``)."""
        mu = x.min(axis=-1)
        c = self.low_count
        part = np.partition(x, c - 1, axis=-1)[..., :c] if c < x.shape[-1] else x
        return self._combine(mu, part.mean(axis=-1)), np.asarray(mu, dtype=np.float64)

    def _combine(self, mu: FloatArray, low: FloatArray) -> FloatArray:
        """The score without prices from the instances' least coverages ``mu`` and lowest
        shares' means ``low`` (both ``(K,)`` or ``(K, n)``)."""
        o = self.options
        each = mu + o.low_weight * low
        w = o.settled_weight
        value = w * each[-1] + (1.0 - w) * each[:-1].mean(axis=0) + o.worst_weight * mu.min(axis=0)
        return np.asarray(value, dtype=np.float64)

    def value(self, guards: Sequence[tuple[int, int]]) -> tuple[float, FloatArray]:
        """The score without prices, and the instances' least coverages ``(K,)``."""
        value, mu = self._values(self.totals(guards))
        return float(value), mu

    def score(self, guards: Sequence[tuple[int, int]]) -> tuple[float, FloatArray]:
        value, mu = self.value(guards)
        return value - self.price * self.moved(guards), mu

    def exact(self, bases: FloatArray, b: IntArray, u: IntArray, j: IntArray) -> FloatArray:
        """``(C,)`` the score without prices of drone ``u[i]`` added at candidate ``j[i]`` to
        the coverages ``bases[b[i]]`` (``bases`` ``(B, K, M)``), all in one array."""
        x = bases[b] + self.drones[u, :, :, j]  # (C, K, M)
        return self._values(x.transpose(1, 0, 2))[0]

    def bounds(
        self, bases: FloatArray, pairs: Sequence[tuple[int, int, IntArray]]
    ) -> list[FloatArray]:
        """For each ``(b, drone, cols)`` of ``pairs``: upper bounds ``(len(cols),)`` of the
        score without prices with ``drone`` added at each candidate of ``cols`` to the
        coverages ``bases[b]``, far cheaper than the scores: each instance scored on its
        base's ``low_count`` least points only. A candidate lifts those points, maybe above
        others, but the least and the lowest share of all the points are never above those
        of a subset (the ``i``-th least of a set is at most the ``i``-th least of a part of
        it), and the score grows with both; so a bound is the score when the candidate's
        lift leaves those points the least, above it otherwise. No partition: the subset *is*
        the lowest share. All pairs in one array."""
        c = self.low_count
        count, k_count, m_max = bases.shape
        if c < m_max:
            least = np.argpartition(bases, c - 1, axis=-1)[..., :c]  # (B, K, c)
        else:
            least = np.broadcast_to(np.arange(m_max), (count, k_count, m_max))
        bs = np.array([p[0] for p in pairs], dtype=np.int64)[:, None, None]
        us = np.array([p[1] for p in pairs], dtype=np.int64)[:, None, None]
        ks = np.arange(k_count)[None, :, None]
        idx = least[bs[:, 0, 0]]  # (P, K, c)
        x = bases[bs, ks, idx][..., None] + self.drones[us, ks, idx, :]  # (P, K, c, n)
        mu, low = x.min(axis=2), x.mean(axis=2)  # (P, K, n)
        # a margin above the rounding of a sum taken in another order
        value = self._combine(mu.transpose(1, 0, 2), low.transpose(1, 0, 2)) + BOUND_MARGIN
        return [value[i, cols] for i, (_, _, cols) in enumerate(pairs)]

    def best_first(
        self,
        bases: FloatArray,
        pairs: Sequence[tuple[int, int, IntArray]],
        offsets: Sequence[FloatArray],
        floor: float,
        keep: float,
    ) -> list[FloatArray]:
        """For each ``(b, drone, cols)`` of ``pairs``: its candidates' scores without prices
        (``drone`` added at each of ``cols`` to ``bases[b]``) minus ``offsets`` (the moves'
        prices, say), exact for every candidate that could be the best above ``floor`` --
        ``-inf`` for the others, whose bound (:meth:`bounds`) is below ``floor`` or below the
        best exact one found less ``keep`` (so candidates within ``keep`` of the best are all
        scored, for the caller's own tie rule). Candidates are scored in order of their
        bounds, :data:`EXACT_CHUNK` at a time, until no bound is left above the best found:
        the same choice as scoring every candidate, for a few dozen exact scores instead of
        the thousand or so a change has."""
        if not pairs:
            return []
        sizes = [len(cols) for _, _, cols in pairs]
        owner = np.repeat(np.arange(len(pairs)), sizes)
        bs = np.array([p[0] for p in pairs], dtype=np.int64)[owner]
        us = np.array([p[1] for p in pairs], dtype=np.int64)[owner]
        js = np.concatenate([cols for _, _, cols in pairs])
        off = np.concatenate(offsets)
        flat = np.concatenate(self.bounds(bases, pairs)) - off
        out = np.full(len(flat), -np.inf)
        order = np.argsort(-flat, kind="stable")
        threshold = floor
        for at in range(0, len(order), EXACT_CHUNK):
            chunk = order[at : at + EXACT_CHUNK]
            chunk = chunk[flat[chunk] >= threshold]
            if chunk.size == 0:
                break  # the bounds are sorted: none after these reaches the threshold
            out[chunk] = self.exact(bases, bs[chunk], us[chunk], js[chunk]) - off[chunk]
            threshold = max(threshold, float(out[chunk].max()) - keep)
        return np.split(out, np.cumsum(sizes)[:-1])

    def free(self, guards: Sequence[tuple[int, int]], skip: int) -> BoolArray:
        """Candidates a guard other than ``guards[skip]`` leaves open (allowed, unused,
        separated from every other guard)."""
        ok = self.allowed.copy()
        for s, (_, j) in enumerate(guards):
            if s == skip:
                continue
            ok[j] = False
            ok[self.conflicts.neighbours(j)] = False
        return ok

    def best_change(
        self, guards: list[tuple[int, int]], idle: Sequence[int], score: float
    ) -> tuple[float, int, int, int] | None:
        """The best (score, guard slot, drone, candidate) change, or None if none helps."""
        totals = self.totals(guards)
        moved = self.moved(guards)
        best: tuple[float, int, int, int] | None = None
        o = self.options
        if not guards:
            return None
        # every slot's base (the others' coverage), scored in one batch
        bases = np.stack([totals - self.contribution(v, j) for v, j in guards])
        pairs: list[tuple[int, int, IntArray]] = []
        for s, (v, j) in enumerate(guards):
            ok = self.free(guards, s)
            for u in (v, *idle):
                usable = ok & np.isfinite(self.arrival[u])
                if u == v:
                    usable[j] = False  # not a change
                cols = np.flatnonzero(usable)
                if cols.size:  # only the usable columns are scored: no other can be chosen
                    pairs.append((s, u, cols))
        # the moves' prices of each changed choice: this slot's drone u at each candidate
        prices = []
        for s, u, cols in pairs:
            v, j = guards[s]
            was = int(self.current[v] != j)
            moves = moved - was + (self.current[u] != cols).astype(np.int64)
            prices.append(self.price * moves)
        scored = self.best_first(bases, pairs, prices, score + o.tol, 2.0 * o.tol)
        # in the old order (slot, then its drone before the idle ones): the first best wins
        for (s, u, cols), cand in zip(pairs, scored, strict=True):
            i = int(np.argmax(cand))
            if cand[i] > score + o.tol and (best is None or cand[i] > best[0] + o.tol):
                best = (float(cand[i]), s, u, int(cols[i]))
        return best


def relocate(
    coverage: npt.ArrayLike,
    instances: npt.ArrayLike,
    offsets_s: npt.ArrayLike,
    arrival_s: npt.ArrayLike,
    robots: int,
    conflicts: ConflictGraph,
    current: npt.ArrayLike,
    *,
    allowed: npt.ArrayLike | None = None,
    seeds: Sequence[Sequence[tuple[int, int]]] = (),
    options: RelocationOptions | None = None,
) -> Relocation:
    """Choose ``robots`` guards (drone, candidate) for the horizon (module docstring).

    Parameters
    ----------
    coverage
        ``(m, n)`` coverage of the horizon's points by the candidates.
    instances
        ``(K, m)`` booleans: the points of each instance.
    offsets_s
        ``(K,)`` each instance's time, seconds from now.
    arrival_s
        ``(V, n)`` each drone's flight time to each candidate, seconds (``inf``: it cannot).
    robots
        Guards to choose, ``0 <= robots <= V``.
    conflicts
        Candidates too close to be guards together.
    current
        ``(V,)`` the candidate each drone holds or flies to, ``-1`` for none.
    allowed
        ``(n,)`` candidates a guard may take (default all).
    seeds
        Further starting choices, each ``robots`` (drone, candidate) pairs; drones and
        candidates distinct, candidates separated.

    Raises
    ------
    PlannerInputError
        Inconsistent shapes or values, naming the argument.
    """
    opts = options or RelocationOptions()
    search, arr, inst = _search_of(
        coverage, instances, offsets_s, arrival_s, robots, conflicts, current, allowed, opts
    )
    held = _current_seed(search, robots)
    search.price = opts.move_cost * max(search.value(held)[0], 0.0)
    greedy = _greedy_seed(search, robots) if opts.greedy_seed else None
    starts = [held, greedy, *(_valid_seed(search, s, robots) for s in seeds)]
    best: tuple[float, list[tuple[int, int]]] | None = None
    for guards in starts:
        if guards is None:
            continue
        score = _improve(search, guards, len(arr), opts.max_changes)
        if best is None or score > best[0] + opts.tol:
            best = (score, guards)
    assert best is not None  # the current seed always exists
    guards = sorted(best[1])
    score, mu = search.score(guards)
    vehicles = np.array([v for v, _ in guards], dtype=np.int64)
    cands = np.array([j for _, j in guards], dtype=np.int64)
    return Relocation(
        vehicles=vehicles,
        candidates=cands,
        arrival_s=arr[vehicles, cands] if len(guards) else np.zeros(0),
        instance_min=mu[: search.horizon] if len(guards) else np.zeros(len(inst)),
        score=score,
        moved=search.moved(guards),
        price=search.price,
    )


def _search_of(
    coverage: npt.ArrayLike,
    instances: npt.ArrayLike,
    offsets_s: npt.ArrayLike,
    arrival_s: npt.ArrayLike,
    robots: int,
    conflicts: ConflictGraph,
    current: npt.ArrayLike,
    allowed: npt.ArrayLike | None,
    options: RelocationOptions | None,
) -> tuple[_Search, FloatArray, npt.NDArray[np.bool_]]:
    """The checked inputs of :func:`relocate` and :func:`choice_score` as a search, with the
    arrival times ``(V, n)`` and instances ``(K, m)`` as arrays."""
    a = np.asarray(coverage, dtype=np.float64)
    if a.ndim != 2 or not np.isfinite(a).all():
        raise PlannerInputError("coverage", "must be a finite (m, n) array")
    inst = np.asarray(instances, dtype=bool)
    off = np.asarray(offsets_s, dtype=np.float64)
    arr = np.asarray(arrival_s, dtype=np.float64)
    cur = np.asarray(current, dtype=np.int64)
    ok = np.ones(a.shape[1], dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool)
    opts = options or RelocationOptions()
    _check(a, inst, off, arr, robots, cur, ok, conflicts)
    return _Search(a, inst, off, arr, cur, ok, conflicts, opts), arr, inst


def choice_score(
    coverage: npt.ArrayLike,
    instances: npt.ArrayLike,
    offsets_s: npt.ArrayLike,
    arrival_s: npt.ArrayLike,
    robots: int,
    conflicts: ConflictGraph,
    current: npt.ArrayLike,
    guards: Sequence[tuple[int, int]],
    *,
    allowed: npt.ArrayLike | None = None,
    options: RelocationOptions | None = None,
) -> float:
    """The score :func:`relocate` (same arguments) gives the choice ``guards`` ((drone,
    candidate) pairs), its price per move included: to compare choices made otherwise (with
    other options, or over fewer instances) on the same horizon."""
    opts = options or RelocationOptions()
    search, _, _ = _search_of(
        coverage, instances, offsets_s, arrival_s, robots, conflicts, current, allowed, opts
    )
    search.price = opts.move_cost * max(search.value(_current_seed(search, robots))[0], 0.0)
    return search.score([(int(v), int(j)) for v, j in guards])[0]


def _improve(search: _Search, guards: list[tuple[int, int]], drones: int, budget: int) -> float:
    """Apply the best single-guard change while one helps (in place); the final score."""
    score, _ = search.score(guards)
    for _ in range(budget):
        used = {v for v, _ in guards}
        idle = [v for v in range(drones) if v not in used]
        change = search.best_change(guards, idle, score)
        if change is None:
            break
        score, slot, drone, cand = change
        guards[slot] = (drone, cand)
    return score


def _current_seed(search: _Search, robots: int) -> list[tuple[int, int]]:
    """The drones' current targets that are still allowed and separated (first drones
    first), topped up to ``robots`` by the best single additions."""
    guards: list[tuple[int, int]] = []
    taken = np.zeros(len(search.allowed), dtype=bool)
    for v, j in enumerate(search.current):
        if len(guards) == robots:
            break
        if j < 0 or not search.allowed[j] or taken[j]:
            continue
        if not np.isfinite(search.arrival[v, j]):
            continue
        guards.append((v, int(j)))
        taken[j] = True
        taken[search.conflicts.neighbours(int(j))] = True
    while len(guards) < robots:
        added = _best_addition(search, guards)
        if added is None:
            break
        guards.append(added)
    return guards


def _greedy_seed(search: _Search, robots: int) -> list[tuple[int, int]] | None:
    """``robots`` guards added one at a time, each the best addition to those before (the
    drones' current targets ignored, but not their arrivals): a start away from them."""
    guards: list[tuple[int, int]] = []
    while len(guards) < robots:
        added = _best_addition(search, guards)
        if added is None:
            return None
        guards.append(added)
    return guards


def _best_addition(search: _Search, guards: list[tuple[int, int]]) -> tuple[int, int] | None:
    """The (idle drone, free candidate) that raises the score most when added."""
    ok = search.free(guards, -1)
    used = {v for v, _ in guards}
    totals = search.totals(guards)
    best: tuple[float, int, int] | None = None
    pairs = [
        (0, u, np.flatnonzero(ok & np.isfinite(search.arrival[u])))
        for u in range(len(search.arrival))
        if u not in used
    ]
    pairs = [p for p in pairs if p[2].size]
    if not pairs:
        return None
    # among equals, the nearest (a spare reaches it first)
    nearest = [1e-9 * search.arrival[u, cols] for _, u, cols in pairs]
    scored = search.best_first(totals[None], pairs, nearest, -np.inf, 0.0)
    for (_, u, cols), cand in zip(pairs, scored, strict=True):
        i = int(np.argmax(cand))
        if np.isfinite(cand[i]) and (best is None or cand[i] > best[0]):
            best = (float(cand[i]), u, int(cols[i]))
    return None if best is None else (best[1], best[2])


def _valid_seed(
    search: _Search, seed: Sequence[tuple[int, int]], robots: int
) -> list[tuple[int, int]] | None:
    """``seed`` as a list when it is a feasible choice of ``robots`` guards, else None."""
    guards = [(int(v), int(j)) for v, j in seed]
    if len(guards) != robots:
        return None
    vs = [v for v, _ in guards]
    js = np.array([j for _, j in guards], dtype=np.int64)
    if len(set(vs)) != len(vs) or len(set(js.tolist())) != len(js):
        return None
    if any(not 0 <= v < len(search.arrival) for v in vs):
        return None
    if js.size and (
        js.min() < 0 or js.max() >= len(search.allowed) or not search.allowed[js].all()
    ):
        return None
    if not search.conflicts.is_separated(js):
        return None
    return guards
