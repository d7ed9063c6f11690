# Pipeline-level choices; each stage's details live in conf/ (Hydra).
# Switch the whole pipeline to the tiny world with: dvc exp run -S world=tiny
world: embedded
