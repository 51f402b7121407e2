"""Data-dependent encoder init: PCA filters of the input patches, BatchNorm set on the batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.network import NetworkError, build_model, initialize_encoders
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch
from fe_fusion_vpr_ros.testing.training_inputs import SIZE, TINY


def _batches(places: int = 4) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Two batches of textured places (64 x 64)."""
    frames, events = textured_batch(list(range(places)), SIZE, SIZE)
    half = places // 2
    return [(frames[:half], events[:half]), (frames[half:], events[half:])]


def _stem_patches(images: np.ndarray) -> np.ndarray:
    """Every 7x7 stride-2 patch (zero padding 3) of (B, C, H, W) images, flattened (C, 7, 7) as a row."""
    padded = np.pad(images, ((0, 0), (0, 0), (3, 3), (3, 3)))
    windows = np.lib.stride_tricks.sliding_window_view(padded, (7, 7), axis=(2, 3))[:, :, ::2, ::2]
    return windows.transpose(0, 2, 3, 1, 4, 5).reshape(-1, images.shape[1] * 49)


def _top_directions(patches: np.ndarray, count: int) -> np.ndarray:
    centered = patches - patches.mean(axis=0)
    return np.linalg.svd(centered, full_matrices=False)[2][:count]


def _cosines_of_principal_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    qa, _ = np.linalg.qr(a.T)
    qb, _ = np.linalg.qr(b.T)
    return np.linalg.svd(qa.T @ qb, compute_uv=False)


@pytest.mark.slow  # 3 s or more on 2 shared cores
def test_stem_filters_span_the_top_principal_directions_of_its_input_patches() -> None:
    model = build_model(TINY, seed=0)
    batches = _batches(2)
    report = initialize_encoders(model, batches, patches_per_image=None, seed=0)
    frames = torch.cat([f for f, _ in batches]).numpy()
    events = torch.cat([e for _, e in batches]).numpy()
    top = 8
    for name, images in (('event', events), ('frame', frames)):
        weight = model.tsfe.encoders[name].conv1[0].weight.detach().numpy().reshape(64, -1)
        expected = _top_directions(_stem_patches(images), top)
        cosines = _cosines_of_principal_angles(weight[:top], expected)
        assert cosines.min() > 0.999, f'{name}: first {top} filters vs the SVD subspace: {cosines}'
        np.testing.assert_allclose(np.linalg.norm(weight, axis=1), 1.0, rtol=1e-4)
    # 64 filters over 49 frame pixels: after the 49 directions come the negated leading ones.
    frame_filters = model.tsfe.encoders['frame'].conv1[0].weight.detach().numpy().reshape(64, -1)
    np.testing.assert_allclose(frame_filters[49:], -frame_filters[:15], atol=1e-6)
    assert report.layers[0].name == 'tsfe.encoders.frame.conv1.conv' and report.layers[0].patches == 2 * 32 * 32
    assert report.layers[0].explained_variance == pytest.approx(1.0, abs=1e-3)  # 49 directions span 49-d patches


@pytest.mark.slow  # 3 s or more on 2 shared cores
def test_every_batchnorm_normalizes_its_channels_on_the_sample_batch() -> None:
    model = build_model(TINY, seed=0)
    batches = _batches()
    initialize_encoders(model, batches, patches_per_image=64, seed=0)
    norms = {name: module for name, module in model.tsfe.named_modules() if isinstance(module, torch.nn.BatchNorm2d)}
    seen: dict[str, dict[str, list[torch.Tensor]]] = {name: {'in': [], 'out': []} for name in norms}
    handles = []
    for name, module in norms.items():
        handles.append(module.register_forward_pre_hook(
            lambda _m, args, key=name: seen[key]['in'].append(args[0].detach().clone())))
        handles.append(module.register_forward_hook(
            lambda _m, _i, out, key=name: seen[key]['out'].append(out.detach().clone())))
    model.eval()
    with torch.no_grad():
        for frame, events in batches:
            model.local_features(frame, events)
    for handle in handles:
        handle.remove()
    for name, module in norms.items():
        inputs, outputs = torch.cat(seen[name]['in']), torch.cat(seen[name]['out'])
        variance = inputs.var(dim=(0, 2, 3), unbiased=False)
        # Unit variance, up to BatchNorm's eps (which shrinks channels of tiny variance), times
        # the block's residual gain for a branch's last BN (residual_scale 0.25 of the shortcut's spread).
        expected = torch.sqrt(variance / (variance + module.eps)) * module.weight.detach()
        std = outputs.std(dim=(0, 2, 3), unbiased=False)
        assert float(outputs.mean(dim=(0, 2, 3)).abs().max()) < 1e-3, name
        torch.testing.assert_close(std, expected, atol=1e-3, rtol=1e-3, msg=name)
        if not name.endswith('bn2'):
            assert torch.equal(module.weight.detach(), torch.ones_like(module.weight)), name
    stem = torch.cat(seen['encoders.event.conv1.1']['out']).std(dim=(0, 2, 3), unbiased=False)
    assert float((stem - 1).abs().max()) < 2e-3  # every event stem channel: unit variance on the batch


def test_residual_scale_zero_makes_every_block_the_identity() -> None:
    model = build_model(TINY, seed=0)
    batches = _batches()
    initialize_encoders(model, batches, residual_scale=0.0, patches_per_image=64, seed=0)
    encoder = model.tsfe.encoders['frame'].eval()
    frame = batches[0][0]
    with torch.no_grad():
        before = encoder.maxpool(encoder.attn1(encoder.conv1(frame)))
        torch.testing.assert_close(encoder.conv2_x(before), before)


@pytest.mark.slow  # 3 s or more on 2 shared cores
def test_init_is_deterministic_for_a_seed_and_leaves_the_global_rng_alone() -> None:
    def initialized(seed: int) -> dict[str, torch.Tensor]:
        model = build_model(TINY, seed=0)
        initialize_encoders(model, _batches(2), method='kmeans', patches_per_image=40, seed=seed)
        return model.state_dict()

    torch.manual_seed(123)
    first = initialized(5)
    after = torch.rand(1)
    torch.manual_seed(123)
    second = initialized(5)
    assert torch.equal(after, torch.rand(1))
    assert all(torch.equal(first[key], second[key]) for key in first)
    other = initialized(6)
    key = 'tsfe.encoders.frame.conv2_x.0.conv1.weight'
    assert not torch.equal(first[key], other[key])
    assert all(torch.isfinite(value).all() for value in first.values() if value.is_floating_point())


def test_bad_inputs_are_refused_with_the_reason() -> None:
    model = build_model(TINY, seed=0)
    with pytest.raises(NetworkError, match='no images were given'):
        initialize_encoders(model, [])
    with pytest.raises(NetworkError, match=r'unknown method .*valid: kmeans, pca'):
        initialize_encoders(model, _batches(), method='ica')
    with pytest.raises(NetworkError, match=r'unknown scope .*valid: backbone, encoders'):
        initialize_encoders(model, _batches(), scope='all')


@pytest.mark.slow  # 3 s or more on 2 shared cores
def test_without_whitening_the_layer_keeps_unit_variance_and_its_channels_the_patch_spectrum() -> None:
    model = build_model(TINY, seed=0)
    batches = _batches(2)
    initialize_encoders(model, batches, whiten=False, patches_per_image=None, seed=0)
    conv, norm, _ = model.tsfe.encoders['event'].conv1
    events = torch.cat([e for _, e in batches])
    with torch.no_grad():
        responses = conv(events)
        variance = responses.var(dim=(0, 2, 3), unbiased=False)
        normalized = norm.eval()(responses).var(dim=(0, 2, 3), unbiased=False)
    assert float(normalized.mean()) == pytest.approx(1.0, abs=1e-3)
    # The PCA filters' responses fall off with the eigenvalues; one shared scale keeps that order.
    assert bool((variance[:-1] >= variance[1:] * (1 - 1e-4)).all())
    torch.testing.assert_close(normalized / normalized[0], variance / variance[0], rtol=1e-3, atol=1e-6)


def test_neutral_attention_gates_every_cbam_at_one_half_and_random_keeps_its_weights() -> None:
    batches = _batches(2)
    frame = batches[0][0]
    kept = build_model(TINY, seed=0)
    before = {key: value.clone() for key, value in kept.state_dict().items() if '.attn' in key}
    initialize_encoders(kept, batches, attention='random', patches_per_image=40, seed=0)
    assert all(torch.equal(value, kept.state_dict()[key]) for key, value in before.items())

    model = build_model(TINY, seed=0)
    report = initialize_encoders(model, batches, patches_per_image=40, seed=0)
    assert report.attention == 'neutral' and report.metadata()['attention'] == 'neutral'
    encoder = model.tsfe.encoders['frame'].eval()
    with torch.no_grad():
        x = encoder.conv1(frame)
        torch.testing.assert_close(encoder.attn1(x), 0.25 * x)  # channel gate 0.5, then spatial gate 0.5
    with pytest.raises(NetworkError, match=r'unknown attention .*valid: neutral, random'):
        initialize_encoders(model, batches, attention='off')
