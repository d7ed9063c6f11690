# @package model.net.camera
# Front camera on the perception cache (the `perception` stage, semdrive.perception.cache):
# per frame the frozen segmentation backbone's pooled features (trained on the world's
# labels of the training routes: the offline stand-in for the paper's pretrained ResNet18),
# the optical flow from the previous frame and, for models 5, 6, 8, the confidence masks;
# a small trained encoder -> z_I -> LSTM with 64 hidden states over the K frames.
# The paper's end-to-end variant (ResNet18 on the pixels, trained) is model/camera=resnet18_lstm.
_target_: semdrive.models.camera.FrontCamera
source: cache
lstm_hidden: 64
latent_to_control: true     # control heads get [z_I,t, h_t]; false = h_t only (Xu et al.)
masks: null
attention: null
encoder:                    # built by FrontCamera with mask_classes = 0 or 19
  _target_: semdrive.models.backbones.CachedFrameEncoder
  _partial_: true
  latent_dim: ${size.camera_latent}
  # The cache's shapes, read from the perception stage's perception.json in the data
  # config's perception_dir (without one: conf/perception.yaml's defaults).
  feature_channels: ${perception_spec:feature_channels,${oc.select:data.perception_dir,null},960}
  feature_grid: ${perception_spec:feature_grid,${oc.select:data.perception_dir,null},null}
  mask_size: ${perception_spec:mask_size,${oc.select:data.perception_dir,null},null}
  projection_channels: 32
  cnn_channels: [32, 64]
  flow: true                # false: no motion cue besides what the masks show
