# `semdrive world-report DATA_DIR [overrides]`: is the simulated world's driving human?
# Limits from naturalistic driving (lateral acceleration about 3 m/s² at the 99th percentile
# in normal driving, never near the tyres' ~8; a 90° town turn takes 3-5 s at 10-18 km/h)
# and Drive360's steering-wheel angle (std 73.4°).
human_limits:
  lateral_accel_p99_mps2: 3.0      # per map and per driver profile
  lateral_accel_max_mps2: 5.0
  decel_p99_mps2: 3.5
  turn_median_duration_min_s: 2.5  # turns with |steering| > turn_steering_deg, per map
  tight_turn_median_speed_max_kmh: 18.0   # turns tighter than tight_turn_radius_m, per map
  steering_std_deg: [55.0, 90.0]   # over the whole world
  red_light_crossings: 0

# How the figures are measured (semdrive.world.plausibility).
definitions:
  accel_window_s: 0.6
  steering_rate_window_s: 0.4
  turn_steering_deg: 90.0
  turn_merge_gap_s: 0.3
  tight_turn_radius_m: 15.0
