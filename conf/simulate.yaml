# `semdrive simulate [overrides]` composes this file (Hydra compose API).
# Example: semdrive simulate world=tiny out_dir=data/tiny
defaults:
  - world: embedded
  - _self_

out_dir: data/${world.name}
workers: 2          # routes simulated in parallel (one SUMO instance per process)
