"""Pack what the layers built into the stores: ground tiled per cell, solids as CSR arrays.

The camera only touches cells near it, so both stores are bucketed into the grid: the
ground as the union of each layer per cell (the rings of a layer never overlap, so a
layer fills with one even-odd call), the solids as groups sorted by cell.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import shapely

from semdrive.sensors import labels as L
from semdrive.sensors.scene.geometry import concat_ranges
from semdrive.sensors.scene.layer import Batch, Part
from semdrive.sensors.scene.store import GROUND_LAYERS, Grid, GroundStore, SolidStore

_LAYER_STYLE = {  # colour, train id, LOD in metres of distance per pixel of focal length
    # yards, squares and courtyards around buildings: Cityscapes would call most of it
    # sidewalk (its "ground"/"parking" classes are void in the train ids)
    "paved": ((138, 136, 130), L.SIDEWALK, math.inf),
    "green": ((92, 128, 62), L.TERRAIN, math.inf),
    "sidewalk": ((158, 154, 148), L.SIDEWALK, math.inf),
    "road": ((84, 84, 88), L.ROAD, math.inf),
    # 0.12 m lines stop being drawn once they are under ~1/3 pixel wide.
    "marking": ((222, 222, 214), L.ROAD, 0.12 / 0.3),
}

# ------------------------------------------------------------------------- ground


def tile_ground(ground: Mapping[str, Sequence[shapely.Geometry]], grid: Grid) -> GroundStore:
    """Union each layer per grid cell, so rings of a layer never overlap."""
    boxes, cell_id = _cell_boxes(grid)
    tiled = []
    for li, name in enumerate(GROUND_LAYERS):
        rings = _layer_rings(ground[name], boxes, cell_id)
        if rings is not None:
            xy, counts, cells = rings
            tiled.append((xy, counts, cells, np.full(len(counts), li, np.int16)))
    style = [_LAYER_STYLE[n] for n in GROUND_LAYERS]
    layer_rgb = np.array([s[0] for s in style], np.float32)
    layer_label = np.array([s[1] for s in style], np.uint8)
    layer_lod = np.array([s[2] for s in style], np.float32)
    if not tiled:
        return GroundStore(
            np.zeros((0, 2)),
            np.zeros(1, np.int64),
            np.zeros(0, np.int16),
            np.zeros(grid.n_cells + 1, np.int64),
            layer_rgb,
            layer_label,
            layer_lod,
        )
    xy, counts, cells, layers = (np.concatenate(column) for column in zip(*tiled, strict=True))
    rstart = np.concatenate([[0], np.cumsum(counts)])
    order = np.lexsort((layers, cells))  # by cell, then layer
    vidx = concat_ranges(rstart[order], counts[order])
    counts, cells, layers = counts[order], cells[order], layers[order]
    cell_rstart = np.concatenate(
        [[0], np.cumsum(np.bincount(cells, minlength=grid.n_cells))]
    ).astype(np.int64)
    return GroundStore(
        xy=xy[vidx].astype(np.float64),
        ring_start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        ring_layer=layers.astype(np.int16),
        cell_rstart=cell_rstart,
        layer_rgb=layer_rgb,
        layer_label=layer_label,
        layer_lod_f=layer_lod,
    )


def _cell_boxes(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Every cell as a shapely box, and its cell index (i * ny + j)."""
    ix, iy = np.meshgrid(np.arange(grid.nx), np.arange(grid.ny), indexing="ij")
    x0 = grid.origin[0] + ix.ravel() * grid.cell_size_m
    y0 = grid.origin[1] + iy.ravel() * grid.cell_size_m
    cell_id = ix.ravel() * grid.ny + iy.ravel()
    boxes = shapely.box(x0, y0, x0 + grid.cell_size_m, y0 + grid.cell_size_m)
    return boxes, cell_id


def _layer_rings(
    layer: Sequence[shapely.Geometry | None], boxes: np.ndarray, cell_id: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One layer cut into cells and merged per cell: ring vertices (not closed), ring
    vertex counts and ring cells; None when nothing of the layer lies in the grid."""
    geoms = np.array([g for g in layer if g is not None and not g.is_empty], dtype=object)
    if len(geoms) == 0:
        return None
    bad = ~shapely.is_valid(geoms)
    if bad.any():
        geoms[bad] = shapely.make_valid(geoms[bad])
    geoms = geoms[shapely.area(geoms) > 1e-4]
    tree = shapely.STRtree(geoms)
    bi, gi = tree.query(boxes, predicate="intersects")
    if len(bi) == 0:
        return None
    pieces = shapely.intersection(geoms[gi], boxes[bi])
    order = np.argsort(bi, kind="stable")
    bi, pieces = bi[order], pieces[order]
    splits = np.flatnonzero(np.diff(bi)) + 1
    starts = np.concatenate([[0], splits])
    ends = np.concatenate([splits, [len(bi)]])
    merged = np.empty(len(starts), dtype=object)
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        merged[k] = pieces[s] if e - s == 1 else shapely.union_all(pieces[s:e])
    cells = cell_id[bi[starts]]
    merged = shapely.simplify(merged, 0.02)
    parts, pidx = shapely.get_parts(merged, return_index=True)
    is_poly = shapely.get_type_id(parts) == 3
    parts, pidx = parts[is_poly], pidx[is_poly]
    keep = shapely.area(parts) > 0.005
    parts, pidx = parts[keep], pidx[keep]
    rings, ridx = shapely.get_rings(parts, return_index=True)
    coords, cidx = shapely.get_coordinates(rings, return_index=True)
    counts = np.bincount(cidx, minlength=len(rings))
    last = np.cumsum(counts) - 1
    keepv = np.ones(len(coords), bool)
    keepv[last] = False  # drop the closing vertex
    return coords[keepv], counts - 1, cells[pidx[ridx]]


# ------------------------------------------------------------------------- solids


def finalise_solids(batches: Sequence[Batch], grid: Grid) -> tuple[SolidStore, float]:
    """Flatten the batches into CSR arrays with the groups sorted by grid cell.

    Also returns the largest group radius (the camera's culling margin).
    """
    if not batches:
        return _empty_solids(grid.n_cells), 0.0
    flat = _flatten(batches)
    xyz, u, vsrc, vcount = flat["xyz"], flat["u"], flat["vsrc"], flat["vcount"]
    gcount, a, b, radius = flat["gcount"], flat["a"], flat["b"], flat["radius"]
    gstart = np.concatenate([[0], np.cumsum(gcount)])[:-1]
    centre = (a + b) / 2
    cij = np.floor((centre - grid.origin) / grid.cell_size_m).astype(np.int64)
    inside = (cij[:, 0] >= 0) & (cij[:, 0] < grid.nx) & (cij[:, 1] >= 0) & (cij[:, 1] < grid.ny)
    inside &= gcount > 0
    cell = cij[:, 0] * grid.ny + cij[:, 1]
    gsel = np.flatnonzero(inside)
    gorder = gsel[np.argsort(cell[gsel], kind="stable")]
    porder = concat_ranges(gstart[gorder], gcount[gorder])
    vorder = concat_ranges(vsrc[porder], vcount[porder])
    cell_counts = np.bincount(cell[gorder], minlength=grid.n_cells)
    store = SolidStore(
        xyz=xyz[vorder],
        u=u[vorder],
        poly_start=np.concatenate([[0], np.cumsum(vcount[porder])]).astype(np.int64),
        poly_mat=flat["mat"][porder].astype(np.int32),
        poly_normal=flat["normal"][porder].astype(np.float32),
        poly_point=flat["point"][porder],
        poly_lod_f=flat["lod"][porder].astype(np.float32),
        poly_lamp=flat["lamp"][porder].astype(np.int32),
        group_pstart=np.concatenate([[0], np.cumsum(gcount[gorder])]).astype(np.int64),
        group_a=a[gorder],
        group_b=b[gorder],
        group_radius=radius[gorder].astype(np.float32),
        cell_gstart=np.concatenate([[0], np.cumsum(cell_counts)]).astype(np.int64),
    )
    return store, float(radius.max()) if len(radius) else 0.0


def _flatten(batches: Sequence[Batch]) -> dict[str, np.ndarray]:
    """All batches as flat arrays, groups in batch order, polygons by group then part.

    Vertices stay part-major as the parts store them (``vsrc`` is each polygon's first
    vertex); polygons of masked-out parts are left out.
    """
    columns: dict[str, list[np.ndarray]] = {}
    vbase = 0
    for bt in batches:
        batch = _batch_columns(bt, vbase)
        for key, values in batch.items():
            columns.setdefault(key, []).append(values)
        vbase += len(batch["xyz"])
    return {key: np.concatenate(values) for key, values in columns.items()}


def _batch_columns(bt: Batch, vbase: int) -> dict[str, np.ndarray]:
    """Vertex, polygon and group columns of one batch whose vertices start at ``vbase``."""
    g = len(bt.a)
    parts = bt.parts
    present = np.stack([p.mask if p.mask is not None else np.ones(g, bool) for p in parts], axis=1)
    gi, ki = np.nonzero(present)  # row-major: by group, then part order

    def per_polygon(per_part: list[np.ndarray]) -> np.ndarray:
        return np.stack(per_part)[ki, gi]

    nverts = np.array([p.xyz.shape[1] for p in parts])
    part_vbase = vbase + np.concatenate([[0], np.cumsum(g * nverts)[:-1]])
    return {
        "xyz": np.concatenate([p.xyz.reshape(-1, 3) for p in parts]),
        "u": np.concatenate([_billboard_offsets(p, g) for p in parts]),
        "vsrc": part_vbase[ki] + gi * nverts[ki],
        "vcount": nverts[ki],
        "mat": per_polygon([np.broadcast_to(np.asarray(p.mat), (g,)) for p in parts]),
        "normal": per_polygon(
            [p.normal if p.normal is not None else np.zeros((g, 3)) for p in parts]
        ),
        "point": per_polygon([p.xyz.mean(axis=1) for p in parts]),
        "lod": per_polygon([np.broadcast_to(np.asarray(p.lod_f, np.float64), (g,)) for p in parts]),
        "lamp": per_polygon([p.lamp if p.lamp is not None else np.full(g, -1) for p in parts]),
        "gcount": present.sum(axis=1),
        "a": bt.a,
        "b": bt.b,
        "radius": bt.radius,
    }


def _billboard_offsets(part: Part, g: int) -> np.ndarray:
    """The flat float32 billboard offsets of a part's vertices (0 for fixed vertices)."""
    if part.u is None:
        return np.zeros(g * part.xyz.shape[1], np.float32)
    return part.u.reshape(-1).astype(np.float32)


def _empty_solids(n_cells: int) -> SolidStore:
    """The solid store of a scene without any solids."""
    z = np.zeros(0)
    return SolidStore(
        np.zeros((0, 3)),
        np.zeros(0, np.float32),
        np.zeros(1, np.int64),
        np.zeros(0, np.int32),
        np.zeros((0, 3), np.float32),
        np.zeros((0, 3)),
        z.astype(np.float32),
        np.zeros(0, np.int32),
        np.zeros(1, np.int64),
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        z.astype(np.float32),
        np.zeros(n_cells + 1, np.int64),
    )
