"""The one OSM reader of semdrive: every part that reads an OSM file (.osm XML, .osm.pbf, .o5m)
streams it through :func:`read_osm`.

The world's ground truth, the camera's static scene, the road map of matching and features and
the map-source conversion read the same files with different filters; here they share one place
that knows pyosmium's processing chain and turns a file osmium cannot parse into one clear error
naming the file, instead of osmium's ``RuntimeError``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import osmium


def read_osm(
    path: str | os.PathLike[str],
    *,
    locations: bool = True,
    ways_only: bool = False,
    area_keys: Sequence[str] = (),
    key_filter: Sequence[str] = (),
) -> Iterator[Any]:
    """Stream the objects of an OSM file.

    ``locations`` gives way nodes their coordinates; ``ways_only`` skips nodes and relations;
    ``area_keys`` also yields areas (closed ways
    and multipolygon relations) carrying one of these keys; ``key_filter`` keeps only objects with
    one of these keys. Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (naming
    the file) for one that is not OSM.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"OSM file not found: {path}")
    processor = (
        osmium.FileProcessor(str(path), osmium.osm.WAY)
        if ways_only
        else osmium.FileProcessor(str(path))
    )
    if locations:
        processor = processor.with_locations()
    if area_keys:
        processor = processor.with_areas(osmium.filter.KeyFilter(*area_keys))
    if key_filter:
        processor = processor.with_filter(osmium.filter.KeyFilter(*key_filter))
    try:
        yield from processor
    except RuntimeError as error:
        raise ValueError(f"{path}: not a readable OSM file ({error})") from None
