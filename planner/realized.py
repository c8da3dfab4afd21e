r"""Coverage the route gets from where the drones really are, looking where they really look.

A plan's coverage (:mod:`planner.coverage`) is for guards on station at the camera altitude,
each heading chosen by the camera's rule. Here each drone is taken as it is: its ground
position, its own height above the ground (a drone in transit flies higher, so it sees
farther but its horizontal reach :math:`\sqrt{R^2 - h^2}` shrinks) and its heading from
telemetry. The same model applies: line of sight past the buildings at that height
(:func:`planner.visibility.line_of_sight`), the field of view around the heading and the
falloff :math:`\max(0, 1 - \rho^2/\rho_{\max}^2)`. A point's coverage is the sum over drones,
as the plan's is (the plan's ``min_coverage`` is the least of these sums over its points).

A drone at or below the ground, or at or above the camera's slant range, sees nothing.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from planner.camera import Camera
from planner.errors import PlannerInputError
from planner.scene import Scene
from planner.visibility import line_of_sight, validate_points

__all__ = ["realized_coverage", "watch_headings"]

FloatArray = npt.NDArray[np.float64]


def realized_coverage(
    scene: Scene,
    points: npt.ArrayLike,
    positions: npt.ArrayLike,
    heights_m: npt.ArrayLike,
    headings_rad: npt.ArrayLike,
    camera: Camera,
) -> FloatArray:
    """Each route point's coverage by the drones where they are.

    Parameters
    ----------
    scene
        The buildings.
    points
        ``(m, 2)`` route points, ENU metres.
    positions
        ``(k, 2)`` the drones' ground positions, ENU metres.
    heights_m
        ``(k,)`` each drone's height above the mission's ground, metres.
    headings_rad
        ``(k,)`` each camera's heading, ENU radians (counter-clockwise from east; a compass
        yaw ``psi`` is ``pi/2 - radians(psi)``).
    camera
        Field of view and slant range (its ``altitude_m`` is not used: each drone's own).

    Returns
    -------
    ``(m,)`` array
        The summed coverage of each point, ``>= 0``.

    Raises
    ------
    PlannerInputError
        Arrays of the wrong shape, non-finite values.
    """
    pts, pos, heights, headings = _poses(points, positions, heights_m, headings_rad)
    total = np.zeros(len(pts))
    if len(pts) == 0:
        return total
    for position, height, heading in zip(pos, heights, headings, strict=True):
        sight = _sight(scene, pts, position, float(height), camera)
        if sight is not None:
            weight, dx, dy, rho, own = sight
            total += weight * own.in_fov(dx, dy, np.array([heading]), rho)[0]
    return total


def watch_headings(
    scene: Scene,
    points: npt.ArrayLike,
    positions: npt.ArrayLike,
    heights_m: npt.ArrayLike,
    camera: Camera,
) -> FloatArray:
    """``(k,)`` the heading (ENU radians) each drone's camera would take, under the planner's
    own rule (:meth:`planner.camera.Camera.headings`), to watch ``points`` from where it is
    at its height: where a drone in transit could look. NaN for a drone that sees none of
    them (any heading is as good: keep the one it has). Shapes and errors as
    :func:`realized_coverage`'s."""
    pts, pos, heights, _ = _poses(points, positions, heights_m, None)
    out = np.full(len(pos), np.nan)
    if len(pts) == 0:
        return out
    for i, (position, height) in enumerate(zip(pos, heights, strict=True)):
        sight = _sight(scene, pts, position, float(height), camera)
        if sight is not None and np.any(sight[0] > 0.0):
            weight, dx, dy, _, _ = sight
            bearings = np.arctan2(dy, dx)  # (1, m)
            out[i] = camera.headings(bearings, weight[None, :], pts, position[None, :])[0]
    return out


def _poses(
    points: npt.ArrayLike,
    positions: npt.ArrayLike,
    heights_m: npt.ArrayLike,
    headings_rad: npt.ArrayLike | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The validated points ``(m, 2)``, positions ``(k, 2)``, heights and headings ``(k,)``
    (headings 0 when None)."""
    pts = validate_points(points, "points")
    pos = validate_points(positions, "positions")
    heights = np.asarray(heights_m, dtype=np.float64).reshape(-1)
    headings = (
        np.zeros(len(pos))
        if headings_rad is None
        else np.asarray(headings_rad, dtype=np.float64).reshape(-1)
    )
    if heights.shape != (len(pos),) or headings.shape != (len(pos),):
        raise PlannerInputError(
            "heights_m", f"heights and headings must have one value per position ({len(pos)})"
        )
    if not (np.all(np.isfinite(heights)) and np.all(np.isfinite(headings))):
        raise PlannerInputError("heights_m", "heights and headings must be finite")
    return pts, pos, heights, headings


def _sight(
    scene: Scene, pts: FloatArray, position: FloatArray, height: float, camera: Camera
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, Camera] | None:
    """What one drone at ``position`` and ``height`` sees of ``pts`` ``(m, 2)`` whatever its
    heading: the falloff times the line of sight ``(m,)``, the offsets ``dx``, ``dy`` and
    distances ``rho`` ``(1, m)``, and its camera at that height; None when it sees nothing."""
    if not 0.0 < height < camera.range_m:
        return None
    reach = math.sqrt(camera.range_m**2 - height**2)
    seen = line_of_sight(scene, pts, position[None, :], height, max_distance_m=reach)
    dx = (pts[:, 0] - position[0])[None, :]
    dy = (pts[:, 1] - position[1])[None, :]
    rho = np.hypot(dx, dy)
    own = replace(camera, altitude_m=height)
    weight = (own.falloff(rho) * seen.T)[0]
    return weight, dx, dy, rho, own
