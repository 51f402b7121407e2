"""MSF-Net: multi-scale features from the fused TSFE-Net output.

Backbone (the paper's equations): ``S1 = Attn(MaxPool(X))`` (128 channels, stride 8),
``S2 = Attn(conv4_x(S1))`` (256 channels, stride 16; ResNet34's 6 blocks, whose first one
takes S1's 128 channels and strides), ``S3 = conv5_x(S2)`` (512 channels, stride 32;
3 blocks). ResNet34's conv3_x is not used: the max pooling takes its place.

Fusion: lateral branches ``1x1 conv - x2 upsampling (coarser input only) - BN - ReLU``,
adjacent stages joined by concatenation, not FPN addition; every output has
``fusion_channels`` (256) channels:

- ``M1`` (8x8 at a 256x256 input) = lateral(S3 -> 256);
- ``M2`` (16x16) = cat(lateral(S2 -> 128), lateral_up(S3 -> 128));
- ``M3`` (32x32) = cat(lateral(S1 -> 128), lateral_up(S2 -> 128)).

Choices: the paper's figure fixes the stages, the concatenation and the 256-channel
outputs but not the split of channels between the two concatenated branches; an even
split keeps both stages equally represented. Upsampling is nearest-neighbour (as in FPN).
No attention block is added after the fusion (the paper writes Attn only on S1 and S2).
Scales are keyed by map side at a 256x256 input (8, 16, 32 = strides 32, 16, 8); for
another input of size H x W (multiples of 32) the maps are H/32 x W/32, H/16 x W/16 and
H/8 x W/8. Only the branches a configuration asks for are built and run: a
``single_scale_32`` model never computes conv5_x.
"""

from __future__ import annotations

import torch
from torch import nn

from fe_fusion_vpr_ros.network.attention import make_attention
from fe_fusion_vpr_ros.network.resnet_blocks import make_stage

__all__ = ['S2_CHANNELS', 'S3_CHANNELS', 'SCALE_STRIDES', 'LateralBranch', 'MSFNet']

S2_CHANNELS = 256
S3_CHANNELS = 512
#: Scale name (map side at 256x256) -> stride of that map relative to the input.
SCALE_STRIDES: dict[int, int] = {8: 32, 16: 16, 32: 8}


class LateralBranch(nn.Sequential):
    """1x1 convolution, optional x2 nearest upsampling, BatchNorm, ReLU."""

    def __init__(self, in_channels: int, out_channels: int, upsample: bool) -> None:
        layers: list[nn.Module] = [nn.Conv2d(in_channels, out_channels, kernel_size=1, bias=False)]
        if upsample:
            layers.append(nn.Upsample(scale_factor=2.0, mode='nearest'))
        layers += [nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)]
        super().__init__(*layers)


class MSFNet(nn.Module):
    """S1/S2/S3 stages and the lateral fusion into the requested M maps."""

    def __init__(self, in_channels: int, attention: bool, scales: tuple[int, ...],
                 fusion_channels: int) -> None:
        super().__init__()
        self.scales = tuple(scales)
        half = fusion_channels // 2
        self.pool = nn.MaxPool2d(kernel_size=2, stride=2)
        self.attn1 = make_attention(in_channels, attention)
        self.conv4_x = make_stage(in_channels, S2_CHANNELS, 'conv4_x', stride=2)
        self.attn2 = make_attention(S2_CHANNELS, attention)
        self.conv5_x = make_stage(S2_CHANNELS, S3_CHANNELS, 'conv5_x', stride=2) if self.needs_s3 else None
        self.m1 = LateralBranch(S3_CHANNELS, fusion_channels, upsample=False) if 8 in scales else None
        self.m2_same = LateralBranch(S2_CHANNELS, half, upsample=False) if 16 in scales else None
        self.m2_up = LateralBranch(S3_CHANNELS, half, upsample=True) if 16 in scales else None
        self.m3_same = LateralBranch(in_channels, half, upsample=False) if 32 in scales else None
        self.m3_up = LateralBranch(S2_CHANNELS, half, upsample=True) if 32 in scales else None

    @property
    def needs_s3(self) -> bool:
        """Whether any requested scale uses S3 (M1 and M2 do, M3 does not)."""
        return 8 in self.scales or 16 in self.scales

    def early_stages(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """S1 and S2 from the TSFE-Net output X: everything before conv5_x."""
        s1 = self.attn1(self.pool(x))
        return s1, self.attn2(self.conv4_x(s1))

    def early_modules(self) -> tuple[nn.Module, ...]:
        """The modules :meth:`early_stages` runs (with parameters; the pooling has none)."""
        return self.attn1, self.conv4_x, self.attn2

    def stages(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """S1, S2 and (when needed) S3 from the TSFE-Net output X."""
        s1, s2 = self.early_stages(x)
        return s1, s2, self.conv5_x(s2) if self.conv5_x is not None else None

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The fused maps, one per configured scale, in the order of ``scales``."""
        return self.fuse(*self.early_stages(x))

    def fuse(self, s1: torch.Tensor, s2: torch.Tensor) -> list[torch.Tensor]:
        """conv5_x (when needed) and the lateral fusion: the maps of ``scales`` from S1 and S2."""
        s3 = self.conv5_x(s2) if self.conv5_x is not None else None
        maps: dict[int, torch.Tensor] = {}
        if self.m1 is not None:
            maps[8] = self.m1(s3)
        if self.m2_same is not None and self.m2_up is not None:
            maps[16] = torch.cat([self.m2_same(s2), self.m2_up(s3)], dim=1)
        if self.m3_same is not None and self.m3_up is not None:
            maps[32] = torch.cat([self.m3_same(s1), self.m3_up(s2)], dim=1)
        return [maps[scale] for scale in self.scales]
