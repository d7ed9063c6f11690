"""The signal and sign layers: traffic-light heads on poles, give-way and stop signs.

Every signal-controlled car lane gets a head at its stop line: the rightmost lane's on
a roadside pole, the others over their lane on the pole's arm. Each head remembers its
SUMO traffic light and link index, so the camera can light its lamps from the signal
state. Signs come from OSM ``give_way`` / ``stop`` nodes, placed on the approach they
belong to (the backs of signs are traffic sign too).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from semdrive.sensors import labels as L
from semdrive.sensors.lamps import LAMP_GREEN, LAMP_OFF_RGB, LAMP_RED, LAMP_YELLOW
from semdrive.sensors.scene.geometry import (
    box_faces,
    clean_polyline,
    cumlen,
    ngon,
    point_at,
    pole_billboard,
    right_of,
    sample_along,
    vertical_quads,
)
from semdrive.sensors.scene.layer import Batch, Part
from semdrive.sensors.scene.sources import Edge, Lane, Net

if TYPE_CHECKING:
    from semdrive.sensors.scene.builder import SceneBuilder

_HOUSING_RGB = (32, 33, 35)
_SIGNAL_POLE_RGB = (96, 98, 102)
_SIGN_POLE_RGB = (120, 120, 124)
_SIGN_RED = (196, 28, 30)
_SIGN_WHITE = (236, 236, 232)
_SIGN_BACK = (150, 152, 156)

# ------------------------------------------------------------------ traffic lights

_Link = tuple[int, str, str]  # link index, traffic-light id, direction


@dataclass
class _SignalSites:
    """Heads and their poles as placed, one pole per signalised edge."""

    head_pos: list[np.ndarray] = field(default_factory=list)
    head_dir: list[np.ndarray] = field(default_factory=list)  # travel direction at the head
    head_z: list[float] = field(default_factory=list)
    pole_pos: list[np.ndarray] = field(default_factory=list)
    pole_height: list[float] = field(default_factory=list)
    arm_tip: list[np.ndarray] = field(default_factory=list)  # == pole_pos: no arm


class TrafficSignals:
    """A head per signal-controlled car lane, on a roadside pole or over the lane."""

    def build(self, scene: SceneBuilder) -> None:
        links_by_lane, lanes_by_edge = _signal_lanes(scene.net)
        sites = _SignalSites()
        for eid in sorted(lanes_by_edge):
            _place_signals(scene, scene.net.edges[eid], lanes_by_edge[eid], links_by_lane, sites)
        if not sites.head_pos:
            return
        _signal_heads(
            scene, np.array(sites.head_pos), np.array(sites.head_dir), np.array(sites.head_z)
        )
        _signal_poles(
            scene, np.array(sites.pole_pos), np.array(sites.pole_height), np.array(sites.arm_tip)
        )


def _signal_lanes(net: Net) -> tuple[dict[str, list[_Link]], dict[str, list[Lane]]]:
    """The signal links of every controlled lane, and the controlled car lanes per edge."""
    links_by_lane: dict[str, list[_Link]] = {}
    for fe, fl, tl, link, direction in net.tl_links:
        e = net.edges.get(fe)
        if e is None or e.function != "normal":
            continue
        links_by_lane.setdefault(f"{fe}_{fl}", []).append((link, tl, direction))
    lanes_by_edge: dict[str, list[Lane]] = {}
    for lid in links_by_lane:
        ln = net.lanes.get(lid)
        if ln is not None and ln.is_car and len(clean_polyline(ln.shape)) >= 2:
            lanes_by_edge.setdefault(ln.edge, []).append(ln)
    return links_by_lane, lanes_by_edge


def _place_signals(
    scene: SceneBuilder,
    e: Edge,
    lanes: list[Lane],
    links_by_lane: dict[str, list[_Link]],
    sites: _SignalSites,
) -> None:
    """Heads of one edge's controlled lanes (shown state: the straight link's) and the
    pole beside its outer lane, tall with an arm when some head hangs over a lane."""
    outer = e.lanes[0]
    opts = clean_polyline(outer.shape)
    if len(opts) < 2:
        return
    beside, od = right_of(opts, cumlen(opts)[-1], outer.width / 2 + 0.7)
    pole = beside - od * 0.3
    overhead = False
    far_tip = pole
    for k, ln in enumerate(sorted(lanes, key=lambda ln: ln.index)):
        links = sorted(links_by_lane[ln.id])
        primary = next((lk for lk in links if lk[2] == "s"), links[0])
        pts = clean_polyline(ln.shape)
        end, d = point_at(pts, cumlen(pts)[-1])
        if k == 0 and ln.index == min(x.index for x in e.lanes if x.is_car):
            pos = pole - d * 0.25
            z = 2.9
        else:
            pos = end - d * 0.3
            z = 5.6
            overhead = True
            far_tip = pos
        scene.heads.append((primary[1], int(primary[0]), np.array([*pos, z])))
        sites.head_pos.append(pos)
        sites.head_dir.append(d)
        sites.head_z.append(z)
    sites.pole_pos.append(pole)
    sites.pole_height.append(6.4 if overhead else 3.5)
    sites.arm_tip.append(far_tip)


def _signal_heads(scene: SceneBuilder, pos: np.ndarray, d: np.ndarray, zc: np.ndarray) -> None:
    """Housing box (front faces the approaching lane) with red/yellow/green lamps."""
    g = len(pos)
    first = len(scene.heads) - g
    right = np.column_stack([d[:, 1], -d[:, 0]])
    hw, hd, hh = 0.2, 0.15, 0.55  # half width / depth / height of the housing
    box = box_faces(pos, d, right, zc, hw, hd, hh)
    housing = scene.mat(_HOUSING_RGB, L.TRAFFIC_LIGHT)
    parts = [Part(xyz, np.full(g, housing), nrm) for xyz, nrm in box]
    cu, cz = ngon(8)
    front = pos - d * (hd + 0.02)
    for colour, dz in ((LAMP_RED, 0.33), (LAMP_YELLOW, 0.0), (LAMP_GREEN, -0.33)):
        r = 0.13
        xyz = np.empty((g, 8, 3))
        xyz[:, :, :2] = front[:, None, :] + r * cu[None, :, None] * right[:, None, :]
        xyz[:, :, 2] = (zc + dz)[:, None] + r * cz[None, :]
        off = scene.mat(LAMP_OFF_RGB[colour], L.TRAFFIC_LIGHT)
        lamp = (first + np.arange(g)) * 4 + colour
        nrm = np.column_stack([-d, np.zeros(g)])
        parts.append(Part(xyz, np.full(g, off), nrm, lamp=lamp))
    scene.batches.append(Batch(pos, pos, np.full(g, 0.4, np.float32), parts))


def _signal_poles(scene: SceneBuilder, pp: np.ndarray, ph: np.ndarray, tip: np.ndarray) -> None:
    """Pole billboards, with an arm out to the farthest overhead head."""
    g = len(pp)
    pole_mat = np.full(g, scene.mat(_SIGNAL_POLE_RGB, L.POLE))
    pxyz, puu = pole_billboard(pp, 0.08, ph)
    arm = vertical_quads(pp, tip, 6.2, 6.35)
    has_arm = np.hypot(*(tip - pp).T) > 0.5
    radius = (np.hypot(*(tip - pp).T) + 0.5).astype(np.float32)
    parts = [
        Part(pxyz, pole_mat, u=puu, lod_f=0.16 / 0.3),
        Part(arm, pole_mat, lod_f=0.15 / 0.4, mask=has_arm),
    ]
    # the arm makes the group long: anchor at the pole, segment to the tip for depth
    scene.batches.append(Batch(pp, pp, radius, parts))


# --------------------------------------------------------------------------- signs


class YieldSigns:
    """OSM give_way / stop nodes: a sign on the right of the approach they belong to."""

    def build(self, scene: SceneBuilder) -> None:
        nodes = [p for p in scene.osm.points if p[0] in ("give_way", "stop")]
        if not nodes:
            return
        xy = scene.proj(np.array([(p[1], p[2]) for p in nodes]))
        approaches = _Approaches.of(scene.car_edges)
        if approaches is None:
            return
        pos, dirs, stop = [], [], []
        for (kind, _, _, direction), p in zip(nodes, xy, strict=True):
            found = approaches.best(p, direction)
            if found is None:
                continue
            at, d = _sign_site(*found)
            pos.append(at)
            dirs.append(d)
            stop.append(kind == "stop")
        if not pos:
            return
        _signs(scene, np.array(pos), np.array(dirs), np.array(stop))
        scene.stats["yield_signs"] = float(len(pos))


class _Approaches:
    """Points every metre along the rightmost car lane of every car edge, with the
    distance still to go to the edge's end (a sign stands before its junction)."""

    def __init__(
        self, edges: list[Edge], tree: cKDTree, owner: np.ndarray, togo: np.ndarray
    ) -> None:
        self.edges = edges
        self.tree = tree
        self.owner = owner  # index into edges of every point
        self.togo = togo

    @classmethod
    def of(cls, car_edges: list[Edge]) -> _Approaches | None:
        samples, owner, along = [], [], []
        edges = [e for e in car_edges if any(ln.is_car for ln in e.lanes)]
        for k, e in enumerate(edges):
            pts = clean_polyline(_rightmost_car_lane(e).shape)
            if len(pts) < 2:
                continue
            points, s = sample_along(pts, 1.0)
            samples.append(points)
            owner.append(np.full(len(s), k))
            along.append(s[-1] - s)
        if not samples:
            return None
        return cls(
            edges, cKDTree(np.concatenate(samples)), np.concatenate(owner), np.concatenate(along)
        )

    def best(self, p: np.ndarray, direction: str) -> tuple[Edge, float] | None:
        """The approach within 12 m of a node closest to its junction (distance to go plus
        twice the distance off the lane), honouring the node's OSM ``direction``."""
        best = None
        for i in self.tree.query_ball_point(p, r=12.0):
            e = self.edges[self.owner[i]]
            if direction == "forward" and e.id.startswith("-"):
                continue
            if direction == "backward" and not e.id.startswith("-"):
                continue
            score = self.togo[i] + 2.0 * float(np.hypot(*(self.tree.data[i] - p)))
            if best is None or score < best[0]:
                best = (score, e, i)
        if best is None:
            return None
        return best[1], self.togo[best[2]]


def _rightmost_car_lane(e: Edge) -> Lane:
    return next(x for x in e.lanes if x.is_car)


def _sign_site(e: Edge, togo_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and facing of a sign ``togo_m`` before an edge's end, beyond any sidewalk
    or bike lanes to the right of the rightmost car lane."""
    ln = _rightmost_car_lane(e)
    pts = clean_polyline(ln.shape)
    length = cumlen(pts)[-1]
    lateral = ln.width / 2 + 1.0 + sum(x.width for x in e.lanes if x.index < ln.index)
    return right_of(pts, max(length - togo_m, 0.0), lateral)


def _signs(scene: SceneBuilder, pos: np.ndarray, d: np.ndarray, is_stop: np.ndarray) -> None:
    """Sign poles with a red octagon (stop) or a red and white triangle (give way)."""
    g = len(pos)
    right = np.column_stack([d[:, 1], -d[:, 0]])
    pole = scene.mat(_SIGN_POLE_RGB, L.POLE)
    pxyz, puu = pole_billboard(pos, 0.04, 2.2)
    # an octagon for stop signs, a downward triangle (3 vertices padded to 8) for yield
    ou, oz = ngon(8)
    ou, oz = ou * 0.38, oz * 0.38
    t_u = np.array([-0.45, 0.45, 0.0])
    t_z = np.array([0.26, 0.26, -0.52])
    tri_u = np.concatenate([t_u, np.full(5, t_u[-1])])
    tri_z = np.concatenate([t_z, np.full(5, t_z[-1])])
    centre_z = 2.4

    def face(scale: float, offset: float) -> np.ndarray:
        uu = np.where(is_stop[:, None], ou[None, :], tri_u[None, :]) * scale
        zz = np.where(is_stop[:, None], oz[None, :], tri_z[None, :]) * scale + centre_z
        base = pos - d * offset
        xyz = np.empty((g, 8, 3))
        xyz[:, :, :2] = base[:, None, :] + uu[:, :, None] * right[:, None, :]
        xyz[:, :, 2] = zz
        return xyz

    front_n = np.column_stack([-d, np.zeros(g)])
    back_n = -front_n
    red = scene.mat(_SIGN_RED, L.TRAFFIC_SIGN)
    white = scene.mat(_SIGN_WHITE, L.TRAFFIC_SIGN)
    back = scene.mat(_SIGN_BACK, L.TRAFFIC_SIGN)
    parts = [
        Part(pxyz, np.full(g, pole), u=puu, lod_f=0.08 / 0.3),
        Part(face(1.0, 0.03), np.full(g, back), back_n),
        Part(face(1.0, 0.05), np.full(g, red), front_n),
        Part(face(0.55, 0.06), np.full(g, white), front_n, lod_f=0.4 / 1.5, mask=~is_stop),
    ]
    scene.batches.append(Batch(pos, pos, np.full(g, 0.6, np.float32), parts))
