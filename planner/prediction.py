r"""Where the parade will be: its instance at a later time, predicted from the route updates.

The service hears the parade's current route again and again. An *observation* is a polyline
``(p, 2)`` in ENU metres, ordered from the parade's tail to its head, with a timestamp in
seconds (any epoch, strictly increasing). From the observations so far, :class:`ParadeTrack`
predicts the *instance* (the polyline the parade occupies) at a later time ``t``.

Model
-----
The parade is two points walking forward along a path, its tail and its head, each at its own
constant speed (so it can grow while it forms and shrink once its head has arrived). Each
observation gives both ends' arc lengths along the path. Each end's speed :math:`v_e` is the
least-squares slope of its arc length over the observations of the last ``window_s`` seconds
(at least the last two), clipped to ``[0, max_speed_m_s]``: a parade does not walk back, so an
end located a little behind where it was (noise) lowers the estimate but never makes it
negative. From the latest observation's located ends :math:`s_e(t_n)`,

.. math::

    s_e(t) = s_e(t_n) + v_e \, \min\bigl(\max(t - t_n, 0), T_{\max}\bigr),
    \qquad e \in \{\text{tail}, \text{head}\},

with :math:`T_{\max}` = ``max_extrapolation_s`` and the tail kept at least
``min(min_length_m, observed length)`` behind the head. The instance is the path's stretch
between the two (:func:`planner.scenarios.route_stretch`), corners kept; the stretch the parade
occupies at some time in ``[t0, t1]`` is the one from the tail at ``t0`` to the head at ``t1``
(both ends only move forward).

The path is

* **the planned route**, when the mission knows it (the whole procession path, start to
  finish, length :math:`L`). Each observation's two ends are projected onto it. A route may pass
  near itself (a hairpin, a street walked twice, a loop), so an end is projected only onto the
  part of the route it can have reached since the previous observation: from ``backtrack_m``
  behind its previous position to ``max_speed_m_s * dt + backtrack_m`` ahead of it. Within those
  windows the pair (tail, head) minimises the two projection distances plus a quarter of the
  mismatch between their arc-length gap and the observation's own length (that tells the two
  legs of a hairpin apart, as the tail is on one of them), and on an exact tie the earlier
  pass. Predicted ends are clamped to ``[0, L]``: the head stops at the finish, and the tail
  walks on until the parade is ``min_length_m`` long.
* **the observed track**, without a planned route: the path the head has walked, made of each
  observation's part beyond the previous head (bridged by a straight line when the parade
  moved more than its length between two updates). The tail walks where the head has been,
  turns included, even when observations are coarse (a two-point ``[tail, head]`` polyline
  cuts a corner; the heads' track does not). Beyond the latest head the path goes straight on,
  along the direction of the latest observation's last ``heading_span_m`` metres. **It cannot
  know a turn ahead of the head**: a prediction past a corner the head has not reached runs
  straight on (into the block), off by about the distance walked since the corner. Arc lengths
  are then an odometer along that track (:meth:`ParadeTrack.ends_m`).

Stops
-----
An end whose latest observations, spanning at least ``stop_after_s``, all lie within
``stop_distance_m`` of its latest position has stopped: its speed is 0. When it walks again,
its speed is fitted only from the observations since it last stood (the old walking speed
would otherwise linger for a window, and the standing one would drag the new one down). A
fitted speed below ``stop_speed_m_s`` is 0 too. The parade is :attr:`ParadeTrack.stopped`
when both ends are; a parade whose head has reached the finish is not, while its tail walks in.

Fallbacks: the latest observation, unchanged (today's reactive behaviour)
-------------------------------------------------------------------------
* Fewer than two timed observations: one observation only, or a timestamp missing (an
  observation with ``t=None`` restarts the track: no speed can be measured across it).
* The latest observation is off the planned route (one of its ends farther than
  ``off_route_m`` from the whole route): a detour, or a wrong route. The next observation on
  the route starts afresh.

An observation on the route but outside its windows (a jump ahead faster than
``max_speed_m_s``, or back by more than ``backtrack_m``) is located on the whole route instead
and restarts the speed estimates, so predictions resume one update later. Without a route, an
observation farther from the previous head than the parade can have walked restarts the track.

Time and clock
--------------
Times are in the observations' clock, which is the client's: to ask for "now", map the
service's clock onto it (e.g. the latest timestamp plus the time elapsed since that update
arrived). A time before :attr:`ParadeTrack.latest_time` is taken as the latest time (the track
predicts, it does not replay the past), and one more than ``max_extrapolation_s`` after it as
that horizon, so a client that stops sending updates does not send the prediction running
down the route. Timestamps that do not increase are refused (:class:`PlannerInputError`
naming ``t``), not ignored: a repeated or reordered timestamp is a client bug the caller should
see; :meth:`ParadeTrack.observe` returns a new track, so the old one is still intact.

Failure modes
-------------
* A change of pace is followed with a lag of about ``window_s / 2`` (a stop within
  ``stop_after_s`` plus one update): until then the prediction overshoots or lags.
* A parade restarting mid-interval is first credited with the average pace since it stood,
  which is below its real pace, for one update.
* Without a route: no turn ahead of the head (above). On the report's route (legs of 115 to
  260 m), updates 10 to 60 s apart with 1 m of jitter, the head 60 s ahead is off by 31 m on
  average and 110 m at worst, against 1.1 and 3.4 m along the planned route (at 300 s: 390
  against 3.3 m); a planned route is worth giving. The heading is that of the latest
  observation's last ``heading_span_m``, so a jittered short last segment is smoothed but a
  fresh turn shorter than that span gives a direction between the two streets.
* With a route: a parade on a street walked twice, first seen there, is placed on the earlier
  pass.

Cost
----
:meth:`ParadeTrack.observe` projects two points onto the route segments inside the windows
(numpy, no shapely) and fits two lines through at most a window of observations: about
0.2 ms. :meth:`ParadeTrack.predict` and :meth:`ParadeTrack.union` are one
:func:`~planner.scenarios.route_stretch` (linear in the route's vertices): about 0.05 ms on
the report's route.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from planner.errors import PlannerInputError
from planner.route import validate_route
from planner.scenarios import route_stretch

__all__ = ["ParadeTrack", "PredictionOptions"]

FloatArray = npt.NDArray[np.float64]

_LENGTH_WEIGHT = 0.25
"""Cost per metre of mismatch between an (tail, head) arc gap and the observation's length."""

_EARLIER_PASS = 1e-4
"""Cost per metre of head arc length: breaks exact ties (a street walked twice) to the first."""

_MAX_CANDIDATES = 8
_MAX_FIXES = 512
_MIN_STRETCH_M = 1e-3


@dataclass(frozen=True)
class PredictionOptions:
    """Parameters of the parade model (see the module docstring for how they combine).

    Parameters
    ----------
    window_s
        Seconds of observations each end's speed is fitted over by least squares (at least the
        last two observations, however old). Longer smooths noise, shorter follows a change of
        pace sooner. Default 120 s: four updates at 30 s, two at 60 s.
    max_speed_m_s
        Upper bound of a speed estimate, and how far ahead of its previous position an end may
        be located (``max_speed_m_s * dt + backtrack_m``). A parade walks 1 to 1.5 m/s;
        default 3 m/s.
    stop_speed_m_s
        A fitted speed below this is 0 (a stop seen through noise). Default 0.1 m/s.
    stop_distance_m
        An end stands when its latest observations, spanning ``stop_after_s``, all lie within
        this of its latest position: about twice an observation's positional noise. Without a
        route it is also twice the least advance that extends the observed track (so a
        standing parade's jitter does not grow it). Default 3 m.
    stop_after_s
        How long an end must be seen standing to be stopped; at most ``window_s``. Default
        30 s (one update at 30 s, three at 10 s).
    backtrack_m
        How far behind its previous position an end may be located (noise, a client's route
        drawn a little short); also the slack added ahead. Default 10 m.
    off_route_m
        An observation with an end farther than this from the planned route is off it (the
        prediction falls back to the observation). Default 25 m (half a block).
    heading_span_m
        Without a route, the head goes straight on along the direction of the latest
        observation's last ``heading_span_m`` metres. Default 30 m.
    min_length_m
        The shortest the predicted parade gets (when its head waits at the finish), or the
        observed length if shorter. Default 10 m.
    max_extrapolation_s
        Predictions further than this after the latest observation are those at this
        horizon. Default 600 s.

    Raises
    ------
    PlannerInputError
        A parameter not finite and positive (``stop_speed_m_s``: not in
        ``[0, max_speed_m_s)``), or ``stop_after_s > window_s``; ``field`` names it.
    """

    window_s: float = 120.0
    max_speed_m_s: float = 3.0
    stop_speed_m_s: float = 0.1
    stop_distance_m: float = 3.0
    stop_after_s: float = 30.0
    backtrack_m: float = 10.0
    off_route_m: float = 25.0
    heading_span_m: float = 30.0
    min_length_m: float = 10.0
    max_extrapolation_s: float = 600.0

    def __post_init__(self) -> None:
        for name in (
            "window_s",
            "max_speed_m_s",
            "stop_distance_m",
            "stop_after_s",
            "backtrack_m",
            "off_route_m",
            "heading_span_m",
            "min_length_m",
            "max_extrapolation_s",
        ):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise PlannerInputError(name, f"must be finite and > 0, got {value}")
        stop = float(self.stop_speed_m_s)
        if not (math.isfinite(stop) and 0 <= stop < self.max_speed_m_s):
            raise PlannerInputError(
                "stop_speed_m_s", f"must be in [0, max_speed_m_s), got {self.stop_speed_m_s}"
            )
        if self.stop_after_s > self.window_s:
            raise PlannerInputError(
                "stop_after_s", f"must be <= window_s ({self.window_s}), got {self.stop_after_s}"
            )


# --------------------------------------------------------------------------------------------
# Paths with an arc-length coordinate, and projections onto windows of them.


@dataclass(frozen=True, eq=False)
class _Path:
    """A polyline ``(n, 2)`` and the arc length ``(n,)`` of each vertex; ``cum[0]`` is where the
    path starts (above 0 once the observed track has been trimmed behind the tail)."""

    points: FloatArray
    cum: FloatArray

    @staticmethod
    def of(points: FloatArray, start_m: float = 0.0) -> _Path:
        steps = np.hypot(*np.diff(points, axis=0).T)
        return _Path(points, start_m + np.concatenate(([0.0], np.cumsum(steps))))

    @property
    def start_m(self) -> float:
        return float(self.cum[0])

    @property
    def end_m(self) -> float:
        return float(self.cum[-1])

    def at(self, s: float) -> FloatArray:
        """The point at arc length ``s`` (clamped to the path), ``(2,)``."""
        return np.array(
            [np.interp(s, self.cum, self.points[:, 0]), np.interp(s, self.cum, self.points[:, 1])]
        )

    def candidates(self, point: FloatArray, lo: float, hi: float) -> tuple[FloatArray, FloatArray]:
        """Per segment, the point of its part within arc lengths ``[lo, hi]`` nearest to
        ``point``: their arc lengths and distances, ``(c,)`` each, ``c >= 1`` when
        ``start_m <= lo <= hi <= end_m``."""
        a = self.points[:-1]
        d = self.points[1:] - a
        length = np.maximum(self.cum[1:] - self.cum[:-1], 1e-12)
        lo_seg = np.maximum(self.cum[:-1], lo)
        hi_seg = np.minimum(self.cum[1:], hi)
        inside = lo_seg <= hi_seg
        along = np.einsum("ij,ij->i", point - a, d) / length
        s = np.clip(self.cum[:-1] + along, lo_seg, hi_seg)
        foot = a + ((s - self.cum[:-1]) / length)[:, None] * d
        dist = np.hypot(*(foot - point).T)
        return s[inside], dist[inside]

    def window(self, lo: float, hi: float) -> tuple[float, float]:
        lo = min(max(lo, self.start_m), self.end_m)
        return lo, min(max(hi, lo), self.end_m)

    def stretch(self, a: float, b: float) -> FloatArray:
        """``route_stretch`` between arc lengths ``a <= b`` (clamped, at least 1 mm long)."""
        a, b = self.window(a, b)
        if b - a < _MIN_STRETCH_M:
            b = min(a + _MIN_STRETCH_M, self.end_m)
            a = max(b - _MIN_STRETCH_M, self.start_m)
        return route_stretch(self.points, a - self.start_m, b - self.start_m)

    def appended(self, points: FloatArray) -> _Path:
        pts = np.vstack([self.points, points])
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.any(pts[1:] != pts[:-1], axis=1)
        return _Path.of(pts[keep], self.start_m)

    def extended(self, direction: FloatArray, length_m: float) -> _Path:
        end = self.points[-1] + direction * length_m
        return _Path(np.vstack([self.points, end]), np.append(self.cum, self.end_m + length_m))

    def trimmed(self, keep_from_m: float) -> _Path:
        """Without the segments wholly before ``keep_from_m`` (the observed track behind the
        oldest tail still needed is never walked again)."""
        k = int(np.searchsorted(self.cum, keep_from_m, side="right")) - 1
        k = min(max(k, 0), len(self.cum) - 2)
        return self if k == 0 else _Path(self.points[k:], self.cum[k:])


def _nearest(arcs: FloatArray, dists: FloatArray, spread_m: float) -> tuple[FloatArray, FloatArray]:
    order = np.argsort(dists, kind="stable")[:_MAX_CANDIDATES]
    order = order[dists[order] <= dists[order[0]] + spread_m]
    return arcs[order], dists[order]


def _locate(
    path: _Path,
    obs: _Path,
    head_window: tuple[float, float],
    tail_window: tuple[float, float],
    spread_m: float,
) -> tuple[float, float, float]:
    """``(tail_m, head_m, distance)`` of the observation on ``path``: each end within its
    window, the pair of the least cost (module docstring); ``distance`` is the farther end's."""
    ha, hd = _nearest(*path.candidates(obs.points[-1], *path.window(*head_window)), spread_m)
    ta, td = _nearest(*path.candidates(obs.points[0], *path.window(*tail_window)), spread_m)
    gap = ha[:, None] - ta[None, :]
    cost = (
        hd[:, None]
        + td[None, :]
        + _LENGTH_WEIGHT * np.abs(gap - obs.end_m)
        + _EARLIER_PASS * ha[:, None]
    )
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    head = float(ha[i])
    return min(float(ta[j]), head), head, float(max(hd[i], td[j]))


def _heading(obs: _Path, span_m: float) -> FloatArray:
    """Unit direction of the observation's last ``span_m`` metres, ``(2,)``."""
    d = obs.points[-1] - obs.at(obs.end_m - span_m)
    norm = float(np.hypot(*d))
    if norm < 1e-9:  # the last span_m loop back on themselves
        d = obs.points[-1] - obs.points[-2]
        norm = float(np.hypot(*d))
    out: FloatArray = d / norm
    return out


# --------------------------------------------------------------------------------------------
# Speeds.


@dataclass(frozen=True)
class _Fix:
    """One timed observation, located: its time and its ends' arc lengths."""

    t: float
    tail_m: float
    head_m: float


@dataclass(frozen=True)
class _Pace:
    """One end's speed estimate; ``stood_at`` is the latest time the end was seen standing."""

    speed_m_s: float = 0.0
    stopped: bool = False
    stood_at: float = -math.inf


def _estimate(times: FloatArray, arcs: FloatArray, stood_at: float, o: PredictionOptions) -> _Pace:
    n = len(times)
    if n < 2:
        return _Pace(0.0, False, stood_at)
    j = n - 1
    while j > 0 and abs(arcs[j - 1] - arcs[-1]) <= o.stop_distance_m:
        j -= 1
    if times[-1] - times[j] >= o.stop_after_s:
        return _Pace(0.0, True, float(times[-1]))
    recent = times >= times[-1] - o.window_s
    use = recent & (times > stood_at)
    if np.count_nonzero(use) < 2:
        use = recent & (times >= stood_at)
    if np.count_nonzero(use) < 2:
        use = np.arange(n) >= n - 2
    # centred on the latest time: timestamps may be Unix seconds, whose squares lose precision
    tc = times[use] - times[-1]
    tc = tc - tc.mean()
    ss = arcs[use]
    slope = float(tc @ (ss - ss.mean())) / float(tc @ tc)
    speed = min(max(slope, 0.0), o.max_speed_m_s)
    if speed < o.stop_speed_m_s:
        return _Pace(0.0, True, stood_at)
    return _Pace(speed, False, stood_at)


def _retain(fixes: tuple[_Fix, ...], window_s: float) -> tuple[_Fix, ...]:
    """The fixes within ``window_s`` of the latest, and the one before them."""
    latest = fixes[-1].t
    k = len(fixes) - 1
    while k > 0 and fixes[k - 1].t >= latest - window_s:
        k -= 1
    return fixes[max(k - 1, 0, len(fixes) - _MAX_FIXES) :]


def _time(t: Any, name: str) -> float:
    try:
        value = float(t)
    except (TypeError, ValueError):
        raise PlannerInputError(name, f"must be a number of seconds, got {t!r}") from None
    if not math.isfinite(value):
        raise PlannerInputError(name, f"must be finite, got {t!r}")
    return value


# --------------------------------------------------------------------------------------------
# The track.


class ParadeTrack:
    """What the observations so far say about the parade, and where it will be.

    Immutable: :meth:`observe` returns a new track and leaves this one as it was, so the
    service can keep one per mission, replace it on every route update, and read any snapshot
    from any task. To rebuild a track (after a restart), replay the stored updates in order
    with :meth:`from_observations`.

    Parameters
    ----------
    route
        The planned route, ``(R, 2)`` ENU metres from start to finish, or ``None`` when the
        mission does not know it (the observed track is used, see the module docstring).
    options
        Model parameters; ``None`` for the defaults of :class:`PredictionOptions`.

    Raises
    ------
    PlannerInputError
        A route of the wrong shape, with NaN/inf, or a single point (``field`` ``"route"``).

    Examples
    --------
    >>> route = np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 300.0]])
    >>> track = ParadeTrack(route)
    >>> for t in (0.0, 30.0, 60.0):
    ...     head = 100.0 + 1.3 * t
    ...     track = track.observe(t, [[head - 60.0, 0.0], [head, 0.0]])
    >>> round(track.speed_m_s, 3), track.predict(120.0)[-1].round(1).tolist()
    (1.3, [256.0, 0.0])
    """

    __slots__ = (
        "_count",
        "_ends",
        "_fixes",
        "_head",
        "_heading",
        "_latest",
        "_latest_time",
        "_on_route",
        "_options",
        "_route",
        "_tail",
        "_track",
    )

    _count: int
    _ends: tuple[float, float] | None
    _fixes: tuple[_Fix, ...]
    _head: _Pace
    _heading: FloatArray | None
    _latest: FloatArray | None
    _latest_time: float | None
    _on_route: bool
    _options: PredictionOptions
    _route: _Path | None
    _tail: _Pace
    _track: _Path | None

    def __init__(
        self, route: npt.ArrayLike | None = None, options: PredictionOptions | None = None
    ) -> None:
        planned = None
        if route is not None:
            points = validate_route(route, name="route")
            points.setflags(write=False)
            planned = _Path.of(points)
            planned.cum.setflags(write=False)
        _set(
            self,
            _count=0,
            _ends=None,
            _fixes=(),
            _head=_Pace(),
            _heading=None,
            _latest=None,
            _latest_time=None,
            _on_route=True,
            _options=PredictionOptions() if options is None else options,
            _route=planned,
            _tail=_Pace(),
            _track=None,
        )

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"ParadeTrack is immutable; {name} cannot be set (use observe)")

    @classmethod
    def from_observations(
        cls,
        observations: Iterable[tuple[float | None, npt.ArrayLike]],
        route: npt.ArrayLike | None = None,
        options: PredictionOptions | None = None,
    ) -> ParadeTrack:
        """The track after observing ``(t, polyline)`` pairs in order (see :meth:`observe`)."""
        track = cls(route, options)
        for t, polyline in observations:
            track = track.observe(t, polyline)
        return track

    # ---------------------------------------------------------------------------- observing

    def observe(self, t: float | None, polyline: npt.ArrayLike) -> ParadeTrack:
        """The track with one more observation.

        Parameters
        ----------
        t
            When the parade was there, seconds (any epoch, later than every earlier
            observation's), or ``None`` when unknown: the track then restarts from this
            observation and predicts it unchanged until two timed observations follow.
        polyline
            ``(p, 2)`` the parade's current route, ENU metres, from its tail to its head.

        Returns
        -------
        ParadeTrack
            A new track; this one is unchanged.

        Raises
        ------
        PlannerInputError
            ``polyline`` of the wrong shape, with NaN/inf, or a single point (``field``
            ``"polyline"``); ``t`` not finite, or not later than :attr:`latest_time`
            (``"t"``).
        """
        obs_points = validate_route(polyline, name="polyline")
        obs_points.setflags(write=False)
        when = None if t is None else _time(t, "t")
        if when is not None and self._latest_time is not None and not when > self._latest_time:
            raise PlannerInputError(
                "t", f"must increase: {when!r} s after an observation at {self._latest_time!r} s"
            )
        obs = _Path.of(obs_points)
        o = self._options
        prev = self._fixes[-1] if (self._fixes and when is not None) else None
        dt = 0.0 if prev is None or when is None else when - prev.t
        track: _Path | None = None
        heading: FloatArray | None = None
        restart = prev is None
        if self._route is not None:
            located = None
            if prev is not None:
                reach = o.max_speed_m_s * dt + o.backtrack_m
                located = _locate(
                    self._route,
                    obs,
                    (prev.head_m - o.backtrack_m, prev.head_m + reach),
                    (prev.tail_m - o.backtrack_m, prev.tail_m + reach),
                    o.off_route_m,
                )
            if located is None or located[2] > o.off_route_m:
                whole = (self._route.start_m, self._route.end_m)
                located = _locate(self._route, obs, whole, whole, o.off_route_m)
                restart = True
            if located[2] > o.off_route_m:
                return self._evolve(
                    _count=self._count + 1,
                    _ends=None,
                    _fixes=(),
                    _head=_Pace(),
                    _latest=obs_points,
                    _latest_time=when,
                    _on_route=False,
                    _tail=_Pace(),
                )
        else:
            track, located, restarted = self._follow(obs, prev, dt)
            restart = restart or restarted
            heading = _heading(obs, o.heading_span_m)
        tail_m, head_m = located[0], located[1]
        head, tail = _Pace(), _Pace()
        fixes: tuple[_Fix, ...] = ()
        if when is not None:
            fixes = _retain(
                (*(() if restart else self._fixes), _Fix(when, tail_m, head_m)), o.window_s
            )
            if not restart:
                times = np.array([f.t for f in fixes])
                heads = np.array([f.head_m for f in fixes])
                tails = np.array([f.tail_m for f in fixes])
                head = _estimate(times, heads, self._head.stood_at, o)
                tail = _estimate(times, tails, self._tail.stood_at, o)
        if track is not None:
            oldest_tail = min([tail_m, *(f.tail_m for f in fixes)])
            track = track.trimmed(oldest_tail - 2 * o.backtrack_m)
        return self._evolve(
            _count=self._count + 1,
            _ends=(tail_m, head_m),
            _fixes=fixes,
            _head=head,
            _heading=heading,
            _latest=obs_points,
            _latest_time=when,
            _on_route=True,
            _tail=tail,
            _track=track,
        )

    def _follow(
        self, obs: _Path, prev: _Fix | None, dt: float
    ) -> tuple[_Path, tuple[float, float, float], bool]:
        """Without a route: the observed track extended by ``obs``, ``obs`` located on it, and
        whether the track restarted."""
        o = self._options
        track = self._track
        if prev is None or track is None:
            return obs, (0.0, obs.end_m, 0.0), True
        reach = o.max_speed_m_s * dt + o.backtrack_m
        arcs, dists = obs.candidates(track.points[-1], 0.0, obs.end_m)
        k = int(np.argmin(dists))
        q, gap = float(arcs[k]), float(dists[k])
        if gap > reach:
            # Nowhere the parade can have walked to: a new street, or a corrected route.
            return obs, (0.0, obs.end_m, 0.0), True
        head_window = (prev.head_m - o.backtrack_m, track.end_m)
        if obs.end_m - q > o.stop_distance_m / 2:
            # Only the ground beyond the old head is new. The point at q itself is skipped: the
            # jog from the old head to it is lateral noise that would add to the odometer.
            new = obs.points if q <= 1e-9 else obs.points[obs.cum > q + 1e-9]
            track = track.appended(new)
            head_window = (track.end_m, track.end_m)
        tail_window = (prev.tail_m - o.backtrack_m, prev.tail_m + reach)
        return track, _locate(track, obs, head_window, tail_window, o.off_route_m), False

    def _evolve(self, **changes: object) -> ParadeTrack:
        new = object.__new__(ParadeTrack)
        _set(new, **{name: getattr(self, name) for name in self.__slots__})
        _set(new, **changes)
        return new

    # --------------------------------------------------------------------------- predicting

    def ends_m(self, t: float) -> tuple[float, float]:
        """Predicted arc lengths ``(tail_m, head_m)`` at time ``t``, ``tail_m <= head_m``.

        Along the planned route (the same coordinate as :class:`planner.route.RouteGrid` of the
        route, so ``RouteGrid(route).stretch(*track.ends_m(t))`` is the instance on the
        route's own grid), or without one along the observed track's odometer (only
        differences mean something). Without a prediction (:attr:`predictive` false), the
        latest observation's located ends.

        Raises
        ------
        PlannerInputError
            ``t`` not finite (``"t"``); no located observation (``"observations"``: none yet,
            or the latest is off the planned route).
        """
        when = _time(t, "t")
        if self._ends is None:
            raise PlannerInputError("observations", "no observation located yet")
        if not self.predictive:
            return self._ends
        o = self._options
        fix = self._fixes[-1]
        dt = min(max(when - fix.t, 0.0), o.max_extrapolation_s)
        head = fix.head_m + self._head.speed_m_s * dt
        if self._route is not None:
            head = min(head, self._route.end_m)
        tail = fix.tail_m + self._tail.speed_m_s * dt
        tail = min(tail, head - min(o.min_length_m, fix.head_m - fix.tail_m))
        return tail, head

    def predict(self, t: float) -> FloatArray:
        """The instance at time ``t``: ``(p, 2)`` ENU metres, tail to head.

        A stretch of the planned route (or of the observed track, straight on past its head)
        between :meth:`ends_m`; the latest observation unchanged without a prediction
        (:attr:`predictive` false).

        Raises
        ------
        PlannerInputError
            ``t`` not finite (``"t"``), no observation yet (``"observations"``).
        """
        when = _time(t, "t")
        if not self.predictive:
            return self._latest_copy()
        tail, head = self.ends_m(when)
        return self._path_to(head).stretch(tail, head)

    def instances(self, times: Iterable[float]) -> list[FloatArray]:
        """:meth:`predict` at each of ``times``: a list of ``(p_i, 2)`` polylines."""
        return [self.predict(t) for t in times]

    def union(self, t0: float, t1: float) -> FloatArray:
        """The stretch the parade occupies at some time in ``[t0, t1]``, ``(p, 2)``.

        From the tail at ``t0`` to the head at ``t1`` along the planned route or the
        observed track (both ends only move forward, so this is the union of the instances);
        the latest observation without a prediction.

        Raises
        ------
        PlannerInputError
            A time not finite (``"t0"``/``"t1"``), ``t1 < t0`` (``"t1"``), no observation yet
            (``"observations"``).
        """
        start, end = _time(t0, "t0"), _time(t1, "t1")
        if end < start:
            raise PlannerInputError("t1", f"must be >= t0 ({start}), got {end}")
        if not self.predictive:
            return self._latest_copy()
        tail = self.ends_m(start)[0]
        head = self.ends_m(end)[1]
        return self._path_to(head).stretch(tail, head)

    def _path_to(self, head_m: float) -> _Path:
        if self._route is not None:
            return self._route
        assert self._track is not None and self._heading is not None
        beyond = head_m - self._track.end_m
        if beyond <= 0.0:
            return self._track
        return self._track.extended(self._heading, beyond + 1.0)

    def _latest_copy(self) -> FloatArray:
        if self._latest is None:
            raise PlannerInputError("observations", "the track has no observation yet")
        return self._latest.copy()

    # --------------------------------------------------------------------------- estimates

    @property
    def options(self) -> PredictionOptions:
        """The model's parameters."""
        return self._options

    @property
    def route(self) -> FloatArray | None:
        """The planned route ``(R, 2)`` (consecutive duplicate vertices dropped), read-only."""
        return None if self._route is None else self._route.points

    @property
    def observations(self) -> int:
        """How many observations this track has seen in all."""
        return self._count

    @property
    def latest(self) -> FloatArray | None:
        """The latest observation ``(p, 2)`` (read-only), ``None`` before the first."""
        return self._latest

    @property
    def latest_time(self) -> float | None:
        """The latest observation's time, ``None`` before the first or when it had none."""
        return self._latest_time

    @property
    def on_route(self) -> bool:
        """Whether the latest observation lies on the planned route (always, without one)."""
        return self._on_route

    @property
    def predictive(self) -> bool:
        """Whether predictions differ from the latest observation: two timed observations
        located in a row (on the route, when there is one)."""
        return len(self._fixes) >= 2

    @property
    def speed_m_s(self) -> float:
        """The head's speed along the path, m/s, in ``[0, max_speed_m_s]`` (0 when stopped or
        not :attr:`predictive`)."""
        return self._head.speed_m_s if self.predictive else 0.0

    @property
    def tail_speed_m_s(self) -> float:
        """The tail's speed along the path, m/s (as :attr:`speed_m_s`)."""
        return self._tail.speed_m_s if self.predictive else 0.0

    @property
    def stopped(self) -> bool:
        """Whether both ends stand. False when not :attr:`predictive` (an unknown pace is not
        a stop): plan reactively when ``not track.predictive or track.stopped``."""
        return self.predictive and self._head.stopped and self._tail.stopped

    def __repr__(self) -> str:
        mode = "route" if self._route is not None else "track"
        return (
            f"ParadeTrack({mode}, observations={self._count}, predictive={self.predictive}, "
            f"speed_m_s={self.speed_m_s:.2f}, stopped={self.stopped})"
        )


def _set(track: ParadeTrack, **values: object) -> None:
    for name, value in values.items():
        object.__setattr__(track, name, value)
