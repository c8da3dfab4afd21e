"""A planned route update -> the plan's GeoJSON FeatureCollection (:class:`PlanPublic`).

The collection holds, in this order:

* one **guard** Point per vehicle given a guard, ``[lon, lat, alt AMSL]`` (alt = ground +
  camera altitude), with ``properties`` ``kind="guard"``, ``vehicle``, ``heading_deg`` (the
  camera yaw in compass degrees, true north, clockwise, ``[0, 360)``: the planner's ENU
  heading converted by :meth:`service.frames.LocalFrame.true_heading_deg`), ``coverage`` (the
  guard's mean coverage over the route points), ``covers`` (indices of the route points it
  covers, coverage > 0) and ``candidate`` (its index among the mission's candidates);
* one **route_point** Point per discretized route point, ``[lon, lat]``, with ``index``,
  ``coverage`` (total over the guards) and ``covered_by`` (vehicle ids);
* the collection's ``properties``: ``mission``, ``seq``, ``revision``, ``trigger``,
  ``min_coverage``, ``upper_bound``, ``robots``, ``compute_ms`` and ``paths``: per vehicle its
  waypoints ``[lon, lat, alt AMSL]`` from where it was at planning time to its guard, all at
  the camera altitude (the dispatcher may layer altitudes for deconfliction).

Coordinates are rounded to 1e-9 degrees (0.1 mm), altitudes to 1 mm, coverages to 1e-6.
The value is built as plain JSON-ready Python (lists, floats), so the store serializes it
once; :func:`plan_public` validates it into the pydantic model.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from planner.camera import heading_to_yaw_deg
from service.frames import LocalFrame
from service.planning import PlanResult
from service.schemas import GuardFeature, PlanPublic, RoutePointFeature

FloatArray = npt.NDArray[np.float64]

_DEG_DIGITS = 9
_ALT_DIGITS = 3
_COV_DIGITS = 6


def _lonlat(frame: LocalFrame, enu: FloatArray) -> FloatArray:
    if len(enu) == 0:
        return np.zeros((0, 2))
    out: FloatArray = np.round(frame.to_lonlat(enu[:, :2], field="plan"), _DEG_DIGITS)
    return out


def plan_geojson(
    result: PlanResult,
    frame: LocalFrame,
    *,
    mission: int,
    seq: int,
    altitude_m: float,
    trigger: str = "route",
    revision: int = 0,
    planned_for: dict[str, Any] | None = None,
    on_station_at: Sequence[str | None] | None = None,
) -> dict[str, Any]:
    """The plan of ``result`` as a GeoJSON FeatureCollection (plain Python, JSON-ready).

    Parameters
    ----------
    result
        The planned update (ENU metres).
    frame
        The mission's frame.
    mission, seq, revision, trigger
        Copied into the collection's ``properties``.
    planned_for
        The stretch and time the plan is for (:meth:`service.anticipation.Target.public`):
        on the collection and on every guard.
    on_station_at
        Per guard, when its vehicle is expected on station (ISO, the parade's clock).
    altitude_m
        The camera altitude above the mission's ground; guards and paths are at
        ``frame.alt_amsl(altitude_m)``.
    """
    alt = round(frame.alt_amsl(altitude_m), _ALT_DIGITS)
    vehicles = list(result.vehicles)
    S = len(vehicles)
    features: list[dict[str, Any]] = []
    if S:
        guards = _lonlat(frame, result.positions)
        yaw = heading_to_yaw_deg(result.headings_rad)
        true_yaw = np.round(frame.true_heading_deg(result.positions, yaw), _COV_DIGITS) % 360.0
        mean_cov = np.round(result.guard_coverage.mean(axis=0), _COV_DIGITS)
        seen = result.guard_coverage > 0
        for j, vehicle in enumerate(vehicles):
            features.append(
                {
                    "type": "Feature",
                    "geometry": {
                        "type": "Point",
                        "coordinates": [float(guards[j, 0]), float(guards[j, 1]), alt],
                    },
                    "properties": {
                        "kind": "guard",
                        "vehicle": vehicle,
                        "heading_deg": float(true_yaw[j]),
                        "coverage": float(mean_cov[j]),
                        "covers": np.flatnonzero(seen[:, j]).tolist(),
                        "candidate": int(result.candidate_indices[j]),
                        "planned_for": planned_for,
                        "on_station_at": None if on_station_at is None else on_station_at[j],
                    },
                }
            )
    points = _lonlat(frame, result.points).tolist()
    coverage = np.round(result.point_coverage, _COV_DIGITS).tolist()
    if S:
        seen_rows = result.guard_coverage > 0
        covered_by = [[vehicles[j] for j in np.flatnonzero(row)] for row in seen_rows]
    else:
        covered_by = [[] for _ in points]
    for i, (lonlat, cov, who) in enumerate(zip(points, coverage, covered_by, strict=True)):
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": lonlat},
                "properties": {
                    "kind": "route_point",
                    "index": i,
                    "coverage": cov,
                    "covered_by": who,
                },
            }
        )
    paths: dict[str, list[list[float]]] = {}
    for vehicle, path in zip(vehicles, result.paths, strict=True):
        ll = _lonlat(frame, np.asarray(path, dtype=np.float64))
        paths[vehicle] = [[float(p[0]), float(p[1]), alt] for p in ll]
    upper = result.upper_bound
    return {
        "type": "FeatureCollection",
        "features": features,
        "properties": {
            "mission": mission,
            "seq": seq,
            "revision": revision,
            "trigger": trigger,
            "min_coverage": round(result.min_coverage, _COV_DIGITS),
            "upper_bound": round(upper, _COV_DIGITS) if np.isfinite(upper) else None,
            "robots": S,
            "compute_ms": round(result.compute_ms, 3),
            "paths": paths,
            "planned_for": planned_for,
        },
    }


def plan_public(data: Mapping[str, Any] | str) -> PlanPublic:
    """Validate a plan (JSON text or the value :func:`plan_geojson` built) into the model."""
    if isinstance(data, str):
        return PlanPublic.model_validate_json(data)
    return PlanPublic.model_validate(data)


def guards_of(plan: PlanPublic) -> list[GuardFeature]:
    """The plan's guard features, in order."""
    return [f for f in plan.features if isinstance(f, GuardFeature)]


def guards_enu(plan: PlanPublic, frame: LocalFrame) -> FloatArray:
    """The guards' ENU positions ``(k, 2)``, in :func:`guards_of`'s order."""
    guards = guards_of(plan)
    if not guards:
        return np.zeros((0, 2))
    lonlat = np.array([g.geometry.coordinates[:2] for g in guards], dtype=np.float64)
    return np.asarray(frame.to_enu(lonlat, field="plan"), dtype=np.float64).reshape(-1, 2)


def guard_positions_enu(plan: PlanPublic, frame: LocalFrame) -> dict[str, FloatArray]:
    """Each guard's ENU position ``(2,)``, by vehicle (to restart from a stored plan)."""
    enu = guards_enu(plan, frame)
    return {g.properties.vehicle: enu[i] for i, g in enumerate(guards_of(plan))}


def route_points_enu(plan: PlanPublic, frame: LocalFrame) -> FloatArray:
    """The plan's route points in ENU, ``(m, 2)``, in their order (what its coverage is of)."""
    lonlat = [f.geometry.coordinates[:2] for f in plan.features if isinstance(f, RoutePointFeature)]
    if not lonlat:
        return np.zeros((0, 2))
    return frame.to_enu(np.array(lonlat, dtype=np.float64), field="plan")


def handed_over(
    data: Mapping[str, Any], tired: str, relief: str, start_lonlat: Sequence[float]
) -> dict[str, Any] | None:
    """The plan ``data`` (JSON-ready, as stored) with ``tired``'s guard held by ``relief``: the
    guard, its route points' ``covered_by`` and its path (from ``start_lonlat``, where the
    relief waits, straight to the guard), trigger ``relief``; None when ``tired`` holds no
    guard in it. Everything else -- the other guards, coverage, the planned stretch -- is
    the plan's: the same guard is held by another vehicle."""
    out: dict[str, Any] = json.loads(json.dumps(data))
    guard = next(
        (
            f
            for f in out["features"]
            if f["properties"].get("kind") == "guard" and f["properties"]["vehicle"] == tired
        ),
        None,
    )
    if guard is None or any(
        f["properties"].get("kind") == "guard" and f["properties"]["vehicle"] == relief
        for f in out["features"]
    ):
        return None
    guard["properties"]["vehicle"] = relief
    for f in out["features"]:
        who = f["properties"].get("covered_by")
        if who is not None:
            f["properties"]["covered_by"] = [relief if v == tired else v for v in who]
    props = out["properties"]
    lon, lat, alt = guard["geometry"]["coordinates"][:3]
    props["paths"].pop(tired, None)
    props["paths"][relief] = [
        [
            round(float(start_lonlat[0]), _DEG_DIGITS),
            round(float(start_lonlat[1]), _DEG_DIGITS),
            alt,
        ],
        [lon, lat, alt],
    ]
    props["trigger"] = "relief"
    return out
