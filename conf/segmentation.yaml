# `semdrive segmentation [overrides]`: the frozen 19-class segmentation network (issue 4).
# The size profile follows the world (world=tiny -> segmentation_size=tiny); pick another with
# e.g. `segmentation_size=paper`. Example: semdrive segmentation world=tiny
defaults:
  - world: embedded
  - paths: default
  - _self_
  - segmentation_size: ${world}

recordings: ${paths.data_dir}/recordings   # null for real data (no label images)
out_dir: ${paths.data_dir}/segmentation    # model.pt + metrics.json
seed: 0

model:
  arch: lraspp_mobilenet_v3_large   # or deeplabv3_mobilenet_v3_large
  pretrained_backbone: null         # local ImageNet MobileNetV3-Large state dict (torchvision layout)
  init_weights: null                # local segmentation state dict to start from (e.g. Cityscapes)

# Held-out routes, never frames. null = the rule: per map source, the last route (by name) is
# test and, where a source has >= 3 routes, the one before is validation.
split:
  val_routes: null
  test_routes: null

data:
  image_width: 160          # frames are resized to this size (labels: nearest neighbour)
  image_height: 90
  frame_stride: 10          # every n-th 10 Hz frame of the training routes
  eval_frame_stride: 10     # ... of the held-out routes
  max_frames_per_route: null

train:
  epochs: 5
  batch_size: 16
  lr: 2.0e-3                # AdamW, one-cycle schedule
  weight_decay: 1.0e-4
  warmup_fraction: 0.1
  class_weights: log_inverse  # none | log_inverse (ENet: 1 / ln(1.02 + p)); lifts person, pole, light
  flip_p: 0.5
  colour_jitter: 0.2        # brightness, contrast, saturation: factors in [1 - j, 1 + j]
  bn_momentum: 0.1          # BatchNorm momentum (torchvision's MobileNetV3 default 0.01 is too slow)
  precise_bn_batches: 20    # after training, re-estimate BatchNorm statistics over this many batches
  progress_bar: true        # Lightning's bar over the epochs' batches
  validate: true            # per-epoch mean IoU on the validation routes (logged only)
  accelerator: cpu
  precision: 32-true
  deterministic: true       # "warn" on GPUs (bilinear upsampling backward has no deterministic CUDA kernel)
  num_threads: null         # torch threads; null = torch's default
  num_workers: 0            # frames are in memory already

eval:
  batch_size: 32
