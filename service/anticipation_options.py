"""A mission's ``anticipation``: how far ahead of the parade the service plans.

``mode``
    ``"ahead"`` (default): the parade's progress is estimated from the route updates'
    ``properties.timestamp`` (and the mission's ``planned_route`` when given), and each plan is
    for where the parade will be while the vehicles can serve it: the stretch it occupies from
    ``lead_s`` to ``lead_s + hold_s`` seconds after the update, re-planned every ``replan_s``
    between updates (trigger ``predicted``). Updates without a timestamp, a single update and a
    stopped parade fall back to the reactive plan. ``"reactive"``: every plan is for the route
    as posted (the report's loop).
``lead_s``
    Seconds from an update to when the vehicles are expected on station; ``null`` (default):
    estimated per plan from the vehicles' flight times to the guards they are assigned.
``hold_s``
    Seconds a plan must serve the parade after the vehicles arrive (the union of the instances
    over that time is what it maximises the least coverage of).
``replan_s``
    Seconds between predicted re-plans while no update arrives; 0 = only on updates.
``move_cost``
    What a plan ahead charges for each drone it moves, as a share of the current guards'
    value over the horizon (:mod:`planner.relocation`): a move must pay for what its flight
    does not model (turns, command round trips, a climb to a transit layer). 0 = move for any
    gain. On the simulated fleet 0.03 did better than 0.01 in the report's city (realized /
    best 0.77 against 0.71), 0.01 better in Munich (0.65 against 0.57) -- single 5-minute
    runs, two runs of one setting in Munich differed by 0.11 -- so the default is between.
    ``stay_margin``, this field's name before the relocation search, is read as it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class AnticipationOptions(BaseModel):
    """See the module docstring."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    mode: Literal["ahead", "reactive"] = "ahead"
    lead_s: float | None = Field(default=None, ge=0.0, le=600.0)
    hold_s: float = Field(default=20.0, ge=0.0, le=600.0)
    replan_s: float = Field(default=10.0, ge=0.0, le=600.0)
    move_cost: float = Field(default=0.02, ge=0.0, le=1.0)

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        """Missions stored with ``stay_margin`` load with it as ``move_cost``."""
        if isinstance(data, dict) and "stay_margin" in data:
            if "move_cost" in data:
                raise ValueError("stay_margin is move_cost's old name: give move_cost only")
            data = {**data, "move_cost": data["stay_margin"]}
            del data["stay_margin"]
        return data


class PlannedFor(BaseModel):
    """Which stretch and time a plan (and each of its guards) is for: ``mode`` ``ahead``
    (the union of the predicted instances from ``from`` to ``until``, parade clock) or
    ``reactive`` (the route as posted; ``from`` is its timestamp when it had one)."""

    model_config = ConfigDict(populate_by_name=True)

    mode: Literal["ahead", "reactive"]
    from_: str | None = Field(default=None, alias="from", description="RFC 3339, parade clock")
    until: str | None = Field(default=None, description="RFC 3339, parade clock")
    lead_s: float | None = Field(default=None, description="flight time assumed, seconds")
    speed_m_s: float | None = Field(default=None, description="the parade's estimated speed")
