"""Approximate indexes against exact search on real descriptors of the FE-Fusion network.

The descriptors come from the whole path a user runs: two simulated traverses written as
bags, streamed into place samples, preprocessed and described by the network (NetVLAD
fitted to its own features; a reduced 128x128 input keeps the test fast). The approximate
maps must return nearly the same top-10 as the exact one.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.database import IndexSpec, Place, PlaceDatabase
from fe_fusion_vpr_ros.network import (
    DEFAULT_MODEL,
    DescriptorExtractor,
    build_model,
    initialize_netvlad,
    load_model_config,
)
from fe_fusion_vpr_ros.pipeline import PipelineConfig, network_inputs
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingOptions, describe_recording, open_recording, replay_bag
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives

pytestmark = pytest.mark.slow  # the descriptors come from two simulated drives and the full network


@pytest.fixture(scope='module')
def real_descriptors(simulated_drive: SimulatedDrives) -> tuple[np.ndarray, np.ndarray, str]:
    bags = [simulated_drive(11, condition, seed, route_length=60.0, duration_s=8.0).bag
            for condition, seed in (('daytime', 1), ('sunset', 2))]
    model_config = load_model_config(DEFAULT_MODEL).to_dict()
    model_config['input'] = {'height': 128, 'width': 128}
    model = build_model(model_config, seed=0)
    probe = DescriptorExtractor(model, optimization='eager')
    options = RecordingOptions(position_topic='/ground_truth/pose')
    topics, ingestion = open_recording(bags[0], options, PipelineConfig.distance_keyframes(0.5), GeoReference())
    samples = itertools.islice(replay_bag(bags[0], ingestion, topics, reference=GeoReference()), 24)
    initialize_netvlad(model, [(torch.as_tensor(f)[None], torch.as_tensor(e)[None])
                               for _, f, e in network_inputs(samples, probe.config)], per_image=40)
    extractor = DescriptorExtractor(model, optimization='fp32_frozen')
    every_image = PipelineConfig(keyframe_interval_s=1e-9)
    map_places, query_places = (describe_recording(bag, extractor, every_image, options, GeoReference(),
                                                   batch_size=16).described for bag in bags)
    fingerprint = 'ab' * 32
    return map_places.descriptors, query_places.descriptors, fingerprint


def _top10(database: PlaceDatabase, queries: np.ndarray) -> list[set[int]]:
    return [set(result.ids.tolist()) for result in database.search(queries, k=10)]


# PCA fitted on a map of only ~200 places reorders near-identical neighbours along the
# route (10-recall drops) while the nearest place stays in the top 10.
@pytest.mark.parametrize(('spec', 'minimum_nearest_found', 'minimum_overlap'), [
    (IndexSpec('hnsw'), 0.95, 0.9),
    (IndexSpec('hnsw', {'pca_dim': 128}), 0.95, 0.6),
], ids=['hnsw', 'hnsw-pca128'])
def test_approximate_top10_matches_exact_on_network_descriptors(
        real_descriptors: tuple[np.ndarray, np.ndarray, str], spec: IndexSpec, minimum_nearest_found: float,
        minimum_overlap: float, tmp_path: Path) -> None:
    map_descriptors, queries, fingerprint = real_descriptors
    assert len(map_descriptors) > 150 and map_descriptors.shape[1] == 32768
    exact = PlaceDatabase.create(map_descriptors.shape[1], fingerprint)
    approximate = PlaceDatabase.create(map_descriptors.shape[1], fingerprint, spec,
                                       training_descriptors=map_descriptors)
    places = [Place(stamp_ns=i) for i in range(len(map_descriptors))]
    exact.add(map_descriptors, places)
    approximate.add(map_descriptors, places)
    approximate.save(tmp_path / 'map')
    reloaded = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=fingerprint,
                                  dimension=map_descriptors.shape[1])
    truth = _top10(exact, queries)
    nearest = [result.ids[0] for result in exact.search(queries, k=1)]
    found = _top10(reloaded, queries)
    overlap = np.mean([len(a & t) / len(t) for a, t in zip(found, truth, strict=True)])
    # FAISS's 1-recall@10: the exact nearest place is among the approximate top 10.
    nearest_found = np.mean([n in a for n, a in zip(nearest, found, strict=True)])
    print(f'{spec.factory_string}: 10-recall@10 {overlap:.3f}, 1-recall@10 {nearest_found:.3f}')
    assert nearest_found >= minimum_nearest_found and overlap >= minimum_overlap, (
        f'{spec.factory_string}: 1-recall@10 {nearest_found:.3f}, 10-recall@10 {overlap:.3f}')
