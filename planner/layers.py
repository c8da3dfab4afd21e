r"""Transit layers for one formation change: who flies level, who climbs, and how high.

When a plan moves the drones, each one either **hops** -- flies its path at the guard
altitude -- or **transits**: climbs at its position to a layer, flies its path there and
descends at its guard. Two drones on layers at least one separation apart never meet on their
legs, so the question is only the vertical moves: a drone climbing or descending crosses every
lower layer at that spot. This module chooses, for one formation change, the hops and a layer
per transiting drone so that, as far as the geometry allows,

* a hop passes at least ``separation_m`` from every other drone's start and end (where it
  holds, climbs or descends at the guard altitude) and from every other hop;
* a drone whose horizontal track passes within ``separation_m`` of another's climb or descent
  point flies on a *higher* layer (then the columns stay below its leg) -- unless the other
  descends from a layer it was flying on already: climbing above a drone that is high up
  would cross every layer below it, so the track may pass under it and the two take turns
  at its descent;
* two drones one of whose tracks passes within ``separation_m`` of the other's start or end
  fly on different layers (on one layer, one would block the other where it holds or turns
  vertical); two tracks that merely cross may share a layer -- the drones take turns at the
  crossing (the caller's airspace check), which costs far less time than the climb and
  descent of one more layer;
* layers are as low as possible: short climbs, and most drones of a parade step on the first;
* a drone in the air on a layer keeps it; one that must leave it takes the nearest that fits
  (it must leave it when another drone's layer is taken by it, or when its track passes
  where a drone climbs from below for which no layer is left under it: then it moves above
  that one rather than the climber rising through its layer beside its leg);
* a drone may be given a highest layer (a relief's flight, timed for that many layers):
  where nothing fits under it, it takes the highest layer under it that no entangled drone
  has, and the airspace check orders the two in time -- a wait at a crossing costs seconds,
  the climb to and descent from the top layer a minute of battery the schedule never counted.

Rule (deterministic): hops are accepted shortest first. The transiting drones are placed one
at a time from the bottom, Kahn's order on "must be above" (ties by index); a cycle (two drones
each passing the other's column) is broken at the drone with the fewest unplaced drones below
it, and counted in :attr:`LayerPlan.broken`. Each drone then takes the lowest layer above every
placed drone it must be above and different from every placed drone it is entangled with
(the nearest such layer for a drone leaving its own); past ``layers`` it shares the top one.
The caller still checks the airspace before each move (what this plans is the *nominal*
geometry; timing decides the rest).

Tracks are ENU metres: the drone's position now, then its path waypoints, its guard last.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely

from planner.errors import PlannerInputError

__all__ = ["LayerPlan", "plan_layers"]


@dataclass(frozen=True)
class LayerPlan:
    """Result of :func:`plan_layers`.

    Attributes
    ----------
    hop
        Per drone: it flies level at the guard altitude (its path, or no move at all).
    layer
        Per drone: its layer, 1 = the lowest (one separation above the guard altitude). A hop
        gets a layer too, above every transit layer, for when its hop turns out not clear.
    broken
        "Must be above" constraints the order could not honour (cycles).
    """

    hop: tuple[bool, ...]
    layer: tuple[int, ...]
    broken: int


def _track_geometries(
    tracks: Sequence[npt.NDArray[np.float64]],
) -> tuple[npt.NDArray[np.object_], npt.NDArray[np.object_], npt.NDArray[np.object_]]:
    lines = []
    starts = []
    ends = []
    for i, track in enumerate(tracks):
        t = np.asarray(track, dtype=float)
        if t.ndim != 2 or t.shape[1] != 2 or len(t) < 1:
            raise PlannerInputError(f"tracks[{i}]", f"must be a (k >= 1, 2) array, got {t.shape}")
        if not np.isfinite(t).all():
            raise PlannerInputError(f"tracks[{i}]", "has a non-finite coordinate")
        lines.append(shapely.LineString(t) if len(t) > 1 else shapely.Point(t[0]))
        starts.append(shapely.Point(t[0]))
        ends.append(shapely.Point(t[-1]))
    return (
        np.array(lines, dtype=object),
        np.array(starts, dtype=object),
        np.array(ends, dtype=object),
    )


def _touching_if_undefined(distances: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """GEOS answers NaN or inf when tiny coordinates underflow (a leg 1e-238 m long): count
    that as touching, the safe side."""
    return np.where(np.isfinite(distances), distances, 0.0)


def plan_layers(
    tracks: Sequence[npt.NDArray[np.float64]],
    level: Sequence[bool],
    separation_m: float,
    layers: int,
    pinned: Sequence[int | None] | None = None,
    highest: Sequence[int | None] | None = None,
) -> LayerPlan:
    """Hops and transit layers for one formation change (module docstring).

    Parameters
    ----------
    tracks
        Per drone, a ``(k, 2)`` array: its position now, then its path, its guard last
        (``k = 1``: it is at its guard already).
    level
        Per drone: it holds at the guard altitude now (only such a drone can hop; one on the
        ground or on a layer transits).
    separation_m
        The minimum separation (> 0).
    layers
        How many layers fit under the ceiling (>= 1).
    pinned
        Per drone, the layer it is flying on now (``None``: not on a layer). A pinned drone
        keeps its layer -- a vertical move mid-air would cross the legs of the others -- and
        the others are placed around it: below it where its track passes their column. Of
        two pinned drones on one layer whose tracks are entangled (one passes the other's
        start or end), the later one is placed anew, on the nearest layer that fits.
    highest
        Per drone, the highest layer it may be placed on (``None``: any); a drone pinned
        above it keeps its pin. Module docstring.
    """
    if len(level) != len(tracks):
        raise PlannerInputError("level", f"has {len(level)} entries for {len(tracks)} tracks")
    if not (np.isfinite(separation_m) and separation_m > 0):
        raise PlannerInputError("separation_m", f"must be > 0, got {separation_m}")
    if layers < 1:
        raise PlannerInputError("layers", f"must be >= 1, got {layers}")
    n = len(tracks)
    pins = list(pinned) if pinned is not None else [None] * n
    if len(pins) != n:
        raise PlannerInputError("pinned", f"has {len(pins)} entries for {n} tracks")
    for i, pin in enumerate(pins):
        if pin is not None and not 1 <= pin <= layers:
            raise PlannerInputError(f"pinned[{i}]", f"must be a layer in [1, {layers}], got {pin}")
    caps = list(highest) if highest is not None else [None] * n
    if len(caps) != n:
        raise PlannerInputError("highest", f"has {len(caps)} entries for {n} tracks")
    for i, cap in enumerate(caps):
        if cap is not None and cap < 1:
            raise PlannerInputError(f"highest[{i}]", f"must be a layer >= 1, got {cap}")
    tops = tuple(min(c, layers) if c is not None else layers for c in caps)
    if n == 0:
        return LayerPlan((), (), 0)
    lines, starts, ends = _track_geometries(tracks)
    # (n, n): distance from drone i's track to drone j's start / end / track
    with np.errstate(invalid="ignore", divide="ignore"):
        to_start = _touching_if_undefined(shapely.distance(lines[:, None], starts[None, :]))
        to_end = _touching_if_undefined(shapely.distance(lines[:, None], ends[None, :]))
        between = _touching_if_undefined(shapely.distance(lines[:, None], lines[None, :]))
    near_track = between < separation_m
    np.fill_diagonal(near_track, False)
    # one track passes the other's start or end: on one layer they would block each other
    # where one of them holds; two tracks that only cross take turns at the crossing
    entangled = (to_start < separation_m) | (to_end < separation_m)
    entangled |= entangled.T
    np.fill_diagonal(entangled, False)

    geometry = _Geometry(
        sizes=tuple(len(t) for t in tracks),
        lengths=tuple(float(line.length) for line in lines),
        to_start=to_start,
        to_end=to_end,
        near_track=near_track,
        entangled=entangled,
        separation_m=separation_m,
    )
    # a pinned drone whose track passes where a drone climbs from below leaves that one room
    # only under it; where there is none (layer 1, or the layers under it taken), the pinned
    # drone is the one placed anew -- above the climber -- and the plan made again
    unpinned: frozenset[int] = frozenset()
    while True:
        plan = _stack(geometry, level, layers, tops, pins, unpinned)
        if not plan.cramped:
            return LayerPlan(plan.hop, plan.layer, plan.broken)
        unpinned |= plan.cramped


@dataclass(frozen=True)
class _Geometry:
    """What :func:`plan_layers` measured of the tracks (``(n, n)`` arrays: from drone i's
    track to drone j's start / end; tracks within the separation; entangled pairs)."""

    sizes: tuple[int, ...]
    lengths: tuple[float, ...]
    to_start: npt.NDArray[np.float64]
    to_end: npt.NDArray[np.float64]
    near_track: npt.NDArray[np.bool_]
    entangled: npt.NDArray[np.bool_]
    separation_m: float


@dataclass(frozen=True)
class _Stacking:
    hop: tuple[bool, ...]
    layer: tuple[int, ...]
    broken: int
    #: pinned drones whose layer left a climber under them no room
    cramped: frozenset[int]


def _stack(
    g: _Geometry,
    level: Sequence[bool],
    layers: int,
    tops: Sequence[int],
    pins: Sequence[int | None],
    unpinned: frozenset[int],
) -> _Stacking:
    """One pass of :func:`plan_layers` with the drones ``unpinned`` placed anew; ``tops``
    per drone the highest layer it may take (the ceiling's, or its own cap)."""
    n = len(g.sizes)
    sep = g.separation_m
    to_start, to_end, near_track, entangled = g.to_start, g.to_end, g.near_track, g.entangled
    low = np.array([pin is None for pin in pins])
    # two pinned drones on one layer whose tracks are entangled: the later is placed anew
    kept: dict[int, int] = {}
    for i, pin in enumerate(pins):
        if pin is None or i in unpinned:
            continue
        if not any(k == pin and entangled[i, j] for j, k in kept.items()):
            kept[i] = pin
    # i's track passes j's column: where j moves vertically at its start (it climbs, or is
    # placed on another layer than its own) or descends (its end)
    climbs = np.array([pins[i] is None or i not in kept for i in range(n)])
    near_column = (to_end < sep) | ((to_start < sep) & climbs[None, :])
    np.fill_diagonal(near_column, False)
    # i must fly above j where it passes j's column -- except j's descent from a layer it
    # was flying on already: above that, i would climb through every layer below it, the
    # others' legs, to avoid a column j occupies for the last seconds of its flight; below
    # it (on another layer, they are entangled) the two take turns there
    must_be_above = ((to_end < sep) & low[None, :]) | ((to_start < sep) & climbs[None, :])
    np.fill_diagonal(must_be_above, False)

    hop = [False] * n
    for i in sorted((i for i in range(n) if level[i]), key=lambda i: (g.lengths[i], i)):
        if g.sizes[i] == 1:
            hop[i] = True  # it stays: the others' hops keep clear of its start (= end)
            continue
        if near_column[i].any():
            continue
        if any(hop[j] and near_track[i, j] for j in range(n)):
            continue
        hop[i] = True

    transit = [i for i in range(n) if not hop[i]]
    # below[j] = the transiting drones that must fly below j (j's track passes their column)
    below = {j: {i for i in transit if i != j and must_be_above[j, i]} for j in transit}
    layer = [0] * n
    for i, k in kept.items():
        layer[i] = k
    placed = list(kept)
    remaining = {i for i in transit if i not in placed}
    broken = 0
    cramped: set[int] = set()
    while remaining:
        pick = min(remaining, key=lambda j: (len(below[j] & remaining), j))
        broken += len(below[pick] & remaining)
        remaining.discard(pick)
        floor = max((layer[i] for i in below[pick] if i in placed), default=0)
        over = {j: k for j, k in kept.items() if pick in below[j]}
        ceiling = min(over.values(), default=layers + 1)
        top = tops[pick]
        taken = {layer[i] for i in placed if entangled[pick, i]}
        free = [k for k in range(floor + 1, top + 1) if k not in taken]
        fits = [k for k in free if k < ceiling]
        if fits:
            # a drone in the air leaves its layer for the nearest one that fits: a short
            # vertical move crosses few of the others' layers
            pin = pins[pick]
            k = fits[0] if pin is None else min(fits, key=lambda k: (abs(k - pin), k))
        elif top < layers and not free:
            # capped under what it must be above: the highest layer it may take that no
            # entangled drone has (else its cap), the rest left to the airspace check
            broken += 1
            k = max((k for k in range(1, top + 1) if k not in taken), default=top)
        else:
            if ceiling <= layers:
                broken += 1
                if low[pick]:
                    cramped |= {j for j, k in over.items() if k <= (free[0] if free else layers)}
            k = free[0] if free else top
        layer[pick] = k
        placed.append(pick)
    spare = max((layer[i] for i in transit), default=0)
    for i in range(n):
        if hop[i]:
            spare += 1
            layer[i] = min(spare, tops[i])
    return _Stacking(tuple(hop), tuple(layer), broken, frozenset(cramped))
