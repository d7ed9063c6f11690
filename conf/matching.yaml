# `semdrive matching [overrides]`: HMM map matching of every recorded route.
data_dir: data/embedded       # reads <data_dir>/recordings, writes <data_dir>/matched
matcher:                      # semdrive.maps.matching.MatcherConfig
  sigma_z_m: 4.07
  beta_m: 3.0
  radius_m: 50.0
  max_candidates: 8
