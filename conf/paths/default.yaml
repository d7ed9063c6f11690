# Where a world's files live: one definition for every stage (lightning-hydra-template's
# `paths` group, without ${hydra:...}: plain relative paths that DVC tracks). A user's own
# copy elsewhere: `paths.data_dir=/data/mycity`.
data_dir: data/${world.name}          # recordings, matched, annotated, shards, ... drive
checkpoints_dir: checkpoints          # one folder per world, experiment and seed
