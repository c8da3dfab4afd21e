"""The store's coverage history: one row per mission per UTC minute of realized coverage.

A mix-in of :class:`service.store.Store` (it uses the store's connection, lock and fault
handling); the rows come from :class:`service.coverage_monitor.CoverageMonitor`. A minute
stored twice (a restart inside the minute) keeps both rows: each covers the seconds its
service observed.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any


@dataclass(frozen=True)
class CoverageMinute:
    """How one mission was covered during one minute (time-weighted over ``observed_s``)."""

    mission_id: int
    minute: datetime
    observed_s: float
    realized_min_mean: float
    realized_min_low: float
    planned_min_mean: float
    ratio_mean: float | None
    below_plan_s: float
    unseen_s: float


class CoverageHistory:
    """``coverage_minutes`` rows (schema v3)."""

    def _write(self) -> AbstractContextManager[sqlite3.Connection]:  # provided by Store
        raise NotImplementedError

    def _read(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        raise NotImplementedError

    def add_coverage_minute(self, row: CoverageMinute) -> None:
        """Store one minute of one mission.

        Raises
        ------
        service.errors.UnavailableError
            The database cannot be written now.
        """
        with self._write() as conn:
            conn.execute(
                "INSERT INTO coverage_minutes (mission_id, minute, observed_s,"
                " realized_min_mean, realized_min_low, planned_min_mean, ratio_mean,"
                " below_plan_s, unseen_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    row.mission_id,
                    row.minute.astimezone(UTC).isoformat(),
                    row.observed_s,
                    row.realized_min_mean,
                    row.realized_min_low,
                    row.planned_min_mean,
                    row.ratio_mean,
                    row.below_plan_s,
                    row.unseen_s,
                ),
            )

    def coverage_minutes(
        self, mission_id: int, *, since: datetime | None = None, limit: int = 1440
    ) -> list[CoverageMinute]:
        """The mission's minutes, oldest first, from ``since`` (inclusive), at most ``limit``."""
        start = "" if since is None else since.astimezone(UTC).isoformat()
        rows = self._read(
            "SELECT * FROM coverage_minutes WHERE mission_id = ? AND minute >= ?"
            " ORDER BY minute, id LIMIT ?",
            (mission_id, start, limit),
        )
        return list(_minutes(rows))


def _minutes(rows: list[sqlite3.Row]) -> Iterator[CoverageMinute]:
    for r in rows:
        yield CoverageMinute(
            mission_id=int(r["mission_id"]),
            minute=datetime.fromisoformat(r["minute"]),
            observed_s=float(r["observed_s"]),
            realized_min_mean=float(r["realized_min_mean"]),
            realized_min_low=float(r["realized_min_low"]),
            planned_min_mean=float(r["planned_min_mean"]),
            ratio_mean=None if r["ratio_mean"] is None else float(r["ratio_mean"]),
            below_plan_s=float(r["below_plan_s"]),
            unseen_s=float(r["unseen_s"]),
        )
