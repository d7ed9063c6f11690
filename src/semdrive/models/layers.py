"""Small building blocks shared by the submodules: fully connected stacks, input scaling,
and loading of local weight files."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

#: ImageNet channel statistics; torchvision's pretrained backbones expect inputs scaled so.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class MLP(nn.Sequential):
    """Fully connected stack: ``Linear + activation`` per hidden width, then an optional
    linear output layer without activation (a regression value or a logit).

    Every fully connected part of the paper (semantic map 30-30-30, attention 128-64-19,
    control heads 64-64-32 + output, discriminator 10-10-10 + logit) is one of these.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int | None = None,
        activation: Callable[[], nn.Module] = nn.ReLU,
    ) -> None:
        layers: list[nn.Module] = []
        width = in_dim
        for next_width in hidden:
            layers += [nn.Linear(width, next_width), activation()]
            width = next_width
        if out_dim is not None:
            layers.append(nn.Linear(width, out_dim))
            width = out_dim
        super().__init__(*layers)
        self.in_dim = in_dim
        self.out_dim = width


class ImageNetNormalise(nn.Module):
    """Scales RGB in [0, 1] by the ImageNet mean and std, as torchvision's ImageNet and
    Cityscapes checkpoints were trained; random-init backbones also train better on
    zero-centred input. Channels after the first three (segmentation masks) pass through.
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: Tensor) -> Tensor:
        rgb = (images[:, :3] - self.mean) / self.std
        return rgb if images.shape[1] == 3 else torch.cat([rgb, images[:, 3:]], dim=1)


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Read a state dict from a local file; nothing is ever downloaded.

    Accepts a bare state dict (torchvision's ``*.pth`` files) or a checkpoint that holds
    one under ``"state_dict"`` or ``"model"``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} not found (set weights_path: null)")
    state = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("state_dict", "model"):
        if isinstance(state, Mapping) and isinstance(state.get(key), Mapping):
            state = state[key]
    if not isinstance(state, Mapping):
        raise TypeError(f"{path} holds a {type(state).__name__}, not a state dict")
    return dict(state)


def load_backbone_weights(
    module: nn.Module,
    state: Mapping[str, Tensor],
    ignore: Sequence[str] = (),
    may_miss: Sequence[str] = (),
) -> None:
    """Load ``state`` into ``module``, tolerating only the differences that are expected.

    ``ignore``: key prefixes in the file that the module does not have (an ImageNet
    classifier, ``fc.``). ``may_miss``: key prefixes of the module that the file may lack
    (a projection layer that ImageNet checkpoints do not have but our own pre-trained
    encoder checkpoints do). Anything else that does not match is an error, so that a
    wrong file never loads silently half-way.
    """
    kept = {k: v for k, v in state.items() if not k.startswith(tuple(ignore))}
    result = module.load_state_dict(kept, strict=False)
    missing = [k for k in result.missing_keys if not k.startswith(tuple(may_miss))]
    if missing or result.unexpected_keys:
        raise KeyError(
            f"weights do not fit {type(module).__name__}: missing {missing[:5]}, "
            f"unexpected {result.unexpected_keys[:5]}"
        )
