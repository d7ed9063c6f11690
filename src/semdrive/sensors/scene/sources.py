"""The inputs of a scene: the SUMO net (lanes, junctions, signals) and its OSM source.

The net is read with one streaming XML pass (only the parts the camera needs); OSM
features are read with pyosmium through ``semdrive.osm.read_osm`` and stay in lon/lat
until a layer projects them, in one batch, with the net's own projection (``sumolib``
``convertLonLat2XY`` on the ``<location>`` of the net, what netconvert used).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semdrive.osm import read_osm
from semdrive.sensors import labels as L

# SUMO vehicle classes that make a lane part of the road surface.
_ALL_VCLASSES = frozenset(
    [
        "private",
        "emergency",
        "authority",
        "army",
        "vip",
        "pedestrian",
        "passenger",
        "hov",
        "taxi",
        "bus",
        "coach",
        "delivery",
        "truck",
        "trailer",
        "motorcycle",
        "moped",
        "bicycle",
        "evehicle",
        "tram",
        "rail_urban",
        "rail",
        "rail_electric",
        "rail_fast",
        "ship",
        "container",
        "cable_car",
        "subway",
        "aircraft",
        "wheelchair",
        "scooter",
        "drone",
        "custom1",
        "custom2",
    ]
)
_CAR_VCLASSES = frozenset(
    [
        "private",
        "emergency",
        "authority",
        "army",
        "vip",
        "passenger",
        "hov",
        "taxi",
        "bus",
        "coach",
        "delivery",
        "truck",
        "trailer",
        "motorcycle",
        "moped",
        "evehicle",
        "custom1",
        "custom2",
    ]
)
_PED_VCLASSES = frozenset({"pedestrian", "wheelchair"})
_BIKE_VCLASSES = frozenset({"bicycle", "scooter"})
_TRAM_VCLASSES = frozenset({"tram"})
# OSM areas drawn as green ground (terrain).
_GREEN_TAGS = {
    ("landuse", "grass"),
    ("landuse", "meadow"),
    ("landuse", "village_green"),
    ("landuse", "recreation_ground"),
    ("landuse", "forest"),
    ("landuse", "farmland"),
    ("natural", "grassland"),
    ("natural", "wood"),
    ("natural", "scrub"),
    ("natural", "heath"),
    ("leisure", "park"),
    ("leisure", "garden"),
}
# OSM barrier kinds the scene reads: train id, bottom and top height (m).
BARRIERS = {
    "fence": (L.FENCE, 0.0, 1.3),
    "guard_rail": (L.FENCE, 0.45, 0.8),
    "wall": (L.WALL, 0.0, 1.6),
    "retaining_wall": (L.WALL, 0.0, 1.2),
    "city_wall": (L.WALL, 0.0, 3.0),
    "hedge": (L.VEGETATION, 0.0, 1.3),
}

# ------------------------------------------------------------------------- SUMO net


@dataclass
class Lane:
    """A non-internal lane: its centre line, width and the vehicle classes allowed on it."""

    id: str
    edge: str
    index: int
    width: float
    speed: float
    shape: np.ndarray  # (n, 2)
    allowed: frozenset[str]

    @property
    def is_car(self) -> bool:
        return bool(self.allowed & _CAR_VCLASSES)

    @property
    def is_ped_only(self) -> bool:
        return bool(self.allowed) and self.allowed <= _PED_VCLASSES

    @property
    def is_bike_or_ped(self) -> bool:
        return bool(self.allowed) and self.allowed <= (_PED_VCLASSES | _BIKE_VCLASSES)

    @property
    def is_tram(self) -> bool:
        return bool(self.allowed & _TRAM_VCLASSES)


@dataclass
class Edge:
    """A non-internal edge with its lanes, rightmost (index 0) first."""

    id: str
    function: str
    from_node: str
    to_node: str
    type: str
    lanes: list[Lane]

    @property
    def road_type(self) -> str:
        """The OSM highway value of ``type`` (``highway.primary|...`` -> ``primary``)."""
        return self.type.split("|")[0].split(".")[-1]


@dataclass
class Net:
    """The parts of a .net.xml the scene needs."""

    location: dict[str, str]
    edges: dict[str, Edge]
    lanes: dict[str, Lane]
    junctions: list[tuple[str, str, np.ndarray, list[str]]]  # id, type, shape, incLanes
    tl_links: list[tuple[str, int, str, int, str]]  # from edge, from lane, tl, link, dir


def _parse_shape(text: str | None) -> np.ndarray:
    """A SUMO ``shape`` attribute ("x,y x,y ...") as an (n, 2) array."""
    if not text:
        return np.zeros((0, 2))
    pts = [p.split(",") for p in text.split()]
    return np.asarray([(float(p[0]), float(p[1])) for p in pts], np.float64)


def _allowed(allow: str | None, disallow: str | None) -> frozenset[str]:
    """The vehicle classes of a lane from its ``allow`` / ``disallow`` attributes."""
    if allow is not None:
        return frozenset(allow.split())
    if disallow is not None:
        return _ALL_VCLASSES - frozenset(disallow.split())
    return _ALL_VCLASSES


def parse_net(path: Path) -> Net:
    """Read the parts of a .net.xml the camera needs with one streaming XML pass."""
    location: dict[str, str] = {}
    edges: dict[str, Edge] = {}
    lanes: dict[str, Lane] = {}
    junctions: list[tuple[str, str, np.ndarray, list[str]]] = []
    tl_links: list[tuple[str, int, str, int, str]] = []
    for _, elem in ET.iterparse(str(path), events=("end",)):
        tag = elem.tag
        if tag == "edge":
            eid = elem.get("id", "")
            e = Edge(
                eid,
                elem.get("function", "normal"),
                elem.get("from", ""),
                elem.get("to", ""),
                elem.get("type", ""),
                [],
            )
            if e.function != "internal":
                for le in elem.iter("lane"):
                    lane = Lane(
                        le.get("id", ""),
                        eid,
                        int(le.get("index", "0")),
                        float(le.get("width", "3.2")),
                        float(le.get("speed", "13.9")),
                        _parse_shape(le.get("shape")),
                        _allowed(le.get("allow"), le.get("disallow")),
                    )
                    e.lanes.append(lane)
                    lanes[lane.id] = lane
                e.lanes.sort(key=lambda ln: ln.index)
                edges[eid] = e
            elem.clear()
        elif tag == "junction":
            jtype = elem.get("type", "")
            if jtype != "internal":
                junctions.append(
                    (
                        elem.get("id", ""),
                        jtype,
                        _parse_shape(elem.get("shape")),
                        elem.get("incLanes", "").split(),
                    )
                )
            elem.clear()
        elif tag == "connection":
            tl = elem.get("tl")
            if tl is not None and elem.get("linkIndex") is not None:
                tl_links.append(
                    (
                        elem.get("from", ""),
                        int(elem.get("fromLane", "0")),
                        tl,
                        int(elem.get("linkIndex", "0")),
                        elem.get("dir", "s"),
                    )
                )
            elem.clear()
        elif tag == "location":
            location = dict(elem.attrib)
        elif tag in ("tlLogic", "roundabout", "request"):
            elem.clear()
    return Net(location, edges, lanes, junctions, tl_links)


# ------------------------------------------------------------------------------ OSM


@dataclass
class OsmFeatures:
    """OSM features the scene uses, still in lon/lat (converted in one batch later)."""

    buildings: list[tuple[int, dict[str, str], list[np.ndarray], list[np.ndarray]]] = field(
        default_factory=list
    )
    areas: list[tuple[tuple[str, str], list[np.ndarray], list[np.ndarray]]] = field(
        default_factory=list
    )
    parking: list[tuple[list[np.ndarray], list[np.ndarray]]] = field(default_factory=list)
    lines: list[tuple[str, np.ndarray]] = field(default_factory=list)  # barrier / tree_row
    points: list[tuple[str, float, float, str]] = field(default_factory=list)


_POINT_TAGS = {
    ("natural", "tree"): "tree",
    ("highway", "street_lamp"): "street_lamp",
    ("highway", "give_way"): "give_way",
    ("highway", "stop"): "stop",
}


def _ring_lonlat(ring: Iterable) -> np.ndarray:
    """The (lon, lat) of a pyosmium ring's nodes."""
    return np.asarray([(n.lon, n.lat) for n in ring], np.float64)


def read_osm_features(path: Path) -> OsmFeatures:
    """Stream an .osm / .osm.pbf file with pyosmium (areas assembled from ways + relations)."""
    out = OsmFeatures()
    area_keys = ("building", "landuse", "natural", "leisure", "amenity")
    for o in read_osm(path, area_keys=area_keys):
        tags = o.tags
        if o.is_node():
            for (k, v), kind in _POINT_TAGS.items():
                if tags.get(k) == v:
                    loc = o.location
                    if loc.valid():
                        out.points.append((kind, loc.lon, loc.lat, tags.get("direction", "")))
                    break
        elif o.is_way():
            kind = None
            barrier = tags.get("barrier")
            if barrier in BARRIERS:
                kind = "barrier:" + barrier
            elif tags.get("natural") == "tree_row":
                kind = "tree_row"
            if kind is not None:
                pts = [(n.location.lon, n.location.lat) for n in o.nodes if n.location.valid()]
                if len(pts) >= 2:
                    out.lines.append((kind, np.asarray(pts, np.float64)))
        elif o.is_area():
            try:
                outers = []
                inners = []
                for outer in o.outer_rings():
                    outers.append(_ring_lonlat(outer))
                    inners.extend(_ring_lonlat(inner) for inner in o.inner_rings(outer))
            except Exception:  # rings with nodes outside a clipped extract
                continue
            if not outers:
                continue
            b = tags.get("building")
            if b is not None and b not in ("no", "roof", "carport", "canopy"):
                keep = {k: tags.get(k) for k in ("height", "building:levels", "roof:levels")}
                out.buildings.append(
                    (o.orig_id(), {k: v for k, v in keep.items() if v}, outers, inners)
                )
                continue
            if tags.get("amenity") == "parking":
                out.parking.append((outers, inners))
                continue
            for k in ("landuse", "natural", "leisure"):
                v = tags.get(k)
                if v is not None and (k, v) in _GREEN_TAGS:
                    out.areas.append(((k, v), outers, inners))
                    break
    return out


# ----------------------------------------------------------------------- projection


class Projector:
    """Vectorised lon/lat -> net x/y with the net's own projection (via sumolib)."""

    def __init__(self, location: dict[str, str]) -> None:
        import sumolib

        self.net = sumolib.net.Net()
        self.ok = bool(location.get("projParameter")) and location.get("projParameter") != "!"
        if location:
            self.net.setLocation(
                location.get("netOffset", "0,0"),
                location.get("convBoundary", ""),
                location.get("origBoundary", ""),
                location.get("projParameter", "!"),
            )

    def __call__(self, lonlat: np.ndarray) -> np.ndarray:
        if len(lonlat) == 0:
            return np.zeros((0, 2))
        if not self.ok:
            raise ValueError("the net has no geo-projection; cannot place OSM features")
        x, y = self.net.convertLonLat2XY(lonlat[:, 0], lonlat[:, 1])
        return np.column_stack([np.asarray(x, np.float64), np.asarray(y, np.float64)])


def project_all(proj: Projector, arrays: list[np.ndarray]) -> list[np.ndarray]:
    """Project many lon/lat arrays with one pyproj call."""
    if not arrays:
        return []
    lens = [len(a) for a in arrays]
    xy = proj(np.concatenate(arrays, axis=0))
    return np.split(xy, np.cumsum(lens)[:-1])
