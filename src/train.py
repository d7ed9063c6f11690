"""Train one driving model: ``python src/train.py +experiment=attention [overrides]``.

The experiment names are the files in ``conf/experiment/``; see conf/train.yaml.
"""

from __future__ import annotations

from omegaconf import DictConfig

from semdrive.errors import hydra_entry


def train(cfg: DictConfig) -> None:
    from semdrive.training.run import train

    train(cfg)


main = hydra_entry("train", train)

if __name__ == "__main__":
    main()
