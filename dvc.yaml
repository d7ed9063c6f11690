# The semdrive pipeline (docs/DESIGN.md, "The pipeline"). `dvc repro` runs it on the
# embedded world; `dvc exp run -S world=tiny` runs the whole of it on the tiny world in
# minutes (params.yaml). Every command takes only `world=` (and the experiment and seed): the
# world's config (conf/world/<world>.yaml, its `pipeline` node) sizes every stage, and the
# paths follow from its name (data/<world>/, checkpoints/<world>/, reports/<world>/). Code
# deps are the packages and modules a stage's code imports (its import closure, whole
# packages), so a stage cannot miss code it runs.
stages:
  simulate:
    cmd: semdrive simulate world=${world}
    deps:
    - conf/simulate.yaml
    - conf/world/${world}.yaml
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/maps
    - src/semdrive/osm.py
    - src/semdrive/recording
    - src/semdrive/sensors
    - src/semdrive/world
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
    cmd: semdrive matching world=${world}
    deps:
    - conf/matching.yaml
    - conf/paths
    - conf/world/${world}.yaml
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/maps
    - src/semdrive/osm.py
    - src/semdrive/recording
    - data/${world}/recordings
    - data/${world}/maps
    outs:
    - data/${world}/matched
  features:
    cmd: semdrive features world=${world}
    deps:
    - conf/features.yaml
    - conf/paths
    - conf/world/${world}.yaml
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/maps
    - src/semdrive/osm.py
    - src/semdrive/recording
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
    - conf/paths
    - conf/world/${world}.yaml
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/perception
    - src/semdrive/recording
    - data/${world}/recordings
    outs:
    - data/${world}/segmentation
  perception:
    cmd: semdrive perception world=${world}
    deps:
    - conf/perception.yaml
    - conf/paths
    - conf/world/${world}.yaml
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/perception
    - src/semdrive/recording
    - data/${world}/recordings
    - data/${world}/samples
    - data/${world}/segmentation/model.pt
    outs:
    - data/${world}/perception
  shards:
    cmd: semdrive shards world=${world}
    deps:
    - conf/shards.yaml
    - conf/subsets
    - conf/world
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/recording
    - data/${world}/recordings
    - data/${world}/annotated
    outs:
    - data/${world}/shards
  samples:
    cmd: semdrive samples world=${world}
    deps:
    - conf/samples.yaml
    - conf/shards.yaml
    - conf/subsets
    - conf/world
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/recording
    - data/${world}/recordings
    - data/${world}/annotated
    outs:
    - data/${world}/samples
  clusters:
    cmd: semdrive clusters world=${world}
    deps:
    - conf/clusters.yaml
    - conf/world
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/evaluation
    - src/semdrive/experiment.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/models
    - src/semdrive/perception
    - src/semdrive/recording
    - src/semdrive/training
    - data/${world}/shards
    - data/${world}/samples
    outs:
    - data/${world}/evaluation/drivelet_clusters.json
  fit:
    # every seed of one experiment trained and then evaluated, in one process per core
    matrix:
      experiment: ${experiments}
    cmd: semdrive fit experiment_name=${item.experiment} world=${world}
    params:
    - seeds
    deps:
    - conf/fit.yaml
    - conf/train.yaml
    - conf/evaluate.yaml
    - conf/experiment/${item.experiment}.yaml
    - conf/model
    - conf/world
    - conf/size
    - conf/callbacks
    - conf/data
    - conf/logger
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/evaluation
    - src/semdrive/experiment.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/models
    - src/semdrive/perception
    - src/semdrive/recording
    - src/semdrive/training
    - data/${world}/shards
    - data/${world}/samples
    - data/${world}/segmentation
    - data/${world}/perception
    - data/${world}/evaluation/drivelet_clusters.json
    outs:
    - checkpoints/${world}/${item.experiment}
    - data/${world}/evaluation/${item.experiment}
    - data/${world}/runs/${item.experiment}:
        cache: false
  baseline:
    # gradient boosting on the semantic map vector: its K steps, t alone (as the networks'
    # semantic branch reads it), and + the current CAN speed (an input no network has)
    foreach:
      gbm_semantic: {can_speed: false, last_step_only: false}
      gbm_semantic_t: {can_speed: false, last_step_only: true}
      gbm_semantic_can: {can_speed: true, last_step_only: false}
    do:
      cmd: semdrive baseline world=${world} name=${key} can_speed=${item.can_speed}
        last_step_only=${item.last_step_only}
      deps:
      - conf/baseline.yaml
      - conf/world
      - conf/logger
      - conf/paths
      - src/semdrive/cli.py
      - src/semdrive/config.py
      - src/semdrive/contracts.py
      - src/semdrive/dataset
      - src/semdrive/errors.py
      - src/semdrive/evaluation
      - src/semdrive/io.py
      - src/semdrive/layout.py
      - src/semdrive/perception
      - src/semdrive/recording
      - data/${world}/shards
      - data/${world}/samples
      - data/${world}/evaluation/drivelet_clusters.json
      outs:
      - data/${world}/evaluation/${key}/predictions.parquet
      - data/${world}/evaluation/${key}/training.json
      - data/${world}/runs/${key}.json:
          cache: false
      metrics:
      - data/${world}/evaluation/${key}/metrics.json:
          cache: false
  drive:
    # closed loop: each experiment's model (seed drive_seed) drives every test chapter
    matrix:
      experiment: ${experiments}
    cmd: semdrive drive +experiment=${item.experiment} world=${world} seed=${drive_seed}
    deps:
    - conf/drive.yaml
    - conf/train.yaml
    - conf/experiment/${item.experiment}.yaml
    - conf/model
    - conf/world
    - conf/size
    - conf/callbacks
    - conf/data
    - conf/logger
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/driving
    - src/semdrive/errors.py
    - src/semdrive/experiment.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/maps
    - src/semdrive/models
    - src/semdrive/osm.py
    - src/semdrive/perception
    - src/semdrive/recording
    - src/semdrive/sensors
    - src/semdrive/training
    - src/semdrive/world
    - data/${world}/recordings
    - data/${world}/maps
    - data/${world}/world
    - data/${world}/annotated
    - data/${world}/shards
    - data/${world}/perception
    - data/${world}/segmentation
    - checkpoints/${world}/${item.experiment}
    outs:
    - data/${world}/drive/${item.experiment}/steps.parquet
    - data/${world}/drive/${item.experiment}/events.parquet
    - data/${world}/drive/${item.experiment}/plots
    - data/${world}/drive/${item.experiment}/drive.mp4
    metrics:
    - data/${world}/drive/${item.experiment}/metrics.json:
        cache: false
  drive_reference:
    # the same harness with the recorded human replayed, SUMO's own driver and the expert
    # (pure pursuit of the lane centre, IDM speed with lights and leaders)
    foreach: [human, sumo, expert]
    do:
      cmd: semdrive drive driver=${item} world=${world}
      deps:
      - conf/drive.yaml
      - conf/train.yaml
      - conf/world
      - conf/callbacks
      - conf/data
      - conf/logger
      - conf/paths
      - conf/size
      - src/semdrive/cli.py
      - src/semdrive/config.py
      - src/semdrive/contracts.py
      - src/semdrive/dataset
      - src/semdrive/driving
      - src/semdrive/errors.py
      - src/semdrive/experiment.py
      - src/semdrive/io.py
      - src/semdrive/layout.py
      - src/semdrive/maps
      - src/semdrive/models
      - src/semdrive/osm.py
      - src/semdrive/perception
      - src/semdrive/recording
      - src/semdrive/sensors
      - src/semdrive/training
      - src/semdrive/world
      - data/${world}/recordings
      - data/${world}/maps
      - data/${world}/world
      outs:
      - data/${world}/drive/${item}/steps.parquet
      - data/${world}/drive/${item}/events.parquet
      - data/${world}/drive/${item}/plots
      metrics:
      - data/${world}/drive/${item}/metrics.json:
          cache: false
  drive_trivial:
    # the floors: a driver that stands still, the training mean command, and the human's CAN
    # replayed by place without looking (the same command interface as the models)
    foreach: [stand_still, constant, blind_replay]
    do:
      cmd: semdrive drive driver=${item} world=${world}
      deps:
      - conf/drive.yaml
      - conf/train.yaml
      - conf/world
      - conf/callbacks
      - conf/data
      - conf/logger
      - conf/paths
      - conf/size
      - src/semdrive/cli.py
      - src/semdrive/config.py
      - src/semdrive/contracts.py
      - src/semdrive/dataset
      - src/semdrive/driving
      - src/semdrive/errors.py
      - src/semdrive/experiment.py
      - src/semdrive/io.py
      - src/semdrive/layout.py
      - src/semdrive/maps
      - src/semdrive/models
      - src/semdrive/osm.py
      - src/semdrive/perception
      - src/semdrive/recording
      - src/semdrive/sensors
      - src/semdrive/training
      - src/semdrive/world
      - data/${world}/recordings
      - data/${world}/maps
      - data/${world}/world
      - data/${world}/evaluation/drivelet_clusters.json
      outs:
      - data/${world}/drive/${item}/steps.parquet
      - data/${world}/drive/${item}/events.parquet
      - data/${world}/drive/${item}/plots
      metrics:
      - data/${world}/drive/${item}/metrics.json:
          cache: false
  ablation:
    cmd: semdrive ablation world=${world}
    deps:
    - conf/ablation.yaml
    - conf/evaluate.yaml
    - conf/train.yaml
    - conf/experiment/semantic_only.yaml
    - conf/world
    - conf/size
    - conf/callbacks
    - conf/data
    - conf/logger
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/errors.py
    - src/semdrive/evaluation
    - src/semdrive/experiment.py
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - src/semdrive/models
    - src/semdrive/perception
    - src/semdrive/recording
    - src/semdrive/training
    - data/${world}/shards
    - data/${world}/samples
    - data/${world}/evaluation/drivelet_clusters.json
    outs:
    - data/${world}/ablation
    - data/${world}/runs/ablation:
        cache: false
  report:
    cmd: semdrive report world=${world} chapter=${report_chapter}
    deps:
    - conf/report.yaml
    - conf/world
    - conf/paths
    - src/semdrive/cli.py
    - src/semdrive/config.py
    - src/semdrive/contracts.py
    - src/semdrive/dataset
    - src/semdrive/driving
    - src/semdrive/errors.py
    - src/semdrive/evaluation
    - src/semdrive/io.py
    - src/semdrive/layout.py
    - data/${world}/evaluation
    - data/${world}/ablation
    - data/${world}/drive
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
    - reports/${world}/closed_loop.md:
        cache: false
    - reports/${world}/closed_loop.csv:
        cache: false
    - reports/${world}/closed_loop_chapter.png:
        cache: false
