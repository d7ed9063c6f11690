# Pipeline-level choices; each stage's details live in conf/ (Hydra), its sizes in the
# world's `pipeline` node (conf/world/<world>.yaml) and training size (conf/size/<world>.yaml).
# The whole pipeline on the tiny world, in minutes: dvc exp run -S world=tiny -S 'seeds=[0]'
world: embedded
# What the simulate stage reads besides conf/: the world configs for a simulated world, or
# your own Drive360 copy (data/drive360_source, tracked by data.dvc: docs/drive360_source.md).
world_input: conf/world
# The experiments that `dvc repro` trains and evaluates (attention_no_recovery: attention
# without the recovery streams of conf/world/<world>.yaml `recovery`; attention_oracle: on
# the ground-truth label masks, the upper bound of the masks).
experiments: [camera, render, maps_only, semantic, segmask, attention, humanlike, full,
  xu2017, hecker2018, attention_no_recovery, attention_oracle]
# Seeds every experiment trains (and is evaluated) with; Table II reports the mean and the std
# across them, and the claims' verdicts weigh differences against it (Welch's t-test: about
# 5 seeds per arm detect a 3-point gap in H). `dvc exp run -S 'seeds=[0]'` for one seed (a
# fifth of the training time, no spread).
seeds: [0, 1, 2, 3, 4]
# The seed whose model of each experiment drives the test chapters closed loop
# (`semdrive drive`, conf/drive.yaml); the reference drivers (human, sumo) drive them too.
drive_seed: 0
# The report's chapter plot: "route:chapter" of the test split, or "longest".
report_chapter: longest
