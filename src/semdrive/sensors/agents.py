"""The road users the camera draws: one polygon template per agent kind, posed per frame.

A template is a handful of polygons in normalised local units (x along the heading, y
to the left, z up; scaled by the agent's length, width and height): boxes for bodies,
decals for windows and lights, billboards (always facing the camera) for people and
wheels. Posing is vectorised over all visible agents of a kind; each sub-box of a
template is its own painter's group, so a truck's cab and cargo sort separately.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np

from semdrive.sensors import labels as L
from semdrive.sensors.scene.geometry import ngon
from semdrive.world.state import AgentState

# world vertices, polygon offsets, colours, labels, painter's depth of each polygon
Polys: TypeAlias = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
# the camera's frustum test of circles: (dx, dy, dist, radius, fwd) -> visible
InView: TypeAlias = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray
]

_SUN = np.array([0.35, -0.94, 0.0])  # towards the sun, as the scene's walls are shaded

# ------------------------------------------------------------------------ templates


def _quad_x(x: float, y0: float, y1: float, z0: float, z1: float) -> np.ndarray:
    return np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]])


def _quad_y(y: float, x0: float, x1: float, z0: float, z1: float) -> np.ndarray:
    return np.array([[x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]])


_Colour: TypeAlias = tuple[str, object]  # ("body", brightness factor) | ("fixed", rgb)
_Face: TypeAlias = tuple[np.ndarray, tuple[float, float, float], bool]


def _box(
    x0: float, x1: float, y0: float, y1: float, z0: float, z1: float, *, top: bool = True
) -> list[_Face]:
    """Faces (verts, normal, is_top) of an axis-aligned box in the agent's local frame."""
    faces = [
        (_quad_x(x1, y0, y1, z0, z1), (1.0, 0.0, 0.0), False),
        (_quad_x(x0, y0, y1, z0, z1), (-1.0, 0.0, 0.0), False),
        (_quad_y(y1, x0, x1, z0, z1), (0.0, 1.0, 0.0), False),
        (_quad_y(y0, x0, x1, z0, z1), (0.0, -1.0, 0.0), False),
    ]
    if top:
        t = np.array([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
        faces.append((t, (0.0, 0.0, 1.0), True))
    return faces


_EPS = 0.004  # decals sit this far (in normalised units) in front of their face
_DARK = (28, 28, 30)
_GLASS = (44, 54, 68)
_REAR_LIGHT = (176, 18, 18)
_HEAD_LIGHT = (228, 228, 206)
_SKIN = (222, 178, 146)
_TROUSERS = (46, 48, 66)


class _Template:
    """Polygons of one agent kind in normalised local units (x along, y left, z up)."""

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []  # (8, 3) each, padded
        self.billboard: list[bool] = []
        self.normal: list[tuple[float, float, float]] = []
        self.colour: list[_Colour] = []
        self.label: list[int] = []  # -1 = the agent kind's label
        self.group: list[int] = []  # sub-box index (its own painter's group)
        self.boxes: list[tuple[float, float, float, float]] = []  # footprint per sub-box

    def sub_box(self, x0: float, x1: float, y0: float, y1: float) -> int:
        self.boxes.append((x0, x1, y0, y1))
        return len(self.boxes) - 1

    def add(
        self,
        verts: np.ndarray | Sequence[Sequence[float]],
        normal: Sequence[float],
        colour: _Colour,
        *,
        label: int = -1,
        group: int = 0,
        billboard: bool = False,
    ) -> None:
        v = np.asarray(verts, np.float64)
        pad = np.concatenate([v, np.repeat(v[-1:], 8 - len(v), axis=0)])
        self.verts.append(pad)
        self.normal.append(tuple(normal))
        self.colour.append(colour)
        self.label.append(label)
        self.group.append(group)
        self.billboard.append(billboard)

    def add_box(
        self,
        box: tuple[float, float, float, float, float, float],
        colour_side: _Colour,
        colour_top: _Colour,
        *,
        group: int = 0,
        top: bool = True,
    ) -> None:
        for v, n, is_top in _box(*box, top=top):
            self.add(v, n, colour_top if is_top else colour_side, group=group)

    def freeze(self) -> _Template:
        self.v = np.stack(self.verts)  # (P, 8, 3)
        self.n = np.array(self.normal, np.float64)
        self.lab = np.array(self.label, np.int16)
        self.grp = np.array(self.group, np.int64)
        self.bb = np.array(self.billboard, bool)
        self.factor = np.array([c[1] if c[0] == "body" else 0.0 for c in self.colour])
        self.fixed = np.array(
            [c[1] if c[0] == "fixed" else (0, 0, 0) for c in self.colour], np.float32
        )
        self.is_body = np.array([c[0] == "body" for c in self.colour])
        self.bx = np.array(self.boxes, np.float64)
        return self


def _lights(
    t: _Template, z0: float, z1: float, group: int, xf: float = 0.5, xb: float = -0.5
) -> None:
    for y0, y1 in ((-0.45, -0.3), (0.3, 0.45)):
        t.add(_quad_x(xb - _EPS, y0, y1, z0, z1), (-1, 0, 0), ("fixed", _REAR_LIGHT), group=group)
        t.add(_quad_x(xf + _EPS, y0, y1, z0, z1), (1, 0, 0), ("fixed", _HEAD_LIGHT), group=group)


def _bands(t: _Template, x0: float, x1: float, z1: float, group: int) -> None:
    """Dark lower band (wheels and shadow) on the four sides of a body."""
    t.add(_quad_x(x1 + _EPS, -0.5, 0.5, 0, z1), (1, 0, 0), ("fixed", _DARK), group=group)
    t.add(_quad_x(x0 - _EPS, -0.5, 0.5, 0, z1), (-1, 0, 0), ("fixed", _DARK), group=group)
    t.add(_quad_y(0.5 + _EPS, x0, x1, 0, z1), (0, 1, 0), ("fixed", _DARK), group=group)
    t.add(_quad_y(-0.5 - _EPS, x0, x1, 0, z1), (0, -1, 0), ("fixed", _DARK), group=group)


def _car() -> _Template:
    t = _Template()
    g = t.sub_box(-0.5, 0.5, -0.5, 0.5)
    t.add_box((-0.5, 0.5, -0.5, 0.5, 0.0, 0.52), ("body", 1.0), ("body", 0.92), group=g)
    _bands(t, -0.5, 0.5, 0.16, g)
    _lights(t, 0.3, 0.44, g)
    t.add_box((-0.38, 0.2, -0.44, 0.44, 0.52, 1.0), ("fixed", _GLASS), ("body", 0.6), group=g)
    return t.freeze()


def _truck() -> _Template:
    t = _Template()
    cab = t.sub_box(0.3, 0.5, -0.5, 0.5)
    cargo = t.sub_box(-0.5, 0.3, -0.5, 0.5)
    t.add_box((0.3, 0.5, -0.5, 0.5, 0.0, 0.8), ("body", 1.0), ("body", 0.7), group=cab)
    t.add(_quad_x(0.5 + _EPS, -0.45, 0.45, 0.5, 0.75), (1, 0, 0), ("fixed", _GLASS), group=cab)
    for y, ny in ((0.5 + _EPS, 1), (-0.5 - _EPS, -1)):
        t.add(_quad_y(y, 0.36, 0.47, 0.5, 0.75), (0, ny, 0), ("fixed", _GLASS), group=cab)
    t.add(_quad_x(0.5 + 2 * _EPS, -0.5, 0.5, 0.0, 0.14), (1, 0, 0), ("fixed", _DARK), group=cab)
    for y0, y1 in ((-0.45, -0.3), (0.3, 0.45)):
        t.add(
            _quad_x(0.5 + 2 * _EPS, y0, y1, 0.18, 0.26),
            (1, 0, 0),
            ("fixed", _HEAD_LIGHT),
            group=cab,
        )
    t.add_box(
        (-0.5, 0.3, -0.46, 0.46, 0.0, 0.15),
        ("fixed", _DARK),
        ("fixed", _DARK),
        group=cargo,
        top=False,
    )
    t.add_box((-0.5, 0.28, -0.5, 0.5, 0.15, 1.0), ("body", 1.25), ("body", 0.85), group=cargo)
    for y0, y1 in ((-0.45, -0.32), (0.32, 0.45)):
        t.add(
            _quad_x(-0.5 - _EPS, y0, y1, 0.17, 0.24),
            (-1, 0, 0),
            ("fixed", _REAR_LIGHT),
            group=cargo,
        )
    return t.freeze()


def _bus() -> _Template:
    t = _Template()
    g = t.sub_box(-0.5, 0.5, -0.5, 0.5)
    t.add_box((-0.5, 0.5, -0.5, 0.5, 0.0, 1.0), ("body", 1.0), ("body", 0.72), group=g)
    _bands(t, -0.5, 0.5, 0.1, g)
    for y, ny in ((0.5 + _EPS, 1), (-0.5 - _EPS, -1)):
        t.add(_quad_y(y, -0.45, 0.44, 0.42, 0.86), (0, ny, 0), ("fixed", _GLASS), group=g)
    t.add(_quad_x(0.5 + _EPS, -0.45, 0.45, 0.36, 0.9), (1, 0, 0), ("fixed", _GLASS), group=g)
    t.add(_quad_x(-0.5 - _EPS, -0.4, 0.4, 0.55, 0.86), (-1, 0, 0), ("fixed", _GLASS), group=g)
    _lights(t, 0.16, 0.24, g)
    return t.freeze()


def _person_parts(t: _Template, z_base: float, label: int, group: int, *, legs: bool) -> None:
    """Billboard body in metres for a 0.5 m wide, 1.75 m tall reference person."""
    z_legs = 0.0 if legs else z_base + 0.38  # a rider's legs start at the pedals
    t.add(
        [
            [-0.14, 0, z_legs],
            [0.14, 0, z_legs],
            [0.14, 0, z_base + 0.86],
            [-0.14, 0, z_base + 0.86],
        ],
        (0, 0, 0),
        ("fixed", _TROUSERS),
        label=label,
        group=group,
        billboard=True,
    )
    t.add(
        [
            [-0.21, 0, z_base + 0.8],
            [0.21, 0, z_base + 0.8],
            [0.19, 0, z_base + 1.45],
            [-0.19, 0, z_base + 1.45],
        ],
        (0, 0, 0),
        ("body", 1.0),
        label=label,
        group=group,
        billboard=True,
    )
    cos8, sin8 = ngon(8)
    head = np.column_stack([0.11 * cos8, np.zeros(8), z_base + 1.58 + 0.13 * sin8])
    t.add(head, (0, 0, 0), ("fixed", _SKIN), label=label, group=group, billboard=True)


def _person() -> _Template:
    t = _Template()
    g = t.sub_box(-0.5, 0.5, -0.5, 0.5)
    _person_parts(t, 0.0, L.PERSON, g, legs=True)
    return t.freeze()


def _two_wheeler(motor: bool) -> _Template:
    """Two wheels and a frame in the vertical plane along the heading, plus the rider.

    Normalised by length and height (bike + rider, SUMO's vType height): the wheels are
    ~0.34 m in radius for a 1.7 m long, 1.75 m tall bicycle.
    """
    t = _Template()
    g = t.sub_box(-0.5, 0.5, -0.5, 0.5)
    cos8, sin8 = ngon(8)
    for xc in (-0.3, 0.3):
        wheel = np.column_stack([xc + 0.2 * cos8, np.zeros(8), 0.19 + 0.19 * sin8])
        t.add(wheel, (0, 0, 0), ("fixed", _DARK), group=g)
    if motor:
        t.add_box((-0.32, 0.32, -0.22, 0.22, 0.14, 0.36), ("body", 1.0), ("body", 0.8), group=g)
    else:
        frame = [[-0.3, 0, 0.19], [0.3, 0, 0.19], [0.26, 0, 0.34], [-0.12, 0, 0.34]]
        t.add(frame, (0, 0, 0), ("body", 1.0), group=g)
    _person_parts(t, 0.12, L.RIDER, g, legs=False)
    return t.freeze()


_TEMPLATES: dict[str, _Template] = {
    "car": _car(),
    "truck": _truck(),
    "bus": _bus(),
    "train": _bus(),
    "tram": _bus(),
    "motorcycle": _two_wheeler(True),
    "bicycle": _two_wheeler(False),
    "person": _person(),
}


# -------------------------------------------------------------------------- posing


@dataclass
class _Poses:
    """The visible agents of one kind, one row each."""

    cx: np.ndarray  # centre
    cy: np.ndarray
    dx: np.ndarray  # centre minus camera
    dy: np.ndarray
    dist: np.ndarray  # ground distance from the camera
    dims: np.ndarray  # (A, 3) length, width, height
    body: np.ndarray  # (A, 3) float32 body colour
    ch: np.ndarray  # cos / sin of the heading
    sh: np.ndarray
    lx: np.ndarray  # the camera in each agent's local frame
    ly: np.ndarray


def agent_polygons(
    agents: Sequence[AgentState], cam: np.ndarray, fwd: np.ndarray, in_view: InView
) -> Polys | None:
    """Polygons of the visible agents, vectorised per kind over its template.

    Agents whose footprint contains the camera (the ego itself) are skipped; None when
    nothing is visible.
    """
    if not agents:
        return None
    by_kind: dict[str, list[AgentState]] = {}
    for ag in agents:
        by_kind.setdefault(ag.kind if ag.kind in _TEMPLATES else "car", []).append(ag)
    out_w, out_c, out_l, out_d = [], [], [], []
    for kind, group in by_kind.items():
        poses = _visible_poses(group, cam, fwd, in_view)
        if poses is None:
            continue
        world, colour, label, depth = _posed_polygons(kind, poses, cam)
        out_w.append(world)
        out_c.append(colour)
        out_l.append(label)
        out_d.append(depth)
    if not out_w:
        return None
    world = np.concatenate(out_w)
    n_poly = len(world) // 8
    start = np.arange(n_poly + 1, dtype=np.int64) * 8
    return world, start, np.concatenate(out_c), np.concatenate(out_l), np.concatenate(out_d)


def _visible_poses(
    group: Sequence[AgentState], cam: np.ndarray, fwd: np.ndarray, in_view: InView
) -> _Poses | None:
    """The agents of ``group`` in the view frustum, except one containing the camera."""
    arr = np.array(
        [
            (a.x, a.y, a.heading_rad, a.length_m, a.width_m, a.height_m, *a.colour_rgb)
            for a in group
        ],
        np.float64,
    )
    cx, cy, hd = arr[:, 0], arr[:, 1], arr[:, 2]
    dims = arr[:, 3:6]
    dx, dy = cx - cam[0], cy - cam[1]
    dist = np.hypot(dx, dy)
    radius = 0.5 * np.hypot(dims[:, 0], dims[:, 1])
    ch, sh = np.cos(hd), np.sin(hd)
    lx = -dx * ch - dy * sh
    ly = dx * sh - dy * ch
    ego = (np.abs(lx) <= dims[:, 0] / 2) & (np.abs(ly) <= dims[:, 1] / 2)
    vis = in_view(dx, dy, dist, radius, fwd) & ~ego
    if not vis.any():
        return None
    body = arr[:, 6:9].astype(np.float32)
    return _Poses(*(a[vis] for a in (cx, cy, dx, dy, dist, dims, body, ch, sh, lx, ly)))


def _posed_polygons(
    kind: str, p: _Poses, cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World vertices (8 per polygon), colours, labels and depths of the front faces."""
    tpl = _TEMPLATES[kind]
    world = _world_vertices(tpl, kind, p)  # (A, P, 8, 3)
    nx = tpl.n[None, :, 0] * p.ch[:, None] - tpl.n[None, :, 1] * p.sh[:, None]
    ny = tpl.n[None, :, 0] * p.sh[:, None] + tpl.n[None, :, 1] * p.ch[:, None]
    nz = np.broadcast_to(tpl.n[None, :, 2], nx.shape)
    centre = world.mean(axis=2)
    facing = (
        nx * (cam[0] - centre[..., 0])
        + ny * (cam[1] - centre[..., 1])
        + nz * (cam[2] - centre[..., 2])
    )
    keep = (facing > 0) | ~tpl.n.any(axis=1)[None, :]
    # colours: body colour x factor x sun shading for the sides
    shade = 0.8 + 0.2 * np.clip(nx * _SUN[0] + ny * _SUN[1], 0.0, 1.0)
    shade = np.where(nz > 0.5, 1.0, shade)
    col = np.where(
        tpl.is_body[None, :, None],
        p.body[:, None, :] * (tpl.factor[None, :, None] * shade[..., None]),
        tpl.fixed[None, :, :] * shade[..., None],
    )
    col = np.clip(col, 0, 255)
    lab = np.where(tpl.lab < 0, L.AGENT_KIND_LABELS.get(kind, L.CAR), tpl.lab)
    lab = np.broadcast_to(lab[None, :], keep.shape)
    dep = _sub_box_depth(tpl, p)[:, tpl.grp]  # (A, P)
    return (
        world[keep].reshape(-1, 3),
        col[keep].astype(np.float32),
        lab[keep].astype(np.uint8),
        dep[keep],
    )


def _world_vertices(tpl: _Template, kind: str, p: _Poses) -> np.ndarray:
    """The template scaled and turned to every agent's pose; billboards face the camera."""
    n_a = len(p.cx)
    dims = p.dims
    bbm = tpl.bb
    v = np.empty((n_a, *tpl.v.shape))  # (A, P, 8, 3)
    v[:, ~bbm] = tpl.v[None, ~bbm] * dims[:, None, None, :]
    # billboards are in metres for a 0.5 m wide, 1.75 m tall reference person
    usc = dims[:, 1] / 0.5 if kind == "person" else np.ones(n_a)
    tb = tpl.v[bbm]  # (Pb, 8, 3)
    vb = np.zeros((n_a, *tb.shape))
    vb[..., 0] = tb[None, :, :, 0] * usc[:, None, None]
    vb[..., 2] = tb[None, :, :, 2] * (dims[:, 2] / 1.75)[:, None, None]
    v[:, bbm] = vb
    cx, cy = p.cx[:, None, None], p.cy[:, None, None]
    ch, sh = p.ch[:, None, None], p.sh[:, None, None]
    wx = cx + v[..., 0] * ch - v[..., 1] * sh
    wy = cy + v[..., 0] * sh + v[..., 1] * ch
    if bbm.any():
        inv = 1.0 / np.maximum(p.dist, 1e-6)
        px, py = -p.dy * inv, p.dx * inv
        ub = vb[..., 0]
        wx[:, bbm] = cx + ub * px[:, None, None]
        wy[:, bbm] = cy + ub * py[:, None, None]
    return np.stack([wx, wy, v[..., 2]], axis=-1)


def _sub_box_depth(tpl: _Template, p: _Poses) -> np.ndarray:
    """Painter's depth of each sub-box (A, n_sub): its footprint's closest point to the
    camera."""
    bx = tpl.bx
    length, width = p.dims[:, 0:1], p.dims[:, 1:2]
    qx = np.clip(p.lx[:, None], bx[None, :, 0] * length, bx[None, :, 1] * length)
    qy = np.clip(p.ly[:, None], bx[None, :, 2] * width, bx[None, :, 3] * width)
    return np.hypot(p.lx[:, None] - qx, p.ly[:, None] - qy)
