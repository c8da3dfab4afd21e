"""Prometheus metrics, hand-written text exposition (format 0.0.4); one registry per app.

``prometheus_client`` is not a dependency: the service needs a handful of counters and
a duration summary, which this module renders in a few lines. Every metric the service
exports is declared in :data:`METRICS`, so ``/metrics`` lists them (with ``# HELP`` and
``# TYPE``) before anything happened.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

#: Content type of the exposition.
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


@dataclass(frozen=True)
class MetricSpec:
    name: str
    kind: Literal["counter", "summary", "gauge"]
    help: str


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("paradeguard_http_requests_total", "counter", "HTTP requests by route and status"),
    MetricSpec(
        "paradeguard_http_request_duration_seconds", "summary", "HTTP request handling time"
    ),
    MetricSpec(
        "paradeguard_route_updates_total",
        "counter",
        "route updates by result (accepted, replayed, conflict, rejected)",
    ),
    MetricSpec("paradeguard_plans_total", "counter", "plans computed, by trigger"),
    MetricSpec("paradeguard_commands_total", "counter", "vehicle commands sent, by result"),
    MetricSpec(
        "paradeguard_takeovers_total",
        "counter",
        "vehicles a pilot, another ground station or a failsafe took, by mode",
    ),
    MetricSpec(
        "paradeguard_auth_failures_total",
        "counter",
        "requests refused at the edge, by reason (missing, invalid, forbidden, rate_limited)",
    ),
    MetricSpec(
        "paradeguard_realized_min_coverage",
        "gauge",
        "least coverage of the latest route from where the mission's vehicles are, by mission",
    ),
    MetricSpec(
        "paradeguard_planned_min_coverage",
        "gauge",
        "least coverage the mission's latest plan promised, by mission",
    ),
    MetricSpec(
        "paradeguard_coverage_below_plan_seconds_total",
        "counter",
        "seconds the realized least coverage was under 98 % of the plan's, by mission",
    ),
    MetricSpec(
        "paradeguard_coverage_unseen_seconds_total",
        "counter",
        "seconds some route point was seen by no vehicle, by mission",
    ),
    MetricSpec(
        "paradeguard_guards_kept",
        "gauge",
        "guards the mission's fleet can hold to the relief horizon, by mission",
    ),
    MetricSpec(
        "paradeguard_relief_short",
        "gauge",
        "1 when the mission's fleet cannot keep its plan's guards to the horizon, by mission",
    ),
    MetricSpec(
        "paradeguard_vehicle_remaining_seconds",
        "gauge",
        "usable battery seconds to the landing reserve, by vehicle",
    ),
    MetricSpec(
        "paradeguard_store_errors_total",
        "counter",
        "database operations refused (read-only, disk full, I/O, locked), answered 503",
    ),
)

LabelKey = tuple[tuple[str, str], ...]


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(key: LabelKey, extra: Mapping[str, str] | None = None) -> str:
    pairs = list(key) + sorted((extra or {}).items())
    if not pairs:
        return ""
    return "{" + ",".join(f'{name}="{_escape(value)}"' for name, value in pairs) + "}"


def _number(value: float) -> str:
    return repr(float(value)) if value != int(value) else str(int(value))


class Metrics:
    """A thread-safe registry of the metrics in :data:`METRICS`."""

    def __init__(self, specs: tuple[MetricSpec, ...] = METRICS) -> None:
        self._specs = {spec.name: spec for spec in specs}
        self._lock = threading.Lock()
        self._values: dict[str, dict[LabelKey, float]] = {name: {} for name in self._specs}
        self._sums: dict[str, dict[LabelKey, float]] = {name: {} for name in self._specs}

    def _spec(self, name: str, kind: str) -> MetricSpec:
        spec = self._specs.get(name)
        if spec is None or spec.kind != kind:
            raise KeyError(f"{name} is not a declared {kind}")
        return spec

    def inc(self, name: str, amount: float = 1.0, **labels: str) -> None:
        """Add ``amount`` (>= 0) to counter ``name`` with ``labels``."""
        self._spec(name, "counter")
        if amount < 0:
            raise ValueError(f"{name}: a counter cannot decrease (amount {amount})")
        key = tuple(sorted(labels.items()))
        with self._lock:
            series = self._values[name]
            series[key] = series.get(key, 0.0) + amount

    def set(self, name: str, value: float, **labels: str) -> None:
        """Set gauge ``name`` with ``labels`` to ``value``."""
        self._spec(name, "gauge")
        key = tuple(sorted(labels.items()))
        with self._lock:
            self._values[name][key] = float(value)

    def observe(self, name: str, value: float, **labels: str) -> None:
        """Record one observation of summary ``name`` (exported as ``_count`` and ``_sum``)."""
        self._spec(name, "summary")
        key = tuple(sorted(labels.items()))
        with self._lock:
            counts = self._values[name]
            counts[key] = counts.get(key, 0.0) + 1.0
            sums = self._sums[name]
            sums[key] = sums.get(key, 0.0) + value

    def value(self, name: str, **labels: str) -> float:
        """Current value of a counter series (the count, for a summary); 0 if never touched."""
        key = tuple(sorted(labels.items()))
        with self._lock:
            return self._values[name].get(key, 0.0)

    def render(self) -> str:
        """The Prometheus text exposition of every metric."""
        lines: list[str] = []
        with self._lock:
            for name, spec in self._specs.items():
                lines.append(f"# HELP {name} {spec.help}")
                lines.append(f"# TYPE {name} {spec.kind}")
                series = self._values[name]
                if spec.kind == "summary":
                    for key in sorted(series):
                        sum_ = self._sums[name][key]
                        lines.append(f"{name}_count{_labels(key)} {_number(series[key])}")
                        lines.append(f"{name}_sum{_labels(key)} {_number(sum_)}")
                else:
                    for key in sorted(series):
                        lines.append(f"{name}{_labels(key)} {_number(series[key])}")
        return "\n".join(lines) + "\n"
