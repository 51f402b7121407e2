"""FEFusionNet: TSFE-Net -> MSF-Net -> NetVLAD -> DRW-Net (or one NetVLAD over all scales).

The whole FE-Fusion-VPR descriptor network in one module, shaped entirely by a
:class:`ModelConfig`; the ablation variants are YAML files in ``models/`` (see
:func:`fe_fusion_vpr_ros.network.config.model_variants`) and :func:`build_model` is the one
way to make a network from any of them.

Input contract (every variant, so that callers never special-case one): ``frame`` is
(B, 1, H, W) float, ``events`` is (B, 2, H, W) float (ON, OFF), both already normalized as
the config's ``normalization`` block says, with H and W positive multiples of 32
(256 x 256 is the trained size). A variant without a modality ignores that input.
Output: (B, D) L2-normalized descriptors, D = ``config.descriptor_dim`` (32768 for every
variant at the paper's sizes: 128 clusters x 256 channels).

Aggregation: with ``drw`` each scale's map goes through its own NetVLAD (``netvlads['8']``,
``['16']``, ``['32']``) and DRW-Net re-weights the sub-descriptors (Eqs. 11-13 of the paper);
with ``concat`` (Eq. 10) the maps are flattened and concatenated along the spatial axis into
one set of local features (64 + 256 + 1024 locations at 256x256) that a single NetVLAD
aggregates, keyed by the joined scale names (``netvlads['8_16_32']``; ``['16']`` for a
single-scale variant). :attr:`FEFusionNet.netvlad_groups` says which scales each NetVLAD sees.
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
from fe_fusion_vpr_ros.network.initialization import initialize_weights
from fe_fusion_vpr_ros.network.msf import MSFNet
from fe_fusion_vpr_ros.network.netvlad import NetVLAD
from fe_fusion_vpr_ros.network.tsfe import TSFENet

__all__ = ['FEFusionNet', 'build_model', 'netvlad_groups']

_INPUT_MULTIPLE = 32


def netvlad_groups(config: ModelConfig) -> dict[str, tuple[int, ...]]:
    """NetVLAD key -> the scales whose local features that NetVLAD aggregates."""
    if config.aggregation == 'concat':
        return {'_'.join(str(scale) for scale in config.scales): config.scales}
    return {str(scale): (scale,) for scale in config.scales}


class FEFusionNet(nn.Module):
    """The FE-Fusion-VPR network for one :class:`ModelConfig`."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        modality_channels = {name: MODALITY_CHANNELS[name] for name in config.modalities}
        self.tsfe = TSFENet(modality_channels, config.attention)
        self.msf = MSFNet(self.tsfe.out_channels, config.attention, config.scales, config.fusion_channels)
        self.netvlad_groups = netvlad_groups(config)
        self.netvlads = nn.ModuleDict(
            {key: NetVLAD(config.netvlad_clusters, config.fusion_channels) for key in self.netvlad_groups})
        self.aggregation = AGGREGATIONS[config.aggregation](len(config.scales))
        # Drawn again in a fixed order with a sampler that gives the same bits on every CPU,
        # so that a seed names one network everywhere (see network/initialization.py).
        initialize_weights(self.tsfe, resnet=True)
        initialize_weights(self.msf, resnet=True)
        initialize_weights(self.aggregation, resnet=False)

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

    def early_stages(self, frame: torch.Tensor, events: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """MSF-Net's S1 and S2: what training with ``trainable: fusion`` computes once and caches."""
        return self.msf.early_stages(self.tsfe(frame, events))

    def describe_early_stages(self, s1: torch.Tensor, s2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Descriptors and scale weights from S1 and S2 (conv5_x, fusion, NetVLAD, DRW-Net)."""
        return self.aggregate(self.msf.fuse(s1, s2))

    def describe(self, frame: torch.Tensor, events: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Descriptors (B, D) and the per-scale aggregation weights (B, S)."""
        if not (torch.jit.is_tracing() or torch.jit.is_scripting()):
            self.check_inputs(frame, events)
        return self.aggregate(self.local_features(frame, events))

    def aggregate(self, maps: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """NetVLAD, then DRW-Net (or the single concat descriptor): descriptors and scale weights."""
        by_scale = dict(zip(self.config.scales, maps, strict=True))
        sub_descriptors = torch.stack(
            [self.netvlads[key](_joined([by_scale[scale] for scale in scales]))
             for key, scales in self.netvlad_groups.items()], dim=1)
        return self.aggregation(sub_descriptors)

    def forward(self, frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
        return self.describe(frame, events)[0]


def _joined(maps: list[torch.Tensor]) -> torch.Tensor:
    """One map as is; several as one (B, C, N, 1) map of all their locations (Eq. 10)."""
    if len(maps) == 1:
        return maps[0]
    return torch.cat([m.flatten(2) for m in maps], dim=2).unsqueeze(3)


def build_model(config: ModelConfig | Mapping[str, Any] | str | os.PathLike[str] | None = None,
                *, seed: int | None = None) -> FEFusionNet:
    """Build a randomly initialized network from a config, a dict, a YAML path or a name.

    ``None`` builds the default full network (``models/fe_fusion.yaml``). With ``seed`` the
    initialization is reproducible, the same weights on every CPU, and leaves the global
    RNG state untouched.
    """
    model_config = load_model_config(config)
    if seed is None:
        return FEFusionNet(model_config)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return FEFusionNet(model_config)
