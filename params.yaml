# Pipeline-level choices; each stage's details live in conf/ (Hydra).
# Switch the whole pipeline to the tiny world with: dvc exp run -S world=tiny
world: embedded
# What the simulate stage reads besides conf/: the world configs for a simulated world, or
# your own Drive360 copy (tracked by data/drive360_source.dvc, see the README).
world_input: conf/world
# Training size (conf/size/) and the experiments that `dvc repro` trains and evaluates.
size: embedded
experiments: [camera, render, maps_only, semantic, segmask, attention, humanlike, full,
  xu2017, hecker2018]
# The report's chapter plot: "route:chapter" of the test split, or "longest".
report_chapter: longest
