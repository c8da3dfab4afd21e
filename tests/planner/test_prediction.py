"""The parade predictor: turns ahead on a planned route, stops, the observed track, noise,
hairpins, fallbacks, bad input, and a property test on random routes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from planner.errors import PlannerInputError
from planner.prediction import ParadeTrack, PredictionOptions
from planner.scenarios import polyline_length, route_stretch

# A 300 m street east, a 90-degree turn, 300 m north.
TURN = np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 300.0]])


def walked(
    route: np.ndarray,
    times: list[float],
    head_m: list[float],
    length_m: float,
    *,
    jitter_m: float = 0.0,
    seed: int = 0,
) -> list[tuple[float, np.ndarray]]:
    """Observations of a parade whose head is at ``head_m[i]`` at ``times[i]``, each vertex
    jittered uniformly by up to ``jitter_m`` in x and y."""
    rng = np.random.default_rng(seed)
    out = []
    for t, head in zip(times, head_m, strict=True):
        poly = route_stretch(route, max(head - length_m, 0.0), head)
        out.append((t, poly + rng.uniform(-jitter_m, jitter_m, poly.shape)))
    return out


def test_the_prediction_goes_round_the_turn_ahead() -> None:
    """At 1.3 m/s on the first leg, 60 s later the head is 33 m up the second leg, and the
    union of now and then covers the corner; Unix-epoch timestamps lose no precision."""
    epoch = 1.7e9
    times = [epoch + 30.0 * k for k in range(6)]
    heads = [60.0 + 1.3 * (t - epoch) for t in times]  # 255 m at the latest
    track = ParadeTrack.from_observations(walked(TURN, times, heads, 80.0), route=TURN)
    now = times[-1]
    assert track.predictive and not track.stopped
    assert track.speed_m_s == pytest.approx(1.3, abs=1e-6)
    assert track.tail_speed_m_s == pytest.approx(1.3, abs=1e-6)
    assert track.latest_time == now
    ahead = track.predict(now + 60.0)
    assert ahead[-1] == pytest.approx([300.0, 33.0], abs=1e-3)  # arc 255 + 78 = 333
    assert ahead[0] == pytest.approx([253.0, 0.0], abs=1e-3)
    assert [300.0, 0.0] in ahead.tolist()  # the corner kept as a vertex
    assert polyline_length(ahead) == pytest.approx(80.0, abs=1e-3)
    assert track.ends_m(now + 60.0) == pytest.approx((253.0, 333.0), abs=1e-3)
    union = track.union(now, now + 60.0)
    assert union[0] == pytest.approx([175.0, 0.0], abs=1e-3)
    assert union[-1] == pytest.approx([300.0, 33.0], abs=1e-3)
    assert [300.0, 0.0] in union.tolist()
    assert polyline_length(union) == pytest.approx(333.0 - 175.0, abs=1e-3)
    # several times at once; a time before the latest is the latest, a far one the horizon
    heads_seen = np.array([i[-1] for i in track.instances([now - 100.0, now, now + 30.0])])
    assert heads_seen == pytest.approx(np.array([[255.0, 0.0], [255.0, 0.0], [294.0, 0.0]]))


def test_the_head_stops_at_the_finish_and_the_tail_walks_in() -> None:
    """Long after the head has reached the end, the parade is min_length_m long there."""
    times = [30.0 * k for k in range(4)]
    track = ParadeTrack.from_observations(
        walked(TURN, times, [400.0 + 1.3 * t for t in times], 80.0), route=TURN
    )
    late = track.predict(times[-1] + 500.0)
    assert late[-1] == pytest.approx([300.0, 300.0])
    assert late[0] == pytest.approx([300.0, 290.0])  # the default min_length_m, 10 m
    assert track.union(times[-1], times[-1] + 500.0)[0] == pytest.approx([300.0, 137.0])


def test_a_stop_stops_the_prediction_and_a_restart_moves_it() -> None:
    """Walking at 1.3 m/s, standing from t = 135 to 285 s, walking again, seen every 30 s
    with 1 m of jitter: the prediction stands once the stop is seen, and walks again."""
    route = np.array([[0.0, 0.0], [2000.0, 0.0]])

    def head(t: float) -> float:
        return 100.0 + 1.3 * (min(t, 135.0) + max(t - 285.0, 0.0))

    times = [30.0 * k for k in range(16)]
    for seed in range(5):
        track = ParadeTrack(route)
        for t, poly in walked(
            route, times, [head(t) for t in times], 60.0, jitter_m=1.0, seed=seed
        ):
            track = track.observe(t, poly)
            assert 0.0 <= track.speed_m_s <= 3.0
            ahead = track.ends_m(t + 60.0)[1]
            if 180.0 <= t <= 270.0:  # a stationary update 30 s after another
                assert track.stopped and track.speed_m_s == 0.0
                assert abs(ahead - head(135.0)) <= 1.5  # no overshoot beyond the jitter
            if t == 150.0:  # half the interval walked: not yet seen as a stop
                assert not track.stopped
                assert ahead <= head(150.0) + 1.3 * 60.0 + 1.5
            if t >= 300.0:
                assert not track.stopped and track.speed_m_s > 0.5
            if t >= 330.0:  # fitted from the walking updates only
                assert track.speed_m_s == pytest.approx(1.3, rel=0.1)
                assert abs(ahead - head(t + 60.0)) <= 8.0


def test_without_a_route_the_head_goes_straight_on() -> None:
    """On a straight street 30 degrees north of east, the head is extrapolated straight on at
    the measured pace, the tail behind it on the same line."""
    u = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    origin = np.array([50.0, -20.0])
    track = ParadeTrack()
    for k in range(5):
        t = 20.0 * k
        head = 100.0 + 1.3 * t
        track = track.observe(t, [origin + (head - 70.0) * u, origin + head * u])
    assert track.speed_m_s == pytest.approx(1.3, abs=1e-6)
    ahead = track.predict(80.0 + 100.0)
    assert ahead[-1] == pytest.approx(origin + (204.0 + 130.0) * u, abs=1e-6)
    assert ahead[0] == pytest.approx(origin + (134.0 + 130.0) * u, abs=1e-6)
    assert polyline_length(ahead) == pytest.approx(70.0, abs=1e-6)
    assert track.route is None and track.on_route
    # past max_extrapolation_s (600 s) the prediction waits for news
    assert track.predict(80.0 + 1e4)[-1] == pytest.approx(origin + (204.0 + 780.0) * u)


def test_without_a_route_the_tail_follows_the_observed_turn() -> None:
    """East to a corner at (200, 0), then north: the predicted tail walks round the corner
    the head took, and the head goes straight on north."""
    path = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 500.0]])
    times = [20.0 * k for k in range(8)]
    heads = [280.0 - 1.3 * (times[-1] - t) for t in times]  # 280 m (80 m north) at the latest
    track = ParadeTrack.from_observations(walked(path, times, heads, 100.0))
    now = times[-1]
    soon = track.predict(now + 10.0)  # tail at arc 193: still before the corner
    assert soon[0] == pytest.approx([193.0, 0.0], abs=1e-6)
    assert soon[1] == pytest.approx([200.0, 0.0], abs=1e-6)
    assert soon[-1] == pytest.approx([200.0, 93.0], abs=1e-6)
    later = track.predict(now + 60.0)  # tail at arc 258: round the corner
    assert later[0] == pytest.approx([200.0, 58.0], abs=1e-6)
    assert later[-1] == pytest.approx([200.0, 158.0], abs=1e-6)
    assert [200.0, 0.0] not in later.tolist()  # the corner is behind the tail


def test_without_a_route_coarse_observations_still_give_the_heads_track() -> None:
    """Observations that are only [tail, head] chords cut the corner; the tail's predicted path
    is where the heads were seen, which passes the corner."""
    path = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 500.0]])
    times = [10.0 * k for k in range(20)]
    heads = [280.0 - 1.3 * (times[-1] - t) for t in times]
    chords = [(t, poly[[0, -1]]) for t, poly in walked(path, times, heads, 100.0)]
    track = ParadeTrack.from_observations(chords)
    latest = chords[-1][1]
    corner = Point(200.0, 0.0)
    assert LineString(latest).distance(corner) > 15.0  # the latest chord cuts the corner
    soon = track.predict(times[-1] + 10.0)
    assert LineString(soon).distance(corner) < 5.0
    later = track.predict(times[-1] + 30.0)  # the tail 19 m north of the corner
    assert later[0] == pytest.approx([200.0, 19.0], abs=4.0)


@pytest.mark.parametrize("planned", [True, False])
def test_jitter_and_irregular_updates_give_the_speed_within_ten_percent(planned: bool) -> None:
    """1 m of jitter on every vertex, updates 10 to 60 s apart: after four updates the speed is
    within 10 % of 1.3 m/s, and it is never negative."""
    angle = math.radians(-20.0)
    route = np.array([[0.0, 0.0], [4000.0 * math.cos(angle), 4000.0 * math.sin(angle)]])
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        times = np.cumsum(rng.uniform(10.0, 60.0, 15)).tolist()
        heads = [80.0 + 1.3 * t for t in times]
        track = ParadeTrack(route if planned else None)
        obs = walked(route, times, heads, 80.0, jitter_m=1.0, seed=seed)
        for k, (t, poly) in enumerate(obs):
            track = track.observe(t, poly)
            assert track.speed_m_s >= 0.0 and track.tail_speed_m_s >= 0.0
            if k >= 4:
                assert track.speed_m_s == pytest.approx(1.3, rel=0.1)
                assert not track.stopped


def test_standing_in_jitter_is_a_stop_never_a_negative_speed() -> None:
    """A parade that stands still for an hour, seen with 1 m of jitter every 10 to 60 s, is
    stopped with speed 0 (never below), and its prediction stays within the jitter (without a
    route, the jitter does not make the observed track creep on)."""
    for planned in (True, False):
        rng = np.random.default_rng(7)
        times = np.cumsum(rng.uniform(10.0, 60.0, 100)).tolist()
        obs = walked(TURN, times, [150.0] * len(times), 60.0, jitter_m=1.0, seed=3)
        track = ParadeTrack(TURN if planned else None)
        first_head = None
        for k, (t, poly) in enumerate(obs):
            track = track.observe(t, poly)
            assert track.speed_m_s == 0.0 and track.tail_speed_m_s == 0.0
            if k >= 1 and t - times[0] >= 30.0:
                assert track.stopped
                assert track.predict(t + 300.0)[-1] == pytest.approx([150.0, 0.0], abs=1.5)
            head_m = track.ends_m(t)[1]
            first_head = head_m if first_head is None else first_head
            assert abs(head_m - first_head) <= 2.0


def test_a_step_back_within_the_noise_is_no_speed_at_all() -> None:
    """Seen 1 m behind 10 s later (too soon for a stop), the parade gets speed 0, not
    -0.1 m/s, and its prediction does not walk back."""
    for route in (TURN, None):
        track = ParadeTrack(route).observe(0.0, route_stretch(TURN, 40.0, 100.0))
        track = track.observe(10.0, route_stretch(TURN, 39.0, 99.0))
        assert track.predictive
        assert track.speed_m_s == 0.0 and track.tail_speed_m_s == 0.0
        assert track.ends_m(100.0) == track.ends_m(10.0)


def test_a_hairpin_keeps_each_end_on_its_own_leg() -> None:
    """Two legs 4 m apart, joined by a U-turn: every observed end is drawn 3 m towards the
    other leg, so it is nearer the wrong one; each is still located on its own."""
    route = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 4.0], [0.0, 4.0]])
    line = LineString(route)
    times = [20.0 * k for k in range(12)]
    heads = [80.0 + 1.3 * t for t in times]  # 80 m on leg 1 to 366 m, far down leg 2

    def pushed(p: np.ndarray) -> np.ndarray:
        if p[0] >= 199.0:  # on the U-turn itself: no other leg to be near
            return p
        out: np.ndarray = p + np.array([0.0, 3.0 if p[1] < 2.0 else -3.0])
        return out

    track = ParadeTrack(route)
    naive_wrong = 0
    for t, head in zip(times, heads, strict=True):
        poly = route_stretch(route, head - 60.0, head)
        poly[0], poly[-1] = pushed(poly[0]), pushed(poly[-1])
        track = track.observe(t, poly)
        tail_m, head_m = track.ends_m(t)
        assert head_m == pytest.approx(head, abs=1e-6)
        assert tail_m == pytest.approx(head - 60.0, abs=1e-6)
        naive_wrong += abs(line.project(Point(poly[-1])) - head) > 10.0
        if not track.predictive:
            continue
        ahead = track.predict(t + 20.0)[-1]
        expected = route_stretch(route, head - 34.0, head + 26.0)[-1]
        assert ahead == pytest.approx(expected, abs=1e-3)
    assert naive_wrong >= 8  # nearest-point projection would have jumped legs


def test_a_block_walked_twice_is_followed_onto_the_second_lap() -> None:
    """Round a 100 x 60 m block twice: the second lap's streets are the first lap's, so only
    the previous position tells them apart (the first observation alone picks the first)."""
    lap = [[0.0, 0.0], [100.0, 0.0], [100.0, 60.0], [0.0, 60.0]]
    route = np.array([*lap, *lap])  # 540 m: a lap of 320 m, then three sides again
    times = [20.0 * k for k in range(17)]
    heads = [60.0 + 1.3 * t for t in times]  # to 476 m, on the second lap
    track = ParadeTrack(route)
    for (t, poly), head in zip(walked(route, times, heads, 40.0), heads, strict=True):
        track = track.observe(t, poly)
        assert track.ends_m(t) == pytest.approx((head - 40.0, head))
    assert track.speed_m_s == pytest.approx(1.3)
    last = walked(route, times, heads, 40.0)[-1][1]
    assert ParadeTrack(route).observe(0.0, last).ends_m(0.0)[1] == pytest.approx(156.0)


def test_the_observed_track_stays_as_short_as_the_parade_needs() -> None:
    """Two hours without a route, an update every 10 s: the track behind the oldest tail
    still in the window is dropped, so memory and the cost of an update stay bounded."""
    path = np.array([[0.0, 0.0], [20000.0, 0.0]])
    times = [10.0 * k for k in range(720)]
    obs = walked(path, times, [100.0 + 1.3 * t for t in times], 80.0, jitter_m=0.5)
    track = ParadeTrack.from_observations(obs)
    assert track.speed_m_s == pytest.approx(1.3, rel=0.05)
    kept = track._track  # the window is 120 s: about 160 m walked, 80 m of parade, slack
    assert kept is not None and kept.end_m - kept.start_m < 400.0
    assert track.predict(times[-1] + 60.0)[-1] == pytest.approx([100.0 + 1.3 * 7250.0, 0.0], abs=3)


def test_one_observation_or_no_timestamps_predict_the_latest_unchanged() -> None:
    """Today's reactive behaviour: one observation, or timestamps missing, predict the latest
    observation itself (not snapped to the route)."""
    first = np.array([[10.0, 1.0], [50.0, -1.0], [90.0, 0.5]])
    second = first + np.array([30.0, 0.0])
    for route in (TURN, None):
        one = ParadeTrack(route).observe(0.0, first)
        assert not one.predictive and not one.stopped and one.speed_m_s == 0.0
        assert np.array_equal(one.predict(300.0), first)
        assert np.array_equal(one.union(0.0, 300.0), first)
        assert [np.array_equal(i, first) for i in one.instances([0.0, 60.0])] == [True, True]
        untimed = ParadeTrack(route).observe(None, first).observe(None, second)
        assert untimed.latest_time is None and not untimed.predictive
        assert np.array_equal(untimed.predict(1e3), second)
        # a missing timestamp restarts the track: two timed observations after it predict
        gap = ParadeTrack(route).observe(0.0, first).observe(30.0, second).observe(None, first)
        assert not gap.predictive and np.array_equal(gap.predict(100.0), first)
        again = gap.observe(10.0, first).observe(40.0, second)
        assert again.predictive and again.speed_m_s == pytest.approx(1.0, abs=0.05)
        assert again.observations == 5


def test_off_the_route_falls_back_then_recovers() -> None:
    """An observation 40 m off the planned route predicts itself unchanged, and the track
    restarts when the parade is back on the route."""
    times = [0.0, 30.0]
    track = ParadeTrack.from_observations(walked(TURN, times, [100.0, 139.0], 60.0), route=TURN)
    assert track.predictive
    detour = np.array([[100.0, 40.0], [160.0, 40.0]])
    off = track.observe(60.0, detour)
    assert not off.on_route and not off.predictive
    assert np.array_equal(off.predict(120.0), detour)
    with pytest.raises(PlannerInputError, match="observations"):
        off.ends_m(120.0)
    back = off.observe(90.0, route_stretch(TURN, 157.0, 217.0))
    assert back.on_route and not back.predictive
    back = back.observe(120.0, route_stretch(TURN, 196.0, 256.0))
    assert back.predictive and back.speed_m_s == pytest.approx(1.3)


def test_a_jump_faster_than_the_parade_walks_relocates_and_restarts() -> None:
    """A head 500 m further after 30 s (faster than max_speed_m_s) is located on the whole
    route and restarts the speeds instead of being taken for 16 m/s."""
    route = np.array([[0.0, 0.0], [2000.0, 0.0]])
    times = [0.0, 30.0, 60.0]
    track = ParadeTrack.from_observations(walked(route, times, [100.0, 139.0, 178.0], 60.0), route)
    jumped = track.observe(90.0, route_stretch(route, 618.0, 678.0))
    assert jumped.ends_m(90.0) == pytest.approx((618.0, 678.0))
    assert not jumped.predictive
    assert jumped.observe(120.0, route_stretch(route, 657.0, 717.0)).speed_m_s == pytest.approx(1.3)


def test_the_track_is_immutable_and_a_refused_observation_leaves_it_intact() -> None:
    """observe returns a new track; a bad one raises and the old track still predicts."""
    track = ParadeTrack.from_observations(walked(TURN, [0.0, 30.0], [100.0, 139.0], 60.0), TURN)
    before = track.predict(90.0)
    with pytest.raises(PlannerInputError, match="t"):
        track.observe(30.0, route_stretch(TURN, 100.0, 160.0))
    assert np.array_equal(track.predict(90.0), before)
    with pytest.raises(AttributeError):
        track._fixes = ()
    assert "ParadeTrack(route, observations=2" in repr(track)


@pytest.mark.parametrize(
    ("polyline", "t", "field"),
    [
        ([[0.0, 0.0]], 60.0, "polyline"),
        ([[1.0, 1.0], [1.0, 1.0]], 60.0, "polyline"),
        ([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], 60.0, "polyline"),
        ([[0.0, math.nan], [1.0, 1.0]], 60.0, "polyline"),
        ([], 60.0, "polyline"),
        ([[0.0, 0.0], [10.0, 0.0]], math.nan, "t"),
        ([[0.0, 0.0], [10.0, 0.0]], math.inf, "t"),
        ([[0.0, 0.0], [10.0, 0.0]], "soon", "t"),
        ([[0.0, 0.0], [10.0, 0.0]], 30.0, "t"),  # the same time again
        ([[0.0, 0.0], [10.0, 0.0]], 29.0, "t"),  # earlier
    ],
)
def test_bad_observations_are_refused_naming_the_field(
    polyline: object, t: object, field: str
) -> None:
    """Each bad observation raises PlannerInputError with the offending field."""
    track = ParadeTrack().observe(0.0, [[0.0, 0.0], [5.0, 0.0]])
    track = track.observe(30.0, [[5.0, 0.0], [20.0, 0.0]])
    with pytest.raises(PlannerInputError) as err:
        track.observe(t, polyline)  # type: ignore[arg-type]
    assert err.value.field == field


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"window_s": 0.0}, "window_s"),
        ({"max_speed_m_s": -1.0}, "max_speed_m_s"),
        ({"max_speed_m_s": math.inf}, "max_speed_m_s"),
        ({"stop_speed_m_s": 3.0}, "stop_speed_m_s"),
        ({"stop_speed_m_s": -0.1}, "stop_speed_m_s"),
        ({"stop_after_s": 200.0}, "stop_after_s"),
        ({"backtrack_m": math.nan}, "backtrack_m"),
        ({"min_length_m": 0.0}, "min_length_m"),
    ],
)
def test_bad_options_are_refused_naming_the_field(changes: dict[str, float], field: str) -> None:
    """Every option is checked in __post_init__."""
    with pytest.raises(PlannerInputError) as err:
        PredictionOptions(**changes)
    assert err.value.field == field


def test_bad_routes_and_queries_are_refused_naming_the_field() -> None:
    """A bad planned route, a query on an empty track, times out of order or not finite."""
    for route in ([[0.0, 0.0]], [[math.nan, 0.0], [1.0, 1.0]], [1.0, 2.0]):
        with pytest.raises(PlannerInputError) as err:
            ParadeTrack(route)
        assert err.value.field == "route"
    empty = ParadeTrack(TURN)
    for query in (empty.predict, lambda t: empty.union(t, t), empty.ends_m):
        with pytest.raises(PlannerInputError) as err:
            query(0.0)
        assert err.value.field == "observations"
    track = empty.observe(0.0, route_stretch(TURN, 10.0, 50.0))
    with pytest.raises(PlannerInputError) as err:
        track.union(10.0, 5.0)
    assert err.value.field == "t1"
    with pytest.raises(PlannerInputError) as err:
        track.predict(math.nan)
    assert err.value.field == "t"


@st.composite
def parades(draw: st.DrawFn) -> tuple[np.ndarray, float, float, list[float], float, float]:
    """A random route (turns of 20 to 120 degrees either way), a parade on it at a constant
    speed, its observation times, a starting head arc and a horizon."""
    legs = draw(st.integers(2, 5))
    heading = draw(st.floats(0.0, 2 * math.pi))
    points = [np.zeros(2)]
    for _ in range(legs):
        length = draw(st.floats(40.0, 200.0))
        points.append(points[-1] + length * np.array([math.cos(heading), math.sin(heading)]))
        turn = math.radians(draw(st.floats(20.0, 120.0))) * draw(st.sampled_from([-1, 1]))
        heading += turn
    route = np.array(points)
    speed = draw(st.floats(0.6, 2.5))
    length_m = draw(st.floats(20.0, 150.0))
    gaps = draw(st.lists(st.floats(10.0, 60.0), min_size=2, max_size=5))
    times = np.concatenate([[0.0], np.cumsum(gaps)]).tolist()
    head0 = length_m + draw(st.floats(0.0, 100.0))
    horizon = draw(st.floats(0.0, 400.0))
    return route, speed, length_m, times, head0, horizon


@settings(max_examples=40, deadline=None)
@given(parades())
def test_a_prediction_is_a_stretch_of_the_route_as_long_as_the_parade(
    case: tuple[np.ndarray, float, float, list[float], float, float],
) -> None:
    """For random routes and speeds, predict(t) lies on the planned route in its order, with
    tail <= head, the head where it walks to, and the observed length (shorter only once the
    head waits at the finish)."""
    route, speed, length_m, times, head0, horizon = case
    line = LineString(route)
    assume(line.is_simple)
    total = line.length
    heads = [head0 + speed * t for t in times]
    assume(heads[-1] < total - 1.0)
    track = ParadeTrack.from_observations(walked(route, times, heads, length_m), route)
    t = times[-1] + horizon
    tail_m, head_m = track.ends_m(t)
    assert tail_m <= head_m
    truth = min(heads[-1] + speed * horizon, total)
    assert head_m == pytest.approx(truth, abs=0.05)
    inst = track.predict(t)
    assert max(line.distance(Point(p)) for p in inst) < 1e-6
    arcs = [line.project(Point(p)) for p in inst]
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(arcs))
    assert arcs[-1] == pytest.approx(truth, abs=0.05)
    got = polyline_length(inst)
    if heads[-1] + speed * horizon < total:
        assert got == pytest.approx(length_m, abs=0.05)
    else:
        assert min(10.0, length_m) - 0.05 <= got <= length_m + 0.05
