"""The LightningDataModule over WebDataset shards (and the same samples from raw files).

A batch is a dict (the contract of ``semdrive.models``): ``camera``
(B, K, 3, H, W) RGB; ``here`` and ``tomtom`` (B, K, 3, h, w) map renders (uint8
while loading, float in [0, 1] once the batch is on the training device:
converting tiny images one by one costs more than decoding them); ``features``
(B, K, F) the encoded semantic vector n_t; ``target`` (B, 3, 2) the human's
(steering, speed) at t+1, t+2, t+3 s normalised with the training split's
statistics; ``target_raw`` the same in degrees and km/h; ``meta`` a list of
per-sample dicts (route, frame, subsets, distances).

Training reads shards resampled with replacement, split across nodes and
workers (so DDP ranks and loader workers see different shards), through a
shuffle buffer, for a stated number of batches per epoch. A truncated or
corrupt shard is skipped with a counted warning instead of ending training.
"""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import webdataset as wds
from torch.utils.data import Dataset

from semdrive.contracts import ShardStats
from semdrive.dataset.index import SampleIndex, decode_image
from semdrive.perception.cache import ORACLE_ARRAY, PerceptionCache
from semdrive.recording.schema import is_recovery_route

log = logging.getLogger(__name__)


class SkipCounter:
    """A WebDataset error handler that warns, counts and carries on."""

    def __init__(self) -> None:
        self.skipped = 0

    def __call__(self, error: Exception) -> bool:
        self.skipped += 1
        log.warning("skipping unreadable shard data (%d so far): %r", self.skipped, error)
        return True


def _image(data: bytes, size: tuple[int, int] | None) -> torch.Tensor:
    return torch.from_numpy(decode_image(data, size)).permute(2, 0, 1)  # uint8 (3, H, W)


IMAGE_KEYS = ("camera", "here", "tomtom", "masks")  # uint8 while loading
CACHE_KEYS = {"camera_features": "features", "flow": "flow", "masks": "masks"}  # batch: cache
#: Where the "masks" batch key comes from: the segmentation network's confidence masks, or
#: the oracle's shares of the ground-truth label pixels (data.masks_from).
MASK_ARRAYS = {"network": "masks", "labels": ORACLE_ARRAY}


def images_to_float(batch: dict[str, Any]) -> dict[str, Any]:
    """uint8 image (and cached mask) tensors of a batch -> float32 in [0, 1] (once per
    batch, on its device)."""
    for key in IMAGE_KEYS:
        if key in batch and batch[key].dtype == torch.uint8:
            batch[key] = batch[key].float().div_(255.0)
    return batch


class SampleDecoder:
    """Turns a sample's raw fields (from a shard or from raw files) into tensors."""

    def __init__(
        self,
        normalisation: Mapping[str, Mapping[str, float]],
        history: int,
        camera_size: tuple[int, int] | None = None,
        render_size: tuple[int, int] | None = None,
        renders: tuple[str, ...] = ("here", "tomtom"),
        camera: bool = True,
        dropped_feature_columns: tuple[int, ...] = (),
        cache: PerceptionCache | None = None,
        cached: tuple[str, ...] = (),
        stride: int = 1,
        masks_from: str = "network",
    ) -> None:
        self.history = history
        if masks_from not in MASK_ARRAYS:
            raise ValueError(f"masks_from must be one of {sorted(MASK_ARRAYS)}, not {masks_from!r}")
        self.cache_arrays = {**CACHE_KEYS, "masks": MASK_ARRAYS[masks_from]}
        self.camera = camera
        unknown = sorted(set(cached) - set(CACHE_KEYS))
        if unknown:
            raise ValueError(f"no cached inputs {unknown}; the cache has {sorted(CACHE_KEYS)}")
        if cached and cache is None:
            raise ValueError(f"the inputs {list(cached)} need a perception cache")
        self.cache = cache
        self.cached = tuple(cached)
        self.stride = stride
        self.dropped_feature_columns = list(dropped_feature_columns)
        self.camera_size = tuple(camera_size) if camera_size else None
        self.render_size = tuple(render_size) if render_size else None
        self.renders = renders
        steer, speed = normalisation["steering_deg"], normalisation["speed_kmh"]
        self.mean = torch.tensor([steer["mean"], speed["mean"]])
        self.std = torch.tensor([steer["std"], speed["std"]])

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        k_range = range(self.history)
        out: dict[str, Any] = {}
        if self.camera:
            out["camera"] = torch.stack(
                [_image(sample[f"cam.{k}.jpg"], self.camera_size) for k in k_range]
            )
        for render in self.renders:
            if f"{render}.0.png" in sample:
                out[render] = torch.stack(
                    [_image(sample[f"{render}.{k}.png"], self.render_size) for k in k_range]
                )
        meta = sample["meta.json"]
        meta = json.loads(meta.decode() if isinstance(meta, bytes) else meta)
        if self.cached:
            out.update(self.from_cache(meta))
        out["features"] = torch.from_numpy(np.load(io.BytesIO(sample["feat.npy"])))
        if self.dropped_feature_columns:  # feature-group ablation: the group carries nothing
            out["features"][:, self.dropped_feature_columns] = 0.0
        out.update(self.targets(torch.from_numpy(np.load(io.BytesIO(sample["target.npy"]))), meta))
        out["meta"] = meta
        return out

    def targets(self, target: torch.Tensor, meta: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """What a model learns to output: the drivelet (t+1..t+3 s) raw and normalised, and
        the human's command at t (``meta["current"]``), normalised."""
        now = torch.tensor(meta["current"], dtype=target.dtype)
        return {
            "target_raw": target,
            "target": (target - self.mean) / self.std,
            "command": (now - self.mean) / self.std,
        }

    def history_frames(self, meta: Mapping[str, Any]) -> list[int]:
        """Frame numbers of the sample's K history steps, oldest first."""
        last = int(meta["frame"])
        return [last - (self.history - 1 - k) * self.stride for k in range(self.history)]

    def from_cache(self, meta: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The cached arrays of the sample's K history frames (frame t last)."""
        frames = self.history_frames(meta)
        names = [self.cache_arrays[key] for key in self.cached]
        arrays = self.cache.read(str(meta["route"]), int(meta["chapter"]), frames, names)
        out = {}
        for key, name in zip(self.cached, names, strict=True):
            tensor = torch.from_numpy(arrays[name])
            out[key] = tensor if tensor.dtype == torch.uint8 else tensor.float()
        return out


class FrameStep:
    """Keeps samples whose frame number (the key's last field) is a multiple of ``n``."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __call__(self, sample: Mapping[str, Any]) -> bool:
        return int(str(sample["__key__"]).rsplit("-", 1)[1]) % self.n == 0


def recorded_route(sample: Mapping[str, Any]) -> bool:
    """Whether a shard sample (key ``route-chapter-frame``) comes from a recorded route, not
    from a recovery stream (semdrive.world.recovery)."""
    return not is_recovery_route(str(sample["__key__"]).rsplit("-", 2)[0])


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    tensors = [k for k in samples[0] if k != "meta" and not k.startswith("__")]
    batch = {k: torch.stack([s[k] for s in samples]) for k in tensors}
    batch["meta"] = [s["meta"] for s in samples]
    return batch


class RawSamples(Dataset):
    """The same samples read straight from the Drive360 layout (JPEG folders + CSV)."""

    def __init__(self, assembler: Any, positions: np.ndarray, decoder: SampleDecoder) -> None:
        self.assembler = assembler
        self.positions = positions
        self.decoder = decoder

    def __len__(self) -> int:
        return len(self.positions)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.decoder(self.assembler.assemble(int(self.positions[i])))


class IndexedSamples(Dataset):
    """The samples of one split of the sample index (``semdrive samples``), decoded like a
    shard's: the same keys, except that a render holds step t only (K axis of length 1,
    the step the visual map reads)."""

    def __init__(
        self,
        index: SampleIndex,
        decoder: SampleDecoder,
        every_n_frames: int,
        recovery_routes: bool = True,
    ) -> None:
        self.index = index
        self.decoder = decoder
        frames = np.array([m["frame"] for m in index.meta], dtype=np.int64)
        keep = frames % every_n_frames == 0
        if not recovery_routes:
            keep &= ~np.array([is_recovery_route(m["route"]) for m in index.meta], dtype=bool)
        rows = np.flatnonzero(keep)
        if decoder.cached:  # a frame the cache lacks (unreadable image): skip, counted
            cached = [decoder.cache.has(index.meta[r], decoder.history_frames(index.meta[r]))
                      for r in rows]  # fmt: skip
            self.skipped = int(len(rows) - sum(cached))
            if self.skipped:
                log.warning(
                    "%s: %d samples skipped, frames missing from the perception cache",
                    index.split,
                    self.skipped,
                )
            rows = rows[np.asarray(cached, dtype=bool)]
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        row = int(self.rows[i])
        decoder, meta = self.decoder, self.index.meta[row]
        out: dict[str, Any] = {}
        for render in decoder.renders:
            out[render] = torch.from_numpy(np.array(self.index.render(render)[row : row + 1]))
        if decoder.cached:
            out.update(decoder.from_cache(meta))
        features = torch.from_numpy(np.array(self.index.features[row]))
        if decoder.dropped_feature_columns:
            features[:, decoder.dropped_feature_columns] = 0.0
        out["features"] = features
        out.update(decoder.targets(torch.from_numpy(np.array(self.index.target[row])), meta))
        out["meta"] = meta
        return out


class ShardDataModule(L.LightningDataModule):
    """Train/val/test loaders over a ``shards`` stage output folder."""

    def __init__(
        self,
        shards_dir: str,
        batch_size: int = 8,
        num_workers: int = 0,
        shuffle_buffer: int = 1000,
        train_batches_per_epoch: int | None = None,
        camera_size: tuple[int, int] | None = None,
        render_size: tuple[int, int] | None = None,
        renders: tuple[str, ...] = ("here", "tomtom"),
        camera: bool = True,
        seed: int = 0,
        test_every_n_frames: int = 1,
        train_every_n_frames: int = 1,
        val_every_n_frames: int = 1,
        drop_feature_groups: tuple[int, ...] = (),
        perception_dir: str | Path | None = None,
        cached: tuple[str, ...] = (),
        samples_dir: str | Path | None = None,
        recovery_routes: bool = True,
        masks_from: str = "network",
    ) -> None:
        super().__init__()
        self.recovery_routes = recovery_routes
        self.masks_from = masks_from
        self.samples_dir = Path(samples_dir) if samples_dir is not None else None
        self.shards_dir = Path(shards_dir)
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.shuffle_buffer = shuffle_buffer
        self.train_batches_per_epoch = train_batches_per_epoch
        self.seed = seed
        steps = {"train": train_every_n_frames, "val": val_every_n_frames,
                 "test": test_every_n_frames}  # fmt: skip
        for split, n in steps.items():
            if n < 1:
                raise ValueError(f"{split}_every_n_frames must be >= 1, not {n}")
        self.every_n_frames = steps
        self.test_every_n_frames = test_every_n_frames
        self.stats = ShardStats.read(self.shards_dir)
        self.normalisation = self.stats.normalisation
        self.history = self.stats.history
        self.feature_dim = self.stats.feature_dim
        groups = list(self.stats.feature_groups)
        drop_feature_groups = tuple(int(g) for g in drop_feature_groups)
        unknown = sorted(set(drop_feature_groups) - set(groups))
        if unknown:
            raise ValueError(f"no feature groups {unknown}; the shards have {sorted(set(groups))}")
        self.dropped = tuple(i for i, g in enumerate(groups) if g in set(drop_feature_groups))
        # (width, height); tuples also where the config gives lists
        self.camera_size = tuple(camera_size) if camera_size is not None else None
        self.render_size = tuple(render_size) if render_size is not None else None
        self.perception_dir = Path(perception_dir) if perception_dir is not None else None
        self.perception: PerceptionCache | None = None
        self._set_decoder(tuple(renders), camera, tuple(cached))
        self.skips = SkipCounter()

    def _set_decoder(self, renders: tuple[str, ...], camera: bool, cached: tuple[str, ...]) -> None:
        if cached and self.perception is None:
            if self.perception_dir is None:
                raise ValueError(f"the inputs {list(cached)} need a perception_dir")
            self.perception = PerceptionCache(self.perception_dir)
            step, stride = self.perception.frame_step, self.stats.stride
            bad = {s: n for s, n in self.every_n_frames.items() if n % step}
            if stride % step or bad:
                raise ValueError(
                    f"the perception cache holds the frames numbered a multiple of {step}: "
                    f"the shards' history "
                    f"stride ({stride}) and data.<split>_every_n_frames ({bad or 'ok'}) must be "
                    "multiples of it"
                )
        self.decoder = SampleDecoder(
            self.normalisation, self.history, self.camera_size, self.render_size, renders,
            camera, self.dropped, self.perception, cached,
            self.stats.stride, self.masks_from,
        )  # fmt: skip

    def select_inputs(self, inputs: Sequence[str]) -> None:
        """Decode only the batch keys a model reads (``DrivingModel.inputs``); the semantic
        map vector and the targets always."""
        inputs = set(inputs)
        renders = tuple(r for r in ("here", "tomtom") if r in inputs)
        cached = tuple(k for k in CACHE_KEYS if k in inputs)
        self._set_decoder(renders, "camera" in inputs, cached)

    def _urls(self, split: str) -> list[str]:
        return [str(self.shards_dir / split / name) for name in self.stats.shards[split]]

    def uses_index(self, split: str, every_n_frames: int) -> bool:
        """Whether ``split`` is read from the sample index (fast) rather than the shards: the
        index exists, has the frame step and render size, and the model reads no pixels."""
        size = self.render_size[0] if self.render_size and self.decoder.renders else None
        return not self.decoder.camera and SampleIndex.usable(
            self.samples_dir, split, every_n_frames, size, self.decoder.renders
        )

    def _loader(self, split: str, train: bool, epoch: int = 0, every_n_frames: int = 1) -> Iterator:
        if self.uses_index(split, every_n_frames):
            return self._index_loader(split, train, epoch, every_n_frames)
        urls = self._urls(split)
        if not urls:
            raise ValueError(f"no {split} shards in {self.shards_dir}")
        if train:
            # Resampled shards: every rank and worker draws its own seeded shard stream
            # (the worker seed mixes in rank and worker id), so DDP needs no even split.
            seed = self._epoch_seed(epoch)
            stages = [
                wds.ResampledShards(urls, seed=seed, deterministic=True),
                wds.tarfile_to_samples(handler=self.skips),
            ]
            if every_n_frames > 1:
                stages.append(wds.select(FrameStep(every_n_frames)))
            if not self.recovery_routes:
                stages.append(wds.select(recorded_route))
            stages.append(wds.shuffle(self.shuffle_buffer, seed=seed))
        else:  # every sample exactly once: shards split across ranks, then workers
            stages = [
                wds.SimpleShardList(urls),
                wds.split_by_node,
                wds.split_by_worker,
                wds.tarfile_to_samples(handler=self.skips),
            ]
            if every_n_frames > 1:  # chosen by key, before any image is decoded
                stages.append(wds.select(FrameStep(every_n_frames)))
        pipeline = wds.DataPipeline(
            *stages,
            wds.map(self.decoder, handler=self.skips),
            wds.batched(self.batch_size, collation_fn=collate, partial=not train),
        )
        loader = wds.WebLoader(pipeline, batch_size=None, num_workers=self.num_workers)
        if train:
            samples = self.stats.samples["train"] // every_n_frames
            loader = loader.with_epoch(self._train_batches(samples))
        return loader

    def _train_batches(self, samples: int) -> int:
        """Training batches per epoch (per rank): the size's, else one pass over ``samples``."""
        world = self.trainer.world_size if self.trainer is not None else 1
        return self.train_batches_per_epoch or max(1, samples // (self.batch_size * world))

    def _epoch_seed(self, epoch: int) -> int:
        """Each epoch draws new samples; a run resumed at epoch e draws what an uninterrupted
        run draws there."""
        return self.seed * 1_000_003 + epoch

    def _index_loader(
        self, split: str, train: bool, epoch: int, every_n_frames: int
    ) -> torch.utils.data.DataLoader:
        dataset = IndexedSamples(
            SampleIndex(self.samples_dir, split), self.decoder, every_n_frames,
            recovery_routes=self.recovery_routes or not train,
        )  # fmt: skip
        if not len(dataset):
            raise ValueError(f"no {split} samples in the sample index {self.samples_dir}")
        sampler = None
        if train:  # drawn with replacement, seeded per epoch like the shard stream
            per_epoch = self._train_batches(len(dataset))
            generator = torch.Generator().manual_seed(self._epoch_seed(epoch))
            sampler = torch.utils.data.RandomSampler(
                dataset, replacement=True, num_samples=per_epoch * self.batch_size,
                generator=generator,
            )  # fmt: skip
        return torch.utils.data.DataLoader(
            dataset, batch_size=self.batch_size, sampler=sampler, collate_fn=collate,
            num_workers=self.num_workers, drop_last=train,
            persistent_workers=False,
        )  # fmt: skip

    def on_after_batch_transfer(self, batch: dict[str, Any], dataloader_idx: int) -> dict:
        return images_to_float(batch)

    def train_dataloader(self) -> Iterator:
        """Built anew every epoch (``reload_dataloaders_every_n_epochs=1``) for its seed."""
        epoch = self.trainer.current_epoch if self.trainer is not None else 0
        every = self.every_n_frames["train"]
        return self._loader("train", train=True, epoch=epoch, every_n_frames=every)

    def val_dataloader(self) -> Iterator:
        """Every ``val_every_n_frames``-th frame of the validation split."""
        return self._loader("val", train=False, every_n_frames=self.every_n_frames["val"])

    def test_dataloader(self) -> Iterator:
        """Every ``test_every_n_frames``-th frame of the test split (1: all of them)."""
        return self._loader("test", train=False, every_n_frames=self.test_every_n_frames)

    def predict_dataloader(self) -> Iterator:
        """What ``Trainer.predict`` scores: the test split, as :meth:`test_dataloader`."""
        return self.test_dataloader()

    def split_dataloader(self, split: str, every_n_frames: int = 1) -> Iterator:
        """Every ``every_n_frames``-th sample of ``split`` exactly once, in shard order (no
        resampling or shuffling): for models fitted outside Lightning, such as the
        non-neural baseline."""
        return self._loader(split, train=False, every_n_frames=every_n_frames)
