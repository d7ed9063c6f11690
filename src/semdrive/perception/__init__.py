"""Perception: the frozen 19-class segmentation network behind the camera attention model."""

from semdrive.perception.segmentation import (
    FrozenSegmentation,
    SegmentationFrames,
    SegmentationModule,
    SegmentationNet,
    evaluate_segmentation,
    load_segmentation,
    split_routes,
)
from semdrive.perception.train_segmentation import train_segmentation

__all__ = [
    "FrozenSegmentation",
    "SegmentationFrames",
    "SegmentationModule",
    "SegmentationNet",
    "evaluate_segmentation",
    "load_segmentation",
    "split_routes",
    "train_segmentation",
]
