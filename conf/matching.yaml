# `semdrive matching [overrides]`: HMM map matching of every recorded route.
defaults:
  - world: embedded      # conf/world/: the world whose files this stage reads
  - paths: default          # conf/paths/: data_dir (its recordings, matched, annotated, shards)
  - _self_

matcher:                      # semdrive.maps.matching.MatcherConfig
  sigma_z_m: 4.07
  beta_m: 3.0
  radius_m: 50.0
  max_candidates: 8
