"""TSFE-Net: the two-stream feature extractor of FE-Fusion-VPR.

One encoder per modality (grayscale frame: 1 channel; event frame: 2 channels, ON and
OFF counts), each ``conv1(7x7, 64, /2) - Attn - MaxPool(/2) - conv2_x (3 ResNet34 basic
blocks) - Attn - BN - ReLU``, so each gives 64 channels at stride 4; the streams are
concatenated along channels (128 for both modalities).

Choices where the paper is terse:
- ``conv1`` is ResNet's conv1 unit: the convolution followed by BatchNorm and ReLU, as in
  every ResNet34; without them the raw input scale would reach the attention block.
- The max pooling is ResNet's (3x3, stride 2, padding 1).
- A single-modality ablation (``frame_only``, ``event_only``) keeps only that encoder,
  so MSF-Net sees 64 channels instead of 128; the forward signature stays
  ``(frame, events)`` so every variant takes the same inputs.
"""

from __future__ import annotations

import torch
from torch import nn

from fe_fusion_vpr_ros.network.attention import make_attention
from fe_fusion_vpr_ros.network.resnet_blocks import make_stage

__all__ = ['ENCODER_CHANNELS', 'ModalityEncoder', 'TSFENet']

#: Channels of each modality encoder's output.
ENCODER_CHANNELS = 64


class ModalityEncoder(nn.Module):
    """One TSFE-Net stream: a ResNet34 stem and conv2_x, with CBAM after each."""

    def __init__(self, in_channels: int, attention: bool) -> None:
        super().__init__()
        width = ENCODER_CHANNELS
        self.conv1 = nn.Sequential(
            nn.Conv2d(in_channels, width, kernel_size=7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.attn1 = make_attention(width, attention)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.conv2_x = make_stage(width, width, 'conv2_x', stride=1)
        self.attn2 = make_attention(width, attention)
        self.out_norm = nn.Sequential(nn.BatchNorm2d(width), nn.ReLU(inplace=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.attn1(self.conv1(x)))
        return self.out_norm(self.attn2(self.conv2_x(x)))


class TSFENet(nn.Module):
    """Encoders for the configured modalities, concatenated along channels."""

    def __init__(self, modality_channels: dict[str, int], attention: bool) -> None:
        super().__init__()
        self.encoders = nn.ModuleDict(
            {name: ModalityEncoder(channels, attention) for name, channels in modality_channels.items()})
        self.out_channels = ENCODER_CHANNELS * len(modality_channels)

    def forward(self, frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
        inputs = {'frame': frame, 'event': events}
        return torch.cat([encoder(inputs[name]) for name, encoder in self.encoders.items()], dim=1)
