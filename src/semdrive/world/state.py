"""What the simulator hands to the sensors at every 10 Hz step.

Coordinates are SUMO net coordinates (metres, x east, y north, a projected
frame with the net's offset); headings are radians in the mathematical
convention (0 = +x / east, counter-clockwise positive). SUMO's own angle
(degrees, 0 = north, clockwise) is converted with ``heading_rad = radians(90 - angle)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class AgentState:
    """Another road user visible to the camera."""

    kind: str  # "car" | "truck" | "bus" | "motorcycle" | "bicycle" | "person"
    x: float
    y: float
    heading_rad: float
    length_m: float
    width_m: float
    height_m: float
    colour_rgb: tuple[int, int, int] = (120, 120, 120)


@dataclass(slots=True)
class WorldFrame:
    """The ground-truth state of the world at one simulation step."""

    time_s: float  # seconds since the ego started its route
    chapter: int
    driver_profile: str
    ego_x: float
    ego_y: float
    ego_heading_rad: float
    ego_speed_mps: float
    ego_lat: float
    ego_lon: float
    ego_edge: str  # SUMO edge id (internal edges start with ':')
    ego_lane_index: int
    ego_speed_limit_mps: float
    osm_way_id: int | None  # OSM way of the edge the ego is on (None on internal edges)
    # next traffic light ahead on the ego's route: (distance_m, 'r'|'y'|'g') or None
    next_signal_distance_m: float | None
    next_signal_state: str | None
    agents: list[AgentState] = field(default_factory=list)
    # SUMO traffic-light id -> its current red/yellow/green state string ("GrGr...")
    signal_states: dict[str, str] = field(default_factory=dict)
