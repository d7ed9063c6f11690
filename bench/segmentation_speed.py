"""Speed of the segmentation network on this CPU: inference frames/s and training images/s.

Inference is what a driving model pays per camera frame (``FrozenSegmentation.confidence_masks``:
forward + softmax, batch 16). Training is one optimiser step of the ``segmentation`` stage
(augmentation, forward, cross-entropy with void ignored, backward, AdamW), without Lightning's
loop around it. Each figure is the median over ``--repeats`` timed repeats after a warm-up;
weights are random (speed does not depend on them)::

    python bench/segmentation_speed.py                      # LR-ASPP, 160x90, 2 threads
    python bench/segmentation_speed.py --arch deeplabv3_mobilenet_v3_large --width 320 --height 180

On a machine shared with other busy processes, two OpenMP threads can be many times slower
than one: compare ``--threads 1`` before trusting a figure.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from semdrive.perception.segmentation import (
    ARCHS,
    DEFAULT_ARCH,
    FrozenSegmentation,
    SegmentationModule,
    SegmentationNet,
    augment_batch,
    set_batchnorm_momentum,
)
from semdrive.sensors.labels import NUM_CLASSES


def _median_rate(step: Callable[[], None], items: int, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return items / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--arch", default=DEFAULT_ARCH, choices=ARCHS)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=90)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=16, help="inference batch")
    parser.add_argument("--train-batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    frozen = FrozenSegmentation(SegmentationNet(args.arch, NUM_CLASSES)).to(device)
    frames = torch.rand(args.batch, 3, args.height, args.width, device=device)

    def infer() -> None:
        frozen.confidence_masks(frames)
        sync()

    inference = _median_rate(infer, args.batch, args.repeats)

    net = SegmentationNet(args.arch, NUM_CLASSES).to(device)
    set_batchnorm_momentum(net, 0.1)
    module = SegmentationModule(net)
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3)
    images = torch.rand(args.train_batch, 3, args.height, args.width, device=device)
    labels = torch.randint(0, NUM_CLASSES, (args.train_batch, args.height, args.width))
    labels = labels.to(device)

    def train_step() -> None:
        rgb, target = augment_batch(images, labels)
        loss = module.loss(net(rgb), target)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        sync()

    training = _median_rate(train_step, args.train_batch, args.repeats)
    params = sum(p.numel() for p in net.parameters())
    print(
        f"{args.arch} ({params / 1e6:.2f} M parameters) at {args.width}x{args.height}, "
        f"{args.threads} threads, {device}"
    )
    print(f"inference: {inference:7.1f} frames/s  (batch {args.batch}, forward + softmax)")
    print(f"training:  {training:7.1f} images/s  (batch {args.train_batch}, step incl. AdamW)")


if __name__ == "__main__":
    main()
