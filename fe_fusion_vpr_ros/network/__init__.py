"""The FE-Fusion-VPR network: model, variants, checkpoints and inference.

``build_model(config)`` makes a network from a variant name in ``models/``, a YAML path or
a dict; ``initialize_encoders`` sets its ResNet convolutions from sample images
(data-dependent init, instead of random); ``initialize_netvlad`` fits its NetVLAD centroids
to its own features;
``save_checkpoint``/``load_checkpoint`` persist it with its input contract, optional
PCA-whitening and a fingerprint; ``DescriptorExtractor`` runs it (CUDA when available,
else an optimized CPU path) on single frames or batches.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.network.checkpoint import (
    LoadedCheckpoint,
    load_checkpoint,
    model_fingerprint,
    save_checkpoint,
)
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.config import (
    DEFAULT_MODEL,
    InputSize,
    ModelConfig,
    Normalization,
    load_model_config,
    model_variants,
)
from fe_fusion_vpr_ros.network.data_init import RANDOM_ENCODERS, EncoderInitReport, initialize_encoders
from fe_fusion_vpr_ros.network.errors import CheckpointError, ModelConfigError, NetworkError
from fe_fusion_vpr_ros.network.inference import OPTIMIZATIONS, DescriptorExtractor, select_device
from fe_fusion_vpr_ros.network.model import FEFusionNet, build_model
from fe_fusion_vpr_ros.network.pca import PCAWhitening, fit_pca_whitening

__all__ = [
    'DEFAULT_MODEL',
    'OPTIMIZATIONS',
    'RANDOM_ENCODERS',
    'CheckpointError',
    'DescriptorExtractor',
    'EncoderInitReport',
    'FEFusionNet',
    'InputSize',
    'LoadedCheckpoint',
    'ModelConfig',
    'ModelConfigError',
    'NetworkError',
    'Normalization',
    'PCAWhitening',
    'build_model',
    'fit_pca_whitening',
    'initialize_encoders',
    'initialize_netvlad',
    'load_checkpoint',
    'load_model_config',
    'model_fingerprint',
    'model_variants',
    'save_checkpoint',
    'select_device',
]
