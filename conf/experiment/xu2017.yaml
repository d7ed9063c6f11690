# @package _global_
# Baseline of Xu et al. 2017 (FCN-LSTM): front camera only, the control heads read the
# LSTM state h_t alone.
# Run: python src/train.py +experiment=xu2017
defaults:
  - /model: imitation
  - /model/camera: cached_lstm
  - _self_

experiment:
  name: xu2017
  paper_model_id: "Xu et al. 2017"

model:
  net:
    camera:
      latent_to_control: false
