"""Training FE-Fusion-VPR (ROS-free): samples and their on-disk cache, mining, loss, trainer.

``Samples`` / ``ensure_sample_cache`` hold the network inputs with stamps, positions and
traverses; ``TripletMiner`` finds positives and hard negatives from positions (NetVLAD's weak
supervision); ``triplet_ranking_loss`` is the loss; ``train`` (the loop, in ``trainer``) runs
a resumable training with validation, checkpoints and PCA-whitening, set up by a
``TrainingConfig`` (``config``), saving and resuming through ``state`` and logging through
``report``; ``Augmentation`` (``augment``) adds perturbed copies of the training keyframes to
a sample cache as extra query traverses; ``init_from_resnet34`` starts the ResNet stages from torchvision ResNet34
weights; ``init_distributed`` joins a ``torchrun`` process group for data-parallel training.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.training.augment import Augmentation
from fe_fusion_vpr_ros.training.cache import (
    Samples,
    build_sample_cache,
    cache_key,
    ensure_sample_cache,
    open_sample_cache,
)
from fe_fusion_vpr_ros.training.config import TrainingConfig
from fe_fusion_vpr_ros.training.distributed import DistributedContext, init_distributed
from fe_fusion_vpr_ros.training.errors import NotTrainedWarning, TrainingError, TrainingStalledWarning
from fe_fusion_vpr_ros.training.loss import triplet_ranking_loss
from fe_fusion_vpr_ros.training.mining import MinedTriplets, Triplet, TripletMiner
from fe_fusion_vpr_ros.training.resnet_init import ResNetInitReport, init_from_resnet34, load_resnet34_state_dict
from fe_fusion_vpr_ros.training.trainer import StepReport, TrainingResult, train

__all__ = [
    'Augmentation',
    'DistributedContext',
    'MinedTriplets',
    'NotTrainedWarning',
    'ResNetInitReport',
    'Samples',
    'StepReport',
    'TrainingConfig',
    'TrainingError',
    'TrainingStalledWarning',
    'TrainingResult',
    'Triplet',
    'TripletMiner',
    'build_sample_cache',
    'cache_key',
    'ensure_sample_cache',
    'init_distributed',
    'init_from_resnet34',
    'load_resnet34_state_dict',
    'open_sample_cache',
    'train',
    'triplet_ranking_loss',
]
