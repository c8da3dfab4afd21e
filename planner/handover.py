"""Where a relief waits beside a guard while the tired vehicle still holds it.

A relief cannot wait straight above the guard: the tired vehicle leaves by climbing to its
transit layer, through that very point. It waits *beside* the guard instead, at the guard
altitude, a little more than the separation away, on the side it comes from (it does not fly
past the guard to get there) but, where it can, a separation clear of the tired vehicle's way
home: reliefs and tired vehicles mostly share a home side, and a relief waiting on the line
home had the tired one pass right over it, one layer up -- exactly the separation (9.94 m for
10 m on PX4 SITL). Seen from there the route looks almost the same as from the guard: the
pair is one guard for the planner. Once the tired vehicle has climbed away, the relief moves
the last few metres onto the guard.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry

from planner.errors import PlannerInputError

__all__ = ["DIRECTIONS", "RADII", "clear_of", "handover_spot"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Directions tried around the guard.
DIRECTIONS = 24
#: Distances from the guard tried, as multiples of the separation (nearest first).
RADII = (1.25, 1.6, 2.0, 2.5)


def clear_of(
    spots_en: npt.ArrayLike, others_en: npt.ArrayLike, min_separation_m: float
) -> BoolArray:
    """Which of the spots ``(n, 2)`` keep ``min_separation_m`` from every one of ``others_en``
    ``(k, 2)``: ``(n,)`` (all true when there are no others)."""
    spots = np.asarray(spots_en, dtype=np.float64).reshape(-1, 2)
    others = np.asarray(others_en, dtype=np.float64).reshape(-1, 2)
    if not len(others):
        return np.ones(len(spots), dtype=bool)
    gap = np.linalg.norm(spots[:, None, :] - others[None, :, :], axis=2)
    out: BoolArray = np.all(gap >= min_separation_m, axis=1)
    return out


def handover_spot(
    guard_en: npt.ArrayLike,
    approach_en: npt.ArrayLike,
    others_en: npt.ArrayLike,
    min_separation_m: float,
    free: BaseGeometry,
    leaving_to: npt.ArrayLike | None = None,
) -> FloatArray:
    """The waiting point ``(2,)`` ENU of a relief for the guard at ``guard_en`` ``(2,)``.

    Parameters
    ----------
    guard_en
        The guard.
    approach_en
        Where the relief comes from ``(2,)`` (its position or home): the spot is on that side.
    others_en
        ``(k, 2)`` the other vehicles' targets: the spot keeps the separation from each.
    min_separation_m
        The mission's separation, ``> 0``.
    free
        Where a vehicle may hover at the guard altitude (outside the footprints grown by the
        clearance, inside the geofence: :func:`planner.visible_candidates.reachable_region`).
    leaving_to
        ``(2,)`` where the tired vehicle flies when it leaves (its home): spots a separation
        from the straight line guard -> there come first; None: no preference.

    Raises
    ------
    PlannerInputError
        No such point within :data:`RADII` separations of the guard.
    """
    g = np.asarray(guard_en, dtype=np.float64).reshape(-1)
    a = np.asarray(approach_en, dtype=np.float64).reshape(-1)
    others = np.asarray(others_en, dtype=np.float64).reshape(-1, 2)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise PlannerInputError("guard_en", f"must be a finite (2,) ENU point, got {g.shape}")
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise PlannerInputError("approach_en", f"must be a finite (2,) ENU point, got {a.shape}")
    if not (math.isfinite(min_separation_m) and min_separation_m > 0):
        raise PlannerInputError(
            "min_separation_m", f"must be finite and > 0, got {min_separation_m}"
        )
    toward = math.atan2(a[1] - g[1], a[0] - g[0]) if np.linalg.norm(a - g) > 1e-6 else 0.0
    # nearest the approach first, alternating sides: the relief does not cross the guard
    steps = sorted(range(DIRECTIONS), key=lambda k: min(k, DIRECTIONS - k))
    angles = np.array([toward + 2.0 * math.pi * k / DIRECTIONS for k in steps])
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    away = None if leaving_to is None else shapely.LineString([g, np.asarray(leaving_to, float)])
    if away is not None and away.length < 1e-6:
        away = None
    for clear_of_way in [True, False] if away is not None else [False]:
        for radius in RADII:
            spots = g + unit * (radius * min_separation_m)
            ok = shapely.contains_xy(free, spots[:, 0], spots[:, 1])
            ok &= clear_of(spots, others, min_separation_m)
            if clear_of_way:
                ok &= shapely.distance(away, shapely.points(spots)) >= min_separation_m
            hits = np.flatnonzero(ok)
            if hits.size:
                out: FloatArray = spots[int(hits[0])].copy()
                return out
    raise PlannerInputError(
        "guard_en",
        f"no free point {RADII[0]:g}-{RADII[-1]:g} separations ({min_separation_m:g} m) from the "
        f"guard at ({g[0]:.1f}, {g[1]:.1f}) keeps the separation from the other targets",
    )
