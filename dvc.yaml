# The semdrive pipeline (DESIGN.md, "The pipeline"). `dvc repro` runs it on the
# embedded world; stages are added issue by issue.
stages:
  simulate:
    cmd: semdrive simulate world=${world} out_dir=data/${world}
    deps:
      - conf/simulate.yaml
      - conf/world/${world}.yaml
      - src/semdrive/world
      - src/semdrive/sensors
      - src/semdrive/recording/writer.py
      - src/semdrive/recording/schema.py
      - src/semdrive/io.py
      - ${world_input}
    outs:
      - data/${world}/maps
      - data/${world}/world:
          cache: false
      - data/${world}/recordings
    metrics:
      - data/${world}/simulate_summary.json:
          cache: false
  matching:
    cmd: semdrive matching data_dir=data/${world}
    deps:
      - conf/matching.yaml
      - src/semdrive/maps
      - data/${world}/recordings
      - data/${world}/maps
    outs:
      - data/${world}/matched
  features:
    cmd: semdrive features data_dir=data/${world}
    deps:
      - conf/features.yaml
      - src/semdrive/maps
      - data/${world}/recordings
      - data/${world}/maps
      - data/${world}/matched
    outs:
      - data/${world}/annotated
  segmentation:
    cmd: semdrive segmentation world=${world}
    deps:
      - conf/segmentation.yaml
      - conf/segmentation_size
      - src/semdrive/perception
      - data/${world}/recordings
    outs:
      - data/${world}/segmentation
  shards:
    cmd: semdrive shards data_dir=data/${world}
    deps:
      - conf/shards.yaml
      - conf/subsets
      - src/semdrive/dataset/encoding.py
      - src/semdrive/dataset/samples.py
      - src/semdrive/dataset/shards.py
      - src/semdrive/recording/reader.py
      - data/${world}/recordings
      - data/${world}/annotated
    outs:
      - data/${world}/shards
