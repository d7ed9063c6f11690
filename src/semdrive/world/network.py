"""OSM XML -> SUMO net with SUMO's ``netconvert``.

The option set follows SUMO's own OSM import (``osmBuild.py``/``osmWebWizard.py``) with the
changes this project needs; see ``NETCONVERT_OPTIONS`` for each option and why. The one rule
that matters downstream: every normal edge keeps the OSM way it came from in its id
(``<way>#<n>`` / ``-<way>#<n>``), so the simulator can report the true OSM way of the ego
(ground truth for map matching). That is why ``--geometry.remove`` is *not* used: it joins
consecutive edges, also across different OSM ways, under one id.
"""

from __future__ import annotations

import os
import re
import subprocess
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from pyproj import Transformer

# OSM typemaps shipped with SUMO (files in $SUMO_HOME/data/typemap).
TYPEMAPS = ("osmNetconvert.typ.xml", "osmNetconvertPedestrians.typ.xml")

NETCONVERT_OPTIONS: tuple[str, ...] = (
    # Junctions: OSM draws one intersection as several close nodes; join them so that
    # right-of-way and signal programs are computed for the whole intersection.
    "--junctions.join",
    # Guess on/off ramps (highways with acceleration lanes); harmless elsewhere.
    "--ramps.guess",
    # Roundabouts: right of way inside.
    "--roundabouts.guess",
    # Traffic lights from OSM highway=traffic_signals; signals mapped on the approaches
    # around an intersection (the usual OSM style) become one TLS at that intersection.
    # NOT --tls.join: on Helsinki it fuses clusters of up to a dozen junctions into one
    # program with 30-40 phases and 200-440 s cycles (measured with SUMO 1.28), under which
    # traffic stands 64 % of the time (36 % without), with the ego waiting minutes per light.
    "--tls.guess-signals",
    # Fixed-time programs: deterministic, and the signal state is plain ground truth.
    "--tls.default-type",
    "static",
    # Pedestrians: sidewalks from the OSM sidewalk=* tags, plus guessed ones from the
    # pedestrian typemap; crossings from OSM highway=crossing and guessed at junctions,
    # which also builds the walking areas that connect sidewalks and crossings.
    "--osm.sidewalks",
    "--osm.crossings",
    "--sidewalks.guess",
    "--crossings.guess",
    # Only what cars or pedestrians use (drops tram tracks, rail, cycle-only paths) and only
    # the largest connected part, so every drivable edge can be reached from (nearly) all.
    "--keep-edges.by-vclass",
    "passenger,pedestrian",
    "--remove-edges.isolated",
    "--keep-edges.components",
    "1",
    # No U-turns at all: drivers do not turn around at every crossing, and SUMO would drive
    # the turnaround at a dead end as a loop of a metre's radius (no car can; a human makes
    # a three-point turn). Dead-end stubs then lie outside the strongly connected part of
    # the net that the ego's routes use.
    "--no-turnarounds",
    # Junction turns at a human lateral acceleration (netconvert's default 5.5 m/s² takes a
    # 90° town turn at 25 km/h); the ego's own plan is stricter (semdrive.world.ego_speed).
    "--junctions.limit-turn-speed",
    "3.0",
    # Keep OSM ids/names as edge params (origId, name) for debugging and the road map.
    "--output.original-names",
    "--output.street-names",
)


class NetconvertError(RuntimeError):
    """netconvert failed; the message carries the tail of its output."""


def sumo_home() -> Path:
    """SUMO's installation directory (the ``eclipse-sumo`` pip package, or $SUMO_HOME)."""
    try:
        import sumo  # the eclipse-sumo wheel

        return Path(sumo.SUMO_HOME)
    except ImportError:
        env = os.environ.get("SUMO_HOME")
        if env:
            return Path(env)
        raise RuntimeError("SUMO not found: pip install eclipse-sumo (or set SUMO_HOME)") from None


def sumo_binary(name: str) -> Path:
    """Path of a SUMO binary (netconvert, sumo, duarouter, ...)."""
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise RuntimeError(f"SUMO binary {name!r} not found at {path}")
    return path


def _tail(text: str, n_lines: int = 25) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return "\n".join(lines[-n_lines:])


def build_net(
    osm_xml: str | os.PathLike[str],
    net_path: str | os.PathLike[str],
    *,
    extra_options: Sequence[str] = (),
    log_path: str | os.PathLike[str] | None = None,
    timeout_s: float = 600.0,
) -> Path:
    """Convert OSM XML to a SUMO net (written atomically) and return ``net_path``.

    ``extra_options`` are appended to ``NETCONVERT_OPTIONS`` (later options win).
    netconvert's messages go to ``log_path`` (default: next to the net, ``.log``).
    Raises ``NetconvertError`` with the tail of netconvert's output when it fails.
    """
    osm_xml = Path(osm_xml)
    net_path = Path(net_path)
    if not osm_xml.exists():
        raise FileNotFoundError(f"OSM file not found: {osm_xml}")
    net_path.parent.mkdir(parents=True, exist_ok=True)
    log_path = Path(log_path) if log_path else net_path.with_suffix(".log")
    typemap_dir = sumo_home() / "data" / "typemap"
    typemaps = ",".join(str(typemap_dir / t) for t in TYPEMAPS)
    tmp = net_path.with_name(f".{net_path.name}.{os.getpid()}.tmp.net.xml")
    cmd = [
        str(sumo_binary("netconvert")),
        "--osm-files",
        str(osm_xml),
        "--type-files",
        typemaps,
        *NETCONVERT_OPTIONS,
        *extra_options,
        "--output-file",
        str(tmp),
    ]
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired as exc:
        tmp.unlink(missing_ok=True)
        raise NetconvertError(f"netconvert timed out after {timeout_s:.0f} s on {osm_xml}") from exc
    output = proc.stdout + proc.stderr
    log_path.write_text(" ".join(cmd) + "\n\n" + output, encoding="utf-8")
    if proc.returncode != 0 or not tmp.exists() or tmp.stat().st_size == 0:
        tmp.unlink(missing_ok=True)
        raise NetconvertError(
            f"netconvert failed (exit code {proc.returncode}) on {osm_xml}; "
            f"full log in {log_path}; last lines:\n{_tail(output)}"
        )
    tmp.replace(net_path)
    return net_path


_WAY_ID = re.compile(r"^-?(\d+)")


def osm_way_id_of_edge(edge_id: str) -> int | None:
    """The OSM way id in a SUMO edge id (``123#2``, ``-123#0``, ``123``, also netconvert's
    suffixed variants such as ``123#1-AddedOnRampEdge``); ``None`` for internal edges
    (``:junction_0``) and ids that do not start with a way id."""
    if not edge_id or edge_id.startswith(":"):
        return None
    match = _WAY_ID.match(edge_id)
    return int(match.group(1)) if match else None


def _net_location(net_path: str | os.PathLike[str]) -> tuple[float, float, str]:
    """The net's ``<location>``: its offset (x, y) and its projection."""
    for _, element in ET.iterparse(str(net_path), events=("start",)):
        if element.tag == "location":
            location = element.attrib
            break
    else:
        raise ValueError(f"{net_path}: no <location> element (not a SUMO net?)")
    off_x, off_y = (float(v) for v in location["netOffset"].split(","))
    return off_x, off_y, location["projParameter"]


def net_to_lonlat(net_path: str | os.PathLike[str]) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """SUMO net metres -> WGS84 (lon, lat), from the net's ``<location>`` (its projection and
    offset), as SUMO's own ``simulation.convertGeo`` does; for positions SUMO did not report
    (the smoothed driven path)."""
    off_x, off_y, projection = _net_location(net_path)
    to_wgs84 = Transformer.from_crs(projection, "EPSG:4326", always_xy=True)

    def convert(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return to_wgs84.transform(np.asarray(x) - off_x, np.asarray(y) - off_y)

    return convert


def lonlat_to_net(net_path: str | os.PathLike[str]) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """WGS84 (lon, lat) -> SUMO net metres: the inverse of :func:`net_to_lonlat` (a recorded
    path back in the simulator's frame)."""
    off_x, off_y, projection = _net_location(net_path)
    to_net = Transformer.from_crs("EPSG:4326", projection, always_xy=True)

    def convert(lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = to_net.transform(np.asarray(lon), np.asarray(lat))
        return np.asarray(x) + off_x, np.asarray(y) + off_y

    return convert
