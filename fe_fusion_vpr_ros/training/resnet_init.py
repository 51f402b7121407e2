"""Initialize the ResNet34 parts of FE-Fusion-VPR from a torchvision ``resnet34`` state dict.

torchvision is not a dependency: the file is a plain ``torch.save`` of
``torchvision.models.resnet34(...).state_dict()`` (such as the ImageNet weights
``resnet34-b627a593.pth``), read with ``weights_only=True``. The mapping:

* each TSFE-Net encoder: ``conv1`` + ``bn1`` -> ``conv1`` (conv and BatchNorm), ``layer1``
  -> ``conv2_x``;
* MSF-Net: ``layer3`` -> ``conv4_x`` and ``layer4`` -> ``conv5_x`` (when the model has it),
  ``downsample`` -> ``shortcut``; ``layer2`` (conv3_x) is not used by the network, the max
  pooling takes its place;
* the 3-channel ``conv1`` weights are collapsed over RGB: summed for the 1-channel frame
  encoder, which then answers a grayscale frame exactly as ResNet answers that frame
  replicated into RGB (the frame normalization, mean 0.449 / std 0.226, is ImageNet's
  averaged over RGB); for the 2-channel event encoder each of ON and OFF gets half the sum,
  so an event frame's total activity drives it as a gray frame of that level would.

Everything else (CBAM blocks, the encoders' output BatchNorm, MSF-Net's lateral branches,
NetVLAD, DRW-Net) keeps its initialization. With a single modality MSF-Net's ``conv4_x``
takes 64 channels instead of ResNet's 128, so its first block's ``conv1`` and shortcut
convolution cannot be copied; they are reported as skipped.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from fe_fusion_vpr_ros.network.checkpoint import read_torch_file
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.resnet_blocks import RESNET34_BLOCKS
from fe_fusion_vpr_ros.training.errors import TrainingError

__all__ = ['ResNetInitReport', 'init_from_resnet34', 'load_resnet34_state_dict']

_BN_ENTRIES = ('weight', 'bias', 'running_mean', 'running_var', 'num_batches_tracked')
_TORCHVISION_STAGES = {'conv2_x': 'layer1', 'conv3_x': 'layer2', 'conv4_x': 'layer3', 'conv5_x': 'layer4'}
_STAGE_WIDTHS = {'layer1': 64, 'layer2': 128, 'layer3': 256, 'layer4': 512}


@dataclass(frozen=True)
class ResNetInitReport:
    """Which model tensors were copied, which could not be, and which source tensors went unused."""

    loaded: tuple[str, ...]
    skipped: tuple[str, ...]  # 'model key: reason'
    unused: tuple[str, ...]  # torchvision keys the network has no place for (layer2, fc)


def load_resnet34_state_dict(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """Read a torchvision ResNet34 state dict file (a bare state dict or ``{'state_dict': ...}``)."""
    file = Path(path)
    payload = read_torch_file(file, what='torch state dict', error=TrainingError)
    if isinstance(payload, Mapping) and 'state_dict' in payload:
        payload = payload['state_dict']
    if not isinstance(payload, Mapping) or not all(isinstance(v, torch.Tensor) for v in payload.values()):
        msg = f'{file}: expected a mapping of names to tensors (a torchvision resnet34 state_dict)'
        raise TrainingError(msg)
    return dict(payload)


def init_from_resnet34(model: FEFusionNet,
                       source: Mapping[str, torch.Tensor] | str | os.PathLike[str]) -> ResNetInitReport:
    """Copy torchvision ResNet34 weights into ``model``'s ResNet stages (see the module docstring)."""
    weights = dict(source) if isinstance(source, Mapping) else load_resnet34_state_dict(source)
    _check_resnet34(weights)
    mapping: dict[str, str] = {}
    for name in model.tsfe.encoders:
        prefix = f'tsfe.encoders.{name}.'
        mapping[f'{prefix}conv1.0.weight'] = 'conv1.weight'
        mapping.update({f'{prefix}conv1.1.{entry}': f'bn1.{entry}' for entry in _BN_ENTRIES})
        mapping.update(_stage_mapping(f'{prefix}conv2_x', 'conv2_x'))
    mapping.update(_stage_mapping('msf.conv4_x', 'conv4_x'))
    if model.msf.conv5_x is not None:
        mapping.update(_stage_mapping('msf.conv5_x', 'conv5_x'))
    state = model.state_dict()
    loaded: list[str] = []
    skipped: list[str] = []
    with torch.no_grad():
        for key, source_key in mapping.items():
            if key not in state:
                continue  # e.g. an identity shortcut: torchvision has no downsample there either
            if source_key not in weights:
                skipped.append(f'{key}: {source_key} is not in the source')
                continue
            value = weights[source_key]
            if key.endswith('conv1.0.weight') and key.startswith('tsfe.'):
                value = _collapse_rgb(value, state[key].shape[1])
            if tuple(value.shape) != tuple(state[key].shape):
                skipped.append(f'{key}: {source_key} is {tuple(value.shape)}, the model needs '
                               f'{tuple(state[key].shape)}')
                continue
            state[key].copy_(value.to(state[key].dtype))
            loaded.append(key)
    used = set(mapping.values())
    unused = tuple(sorted(k for k in weights if k not in used))
    return ResNetInitReport(tuple(loaded), tuple(skipped), unused)


def _stage_mapping(model_prefix: str, stage: str) -> dict[str, str]:
    layer = _TORCHVISION_STAGES[stage]
    mapping: dict[str, str] = {}
    for block in range(RESNET34_BLOCKS[stage]):
        ours, theirs = f'{model_prefix}.{block}', f'{layer}.{block}'
        for conv, norm in (('conv1', 'bn1'), ('conv2', 'bn2')):
            mapping[f'{ours}.{conv}.weight'] = f'{theirs}.{conv}.weight'
            mapping.update({f'{ours}.{norm}.{entry}': f'{theirs}.{norm}.{entry}' for entry in _BN_ENTRIES})
        mapping[f'{ours}.shortcut.0.weight'] = f'{theirs}.downsample.0.weight'
        mapping.update({f'{ours}.shortcut.1.{entry}': f'{theirs}.downsample.1.{entry}' for entry in _BN_ENTRIES})
    return mapping


def _collapse_rgb(weight: torch.Tensor, channels: int) -> torch.Tensor:
    """(64, 3, 7, 7) RGB filters -> (64, channels, 7, 7): the RGB sum, split evenly over channels."""
    total = weight.sum(dim=1, keepdim=True)
    return (total / channels).repeat(1, channels, 1, 1)


def _check_resnet34(weights: Mapping[str, torch.Tensor]) -> None:
    """Refuse anything that is not shaped like torchvision's resnet34 (resnet18/50, other nets)."""
    expected: dict[str, tuple[int, ...]] = {'conv1.weight': (64, 3, 7, 7), 'bn1.running_var': (64,)}
    width_in = 64
    for stage, layer in _TORCHVISION_STAGES.items():
        width = _STAGE_WIDTHS[layer]
        for block in range(RESNET34_BLOCKS[stage]):
            expected[f'{layer}.{block}.conv1.weight'] = (width, width_in if block == 0 else width, 3, 3)
            expected[f'{layer}.{block}.conv2.weight'] = (width, width, 3, 3)
        width_in = width
    if f'{_TORCHVISION_STAGES["conv4_x"]}.{RESNET34_BLOCKS["conv4_x"]}.conv1.weight' in weights:
        msg = 'not a torchvision resnet34 state dict: layer3 has more than 6 blocks (a ResNet101/152?)'
        raise TrainingError(msg)
    missing = [k for k in expected if k not in weights]
    wrong = [f'{k} {tuple(weights[k].shape)} != {shape}' for k, shape in expected.items()
             if k in weights and tuple(weights[k].shape) != shape]
    if missing or wrong:
        hint = ' (bottleneck blocks: a ResNet50?)' if 'layer1.0.conv3.weight' in weights else ''
        msg = (f'not a torchvision resnet34 state dict{hint}: missing {missing[:4]}'
               f'{"..." if len(missing) > 4 else ""} ({len(missing)}), wrong shapes {wrong[:4]} ({len(wrong)})')
        raise TrainingError(msg)
