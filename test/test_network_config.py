"""Model configs: every shipped variant builds and runs; strict reading of YAML and dicts."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.network import (
    DEFAULT_MODEL,
    ModelConfig,
    ModelConfigError,
    build_model,
    load_model_config,
    model_variants,
)
from fe_fusion_vpr_ros.network.attention import CBAM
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
    norm = load_model_config().normalization
    gray = torch.tensor([0.0, norm.frame_mean, 1.0]).numpy()
    assert norm.apply_frame(gray).tolist() == pytest.approx(
        [-norm.frame_mean / norm.frame_std, 0.0, (1 - norm.frame_mean) / norm.frame_std])
    counts = torch.tensor([0.0, 5.0, 50.0]).numpy()
    assert norm.apply_events(counts).tolist() == pytest.approx([0.0, 5.0 / norm.event_count_clip, 1.0])
