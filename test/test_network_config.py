"""Model configs: every shipped variant builds and runs; strict reading of YAML and dicts."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.network import (
    DEFAULT_MODEL,
    ModelConfig,
    ModelConfigError,
    Normalization,
    build_model,
    load_model_config,
    model_fingerprint,
    model_variants,
)
from fe_fusion_vpr_ros.network.attention import CBAM
from fe_fusion_vpr_ros.network.config import noise_deviation
from fe_fusion_vpr_ros.resources import models_dir
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch

EXPECTED_VARIANTS = {'fe_fusion', 'frame_only', 'event_only', 'single_scale_8', 'single_scale_16',
                     'single_scale_32', 'no_attention', 'concat_aggregation', 'single_scale_no_attention'}


def test_the_registry_lists_every_shipped_variant_and_the_default_is_the_full_network() -> None:
    assert EXPECTED_VARIANTS <= set(model_variants())
    default = load_model_config()
    assert default.name == DEFAULT_MODEL == 'fe_fusion'
    assert replace(default, description='') == ModelConfig()  # the YAML spells out the defaults
    assert (default.modalities, default.scales, default.attention, default.aggregation) == (
        ('frame', 'event'), (8, 16, 32), True, 'drw')


@pytest.mark.parametrize('name', sorted(EXPECTED_VARIANTS))
def test_every_variant_builds_and_runs_a_forward_pass(name: str) -> None:
    model = build_model(name, seed=0).eval()
    frame, events = textured_batch([0], 64, 64)
    with torch.no_grad():
        descriptor, weights = model.describe(frame, events)
    config = model.config
    assert descriptor.shape == (1, config.descriptor_dim)
    assert torch.isfinite(descriptor).all() and torch.allclose(descriptor.norm(), torch.tensor(1.0), atol=1e-5)
    assert torch.allclose(weights.sum(), torch.tensor(1.0), atol=1e-6)
    assert set(model.tsfe.encoders) == set(config.modalities)
    assert any(isinstance(m, CBAM) for m in model.modules()) == config.attention
    assert (model.msf.conv5_x is None) == (config.scales == (32,))


def test_variants_differ_where_their_names_say() -> None:
    configs = {name: load_model_config(name) for name in EXPECTED_VARIANTS}
    assert configs['frame_only'].modalities == ('frame',)
    assert configs['event_only'].modalities == ('event',)
    assert {configs[f'single_scale_{s}'].scales for s in (8, 16, 32)} == {(8,), (16,), (32,)}
    assert configs['no_attention'].attention is False
    assert configs['single_scale_no_attention'].attention is False
    assert configs['single_scale_no_attention'].scales == configs['single_scale_16'].scales
    # Eq. (10): the three maps' locations go into one NetVLAD, so concat is K x C long too.
    assert configs['concat_aggregation'].descriptor_dim == 128 * 256
    assert configs['fe_fusion'].descriptor_dim == 128 * 256


def test_a_yaml_path_and_a_dict_give_the_same_config(tmp_path: Path) -> None:
    path = tmp_path / 'mine.yaml'
    path.write_text((models_dir() / 'frame_only.yaml').read_text())
    assert load_model_config(path) == load_model_config('frame_only') == load_model_config(
        load_model_config('frame_only').to_dict())


def test_scale_and_modality_order_is_canonical() -> None:
    config = load_model_config({'scales': [32, 8], 'modalities': ['event', 'frame']})
    assert config.scales == (8, 32) and config.modalities == ('frame', 'event')


def test_an_unknown_key_is_an_error_listing_the_valid_keys(tmp_path: Path) -> None:
    path = tmp_path / 'typo.yaml'
    path.write_text('name: typo\nnetvlad_cluster: 64\n')
    with pytest.raises(ModelConfigError, match=r"unknown key\(s\) \['netvlad_cluster'\].*netvlad_clusters") as info:
        load_model_config(path)
    assert str(path) in str(info.value)
    with pytest.raises(ConfigError, match=r"input\.depth.*valid keys: \['height', 'width'\]"):
        load_model_config({'input': {'height': 256, 'depth': 3}})


def test_an_unknown_variant_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ModelConfigError, match=r"unknown model \(in .*\) 'fe_fusoin'.*frame_only"):
        build_model('fe_fusoin')


@pytest.mark.parametrize(('settings', 'words'), [
    ({'scales': [8, 12]}, 'scales'),
    ({'scales': []}, 'scales'),
    ({'scales': 8}, 'scales: expected a list'),
    ({'description': 3}, 'description'),
    ({'modalities': ['frame', 'frame']}, 'modalities'),
    ({'modalities': ['depth']}, 'modalities'),
    ({'aggregation': 'sum'}, r"unknown aggregation 'sum'; expected one of concat, drw"),
    ({'attention': 'yes'}, 'attention'),
    ({'netvlad_clusters': 1}, 'netvlad_clusters'),
    ({'fusion_channels': 255}, 'fusion_channels'),
    ({'input': {'height': 250}}, 'input.height'),
    ({'normalization': {'frame_std': 0}}, 'frame_std'),
    ({'normalization': {'event_count_clip': 'ten'}}, 'event_count_clip'),
    ({'normalization': {'frame_mode': 'gamma'}}, r"normalization.frame_mode: expected one of \['fixed'"),
    ({'normalization': {'event_mode': 'log'}}, 'normalization.event_mode'),
    ({'normalization': {'local_sigma_px': 0}}, 'local_sigma_px'),
    ({'normalization': {'contrast_floor': float('nan')}}, 'contrast_floor'),
    ({'normalization': {'floor_reference': 'sky'}}, r"floor_reference: expected one of \['frame_deviation'"),
])
def test_invalid_values_are_refused_naming_the_field(settings: dict, words: str) -> None:
    with pytest.raises(ModelConfigError, match=words):
        load_model_config(settings)


def test_unreadable_and_invalid_yaml_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ModelConfigError, match='cannot read model config'):
        load_model_config(tmp_path / 'absent.yaml')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('name: [unclosed\n')
    with pytest.raises(ModelConfigError, match=f'{broken}.*not valid YAML'):
        load_model_config(broken)
    listed = tmp_path / 'list.yaml'
    listed.write_text('- a\n- b\n')
    with pytest.raises(ModelConfigError, match='expected a mapping'):
        load_model_config(listed)


def test_normalization_maps_raw_inputs_as_documented() -> None:
    norm = Normalization()
    gray = torch.tensor([0.0, norm.frame_mean, 1.0]).numpy()
    assert norm.apply_frame(gray).tolist() == pytest.approx(
        [-norm.frame_mean / norm.frame_std, 0.0, (1 - norm.frame_mean) / norm.frame_std])
    counts = torch.tensor([0.0, 5.0, 50.0]).numpy()
    assert norm.apply_events(counts).tolist() == pytest.approx([0.0, 5.0 / norm.event_count_clip, 1.0])


def _scene(seed: int = 3, size: int = 64) -> np.ndarray:
    """A textured frame in [0.2, 0.8]: smooth blobs plus fine noise, like a lit street."""
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((8, 8), dtype=np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
    fine = rng.random((size, size), dtype=np.float32)
    return np.clip(0.2 + 0.4 * coarse + 0.2 * fine, 0.0, 1.0).astype(np.float32)


@pytest.mark.parametrize('mode', ['image', 'local_contrast'])
def test_the_per_frame_modes_do_not_see_exposure_or_gain(mode: str) -> None:
    # A dusk camera: the same scene at a third of the brightness, or with a black level lifted.
    norm = Normalization(frame_mode=mode)
    day = _scene()
    reference = norm.apply_frame(day)
    for darker in (day / 3.0, day * 0.5 + 0.25):
        assert np.abs(norm.apply_frame(darker) - reference).max() < 0.02
    fixed = Normalization()
    assert np.abs(fixed.apply_frame(day / 3.0) - fixed.apply_frame(day)).max() > 1.0


def test_image_mode_standardizes_each_frame_of_a_batch_alone() -> None:
    batch = np.stack([_scene(1), 0.1 * _scene(2)])[:, None]  # (2, 1, H, W)
    out = Normalization(frame_mode='image').apply_frame(batch)
    assert out.shape == batch.shape and out.dtype == np.float32
    for frame in out:
        assert float(frame.mean()) == pytest.approx(0.0, abs=1e-5)
        assert float(frame.std()) == pytest.approx(1.0, abs=0.02)


def test_local_contrast_keeps_texture_and_flattens_a_uniform_frame() -> None:
    norm = Normalization(frame_mode='local_contrast', local_sigma_px=16.0)  # 4 px at this 64-px width
    assert np.array_equal(norm.apply_frame(np.full((32, 32), 0.7, np.float32)), np.zeros((32, 32), np.float32))
    # A brightness ramp carries no local contrast; a checkerboard on it does, in sign with the squares.
    ramp = np.tile(np.linspace(0.2, 0.8, 64, dtype=np.float32), (64, 1))
    checker = ((np.indices((64, 64)).sum(axis=0) // 4) % 2).astype(np.float32)
    out = norm.apply_frame(ramp + 0.1 * (checker - 0.5))
    inner = (slice(8, -8), slice(8, -8))
    # The sigma is given for a 256-px-wide input: a frame 4 times as wide sees the same squares.
    wide = cv2.resize(ramp + 0.1 * (checker - 0.5), (256, 256), interpolation=cv2.INTER_NEAREST)
    assert np.abs(cv2.resize(norm.apply_frame(wide), (64, 64), interpolation=cv2.INTER_AREA) - out)[inner].mean() < 0.1
    assert np.corrcoef(out[inner].ravel(), checker[inner].ravel())[0, 1] > 0.95


def test_rate_mode_scales_event_counts_by_their_own_mean() -> None:
    rng = np.random.default_rng(0)
    counts = rng.poisson(0.5, size=(2, 2, 16, 16)).astype(np.float32)
    counts[1] = 0  # a frame without events stays zero
    norm = Normalization(event_mode='rate')
    out = norm.apply_events(counts)
    assert np.array_equal(out[1], np.zeros_like(out[1]))
    assert np.allclose(norm.apply_events(3.0 * counts), out)
    active = counts[0][counts[0] > 0]
    expected = np.minimum(counts[0] / active.mean(), norm.event_count_clip) / norm.event_count_clip
    assert np.allclose(out[0], expected)


def test_settings_at_their_first_defaults_keep_old_checkpoints_fingerprints() -> None:
    # A checkpoint written before the modes existed recorded only these three settings.
    model = build_model(replace(load_model_config(), normalization=Normalization()), seed=0)
    config = model.config.to_dict()
    assert set(config['normalization']) == {'frame_mean', 'frame_std', 'event_count_clip'}
    state = model.state_dict()
    explicit = ModelConfig.from_dict({**config, 'normalization': {**config['normalization'], 'frame_mode': 'fixed',
                                                                   'event_mode': 'clip'}})
    assert model_fingerprint(explicit, state, None) == model_fingerprint(model.config, state, None)
    changed = ModelConfig.from_dict({**config, 'normalization': {**config['normalization'],
                                                                  'frame_mode': 'local_contrast'}})
    assert model_fingerprint(changed, state, None) != model_fingerprint(model.config, state, None)
    # Any other contract records every setting; floor_reference only when it is not the one
    # every local-contrast checkpoint before it used, so those keep their fingerprints too.
    assert set(changed.to_dict()['normalization']) == set(dataclasses.asdict(Normalization())) - {'floor_reference'}
    by_noise = ModelConfig.from_dict({**config, 'normalization': {**changed.to_dict()['normalization'],
                                                                   'floor_reference': 'noise'}})
    assert set(by_noise.to_dict()['normalization']) == set(dataclasses.asdict(Normalization()))
    assert model_fingerprint(by_noise, state, None) != model_fingerprint(changed, state, None)
    assert ModelConfig.from_dict(by_noise.to_dict()) == by_noise


@pytest.mark.parametrize('sigma', [0.005, 0.02, 0.08])
def test_noise_deviation_recovers_the_deviation_of_added_white_noise(sigma: float) -> None:
    # A smooth scene (brightness ramp, slow waves) carries almost no response to the mask, so
    # the estimate is the deviation of the Gaussian noise drawn onto it.
    rows, cols = np.mgrid[0:128, 0:160].astype(np.float32) / 128.0
    scene = 0.3 + 0.3 * cols + 0.1 * np.sin(5.0 * rows)
    noisy = scene + np.random.default_rng(3).normal(0.0, sigma, scene.shape).astype(np.float32)
    assert noise_deviation(noisy) == pytest.approx(sigma, rel=0.05)
    assert noise_deviation(scene) < 1e-4
    assert noise_deviation(np.zeros((2, 40), np.float32)) == 0.0


def test_a_noise_floor_keeps_clean_fine_texture_and_damps_noise_alone() -> None:
    # Fine texture of a fortieth of the frame's deviation (shadowed asphalt beside a bright
    # wall): a floor tied to the frame's deviation flattens it, one tied to the noise keeps it;
    # on a noise-only frame the noise floor holds the output to about 1 / (1 + floor).
    rows, cols = np.indices((128, 128))
    texture = 0.005 * np.sign(np.sin(rows / 1.5) * np.sin(cols / 1.5))
    frame = (np.where(cols < 64, 0.1, 0.9) + texture).astype(np.float32)
    noisy = frame + np.random.default_rng(4).normal(0.0, 0.0005, frame.shape).astype(np.float32)
    by_frame = Normalization(frame_mode='local_contrast', contrast_floor=2.0).apply_frame(noisy)
    noise_floor = Normalization(frame_mode='local_contrast', contrast_floor=2.0, floor_reference='noise')
    by_noise = noise_floor.apply_frame(noisy)
    inner = (slice(16, -16), slice(8, 48))  # the dark half, away from the wall's edge
    assert np.abs(by_noise[inner]).mean() > 20 * np.abs(by_frame[inner]).mean()
    assert np.corrcoef(by_noise[inner].ravel(), texture[inner].ravel())[0, 1] > 0.9
    pure_noise = np.random.default_rng(5).normal(0.5, 0.05, (128, 128)).astype(np.float32)
    out = noise_floor.apply_frame(pure_noise)
    assert float(out.std()) == pytest.approx(1.0 / 3.0, rel=0.15)
