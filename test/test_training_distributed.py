"""Data-parallel training: two torchrun CPU processes (gloo) match one process on the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist

from fe_fusion_vpr_ros.network import build_model, load_checkpoint
from fe_fusion_vpr_ros.testing.training_ddp_worker import CONFIG, SETS
from fe_fusion_vpr_ros.testing.training_inputs import TINY, corridor_sets
from fe_fusion_vpr_ros.training import train
from fe_fusion_vpr_ros.training.distributed import DistributedContext

torch.set_num_threads(1)
WORKER = 'fe_fusion_vpr_ros.testing.training_ddp_worker'


def test_shards_cover_every_row_once() -> None:
    for count in (0, 1, 5, 16, 17):
        for world in (1, 2, 3):
            shards = [DistributedContext(rank, world).shard(count) for rank in range(world)]
            assert [i for s in shards for i in range(count)[s]] == list(range(count))
            assert max(s.stop - s.start for s in shards) - min(s.stop - s.start for s in shards) <= 1


@pytest.mark.slow
@pytest.mark.skipif(not dist.is_available() or not dist.is_gloo_available(), reason='no gloo backend')
def test_two_processes_reach_the_parameters_of_one(tmp_path: Path, repo_root: Path) -> None:
    env = {**os.environ, 'OMP_NUM_THREADS': '1'}
    # Run as a module from the repository root, so the ranks import this checkout as the test does.
    command = [sys.executable, '-m', 'torch.distributed.run', '--standalone', '--nproc_per_node', '2',
               '-m', WORKER, str(tmp_path / 'ddp')]
    finished = subprocess.run(command, env=env, cwd=repo_root, capture_output=True, text=True, timeout=600,
                              check=False)
    assert finished.returncode == 0, finished.stdout[-3000:] + finished.stderr[-3000:]
    ranks = sorted((json.loads(line) for line in finished.stdout.splitlines() if line.startswith('{')),
                   key=lambda r: r['rank'])
    assert [r['rank'] for r in ranks] == [0, 1] and ranks[0]['world_size'] == 2
    assert ranks[0] == {**ranks[1], 'rank': 0}, 'the ranks disagree on where the run ended'

    single = train(build_model(TINY, seed=0), *corridor_sets(**SETS), CONFIG, tmp_path / 'single')
    assert single.steps == ranks[0]['steps']
    np.testing.assert_allclose([h['loss'] for h in single.history[1:]], ranks[0]['losses'][1:], rtol=1e-4)
    # Only rank 0 wrote, and wrote the same files.
    assert sorted(p.name for p in (tmp_path / 'ddp').iterdir()) == sorted(p.name for p in single.output_dir.iterdir())
    ddp_state = torch.load(tmp_path / 'ddp' / 'state.pt', weights_only=True)['model']
    single_state = torch.load(single.output_dir / 'state.pt', weights_only=True)['model']
    for name, tensor in single_state.items():
        torch.testing.assert_close(ddp_state[name], tensor, atol=1e-5, rtol=1e-4, msg=name)
    assert load_checkpoint(tmp_path / 'ddp' / 'model.pt').metadata['steps'] == single.steps
