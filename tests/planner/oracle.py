"""Slow, obviously-correct shapely reference for line of sight and coverage (tests only).

It implements the rule stated in :mod:`planner.visibility` one sight line at a time, straight
from the definition: the 3D sight line from ``(p, 0)`` to ``(g, h)`` is blocked by a building of
footprint ``F`` and height ``H`` iff the part of its ground projection where the line is still
below the roof, ``p + t (g - p)`` for ``t in [0, min(1, H / h)]``, meets the interior of ``F``
(DE-9IM interior/interior intersection). Grazing a corner, running along a wall, or passing
exactly over a roof edge does not block. A vertical sight line (``g == p``) is blocked iff
``p`` is strictly inside ``F``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Point, Polygon

from planner.camera import Camera
from planner.scene import Scene


def _prisms(scene: Scene) -> tuple[list[tuple[Polygon, float]], npt.NDArray[np.float64]]:
    """Each building as (footprint polygon with its holes, height), and ``(B, 4)`` bounds."""
    prisms = [
        (Polygon(b.footprint, b.holes), math.inf if b.height_m is None else b.height_m)
        for b in scene.buildings
    ]
    bounds = np.array([poly.bounds for poly, _ in prisms]).reshape(-1, 4)
    return prisms, bounds


def sight_blocked(
    scene: Scene,
    p: tuple[float, float],
    g: tuple[float, float],
    h: float,
    prisms: tuple[list[tuple[Polygon, float]], npt.NDArray[np.float64]] | None = None,
) -> bool:
    """True iff the sight line from ground point ``p`` to the drone at ``(g, h)`` is blocked.

    ``prisms`` (from ``_prisms(scene)``) saves rebuilding the polygons pair after pair; a
    building whose bounding box misses the box of the segment ``p g`` cannot block it.
    """
    polys, bounds = prisms if prisms is not None else _prisms(scene)
    x0, x1 = min(p[0], g[0]), max(p[0], g[0])
    y0, y1 = min(p[1], g[1]), max(p[1], g[1])
    near = (bounds[:, 0] <= x1) & (bounds[:, 2] >= x0) & (bounds[:, 1] <= y1) & (bounds[:, 3] >= y0)
    for b in np.flatnonzero(near):
        poly, height = polys[b]
        if p == g:
            if poly.contains(Point(p)):
                return True
            continue
        t = min(1.0, height / h)
        end = (p[0] + t * (g[0] - p[0]), p[1] + t * (g[1] - p[1]))
        if poly.relate(LineString([p, end]))[0] != "F":
            return True
    return False


def visible_matrix(
    scene: Scene, points: npt.NDArray[np.float64], guards: npt.NDArray[np.float64], h: float
) -> npt.NDArray[np.bool_]:
    """``(m, n)`` line of sight, one shapely call per pair and building."""
    prisms = _prisms(scene)
    out = np.zeros((len(points), len(guards)), dtype=bool)
    for i, p in enumerate(points):
        for j, g in enumerate(guards):
            out[i, j] = not sight_blocked(
                scene, (float(p[0]), float(p[1])), (float(g[0]), float(g[1])), h, prisms
            )
    return out


def coverage_value(
    camera: Camera, p: npt.NDArray[np.float64], g: npt.NDArray[np.float64], heading: float
) -> float:
    """Coverage of a visible point ``p`` by a guard at ``g`` looking along ``heading`` (rad)."""
    dx, dy = float(p[0] - g[0]), float(p[1] - g[1])
    rho = math.hypot(dx, dy)
    reach = math.sqrt(camera.range_m**2 - camera.altitude_m**2)
    if rho > reach:
        return 0.0
    if rho > 0:
        off = (math.atan2(dy, dx) - heading + math.pi) % (2 * math.pi) - math.pi
        if abs(off) > math.radians(camera.fov_deg) / 2 + 1e-9:
            return 0.0
    return 1.0 - (rho / reach) ** 2
