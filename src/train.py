"""Train one driving model: ``python src/train.py +experiment=attention [overrides]``.

The ten experiment names are the files in ``conf/experiment/``; see conf/train.yaml.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from semdrive.training.run import train

    train(cfg)


if __name__ == "__main__":
    main()
