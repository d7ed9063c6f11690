"""Column names shared by the recording writer, the reader and later stages.

The names are Drive360's own, so a user's real Drive360 CSV and an embedded
recording read into the same table.
"""

from __future__ import annotations

CAMERA_FRONT = "cameraFront"
CAMERA_FRONT_LABEL = "cameraFrontLabel"  # embedded only: per-pixel Cityscapes train ids
CAN_COLUMNS = ("canSteering", "canSpeed")  # steering-wheel angle (deg, + = left), speed (km/h)
GPS_COLUMNS = ("gpsLatitude", "gpsLongitude", "gpsPrecision")

# The HERE semantic map columns of Drive360 + HERE (docs/DESIGN.md, "Semantic map features").
HERE_COLUMNS = (
    "hereMmLatitude",
    "hereMmLongitude",
    "hereSpeedLimit",
    "hereSpeedLimit_2",
    "hereFreeFlowSpeed",
    "hereSignal",
    "hereYield",
    "herePedestrian",
    "hereIntersection",
    "hereMmIntersection",
    "hereSegmentExitHeading",
    "hereSegmentEntryHeading",
    "hereSegmentOthersHeading",  # a list of degrees, kept as a tuple of floats
    "hereCurvature",
    "hereCurrentHeading",
    "here1mHeading",
    "here5mHeading",
    "here10mHeading",
    "here20mHeading",
    "here50mHeading",
    "hereTurnNumber",
)
LIST_COLUMNS = ("hereSegmentOthersHeading",)

# Columns of an embedded route's recording.csv, in order.
EMBEDDED_RECORDING_COLUMNS = (
    "time",
    "chapter",
    "frame",
    CAMERA_FRONT,
    CAMERA_FRONT_LABEL,
    *GPS_COLUMNS,
    *CAN_COLUMNS,
)

# Columns of an embedded route's ground_truth.csv, in order.
GROUND_TRUTH_COLUMNS = (
    "time",
    "chapter",
    "frame",
    "driver_profile",
    "true_latitude",
    "true_longitude",
    "true_bearing_deg",  # clockwise from north, as a compass
    "true_osm_way_id",
    "sumo_edge",
    "speed_mps",
    "speed_limit_kmh",
    "curvature_1pm",
    "traffic_light_state",
    "distance_to_traffic_light_m",
    "distance_to_intersection_m",
    "distance_to_crossing_m",
    "distance_to_yield_m",
    "gps_error_m",  # error of the fix held on this row
    "gps_new_fix",  # a new fix arrived on this row
    "gps_outlier",
)

RECORDING_FILE = "recording.csv"
GROUND_TRUTH_FILE = "ground_truth.csv"
ROUTE_INFO_FILE = "route.json"
ANNOTATED_FILE = "annotated.csv"  # the features stage's table per route

#: A recovery stream's route name is its training route's plus this suffix
#: (semdrive.world.recovery): the route's chapters driven again off the lane centre and back,
#: labelled with the correcting command. Such a route only ever trains.
RECOVERY_SUFFIX = "_recovery"


def recovery_route_name(route: str) -> str:
    return f"{route}{RECOVERY_SUFFIX}"


def is_recovery_route(route: str) -> bool:
    return str(route).endswith(RECOVERY_SUFFIX)
