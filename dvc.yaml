# The semdrive pipeline (docs/DESIGN.md, "The pipeline"). `dvc repro` runs it on the
# embedded world (params.yaml).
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
      - src/semdrive/maps/roadmap.py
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
      - src/semdrive/perception/segmentation.py
      - src/semdrive/perception/train_segmentation.py
      - data/${world}/recordings
    outs:
      - data/${world}/segmentation
  perception:
    cmd: semdrive perception data_dir=data/${world}
    deps:
      - conf/perception.yaml
      - src/semdrive/perception/cache.py
      - src/semdrive/perception/segmentation.py
      - data/${world}/recordings
      - data/${world}/samples
      - data/${world}/segmentation/model.pt
    outs:
      - data/${world}/perception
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
  samples:
    cmd: semdrive samples data_dir=data/${world}
    deps:
      - conf/samples.yaml
      - conf/shards.yaml
      - conf/subsets
      - src/semdrive/dataset/encoding.py
      - src/semdrive/dataset/samples.py
      - src/semdrive/dataset/shards.py
      - src/semdrive/dataset/index.py
      - src/semdrive/recording/reader.py
      - data/${world}/recordings
      - data/${world}/annotated
    outs:
      - data/${world}/samples
  train:
    matrix:
      experiment: ${experiments}
      seed: ${seeds}
    cmd: >-
      python src/train.py +experiment=${item.experiment} size=${size} data_dir=data/${world}
      seed=${item.seed} checkpoint_dir=checkpoints/${world}/${item.experiment}/seed${item.seed}
    deps:
      - src/train.py
      - conf/train.yaml
      - conf/experiment/${item.experiment}.yaml
      - conf/model
      - conf/size/${size}.yaml
      - src/semdrive/models
      - src/semdrive/training
      - src/semdrive/dataset/datamodule.py
      - src/semdrive/dataset/index.py
      - src/semdrive/perception/segmentation.py
      - src/semdrive/perception/cache.py
      - data/${world}/shards
      - data/${world}/samples
      - data/${world}/segmentation
      - data/${world}/perception
    outs:
      - checkpoints/${world}/${item.experiment}/seed${item.seed}
  clusters:
    cmd: semdrive clusters data_dir=data/${world}
    deps:
      - conf/clusters.yaml
      - src/semdrive/evaluation/drivelets.py
      - src/semdrive/evaluation/run.py
      - src/semdrive/dataset/datamodule.py
      - src/semdrive/dataset/index.py
      - data/${world}/shards
      - data/${world}/samples
    outs:
      - data/${world}/evaluation/drivelet_clusters.json
  evaluate:
    matrix:
      experiment: ${experiments}
      seed: ${seeds}
    cmd: >-
      python src/evaluate.py +experiment=${item.experiment} size=${size} data_dir=data/${world}
      seed=${item.seed} checkpoint_dir=checkpoints/${world}/${item.experiment}/seed${item.seed}
      evaluation.out_dir=data/${world}/evaluation/${item.experiment}/seed${item.seed}
    deps:
      - src/evaluate.py
      - conf/evaluate.yaml
      - src/semdrive/evaluation/predict.py
      - src/semdrive/evaluation/metrics.py
      - src/semdrive/evaluation/drivelets.py
      - src/semdrive/evaluation/run.py
      - data/${world}/shards
      - data/${world}/samples
      - data/${world}/evaluation/drivelet_clusters.json
      - checkpoints/${world}/${item.experiment}/seed${item.seed}
    outs:
      - data/${world}/evaluation/${item.experiment}/seed${item.seed}/predictions.parquet
      - data/${world}/evaluation/${item.experiment}/seed${item.seed}/evaluation.json:
          cache: false
    metrics:
      - data/${world}/evaluation/${item.experiment}/seed${item.seed}/metrics.json:
          cache: false
  baseline:
    foreach:                       # the row's name: with the CAN speed at t
      gbm_semantic: false
      gbm_semantic_can: true
    do:
      cmd: >-
        semdrive baseline data_dir=data/${world} training_size=${size} name=${key}
        can_speed=${item}
      deps:
        - conf/baseline.yaml
        - src/semdrive/evaluation/baseline.py
        - src/semdrive/evaluation/predict.py
        - src/semdrive/evaluation/metrics.py
        - src/semdrive/evaluation/drivelets.py
        - src/semdrive/dataset/datamodule.py
        - src/semdrive/dataset/index.py
        - data/${world}/shards
        - data/${world}/samples
        - data/${world}/evaluation/drivelet_clusters.json
      outs:
        - data/${world}/evaluation/${key}/predictions.parquet
        - data/${world}/evaluation/${key}/evaluation.json:
            cache: false
      metrics:
        - data/${world}/evaluation/${key}/metrics.json:
            cache: false
  ablation:
    cmd: semdrive ablation data_dir=data/${world} training_size=${size}
    deps:
      - conf/ablation.yaml
      - conf/evaluate.yaml
      - conf/train.yaml
      - conf/experiment/semantic_only.yaml
      - src/semdrive/evaluation/ablation.py
      - src/semdrive/evaluation/predict.py
      - src/semdrive/evaluation/metrics.py
      - src/semdrive/evaluation/drivelets.py
      - src/semdrive/evaluation/run.py
      - src/semdrive/models
      - src/semdrive/training
      - src/semdrive/dataset/datamodule.py
      - src/semdrive/dataset/index.py
      - data/${world}/shards
      - data/${world}/samples
      - data/${world}/evaluation/drivelet_clusters.json
    outs:
      - data/${world}/ablation
  report:
    cmd: >-
        semdrive report data_dir=data/${world} training_size=${size} out_dir=reports/${world}
        chapter=${report_chapter}
    deps:
      - conf/report.yaml
      - src/semdrive/evaluation/report.py
      - data/${world}/evaluation
      - data/${world}/ablation
    outs:
      - reports/${world}/results.csv:
          cache: false
      - reports/${world}/results.md:
          cache: false
      - reports/${world}/tolerance_bands.png:
          cache: false
      - reports/${world}/test_chapter.png:
          cache: false
      - reports/${world}/attention_traffic_light.png:
          cache: false
      - reports/${world}/learning_curves.png:
          cache: false
