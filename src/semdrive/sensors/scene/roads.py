"""The road layer: road and sidewalk surfaces, lane markings, stop lines and crossings.

Everything comes from the SUMO net: lanes buffered by half their width, junction
shapes, walking areas. Lanes that carry cars, trams or on-street bike lanes are road;
stand-alone footways and cycleways are sidewalk. Only main road types (or fast roads
of an untyped net) get edge and centre lines; lanes of one direction are always divided.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely

from semdrive.sensors.scene.geometry import (
    clean_polyline,
    cumlen,
    dash_intervals,
    interval_quads,
    lane_polygons,
    offset_polyline,
    polygon,
)
from semdrive.sensors.scene.sources import Edge, Lane, Net

if TYPE_CHECKING:
    from semdrive.sensors.scene.builder import SceneBuilder

# Road types that get centre and edge lines (residential/service streets stay unmarked).
_MARKED_TYPES = frozenset(
    [
        "motorway",
        "motorway_link",
        "trunk",
        "trunk_link",
        "primary",
        "primary_link",
        "secondary",
        "secondary_link",
        "tertiary",
        "tertiary_link",
    ]
)
_LINE_WIDTH_M = 0.12  # lane lines, painted at 0.06 m either side of their centre line


@dataclass
class _RoadPaint:
    """Lane centre lines to buffer and markings to paint, in the order they are found."""

    road_lines: list[np.ndarray] = field(default_factory=list)
    road_widths: list[float] = field(default_factory=list)
    sidewalk_lines: list[np.ndarray] = field(default_factory=list)
    sidewalk_widths: list[float] = field(default_factory=list)
    marks: list[np.ndarray] = field(default_factory=list)  # quads (k, 4, 2)
    solid_lines: list[np.ndarray] = field(default_factory=list)

    def dashes(
        self, line: np.ndarray, dash_m: float, gap_m: float, phase_m: float, width_m: float
    ) -> None:
        """A dashed line (or zebra stripes) along ``line``."""
        s0, s1 = dash_intervals(cumlen(line)[-1], dash_m, gap_m, phase_m)
        if len(s0):
            self.marks.append(interval_quads(line, s0, s1, width_m))


class RoadSurfaces:
    """Road and sidewalk ground with its markings; leaves the car edges and the road and
    sidewalk footprints to the layers that keep trees and lamps off them."""

    def build(self, scene: SceneBuilder) -> None:
        net = scene.net
        paint = _RoadPaint()
        car_pairs = {
            (e.from_node, e.to_node)
            for e in net.edges.values()
            if e.function == "normal" and any(ln.is_car for ln in e.lanes)
        }
        for e in net.edges.values():
            if e.function == "walkingarea":
                _walking_area(scene, e)
                continue
            if e.function == "crossing":
                _crossing(paint, e)
                continue
            has_car = any(ln.is_car for ln in e.lanes)
            _lane_surfaces(paint, e, has_car)
            if has_car:
                scene.car_edges.append(e)
                _lane_markings(paint, e, car_pairs)
        _stop_lines(paint, net)
        _junction_areas(scene, net)
        _paint_ground(scene, paint)
        scene.road_geoms = list(scene.ground["road"])
        scene.walk_geoms = list(scene.ground["sidewalk"])


def _walking_area(scene: SceneBuilder, e: Edge) -> None:
    """The walkable corners of a junction, as sidewalk."""
    for ln in e.lanes:
        p = polygon(ln.shape)
        if p is not None:
            scene.ground["sidewalk"].append(p)


def _crossing(paint: _RoadPaint, e: Edge) -> None:
    """A pedestrian crossing: road surface with zebra stripes across it."""
    for ln in e.lanes:
        pts = clean_polyline(ln.shape)
        if len(pts) < 2:
            continue
        paint.road_lines.append(pts)
        paint.road_widths.append(ln.width)
        paint.dashes(pts, 0.5, 0.5, 0.3, max(ln.width - 0.6, 1.0))


def _lane_surfaces(paint: _RoadPaint, e: Edge, has_car: bool) -> None:
    """Road for car and tram lanes and bike lanes beside cars, sidewalk for the rest."""
    for ln in e.lanes:
        pts = clean_polyline(ln.shape)
        if len(pts) < 2:
            continue
        if ln.is_car or ln.is_tram or (has_car and ln.is_bike_or_ped and not ln.is_ped_only):
            paint.road_lines.append(pts)
            paint.road_widths.append(ln.width)
        elif ln.is_bike_or_ped:
            paint.sidewalk_lines.append(pts)
            paint.sidewalk_widths.append(ln.width)


def _lane_markings(paint: _RoadPaint, e: Edge, car_pairs: set[tuple[str, str]]) -> None:
    """Dashes between the car lanes of an edge; edge and centre lines on main roads."""
    cars = [ln for ln in e.lanes if ln.is_car and len(clean_polyline(ln.shape)) >= 2]
    if not cars:
        return
    for la, lb in itertools.pairwise(cars):
        if lb.index == la.index + 1:
            line = offset_polyline(clean_polyline(la.shape), la.width / 2)
            paint.dashes(line, 3.0, 6.0, 1.5, _LINE_WIDTH_M)
    if e.road_type in _MARKED_TYPES or (not e.type and cars[0].speed >= 13.8):
        _edge_and_centre_lines(paint, e, cars, car_pairs)


def _edge_and_centre_lines(
    paint: _RoadPaint, e: Edge, cars: list[Lane], car_pairs: set[tuple[str, str]]
) -> None:
    """A solid right edge line; on the left a centre line or, one-way, a solid edge line."""
    right = cars[0]
    pts = clean_polyline(right.shape)
    paint.solid_lines.append(offset_polyline(pts, -(right.width / 2 - 0.25)))
    left = cars[-1]
    pts = clean_polyline(left.shape)
    if (e.to_node, e.from_node) not in car_pairs:
        paint.solid_lines.append(offset_polyline(pts, left.width / 2 - 0.25))
    elif e.from_node < e.to_node:  # draw a two-way road's centre line once
        line = offset_polyline(pts, left.width / 2)
        if len(cars) >= 2:
            paint.solid_lines.append(line)
        else:
            paint.dashes(line, 3.0, 9.0, 2.0, _LINE_WIDTH_M)


def _stop_lines(paint: _RoadPaint, net: Net) -> None:
    """A stop line at the end of every signal-controlled car lane."""
    stop_lanes = {f"{fe}_{fl}" for fe, fl, _, _, _ in net.tl_links}
    for lid in sorted(stop_lanes):
        ln = net.lanes.get(lid)
        if ln is None or not ln.is_car:
            continue
        pts = clean_polyline(ln.shape)
        if len(pts) < 2:
            continue
        length = cumlen(pts)[-1]
        if length < 1.5:
            continue
        paint.marks.append(
            interval_quads(pts, np.array([length - 0.6]), np.array([length - 0.1]), ln.width - 0.3)
        )


def _junction_areas(scene: SceneBuilder, net: Net) -> None:
    """Junction areas: road where any incoming lane carries vehicles, else sidewalk."""
    for _jid, jtype, shape, inc in net.junctions:
        if len(shape) < 3 or jtype == "dead_end":
            continue
        inc_lanes = [net.lanes[i] for i in inc if i in net.lanes]
        if any(ln.is_car or ln.is_tram for ln in inc_lanes):
            layer = "road"
        elif inc_lanes and all(ln.is_bike_or_ped for ln in inc_lanes):
            layer = "sidewalk"
        else:
            continue
        p = polygon(shape)
        if p is not None:
            scene.ground[layer].append(p)


def _paint_ground(scene: SceneBuilder, paint: _RoadPaint) -> None:
    """Lane surfaces, then solid lines, then dashes and stripes onto the ground layers."""
    for layer, centre_lines, widths in (
        ("road", paint.road_lines, paint.road_widths),
        ("sidewalk", paint.sidewalk_lines, paint.sidewalk_widths),
    ):
        if centre_lines:
            scene.ground[layer].extend(lane_polygons(centre_lines, widths))
    if paint.solid_lines:
        lines = [shapely.LineString(p) for p in paint.solid_lines if len(p) >= 2]
        scene.ground["marking"].extend(
            shapely.buffer(
                np.array(lines, dtype=object), _LINE_WIDTH_M / 2, cap_style="flat"
            ).tolist()
        )
    if paint.marks:
        quads = np.concatenate(paint.marks, axis=0)
        scene.ground["marking"].extend(shapely.polygons(quads).tolist())
