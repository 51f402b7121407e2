"""Checkpoints: round trip, fingerprint stability, and clear errors for bad files."""

from __future__ import annotations

import io
import pickle
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.network import CheckpointError, FEFusionNet, ModelConfig, build_model
from fe_fusion_vpr_ros.network import config as config_module
from fe_fusion_vpr_ros.network.checkpoint import load_checkpoint, model_fingerprint, save_checkpoint
from fe_fusion_vpr_ros.network.pca import PCAWhitening, fit_pca_whitening
from fe_fusion_vpr_ros.resources import models_dir
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch

SMALL = {'name': 'small', 'scales': [32], 'aggregation': 'concat', 'netvlad_clusters': 8}  # no conv5_x


@pytest.fixture(scope='module')
def small_model() -> FEFusionNet:
    return build_model(SMALL, seed=0).eval()


@pytest.fixture
def saved(tmp_path: Path, small_model: FEFusionNet) -> Path:
    path = tmp_path / 'small.pt'
    save_checkpoint(path, small_model, metadata={'epochs': 0})
    return path


def _rewrite(path: Path, edit: Callable[[dict], object]) -> None:
    payload = torch.load(path, weights_only=True)
    edit(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())


def _rewrite_and_reseal(path: Path, edit: Callable[[dict], object]) -> None:
    """Edit the payload, then recompute its fingerprint as a forger would: only content checks are left."""
    def resealed(payload: dict) -> None:
        edit(payload)
        pca = PCAWhitening.from_state(payload['pca']) if payload['pca'] is not None else None
        payload['fingerprint'] = model_fingerprint(ModelConfig.from_dict(payload['config']), payload['state_dict'],
                                                   pca)
    _rewrite(path, resealed)


def test_round_trip_of_the_full_network_restores_config_contract_weights_and_descriptors(tmp_path: Path) -> None:
    model = build_model(seed=3).eval()
    path = tmp_path / 'fe_fusion.pt'
    fingerprint = save_checkpoint(path, model, metadata={'note': 'untrained'})
    loaded = load_checkpoint(path)
    assert loaded.config == model.config and loaded.fingerprint == fingerprint
    assert loaded.metadata == {'note': 'untrained'} and loaded.pca is None
    assert len(fingerprint) == 64 and int(fingerprint, 16) >= 0
    payload = torch.load(path, weights_only=True)
    assert payload['input_size'] == [256, 256]
    assert payload['normalization'] == {'frame_mode': 'local_contrast', 'local_sigma_px': 8.0, 'contrast_floor': 10.0,
                                        'floor_reference': 'noise', 'frame_mean': 0.449, 'frame_std': 0.226,
                                        'event_mode': 'clip', 'event_count_clip': 10.0}
    frame, events = textured_batch([4], 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded.model(frame, events), model(frame, events))
    assert [p.name for p in tmp_path.iterdir()] == ['fe_fusion.pt'], 'the atomic save left a temporary file'


def test_the_fingerprint_depends_on_weights_and_pca_only(tmp_path: Path, small_model: FEFusionNet) -> None:
    first = save_checkpoint(tmp_path / 'a.pt', small_model)
    assert save_checkpoint(tmp_path / 'b.pt', small_model) == first
    assert model_fingerprint(small_model.config, build_model(SMALL, seed=0).state_dict()) == first
    assert model_fingerprint(build_model({**SMALL, 'name': 'renamed'}).config, small_model.state_dict()) == first
    assert model_fingerprint(small_model.config, build_model(SMALL, seed=1).state_dict()) != first
    changed = OrderedDict(small_model.state_dict())
    changed['netvlads.32.centroids'] = changed['netvlads.32.centroids'] + 1e-6
    assert model_fingerprint(small_model.config, changed) != first
    descriptors = np.random.default_rng(0).standard_normal((40, small_model.descriptor_dim)).astype(np.float32)
    pca = fit_pca_whitening(descriptors, 16)
    with_pca = save_checkpoint(tmp_path / 'c.pt', small_model, pca=pca)
    assert with_pca != first
    loaded = load_checkpoint(tmp_path / 'c.pt')
    assert loaded.fingerprint == with_pca and loaded.descriptor_dim == 16
    assert torch.equal(loaded.pca.matrix, pca.matrix)


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=f'{tmp_path / "none.pt"}: no such checkpoint file'):
        load_checkpoint(tmp_path / 'none.pt')


def test_a_truncated_file_is_refused_naming_it(saved: Path) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=f'{saved}: not a readable checkpoint'):
        load_checkpoint(saved)


@pytest.mark.parametrize('content', [b'name: fe_fusion\n', b'root:x:0:0:root:/root:/bin/bash\n', b'\x00' * 100, b''])
def test_a_file_that_is_not_a_torch_checkpoint_is_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / 'wrong.pt'
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=f'{path}: not a readable checkpoint'):
        load_checkpoint(path)


def test_another_torch_file_is_refused_as_not_a_checkpoint(tmp_path: Path, small_model: FEFusionNet) -> None:
    path = tmp_path / 'state_dict.pt'
    torch.save(small_model.state_dict(), path)
    with pytest.raises(CheckpointError, match=f"{path}: not an FE-Fusion-VPR checkpoint"):
        load_checkpoint(path)


class _Payload:
    """A custom class: weights_only loading must refuse to unpickle it (no code from files)."""


def test_a_file_with_pickled_objects_is_refused(tmp_path: Path) -> None:
    path = tmp_path / 'object.pt'
    torch.save({'format': 'fe_fusion_vpr.checkpoint', 'object': _Payload()}, path)
    with pytest.raises(CheckpointError, match='not a readable checkpoint') as info:
        load_checkpoint(path)
    assert isinstance(info.value.__cause__, pickle.UnpicklingError)


def test_weights_edited_after_saving_are_detected(saved: Path) -> None:
    def edit(payload: dict) -> None:
        payload['state_dict']['netvlads.32.centroids'][0, 0] += 1.0
    _rewrite(saved, edit)
    with pytest.raises(CheckpointError, match=f'{saved}: contents changed after saving'):
        load_checkpoint(saved)


def test_weights_that_do_not_match_the_config_are_named(saved: Path) -> None:
    other = build_model({**SMALL, 'netvlad_clusters': 4}, seed=0)

    def edit(payload: dict) -> None:
        payload['state_dict'] = OrderedDict(other.state_dict())
        del payload['state_dict']['tsfe.encoders.frame.conv1.0.weight']
    _rewrite_and_reseal(saved, edit)  # a consistent fingerprint: only the config/weights mismatch is left
    with pytest.raises(CheckpointError, match=(
            rf"{saved}: weights do not match model 'small': missing \['tsfe.encoders.frame.conv1.0.weight'\].*"
            r"shape mismatches \[.*'netvlads.32.assign.bias \(4,\) != \(8,\)'\] \(3\)")):
        load_checkpoint(saved)


@pytest.mark.parametrize('value', [float('nan'), float('inf')])
def test_resealed_weights_that_are_not_finite_are_refused_naming_the_tensor(saved: Path, value: float) -> None:
    def edit(payload: dict) -> None:
        payload['state_dict']['netvlads.32.centroids'][2, 3] = value
    _rewrite_and_reseal(saved, edit)
    with pytest.raises(CheckpointError, match=(
            rf'{saved}: tensor netvlads.32.centroids \(8, \d+\) holds 1 NaN or infinite value\(s\) \(1 tensor\(s\) '
            r'in all\); expected finite weights')):
        load_checkpoint(saved)


def test_resealed_pca_terms_that_are_not_finite_are_refused(tmp_path: Path, small_model: FEFusionNet) -> None:
    rng = np.random.default_rng(0)
    pca = fit_pca_whitening(rng.standard_normal((64, small_model.descriptor_dim)).astype(np.float32), 8)
    path = tmp_path / 'pca.pt'
    save_checkpoint(path, small_model, pca=pca)
    _rewrite_and_reseal(path, lambda payload: payload['pca']['bias'].fill_(float('nan')))
    with pytest.raises(CheckpointError, match=rf'{path}: tensor pca.bias \(8,\) holds 8 NaN'):
        load_checkpoint(path)


def test_a_resealed_huge_input_size_is_refused_before_any_network_is_built(saved: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    # The probe's 16384 x 16384 reached 14.4 GB in warm-up. Reseal as a forger would (the
    # bound lifted only while computing the fingerprint), then load with the bound in place.
    monkeypatch.setattr(config_module, 'MAX_INPUT_SIDE', 16384)

    def edit(payload: dict) -> None:
        payload['config']['input'] = {'height': 16384, 'width': 16384}
        payload['input_size'] = [16384, 16384]
    _rewrite_and_reseal(saved, edit)
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match=(
            rf'{saved}: invalid checkpoint contents: .*input.height: expected a positive multiple of 32 of at '
            r'most 4096, got 16384')):
        load_checkpoint(saved)
    assert config_module.MAX_INPUT_SIDE == 4096
    ModelConfig.from_dict({**SMALL, 'input': {'height': 4096, 'width': 4096}})  # the bound itself is allowed


def test_a_contract_that_disagrees_with_the_config_is_refused(saved: Path) -> None:
    _rewrite(saved, lambda payload: payload.update(input_size=[128, 128]))
    with pytest.raises(CheckpointError, match='input_size/normalization'):
        load_checkpoint(saved)


def test_an_invalid_config_inside_the_checkpoint_is_named(saved: Path) -> None:
    _rewrite(saved, lambda payload: payload['config'].update(aggregation='mean'))
    with pytest.raises(CheckpointError, match=f"{saved}: invalid checkpoint contents.*aggregation"):
        load_checkpoint(saved)


def test_an_unexpected_fingerprint_names_both_values(saved: Path, small_model: FEFusionNet) -> None:
    actual = model_fingerprint(small_model.config, small_model.state_dict())
    with pytest.raises(CheckpointError, match=f'{actual} differs from the expected {"0" * 64}'):
        load_checkpoint(saved, expected_fingerprint='0' * 64)
    assert load_checkpoint(saved, expected_fingerprint=actual).fingerprint == actual


def test_a_future_format_version_is_refused(saved: Path) -> None:
    _rewrite(saved, lambda payload: payload.update(format_version=99))
    with pytest.raises(CheckpointError, match='format version 99, expected 1 or 2'):
        load_checkpoint(saved)


def _trained_head(seed: int) -> FEFusionNet:
    """A small network as a CPU run leaves it: the encoders as seeded, NetVLAD moved."""
    model = build_model(SMALL, seed=seed).eval()
    with torch.no_grad():
        model.netvlads['32'].centroids.mul_(0.5)
    return model


def test_weights_still_as_their_seed_drew_them_are_stored_as_the_seed(tmp_path: Path) -> None:
    model = _trained_head(seed=4)
    full, seeded = tmp_path / 'full.pt', tmp_path / 'seeded.pt'
    fingerprint = save_checkpoint(full, model)
    assert save_checkpoint(seeded, model, seeded_from=4) == fingerprint  # one model, one fingerprint
    payload = torch.load(seeded, weights_only=True)
    assert payload['format_version'] == 2 and list(payload['state_dict']) == ['netvlads.32.centroids']
    assert sorted(payload['seeded_weights']['names']) == sorted(set(model.state_dict()) - {'netvlads.32.centroids'})
    assert seeded.stat().st_size < full.stat().st_size / 5
    loaded = load_checkpoint(seeded)
    assert loaded.fingerprint == fingerprint
    frame, events = textured_batch([4], 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded.model(frame, events), model(frame, events))
    # Another seed draws no random tensor alike: only constants (BatchNorm, zero biases) are left to it.
    save_checkpoint(tmp_path / 'other.pt', model, seeded_from=5)
    other = torch.load(tmp_path / 'other.pt', weights_only=True)
    drawn = model.state_dict()
    assert all(drawn[name].ndim <= 1 for name in other['seeded_weights']['names'])
    assert 'tsfe.encoders.frame.conv1.0.weight' in other['state_dict']
    assert load_checkpoint(tmp_path / 'other.pt').fingerprint == fingerprint


def test_a_seeded_checkpoint_with_another_seed_or_unknown_names_is_refused(tmp_path: Path) -> None:
    path = tmp_path / 'seeded.pt'
    save_checkpoint(path, _trained_head(seed=4), seeded_from=4)
    _rewrite(path, lambda payload: payload['seeded_weights'].update(seed=5))
    with pytest.raises(CheckpointError, match=r'draws the \d+ weights stored as seed 5 differently'):
        load_checkpoint(path)
    _rewrite(path, lambda payload: payload['seeded_weights'].update(seed=4, names=['no.such.weight']))
    with pytest.raises(CheckpointError, match=r"seeded_weights names \['no.such.weight'\]"):
        load_checkpoint(path)
    _rewrite(path, lambda payload: payload['seeded_weights'].update(seed=-1))
    with pytest.raises(CheckpointError, match='seeded_weights must be'):
        load_checkpoint(path)


def test_a_shipped_checkpoint_is_found_by_name_and_an_unknown_name_lists_them(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    loaded = load_checkpoint('fe_fusion_general')
    assert loaded.path == models_dir() / 'fe_fusion_general.pt'
    assert loaded.metadata['trained'] is True and loaded.metadata['data']['train']['areas'] == 4
    assert loaded.path.stat().st_size < 2_000_000  # the encoders are stored as their seed
    with pytest.raises(CheckpointError, match=r"unknown shipped checkpoint \(in .*\) 'no_such_model'; expected "
                                              r'one of fe_fusion_general'):
        load_checkpoint('no_such_model')
    # A file of that name in the working directory is a path, not a name.
    save_checkpoint(tmp_path / 'fe_fusion_general', build_model(SMALL, seed=0))
    monkeypatch.chdir(tmp_path)
    assert load_checkpoint('fe_fusion_general').config.name == 'small'


def test_model_info_prints_the_fingerprint_and_refuses_bad_files(
        saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fe_fusion_vpr_ros.cli import main

    assert main(['model-info', '--checkpoint', str(saved)]) == 0
    assert f'fingerprint: {load_checkpoint(saved).fingerprint}' in capsys.readouterr().out
    assert main(['model-info']) == 0
    assert 'single_scale_16' in capsys.readouterr().out
    (tmp_path / 'bad.pt').write_text('not a checkpoint')
    assert main(['model-info', '--checkpoint', str(tmp_path / 'bad.pt')]) == 2
    assert 'bad.pt: not a readable checkpoint' in capsys.readouterr().err
