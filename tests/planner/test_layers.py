"""Transit layers: hops, "must be above" for columns, shared and distinct layers, pins."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.layers import plan_layers

SEP = 10.0


def track(*points: tuple[float, float]) -> np.ndarray:
    return np.array(points, dtype=float)


def seg_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """Distance from point p to segment a-b (the test's own oracle, not shapely)."""
    d = b - a
    length2 = float(d @ d)
    s = 0.0 if length2 == 0.0 else min(1.0, max(0.0, float((p - a) @ d) / length2))
    return float(np.linalg.norm(a + s * d - p))


def track_point_distance(t: np.ndarray, p: np.ndarray) -> float:
    if len(t) == 1:
        return float(np.linalg.norm(t[0] - p))
    return min(seg_point_distance(t[k], t[k + 1], p) for k in range(len(t) - 1))


def track_track_distance(t: np.ndarray, u: np.ndarray) -> float:
    """Exact for polylines that do not cross (a crossing is caught by the sign test)."""
    best = min([track_point_distance(t, p) for p in u] + [track_point_distance(u, p) for p in t])
    for i in range(len(t) - 1):
        for j in range(len(u) - 1):
            if _segments_cross(t[i], t[i + 1], u[j], u[j + 1]):
                return 0.0
    return best


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    return (orient(a, b, c) * orient(a, b, d) < 0) and (orient(c, d, a) * orient(c, d, b) < 0)


def test_far_apart_level_moves_are_hops_and_far_transits_share_the_lowest_layer() -> None:
    """Two short level moves far apart hop; two far-apart transits both take layer 1."""
    tracks = [
        track((0, 0), (5, 0)),
        track((100, 0), (105, 0)),
        track((0, 200), (0, 230), (30, 230)),
        track((300, 200), (300, 230), (330, 230)),
    ]
    plan = plan_layers(tracks, [True, True, False, False], SEP, 12)
    assert plan.hop == (True, True, False, False)
    assert plan.layer[2] == plan.layer[3] == 1
    assert min(plan.layer[0], plan.layer[1]) > 1  # a hop's fallback layer is above transits
    assert plan.layer[0] != plan.layer[1]
    assert plan.broken == 0


def test_a_level_path_of_several_legs_clear_of_the_others_hops() -> None:
    """A level drone whose path turns around a footprint flies it at the guard altitude when
    it keeps clear of the others' spots: no climb and descent for a path of three legs."""
    tracks = [track((0, 0), (0, 30), (40, 30), (40, 0)), track((20, 12))]
    plan = plan_layers(tracks, [True, True], SEP, 12)
    assert plan.hop == (True, True)
    blocked = plan_layers([tracks[0], track((20, 26))], [True, True], SEP, 12)
    assert blocked.hop == (False, True)


def test_a_hop_passing_another_drones_spot_goes_by_a_layer() -> None:
    """A level single leg passing 4 m from where another drone holds is not a hop."""
    tracks = [track((0, 0), (40, 0)), track((20, 4))]
    plan = plan_layers(tracks, [True, True], SEP, 12)
    assert plan.hop == (False, True)
    assert plan.layer[0] == 1


def test_crossing_hops_do_not_both_hop() -> None:
    """Two level legs that cross: the shorter hops, the other goes by a layer."""
    tracks = [track((0, -20), (0, 20)), track((-30, 0), (30, 0))]
    plan = plan_layers(tracks, [True, True], SEP, 12)
    assert plan.hop == (True, False)


def test_a_track_over_anothers_climb_flies_above_it() -> None:
    """B's track passes over A's start (where A climbs): B's layer is above A's."""
    a = track((0, 0), (0, -50))
    b = track((-40, 3), (40, 3))
    for order in ([a, b], [b, a]):
        plan = plan_layers(order, [False, False], SEP, 12)
        ia, ib = (0, 1) if order[0] is a else (1, 0)
        assert plan.layer[ib] > plan.layer[ia]
        assert plan.broken == 0


def test_tracks_that_come_close_get_distinct_layers() -> None:
    """Parallel tracks 6 m apart never share a layer; 30 m apart they share layer 1."""
    near = plan_layers([track((0, 0), (100, 0)), track((-10, 6), (90, 6))], [False, False], SEP, 12)
    assert near.layer[0] != near.layer[1]
    far = plan_layers([track((0, 0), (100, 0)), track((0, 30), (100, 30))], [False, False], SEP, 12)
    assert far.layer == (1, 1)


def test_tracks_that_only_cross_share_a_layer_and_one_passing_an_end_does_not() -> None:
    """Two tracks crossing midway share layer 1 (the drones take turns at the crossing);
    moved so that one passes the other's end, they fly on different layers."""
    crossing = plan_layers(
        [track((-50, 0), (50, 0)), track((0, -50), (0, 50))], [False, False], SEP, 12
    )
    assert crossing.layer == (1, 1)
    assert crossing.broken == 0
    at_end = plan_layers(
        [track((-50, 0), (50, 0)), track((0, -50), (0, 4))], [False, False], SEP, 12
    )
    assert at_end.layer[0] > at_end.layer[1]


def test_a_cycle_is_counted_as_broken() -> None:
    """Each track passes the other's end column: one constraint cannot hold."""
    a = track((0, 0), (50, 0), (50, 40))
    b = track((50, 45), (0, 45), (0, 3))
    plan = plan_layers([a, b], [False, False], SEP, 12)
    assert plan.broken >= 1
    assert plan.layer[0] != plan.layer[1]


def test_a_pinned_drone_keeps_its_layer_and_the_others_go_below_it() -> None:
    """A drone on layer 3 crossing the climb of another: the other takes a layer below 3."""
    pinned = track((-40, 3), (40, 3))
    climber = track((0, 0), (0, -50))
    plan = plan_layers([pinned, climber], [False, False], SEP, 12, pinned=[3, None])
    assert plan.layer[0] == 3
    assert plan.layer[1] < 3


def test_two_pinned_drones_on_one_layer_are_split_only_when_entangled() -> None:
    """Both on layer 2: tracks that only cross keep it (they take turns at the crossing); when
    one ends by the other's track, the first keeps layer 2 and the second moves."""
    a = track((0, -40), (0, 40))
    b = track((-40, 0), (40, 0))
    crossing = plan_layers([a, b], [False, False], SEP, 12, pinned=[2, 2])
    assert crossing.layer == (2, 2)
    ends_on_a = track((-40, 0), (-4, 0))
    split = plan_layers([a, ends_on_a], [False, False], SEP, 12, pinned=[2, 2])
    assert split.layer[0] == 2
    assert split.layer[1] != 2


def test_a_pinned_drone_placed_anew_takes_the_nearest_layer_that_fits() -> None:
    """Two drones on layer 6, the first passing the second's spot: the second moves to layer 5
    (below the first, whose track passes where it moves down; a short vertical move), not
    down to layer 1."""
    a = track((0, 0), (0, 80))
    b = track((3, 40), (60, 40))
    plan = plan_layers([a, b], [False, False], SEP, 12, pinned=[6, 6])
    assert plan.layer == (6, 5)
    assert plan.broken == 0


def test_a_drone_on_the_lowest_layer_passing_a_climb_moves_up() -> None:
    """A drone on layer 1 whose leg passes where a grounded drone climbs: it cannot keep
    layer 1 (the climber would need a layer below it), so it moves up to 2 and the climber
    takes 1."""
    on_1 = track((-50, 6), (50, 6))
    climber = track((0, 0), (0, -60), (20, -60))
    plan = plan_layers([on_1, climber], [False, False], SEP, 12, pinned=[1, None])
    assert plan.layer == (2, 1)
    assert plan.broken == 0


def test_a_pinned_drone_that_leaves_a_climber_no_room_below_moves_above_it() -> None:
    """P on layer 2 passes where C climbs; C must be above R (it passes R's climb), which takes
    layer 1: no layer is left for C under P. P is placed anew above C instead of C climbing
    through P's layer beside its leg: R 1, C 2, P 3, nothing broken."""
    r = track((10, -52), (10, -120))
    c = track((0, 0), (0, -60), (60, -60))
    p = track((-50, 6), (50, 6))
    plan = plan_layers([r, c, p], [False, False, False], SEP, 12, pinned=[None, None, 2])
    assert plan.layer == (1, 2, 3)
    assert plan.broken == 0


def test_a_track_past_the_descent_of_a_drone_high_up_may_fly_below_it() -> None:
    """A drone on layer 8 will descend where a level drone's track passes: the level drone
    takes a low layer (not layer 9, a climb through all eight), a different one from the
    pinned drone's; were the other on the ground, the track would fly above it."""
    high = track((0, 100), (0, 0))
    passing = track((-50, 3), (-40, 3), (60, 3))
    plan = plan_layers([high, passing], [False, False], SEP, 12, pinned=[8, None])
    assert plan.layer == (8, 1)
    assert plan.broken == 0
    grounded = plan_layers([high, passing], [False, False], SEP, 12)
    assert grounded.layer[1] > grounded.layer[0]


def test_a_pinned_drones_start_is_no_column() -> None:
    """A drone on layer 3 does not climb where it is: a track over its start may fly below it
    (layer 1); were it to climb there, the track would have to fly above it."""
    on_layer = track((0, 0), (0, -60))
    over = track((-40, 200), (-40, 3), (40, 3))
    pinned = plan_layers([on_layer, over], [False, False], SEP, 12, pinned=[3, None])
    assert pinned.layer == (3, 1)
    free = plan_layers([on_layer, over], [False, False], SEP, 12)
    assert free.layer[1] > free.layer[0]


def test_a_capped_drone_that_must_be_above_its_cap_takes_a_free_layer_under_it() -> None:
    """A climbs at (0, 0); B's track passes A's column, C's passes B's: uncapped, 1 2 3. C
    capped at 2 cannot be above B: it takes the highest layer under its cap that B (entangled
    with it) has not, layer 1, and the broken constraint is counted for the airspace check."""
    a = track((0, 0), (0, -60))
    b = track((-50, 3), (50, 3))
    c = track((-50, -100), (-50, 100))
    free = plan_layers([a, b, c], [False] * 3, SEP, 12)
    assert free.layer == (1, 2, 3)
    assert free.broken == 0
    capped = plan_layers([a, b, c], [False] * 3, SEP, 12, highest=[None, None, 2])
    assert capped.layer == (1, 2, 1)
    assert capped.broken == 1
    all_capped = plan_layers([a, b, c], [False] * 3, SEP, 12, highest=[2, 2, 2])
    assert all_capped.layer == (1, 2, 1)


def test_a_capped_hop_keeps_its_spare_layer_under_the_cap() -> None:
    """A hop's spare layer (above the transits') is capped too: with one transit on layer 1
    and the hop capped at 1, the hop's spare layer is 1, not 2."""
    tracks = [track((0, 0), (0, 50)), track((200, 0), (205, 0))]
    assert plan_layers(tracks, [False, True], SEP, 12).layer == (1, 2)
    capped = plan_layers(tracks, [False, True], SEP, 12, highest=[None, 1])
    assert capped.hop == (False, True)
    assert capped.layer == (1, 1)


def test_more_transits_than_layers_share_the_top_one() -> None:
    """Five mutually close tracks and three layers: every layer in range, the top shared."""
    tracks = [track((0, k), (100, k)) for k in range(5)]
    plan = plan_layers(tracks, [False] * 5, SEP, 3)
    assert sorted(plan.layer) == [1, 2, 3, 3, 3]


def test_a_leg_too_short_for_geos_counts_as_touching() -> None:
    """GEOS answers inf for the distance from a 1e-238 m leg (its length underflows): that
    is counted as touching, so the leg is no hop past another drone's spot."""
    tiny = track((0, 0), (0, 7.7e-238))
    plan = plan_layers([tiny, track((0, 0))], [True, False], SEP, 12)
    assert plan.hop == (False, False)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"tracks": [np.zeros((0, 2))], "level": [False]}, "tracks[0]"),
        ({"tracks": [np.array([[0.0, np.nan]])], "level": [False]}, "tracks[0]"),
        ({"tracks": [np.zeros((1, 2))], "level": []}, "level"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "separation_m": 0.0}, "separation_m"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "layers": 0}, "layers"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "pinned": [5]}, "pinned[0]"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "pinned": []}, "pinned"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "highest": []}, "highest"),
        ({"tracks": [np.zeros((1, 2))], "level": [False], "highest": [0]}, "highest[0]"),
    ],
)
def test_bad_input_names_the_field(kwargs: dict[str, object], field: str) -> None:
    """Each bad argument raises ValueError naming it."""
    args: dict[str, object] = {"separation_m": SEP, "layers": 4, **kwargs}
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        plan_layers(**args)  # type: ignore[arg-type]


points = st.tuples(st.floats(-150, 150), st.floats(-150, 150))
#: a formation change: up to 8 drones' tracks (position now, then up to 3 waypoints), ENU m
formation_changes = st.lists(st.lists(points, min_size=1, max_size=4), min_size=1, max_size=8).map(
    lambda raw: [np.array(t, dtype=float) for t in raw]
)


@settings(max_examples=150, deadline=None)
@given(formation_changes, st.data())
def test_invariants_hold_on_random_formation_changes(
    tracks: list[np.ndarray], data: st.DataObject
) -> None:
    """Hops keep clear of every other start, end and hop; transits one of which passes the
    other's start or end never share a layer while layers suffice; with nothing broken, every
    track over a column flies above it."""
    level = data.draw(st.lists(st.booleans(), min_size=len(tracks), max_size=len(tracks)))
    layers = 12
    plan = plan_layers(tracks, level, SEP, layers)
    n = len(tracks)
    margin = 1e-6
    for i in range(n):
        if not plan.hop[i]:
            continue
        assert level[i]
        if len(tracks[i]) == 1:
            continue
        for j in range(n):
            if j == i:
                continue
            assert track_point_distance(tracks[i], tracks[j][0]) >= SEP - margin
            assert track_point_distance(tracks[i], tracks[j][-1]) >= SEP - margin
            if plan.hop[j]:
                assert track_track_distance(tracks[i], tracks[j]) >= SEP - margin
    transit = [i for i in range(n) if not plan.hop[i]]
    assert all(1 <= plan.layer[i] <= layers for i in range(n))
    for i in transit:
        for j in transit:
            if i >= j:
                continue
            entangled = min(
                track_point_distance(tracks[i], tracks[j][0]),
                track_point_distance(tracks[i], tracks[j][-1]),
                track_point_distance(tracks[j], tracks[i][0]),
                track_point_distance(tracks[j], tracks[i][-1]),
            )
            if entangled < SEP - margin:
                assert plan.layer[i] != plan.layer[j]
    if plan.broken == 0:
        for a in transit:
            for b in transit:
                if a == b:
                    continue
                column = min(
                    track_point_distance(tracks[b], tracks[a][0]),
                    track_point_distance(tracks[b], tracks[a][-1]),
                )
                if column < SEP - margin:
                    assert plan.layer[b] > plan.layer[a]


@settings(max_examples=100, deadline=None)
@given(formation_changes, st.data())
def test_caps_bound_every_layer_and_caps_that_bind_nothing_change_nothing(
    tracks: list[np.ndarray], data: st.DataObject
) -> None:
    """Every drone's layer is at most its cap; caps at or above the uncapped plan's layers
    give that same plan."""
    n = len(tracks)
    level = data.draw(st.lists(st.booleans(), min_size=n, max_size=n))
    caps = data.draw(st.lists(st.one_of(st.none(), st.integers(1, 4)), min_size=n, max_size=n))
    plan = plan_layers(tracks, level, SEP, 12, highest=caps)
    for i, cap in enumerate(caps):
        assert cap is None or plan.layer[i] <= cap, (i, cap, plan)
    free = plan_layers(tracks, level, SEP, 12)
    loose = [k + data.draw(st.integers(0, 2)) for k in free.layer]
    assert plan_layers(tracks, level, SEP, 12, highest=loose) == free
