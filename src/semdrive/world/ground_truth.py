"""Ground truth of the embedded world that the real data does not have.

Distances to the next intersection, pedestrian crossing and yield sign are
measured *along the path the ego really drove* to the OSM features it really
passed, so they are independent of the map matcher and of the semantic-feature
code that later estimates the same quantities from GPS. Traffic-light distance
and state come from SUMO itself (the signal the ego obeys).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pyproj import Transformer
from scipy.spatial import cKDTree

from semdrive.maps.roadmap import RoadMap
from semdrive.osm import read_osm

DISTANCE_CAP_M = 250.0
# Highway classes whose junctions count as intersections (service roads and
# driveways are left out: a car park entrance is not a junction a driver plans for).
INTERSECTION_CLASSES = frozenset(
    {
        "motorway", "motorway_link", "trunk", "trunk_link", "primary", "primary_link",
        "secondary", "secondary_link", "tertiary", "tertiary_link", "unclassified",
        "residential", "living_street",
    }
)  # fmt: skip
# How close the path must come to a point feature to count as passing it.
PASS_RADIUS_M = {"intersection": 12.0, "crossing": 10.0, "yield": 12.0}


@dataclass(frozen=True)
class OsmPointFeatures:
    """Positions (lat, lon) of the point features the ground truth measures to."""

    intersection: np.ndarray  # (n, 2)
    crossing: np.ndarray
    yield_sign: np.ndarray

    def by_kind(self) -> dict[str, np.ndarray]:
        return {
            "intersection": self.intersection,
            "crossing": self.crossing,
            "yield": self.yield_sign,
        }


def read_point_features(osm_path: Path) -> OsmPointFeatures:
    """Crossings, give-way/stop signs and intersections (>= 3 road branches) of an OSM file."""
    crossing: list[tuple[float, float]] = []
    yield_sign: list[tuple[float, float]] = []
    branches: dict[int, int] = {}
    location: dict[int, tuple[float, float]] = {}
    for obj in read_osm(osm_path):
        if obj.is_node():
            kind = obj.tags.get("highway")
            if kind == "crossing":
                crossing.append((obj.location.lat, obj.location.lon))
            elif kind in ("give_way", "stop"):
                yield_sign.append((obj.location.lat, obj.location.lon))
        elif obj.is_way() and obj.tags.get("highway") in INTERSECTION_CLASSES:
            refs = [n.ref for n in obj.nodes]
            for i, node in enumerate(obj.nodes):
                # an end node adds one branch, an inner node two
                branches[node.ref] = branches.get(node.ref, 0) + (
                    1 if i in (0, len(refs) - 1) else 2
                )
                if node.location.valid():
                    location[node.ref] = (node.location.lat, node.location.lon)
    junctions = [location[n] for n, b in branches.items() if b >= 3 and n in location]
    as_array = lambda pts: np.asarray(pts, dtype=float).reshape(-1, 2)  # noqa: E731
    return OsmPointFeatures(as_array(junctions), as_array(crossing), as_array(yield_sign))


def _pass_distances_m(
    path_xy: np.ndarray, path_s: np.ndarray, points_xy: np.ndarray, radius_m: float
) -> np.ndarray:
    """Sorted arc lengths at which the path passes closest to each point it comes near."""
    if len(points_xy) == 0 or len(path_xy) == 0:
        return np.zeros(0)
    tree = cKDTree(path_xy)
    events: list[float] = []
    for point, hits in zip(points_xy, tree.query_ball_point(points_xy, radius_m), strict=True):
        if not hits:
            continue
        hits = np.sort(np.asarray(hits))
        # one pass per contiguous run of samples (a route may pass a point twice)
        runs = np.split(hits, np.flatnonzero(np.diff(hits) > 1) + 1)
        for run in runs:
            d = np.hypot(*(path_xy[run] - point).T)
            events.append(float(path_s[run[np.argmin(d)]]))
    return np.unique(np.asarray(events))


def distance_ahead_m(path_s: np.ndarray, events_s: np.ndarray) -> np.ndarray:
    """Distance from each sample to the next event along the path, NaN beyond the cap."""
    if len(events_s) == 0:
        return np.full(len(path_s), np.nan)
    idx = np.searchsorted(events_s, path_s, side="left")
    ahead = np.full(len(path_s), np.nan)
    has_next = idx < len(events_s)
    ahead[has_next] = events_s[idx[has_next]] - path_s[has_next]
    ahead[ahead > DISTANCE_CAP_M] = np.nan
    return ahead


def distances_along_path(
    lat: np.ndarray, lon: np.ndarray, path_s: np.ndarray, features: OsmPointFeatures
) -> dict[str, np.ndarray]:
    """Per-sample distance (m) along the driven path to the next feature of each kind."""
    lat0, lon0 = float(np.mean(lat)), float(np.mean(lon))
    to_xy = Transformer.from_crs(
        "EPSG:4326", f"+proj=tmerc +lat_0={lat0} +lon_0={lon0} +ellps=WGS84", always_xy=True
    )
    path_xy = np.column_stack(to_xy.transform(lon, lat))
    out = {}
    for kind, points in features.by_kind().items():
        pts_xy = (
            np.column_stack(to_xy.transform(points[:, 1], points[:, 0]))
            if len(points)
            else np.zeros((0, 2))
        )
        events = _pass_distances_m(path_xy, path_s, pts_xy, PASS_RADIUS_M[kind])
        out[kind] = distance_ahead_m(path_s, events)
    return out


JUNCTION_WAY_RADIUS_M = 15.0  # how far from the car a junction row looks for its OSM way


def junction_ways(
    road_map: RoadMap, lat: np.ndarray, lon: np.ndarray, heading_rad: np.ndarray
) -> np.ndarray:
    """The OSM way under each position, by geometry: for rows inside a SUMO junction, which
    SUMO builds from several short OSM ways (``--junctions.join``) and so names no way.

    Each row takes the nearest drivable OSM edge whose direction is within 90° of the car's
    heading (``heading_rad``: mathematical, in the same metre frame as the road map), else the
    nearest edge; -1 where no edge is within ``JUNCTION_WAY_RADIUS_M``."""
    out = np.full(len(lat), -1, dtype=np.int64)
    if len(lat) == 0:
        return out
    x, y = road_map.to_xy(np.asarray(lat, float), np.asarray(lon, float))
    cand = road_map.query_edges(x, y, JUNCTION_WAY_RADIUS_M)
    if len(cand) == 0:
        return out
    _, _, edge_heading = road_map.point_at(cand.edge, cand.offset_m)
    turn = np.abs(np.angle(np.exp(1j * (edge_heading - np.asarray(heading_rad)[cand.point]))))
    # rank: same direction first, then distance (candidates come sorted by point, distance)
    rank = np.lexsort((cand.distance_m, turn > np.pi / 2, cand.point))
    first = np.concatenate([[True], np.diff(cand.point[rank]) != 0])
    best = rank[first]
    out[cand.point[best]] = road_map.edge_way_id[cand.edge[best]]
    return out
