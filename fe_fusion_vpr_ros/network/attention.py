"""CBAM attention (Woo et al., ECCV 2018), used wherever FE-Fusion-VPR writes "Attn".

Channel attention first (a shared two-layer MLP over the average- and max-pooled channel
vectors, reduction 16, sigmoid), then spatial attention (a 7x7 convolution over the
per-pixel channel mean and max, sigmoid). Both rescale the input multiplicatively, so the
block keeps shape and can be switched off (the ``no_attention`` ablation) by an identity.

Choice: the spatial branch is a plain 7x7 convolution without the BatchNorm of the
reference CBAM code; the paper does not say, and a normalization on a one-channel map
adds nothing that the sigmoid needs.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ['CBAM', 'ChannelAttention', 'SpatialAttention', 'make_attention']


class ChannelAttention(nn.Module):
    """Reweight channels from their global average and max responses."""

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(channels // reduction, 1)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, kernel_size=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, kernel_size=1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        avg = self.mlp(x.mean(dim=(2, 3), keepdim=True))
        peak = self.mlp(x.amax(dim=(2, 3), keepdim=True))
        return x * torch.sigmoid(avg + peak)


class SpatialAttention(nn.Module):
    """Reweight pixels from the channel-wise mean and max at each location."""

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size=kernel_size, padding=kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return x * torch.sigmoid(self.conv(pooled))


class CBAM(nn.Module):
    """Convolutional Block Attention Module: channel attention, then spatial attention."""

    def __init__(self, channels: int, reduction: int = 16, kernel_size: int = 7) -> None:
        super().__init__()
        self.channel = ChannelAttention(channels, reduction)
        self.spatial = SpatialAttention(kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.spatial(self.channel(x))


def make_attention(channels: int, enabled: bool) -> nn.Module:
    """A CBAM block over ``channels`` when ``enabled``, else an identity (ablation)."""
    return CBAM(channels) if enabled else nn.Identity()
