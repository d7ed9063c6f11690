"""The static 3D world seen by the front camera, built from a SUMO net and its OSM source.

Everything is in SUMO net coordinates (metres, x east, y north, z up; the net's own
offset), so the simulator's poses can be rendered without conversion. OSM lon/lat is
projected with the net's own projection (``sumolib`` ``convertLonLat2XY`` on the
``<location>`` of the net), which is what netconvert used when it built the net.

The scene has two stores, both bucketed into a square grid of ``cell_size_m`` cells
(CSR offsets per cell), so that a frame only touches geometry near the camera:

* ``GroundStore``: flat (z = 0) rings in draw layers (paved yards, green areas,
  sidewalks, road, markings; later layers paint over earlier ones). Each layer is the
  union of its polygons *per cell*, so the rings of one layer never overlap and a whole
  layer can be drawn with one even-odd ``cv2.fillPoly`` call (holes included).
* ``SolidStore``: vertical things as *groups* of convex polygons (a wall piece and its
  windows, a tree's trunk and crown, a traffic-light head and its lamps...). A group is
  the unit of culling and of painter's sorting; its polygons are drawn in stored order.
  A vertex may carry a billboard offset ``u`` (metres along the horizontal axis
  perpendicular to the view ray through the group anchor) for poles and trees.

The scene is plain numpy arrays and strings, so it pickles (cache it between runs).
Seeded choices (heights of buildings without tags, roadside trees, street lamps) come
from ``seed`` only, so the same inputs and seed give the same scene.

Labelling choices where Cityscapes has no train id or is ambiguous: the ground within
25 m of buildings is paved and labelled sidewalk (Cityscapes' "ground" is void); parking
areas, crosswalk surfaces, on-street bicycle lanes and street tram tracks are road;
stand-alone footways and cycleways are sidewalk; guard rails are fence; tree trunks,
hedges and bushes are vegetation; the backs of signs are traffic sign; street lamps
(pole, arm and head) are pole. Rail-only lanes and water are not drawn (terrain).

Modules: ``store`` (the scene's arrays), ``sources`` (net and OSM reading, projection),
``builder`` (materials, the layer loop), ``layer`` (the ``SceneLayer`` protocol, rng
streams, solid parts), the layers (``roads``, ``structures``, ``vegetation``,
``signals``), ``finalise`` (packing into the stores), ``geometry`` (vectorised helpers).

Limits: the world is flat (net z is ignored), so bridges and tunnels are drawn at
ground level and a building mapped over a road (a passage) stands on it.
"""

from semdrive.sensors.scene.store import (
    GROUND_LAYERS,
    GroundStore,
    SolidStore,
    StaticScene,
)

__all__ = ["GROUND_LAYERS", "GroundStore", "SolidStore", "StaticScene"]
