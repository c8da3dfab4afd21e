"""Street centrelines of an OSM extract as a graph, and a parade route along them.

:func:`street_network` reads the extract's street ways (``highway`` in
:data:`STREET_HIGHWAYS`: the roads and squares a procession can walk, not footways, steps,
corridors, elevators, platforms or construction sites) into an undirected networkx graph of
OSM nodes, each edge weighted by its length in metres. An edge that passes closer than the
clearance to a building footprint (outlines and parts, :func:`service.osm.read_buildings`)
is left out -- a centreline through an arcade or a building passage is no parade route -- and
only the largest connected piece is kept. :func:`parade_route` joins waypoints (street names
or ``(lon, lat)``, snapped to the nearest node) by shortest paths and simplifies the polyline
where that keeps it clear, so every vertex and every segment of the route is at least the
clearance from every footprint.

``python -m service.streets`` rebuilds ``service/data/munich/parade-route.geojson``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import numpy.typing as npt
import osmium
import shapely
from shapely.geometry import LineString, shape

from service.frames import LocalFrame
from service.osm import ATTRIBUTION, read_buildings

__all__ = [
    "MUNICH_PBF",
    "MUNICH_ROUTE",
    "MUNICH_ROUTE_NAME",
    "MUNICH_VIA",
    "STREET_HIGHWAYS",
    "StreetNetwork",
    "Waypoint",
    "dump_feature",
    "munich_route_feature",
    "parade_route",
    "route_feature",
    "route_length_m",
    "street_network",
]

FloatArray = npt.NDArray[np.float64]
#: A street name, or ``(lon, lat)`` in degrees.
Waypoint = str | tuple[float, float]

#: ``highway`` values a procession can walk along.
STREET_HIGHWAYS = frozenset(
    {
        "primary",
        "primary_link",
        "secondary",
        "secondary_link",
        "tertiary",
        "tertiary_link",
        "unclassified",
        "residential",
        "living_street",
        "pedestrian",
        "service",
        "road",
        # at Odeonsplatz the streets meet the square through cycleways: a parade walks them
        "cycleway",
    }
)
#: Least distance from the route to any footprint, metres.
CLEARANCE_M = 2.0
#: Kept on top of the clearance when building the route, so that rounding the coordinates
#: to 7 decimals (~1 cm) cannot bring a vertex inside the clearance.
_MARGIN_M = 0.05
#: Below this tolerance a blocked shortcut keeps all the streets' vertices, metres.
_MIN_TOLERANCE_M = 0.05
#: A ``(lon, lat)`` waypoint farther than this from every street node is refused, metres.
MAX_SNAP_M = 100.0

MUNICH_DIR = Path(__file__).resolve().parent / "data" / "munich"
MUNICH_PBF = MUNICH_DIR / "munich-altstadt-2020.osm.pbf"
MUNICH_ROUTE = MUNICH_DIR / "parade-route.geojson"
MUNICH_ROUTE_NAME = "Munich Altstadt procession"
#: From Maximilianstraße at the old town ring by the Residenz to Odeonsplatz, back south
#: along Theatinerstraße and Weinstraße past Marienplatz, west through the pedestrian zone
#: (Kaufingerstraße, Neuhauser Straße) and south along Herzog-Wilhelm-Straße to Sendlinger
#: Tor: the main streets of the Altstadt, no street walked twice. The gates themselves
#: (Karlstor, Sendlinger Tor) are buildings over the street, so the route stops short of them.
MUNICH_VIA: tuple[Waypoint, ...] = (
    (11.5833, 48.1385),  # Maximilianstraße at Thomas-Wimmer-Ring
    "Residenzstraße",
    (11.5774135, 48.142586),  # Odeonsplatz, before the Feldherrnhalle
    "Theatinerstraße",
    "Weinstraße",
    "Kaufingerstraße",
    "Neuhauser Straße",
    "Herzog-Wilhelm-Straße",
    (11.5676, 48.134),  # Sendlinger Tor
)


@dataclass(frozen=True)
class StreetNetwork:
    """A street graph and the frame its metres are in.

    Attributes
    ----------
    graph
        Nodes are OSM node ids with ``xy`` (ENU metres) and ``lonlat``; edges have
        ``length_m`` and ``name`` (``""`` for an unnamed way).
    frame
        The local frame of ``xy``.
    footprints
        The building footprints in ENU metres (what the clearance is measured to).
    clearance_m
        Every edge of ``graph`` is at least this far from every footprint.
    """

    graph: nx.Graph
    frame: LocalFrame
    footprints: npt.NDArray[np.object_]
    clearance_m: float

    def node_xy(self, nodes: Sequence[int]) -> FloatArray:
        """The ENU positions of ``nodes``, ``(k, 2)``."""
        return np.array([self.graph.nodes[n]["xy"] for n in nodes], dtype=np.float64)


class _StreetCollector(osmium.SimpleHandler):
    def __init__(self) -> None:
        super().__init__()
        self.ways: list[tuple[str, list[tuple[int, float, float]]]] = []

    def way(self, w: osmium.osm.Way) -> None:
        tags = w.tags
        if (
            tags.get("highway") not in STREET_HIGHWAYS
            or tags.get("area") == "yes"  # the outline of a square, not a way along it
            or tags.get("tunnel") in ("yes", "building_passage")
            or tags.get("covered") == "yes"
        ):
            return
        try:
            nodes = [(n.ref, n.lon, n.lat) for n in w.nodes]
        except osmium.InvalidLocationError:
            return  # cut by the extract's edge: its other streets still connect
        self.ways.append((tags.get("name") or "", nodes))


def street_network(
    pbf_path: str | Path,
    *,
    clearance_m: float = CLEARANCE_M,
    buildings: Mapping[str, Any] | None = None,
) -> StreetNetwork:
    """The extract's street graph, every edge ``clearance_m`` clear of every footprint.

    Parameters
    ----------
    pbf_path
        An ``.osm.pbf`` or ``.osm`` file.
    clearance_m
        Least distance of an edge from a footprint, metres.
    buildings
        The footprints (a FeatureCollection); default: :func:`read_buildings` of the file.

    Raises
    ------
    ValueError
        The file has no streets, or ``clearance_m`` is negative.
    """
    if not (math.isfinite(clearance_m) and clearance_m >= 0.0):
        raise ValueError(f"clearance_m: must be >= 0, got {clearance_m!r}")
    collector = _StreetCollector()
    try:
        collector.apply_file(
            str(pbf_path), locations=True, filters=[osmium.filter.KeyFilter("highway")]
        )
    except RuntimeError as exc:
        raise ValueError(f"{pbf_path}: not a readable OSM file: {exc}") from None
    if not collector.ways:
        raise ValueError(f"{pbf_path}: no streets (highway in {sorted(STREET_HIGHWAYS)})")
    lonlat = {ref: (lon, lat) for _, nodes in collector.ways for ref, lon, lat in nodes}
    refs = np.array(sorted(lonlat))
    coords = np.array([lonlat[r] for r in refs], dtype=np.float64)
    centre = coords.mean(axis=0)
    frame = LocalFrame.at(float(centre[1]), float(centre[0]))
    xy_all = frame.to_enu(coords)
    xy = {int(r): (float(p[0]), float(p[1])) for r, p in zip(refs, xy_all, strict=True)}

    if buildings is None:
        buildings = read_buildings(pbf_path).collection
    footprints = _footprints_enu(buildings, frame)
    tree = shapely.STRtree(footprints)

    edges = [
        (a[0], b[0], name)
        for name, nodes in collector.ways
        for a, b in itertools.pairwise(nodes)
        if a[0] != b[0]
    ]
    segments = shapely.linestrings([(xy[a], xy[b]) for a, b, _ in edges])
    blocked = set(
        tree.query(segments, predicate="dwithin", distance=clearance_m + _MARGIN_M)[0].tolist()
    )
    graph = nx.Graph()
    for i, (a, b, name) in enumerate(edges):
        if i in blocked:
            continue
        length = math.dist(xy[a], xy[b])
        if graph.has_edge(a, b) and graph.edges[a, b]["length_m"] <= length:
            continue
        graph.add_edge(a, b, length_m=length, name=name)
    if graph.number_of_nodes() == 0:
        raise ValueError(f"{pbf_path}: no street is {clearance_m:g} m clear of the buildings")
    largest = max(nx.connected_components(graph), key=len)
    graph = graph.subgraph(largest).copy()
    for n in graph.nodes:
        graph.nodes[n]["xy"] = xy[n]
        graph.nodes[n]["lonlat"] = lonlat[n]
    return StreetNetwork(graph, frame, footprints, clearance_m)


def _footprints_enu(buildings: Mapping[str, Any], frame: LocalFrame) -> npt.NDArray[np.object_]:
    geoms = np.array([shape(f["geometry"]) for f in buildings.get("features", [])] + [None])
    return shapely.transform(geoms[:-1], frame.to_enu)  # type: ignore[no-any-return]


def _snap(network: StreetNetwork, waypoint: Waypoint, index: int) -> int:
    """The graph node a waypoint stands for."""
    graph = network.graph
    if isinstance(waypoint, str):
        nodes = sorted(
            {n for a, b, name in graph.edges(data="name") if name == waypoint for n in (a, b)}
        )
        if not nodes:
            raise ValueError(
                f"via.{index}: no street named {waypoint!r} in the extract"
                f" ({network.clearance_m:g} m clear of the buildings)"
            )
        # the node nearest the street's middle: a named waypoint means "along this street"
        xy = network.node_xy(nodes)
        return int(nodes[int(np.argmin(np.hypot(*(xy - xy.mean(axis=0)).T)))])
    lon, lat = waypoint
    target = network.frame.to_enu(np.array([lon, lat], dtype=np.float64), field=f"via.{index}")
    nodes = list(graph.nodes)
    dist = np.hypot(*(network.node_xy(nodes) - target).T)
    best = int(np.argmin(dist))
    if dist[best] > MAX_SNAP_M:
        raise ValueError(
            f"via.{index}: {waypoint!r} is {dist[best]:.0f} m from the nearest street"
            f" (at most {MAX_SNAP_M:g} m)"
        )
    return int(nodes[best])


def parade_route(
    pbf_path: str | Path,
    via: Sequence[Waypoint],
    *,
    clearance_m: float = CLEARANCE_M,
    tolerance_m: float = 1.0,
    network: StreetNetwork | None = None,
) -> list[tuple[float, float]]:
    """A route along the extract's streets through ``via``, clear of every footprint.

    Parameters
    ----------
    pbf_path
        The OSM extract.
    via
        At least two waypoints: a street name (its node nearest the street's middle) or
        ``(lon, lat)`` (the nearest street node, within :data:`MAX_SNAP_M`).
    clearance_m
        Least distance of every vertex and segment from every footprint, metres.
    tolerance_m
        Douglas-Peucker tolerance of the simplification, metres.
    network
        A :func:`street_network` of the file, to build several routes from one reading.

    Returns
    -------
    list of (lon, lat)
        The polyline, 7 decimals, no two consecutive vertices equal.

    Raises
    ------
    ValueError
        Fewer than two waypoints, an unknown street name, a waypoint far from any street.
    """
    if len(via) < 2:
        raise ValueError(f"via: at least two waypoints, got {len(via)}")
    if not (math.isfinite(tolerance_m) and tolerance_m >= 0.0):
        raise ValueError(f"tolerance_m: must be >= 0, got {tolerance_m!r}")
    if network is None or network.clearance_m != clearance_m:
        network = street_network(pbf_path, clearance_m=clearance_m)
    stops = [_snap(network, w, i) for i, w in enumerate(via)]
    nodes: list[int] = [stops[0]]
    for a, b in itertools.pairwise(stops):
        nodes.extend(nx.shortest_path(network.graph, a, b, weight="length_m")[1:])
    lonlat = [network.graph.nodes[n]["lonlat"] for n in nodes]
    keep = [i for i in range(len(lonlat)) if i == 0 or lonlat[i] != lonlat[i - 1]]
    xy = network.node_xy([nodes[i] for i in keep])
    chosen = _simplified(xy, network, tolerance_m)
    return [(round(lonlat[keep[i]][0], 7), round(lonlat[keep[i]][1], 7)) for i in chosen]


def _simplified(xy: FloatArray, network: StreetNetwork, tolerance_m: float) -> list[int]:
    """Indices of the vertices kept: Douglas-Peucker, except where a shortcut is not clear."""
    tree = shapely.STRtree(network.footprints)
    distance = network.clearance_m + _MARGIN_M

    def simplify(lo: int, hi: int, tolerance: float) -> list[int]:
        """Kept indices in ``(lo, hi]``."""
        line = LineString(xy[lo : hi + 1]).simplify(tolerance, preserve_topology=False)
        # Douglas-Peucker keeps a subset of the vertices, in order: find their indices
        kept: list[int] = []
        j = lo
        for point in np.asarray(line.coords):
            while not np.array_equal(xy[j], point):
                j += 1
            kept.append(j)
        segments = shapely.linestrings(np.stack([xy[kept[:-1]], xy[kept[1:]]], axis=1))
        blocked = set(tree.query(segments, predicate="dwithin", distance=distance)[0].tolist())
        out: list[int] = []
        for s, (a, b) in enumerate(itertools.pairwise(kept)):
            if s not in blocked or b == a + 1:  # an edge of the graph is clear by construction
                out.append(b)
            elif tolerance > _MIN_TOLERANCE_M:
                # a shortcut that cuts a corner too close to a building: finer there
                out.extend(simplify(a, b, tolerance / 2.0))
            else:
                out.extend(range(a + 1, b + 1))  # the streets' own vertices
        return out

    if len(xy) < 3 or tolerance_m == 0.0:
        return list(range(len(xy)))
    return [0, *simplify(0, len(xy) - 1, tolerance_m)]


def route_length_m(route: Sequence[tuple[float, float]], frame: LocalFrame | None = None) -> float:
    """The polyline's length in metres (in a local frame at its first vertex by default)."""
    if len(route) < 2:
        return 0.0
    frame = frame or LocalFrame.at(route[0][1], route[0][0])
    xy = frame.to_enu(np.asarray(route, dtype=np.float64))
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def route_feature(
    route: Sequence[tuple[float, float]], name: str, how: str, **properties: Any
) -> dict[str, Any]:
    """The route as a GeoJSON Feature LineString with its name, length and attribution."""
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [list(p) for p in route]},
        "properties": {
            "name": name,
            "length_m": round(route_length_m(route), 1),
            "vertices": len(route),
            "how": how,
            **properties,
            "attribution": f"Data {ATTRIBUTION} (openstreetmap.org/copyright)",
        },
    }


def munich_route_feature(pbf_path: str | Path = MUNICH_PBF) -> dict[str, Any]:
    """The Munich parade route, derived from the extract (what ``MUNICH_ROUTE`` holds)."""
    route = parade_route(pbf_path, MUNICH_VIA)
    how = (
        "service.streets.parade_route: shortest paths by length along the street centrelines"
        f" of {Path(pbf_path).name} (highway in {', '.join(sorted(STREET_HIGHWAYS))};"
        f" no area, tunnel or covered ways; no edge within {CLEARANCE_M:g} m of a building"
        " footprint or part) through the waypoints in 'via', snapped to the nearest street"
        f" node; simplified (Douglas-Peucker, 1 m) where every segment stays"
        f" {CLEARANCE_M:g} m clear"
    )
    via = [w if isinstance(w, str) else list(w) for w in MUNICH_VIA]
    return route_feature(route, MUNICH_ROUTE_NAME, how, via=via, clearance_m=CLEARANCE_M)


def dump_feature(feature: Mapping[str, Any]) -> str:
    """A LineString Feature as JSON text: readable properties, one vertex per line."""
    placeholder = "\x00coordinates\x00"
    geometry = {**feature["geometry"], "coordinates": placeholder}
    text = json.dumps({**feature, "geometry": geometry}, ensure_ascii=False, indent=1)
    vertices = ",\n".join(f"   {json.dumps(p)}" for p in feature["geometry"]["coordinates"])
    return text.replace(json.dumps(placeholder), f"[\n{vertices}\n  ]") + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m service.streets [-o FILE]``: write the Munich route feature."""
    parser = argparse.ArgumentParser(prog="python -m service.streets", description=__doc__)
    parser.add_argument("--pbf", default=str(MUNICH_PBF), help="the Munich extract")
    parser.add_argument("-o", "--output", default=str(MUNICH_ROUTE), help="where to write")
    args = parser.parse_args(argv)
    feature = munich_route_feature(args.pbf)
    Path(args.output).write_text(dump_feature(feature), encoding="utf-8")
    props = feature["properties"]
    print(f"{args.output}: {props['length_m']} m, {props['vertices']} vertices", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
