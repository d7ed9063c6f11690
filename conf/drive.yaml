# Closed-loop driving (`semdrive drive`): a trained model, or a reference driver, drives every
# test chapter of the world in the simulator (docs/DESIGN.md, "Closed-loop driving").
#   semdrive drive +experiment=camera world=tiny     # a trained model (its checkpoint_dir)
#   semdrive drive driver=human                      # the recorded human, replayed
#   semdrive drive driver=sumo                       # SUMO's own driver on the human's route
#   semdrive drive driver=expert                     # pure pursuit + IDM, the world in view
#   semdrive drive driver=stand_still                # trivial drivers (also constant: the
#                                                    # training mean; blind_replay: the
#                                                    # human's CAN by place, world unseen)
defaults:
  - train                    # the experiment, world, seed, paths and MLflow of training
  - _self_

driver: model                # model (+experiment=<name>) | human | sumo | expert |
                             # stand_still | constant | blind_replay
drive:
  out_root: ${paths.data_dir}/drive          # one folder per driver: <out_root>/<experiment or driver>
  chapters: []               # "route:chapter" to drive; [] = every test chapter of the world
  clusters_file: ${paths.data_dir}/evaluation/drivelet_clusters.json  # driver=constant's mean
  workers: 2                 # chapters driven in parallel (one SUMO per process); a worker
                             # that dies (libsumo segfault) costs its chapter one attempt:
                             # retried once in a fresh process, else `failed` in metrics.json
  max_chapter_s: ${world.pipeline.drive_max_chapter_s}  # cut each chapter to its first
                             # this many seconds (the human's log and path too; the driver
                             # gets time_allowance x the cut); null = whole chapters
  torch_threads: 1           # per worker
  time_allowance: 1.25       # a driver may take this much longer than the human did
  perceive_every_n_steps: 2  # the model (and the camera network) runs every n 0.1 s steps:
                             # 2 = the shards' history stride, so the model sees the frame
                             # spacing it was trained on; the vehicle moves every step, the
                             # camera renders every step where a model reads optical flow
  lane_departure_m: 1.5      # ego centre this far from every lane centre of the route ...
  lane_departure_min_s: 1.0  # ... for this long: a lane departure
  off_route_m: 3.5           # this far from the route's lanes for off_route_min_s:
  off_route_min_s: 2.0       #   an intervention (a wrong turn, the other carriageway)
  off_road_min_s: 1.0        # off the drivable area this long: an intervention
  stuck_speed_mps: 0.5       # standing below this speed with nothing to wait for (no red
  stuck_s: 12.0              #   light, no road user within ahead_clear_m) this long, since the
                             #   car last moved (a wait for a light or a leader pauses the
                             #   count): an intervention; that idle time is charged to autonomy
  ahead_clear_m: 20.0
  tomtom_lag_s: 1.2          # the TomTom-like render's lag (as in the features stage)
  route_source: truth        # where the car is on its route for the map inputs: truth (its
                             # pose) | gps (its simulated GPS, the recording's error, through
  gps_window_fixes: 20       #   the map matcher on the last fixes, dead-reckoned in between)
  vehicle:                   # the bicycle model (world's wheelbase and steering ratio)
    wheelbase_m: ${world.sensors.can.wheelbase_m}
    steering_ratio: ${world.sensors.can.steering_ratio}
    max_accel_mps2: 2.5      # human acceleration limits
    max_decel_mps2: 4.0
    max_steering_rate_deg_s: 400.0
    max_steering_wheel_deg: 540.0
  score:                     # PilotNet's autonomy and CARLA-leaderboard-style penalties
    intervention_penalty_s: 6.0
    speeding_tolerance_kmh: 5.0
    lane_centre_m: 1.0       # PilotNet's rule, scored beside: a take-over per episode beyond
                             #   this distance from the route's lane centre
    penalties: {collision_pedestrian: 0.5, collision_vehicle: 0.6, red_light: 0.7,
                off_road: 0.8, off_route: 0.8, lane_departure: 1.0, intervention: 0.9,
                sumo_collision_report: 1.0}
  plots: true                # a bird's-eye plot per chapter
  video_frames: 300          # MP4 of the first chapter's first frames (0: none; models only)
  fault_injection:           # tests: the worker of `chapter` ("route:chapter") kills itself
    chapter: null            #   (SIGKILL, like a libsumo segfault) before drive step `step`
    step: null               #   on the listed attempts (1 = the first, 2 = the retry);
    attempts: [1]            #   chapter: null = off
