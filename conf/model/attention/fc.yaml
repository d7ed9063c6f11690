# @package model.net.camera.attention
# Semantic map attention (paper eq. 3): alpha = f(n_t, h_(t-1)), f = FC 128-64-19;
# a = alpha / max(||alpha||_2, eps); PCM_i = a_i * CM_i.
_target_: semdrive.models.attention.MapAttention
feature_dim: ${model.net.feature_dim}
hidden_dim: ${model.net.camera.lstm_hidden}
widths: [128, 64]
num_classes: ${contract:num_classes}
eps: 1.0e-19
