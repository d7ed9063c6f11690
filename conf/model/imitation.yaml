# The LightningModule of the imitation-trained models (SmoothL1, Adam with warm-up + cosine), with the
# driving model under `net`. An experiment fills `net` from the submodule groups:
#   model/camera (model.net.camera), model/segmentation (model.net.camera.masks),
#   model/attention (model.net.camera.attention), model/map_encoder (model.net.visual_map),
#   model/semantic (model.net.semantic_map), model/control (model.net.control).
defaults:
  - control: two_heads
  - _self_

_target_: semdrive.training.imitation.ImitationModule
# Peak rate of the schedule, chosen by `+hparams_search=lr` on the validation split (maps_only,
# batch 32, 5 epochs; best val/loss: 1e-4 0.73 after 1 epoch, 3e-4 0.479, 1e-3 0.380,
# 3e-3 0.405). The paper's Adam rate is 1e-4 at batch 8.
lr: 1.0e-3
warmup_fraction: 0.05       # linear warm-up over this share of the planned steps,
min_lr_factor: 0.05         # then a half cosine down to this share of lr
gradient_clip_val: 1.0      # max gradient norm, the same for every model (the GAN's too)

net:
  _target_: semdrive.models.driving.DrivingModel
  # Width F of the semantic map vector n_t, read from the shards the data config names (else
  # the encoding's: semdrive.contracts.shards_feature_dim).
  feature_dim: ${shards_feature_dim:${oc.select:data.shards_dir,null}}
  render_key: here            # here | tomtom: which visual map render the model reads
  drivelet_loss_weight: 1.0   # SmoothL1 on the t+1..t+3 s drivelet, next to the t+1 s term
  command_loss_weight: 1.0    # SmoothL1 on the command at t: what drives in closed loop
  smooth_l1_beta: 1.0
  camera: null
  visual_map: null
  semantic_map: null
  # Target statistics for real units: Drive360's published constants by default; the
  # training entry point passes the training split's (build_lightning_module(cfg, stats)).
  stats:
    _target_: semdrive.models.batch.NormalisationStats
    steering_mean_deg: -5.41
    steering_std_deg: 73.41
    speed_mean_kmh: 13.43
    speed_std_kmh: 7.83
