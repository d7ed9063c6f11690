# The training data: the shards' DataModule (semdrive.dataset.datamodule.ShardDataModule),
# built with hydra.utils.instantiate; which inputs it decodes is the model's choice
# (ShardDataModule.select_inputs). Example: `python src/train.py +experiment=camera data.batch_size=64`.
_target_: semdrive.dataset.datamodule.ShardDataModule
shards_dir: ${paths.data_dir}/shards
samples_dir: ${paths.data_dir}/samples         # `semdrive samples`: the same samples as arrays (fast)
perception_dir: ${paths.data_dir}/perception   # the perception stage's cache (cached camera models)
batch_size: ${size.batch_size}
train_batches_per_epoch: ${size.train_batches_per_epoch}
camera_size: ["${size.image_width}", "${size.image_height}"]   # pixels: width, height
render_size: ["${size.map_size}", "${size.map_size}"]
num_workers: 0              # samples load in the training process: the memory-mapped samples
                            # and the perception cache need no decoding, and loader workers
                            # (re-spawned every epoch, the dataset pickled to each) made an
                            # epoch of camera 15 s instead of 10 s alone and 71 s instead of
                            # 14 s beside a second training (`semdrive fit`); 2+ where JPEG
                            # frames are decoded (the pixel camera models, on a GPU machine)
shuffle_buffer: 1000
seed: ${seed}
# Samples ending on every n-th frame (the perception cache holds every 2nd: conf/perception.yaml);
# the validation reads one per second, all of the split's routes, each epoch.
train_every_n_frames: ${world.pipeline.every_n_frames.train}
val_every_n_frames: ${world.pipeline.every_n_frames.val}
test_every_n_frames: ${world.pipeline.every_n_frames.test}   # the evaluation's
drop_feature_groups: []     # feature-group ablation: groups 1-6 of Table I read as zeros
masks_from: network         # network: the segmentation network's masks; labels: the oracle's
                            # (ground-truth label shares: conf/experiment/attention_oracle.yaml)
recovery_routes: true       # train on the recovery streams too (world.recovery); false: the
                            # recorded routes only (conf/experiment/attention_no_recovery.yaml)
