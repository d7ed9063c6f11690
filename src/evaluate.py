"""Evaluate one trained model: ``python src/evaluate.py +experiment=attention [overrides]``.

Reads ``checkpoint_dir/best.ckpt`` (the lowest validation loss) and the test samples; see
conf/evaluate.yaml.
"""

from __future__ import annotations

from omegaconf import DictConfig

from semdrive.errors import hydra_entry


def evaluate(cfg: DictConfig) -> None:
    from semdrive.evaluation.run import evaluate

    evaluate(cfg)


main = hydra_entry("evaluate", evaluate)

if __name__ == "__main__":
    main()
