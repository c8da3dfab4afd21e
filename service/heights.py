"""Building heights from OpenStreetMap-style tags: ``height``, ``building:height``, levels.

One function serves both the OSM importer (``paradeguard buildings``) and the mission API,
which accepts what such exports contain.

Rules
-----
* ``height`` (then ``building:height``, an older spelling) is a length: a number in metres,
  optionally with a unit -- ``"12"``, ``"12 m"``, ``"12.5m"``, ``"12,5"`` (decimal comma),
  ``"40 ft"``, ``"40'"``, ``"12'6\\""`` (feet and inches). A value that is not a positive
  finite length is ignored (the next source is tried) and reported, never guessed.
* Otherwise ``building:levels`` (plus ``roof:levels``, which OSM counts apart) times the storey
  height (default :data:`STOREY_M`).
* Otherwise the height is unknown (``None``): the mission's policy decides (occlude every
  sight line, or an assumed height).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

__all__ = ["STOREY_M", "HeightSource", "ResolvedHeight", "parse_length_m", "resolve_height"]

#: Storey height used for ``building:levels``, metres (a common figure for European
#: city-centre buildings; per mission ``storey_height_m``).
STOREY_M = 3.0
#: Largest height accepted, metres (taller than any building).
MAX_HEIGHT_M = 1000.0

#: Where a height came from. ``"parts"`` is never returned by :func:`resolve_height`: the OSM
#: importer gives it to an outline with no height of its own that takes its tallest part's.
HeightSource = Literal["height", "building:height", "levels", "parts", "unknown"]

_FEET_INCHES = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*'\s*(?:(\d+(?:\.\d+)?)\s*(?:\"|''))?\s*$")
_NUMBER_UNIT = re.compile(r"^\s*([-+]?\d+(?:[.,]\d+)?|[-+]?[.,]\d+)\s*([a-zA-Z]*)\s*$")
_UNITS_M = {
    "": 1.0,
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "ft": 0.3048,
    "feet": 0.3048,
    "foot": 0.3048,
    "cm": 0.01,
    "km": 1000.0,
}


def parse_length_m(value: object) -> float:
    """A length in metres from a number or an OSM length string.

    Raises
    ------
    ValueError
        Not a length (unknown unit, not a number), not finite, not ``> 0`` or above
        :data:`MAX_HEIGHT_M`.
    """
    if isinstance(value, bool):
        raise ValueError(f"not a length: {value!r}")
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str):
        fi = _FEET_INCHES.match(value)
        if fi:
            out = float(fi.group(1)) * 0.3048 + float(fi.group(2) or 0) * 0.0254
        else:
            nu = _NUMBER_UNIT.match(value)
            if not nu or nu.group(2).lower() not in _UNITS_M:
                raise ValueError(f"not a length: {value!r}")
            out = float(nu.group(1).replace(",", ".")) * _UNITS_M[nu.group(2).lower()]
    else:
        raise ValueError(f"not a length: {value!r}")
    if not math.isfinite(out) or out <= 0 or out > MAX_HEIGHT_M:
        raise ValueError(f"must be a length > 0 and <= {MAX_HEIGHT_M:g} m, got {value!r}")
    return out


def _levels(value: object) -> float:
    if isinstance(value, bool):
        raise ValueError(f"not a level count: {value!r}")
    try:
        out = float(str(value).replace(",", ".")) if isinstance(value, str) else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"not a level count: {value!r}") from None
    if not math.isfinite(out) or out < 0 or out > 300:
        raise ValueError(f"not a level count: {value!r}")
    return out


@dataclass(frozen=True)
class ResolvedHeight:
    """A building's height and where it came from.

    Attributes
    ----------
    height_m
        Metres above ground, or ``None`` when unknown.
    source
        The tag it came from (``"levels"`` for levels x storey height), or ``"unknown"``.
    ignored
        ``tag: reason`` for every tag present that could not be used.
    """

    height_m: float | None
    source: HeightSource
    ignored: tuple[str, ...] = ()


def resolve_height(tags: Mapping[str, object], storey_m: float = STOREY_M) -> ResolvedHeight:
    """A building's height from its tags (see the module docstring for the order)."""
    ignored: list[str] = []
    for key in ("height", "building:height"):
        if tags.get(key) is None:
            continue
        try:
            return ResolvedHeight(parse_length_m(tags[key]), key, tuple(ignored))
        except ValueError as exc:
            ignored.append(f"{key}: {exc}")
    if tags.get("building:levels") is not None:
        try:
            levels = _levels(tags["building:levels"])
            if tags.get("roof:levels") is not None:
                levels += _levels(tags["roof:levels"])
            if levels > 0:
                return ResolvedHeight(levels * storey_m, "levels", tuple(ignored))
            ignored.append("building:levels: 0 levels")
        except ValueError as exc:
            ignored.append(f"building:levels: {exc}")
    return ResolvedHeight(None, "unknown", tuple(ignored))
