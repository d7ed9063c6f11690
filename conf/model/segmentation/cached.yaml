# @package model.net.camera.masks
# The frozen segmentation's 19 confidence masks as the `perception` stage cached them (the
# same network as model/segmentation=frozen, run once per frame ahead of training); goes with
# model/camera=cached_lstm.
_target_: semdrive.models.segmentation.CachedMasks
num_classes: ${contract:num_classes}
