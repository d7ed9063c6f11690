"""A seeded synthetic countryside, written as real OSM XML.

Helsinki has no fast winding roads, so the embedded world adds this map. It goes through
exactly the same code as real OSM data (netconvert, the road map, the map matcher), so it
is written as plain OSM XML with the usual tags and nothing else.

Layout (local metres, x east, y north, projected around ``ORIGIN_LAT_DEG/ORIGIN_LON_DEG``):

- a ring road: the main road (``highway=secondary``) runs west to east through the villages,
  which lie ``village_spacing_m`` apart on y = 0; a return road (``highway=tertiary``) runs
  back east to west about ``RETURN_OFFSET_M`` further south, joined to the main road by two
  wide half circles. Outside villages both are ``maxspeed=80`` and wind sinusoidally with
  ``winding_amplitude_m``/``winding_wavelength_m`` (curvature up to about A·(2π/λ)², > 0.01
  1/m with the defaults). The winding fades out smoothly (over ``RAMP_M``) before every
  intersection, so the stretches with curvature > 0.01 1/m keep > 100 m from any junction.
- villages: the main road is ``maxspeed=50`` there, with residential side streets (one
  four-way and two T intersections on the main road, a back street, a loop street that is
  ``oneway=yes`` in the first village), ``highway=give_way`` nodes on minor approaches,
  ``highway=traffic_signals`` at the four-way junction of every other village,
  ``highway=crossing`` nodes with short ``footway=crossing`` ways, and ``building=yes``
  footprints along the streets.
- middle villages are linked south to the return road (more intersections, route choice).
- ``landuse=forest`` / ``landuse=meadow`` polygons along the countryside roads.

Everything is drawn from ``random.Random(seed)`` and written with fixed formatting, so the
file is byte-identical for a seed.
"""

from __future__ import annotations

import itertools
import math
import os
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

ORIGIN_LAT_DEG = 60.30  # southern Finland, east of Helsinki: a plausible rural spot
ORIGIN_LON_DEG = 25.30
EARTH_RADIUS_M = 6_371_008.8

VILLAGE_HALF_LENGTH_M = 320.0  # the straight 50 km/h zone of the main road, each side
RAMP_M = 400.0  # length over which the winding fades in after a quiet zone
RETURN_OFFSET_M = 900.0  # mean distance of the return road south of the main road
NODE_SPACING_M = 10.0  # node spacing along roads (curvature is well resolved at R > 30 m)
GIVE_WAY_SETBACK_M = 12.0  # give-way node distance before the junction on minor roads
FOOTWAY_HALF_LENGTH_M = 14.0
QUIET_MARGIN_M = 30.0  # straight road kept on each side of an intersection outside villages

# Street offsets inside a village, relative to its centre (m).
_X_CROSS = -180.0  # four-way junction (signalised in every other village)
_X_LOOP = 0.0  # T junction where the loop street leaves the main road
_X_NORTH = 160.0  # T junction of the street to the back street
_X_CROSS_WALK = _X_CROSS - 30.0  # crossing on the main road, west of the four-way junction
_X_ZEBRA = 70.0  # mid-block zebra crossing on the main road
_Y_BACK = 230.0  # back street north of the main road
_Y_LOOP = -160.0  # loop street south of the main road
_Y_SOUTH_END = -230.0  # south end of the cross street (the link starts here)

Point = tuple[float, float]
Segment = tuple[Point, Point]


@dataclass
class _OsmData:
    """Nodes and ways in creation order (ids are sequential, so output is deterministic)."""

    nodes: list[tuple[float, float, dict[str, str]]] = field(default_factory=list)
    ways: list[tuple[list[int], dict[str, str]]] = field(default_factory=list)
    road_segments: list[tuple[Point, Point]] = field(default_factory=list)

    def node(self, xy: Point, tags: dict[str, str] | None = None) -> int:
        self.nodes.append((float(xy[0]), float(xy[1]), dict(tags or {})))
        return len(self.nodes)

    def way(self, refs: Sequence[int], tags: dict[str, str]) -> int:
        if len(refs) < 2:
            raise ValueError("an OSM way needs at least two nodes")
        self.ways.append((list(refs), dict(tags)))
        if tags.get("highway") not in (None, "footway"):
            for a, b in itertools.pairwise(refs):
                self.road_segments.append((self.xy(a), self.xy(b)))
        return len(self.ways)

    def xy(self, node_id: int) -> Point:
        x, y, _ = self.nodes[node_id - 1]
        return x, y

    def tag_node(self, node_id: int, tags: dict[str, str]) -> None:
        self.nodes[node_id - 1][2].update(tags)


def _smoothstep(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class _Winding:
    """Lateral offset y(x) of a winding road: a sinusoid with a slowly varying amplitude,
    faded out near quiet points/intervals (intersections, villages, road ends)."""

    amplitude_m: float  # the largest lateral offset
    wavelength_m: float
    phase_rad: float
    modulation_phase_rad: float
    quiet: tuple[tuple[float, float], ...]

    def envelope(self, x: float) -> float:
        distance_m = min(max(a - x, x - b, 0.0) for a, b in self.quiet)
        return _smoothstep(distance_m / RAMP_M)

    def offset(self, x: float) -> float:
        e = self.envelope(x)
        if e == 0.0:
            return 0.0
        # the amplitude breathes between 80 % and 100 % over ~3 wavelengths
        modulation = math.sin(
            2 * math.pi * x / (3.3 * self.wavelength_m) + self.modulation_phase_rad
        )
        amp = self.amplitude_m * (0.9 + 0.1 * modulation)
        return e * amp * math.sin(2 * math.pi * x / self.wavelength_m + self.phase_rad)


def _resample(curve: Callable[[float], float], x0: float, x1: float) -> list[Point]:
    """Points of y = curve(x) from x0 to x1 (either direction) at ~NODE_SPACING_M arc length,
    both ends included."""
    dense_step_m = 1.0
    n_dense = max(1, math.ceil(abs(x1 - x0) / dense_step_m))
    xs = [x0 + (x1 - x0) * i / n_dense for i in range(n_dense + 1)]
    pts = [(x, curve(x)) for x in xs]
    arc = [0.0]
    for (ax, ay), (bx, by) in itertools.pairwise(pts):
        arc.append(arc[-1] + math.hypot(bx - ax, by - ay))
    total_m = arc[-1]
    n_out = max(1, round(total_m / NODE_SPACING_M))
    out = [pts[0]]
    j = 0
    for k in range(1, n_out):
        target = total_m * k / n_out
        while arc[j + 1] < target:
            j += 1
        t = (target - arc[j]) / max(arc[j + 1] - arc[j], 1e-9)
        x = pts[j][0] + t * (pts[j + 1][0] - pts[j][0])
        out.append((x, curve(x)))
    out.append(pts[-1])
    return out


def _arc(center: Point, radius_m: float, a0_rad: float, a1_rad: float) -> list[Point]:
    """Points on a circular arc from angle a0 to a1 (both included)."""
    n = max(2, round(abs(a1_rad - a0_rad) * radius_m / NODE_SPACING_M))
    return [
        (
            center[0] + radius_m * math.cos(a0_rad + (a1_rad - a0_rad) * i / n),
            center[1] + radius_m * math.sin(a0_rad + (a1_rad - a0_rad) * i / n),
        )
        for i in range(n + 1)
    ]


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / L2))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def _road_path(osm: _OsmData, points: Sequence[Point], fixed: dict[int, int]) -> list[int]:
    """Node ids for a polyline; ``fixed`` maps point indices to existing node ids."""
    return [fixed[i] if i in fixed else osm.node(p) for i, p in enumerate(points)]


def _winding_road_nodes(
    osm: _OsmData,
    winding: _Winding,
    y_base: Callable[[float], float],
    breakpoints: Sequence[float],
    junctions: dict[float, int],
) -> list[tuple[float, list[int]]]:
    """Build a road along y = y_base(x) + winding(x) through sorted ``breakpoints``; returns
    for each interval (start x, node ids). Nodes at breakpoints that are in ``junctions``
    are reused, others created once and shared by neighbouring intervals."""

    def curve(x: float) -> float:
        return y_base(x) + winding.offset(x)

    shared: dict[float, int] = dict(junctions)
    out = []
    for x0, x1 in itertools.pairwise(breakpoints):
        pts = _resample(curve, x0, x1)
        refs = []
        for i, p in enumerate(pts):
            key = x0 if i == 0 else (x1 if i == len(pts) - 1 else None)
            if key is not None:
                if key not in shared:
                    shared[key] = osm.node((key, curve(key)))
                refs.append(shared[key])
            else:
                refs.append(osm.node(p))
        out.append((x0, refs))
    return out


def _way_tags(highway: str, maxspeed_kmh: int, name: str, sidewalk: str, **extra: str) -> dict:
    tags = {
        "highway": highway,
        "maxspeed": str(maxspeed_kmh),
        "name": name,
        "sidewalk": sidewalk,
        "surface": "asphalt",
    }
    tags.update(extra)
    return tags


def _straight(a: Point, b: Point) -> list[Point]:
    n = max(1, round(math.dist(a, b) / NODE_SPACING_M))
    return [(a[0] + (b[0] - a[0]) * i / n, a[1] + (b[1] - a[1]) * i / n) for i in range(n + 1)]


def _street(
    osm: _OsmData,
    stops: Sequence[tuple[Point, int | None]],
    tags: dict[str, str],
    give_way_near: Sequence[int] = (),
) -> int:
    """A straight-segment street through ``stops`` ((xy, existing node id or None)).
    ``give_way_near`` lists stop indices (junctions) next to which a give-way node is put on
    this street, GIVE_WAY_SETBACK_M before the junction."""
    refs: list[int] = []
    for k, (xy, nid) in enumerate(stops):
        if nid is None:
            nid = osm.node(xy)
        if k > 0:
            prev_xy = osm.xy(refs[-1])
            inner = _straight(prev_xy, xy)[1:-1]
            length_m = math.dist(prev_xy, xy)
            inner_nodes = [osm.node(p) for p in inner]
            # give-way nodes just before a junction, on this (minor) street
            for j_idx, at_end in ((k - 1, False), (k, True)):
                if j_idx in give_way_near and length_m > 2 * GIVE_WAY_SETBACK_M:
                    t = GIVE_WAY_SETBACK_M / length_m
                    if at_end:
                        t = 1.0 - t
                    p = (
                        prev_xy[0] + (xy[0] - prev_xy[0]) * t,
                        prev_xy[1] + (xy[1] - prev_xy[1]) * t,
                    )
                    gid = osm.node(p, {"highway": "give_way"})
                    # keep node order along the street
                    dists = [math.dist(prev_xy, osm.xy(n)) for n in inner_nodes]
                    d = math.dist(prev_xy, p)
                    pos = sum(1 for x in dists if x < d)
                    inner_nodes.insert(pos, gid)
            refs.extend(inner_nodes)
        refs.append(nid)
    return osm.way(refs, tags)


def _footway_crossing(osm: _OsmData, crossing_node: int, direction: Point, tags: dict) -> None:
    """A short footway across the road at ``crossing_node`` (``direction``: unit vector
    across the road), so pedestrians and netconvert see a real crossing."""
    osm.tag_node(crossing_node, tags)
    x, y = osm.xy(crossing_node)
    dx, dy = direction
    a = osm.node((x - dx * FOOTWAY_HALF_LENGTH_M, y - dy * FOOTWAY_HALF_LENGTH_M))
    b = osm.node((x + dx * FOOTWAY_HALF_LENGTH_M, y + dy * FOOTWAY_HALF_LENGTH_M))
    osm.way([a, crossing_node, b], {"highway": "footway", "footway": "crossing"})


def _rectangle(center: Point, length_m: float, width_m: float, angle_rad: float) -> list[Point]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    half = ((length_m / 2, width_m / 2), (-length_m / 2, width_m / 2))
    corners = [half[0], half[1], (-half[0][0], -half[0][1]), (-half[1][0], -half[1][1])]
    return [(center[0] + c * u - s * v, center[1] + s * u + c * v) for u, v in corners]


def _add_buildings(
    osm: _OsmData,
    rng: random.Random,
    streets: Sequence[tuple[Point, Point]],
    avoid: Sequence[Point],
) -> None:
    """House footprints along both sides of each street segment, kept clear of all roads,
    of each other and of the points in ``avoid`` (junctions, crossings)."""
    placed: list[tuple[Point, float]] = []
    # road segments bucketed on a coarse grid, so each house checks only its neighbourhood
    bucket_m = 100.0
    buckets: dict[tuple[int, int], list[tuple[Point, Point]]] = {}
    for s0, s1 in osm.road_segments:
        for key in {(math.floor(p[0] / bucket_m), math.floor(p[1] / bucket_m)) for p in (s0, s1)}:
            buckets.setdefault(key, []).append((s0, s1))

    def near_segments(x: float, y: float) -> list[tuple[Point, Point]]:
        bx, by = math.floor(x / bucket_m), math.floor(y / bucket_m)
        return [
            seg for i in (-1, 0, 1) for j in (-1, 0, 1) for seg in buckets.get((bx + i, by + j), [])
        ]

    for a, b in streets:
        length_m = math.dist(a, b)
        ux, uy = (b[0] - a[0]) / length_m, (b[1] - a[1]) / length_m
        nx, ny = -uy, ux
        along_m = 20.0 + rng.uniform(0.0, 8.0)
        while along_m < length_m - 15.0:
            for side in (1.0, -1.0):
                if rng.random() < 0.2:
                    continue
                house_l = rng.uniform(9.0, 15.0)
                house_w = rng.uniform(8.0, 12.0)
                setback_m = rng.uniform(13.0, 20.0) + house_w / 2
                cx = a[0] + ux * along_m + side * nx * setback_m
                cy = a[1] + uy * along_m + side * ny * setback_m
                radius_m = 0.5 * math.hypot(house_l, house_w)
                if any(math.dist((cx, cy), p) < radius_m + 22.0 for p in avoid):
                    continue
                if any(
                    _segment_distance((cx, cy), s0, s1) < radius_m + 7.0
                    for s0, s1 in near_segments(cx, cy)
                ):
                    continue
                if any(math.dist((cx, cy), q) < radius_m + r + 3.0 for q, r in placed):
                    continue
                angle = math.atan2(uy, ux) + math.radians(rng.uniform(-8.0, 8.0))
                corners = _rectangle((cx, cy), house_l, house_w, angle)
                refs = [osm.node(p) for p in corners]
                osm.way([*refs, refs[0]], {"building": "yes"})
                placed.append(((cx, cy), radius_m))
            along_m += rng.uniform(24.0, 34.0)


def _add_landuse(
    osm: _OsmData,
    rng: random.Random,
    road: Callable[[float], float],
    x_ranges: Sequence[tuple[float, float]],
    side: float,
    max_depth_m: float,
) -> None:
    """Forest/meadow patches along a road y = road(x), on one side (+1 north, -1 south)."""
    gap_m = 30.0
    clearance_m = 30.0
    for x0, x1 in x_ranges:
        x = x0
        while x < x1 - 150.0:
            length_m = min(rng.uniform(300.0, 700.0), x1 - x)
            depth_m = rng.uniform(0.4, 1.0) * max_depth_m
            landuse = "forest" if rng.random() < 0.55 else "meadow"
            n = max(2, round(length_m / 25.0))
            xs = [x + length_m * i / n for i in range(n + 1)]
            inner = [(xi, road(xi) + side * clearance_m) for xi in xs]
            outer = [(xi, road(xi) + side * (clearance_m + depth_m)) for xi in reversed(xs)]
            ring = inner + outer
            if side < 0:  # counter-clockwise outer rings, as OSM likes them
                ring.reverse()
            refs = [osm.node(p) for p in ring]
            osm.way([*refs, refs[0]], {"landuse": landuse})
            x += length_m + gap_m


def _write_xml(osm: _OsmData, path: Path) -> None:
    lat0 = math.radians(ORIGIN_LAT_DEG)

    def latlon(x: float, y: float) -> tuple[float, float]:
        lat = ORIGIN_LAT_DEG + math.degrees(y / EARTH_RADIUS_M)
        lon = ORIGIN_LON_DEG + math.degrees(x / (EARTH_RADIUS_M * math.cos(lat0)))
        return lat, lon

    coords = [latlon(x, y) for x, y, _ in osm.nodes]
    lats = [c[0] for c in coords]
    lons = [c[1] for c in coords]
    lines = [
        "<?xml version='1.0' encoding='UTF-8'?>",
        '<osm version="0.6" generator="semdrive countryside">',
        f'  <bounds minlat="{min(lats):.7f}" minlon="{min(lons):.7f}" '
        f'maxlat="{max(lats):.7f}" maxlon="{max(lons):.7f}"/>',
    ]
    for i, ((lat, lon), (_, _, tags)) in enumerate(zip(coords, osm.nodes, strict=True), start=1):
        head = f'  <node id="{i}" version="1" lat="{lat:.7f}" lon="{lon:.7f}"'
        if not tags:
            lines.append(head + "/>")
            continue
        lines.append(head + ">")
        lines.extend(
            f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in sorted(tags.items())
        )
        lines.append("  </node>")
    for i, (refs, tags) in enumerate(osm.ways, start=1):
        lines.append(f'  <way id="{i}" version="1">')
        lines.extend(f'    <nd ref="{r}"/>' for r in refs)
        lines.extend(
            f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in sorted(tags.items())
        )
        lines.append("  </way>")
    lines.append("</osm>")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    tmp.replace(path)


@dataclass(frozen=True)
class _Layout:
    """Where villages, road ends and the return road lie: everything the parameters fix
    before any random draw."""

    centres_x: tuple[float, ...]  # village centres on the main road (y = 0)
    x_west: float  # where the main road meets the western half circle
    x_east: float
    return_offset_m: float  # mean distance of the return road south of the main road
    winding_amplitude_m: float

    @classmethod
    def plan(cls, villages: int, village_spacing_m: float, winding_amplitude_m: float) -> _Layout:
        centres_x = tuple(k * village_spacing_m for k in range(villages))
        end_gap_m = 0.5 * village_spacing_m
        return cls(
            centres_x=centres_x,
            x_west=centres_x[0] - end_gap_m,
            x_east=centres_x[-1] + end_gap_m,
            return_offset_m=max(RETURN_OFFSET_M, 3.0 * winding_amplitude_m + 500.0),
            winding_amplitude_m=winding_amplitude_m,
        )

    @property
    def loop_radius_m(self) -> float:
        return self.return_offset_m / 2.0

    def signalised(self, k: int) -> bool:
        """Every other village has traffic signals at its four-way junction."""
        return k % 2 == 0

    def linked(self, k: int) -> bool:
        """Middle villages have a link street south to the return road."""
        return 0 < k < len(self.centres_x) - 1

    @property
    def link_x(self) -> list[float]:
        """x of the link streets (they continue the villages' cross streets)."""
        return [c + _X_CROSS for k, c in enumerate(self.centres_x) if self.linked(k)]

    def village_at(self, x: float) -> int | None:
        """Index of the village whose 50 km/h zone contains ``x`` (None: countryside)."""
        for k, c in enumerate(self.centres_x):
            if c - VILLAGE_HALF_LENGTH_M - 1e-6 <= x < c + VILLAGE_HALF_LENGTH_M - 1e-6:
                return k
        return None

    def main_quiet(self) -> tuple[tuple[float, float], ...]:
        """Where the main road runs straight: its ends and the village zones."""
        return (
            (self.x_west, self.x_west),
            (self.x_east, self.x_east),
            *((c - VILLAGE_HALF_LENGTH_M, c + VILLAGE_HALF_LENGTH_M) for c in self.centres_x),
        )

    def return_quiet(self) -> tuple[tuple[float, float], ...]:
        """Where the return road runs straight: its ends and around the link junctions."""
        return (
            (self.x_west, self.x_west),
            (self.x_east, self.x_east),
            *((x - QUIET_MARGIN_M, x + QUIET_MARGIN_M) for x in self.link_x),
        )


def _check_parameters(
    villages: int,
    village_spacing_m: float,
    winding_amplitude_m: float,
    winding_wavelength_m: float,
) -> None:
    """Reject parameters for which the layout's geometry does not fit together."""
    if villages < 1:
        raise ValueError("the countryside needs at least one village")
    if village_spacing_m < 2 * VILLAGE_HALF_LENGTH_M + 2 * RAMP_M:
        raise ValueError(
            f"village_spacing_m={village_spacing_m} leaves no room for winding roads "
            f"(needs >= {2 * VILLAGE_HALF_LENGTH_M + 2 * RAMP_M:.0f} m)"
        )
    if winding_amplitude_m < 0 or winding_wavelength_m <= 0:
        raise ValueError("winding amplitude must be >= 0 and wavelength > 0")


def _draw_winding(
    rng: random.Random,
    amplitude_m: float,
    wavelength_m: float,
    wavelength_jitter: tuple[float, float],
    quiet: tuple[tuple[float, float], ...],
) -> _Winding:
    """A winding with jittered amplitude, wavelength and phases (four draws, in this order),
    so the two roads of a countryside do not wind in step."""
    return _Winding(
        amplitude_m=amplitude_m * rng.uniform(0.9, 1.0),
        wavelength_m=wavelength_m * rng.uniform(*wavelength_jitter),
        phase_rad=rng.uniform(0.0, 2 * math.pi),
        modulation_phase_rad=rng.uniform(0.0, 2 * math.pi),
        quiet=quiet,
    )


def _main_road_fixed_nodes(osm: _OsmData, layout: _Layout) -> tuple[dict[float, int], list[float]]:
    """The main road's nodes at given x (junctions, crossings, ends), created before the road
    itself so the road reuses them; returns them by x, and the x of the crossings."""
    fixed: dict[float, int] = {}
    crossings: list[tuple[float, dict[str, str]]] = []
    for k, c in enumerate(layout.centres_x):
        for dx in (_X_CROSS, _X_LOOP, _X_NORTH):
            signals = dx == _X_CROSS and layout.signalised(k)
            tags = {"highway": "traffic_signals"} if signals else {}
            fixed[c + dx] = osm.node((c + dx, 0.0), tags)
        # unsignalised crossings only: a crossing=traffic_signals node would make netconvert
        # build a traffic light that the map (highway=traffic_signals) does not know about
        crossings.append((c + _X_CROSS_WALK, {"highway": "crossing", "crossing": "uncontrolled"}))
        crossings.append((c + _X_ZEBRA, {"highway": "crossing", "crossing": "zebra"}))
    for x, tags in crossings:
        fixed[x] = osm.node((x, 0.0), tags)
    fixed[layout.x_west] = osm.node((layout.x_west, 0.0))
    fixed[layout.x_east] = osm.node((layout.x_east, 0.0))
    return fixed, [x for x, _ in crossings]


def _group_by_village(
    intervals: Sequence[tuple[float, list[int]]], layout: _Layout
) -> list[tuple[int | None, list[int]]]:
    """Merge consecutive road intervals in the same village (or countryside) into one way."""
    groups: list[tuple[int | None, list[int]]] = []
    for x0, refs in intervals:
        k = layout.village_at(x0)
        if groups and groups[-1][0] == k:
            groups[-1][1].extend(refs[1:])
        else:
            groups.append((k, list(refs)))
    return groups


def _add_main_road(osm: _OsmData, layout: _Layout, winding: _Winding) -> dict[float, int]:
    """The main road west to east through the villages, with its crossings; returns its
    fixed nodes by x (the village streets and the return road join there)."""
    fixed, crossings_x = _main_road_fixed_nodes(osm, layout)
    zone_edges = [c + s * VILLAGE_HALF_LENGTH_M for c in layout.centres_x for s in (-1.0, 1.0)]
    breakpoints = sorted({layout.x_west, layout.x_east, *zone_edges, *fixed})
    intervals = _winding_road_nodes(osm, winding, lambda x: 0.0, breakpoints, fixed)
    for k, refs in _group_by_village(intervals, layout):
        if k is None:
            osm.way(refs, _way_tags("secondary", 80, "Maantie", "no"))
        else:
            osm.way(refs, _way_tags("secondary", 50, f"Kylätie {k + 1}", "both"))
    for x in crossings_x:
        _footway_crossing(osm, fixed[x], (0.0, 1.0), {})
    return fixed


def _return_road_y(layout: _Layout, winding: _Winding) -> Callable[[float], float]:
    """The return road's lateral position y(x), south of the main road."""

    def return_y(x: float) -> float:
        return -layout.return_offset_m + winding.offset(x)

    return return_y


def _add_return_road(
    osm: _OsmData,
    layout: _Layout,
    winding: _Winding,
    main_fixed: dict[float, int],
) -> dict[float, int]:
    """The return road east to west with the half circles from and to the main road's ends,
    one way between consecutive link junctions; returns the link junction nodes by x."""
    return_y = _return_road_y(layout, winding)
    radius_m = layout.loop_radius_m
    east_end, west_end = main_fixed[layout.x_east], main_fixed[layout.x_west]
    east_arc = _arc((layout.x_east, -radius_m), radius_m, math.pi / 2, -math.pi / 2)
    west_arc = _arc((layout.x_west, -radius_m), radius_m, 3 * math.pi / 2, math.pi / 2)
    east_bottom = osm.node(east_arc[-1])
    west_bottom = osm.node(west_arc[0])
    east_refs = _road_path(osm, east_arc, {0: east_end, len(east_arc) - 1: east_bottom})
    link_nodes = {x: osm.node((x, return_y(x))) for x in layout.link_x}
    junctions = {layout.x_east: east_bottom, layout.x_west: west_bottom, **link_nodes}
    breaks = sorted(junctions, reverse=True)
    intervals = _winding_road_nodes(osm, winding, return_y, breaks, junctions)
    west_refs = _road_path(osm, west_arc, {0: west_bottom, len(west_arc) - 1: west_end})
    ways: list[list[int]] = [[]]
    for x0, refs in intervals:
        ways[-1].extend(refs if not ways[-1] else refs[1:])
        end_x = breaks[breaks.index(x0) + 1]
        if end_x in link_nodes:
            ways.append([])
    ways[0] = east_refs + ways[0][1:]
    ways[-1] = ways[-1] + west_refs[1:]
    for i, refs in enumerate(ways):
        osm.way(refs, _way_tags("tertiary", 80, f"Metsätie {i + 1}", "no"))
    return link_nodes


def _add_village_streets(
    osm: _OsmData,
    layout: _Layout,
    k: int,
    main_fixed: dict[float, int],
    link_nodes: dict[float, int],
) -> None:
    """Village ``k``'s side streets: the cross street (with a zebra), the street to the back
    street, the back street, the loop street and, for linked villages, the link south."""
    c = layout.centres_x[k]
    j_cross = main_fixed[c + _X_CROSS]
    j_loop = main_fixed[c + _X_LOOP]
    j_north = main_fixed[c + _X_NORTH]
    xa = c + _X_CROSS
    back_a = osm.node((xa, _Y_BACK))
    back_b = osm.node((c + _X_NORTH, _Y_BACK))
    loop_a = osm.node((xa, _Y_LOOP))
    south_end = osm.node((xa, _Y_SOUTH_END))
    res = "residential"
    minor_gw = () if layout.signalised(k) else (0,)
    street_crossing = osm.node((xa, 40.0))
    _street(
        osm,
        [((xa, 0.0), j_cross), ((xa, 40.0), street_crossing), ((xa, _Y_BACK), back_a)],
        _way_tags(res, 50, f"Koulutie {k + 1}", "both"),
        give_way_near=minor_gw,
    )
    _footway_crossing(
        osm, street_crossing, (1.0, 0.0), {"highway": "crossing", "crossing": "zebra"}
    )
    _street(
        osm,
        [((xa, 0.0), j_cross), ((xa, _Y_LOOP), loop_a), ((xa, _Y_SOUTH_END), south_end)],
        _way_tags(res, 50, f"Koulutie {k + 1}", "both"),
        give_way_near=minor_gw,
    )
    _street(
        osm,
        [((c + _X_NORTH, 0.0), j_north), ((c + _X_NORTH, _Y_BACK), back_b)],
        _way_tags(res, 50, f"Myllytie {k + 1}", "both"),
        give_way_near=(0,),
    )
    _street(
        osm,
        [
            ((c - VILLAGE_HALF_LENGTH_M, _Y_BACK), None),
            ((xa, _Y_BACK), back_a),
            ((c + _X_NORTH, _Y_BACK), back_b),
            ((c + VILLAGE_HALF_LENGTH_M - 40.0, _Y_BACK), None),
        ],
        _way_tags(res, 50, f"Takatie {k + 1}", "both"),
    )
    loop_tags = _way_tags(res, 50, f"Kujatie {k + 1}", "both")
    loop_gw: tuple[int, ...] = (0, 2)
    if k == 0:  # the one one-way street: leaves the main road, so no give-way there
        loop_tags["oneway"] = "yes"
        loop_gw = (2,)
    _street(
        osm,
        [((c + _X_LOOP, 0.0), j_loop), ((c + _X_LOOP, _Y_LOOP), None), ((xa, _Y_LOOP), loop_a)],
        loop_tags,
        give_way_near=loop_gw,
    )
    if layout.linked(k):
        link_node = link_nodes[xa]
        _street(
            osm,
            [((xa, _Y_SOUTH_END), south_end), (osm.xy(link_node), link_node)],
            _way_tags("tertiary", 60, f"Kylän raitti {k + 1}", "no"),
            give_way_near=(1,),
        )


def _village_house_streets(c: float) -> list[Segment]:
    """The street segments of the village centred at ``c`` that houses line."""
    xa = c + _X_CROSS
    return [
        ((c - VILLAGE_HALF_LENGTH_M, 0.0), (c + VILLAGE_HALF_LENGTH_M, 0.0)),
        ((xa, _Y_SOUTH_END), (xa, _Y_BACK)),
        ((c + _X_NORTH, 0.0), (c + _X_NORTH, _Y_BACK)),
        ((c - VILLAGE_HALF_LENGTH_M, _Y_BACK), (c + VILLAGE_HALF_LENGTH_M - 40.0, _Y_BACK)),
        ((c + _X_LOOP, 0.0), (c + _X_LOOP, _Y_LOOP)),
        ((c + _X_LOOP, _Y_LOOP), (xa, _Y_LOOP)),
    ]


def _village_keep_clear(c: float) -> list[Point]:
    """Junctions and crossings of the village centred at ``c``, which houses keep clear of."""
    xa = c + _X_CROSS
    points = [(c + dx, 0.0) for dx in (_X_CROSS, _X_LOOP, _X_NORTH, _X_CROSS_WALK, _X_ZEBRA)]
    return [*points, (xa, 40.0), (xa, _Y_BACK), (c + _X_NORTH, _Y_BACK), (xa, _Y_LOOP)]


def _long_stretches(cuts: Sequence[float]) -> list[tuple[float, float]]:
    """The intervals (cuts[0], cuts[1]), (cuts[2], cuts[3]), ... longer than 200 m."""
    return [(a, b) for a, b in zip(cuts[0::2], cuts[1::2], strict=True) if b - a > 200.0]


def _add_countryside_landuse(
    osm: _OsmData,
    rng: random.Random,
    layout: _Layout,
    main_y: Callable[[float], float],
    return_y: Callable[[float], float],
) -> None:
    """Forest and meadow along both roads outside the villages and away from the links; the
    patches between the two roads are kept shallow enough not to overlap."""
    village_cuts = [
        v
        for c in layout.centres_x
        for v in (c - VILLAGE_HALF_LENGTH_M - 60.0, c + VILLAGE_HALF_LENGTH_M + 60.0)
    ]
    free = _long_stretches([layout.x_west, *village_cuts, layout.x_east])
    between_m = layout.return_offset_m - 2.2 * layout.winding_amplitude_m - 60.0
    depth_cap_m = max(60.0, min(300.0, between_m / 2.0 - 40.0))
    _add_landuse(osm, rng, main_y, free, +1.0, 300.0)
    _add_landuse(osm, rng, main_y, free, -1.0, depth_cap_m)
    link_cuts = [v for x in layout.link_x for v in (x - 60.0, x + 60.0)]
    ret_free = _long_stretches([layout.x_west + 100.0, *link_cuts, layout.x_east - 100.0])
    _add_landuse(osm, rng, return_y, ret_free, -1.0, 300.0)
    _add_landuse(osm, rng, return_y, ret_free, +1.0, depth_cap_m)


def write_countryside_osm(
    path: str | os.PathLike[str],
    *,
    seed: int,
    villages: int,
    village_spacing_m: float,
    winding_amplitude_m: float,
    winding_wavelength_m: float,
) -> Path:
    """Write the seeded countryside to ``path`` (OSM XML, atomically) and return the path.

    The steps run in a fixed order (node and way ids are sequential, random draws shared),
    so the file is byte-identical for a seed."""
    _check_parameters(villages, village_spacing_m, winding_amplitude_m, winding_wavelength_m)
    path = Path(path)
    rng = random.Random(seed)
    osm = _OsmData()
    layout = _Layout.plan(villages, village_spacing_m, winding_amplitude_m)
    main_winding = _draw_winding(
        rng, winding_amplitude_m, winding_wavelength_m, (0.95, 1.1), layout.main_quiet()
    )
    return_winding = _draw_winding(
        rng, winding_amplitude_m, winding_wavelength_m, (1.0, 1.25), layout.return_quiet()
    )
    main_fixed = _add_main_road(osm, layout, main_winding)
    link_nodes = _add_return_road(osm, layout, return_winding, main_fixed)
    house_streets: list[Segment] = []
    keep_clear: list[Point] = []
    for k, c in enumerate(layout.centres_x):
        _add_village_streets(osm, layout, k, main_fixed, link_nodes)
        house_streets += _village_house_streets(c)
        keep_clear += _village_keep_clear(c)
    _add_buildings(osm, rng, house_streets, keep_clear)
    _add_countryside_landuse(
        osm, rng, layout, main_winding.offset, _return_road_y(layout, return_winding)
    )
    _write_xml(osm, path)
    return path
