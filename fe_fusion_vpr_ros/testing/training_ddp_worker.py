"""One rank of a data-parallel training run, started by test/test_training_distributed.py under torchrun.

Usage: ``torchrun --standalone --nproc_per_node N -m fe_fusion_vpr_ros.testing.training_ddp_worker
OUTPUT_DIR``. Prints one JSON line with the rank and where its run ended. The test runs the same
:data:`CONFIG` on :data:`SETS` in one process and compares.
"""

from __future__ import annotations

import json
import sys

import torch
import torch.distributed as dist

from fe_fusion_vpr_ros.network import build_model
from fe_fusion_vpr_ros.testing.training_inputs import RADII, TINY, corridor_sets
from fe_fusion_vpr_ros.training import TrainingConfig, train
from fe_fusion_vpr_ros.training.distributed import init_distributed

#: Shared with the single-process reference run of the test.
CONFIG = TrainingConfig(trainable='aggregation', optimizer='sgd', lr=1e-2, epochs=2, queries_per_step=4,
                        cache_refresh_queries=16, candidate_negatives=50, pca_dim=8, **RADII)
SETS = {'length_m': 300.0, 'query_passes': 2}


def main() -> None:
    torch.set_num_threads(1)
    context = init_distributed()
    result = train(build_model(TINY, seed=0), *corridor_sets(**SETS), CONFIG, sys.argv[1])
    print(json.dumps({'rank': context.rank, 'world_size': context.world_size, 'steps': result.steps,
                      'recall': result.recall, 'losses': [h['loss'] for h in result.history]}), flush=True)
    dist.destroy_process_group()


if __name__ == '__main__':
    main()
