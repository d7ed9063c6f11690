# Your own Drive360 copy instead of the simulated world (README, "Your own Drive360 data").
# `semdrive simulate world=drive360` imports it: the CSVs are read (the 1 s CAN shift of the
# release undone, malformed rows dropped and counted, missing images flagged) and written
# as recordings; image folders are linked, not copied.
name: drive360
source: drive360
source_dir: data/drive360_source   # tracked by data.dvc (docs/drive360_source.md)
csvs: [drive360challenge_train.csv, drive360challenge_validation.csv, drive360challenge_test.csv]
osm_map: city.osm.pbf              # the OSM extract of your city, inside source_dir
can_shift_rows: 10                 # rows the release's CAN values lead the images by
speed_unit: kmh                    # unit of canSpeed in the CSVs: kmh | mps
image_check: exists                # none | exists | decode

# What every later stage reads (see conf/world/embedded.yaml). The test and validation
# splits must name routes (or "route:chapter") of your copy; the sizes are the paper's
# (conf/size/drive360.yaml = conf/size/paper.yaml: a GPU).
pipeline:
  history: 10
  splits: {val: [], test: []}
  every_n_frames: {train: 1, val: 10, test: 10}
  render_size: 224
  n_clusters: 50
  ablation_overrides: []
  drive_max_chapter_s: null    # closed loop: whole test chapters (conf/drive.yaml)
