"""The OpenVINO inference paths: export cached on disk, descriptors as eager's, PCA, batches."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from torch.nn.functional import cosine_similarity

from fe_fusion_vpr_ros.network import FEFusionNet, NetworkError, build_model, runtime_export
from fe_fusion_vpr_ros.network import inference as inference_module
from fe_fusion_vpr_ros.network.checkpoint import save_checkpoint
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.inference import OPENVINO_PATHS, DescriptorExtractor, cpu_has_bf16_units
from fe_fusion_vpr_ros.network.pca import PCAWhitening, fit_pca_whitening
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch

pytestmark = pytest.mark.slow  # the tests export and compile OpenVINO models

TINY = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}
PLACES = list(range(8))
needs_openvino = pytest.mark.skipif(not runtime_export.openvino_installed(), reason='openvino is not installed')


def _tiny_model(seed: int = 0) -> FEFusionNet:
    """The tiny network with NetVLAD fitted by k-means to its features of *other* places:
    random centroids make every descriptor alike, and centroids fitted to the very inputs
    compared can sit on a feature, whose residual is then pure rounding noise blown up to
    unit length by intra-normalization (eager fp32 itself is then off float64)."""
    model = build_model(TINY, seed=seed).eval()
    initialize_netvlad(model, [textured_batch(list(range(100, 116)), 64, 64)], per_image=64)
    return model


@pytest.fixture(scope='module')
def model() -> FEFusionNet:
    return _tiny_model()


@pytest.fixture(scope='module')
def places() -> tuple[torch.Tensor, torch.Tensor]:
    return textured_batch(PLACES, 64, 64)


@pytest.fixture(scope='module')
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """One cache directory for the module (each real export of the tiny model takes ~10 s)."""
    directory = tmp_path_factory.mktemp('openvino_cache')
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(runtime_export.CACHE_ENV, str(directory))
        yield directory


@pytest.fixture(scope='module')
def exported(model: FEFusionNet, cache_dir: Path) -> DescriptorExtractor:
    """The first extractor: exports the model into the empty cache."""
    assert not list(cache_dir.iterdir())
    return DescriptorExtractor(model, optimization='openvino', device='cpu')


def _eager(model: FEFusionNet, frames: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(frames, events)


def _exports(cache_dir: Path) -> list[Path]:
    return sorted(cache_dir.glob('*.ovnet'))


def _reuse_conversion(monkeypatch: pytest.MonkeyPatch, model: FEFusionNet) -> list[FEFusionNet]:
    """Replace the slow conversion by the cached export of ``model``; returns the models 'converted'."""
    network = runtime_export.load_or_export(model, 64, 64)
    converted: list[FEFusionNet] = []

    def convert(ov: object, exported_model: FEFusionNet, height: int, width: int) -> tuple[object, object]:
        converted.append(exported_model)
        return network.backbone, network.aggregation
    monkeypatch.setattr(runtime_export, '_convert', convert)
    return converted


@needs_openvino
def test_export_is_cached_and_a_second_extractor_reads_it(
        model: FEFusionNet, exported: DescriptorExtractor, cache_dir: Path) -> None:
    fingerprint = runtime_export.model_fingerprint(model.config, model.state_dict())
    (path,) = cache_dir.glob(f'{fingerprint[:16]}-64x64-*.ovnet')  # named by fingerprint and size
    written, others = path.stat().st_mtime_ns, set(_exports(cache_dir)) - {path}
    network = runtime_export.load_or_export(model, 64, 64)
    assert not network.exported and network.path == path
    DescriptorExtractor(model, optimization='openvino_bf16', device='cpu')  # same export, other precision
    assert set(_exports(cache_dir)) == others | {path} and path.stat().st_mtime_ns == written


@needs_openvino
def test_fp32_descriptors_match_eager_at_every_batch_size(
        model: FEFusionNet, exported: DescriptorExtractor, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    frames, events = places
    reference = _eager(model, frames, events)
    batched = exported(frames, events)
    assert batched.shape == (len(PLACES), model.descriptor_dim) and batched.dtype == torch.float32
    assert cosine_similarity(batched, reference).min() > 0.999
    assert (batched - reference).abs().max() < 1e-4
    single = torch.cat([exported(frames[i], events[i]) for i in range(3)])  # unbatched pairs, batch 1
    torch.testing.assert_close(single, reference[:3], atol=1e-4, rtol=0)
    described = exported.describe_batches(zip(frames[:5], events[:5], strict=True), batch_size=2)
    torch.testing.assert_close(torch.from_numpy(described), reference[:5], atol=1e-4, rtol=0)


@needs_openvino
def test_another_input_size_gets_its_own_export(
        model: FEFusionNet, exported: DescriptorExtractor, cache_dir: Path) -> None:
    frames, events = textured_batch(PLACES[:2], 96, 64)
    torch.testing.assert_close(exported(frames, events), _eager(model, frames, events), atol=1e-4, rtol=0)
    assert any('-96x64-' in path.name for path in _exports(cache_dir))


@needs_openvino
@pytest.mark.skipif(not cpu_has_bf16_units(), reason='this CPU has no bf16 units (AMX / AVX512-BF16)')
def test_bf16_path_stays_close_to_eager_and_retrieves_the_same_places(
        model: FEFusionNet, exported: DescriptorExtractor, places: tuple[torch.Tensor, torch.Tensor]) -> None:
    reference = _eager(model, *places)
    fast = DescriptorExtractor(model, optimization='openvino_bf16', device='cpu')
    cosine = cosine_similarity(fast(*places), reference)
    torch_bf16 = cosine_similarity(DescriptorExtractor(model, optimization='bf16_frozen', device='cpu')(*places),
                                   reference)
    # Measured: about 0.9985 mean against bf16_frozen's 0.9989; OpenVINO keeps more
    # elementwise ops in bf16. Close, but below that path: why ``auto`` does not pick it.
    assert cosine.min() > 0.995
    assert (1 - cosine).mean() < 2 * (1 - torch_bf16).mean()
    revisits = textured_batch(PLACES, 64, 64, shift=4)
    for queries in (fast(*revisits), _eager(model, *revisits)):
        assert torch.equal((queries @ reference.T).argmax(dim=1), torch.arange(len(PLACES)))


@needs_openvino
def test_a_checkpoint_with_pca_gets_whitened_descriptors(
        tmp_path: Path, model: FEFusionNet, exported: DescriptorExtractor,
        places: tuple[torch.Tensor, torch.Tensor]) -> None:
    frames, events = places
    shifted = textured_batch(PLACES, 64, 64, shift=1)
    training = _eager(model, torch.cat([frames, shifted[0]]), torch.cat([events, shifted[1]])).numpy()
    pca = fit_pca_whitening(training, 6)
    fingerprint = save_checkpoint(tmp_path / 'pca.pt', model, pca=pca)
    extractor = DescriptorExtractor.from_checkpoint(tmp_path / 'pca.pt', device='cpu', optimization='openvino',
                                                    expected_fingerprint=fingerprint)
    descriptors = extractor(frames, events)
    assert extractor.descriptor_dim == 6 and descriptors.shape == (len(PLACES), 6)
    # The projection runs with int8 weights: close to the fp32 one, not equal to it.
    expected = pca.apply(torch.from_numpy(training[:len(PLACES)]))
    assert cosine_similarity(descriptors, expected).min() > 0.9999
    assert torch.equal((descriptors @ descriptors.T).argmax(1), (expected @ expected.T).argmax(1))


@needs_openvino
def test_the_int8_projection_of_a_whitening_matrix_stays_within_1e_4_cosine_of_fp32() -> None:
    # Whitening scales PCA rows by eigenvalue**-0.5: rows of very different norms, which
    # one scale for the whole matrix would crush; the int8 weights have one per row.
    generator = torch.Generator().manual_seed(3)
    row_scales = torch.logspace(0, 2, 256)[:, None]
    pca = PCAWhitening(torch.randn(256, 2048, generator=generator) * row_scales / 2048 ** 0.5,
                       torch.randn(256, generator=generator) * 0.01, -0.5)
    descriptors = torch.nn.functional.normalize(torch.randn(64, 2048, generator=generator), dim=1)
    projected = torch.from_numpy(runtime_export.compile_projection(pca, threads=2)(descriptors.numpy()))
    assert projected.shape == (64, 256)
    torch.testing.assert_close(projected.norm(dim=1), torch.ones(64))
    assert cosine_similarity(projected, pca.apply(descriptors)).min() > 0.9999


@needs_openvino
def test_the_openvino_projection_refuses_descriptors_of_another_length(
        model: FEFusionNet, exported: DescriptorExtractor) -> None:
    pca = PCAWhitening(torch.eye(4, model.descriptor_dim), torch.zeros(4), 0.0)
    extractor = DescriptorExtractor(model, pca=pca, optimization='openvino', device='cpu')
    with pytest.raises(NetworkError, match=rf'PCA: expected descriptors \(B, {model.descriptor_dim}\)'):
        extractor.project(torch.zeros(1, model.descriptor_dim + 1))


@needs_openvino
def test_the_cache_key_follows_the_weights(
        monkeypatch: pytest.MonkeyPatch, model: FEFusionNet, exported: DescriptorExtractor, cache_dir: Path) -> None:
    converted = _reuse_conversion(monkeypatch, model)
    before = set(_exports(cache_dir))
    other = _tiny_model(seed=1)
    network = runtime_export.load_or_export(other, 64, 64)
    assert network.exported and converted == [other] and network.path not in before
    assert network.path.name.startswith(runtime_export.model_fingerprint(other.config, other.state_dict())[:16])
    assert not runtime_export.load_or_export(other, 64, 64).exported


@needs_openvino
@pytest.mark.parametrize('damage', ['truncated', 'garbage', 'empty'])
def test_a_corrupt_cache_file_is_exported_again_and_replaced(
        monkeypatch: pytest.MonkeyPatch, model: FEFusionNet, exported: DescriptorExtractor,
        places: tuple[torch.Tensor, torch.Tensor], damage: str) -> None:
    path = runtime_export.load_or_export(model, 64, 64).path
    good = path.read_bytes()
    converted = _reuse_conversion(monkeypatch, model)
    path.write_bytes({'truncated': good[:len(good) // 2], 'garbage': good[:-64] + bytes(64), 'empty': b''}[damage])
    extractor = DescriptorExtractor(model, optimization='openvino', device='cpu')
    assert converted == [model] and not runtime_export.load_or_export(model, 64, 64).exported
    assert cosine_similarity(extractor(*places), _eager(model, *places)).min() > 0.999


@needs_openvino
def test_the_cache_directory_defaults_to_xdg_and_old_exports_are_evicted(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, model: FEFusionNet, exported: DescriptorExtractor) -> None:
    converted = _reuse_conversion(monkeypatch, model)
    monkeypatch.delenv(runtime_export.CACHE_ENV)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert runtime_export.cache_directory() == tmp_path / 'xdg' / 'fe_fusion_vpr_ros'
    monkeypatch.setattr(runtime_export, 'CACHE_KEEP', 1)
    first = runtime_export.load_or_export(model, 64, 64).path
    second = runtime_export.load_or_export(_tiny_model(seed=2), 64, 64).path
    assert len(converted) == 2 and first.parent == tmp_path / 'xdg' / 'fe_fusion_vpr_ros'
    assert _exports(first.parent) == [second]


@needs_openvino
def test_an_unwritable_cache_warns_and_still_runs(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, model: FEFusionNet, exported: DescriptorExtractor,
        places: tuple[torch.Tensor, torch.Tensor]) -> None:
    _reuse_conversion(monkeypatch, model)
    (tmp_path / 'file').write_text('not a directory')
    monkeypatch.setenv(runtime_export.CACHE_ENV, str(tmp_path / 'file' / 'cache'))
    with pytest.warns(RuntimeWarning, match=f'cannot cache the OpenVINO export.*{runtime_export.CACHE_ENV}'):
        extractor = DescriptorExtractor(model, optimization='openvino', device='cpu')
    assert cosine_similarity(extractor(*places), _eager(model, *places)).min() > 0.999


@needs_openvino
def test_a_failed_export_raises_a_network_error_naming_the_cause(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, model: FEFusionNet) -> None:
    openvino = pytest.importorskip('openvino')

    def broken(*args: object, **kwargs: object) -> None:
        msg = 'unsupported operation aten::frobnicate'
        raise RuntimeError(msg)
    monkeypatch.setattr(openvino, 'convert_model', broken)
    monkeypatch.setenv(runtime_export.CACHE_ENV, str(tmp_path))
    with pytest.raises(NetworkError, match=r'OpenVINO export of the network at 64x64 failed: RuntimeError: '
                                           r'unsupported operation aten::frobnicate'):
        DescriptorExtractor(model, optimization='openvino', device='cpu')
    assert not list(tmp_path.iterdir())


def test_without_openvino_the_paths_are_not_offered_and_asking_for_one_says_why(
        monkeypatch: pytest.MonkeyPatch) -> None:
    offered = {name: path for name, path in inference_module.OPTIMIZATIONS.items() if name not in OPENVINO_PATHS}
    monkeypatch.setattr(inference_module, 'OPTIMIZATIONS', offered)
    model = build_model(TINY, seed=0)
    for name in OPENVINO_PATHS:
        with pytest.raises(NetworkError, match=f"'{name}' needs the openvino package"):
            DescriptorExtractor(model, optimization=name, device='cpu')
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # nothing else changes: auto still picks a torch path
        assert DescriptorExtractor(model, device='cpu').optimization in offered


@needs_openvino
def test_the_openvino_paths_refuse_another_device() -> None:
    with pytest.raises(NetworkError, match='run on the CPU'):
        inference_module.OPTIMIZATIONS['openvino'](build_model(TINY, seed=0).to('meta'))


# Run in a child process: a regression kills the process (SIGSEGV), which must not take the suite with it.
_SIGNAL_AFTER_EXTRACTORS = """
import gc, os, signal, sys
from fe_fusion_vpr_ros.network.inference import DescriptorExtractor
first = DescriptorExtractor.from_checkpoint(sys.argv[1], device='cpu', optimization='openvino')
second = DescriptorExtractor.from_checkpoint(sys.argv[1], device='cpu', optimization='openvino_bf16')
first.warm_up(); second.warm_up(batch_size=2)
del first; gc.collect()  # freed in the order they were made, as a test run's objects are
del second; gc.collect()
received = []
signal.signal(signal.SIGINT, lambda number, frame: received.append(number))
os.kill(os.getpid(), signal.SIGINT)  # Python runs its handlers on the alternate signal stack
print('handled', received == [signal.SIGINT])
"""


@needs_openvino
def test_signals_are_still_handled_after_openvino_extractors_are_freed(
        model: FEFusionNet, cache_dir: Path, tmp_path: Path) -> None:
    """One OpenVINO Core per process: the CPU plugin of each Core swaps the thread's signal stack,
    and Cores freed out of order left a freed one in place (the next SIGINT was a SIGSEGV)."""
    save_checkpoint(tmp_path / 'model.pt', model)
    done = subprocess.run([sys.executable, '-X', 'faulthandler', '-c', _SIGNAL_AFTER_EXTRACTORS,
                           str(tmp_path / 'model.pt')], capture_output=True, text=True, timeout=300, check=False,
                          env={**os.environ, runtime_export.CACHE_ENV: str(cache_dir)})
    assert done.returncode == 0 and done.stdout.strip() == 'handled True', (done.returncode, done.stderr[-2000:])
    assert runtime_export.shared_core() is runtime_export.shared_core()
