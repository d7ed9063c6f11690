# The tiny world for tests and CI: two short routes, one on each map source, and the
# pipeline sized to run end to end in minutes (meaningless results). Everything else is
# the embedded world's (conf/world/embedded.yaml).
defaults:
  - embedded
  - _self_

name: tiny
maps:
  countryside:
    villages: 2
routes:
  - {name: helsinki_00, map: helsinki, duration_s: 40, chapter_s: 20}
  - {name: countryside_00, map: countryside, duration_s: 40, chapter_s: 20}
traffic:
  warmup_s: 20
recovery:
  chapters_every: 1            # every training chapter: the pipeline test sees a stream

pipeline:
  history: 2
  splits:                      # one route per map: hold out one chapter of each
    val: [helsinki_00:1]
    test: [countryside_00:1]
  every_n_frames: {train: 2, val: 2, test: 2}
  render_size: 48
  n_clusters: 4
  ablation_overrides: []
  drive_max_chapter_s: null    # closed loop: whole test chapters (conf/drive.yaml)
