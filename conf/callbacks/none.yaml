# No callbacks: Lightning's own last-epoch checkpoint only (no best.ckpt, no loss history);
# for quick trials such as `python src/train.py +experiment=attention callbacks=none`.
