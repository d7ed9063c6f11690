# Paper sizes (GPU): batch 8, three epochs (paper V-A). The paper does not state the
# image size, K or the render latent; the values marked "ours" are our choices.
name: paper
image_height: 180      # ours: Drive360 front camera at 320x180
image_width: 320
map_size: 224          # ours: AlexNet's native input side
history: 10            # ours: 1 s of history at 10 Hz
camera_latent: 2096    # the paper's "2096 element latent variable z_I"
map_latent: 512        # ours
map_pool: 6            # AlexNet's native 6x6 feature grid
batch_size: 8
epochs: 3
train_batches_per_epoch: null  # a whole pass over the training split
val_batches_per_epoch: 200    # validation batches per epoch
# Every network trains all its epochs (no early stop; `callbacks=early_stopping` adds one);
# best.ckpt, the lowest val/loss, is the one evaluated.
