"""FEFusionNet: TSFE-Net -> MSF-Net -> one NetVLAD per scale -> DRW-Net (or concatenation).

The whole FE-Fusion-VPR descriptor network in one module, shaped entirely by a
:class:`ModelConfig`; the ablation variants are YAML files in ``models/`` (see
:func:`fe_fusion_vpr_ros.network.config.model_variants`) and :func:`build_model` is the one
way to make a network from any of them.

Input contract (every variant, so that callers never special-case one): ``frame`` is
(B, 1, H, W) float, ``events`` is (B, 2, H, W) float (ON, OFF), both already normalized as
the config's ``normalization`` block says, with H and W positive multiples of 32
(256 x 256 is the trained size). A variant without a modality ignores that input.
Output: (B, D) L2-normalized descriptors, D = ``config.descriptor_dim`` (32768 for the full
network: 128 clusters x 256 channels).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from fe_fusion_vpr_ros.network.config import MODALITY_CHANNELS, ModelConfig, load_model_config
from fe_fusion_vpr_ros.network.drw import AGGREGATIONS
from fe_fusion_vpr_ros.network.errors import NetworkError
from fe_fusion_vpr_ros.network.msf import MSFNet
from fe_fusion_vpr_ros.network.netvlad import NetVLAD
from fe_fusion_vpr_ros.network.resnet_blocks import init_resnet_weights
from fe_fusion_vpr_ros.network.tsfe import TSFENet

__all__ = ['FEFusionNet', 'build_model']

_INPUT_MULTIPLE = 32


class FEFusionNet(nn.Module):
    """The FE-Fusion-VPR network for one :class:`ModelConfig`."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        modality_channels = {name: MODALITY_CHANNELS[name] for name in config.modalities}
        self.tsfe = TSFENet(modality_channels, config.attention)
        self.msf = MSFNet(self.tsfe.out_channels, config.attention, config.scales, config.fusion_channels)
        init_resnet_weights(self.tsfe)
        init_resnet_weights(self.msf)
        self.netvlads = nn.ModuleDict(
            {str(scale): NetVLAD(config.netvlad_clusters, config.fusion_channels) for scale in config.scales})
        self.aggregation = AGGREGATIONS[config.aggregation](len(config.scales))

    @property
    def descriptor_dim(self) -> int:
        """Length of the descriptor :meth:`forward` returns."""
        return self.config.descriptor_dim

    def check_inputs(self, frame: torch.Tensor, events: torch.Tensor) -> None:
        """Raise :class:`NetworkError` unless the inputs follow the input contract."""
        if frame.ndim != 4 or events.ndim != 4 or frame.shape[1] != 1 or events.shape[1] != 2:
            msg = (f'network input: expected frame (B, 1, H, W) and events (B, 2, H, W), '
                   f'got {tuple(frame.shape)} and {tuple(events.shape)}')
            raise NetworkError(msg)
        height, width = frame.shape[2:]
        if events.shape[0] != frame.shape[0] or events.shape[2:] != frame.shape[2:]:
            msg = f'network input: frame {tuple(frame.shape)} and events {tuple(events.shape)} differ in B, H or W'
            raise NetworkError(msg)
        if height % _INPUT_MULTIPLE or width % _INPUT_MULTIPLE or height == 0 or width == 0:
            msg = f'network input: H and W must be positive multiples of {_INPUT_MULTIPLE}, got {height}x{width}'
            raise NetworkError(msg)
        if not frame.is_floating_point() or not events.is_floating_point():
            msg = f'network input: expected float tensors, got {frame.dtype} and {events.dtype}'
            raise NetworkError(msg)

    def fused_features(self, frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
        """TSFE-Net output X: (B, 64 per modality, H/4, W/4)."""
        return self.tsfe(frame, events)

    def local_features(self, frame: torch.Tensor, events: torch.Tensor) -> list[torch.Tensor]:
        """The MSF-Net maps M (B, fusion_channels, h, w), one per scale in ``config.scales``."""
        return self.msf(self.tsfe(frame, events))

    def describe(self, frame: torch.Tensor, events: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Descriptors (B, D) and the per-scale aggregation weights (B, S)."""
        if not (torch.jit.is_tracing() or torch.jit.is_scripting()):
            self.check_inputs(frame, events)
        return self.aggregate(self.local_features(frame, events))

    def aggregate(self, maps: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """NetVLAD per scale, then DRW-Net (or concatenation): descriptors and scale weights."""
        sub_descriptors = torch.stack(
            [self.netvlads[str(scale)](m) for scale, m in zip(self.config.scales, maps, strict=True)], dim=1)
        return self.aggregation(sub_descriptors)

    def forward(self, frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
        return self.describe(frame, events)[0]


def build_model(config: ModelConfig | Mapping[str, Any] | str | os.PathLike[str] | None = None,
                *, seed: int | None = None) -> FEFusionNet:
    """Build a randomly initialized network from a config, a dict, a YAML path or a name.

    ``None`` builds the default full network (``models/fe_fusion.yaml``). With ``seed`` the
    initialization is reproducible and leaves the global RNG state untouched.
    """
    model_config = load_model_config(config)
    if seed is None:
        return FEFusionNet(model_config)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return FEFusionNet(model_config)
