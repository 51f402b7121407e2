"""ResNet34 building blocks (He et al., CVPR 2016), written here because torchvision is
not a dependency of this package.

FE-Fusion-VPR reuses ResNet34's stages by name: ``conv2_x`` (3 basic blocks, 64 channels)
in each TSFE-Net stem, ``conv4_x`` (6 blocks, 256 channels) and ``conv5_x`` (3 blocks,
512 channels) in MSF-Net. A stage whose first block changes the width or the stride gets
the usual projection shortcut (1x1 convolution + BatchNorm). :class:`FEFusionNet` draws
their starting weights (:mod:`fe_fusion_vpr_ros.network.initialization`), since no
pretrained weights can be downloaded; the project trains its own.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ['RESNET34_BLOCKS', 'BasicBlock', 'make_stage']

#: Number of basic blocks per ResNet34 stage.
RESNET34_BLOCKS: dict[str, int] = {'conv2_x': 3, 'conv3_x': 4, 'conv4_x': 6, 'conv5_x': 3}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with BatchNorm and a residual connection."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


def make_stage(in_channels: int, out_channels: int, name: str, stride: int) -> nn.Sequential:
    """A ResNet34 stage ``name`` (e.g. ``'conv4_x'``) of basic blocks; the first one strides."""
    blocks = [BasicBlock(in_channels, out_channels, stride)]
    blocks += [BasicBlock(out_channels, out_channels) for _ in range(RESNET34_BLOCKS[name] - 1)]
    return nn.Sequential(*blocks)
