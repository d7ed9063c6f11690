"""Driving models of Hecker et al. 2020, one module per submodule.

=================== ======================================================================
module              submodule
=================== ======================================================================
``batch``           the batch contract with the data pipeline, normalisation statistics
``backbones``       ResNet18 frame encoder (3 or 22 input channels)
``segmentation``    frozen segmentation network -> 19 confidence masks
``attention``       semantic map attention over the masks
``camera``          front camera: frame encoder + LSTM, optionally masks and attention
``visual_map``      AlexNet on the route-map render
``semantic_map``    FC on the semantic map vector n_t
``control``         steering and speed heads predicting the drivelet
``discriminator``   human-vs-model drivelet discriminator
``driving``         the composed driving model, its loss and real-unit outputs
=================== ======================================================================
"""

from semdrive.models.attention import MapAttention, promotion_vector
from semdrive.models.backbones import ResNet18Encoder
from semdrive.models.batch import DrivingBatch, NormalisationStats, random_batch
from semdrive.models.camera import CameraOutput, FrontCamera
from semdrive.models.control import ControlHeads
from semdrive.models.discriminator import DriveletDiscriminator
from semdrive.models.driving import DrivingModel, DrivingPrediction
from semdrive.models.segmentation import SegmentationMasks
from semdrive.models.semantic_map import SemanticMapEncoder
from semdrive.models.visual_map import VisualMapEncoder

__all__ = [
    "CameraOutput",
    "ControlHeads",
    "DriveletDiscriminator",
    "DrivingBatch",
    "DrivingModel",
    "DrivingPrediction",
    "FrontCamera",
    "MapAttention",
    "NormalisationStats",
    "ResNet18Encoder",
    "SegmentationMasks",
    "SemanticMapEncoder",
    "VisualMapEncoder",
    "promotion_vector",
    "random_batch",
]
