"""Shapes at every stage, other input sizes, DRW weights, gradients and bad inputs."""

from __future__ import annotations

import pytest
import torch

from fe_fusion_vpr_ros.network import FEFusionNet, NetworkError, build_model
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch


@pytest.fixture(scope='module')
def model() -> FEFusionNet:
    return build_model(seed=0).eval()


def test_every_stage_has_the_paper_shapes_at_256(model: FEFusionNet) -> None:
    frame, events = textured_batch([1], 256, 256)
    with torch.no_grad():
        x = model.fused_features(frame, events)
        s1, s2, s3 = model.msf.stages(x)
        m1, m2, m3 = model.local_features(frame, events)
        descriptor, weights = model.describe(frame, events)
    assert x.shape == (1, 128, 64, 64)
    assert (s1.shape, s2.shape, s3.shape) == ((1, 128, 32, 32), (1, 256, 16, 16), (1, 512, 8, 8))
    assert (m1.shape, m2.shape, m3.shape) == ((1, 256, 8, 8), (1, 256, 16, 16), (1, 256, 32, 32))
    assert descriptor.shape == (1, 128 * 256) == (1, model.descriptor_dim)
    assert torch.allclose(descriptor.norm(dim=1), torch.ones(1), atol=1e-5)
    assert weights.shape == (1, 3)


@pytest.mark.parametrize(('height', 'width'), [(64, 96), (160, 128), (32, 32)])
def test_other_multiples_of_32_give_maps_at_strides_32_16_8(model: FEFusionNet, height: int, width: int) -> None:
    frame, events = textured_batch([2], height, width)
    with torch.no_grad():
        maps = model.local_features(frame, events)
        descriptor = model(frame, events)
    assert [m.shape[2:] for m in maps] == [(height // s, width // s) for s in (32, 16, 8)]
    assert descriptor.shape == (1, model.descriptor_dim)


def test_drw_weights_are_positive_and_sum_to_one(model: FEFusionNet) -> None:
    frame, events = textured_batch([3, 4, 5], 64, 64)
    with torch.no_grad():
        _, weights = model.describe(frame, events)
    assert (weights > 0).all()
    assert torch.allclose(weights.sum(dim=1), torch.ones(3), atol=1e-6)
    assert not torch.allclose(weights, torch.full_like(weights, 1 / 3)), 'weights should depend on the input'


def test_gradients_reach_both_encoders() -> None:
    model = build_model(seed=1).train()
    frame, events = textured_batch([6, 7], 64, 64)
    descriptors = model(frame, events)
    (descriptors[0] @ descriptors[1]).backward()
    for name in ('frame', 'event'):
        grad = model.tsfe.encoders[name].conv1[0].weight.grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name
    assert model.aggregation.avg_branch[0].weight.grad.abs().sum() > 0


def test_a_zero_event_frame_gives_a_finite_unit_descriptor(model: FEFusionNet) -> None:
    frame, _ = textured_batch([8], 64, 64)
    with torch.no_grad():
        descriptor = model(frame, torch.zeros(1, 2, 64, 64))
    assert torch.isfinite(descriptor).all()
    assert torch.allclose(descriptor.norm(dim=1), torch.ones(1), atol=1e-5)


@pytest.mark.parametrize(('frame_shape', 'events_shape', 'words'), [
    ((1, 3, 64, 64), (1, 2, 64, 64), 'expected frame (B, 1, H, W)'),
    ((1, 1, 64, 64), (1, 1, 64, 64), 'events (B, 2, H, W)'),
    ((1, 1, 64, 64), (2, 2, 64, 64), 'differ in B, H or W'),
    ((1, 1, 60, 64), (1, 2, 60, 64), 'multiples of 32'),
    ((1, 64, 64), (1, 2, 64, 64), 'expected frame'),
])
def test_bad_input_shapes_are_refused_with_the_expected_shape(
        model: FEFusionNet, frame_shape: tuple[int, ...], events_shape: tuple[int, ...], words: str) -> None:
    with pytest.raises(NetworkError, match=words.replace('(', r'\(').replace(')', r'\)')):
        model(torch.zeros(frame_shape), torch.zeros(events_shape))


def test_integer_inputs_are_refused(model: FEFusionNet) -> None:
    with pytest.raises(NetworkError, match='float'):
        model(torch.zeros(1, 1, 64, 64, dtype=torch.uint8), torch.zeros(1, 2, 64, 64, dtype=torch.uint8))


def test_concat_aggregation_is_one_netvlad_over_all_locations_of_the_three_maps() -> None:
    """Eq. (10): M1..M3 flattened and joined along the spatial axis, then one NetVLAD."""
    from fe_fusion_vpr_ros.network.clustering import initialize_netvlad

    model = build_model({'aggregation': 'concat', 'netvlad_clusters': 8, 'fusion_channels': 32}, seed=0).eval()
    assert list(model.netvlads) == ['8_16_32'] and model.descriptor_dim == 8 * 32
    frames, events = textured_batch([1, 2, 3, 4], 64, 64)
    alphas = initialize_netvlad(model, [(frames, events)], per_image=8)
    assert set(alphas) == {8, 16, 32} and len(set(alphas.values())) == 1
    with torch.no_grad():
        maps = model.local_features(frames, events)
        joined = torch.cat([m.flatten(2) for m in maps], dim=2)  # (B, C, 4 + 16 + 64)
        assert joined.shape == (4, 32, 84)
        expected = model.netvlads['8_16_32'](joined.unsqueeze(3))
        descriptor, weights = model.describe(frames, events)
    torch.testing.assert_close(descriptor, expected)
    torch.testing.assert_close(weights, torch.full((4, 3), 1 / 3))
