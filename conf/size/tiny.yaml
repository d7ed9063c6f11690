# Tiny sizes for smoke tests: seconds per model on a CPU, meaningless results.
name: tiny
image_height: 36
image_width: 64
map_size: 48
history: 2
camera_latent: 32
map_latent: 32
map_pool: 1
batch_size: 2
epochs: 1
train_batches_per_epoch: 4
val_batches_per_epoch: 2    # validation batches per epoch
# Every network trains all its epochs (no early stop; `callbacks=early_stopping` adds one);
# best.ckpt, the lowest val/loss, is the one evaluated.
