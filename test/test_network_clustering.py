"""K-means NetVLAD initialization on the network's own feature maps, and PCA-whitening."""

from __future__ import annotations

import faiss
import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.network import FEFusionNet, NetworkError, build_model
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad, sample_local_features
from fe_fusion_vpr_ros.network.netvlad import NetVLAD, assignment_alpha, kmeans_centroids
from fe_fusion_vpr_ros.network.pca import PCAWhitening, fit_pca_whitening
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch

PLACES = list(range(8))


def _batches(height: int = 128) -> list[tuple[torch.Tensor, torch.Tensor]]:
    frames, events = textured_batch(PLACES, height, height)
    return [(frames[:4], events[:4]), (frames[4:], events[4:])]


def _mean_off_diagonal_similarity(model: FEFusionNet) -> float:
    frames, events = textured_batch(PLACES, 128, 128)
    with torch.no_grad():
        descriptors = model(frames, events)
    similarity = descriptors @ descriptors.T
    return float((similarity.sum() - similarity.diagonal().sum()) / (len(PLACES) * (len(PLACES) - 1)))


def _peak_assignment(layer: NetVLAD, feature_map: torch.Tensor) -> float:
    with torch.no_grad():
        features = torch.nn.functional.normalize(feature_map, p=2, dim=1)
        return float(layer.soft_assignment(features).amax(dim=1).mean())


def test_kmeans_init_on_real_feature_maps_sets_the_vladv1_parameters() -> None:
    model = build_model({'netvlad_clusters': 16}, seed=0).eval()
    frames, events = textured_batch(PLACES[:2], 128, 128)
    with torch.no_grad():
        maps = model.local_features(frames, events)
    peaks_before = [_peak_assignment(model.netvlads[str(s)], m) for s, m in zip((8, 16, 32), maps, strict=True)]
    similarity_before = _mean_off_diagonal_similarity(model)

    alphas = initialize_netvlad(model, _batches(), per_image=64, seed=0)

    assert set(alphas) == {8, 16, 32} and all(np.isfinite(a) and a > 0 for a in alphas.values())
    for scale, feature_map, peak_before in zip((8, 16, 32), maps, peaks_before, strict=True):
        layer = model.netvlads[str(scale)]
        centroids = layer.centroids.detach().numpy()
        unit = centroids / np.linalg.norm(centroids, axis=1, keepdims=True)
        np.testing.assert_allclose(layer.assign.weight.detach().numpy()[:, :, 0, 0], alphas[scale] * unit,
                                   rtol=1e-5)
        assert not layer.assign.bias.detach().any()
        assert _peak_assignment(layer, feature_map) > peak_before, f'scale {scale}: assignment not sharper'
    # Random unit centroids make every place look alike; fitted ones tell the places apart.
    assert similarity_before > 0.95
    assert _mean_off_diagonal_similarity(model) < similarity_before - 0.2


def test_sampling_is_reproducible_normalized_and_sized_per_image() -> None:
    model = build_model('single_scale_32', seed=0).eval()  # default K = 128, M3 only
    first = sample_local_features(model, _batches(), per_image=40, seed=5)
    again = sample_local_features(model, _batches(), per_image=40, seed=5)
    assert first.keys() == {32} and first[32].shape == (len(PLACES) * 40, 256)
    np.testing.assert_array_equal(first[32], again[32])
    np.testing.assert_allclose(np.linalg.norm(first[32], axis=1), 1.0, rtol=1e-5)
    coarse = sample_local_features(build_model('single_scale_8', seed=0).eval(), _batches(), per_image=40)
    assert coarse[8].shape == (len(PLACES) * 16, 256), 'a 4x4 map yields at most 16 locations per image'
    alphas = initialize_netvlad(model, _batches(), per_image=160)
    assert alphas[32] > 0


def test_kmeans_matches_faiss_and_alpha_follows_the_ratio_rule() -> None:
    rng = np.random.default_rng(0)
    centers = rng.standard_normal((4, 8)).astype(np.float32) * 3
    points = (centers[rng.integers(0, 4, 400)] + rng.standard_normal((400, 8)).astype(np.float32) * 0.1)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    centroids = kmeans_centroids(points, 4, seed=1)
    reference = faiss.Kmeans(8, 4, niter=50, seed=1, max_points_per_centroid=100_000)
    reference.train(points)
    np.testing.assert_allclose(centroids, reference.centroids, atol=1e-6)
    unit = centroids / np.linalg.norm(centroids, axis=1, keepdims=True)
    top_two = np.sort(points @ unit.T, axis=1)[:, ::-1][:, :2]
    assert assignment_alpha(centroids, points) == pytest.approx(-np.log(0.01) / np.mean(top_two[:, 0] - top_two[:, 1]))


def test_too_few_or_degenerate_features_are_refused() -> None:
    with pytest.raises(NetworkError, match='N >= 16 clusters'):
        kmeans_centroids(np.ones((10, 8), np.float32), 16)
    with pytest.raises(NetworkError, match='NaN'):
        kmeans_centroids(np.full((20, 8), np.nan, np.float32), 4)
    with pytest.raises(NetworkError, match='do not separate'):
        assignment_alpha(np.ones((4, 8), np.float32), np.ones((50, 8), np.float32))
    with pytest.raises(NetworkError, match='no images'):
        initialize_netvlad(build_model('single_scale_32'), [])
    with pytest.raises(NetworkError, match=r'expected centroids \(128, 256\)'):
        NetVLAD(128, 256).initialize(np.zeros((4, 256), np.float32), np.zeros((8, 256), np.float32))


def test_pca_whitening_projects_like_faiss_and_whitens_the_training_set() -> None:
    rng = np.random.default_rng(1)
    descriptors = (rng.standard_normal((300, 64)) * np.linspace(5, 0.1, 64)).astype(np.float32)
    pca = fit_pca_whitening(descriptors, 16)
    assert (pca.input_dim, pca.output_dim) == (64, 16)
    raw = descriptors @ pca.matrix.numpy().T + pca.bias.numpy()
    reference = faiss.PCAMatrix(64, 16, -0.5)
    reference.epsilon = 1e-6
    reference.train(descriptors)
    np.testing.assert_allclose(raw, reference.apply(descriptors), atol=1e-4)
    # Whitened: equal variance in every component (faiss scales the sum of squares to one).
    np.testing.assert_allclose(raw.var(axis=0) * len(descriptors), 1.0, rtol=0.05)
    projected = pca.apply(torch.from_numpy(descriptors))
    torch.testing.assert_close(projected.norm(dim=1), torch.ones(300))
    assert PCAWhitening.from_state(pca.to_state()).matrix.equal(pca.matrix)


def test_pca_bad_inputs_are_refused() -> None:
    with pytest.raises(NetworkError, match='N > output_dim'):
        fit_pca_whitening(np.zeros((10, 64), np.float32), 16)
    pca = fit_pca_whitening(np.random.default_rng(0).standard_normal((40, 32)).astype(np.float32), 8)
    with pytest.raises(NetworkError, match=r'expected descriptors \(B, 32\)'):
        pca.apply(torch.zeros(2, 31))
    with pytest.raises(NetworkError, match='must hold matrix, bias and eigen_power'):
        PCAWhitening.from_state({'matrix': pca.matrix})
