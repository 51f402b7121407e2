"""Seeded starting weights: one network per seed on every CPU, with the usual variances."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import torch

from fe_fusion_vpr_ros.network import build_model

_DIGEST = """
import hashlib, sys
from fe_fusion_vpr_ros.network import build_model
digest = hashlib.sha256()
for name, tensor in sorted(build_model('single_scale_16', seed=3).state_dict().items()):
    digest.update(name.encode() + tensor.numpy().tobytes())
sys.stdout.write(digest.hexdigest())
"""


def _digest_under(capability: str | None) -> str:
    env = dict(os.environ)
    env.pop('ATEN_CPU_CAPABILITY', None)
    if capability is not None:
        env['ATEN_CPU_CAPABILITY'] = capability
    return subprocess.run([sys.executable, '-c', _DIGEST], env=env, check=True, capture_output=True,
                          text=True, timeout=300).stdout


def test_a_seed_gives_the_same_bits_with_and_without_vector_kernels() -> None:
    # torch's own kaiming_normal_ differs between its scalar ('default') and AVX2 kernels;
    # a robot's ARM board and a workstation must build the same network from one seed.
    assert _digest_under('default') == _digest_under(None)


def test_seeded_weights_have_kaiming_and_default_variances() -> None:
    model = build_model(seed=0)
    conv = model.tsfe.encoders['frame'].conv2_x[0].conv1.weight.detach()  # 3x3, 64 -> 64
    fan_out = conv.shape[0] * 9
    assert math.isclose(float(conv.std()), math.sqrt(2.0 / fan_out), rel_tol=0.03)
    linear = model.aggregation.avg_branch[0].weight.detach()  # 3 -> 12, PyTorch default U(+-1/sqrt(fan_in))
    assert float(linear.abs().max()) <= 1.0 / math.sqrt(linear.shape[1])
    centroids = model.netvlads['16'].centroids.detach()
    assert torch.allclose(centroids.norm(dim=1), torch.ones(centroids.shape[0]), atol=1e-6)
    assert bool((centroids >= 0).all())
    assert not torch.equal(build_model(seed=1).state_dict()['tsfe.encoders.frame.conv1.0.weight'],
                           model.state_dict()['tsfe.encoders.frame.conv1.0.weight'])
