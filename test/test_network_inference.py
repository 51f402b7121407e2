"""Inference paths: optimized CPU paths match eager; batching, PCA and device choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.network import FEFusionNet, NetworkError, build_model
from fe_fusion_vpr_ros.network import inference as inference_module
from fe_fusion_vpr_ros.network.checkpoint import save_checkpoint
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.inference import (
    OPTIMIZATIONS,
    DescriptorExtractor,
    cpu_has_bf16_units,
    select_device,
    select_optimization,
)
from fe_fusion_vpr_ros.network.pca import fit_pca_whitening
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch

PLACES = list(range(8))


@pytest.fixture(scope='module')
def model() -> FEFusionNet:
    """The full network with NetVLAD fitted to its own features (random centroids would
    make every descriptor alike, and any path would 'match')."""
    network = build_model({'netvlad_clusters': 16}, seed=0).eval()
    frames, events = textured_batch(PLACES, 128, 128)
    initialize_netvlad(network, [(frames, events)], per_image=64)
    return network


@pytest.fixture(scope='module')
def places() -> tuple[torch.Tensor, torch.Tensor]:
    return textured_batch(PLACES, 128, 128)


def _eager(model: FEFusionNet, frames: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(frames, events)


def test_fp32_frozen_matches_eager(model: FEFusionNet, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    reference = _eager(model, *places)
    optimized = DescriptorExtractor(model, optimization='fp32_frozen', device='cpu')(*places)
    assert (optimized - reference).abs().max() < 1e-4
    assert torch.nn.functional.cosine_similarity(optimized, reference).min() > 0.9999


@pytest.mark.skipif(not cpu_has_bf16_units(), reason='this CPU has no bf16 units (AMX / AVX512-BF16)')
def test_bf16_frozen_stays_close_to_eager_and_retrieves_the_same_places(
        model: FEFusionNet, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    reference = _eager(model, *places)
    extractor = DescriptorExtractor(model, optimization='bf16_frozen', device='cpu')
    optimized = extractor(*places)
    assert torch.nn.functional.cosine_similarity(optimized, reference).min() > 0.95
    # Revisits from a shifted viewpoint: bf16 queries against an fp32 map find their places,
    # as fp32 queries do (top-1 margins here are >= 0.19, bf16 moves similarities by ~0.005).
    revisits = textured_batch(PLACES, 128, 128, shift=6)
    for queries in (extractor(*revisits), _eager(model, *revisits)):
        assert torch.equal((queries @ reference.T).argmax(dim=1), torch.arange(len(PLACES)))


def test_auto_takes_openvino_on_a_cpu_without_bf16_units_and_fp32_frozen_without_openvino(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(inference_module, 'cpu_has_bf16_units', lambda: False)
    monkeypatch.setitem(OPTIMIZATIONS, 'openvino', OPTIMIZATIONS['eager'])
    assert select_optimization(torch.device('cpu')) == 'openvino'
    monkeypatch.delitem(OPTIMIZATIONS, 'openvino')
    assert select_optimization(torch.device('cpu')) == 'fp32_frozen'
    monkeypatch.setattr(inference_module, 'cpu_has_bf16_units', lambda: True)
    assert select_optimization(torch.device('cpu')) == 'bf16_frozen'


def test_auto_choice_follows_the_device_and_cpu() -> None:
    assert select_device() == torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    assert select_device('cpu') == torch.device('cpu')
    assert select_optimization(torch.device('cuda')) == 'eager'
    expected = 'bf16_frozen' if cpu_has_bf16_units() else 'openvino' if 'openvino' in OPTIMIZATIONS else 'fp32_frozen'
    assert select_optimization(torch.device('cpu')) == expected
    from fe_fusion_vpr_ros.network.inference import OPENVINO_PATHS
    from fe_fusion_vpr_ros.network.runtime_export import openvino_installed

    runtime = set(OPENVINO_PATHS) if openvino_installed() else set()
    assert set(OPTIMIZATIONS) == {'eager', 'fp32_frozen', 'bf16_frozen'} | runtime


def test_batches_match_single_calls_with_a_remainder_batch(
        model: FEFusionNet, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    extractor = DescriptorExtractor(model, optimization='eager', device='cpu')
    frames, events = places
    batched = extractor.describe_batches(zip(frames[:5], events[:5], strict=True), batch_size=2)
    assert batched.shape == (5, model.descriptor_dim) and batched.dtype == np.float32
    np.testing.assert_allclose(batched, _eager(model, frames[:5], events[:5]).numpy(), atol=1e-5)
    assert extractor.describe_batches([]).shape == (0, model.descriptor_dim)
    single = extractor(frames[0].numpy(), events[0].numpy())  # unbatched numpy pair
    np.testing.assert_allclose(single.numpy()[0], batched[0], atol=1e-5)
    with pytest.raises(NetworkError, match='batch_size must be >= 1'):
        extractor.describe_batches([], batch_size=0)


def test_traced_paths_handle_several_input_shapes(model: FEFusionNet) -> None:
    extractor = DescriptorExtractor(model, optimization='fp32_frozen', device='cpu')
    extractor.warm_up()  # the configured 256x256, batch 1
    for height, width, batch in ((64, 64, 1), (64, 96, 2), (64, 64, 1)):
        frames, events = textured_batch(PLACES[:batch], height, width)
        torch.testing.assert_close(extractor(frames, events), _eager(model, frames, events), atol=1e-4, rtol=0)


def test_bad_inputs_and_unknown_paths_are_refused(model: FEFusionNet) -> None:
    with pytest.raises(NetworkError, match=r"unknown inference optimization 'onnx'.*'bf16_frozen'"):
        DescriptorExtractor(model, optimization='onnx')
    extractor = DescriptorExtractor(model, optimization='fp32_frozen', device='cpu')
    with pytest.raises(NetworkError, match='multiples of 32'):
        extractor(torch.zeros(1, 1, 50, 64), torch.zeros(1, 2, 50, 64))


def test_a_checkpoint_with_pca_gives_whitened_unit_descriptors(
        tmp_path: Path, model: FEFusionNet, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    frames, events = places
    shifted = textured_batch(PLACES, 128, 128, shift=1)
    training = _eager(model, torch.cat([frames, shifted[0]]), torch.cat([events, shifted[1]])).numpy()
    pca = fit_pca_whitening(training, 8)
    fingerprint = save_checkpoint(tmp_path / 'pca.pt', model, pca=pca)
    extractor = DescriptorExtractor.from_checkpoint(tmp_path / 'pca.pt', device='cpu', optimization='eager',
                                                    expected_fingerprint=fingerprint)
    descriptors = extractor(frames, events)
    assert extractor.descriptor_dim == 8 and descriptors.shape == (len(PLACES), 8)
    assert extractor.fingerprint == fingerprint
    torch.testing.assert_close(descriptors.norm(dim=1), torch.ones(len(PLACES)))
    torch.testing.assert_close(descriptors, pca.apply(torch.from_numpy(training[:len(PLACES)])), atol=1e-4, rtol=0)
