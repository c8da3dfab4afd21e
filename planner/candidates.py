r"""Guard candidates: positions sampled uniformly in the free space of the scene.

The free space is

.. math::

    \Omega = (\text{bounds} \cap \text{geofence}) \setminus
             \Big(\bigcup_b F_b \oplus c\Big) \setminus \big(r \oplus s\big),

the bounds (inside the geofence when there is one) minus every footprint inflated by the
clearance :math:`c` (mitred, see :meth:`planner.scene.Scene.inflated`, which contains the
exact :math:`c`-disc Minkowski sum) minus the band of half-width :math:`s` (the standoff) round
the route -- drones do not hover over the crowd. Candidates are drawn by rejection sampling from
the uniform distribution on the bounding box of :math:`\Omega` with
``numpy.random.default_rng(seed)``, so they are uniform on :math:`\Omega` and the same seed gives
the same candidates. Points on the boundary of :math:`\Omega` (a null set) are rejected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, MultiLineString

from planner.errors import PlannerInputError
from planner.prepared import prepared_copy
from planner.route import validate_route
from planner.scene import MIN_AREA_M2, Scene

__all__ = ["DEFAULT_CLEARANCE_M", "DEFAULT_STANDOFF_M", "free_space", "sample_candidates"]

DEFAULT_CLEARANCE_M = 5.0
DEFAULT_STANDOFF_M = 15.0
#: Give up when the free space is this small a fraction of its bounding box.
MIN_ACCEPTANCE = 1e-6


def _routes(route: npt.ArrayLike | Sequence[npt.ArrayLike] | None) -> list[npt.ArrayLike]:
    if route is None:
        return []
    try:
        arr = np.asarray(route, dtype=np.float64)
    except ValueError:  # ragged: a sequence of polylines
        return list(route)  # type: ignore[arg-type]
    if arr.ndim == 3:
        return list(arr)
    return [arr]


def free_space(
    scene: Scene,
    route: npt.ArrayLike | Sequence[npt.ArrayLike] | None = None,
    *,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    standoff_m: float = DEFAULT_STANDOFF_M,
) -> shapely.geometry.base.BaseGeometry:
    r"""The region :math:`\Omega` where candidates may be placed (see the module docstring).

    Parameters
    ----------
    scene
        Buildings, bounds and optional geofence.
    route
        One ``(k, 2)`` polyline, a sequence of polylines (for example every instance of a
        parade, so fixed candidates keep the standoff from all of them), or ``None``.
    clearance_m
        Footprint inflation :math:`c \ge 0`.
    standoff_m
        Minimum distance :math:`s \ge 0` from the route.

    Raises
    ------
    PlannerInputError
        Bad route, clearance or standoff.
    """
    s = float(standoff_m)
    if not math.isfinite(s) or s < 0:
        raise PlannerInputError("standoff_m", f"must be finite and >= 0, got {standoff_m}")
    region = scene.free_region(clearance_m)
    lines = [
        LineString(validate_route(r, scene, name=f"route[{i}]"))
        for i, r in enumerate(_routes(route))
    ]
    if lines and s > 0:
        region = region.difference(MultiLineString(lines).buffer(s))
    return region


def sample_candidates(
    scene: Scene,
    n: int,
    route: npt.ArrayLike | Sequence[npt.ArrayLike] | None = None,
    *,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    standoff_m: float = DEFAULT_STANDOFF_M,
    seed: int = 0,
) -> npt.NDArray[np.float64]:
    """Sample ``n`` guard candidates uniformly in the free space.

    Parameters
    ----------
    scene
        Buildings, bounds and optional geofence.
    n
        Number of candidates, ``>= 1``.
    route
        Polyline(s) to keep ``standoff_m`` from, see :func:`free_space`.
    clearance_m, standoff_m
        See :func:`free_space` (defaults 5 m and 15 m).
    seed
        Seed of ``numpy.random.default_rng``; the same arguments give the same candidates.

    Returns
    -------
    ``(n, 2)`` float array of positions, ENU metres.

    Raises
    ------
    PlannerInputError
        ``n < 1``; bad route, clearance or standoff; ``scene`` when there is no free space
        (buildings, clearance, standoff and geofence leave no room).
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise PlannerInputError("n", f"must be an integer >= 1, got {n!r}")
    region = free_space(scene, route, clearance_m=clearance_m, standoff_m=standoff_m)
    if region.is_empty or region.area < MIN_AREA_M2:
        raise PlannerInputError(
            "scene",
            f"no free space for candidates (clearance {clearance_m} m, standoff {standoff_m} m)",
        )
    x0, y0, x1, y1 = region.bounds
    box_area = (x1 - x0) * (y1 - y0)
    accept = region.area / box_area
    if accept < MIN_ACCEPTANCE:
        raise PlannerInputError("scene", f"free space too thin to sample ({region.area:.3g} m^2)")
    region = prepared_copy(region)  # the scene's own is shared between threads
    rng = np.random.default_rng(seed)
    found: list[npt.NDArray[np.float64]] = []
    have = 0
    while have < n:
        batch = max(64, int(1.2 * (n - have) / accept) + 16)
        pts = rng.uniform((x0, y0), (x1, y1), size=(batch, 2))
        ok = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
        found.append(ok)
        have += len(ok)
    return np.concatenate(found)[:n]
