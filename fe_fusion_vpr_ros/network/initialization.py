"""Random starting weights that are the same bits on every CPU for a given seed.

The schemes are the usual ones: torchvision's ResNet scheme for the TSFE-Net and MSF-Net
convolutions (Kaiming fan-out for ReLU, BatchNorm at identity) and PyTorch's layer defaults
(bound 1/sqrt(fan_in) for weights and biases) for the NetVLAD assignment and DRW-Net. What
differs from ``torch.nn.init`` is how the numbers are drawn. ``torch.nn.init.kaiming_normal_``
and ``uniform_(a, b)`` give different bits on an AVX2 CPU and on one without it (a vectorised
normal sampler, a fused multiply-add in the scaling), so a network "seeded" with them differs
from machine to machine: its fingerprint, the maps built with it, and a checkpoint that stores
its untrained weights as a seed (:func:`~fe_fusion_vpr_ros.network.checkpoint.save_checkpoint`
``seeded_from``) would not carry over from a robot's ARM board to a workstation. Here every
draw is torch's mt19937 uniform in [0, 1) (exact on every CPU), scaled by one rounded multiply
and one rounded subtraction, so only IEEE arithmetic touches it. The convolutions are
therefore Kaiming-*uniform* with the variance of torchvision's Kaiming-normal (He et al.,
2015: the variance is what keeps activations in scale, not the shape of the distribution).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ['initialize_weights', 'portable_uniform_']


def portable_uniform_(tensor: torch.Tensor, bound: float) -> torch.Tensor:
    """Fill ``tensor`` in place with U(-bound, bound), the same bits on every CPU for one RNG state."""
    with torch.no_grad():
        return tensor.uniform_(0.0, 1.0).mul_(2.0 * bound).sub_(bound)


def _fans(weight: torch.Tensor) -> tuple[int, int]:
    receptive = math.prod(weight.shape[2:])
    return weight.shape[1] * receptive, weight.shape[0] * receptive


def initialize_weights(module: nn.Module, *, resnet: bool) -> None:
    """Draw every convolution, linear layer and BatchNorm in ``module`` (in module order).

    ``resnet`` True: convolutions Kaiming fan-out for ReLU (std sqrt(2 / fan_out)), biases
    zero, BatchNorm at identity (TSFE-Net, MSF-Net). False: PyTorch's layer defaults
    (weights and biases within 1/sqrt(fan_in)).
    """
    for layer in module.modules():
        if isinstance(layer, nn.Conv2d | nn.Linear):
            fan_in, fan_out = _fans(layer.weight)
            if resnet:
                portable_uniform_(layer.weight, math.sqrt(6.0 / fan_out))
                if layer.bias is not None:
                    nn.init.zeros_(layer.bias)
            else:
                portable_uniform_(layer.weight, 1.0 / math.sqrt(fan_in))
                if layer.bias is not None:
                    portable_uniform_(layer.bias, 1.0 / math.sqrt(fan_in))
        elif isinstance(layer, nn.BatchNorm2d):
            nn.init.ones_(layer.weight)
            nn.init.zeros_(layer.bias)
