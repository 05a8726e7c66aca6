"""ResNet-18 with GroupNorm and a 4-channel input (masked RGB + object mask), written out here.

torchvision is not a dependency, so the network is defined in this module with torchvision's
parameter names (``conv1``, ``bn1``, ``layer1.0.conv1`` ...), which lets an ImageNet state-dict file
in torchvision's format be loaded with ``load_imagenet_weights``.

GroupNorm (as the authors' code uses) replaces BatchNorm: a training batch of hand crops is small
and its statistics would differ at inference. What an ImageNet file can give:
- every convolution: exact (``conv1`` maps 3 -> 4 input channels: the RGB filters are kept and the
  mask channel's filter is the mean over RGB, or zeros with ``mask_channel="zeros"``);
- the BatchNorm affine ``weight`` / ``bias`` become the GroupNorm affine parameters (same shapes);
- the running mean / variance have no GroupNorm counterpart and are dropped;
- ``fc`` is not part of this backbone (it returns feature maps) and is dropped.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import Tensor, nn

logger = logging.getLogger(__name__)

GN_GROUPS = 32


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(GN_GROUPS, channels), channels)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = _norm(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = _norm(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), _norm(planes))

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet-18 trunk. ``forward`` returns the four stage outputs (strides 4, 8, 16, 32).

    Channels w, 2w, 4w, 8w (``out_channels``; w = ``width``, 64 for the standard ResNet-18, the only
    width ImageNet weights fit; smaller widths are for tests). Input (B, in_channels, H, W).
    """

    def __init__(self, in_channels: int = 4, width: int = 64) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.width = w = width
        self.out_channels = (w, 2 * w, 4 * w, 8 * w)
        self.conv1 = nn.Conv2d(in_channels, w, 7, 2, 3, bias=False)
        self.bn1 = _norm(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._layer(w, w, 1)
        self.layer2 = self._layer(w, 2 * w, 2)
        self.layer3 = self._layer(2 * w, 4 * w, 2)
        self.layer4 = self._layer(4 * w, 8 * w, 2)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # Zero-init the last norm of each residual branch (blocks start as identities).
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    @staticmethod
    def _layer(inplanes: int, planes: int, stride: int) -> nn.Sequential:
        return nn.Sequential(BasicBlock(inplanes, planes, stride), BasicBlock(planes, planes, 1))

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        c1 = self.layer1(x)
        c2 = self.layer2(c1)
        c3 = self.layer3(c2)
        c4 = self.layer4(c3)
        return [c1, c2, c3, c4]


def load_imagenet_weights(net: ResNet18, path: str | Path, *, mask_channel: str = "mean") -> dict[str, list[str]]:
    """Load a torchvision-format ResNet-18 state dict (``resnet18-*.pth``) into ``net``.

    Returns ``{"loaded": [...], "dropped": [...], "missing": [...]}`` (parameter names). Raises
    ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is not a ResNet-18
    state dict. ``mask_channel``: ``"mean"`` (the mean of the RGB filters) or ``"zeros"``.
    """
    if net.width != 64:
        raise ValueError(f"ImageNet ResNet-18 weights need backbone_width 64, the model has {net.width}")
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"ImageNet weights file {p} does not exist")
    state = torch.load(p, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or "conv1.weight" not in state:
        raise ValueError(f"{p}: not a torchvision ResNet-18 state dict (no conv1.weight)")
    own = net.state_dict()
    out: dict[str, Tensor] = {}
    dropped: list[str] = []
    for key, value in state.items():
        if not isinstance(value, Tensor):
            dropped.append(key)
            continue
        if key == "conv1.weight" and value.shape[1] == 3 and own[key].shape[1] == net.in_channels:
            extra_n = net.in_channels - 3
            if mask_channel == "zeros":
                extra = torch.zeros(value.shape[0], extra_n, *value.shape[2:], dtype=value.dtype)
            elif mask_channel == "mean":
                extra = value.mean(dim=1, keepdim=True).repeat(1, extra_n, 1, 1)
            else:
                raise ValueError(f"mask_channel must be 'mean' or 'zeros', got {mask_channel!r}")
            value = torch.cat([value, extra], dim=1)
        if key in own and own[key].shape == value.shape:
            out[key] = value.to(own[key].dtype)
        else:
            dropped.append(key)  # running stats, num_batches_tracked, fc.*
    if not any(k.startswith("layer4") for k in out):
        raise ValueError(f"{p}: no layer4 parameters matched; is it a ResNet-18 (not -34/-50)?")
    missing = sorted(set(own) - set(out))
    net.load_state_dict(out, strict=False)
    logger.info("ImageNet weights %s: %d tensors loaded, %d dropped, %d left at init", p, len(out), len(dropped), len(missing))
    return {"loaded": sorted(out), "dropped": sorted(dropped), "missing": missing}
