# @package model.net.camera.masks
# Frozen 19-class segmentation (paper IV-A.2): softmax confidence masks of the network the
# `segmentation` stage wrote, channel-appended to the RGB frame (22 channels).
_target_: semdrive.models.segmentation.SegmentationMasks
num_classes: ${contract:num_classes}
network:
  _target_: semdrive.perception.segmentation.load_segmentation
  # The stage's model.pt (train.yaml's segmentation_checkpoint) or a local Cityscapes-trained
  # torchvision state dict; a missing file or null = random weights (tests only, warns).
  checkpoint: ${oc.select:segmentation_checkpoint,null}
  arch: lraspp_mobilenet_v3_large   # used when the file does not say (plain state dicts)
  num_classes: ${contract:num_classes}
