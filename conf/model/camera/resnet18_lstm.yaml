# @package model.net.camera
# Front camera (paper IV-A.1): ResNet18 per frame -> latent z_I -> LSTM with 64 hidden
# states over the K frames. model/segmentation and model/attention fill `masks` and
# `attention` for models 5, 6 and 8.
_target_: semdrive.models.camera.FrontCamera
source: frames              # pixels end to end (GPU); the CPU default is model/camera=cached_lstm
lstm_hidden: 64
latent_to_control: true     # control heads get [z_I,t, h_t]; false = h_t only (Xu et al.)
masks: null
attention: null
encoder:                    # built by FrontCamera for 3 or 3 + 19 input channels
  _target_: semdrive.models.backbones.ResNet18Encoder
  _partial_: true
  latent_dim: ${size.camera_latent}
  weights_path: null        # local torchvision ImageNet resnet18 state dict; null = random
