# `semdrive simulate [overrides]` composes this file (Hydra compose API).
# Example: semdrive simulate world=tiny out_dir=data/tiny
defaults:
  - world: embedded
  - paths: default
  - _self_

out_dir: ${paths.data_dir}
workers: 2          # routes simulated in parallel (one SUMO instance per process)
