# The MLflow run of a training (lightning's MLFlowLogger, built with hydra.utils.instantiate);
# evaluation and driving add their metrics to the same run. MLflow 3 needs a database backend:
# `mlflow ui --backend-store-uri sqlite:///mlflow.db`.
_target_: lightning.pytorch.loggers.MLFlowLogger
tracking_uri: sqlite:///mlflow.db
experiment_name: semdrive
run_name: ${oc.select:experiment.name,null}   # the experiment's name
tags: {}                    # extra run tags, e.g. the ablation's dropped group
