"""The FE-Fusion-VPR network: model, variants, checkpoints and inference.

``build_model(config)`` makes a network from a variant name in ``models/``, a YAML path or
a dict; ``save_checkpoint``/``load_checkpoint`` persist it with its input contract and a
fingerprint; ``DescriptorExtractor`` runs it (CUDA when available, else an optimized CPU
path) on single frames or batches.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.network.config import (
    DEFAULT_MODEL,
    InputSize,
    ModelConfig,
    Normalization,
    load_model_config,
    model_variants,
)
from fe_fusion_vpr_ros.network.errors import CheckpointError, ModelConfigError, NetworkError
from fe_fusion_vpr_ros.network.model import FEFusionNet, build_model

__all__ = [
    'DEFAULT_MODEL',
    'CheckpointError',
    'FEFusionNet',
    'InputSize',
    'ModelConfig',
    'ModelConfigError',
    'NetworkError',
    'Normalization',
    'build_model',
    'load_model_config',
    'model_variants',
]
