"""The pydantic models at the API edge: one schema family per resource (the GeoJSON geometry
checks and a mission's buildings are in :mod:`service.geojson_schemas`).

Coordinates are WGS84 in GeoJSON order, ``(lon, lat)`` or ``(lon, lat, alt)``, degrees.
Altitudes: building ``properties.height`` is metres above the mission's ground (a number, or a
length with a unit as OSM writes it; ``building:levels`` x ``storey_height_m`` when absent);
``camera.altitude_m`` is metres above that ground; every altitude the service *returns*
(guards, paths) is metres AMSL, ``origin.ground_alt_amsl_m + camera.altitude_m``.
Headings are compass degrees: 0 = north, 90 = east, clockwise, in ``[0, 360)``.

Validation errors raised here are :class:`service.errors.FieldError` (a ``ValueError``) whose
``field`` is relative to the validator's location; the app's exception handler joins the two
into one dotted path and answers HTTP 422 with an :class:`ErrorBody`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Literal, Self

import numpy as np
from geojson_pydantic import Feature, FeatureCollection, MultiPolygon, Point
from pydantic import (
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    field_validator,
    model_validator,
)

from fleet.types import Autopilot, CommandOutcome, GpsFix, HealthState, Telemetry
from service.anticipation_options import AnticipationOptions, PlannedFor
from service.errors import FieldError
from service.frames import FloatArray, LocalFrame, Origin
from service.geojson_schemas import (
    MAX_ROUTE_POINTS,
    BuildingCollection,
    FencePolygon,
    FootprintEnu,
    RouteLine,
)
from service.heights import STOREY_M

# -- limits ---------------------------------------------------------------------------------

#: Most vehicles in one mission.
MAX_VEHICLES = 64
#: Most candidate guard positions the planner may be asked for.
MAX_CANDIDATES = 100_000
#: Largest integer SQLite stores (seq, seed).
MAX_INT64 = 2**63 - 1

StrictInt64 = Annotated[int, Field(ge=0, le=MAX_INT64, strict=True)]
VehicleId = Annotated[
    str, StringConstraints(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")
]


# -- missions -------------------------------------------------------------------------------


class OriginIn(BaseModel):
    """The mission origin: the local ENU frame's centre and the ground's altitude there."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    lat: float = Field(gt=-90.0, lt=90.0, description="WGS84 latitude, degrees")
    lon: float = Field(ge=-180.0, le=180.0, description="WGS84 longitude, degrees")
    # required, no default: a wrong 0 would put every drone's AMSL target below a city's ground
    ground_alt_amsl_m: float = Field(
        ge=-500.0, le=9_000.0, description="ground altitude above mean sea level, m"
    )

    def frame(self) -> LocalFrame:
        """The local ENU frame at this origin."""
        return LocalFrame(Origin(self.lat, self.lon, self.ground_alt_amsl_m))


class CameraIn(BaseModel):
    """The drones' camera: field of view, useful range, and flying height above ground."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    fov_deg: float = Field(default=175.0, gt=0.0, le=360.0, description="horizontal field of view")
    range_m: float = Field(gt=0.0, le=5_000.0, description="useful viewing distance, m")
    altitude_m: float = Field(
        gt=0.0, le=500.0, description="flying height above the mission's ground, m"
    )


class MissionBase(BaseModel):
    """Members shared by :class:`MissionCreate` and :class:`MissionPublic`."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=200)]
    origin: OriginIn
    buildings: BuildingCollection = Field(default_factory=BuildingCollection)
    unknown_height_m: float | None = Field(
        default=None,
        gt=0.0,
        le=1_000.0,
        description="height assumed for buildings without one, m; absent = such buildings "
        "occlude every sight line and are never overflown",
    )
    storey_height_m: float = Field(
        default=STOREY_M,
        gt=0.0,
        le=20.0,
        description="height of a storey, m, for buildings with building:levels only",
    )
    geofence: FencePolygon | None = Field(
        default=None,
        description="where drones may fly; absent = anywhere within 50 km of the origin",
    )
    vehicles: list[VehicleId] = Field(
        min_length=1, max_length=MAX_VEHICLES, description="fleet vehicle ids to use"
    )
    robots: int = Field(ge=1, le=MAX_VEHICLES, strict=True, description="guards to place, S")
    camera: CameraIn
    standoff_m: float = Field(
        default=15.0, ge=0.0, le=1_000.0, description="distance kept from route"
    )
    clearance_m: float = Field(
        default=5.0, ge=0.0, le=500.0, description="distance kept from buildings"
    )
    min_separation_m: float = Field(
        default=10.0, ge=0.0, le=1_000.0, description="least distance between two drones"
    )
    station_margin_m: float = Field(
        default=1.0,
        ge=0.0,
        le=100.0,
        description="planned guard and waiting spots keep min_separation_m plus this apart: "
        "room for two vehicles' hover wander on their stations (0: the separation exactly)",
    )
    cruise_speed_m_s: float | None = Field(
        default=None,
        gt=0.0,
        le=20.0,
        description="transit speed asked of every vehicle, m/s, set on it within its own "
        "limit (PX4 MPC_XY_VEL_MAX); absent = each vehicle's own cruise speed",
    )
    seed: StrictInt64 = 0
    auto_dispatch: bool = False
    spacing_m: float = Field(
        default=10.0, ge=0.5, le=1_000.0, description="route discretization step"
    )
    planned_route: RouteLine | None = Field(
        default=None,
        description="the parade's whole planned route (GeoJSON LineString, [lon, lat]), when "
        "event control knows it before the day: the candidates are placed where they see it "
        "at mission creation",
    )
    anticipation: AnticipationOptions = Field(
        default_factory=AnticipationOptions,
        description="plan for where the parade will be when the vehicles get there (see "
        "service/anticipation_options.py)",
    )
    candidate_sampling: Literal["route", "uniform"] = Field(
        default="route",
        description="'route': candidates in the visibility region of the route (the planned "
        "route at creation, and each stretch of route the updates reach that no candidate "
        "was placed for, appended with stable ids); 'uniform': n candidates uniform in the "
        "free space, fixed at creation",
    )

    @field_validator("vehicles")
    @classmethod
    def _unique_vehicles(cls, vehicles: list[str]) -> list[str]:
        seen: set[str] = set()
        for i, vehicle in enumerate(vehicles):
            if vehicle in seen:
                raise FieldError(str(i), f"vehicle {vehicle!r} is listed twice")
            seen.add(vehicle)
        return vehicles

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.robots > len(self.vehicles):
            raise FieldError(
                "robots", f"{self.robots} robots but only {len(self.vehicles)} vehicles listed"
            )
        frame = self.origin.frame()
        self.footprints(frame)  # raises FieldError for a footprint far from the origin
        self.geofence_enu(frame)
        self.planned_route_enu(frame)
        return self

    @property
    def station_separation_m(self) -> float:
        """How far apart the planner puts stations (guards, waiting spots): the separation
        plus the margin for the vehicles' hover wander (the gate keeps the separation on the
        targets; two vehicles each off its station by half the margin still keep it); 0 when
        the separation is off."""
        return self.min_separation_m + self.station_margin_m if self.min_separation_m else 0.0

    def building_heights(self) -> list[float | None]:
        """Each building feature's height above ground under the mission's policy: its own
        (``height``, ``building:height``, levels x ``storey_height_m``), else
        ``unknown_height_m`` (``None`` when that is absent too)."""
        out: list[float | None] = []
        for f in self.buildings.features:
            h = (
                None
                if f.properties is None
                else f.properties.resolved_height_m(self.storey_height_m)
            )
            out.append(self.unknown_height_m if h is None else h)
        return out

    def footprints(self, frame: LocalFrame | None = None) -> list[FootprintEnu]:
        """Every polygon of every building in ENU metres, with its height, in feature order.

        One vectorized conversion for all rings. Raises :class:`FieldError` naming
        ``buildings.features.<b>.geometry.coordinates...<i>`` for a vertex too far away.
        """
        features = self.buildings.features
        if not features:
            return []
        frame = frame or self.origin.frame()
        rings: list[np.ndarray] = []
        where: list[tuple[int, str]] = []  # (feature, path of the ring in its coordinates)
        shape: list[tuple[int, int]] = []  # (feature, rings) per polygon
        for b, f in enumerate(features):
            multi = isinstance(f.geometry, MultiPolygon)
            for p, polygon in enumerate(f.polygons()):
                shape.append((b, len(polygon)))
                for r, ring in enumerate(polygon):
                    rings.append(np.array([q[:2] for q in ring], dtype=np.float64))
                    where.append((b, f"{p}.{r}" if multi else f"{r}"))
        starts = np.cumsum([0] + [len(r) for r in rings])
        try:
            enu = frame.to_enu(np.concatenate(rings), field="v")
        except FieldError as exc:
            index = int(exc.field.rsplit(".", 1)[1])
            k = int(np.searchsorted(starts, index, side="right")) - 1
            b, path = where[k]
            field = f"buildings.features.{b}.geometry.coordinates.{path}.{index - starts[k]}"
            raise FieldError(field, exc.reason) from None
        heights = self.building_heights()
        out: list[FootprintEnu] = []
        k = 0
        for b, count in shape:
            parts = [enu[starts[k + i] : starts[k + i + 1]] for i in range(count)]
            out.append(FootprintEnu(b, parts[0], tuple(parts[1:]), heights[b]))
            k += count
        return out

    def planned_route_enu(self, frame: LocalFrame | None = None) -> FloatArray | None:
        """The planned route ``(k, 2)`` in ENU metres, or ``None``."""
        if self.planned_route is None:
            return None
        frame = frame or self.origin.frame()
        line = np.array([p[:2] for p in self.planned_route.coordinates])
        return frame.to_enu(line, field="planned_route.coordinates")

    def geofence_enu(self, frame: LocalFrame | None = None) -> FloatArray | None:
        """The geofence's closed ring ``(k, 2)`` in ENU metres, or ``None``."""
        if self.geofence is None:
            return None
        frame = frame or self.origin.frame()
        ring = np.array([p[:2] for p in self.geofence.coordinates[0]])
        return frame.to_enu(ring, field="geofence.coordinates.0")


class MissionCreate(MissionBase):
    """``POST /v1/missions``: everything the planner needs except the route."""

    candidates: int | None = Field(
        default=None,
        ge=1,
        le=MAX_CANDIDATES,
        strict=True,
        description="candidate guard positions n; absent = the service default",
    )

    @model_validator(mode="after")
    def _enough_candidates(self) -> Self:
        if self.candidates is not None and self.candidates < self.robots:
            raise FieldError("candidates", f"{self.candidates} candidates < {self.robots} robots")
        return self


class MissionPublic(MissionBase):
    """A stored mission, defaults resolved."""

    model_config = ConfigDict(extra="ignore")

    id: int
    candidates: int
    created_at: datetime
    latest_seq: int | None = Field(
        default=None, description="seq of the last accepted route update"
    )


class MissionsPublic(BaseModel):
    """A page of missions, by id; ``count`` is the total."""

    data: list[MissionPublic]
    count: int


# -- route updates --------------------------------------------------------------------------


class RouteProperties(BaseModel):
    """A route update's properties: ``seq`` strictly increases per mission; others kept.

    ``timestamp`` (RFC 3339 with a zone) is when the route was observed; with it the service
    can tell how fast the parade walks and plan ahead of it (a mission's ``anticipation``)."""

    model_config = ConfigDict(extra="allow")

    seq: StrictInt64
    # left out of a dump when absent: a body's hash (replay detection) is what it was before
    timestamp: AwareDatetime | None = Field(default=None, exclude_if=lambda v: v is None)


class RouteUpdateIn(Feature[RouteLine, RouteProperties]):
    """``POST /v1/missions/{id}/route``: a GeoJSON Feature with a (lon, lat) LineString."""

    geometry: RouteLine
    properties: RouteProperties

    @field_validator("geometry", mode="before")
    @classmethod
    def _not_too_long(cls, geometry: Any) -> Any:
        # before validation: a huge route is refused without validating every position
        coords = geometry.get("coordinates") if isinstance(geometry, Mapping) else None
        if isinstance(coords, list) and len(coords) > MAX_ROUTE_POINTS:
            raise FieldError(
                "coordinates", f"at most {MAX_ROUTE_POINTS} positions, got {len(coords)}"
            )
        return geometry

    @property
    def seq(self) -> int:
        return self.properties.seq

    def to_enu(self, frame: LocalFrame, *, field: str = "body.geometry.coordinates") -> FloatArray:
        """The route's vertices in ``frame``, shape ``(m, 2)``, metres (altitudes ignored).

        Raises :class:`FieldError` naming ``<field>.<i>`` for a vertex farther than the frame
        allows (a lon/lat swap), so a route handler can let it become a 422 as is.
        """
        coords = np.array([p[:2] for p in self.geometry.coordinates], dtype=np.float64)
        return frame.to_enu(coords, field=field)


# -- plans ----------------------------------------------------------------------------------


class GuardProperties(BaseModel):
    """Where one vehicle watches from and what it sees."""

    kind: Literal["guard"] = "guard"
    vehicle: str
    heading_deg: float = Field(description="camera yaw, compass degrees [0, 360)")
    coverage: float = Field(
        description="this guard's mean coverage over the route points, in [0, 1]"
    )
    covers: list[int] = Field(description="indices of the route points it sees")
    candidate: int | None = Field(
        default=None, description="index of the guard among the mission's fixed candidates"
    )
    planned_for: PlannedFor | None = Field(
        default=None, description="the stretch and time this position is for"
    )
    on_station_at: AwareDatetime | None = Field(
        default=None,
        description="when its vehicle is expected on station, on the parade's clock (plans "
        "made ahead count each guard from then)",
    )


class GuardFeature(Feature[Point, GuardProperties]):
    """A guard: a Point (lon, lat, alt AMSL)."""

    geometry: Point
    properties: GuardProperties


class RoutePointProperties(BaseModel):
    """One discretized route point and who sees it."""

    kind: Literal["route_point"] = "route_point"
    index: int
    coverage: float = Field(description="total coverage of this point")
    covered_by: list[str] = Field(description="vehicle ids seeing it")


class RoutePointFeature(Feature[Point, RoutePointProperties]):
    """A route point: a Point (lon, lat)."""

    geometry: Point
    properties: RoutePointProperties


PlanFeature = GuardFeature | RoutePointFeature

#: Why a plan was made: a route update, a vehicle lost or back, an operator's request.
PlanTrigger = Literal[
    "route", "vehicle_lost", "vehicle_back", "manual", "taken_over", "predicted", "relief"
]
PLAN_TRIGGERS: tuple[str, ...] = (
    "route",
    "vehicle_lost",
    "vehicle_back",
    "manual",
    "taken_over",
    "predicted",
    "relief",
)


class PlanProperties(BaseModel):
    """The plan's collection-level ``properties`` member."""

    mission: int
    seq: int = Field(description="seq of the route update this plan answers")
    revision: int = Field(default=0, description="0 = first plan for seq; re-plans count up")
    trigger: PlanTrigger = "route"
    min_coverage: float
    upper_bound: float | None = Field(default=None, description="bound on the best min_coverage")
    robots: int
    compute_ms: float
    paths: dict[str, list[tuple[float, float, float]]] = Field(
        default_factory=dict,
        description="per vehicle, its waypoints in order, (lon, lat, alt AMSL)",
    )
    planned_for: PlannedFor | None = Field(
        default=None, description="the stretch and time the plan is for (anticipation)"
    )


class PlanPublic(FeatureCollection[PlanFeature]):
    """A plan: a GeoJSON FeatureCollection of guards and route points (QGIS, geojson.io)."""

    type: Literal["FeatureCollection"] = "FeatureCollection"
    features: list[PlanFeature]
    properties: PlanProperties


class PlansPublic(BaseModel):
    """A page of plans, oldest first."""

    data: list[PlanPublic]
    count: int


# -- fleet ----------------------------------------------------------------------------------


class PositionPublic(BaseModel):
    lat: float
    lon: float
    alt_amsl_m: float


VehicleControl = Literal["service", "manual", "taken_over"]


class VehiclePublic(BaseModel):
    """One vehicle: latest telemetry and health."""

    id: str
    autopilot: Autopilot
    health: HealthState
    position: PositionPublic | None = None
    alt_rel_m: float | None = None
    heading_deg: float | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "unknown"
    battery_percent: float | None = None
    battery_time_remaining_s: float | None = Field(
        default=None,
        description="flight seconds left at the current consumption: the autopilot's figure, "
        "or (battery_time_remaining_estimated) one from the observed drain; null = unknown",
    )
    battery_time_remaining_estimated: bool = False
    gps_fix: GpsFix = GpsFix.NONE
    heartbeat_age_s: float | None = Field(default=None, description="null = never heard from")
    control: VehicleControl = Field(
        default="service",
        description="service = the planner flies it; manual = an operator's command took it; "
        "taken_over = a pilot, another ground station or a failsafe flies it (see "
        "control_reason); both last until an operator's resume",
    )
    control_reason: str | None = None

    @classmethod
    def from_telemetry(
        cls,
        telemetry: Telemetry,
        autopilot: Autopilot,
        control: VehicleControl = "service",
        control_reason: str | None = None,
    ) -> VehiclePublic:
        pos = telemetry.position
        age = telemetry.heartbeat_age_s
        return cls(
            control=control,
            control_reason=control_reason,
            id=telemetry.vehicle_id,
            autopilot=autopilot,
            health=telemetry.health,
            position=None
            if pos is None
            else PositionPublic(lat=pos.lat, lon=pos.lon, alt_amsl_m=pos.alt_amsl_m),
            alt_rel_m=telemetry.alt_rel_m,
            heading_deg=telemetry.heading_deg,
            velocity_ned_m_s=telemetry.velocity_ned_m_s,
            armed=telemetry.armed,
            in_air=telemetry.in_air,
            flight_mode=telemetry.flight_mode,
            battery_percent=telemetry.battery_percent,
            battery_time_remaining_s=telemetry.battery_time_remaining_s,
            battery_time_remaining_estimated=telemetry.battery_time_remaining_estimated,
            gps_fix=telemetry.gps_fix,
            heartbeat_age_s=age if math.isfinite(age) else None,
        )


class FleetPublic(BaseModel):
    data: list[VehiclePublic]
    count: int


class VehicleCommand(StrEnum):
    HOLD = "hold"
    RETURN_TO_LAUNCH = "return_to_launch"
    LAND = "land"
    TAKEOFF = "takeoff"
    RESUME = "resume"
    READY = "ready"


class CommandIn(BaseModel):
    """``POST /v1/fleet/{vehicle}/commands``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    command: VehicleCommand
    alt_rel_m: float | None = Field(
        default=None, gt=0.0, le=500.0, description="takeoff only: height above home, m"
    )

    @model_validator(mode="after")
    def _alt_only_for_takeoff(self) -> Self:
        if self.alt_rel_m is not None and self.command is not VehicleCommand.TAKEOFF:
            raise FieldError("alt_rel_m", f"only meaningful for takeoff, not {self.command}")
        return self


class CommandResultPublic(BaseModel):
    """The result of one command to one vehicle; failures are values, not errors."""

    vehicle: str
    command: str
    ok: bool
    error: str | None = None
    error_type: str | None = None
    seconds: float = 0.0

    @classmethod
    def from_outcome(cls, outcome: CommandOutcome) -> CommandResultPublic:
        return cls(
            vehicle=outcome.vehicle_id,
            command=outcome.command,
            ok=outcome.ok,
            error=outcome.error,
            error_type=outcome.error_type,
            seconds=outcome.seconds,
        )


class DispatchPublic(BaseModel):
    """``POST /v1/missions/{id}/dispatch``: a result per vehicle ("4 of 6 accepted")."""

    mission: int
    seq: int | None
    results: list[CommandResultPublic]
    accepted: int
    total: int


# -- service --------------------------------------------------------------------------------


class ErrorDetail(BaseModel):
    """One problem: ``field`` is a dotted path (``body.geometry.coordinates.3``)."""

    field: str
    reason: str
    type: str = "value_error"


class ErrorBody(BaseModel):
    """Every 4xx/5xx answer of the service."""

    error: Literal[
        "validation_error",
        "unauthorized",
        "forbidden",
        "not_found",
        "conflict",
        "method_not_allowed",
        "payload_too_large",
        "too_many_requests",
        "http_error",
        "internal_error",
        "unavailable",
    ]
    detail: list[ErrorDetail]


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    schema_version: int


def error_details(errors: Iterable[Mapping[str, Any]]) -> list[ErrorDetail]:
    """pydantic / FastAPI error dicts -> :class:`ErrorDetail` list naming fields.

    A :class:`FieldError` raised in a validator has its ``field`` appended to the location;
    union-member tags (``Position2D``) are dropped and duplicates merged.
    """
    details: list[ErrorDetail] = []
    seen: set[tuple[str, str]] = set()
    for err in errors:
        loc = [str(part) for part in err.get("loc", ()) if part not in _UNION_TAGS]
        reason = str(err.get("msg", "invalid value"))
        ctx = err.get("ctx") or {}
        cause = ctx.get("error") if isinstance(ctx, Mapping) else None
        if isinstance(cause, FieldError):
            if cause.field:
                loc.extend(cause.field.split("."))
            reason = cause.reason
        elif isinstance(cause, BaseException):
            reason = str(cause)
        elif isinstance(cause, str) and cause:
            reason = f"{reason}: {cause}"
        if err.get("type") == "json_invalid":  # loc is ("body", character offset)
            where = f" at character {loc[-1]}" if len(loc) > 1 else ""
            reason = f"malformed JSON{where}: {cause or reason}"
            loc = loc[:1]
        field = ".".join(loc) or "body"
        if (field, reason) in seen:
            continue
        seen.add((field, reason))
        details.append(
            ErrorDetail(field=field, reason=reason, type=str(err.get("type", "value_error")))
        )
    return details


_UNION_TAGS = frozenset(
    {"Position2D", "Position3D", "GuardFeature", "RoutePointFeature", "Polygon", "MultiPolygon"}
)
