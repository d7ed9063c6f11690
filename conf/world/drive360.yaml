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
