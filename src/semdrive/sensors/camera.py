"""The front camera of the embedded world: an RGB render plus a per-pixel label image.

A pinhole camera at the ego pose renders a ``StaticScene`` and the dynamic agents (their
shapes: ``semdrive.sensors.agents``) with a painter's-algorithm rasteriser on numpy +
OpenCV. Every draw call writes a *draw id* into one int32 image; at the end the ids are
looked up in a per-frame table of colours and Cityscapes train ids, so the RGB image and
the label image come from the same polygons and always agree.

Order of drawing:
1. background: a sky gradient above the horizon, terrain below (per-row ids);
2. ground layers (paved, green, sidewalk, road, markings), one even-odd ``cv2.fillPoly`` per
   layer: everything on the ground is at z = 0 and below the camera, so no depth test
   is needed between ground and solids;
3. solids (walls, poles, signs, signal heads, trees, vehicles, people), as convex
   polygons sorted far-to-near by the ground distance from the camera to their group.

All polygons are clipped in camera space against the near plane and a guard band
(4x the image) before projection, vectorised over all polygons of a frame, so
geometry that passes behind the camera is cut, never mirrored or dropped.

Coordinates and headings follow ``semdrive.world.state``: SUMO net metres, heading in
radians, 0 = east, counter-clockwise positive. ``pitch_deg`` < 0 looks down.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from semdrive.sensors import labels as L
from semdrive.sensors.agents import Polys, agent_polygons
from semdrive.sensors.lamps import LAMP_GREEN, LAMP_LIT_RGB, LAMP_OFF_RGB, LAMP_RED, LAMP_YELLOW
from semdrive.sensors.scene import StaticScene
from semdrive.sensors.scene.geometry import concat_ranges
from semdrive.world.state import AgentState

_SHIFT = 4  # sub-pixel bits of the OpenCV fill calls
_SCALE = float(1 << _SHIFT)
_SKY_TOP = np.array([92, 138, 204], np.float32)
_SKY_HORIZON = np.array([196, 212, 228], np.float32)
_TERRAIN = np.array([112, 120, 84], np.float32)
_HAZE = np.array([188, 198, 210], np.float32)

PHOTOMETRIC_KEYS = (
    "brightness",  # multiplicative gain, 1 = unchanged
    "contrast",  # stretch around mid-grey, 1 = unchanged
    "saturation",  # 1 = unchanged, 0 = grey
    "gamma",  # output = 255 * (x / 255) ** gamma, 1 = unchanged
    "colour_r",  # per-channel gains (colour cast), 1 = unchanged
    "colour_g",
    "colour_b",
    "noise_std",  # Gaussian sensor noise, 8-bit levels, 0 = none
)
# accepted spellings of the colour-cast keys
_PHOTOMETRIC_ALIASES = {
    f"{prefix}_{c}": f"colour_{c}" for prefix in ("color", "cast") for c in "rgb"
}

# Which lamps a SUMO signal letter lights (r, y, g); "u" = red+yellow, "o" = blinking
# yellow (drawn lit), "O" = off.
_SIGNAL_LAMPS: dict[str, tuple[bool, bool, bool]] = {
    "r": (True, False, False),
    "s": (True, False, False),
    "y": (False, True, False),
    "u": (True, True, False),
    "o": (False, True, False),
    "g": (False, False, True),
    "G": (False, False, True),
    "O": (False, False, False),
}


def sample_photometric(rng: np.random.Generator, jitter: float = 0.15) -> dict[str, float]:
    """Draw one photometric setting (e.g. per chapter); ``jitter`` is the relative spread."""
    j = float(jitter)
    return {
        "brightness": float(np.exp(rng.normal(0.0, j))),
        "contrast": float(np.exp(rng.normal(0.0, 0.7 * j))),
        "saturation": float(np.exp(rng.normal(0.0, j))),
        "gamma": float(np.exp(rng.normal(0.0, 0.5 * j))),
        "colour_r": float(np.exp(rng.normal(0.0, 0.3 * j))),
        "colour_g": float(np.exp(rng.normal(0.0, 0.3 * j))),
        "colour_b": float(np.exp(rng.normal(0.0, 0.3 * j))),
        "noise_std": float(abs(rng.normal(0.0, 20.0 * j))),
    }


# ----------------------------------------------------------------------- clipping


def _clip_polygons(
    p: np.ndarray, start: np.ndarray, planes: Sequence[tuple[float, float, float, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman against half-spaces a*x + b*y + c*z + d >= 0, all rings at once.

    Each ring stays a ring (count may drop to 0); convex rings stay convex and, for the
    even-odd ground fill, clipping every ring on its own keeps the filled region exact.
    """
    for a, b, c, d in planes:
        s = p[:, 0] * a + p[:, 1] * b + p[:, 2] * c + d
        inside = s >= 0.0
        if inside.all():
            continue
        counts = np.diff(start)
        n = len(p)
        nxt = np.arange(1, n + 1)
        nonempty = counts > 0
        nxt[start[1:][nonempty] - 1] = start[:-1][nonempty]
        cross = inside != inside[nxt]
        emit = inside.astype(np.int64) + cross
        pos = np.cumsum(emit) - emit
        out = np.empty((int(emit.sum()), 3))
        out[pos[inside]] = p[inside]
        ci = np.flatnonzero(cross)
        if len(ci):
            j = nxt[ci]
            t = s[ci] / (s[ci] - s[j])
            out[pos[ci] + inside[ci]] = p[ci] + t[:, None] * (p[j] - p[ci])
        ring = np.repeat(np.arange(len(counts)), counts)
        new_counts = np.bincount(ring, weights=emit, minlength=len(counts)).astype(np.int64)
        p = out
        start = np.concatenate([[0], np.cumsum(new_counts)])
    return p, start


class CameraRenderer:
    """Renders RGB and Cityscapes-train-id labels of a ``StaticScene`` from an ego pose."""

    def __init__(
        self,
        scene: StaticScene,
        *,
        width: int = 160,
        height: int = 90,
        horizontal_fov_deg: float = 70.0,
        mount_height_m: float = 1.5,
        pitch_deg: float = -3.0,
        max_distance_m: float = 150.0,
        haze_distance_m: float = 600.0,
        near_m: float = 0.05,
    ) -> None:
        self.scene = scene
        self.width = int(width)
        self.height = int(height)
        self.mount_height_m = float(mount_height_m)
        self.pitch_rad = math.radians(pitch_deg)
        self.max_distance_m = float(max_distance_m)
        self.half_fov_rad = math.radians(horizontal_fov_deg) / 2
        self.fx = (self.width / 2) / math.tan(self.half_fov_rad)
        self.fy = self.fx
        # OpenCV pixel centres are integers: the optical centre sits between pixels
        self.cx = self.width / 2 - 0.5
        self.cy = self.height / 2 - 0.5
        self.haze_distance_m = float(haze_distance_m)
        gx = 4.0 * (self.width / 2) / self.fx
        gy = 4.0 * (self.height / 2) / self.fy
        self._planes = (
            (0.0, 0.0, 1.0, -float(near_m)),
            (1.0, 0.0, gx, 0.0),
            (-1.0, 0.0, gx, 0.0),
            (0.0, 1.0, gy, 0.0),
            (0.0, -1.0, gy, 0.0),
        )
        # culling margin of a cell: half its diagonal plus the largest solid group
        self._cell_r = scene.cell_size_m * math.sqrt(0.5)
        self._cell_margin = self._cell_r + scene.max_group_radius_m
        self._vert_pad = math.radians(8.0)  # pitch tilts verticals at the image edges
        self._build_background()

    @classmethod
    def from_config(cls, scene: StaticScene, cfg: Mapping[str, object]) -> CameraRenderer:
        """From the ``sensors.camera`` block of a world config (unknown keys ignored)."""
        keys = (
            "width",
            "height",
            "horizontal_fov_deg",
            "mount_height_m",
            "pitch_deg",
            "max_distance_m",
        )
        return cls(scene, **{k: cfg[k] for k in keys if k in cfg})  # type: ignore[arg-type]

    # ------------------------------------------------------------------ set-up
    def _build_background(self) -> None:
        """Per-row ids: sky gradient above the horizon, hazed terrain below it."""
        h = self.height
        rows = np.arange(h, dtype=np.float64)
        # elevation of the ray through each row centre (pitch < 0 looks down)
        elev = self.pitch_rad - np.arctan((rows - self.cy) / self.fy)
        sky = elev > 0
        self.horizon_row = float(self.cy + self.fy * math.tan(self.pitch_rad))
        rgb = np.empty((h, 3), np.float32)
        t = np.clip(elev / max(self.half_fov_rad, 1e-3), 0, 1) ** 0.7
        rgb[sky] = _SKY_HORIZON * (1 - t[sky, None]) + _SKY_TOP * t[sky, None]
        with np.errstate(divide="ignore"):
            dist = np.where(sky, np.inf, self.mount_height_m / np.tan(np.maximum(-elev, 1e-6)))
        self._row_haze = (1.0 - np.exp(-dist / self.haze_distance_m)).astype(np.float32)
        w = self._row_haze[~sky, None]
        rgb[~sky] = _TERRAIN * (1 - w) + _HAZE * w
        base_label = np.where(sky, L.SKY, L.TERRAIN).astype(np.uint8)
        self._base_ids = np.repeat(np.arange(h, dtype=np.int32)[:, None], self.width, axis=1)
        # Ground layers are filled with one id per layer (ids _g0 + layer) and remapped to
        # per-row ids afterwards, so their distance haze costs one integer pass per frame.
        g = self.scene.ground
        nl = len(g.layer_label)
        hz = self._row_haze[:, None, None]
        ground_rgb = g.layer_rgb[None, :, :] * (1 - hz) + _HAZE * hz  # (H, nl, 3)
        self._n_layers = nl
        self._g0 = h + h * nl
        self._row_offset = (h + np.arange(h, dtype=np.int32) * nl - self._g0)[:, None]
        self._static_rgb = np.concatenate(
            [rgb, ground_rgb.reshape(-1, 3), np.zeros((nl, 3), np.float32)]
        ).astype(np.float32)
        self._static_label = np.concatenate(
            [base_label, np.tile(g.layer_label, h), np.full(nl, L.VOID, np.uint8)]
        )

    # ------------------------------------------------------------------ helpers
    def _pose(self, x: float, y: float, heading_rad: float) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        rot = np.array(
            [
                [s, -c, 0.0],  # image x: to the right
                [sp * c, sp * s, -cp],  # image y: down
                [cp * c, cp * s, sp],  # optical axis
            ]
        )
        return np.array([x, y, self.mount_height_m]), rot

    def _project(
        self, world: np.ndarray, start: np.ndarray, cam: np.ndarray, rot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World vertices of rings -> clipped int32 pixel coords (<< _SHIFT), new offsets."""
        pc = (world - cam) @ rot.T
        pc, start = _clip_polygons(pc, start, self._planes)
        z = pc[:, 2]
        uv = np.empty((len(pc), 2))
        uv[:, 0] = self.cx + self.fx * pc[:, 0] / z
        uv[:, 1] = self.cy + self.fy * pc[:, 1] / z
        return np.rint(uv * _SCALE).astype(np.int32), start

    def _visible_cells(self, x: float, y: float, fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid cells that may hold visible geometry, and their nearest possible distance."""
        sc = self.scene
        reach = self.max_distance_m + self._cell_margin
        half = self.half_fov_rad + self._vert_pad
        ang = math.atan2(fwd[1], fwd[0])
        xs = [x, x + reach * math.cos(ang)]
        ys = [y, y + reach * math.sin(ang)]
        for da in (-half, half):
            xs.append(x + reach * math.cos(ang + da))
            ys.append(y + reach * math.sin(ang + da))
        m = self._cell_margin
        i0 = max(0, int((min(xs) - m - sc.origin[0]) // sc.cell_size_m))
        i1 = min(sc.grid_shape[0] - 1, int((max(xs) + m - sc.origin[0]) // sc.cell_size_m))
        j0 = max(0, int((min(ys) - m - sc.origin[1]) // sc.cell_size_m))
        j1 = min(sc.grid_shape[1] - 1, int((max(ys) + m - sc.origin[1]) // sc.cell_size_m))
        if i1 < i0 or j1 < j0:
            return np.zeros(0, np.int64), np.zeros(0)
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        dx = sc.origin[0] + (ii + 0.5) * sc.cell_size_m - x
        dy = sc.origin[1] + (jj + 0.5) * sc.cell_size_m - y
        dist = np.hypot(dx, dy)
        keep = self._in_view(dx, dy, dist, np.full(len(dist), m), fwd)
        near = np.maximum(dist - self._cell_r, 0.0)
        return (ii * sc.grid_shape[1] + jj)[keep], near[keep]

    def _in_view(
        self,
        dx: np.ndarray,
        dy: np.ndarray,
        dist: np.ndarray,
        radius: np.ndarray,
        fwd: np.ndarray,
    ) -> np.ndarray:
        """Horizontal frustum + range test of circles (centre offset dx, dy; radius)."""
        along = dx * fwd[0] + dy * fwd[1]
        lateral = np.abs(dy * fwd[0] - dx * fwd[1])
        with np.errstate(invalid="ignore", divide="ignore"):
            bearing = np.arctan2(lateral, along)
            slack = np.arcsin(np.clip(radius / np.maximum(dist, 1e-9), 0.0, 1.0))
        ok = bearing <= self.half_fov_rad + self._vert_pad + slack
        return (ok | (dist <= radius)) & (dist - radius <= self.max_distance_m)

    # ------------------------------------------------------------------ render
    def render(
        self,
        x: float,
        y: float,
        heading_rad: float,
        agents: Sequence[AgentState],
        signal_states: Mapping[str, str],
        *,
        photometric: Mapping[str, float] | None = None,
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One frame: RGB (H, W, 3) uint8 and train-id labels (H, W) uint8.

        ``agents`` whose footprint contains the camera (the ego itself) are skipped.
        ``photometric`` (keys ``PHOTOMETRIC_KEYS``) changes the RGB only; noise is drawn
        from ``rng`` (a fixed seed when None, so frames stay deterministic).
        """
        cam, rot = self._pose(x, y, heading_rad)
        fwd = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        cells, cell_near = self._visible_cells(x, y, fwd)
        buf = self._base_ids.copy()
        self._draw_ground(buf, cells, cell_near, cam, rot)
        polys = self._frame_polygons(cells, cam, fwd, agents, signal_states)
        table_rgb, table_label = self._draw_solids(buf, polys, cam, rot)
        # colour maps commute with the id look-up: apply them to the table, not the image
        table = self._photometric_table(table_rgb, photometric)
        img = table[buf]
        noise = float(photometric.get("noise_std", 0.0)) if photometric else 0.0
        if noise > 0:
            gen = rng if rng is not None else np.random.default_rng(0)
            n = gen.standard_normal(img.shape, dtype=np.float32) * noise
            img = np.clip(img + n, 0, 255).astype(np.uint8)
        return img, table_label[buf]

    def _draw_ground(
        self,
        buf: np.ndarray,
        cells: np.ndarray,
        cell_near: np.ndarray,
        cam: np.ndarray,
        rot: np.ndarray,
    ) -> None:
        """Fill the ground layers of the visible cells into ``buf``, one call per layer.

        Each layer is filled with one id and then remapped to its per-row (hazed) id.
        """
        g = self.scene.ground
        if len(cells):
            cr = g.cell_rstart
            counts = cr[cells + 1] - cr[cells]
            rings = concat_ranges(cr[cells], counts)
            layer = g.ring_layer[rings].astype(np.int64)
            near = np.repeat(cell_near, counts)
            keep = near <= g.layer_lod_f[layer] * self.fx
            rings, layer = rings[keep], layer[keep]
            if len(rings):
                rs = g.ring_start
                vc = rs[rings + 1] - rs[rings]
                xy = g.xy[concat_ranges(rs[rings], vc)]
                world = np.column_stack([xy, np.zeros(len(xy))])
                pix, start = self._project(world, np.concatenate([[0], np.cumsum(vc)]), cam, rot)
                ok = np.diff(start) >= 3
                for li in range(self._n_layers):
                    sel = np.flatnonzero(ok & (layer == li))
                    if len(sel):
                        lo = start[sel].tolist()
                        hi = start[sel + 1].tolist()
                        polys = [pix[a:b] for a, b in zip(lo, hi, strict=True)]
                        cv2.fillPoly(buf, polys, self._g0 + li, cv2.LINE_8, _SHIFT)
        is_ground = (buf >= self._g0) & (buf < self._g0 + self._n_layers)
        buf += self._row_offset * is_ground  # ground ids -> per-row (hazed) ground ids

    def _frame_polygons(
        self,
        cells: np.ndarray,
        cam: np.ndarray,
        fwd: np.ndarray,
        agents: Sequence[AgentState],
        signal_states: Mapping[str, str],
    ) -> Polys:
        """The visible static solids followed by the visible agents."""
        world, start, colour, label, depth = self._gather_solids(cells, cam, fwd, signal_states)
        aw = agent_polygons(agents, cam, fwd, self._in_view)
        if aw is not None:
            world = np.concatenate([world, aw[0]])
            start = np.concatenate([start, aw[1][1:] + start[-1]])
            colour = np.concatenate([colour, aw[2]])
            label = np.concatenate([label, aw[3]])
            depth = np.concatenate([depth, aw[4]])
        return world, start, colour, label, depth

    def _draw_solids(
        self, buf: np.ndarray, polys: Polys, cam: np.ndarray, rot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fill the polygons far to near into ``buf`` with ids after the static ones.

        Returns the frame's id tables: colour (hazed by distance) and train id per id.
        """
        world, start, colour, label, depth = polys
        if not len(depth):
            return self._static_rgb, self._static_label
        next_id = self._g0 + self._n_layers
        # distance haze towards the horizon colour
        w = (1.0 - np.exp(-depth / self.haze_distance_m)).astype(np.float32)[:, None]
        colour = colour * (1 - w) + _HAZE * w
        pix, start = self._project(world, start, cam, rot)
        order = np.argsort(-depth, kind="stable")
        order = order[(start[order + 1] - start[order]) >= 3]
        lo = start[order].tolist()
        hi = start[order + 1].tolist()
        fill = cv2.fillConvexPoly
        for k, a, b in zip((order + next_id).tolist(), lo, hi, strict=True):
            fill(buf, pix[a:b], k, cv2.LINE_8, _SHIFT)
        table_rgb = np.concatenate([self._static_rgb, colour.astype(np.float32)])
        table_label = np.concatenate([self._static_label, label.astype(np.uint8)])
        return table_rgb, table_label

    def _gather_solids(
        self,
        cells: np.ndarray,
        cam: np.ndarray,
        fwd: np.ndarray,
        signal_states: Mapping[str, str],
    ) -> Polys:
        """Visible static polygons: world vertices, offsets, colour, label, group depth."""
        s = self.scene.solids
        empty = (
            np.zeros((0, 3)),
            np.zeros(1, np.int64),
            np.zeros((0, 3), np.float32),
            np.zeros(0, np.uint8),
            np.zeros(0),
        )
        if len(cells) == 0:
            return empty
        cg = s.cell_gstart
        groups = concat_ranges(cg[cells], cg[cells + 1] - cg[cells])
        if len(groups) == 0:
            return empty
        a = s.group_a[groups]
        b = s.group_b[groups]
        ab = b - a
        rel = cam[:2] - a
        den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        t = np.clip(np.einsum("ij,ij->i", rel, ab) / den, 0.0, 1.0)
        q = a + t[:, None] * ab - cam[:2]
        depth = np.hypot(q[:, 0], q[:, 1])
        c = (a + b) / 2 - cam[:2]
        dist_c = np.hypot(c[:, 0], c[:, 1])
        vis = self._in_view(c[:, 0], c[:, 1], dist_c, s.group_radius[groups], fwd)
        vis &= depth <= self.max_distance_m
        groups, depth, a = groups[vis], depth[vis], a[vis]
        if len(groups) == 0:
            return empty
        ps = s.group_pstart
        pcount = ps[groups + 1] - ps[groups]
        pidx = concat_ranges(ps[groups], pcount)
        pg = np.repeat(np.arange(len(groups)), pcount)
        nrm = s.poly_normal[pidx]
        to_cam = cam - s.poly_point[pidx]
        facing = np.einsum("ij,ij->i", nrm, to_cam)
        two_sided = ~nrm.any(axis=1)
        keep = (facing > 0) | two_sided
        keep &= depth[pg] <= s.poly_lod_f[pidx] * self.fx
        pidx, pg = pidx[keep], pg[keep]
        if len(pidx) == 0:
            return empty
        vstart = s.poly_start[pidx]
        vcount = s.poly_start[pidx + 1] - vstart
        vidx = concat_ranges(vstart, vcount)
        vg = np.repeat(pg, vcount)
        world = s.xyz[vidx].copy()
        u = s.u[vidx]
        bb = np.flatnonzero(u)
        if len(bb):
            d = a - cam[:2]
            inv = 1.0 / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
            perp = np.column_stack([-d[:, 1] * inv, d[:, 0] * inv])  # left of the view ray
            world[bb, :2] += u[bb, None] * perp[vg[bb]]
        mats = s.poly_mat[pidx]
        colour = self.scene.mat_rgb[mats]
        label = self.scene.mat_label[mats]
        lamp = s.poly_lamp[pidx]
        li = np.flatnonzero(lamp >= 0)
        if len(li):
            colour[li] = self._lamp_colours(lamp[li], signal_states)
        start = np.concatenate([[0], np.cumsum(vcount)])
        return world, start, colour, label, depth[pg]

    def _lamp_colours(self, lamp: np.ndarray, signal_states: Mapping[str, str]) -> np.ndarray:
        """Lit or dark colour of each visible lamp from its head's SUMO signal letter."""
        head = lamp // 4
        kind = lamp % 4
        out = np.empty((len(lamp), 3), np.float32)
        sc = self.scene
        for h in np.unique(head).tolist():
            state = signal_states.get(sc.head_tl[h], "")
            link = int(sc.head_link[h])
            letter = state[link] if 0 <= link < len(state) else "O"
            lit = _SIGNAL_LAMPS.get(letter, (False, False, False))
            sel = head == h
            for colour in (LAMP_RED, LAMP_YELLOW, LAMP_GREEN):
                m = sel & (kind == colour)
                out[m] = LAMP_LIT_RGB[colour] if lit[colour] else LAMP_OFF_RGB[colour]
        return out

    @staticmethod
    def _photometric_table(table: np.ndarray, params: Mapping[str, float] | None) -> np.ndarray:
        """Brightness, contrast, saturation, colour cast and gamma of a colour table."""
        if not params:
            return np.clip(table, 0, 255).astype(np.uint8)
        params = {_PHOTOMETRIC_ALIASES.get(k, k): v for k, v in params.items()}
        unknown = set(params) - set(PHOTOMETRIC_KEYS)
        if unknown:
            raise ValueError(f"unknown photometric keys {sorted(unknown)}")
        gain = float(params.get("brightness", 1.0)) * np.array(
            [params.get(f"colour_{c}", 1.0) for c in "rgb"], np.float32
        )
        out = (table * gain - 128.0) * float(params.get("contrast", 1.0)) + 128.0
        sat = float(params.get("saturation", 1.0))
        if sat != 1.0:
            grey = out @ np.array([0.299, 0.587, 0.114], np.float32)
            out = grey[:, None] + (out - grey[:, None]) * sat
        out = np.clip(out, 0.0, 255.0)
        gamma = float(params.get("gamma", 1.0))
        if gamma != 1.0:
            out = 255.0 * (out / 255.0) ** gamma
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
