# Pipeline-level choices; each stage's details live in conf/ (Hydra).
# Switch the whole pipeline to the tiny world with: dvc exp run -S world=tiny
world: embedded
# What the simulate stage reads besides conf/: the world configs for a simulated world, or
# your own Drive360 copy (data/drive360_source, tracked by data.dvc: docs/drive360_source.md).
world_input: conf/world
# Training size (conf/size/) and the experiments that `dvc repro` trains and evaluates.
size: embedded
experiments: [camera, render, maps_only, semantic, segmask, attention, humanlike, full,
  xu2017, hecker2018]
# Seeds every experiment trains (and is evaluated) with; Table II reports the mean and the std
# across them, and the claims' verdicts weigh differences against it. `dvc exp run -S
# 'seeds=[0]'` for one seed (a third of the training time, no spread).
seeds: [0, 1, 2]
# The report's chapter plot: "route:chapter" of the test split, or "longest".
report_chapter: longest
