"""Evaluate one trained model: ``python src/evaluate.py +experiment=attention [overrides]``.

Reads ``checkpoint_dir/last.ckpt`` and the test shards; see conf/evaluate.yaml.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from semdrive.evaluation.run import evaluate

    evaluate(cfg)


if __name__ == "__main__":
    main()
