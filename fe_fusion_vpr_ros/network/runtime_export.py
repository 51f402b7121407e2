"""OpenVINO export of the network, cached on disk, for the ``openvino`` inference paths.

:func:`load_or_export` converts a model with ``openvino.convert_model`` into two OpenVINO
models, :class:`~fe_fusion_vpr_ros.network.parts.Backbone` and
:class:`~fe_fusion_vpr_ros.network.parts.Aggregation` (so that the backbone can be compiled
for bfloat16 while NetVLAD stays fp32), with the spatial size fixed and the batch left
dynamic, and keeps them in one file in the cache directory:

- ``$FE_FUSION_VPR_CACHE_DIR`` when set (:data:`CACHE_ENV`), else
  ``$XDG_CACHE_HOME/fe_fusion_vpr_ros``, else ``~/.cache/fe_fusion_vpr_ros``;
- named by the key: the model fingerprint (:func:`model_fingerprint` of the weights being
  exported, so a model changed after loading never meets an export of its old weights),
  the input size, and the versions of OpenVINO, torch and this file format;
- written with :func:`atomic_write_bytes`; the header repeats the key and a SHA-256 of the
  payload, so a truncated, corrupt or foreign file is detected, exported again and replaced;
- the newest :data:`CACHE_KEEP` exports are kept (about 80 MiB each for the full network).

Converting the full network takes 5-20 s on the 2-core development machine (tracing);
reading a cached export and compiling it about 0.5 s. A cache directory that cannot be
written costs only the re-export on the next start (a warning says so); a failed
conversion or compilation raises :class:`NetworkError` naming the cause.

:func:`compile_projection` runs a checkpoint's PCA-whitening on the same runtime with
int8 weights (see its docstring); it is built in memory, not cached.

Requires the optional ``openvino`` package; :func:`openvino_installed` says whether it is there
without importing it (the import takes about 0.3 s and happens on first use).

Every model is read and compiled by one ``openvino.Core`` kept for the life of the process
(:func:`shared_core`). OpenVINO's CPU plugin (2026.5), when a Core first loads it, installs
an alternate signal stack of its own on the calling thread (``sigaltstack``), keeping the one
it replaced, and when that Core is destroyed, frees its stack and reinstates the kept one.
With two Cores alive at once and destroyed in the order they were made, the thread is left
with the first plugin's freed stack as its signal stack; the next signal whose handler runs
on the alternate stack (Python installs its handlers, SIGINT and SIGTERM included, with
``SA_ONSTACK``; so does :mod:`faulthandler`) then kills the process with a SIGSEGV
(``si_code`` SI_KERNEL: the kernel could not write the signal frame), inside ``os.kill`` or
wherever the signal arrives. A Core per compilation did exactly that to the training tests'
Ctrl-C checks. Code sharing a process with these paths should not make Cores of its own
either, or should keep them alive until exit.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import struct
import tempfile
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fe_fusion_vpr_ros.atomic import atomic_write_bytes
from fe_fusion_vpr_ros.errors import AtomicWriteError
from fe_fusion_vpr_ros.network.checkpoint import model_fingerprint
from fe_fusion_vpr_ros.network.errors import NetworkError
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.parts import Aggregation, Backbone
from fe_fusion_vpr_ros.network.pca import PCAWhitening

__all__ = ['CACHE_ENV', 'CACHE_KEEP', 'OpenVINONetwork', 'cache_directory', 'compile_projection', 'load_or_export',
           'openvino_installed', 'shared_core']

#: Environment variable naming the cache directory (overrides the XDG default).
CACHE_ENV = 'FE_FUSION_VPR_CACHE_DIR'
#: Exports kept in the cache directory; older ones are deleted when a new one is written.
CACHE_KEEP = 8
_FORMAT_VERSION = 1  # bump when the exported graph or the file layout changes
_MAGIC = b'FEFVPR-OPENVINO\n'
_SUFFIX = '.ovnet'
_PARTS = ('backbone', 'aggregation')


def openvino_installed() -> bool:
    """Whether the ``openvino`` package can be found (not imported: that happens on first use)."""
    try:
        return importlib.util.find_spec('openvino') is not None
    except (ImportError, ValueError):  # an import hook refusing it, or a half-imported module
        return False


def _openvino() -> Any:
    try:
        import openvino  # optional, and 0.3 s to import: only on first use
    except ImportError as err:
        msg = f'the openvino inference paths need the openvino package (pip install openvino): {err}'
        raise NetworkError(msg) from err
    return openvino


_core_lock = threading.Lock()
_core: Any = None


def shared_core() -> Any:
    """The process's one ``openvino.Core``, made on first use and never destroyed (see the module docstring)."""
    global _core
    with _core_lock:
        if _core is None:
            _core = _openvino().Core()
        return _core


def cache_directory() -> Path:
    """Where exports are cached: ``$FE_FUSION_VPR_CACHE_DIR``, else the XDG cache directory."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override).expanduser()
    base = os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache'
    return Path(base) / 'fe_fusion_vpr_ros'


@dataclass
class OpenVINONetwork:
    """The two OpenVINO models of one network at one input size, batch dynamic."""

    backbone: Any  # openvino.Model, inputs (?, 1, H, W) and (?, 2, H, W)
    aggregation: Any  # openvino.Model, one input per backbone output
    #: The cache file it was read from or written to.
    path: Path
    #: True when this call converted the model, False when it came from the cache.
    exported: bool

    def compile(self, batch: int, precision: str, threads: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """A function (frame, events) -> (batch, D) float32 descriptors, for one batch size.

        The backbone runs at ``precision`` (``f32`` or ``bf16``, OpenVINO's inference precision
        hint), the aggregation always in fp32. Calls are serialized: an OpenVINO infer request
        is not reentrant.
        """
        backbone, aggregation = self.backbone.clone(), self.aggregation.clone()
        shape = backbone.inputs[0].get_partial_shape()
        height, width = shape[2].get_length(), shape[3].get_length()
        backbone.reshape({backbone.inputs[0]: [batch, 1, height, width],
                          backbone.inputs[1]: [batch, 2, height, width]})
        aggregation.reshape({port: result.get_partial_shape()
                             for port, result in zip(aggregation.inputs, backbone.outputs, strict=True)})
        try:
            backbone_request = _compile_latency(backbone, precision, threads).create_infer_request()
            aggregation_request = _compile_latency(aggregation, 'f32', threads).create_infer_request()
        except RuntimeError as err:
            msg = f'OpenVINO could not compile {self.path.name} for batch {batch} at {precision}: {err}'
            raise NetworkError(msg) from err
        for index in range(len(aggregation.inputs)):
            # The aggregation reads the backbone's output buffers in place: no copy between the two.
            aggregation_request.set_input_tensor(index, backbone_request.get_output_tensor(index))
        lock = threading.Lock()

        def run(frame: np.ndarray, events: np.ndarray) -> np.ndarray:
            with lock:
                backbone_request.infer([np.ascontiguousarray(frame), np.ascontiguousarray(events)])
                aggregation_request.infer()
                # A copy: the request reuses its output buffer on the next call.
                return aggregation_request.get_output_tensor(0).data.copy()
        return run


def _compile_latency(model: Any, precision: str, threads: int) -> Any:
    """``model`` compiled for the CPU: one stream, ``threads`` threads on one request (batch 1: the live case)."""
    return shared_core().compile_model(model, 'CPU', {'INFERENCE_PRECISION_HINT': precision,
                                                      'PERFORMANCE_HINT': 'LATENCY',
                                                      'INFERENCE_NUM_THREADS': threads})


def compile_projection(pca: PCAWhitening, threads: int) -> Callable[[np.ndarray], np.ndarray]:
    """A function (B, input_dim) -> (B, output_dim) float32 computing ``pca.apply`` with int8 weights.

    At batch 1 the projection is a matrix-vector product: it reads the whole matrix once per
    descriptor and is bound by memory bandwidth, not arithmetic (32768 -> 4096 is a 512 MiB
    fp32 matrix: 34 ms in torch on the 2-core AVX2 development machine). Stored as int8 with
    one symmetric scale per output row (``round(row / s)``, ``s = max|row| / 127``), it is a
    quarter of the bytes, and OpenVINO's CPU plugin fuses the Convert/Multiply decompression
    into the matrix product: 9-11 ms there. Per-row scales keep whitening's very different row
    norms exact up to rounding; the L2-normalized outputs have a cosine similarity of about
    0.99995 to the fp32 projection's (``test/test_network_runtime.py`` bounds it; bf16
    network paths are at about 0.99). Quantizing here takes about 2 s for 4096 x 32768, once per
    extractor.
    NNCF's ``compress_weights`` makes the same int8_sym graph, but imports in 2.8 s and
    compresses in 3 s, at every start: not worth a dependency for six lines.
    """
    ov = _openvino()
    from openvino import opset13 as ops
    matrix = pca.matrix.detach().cpu().numpy().astype(np.float32, copy=False)
    bias = pca.bias.detach().cpu().numpy().astype(np.float32, copy=False)
    peaks = np.abs(matrix).max(axis=1, keepdims=True)
    scales = np.where(peaks > 0, peaks / 127, 1).astype(np.float32)
    quantized = np.empty(matrix.shape, dtype=np.int8)
    np.rint(matrix / scales, out=quantized, casting='unsafe')
    descriptors = ops.parameter([-1, pca.input_dim], np.float32, name='descriptors')
    weights = ops.multiply(ops.convert(ops.constant(quantized), np.float32), ops.constant(scales))
    projected = ops.add(ops.matmul(descriptors, weights, transpose_a=False, transpose_b=True),
                        ops.constant(bias[None]))
    # eps_mode max with 1e-12: torch.nn.functional.normalize's definition.
    normalized = ops.normalize_l2(projected, ops.constant(np.array([1], dtype=np.int64)), 1e-12, 'max')
    try:
        request = _compile_latency(ov.Model([normalized], [descriptors], 'pca_whitening'), 'f32',
                                   threads).create_infer_request()
    except RuntimeError as err:
        msg = f'OpenVINO could not compile the PCA-whitening ({pca.input_dim} -> {pca.output_dim}): {err}'
        raise NetworkError(msg) from err
    lock = threading.Lock()

    def run(values: np.ndarray) -> np.ndarray:
        with lock:  # an infer request is not reentrant
            request.infer([np.ascontiguousarray(values, dtype=np.float32)])
            return request.get_output_tensor(0).data.copy()
    return run


def load_or_export(model: FEFusionNet, height: int, width: int, *,
                   cache_dir: str | os.PathLike[str] | None = None) -> OpenVINONetwork:
    """The cached export of ``model`` at ``height`` x ``width``, converting it if absent or stale."""
    ov = _openvino()
    directory = Path(cache_dir) if cache_dir is not None else cache_directory()
    key = {'format': _FORMAT_VERSION, 'fingerprint': model_fingerprint(model.config, model.state_dict()),
           'input_size': [height, width], 'openvino': ov.get_version(), 'torch': torch.__version__}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    path = directory / f'{key["fingerprint"][:16]}-{height}x{width}-{digest[:16]}{_SUFFIX}'
    cached = _read(ov, path, key)
    if cached is not None:
        return OpenVINONetwork(*cached, path=path, exported=False)
    backbone, aggregation = _convert(ov, model, height, width)
    try:
        atomic_write_bytes(path, _pack(ov, key, backbone, aggregation))
        _evict(directory, keep=path)
    except (OSError, AtomicWriteError) as err:
        warnings.warn(f'cannot cache the OpenVINO export in {directory} ({err}); it will be converted again '
                      f'next time (set {CACHE_ENV} to a writable directory)', RuntimeWarning, stacklevel=2)
    return OpenVINONetwork(backbone, aggregation, path=path, exported=True)


def _convert(ov: Any, model: FEFusionNet, height: int, width: int) -> tuple[Any, Any]:
    frame, events = torch.zeros(1, 1, height, width), torch.zeros(1, 2, height, width)
    backbone_module, aggregation_module = Backbone(model).eval(), Aggregation(model).eval()
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # Tracing warns about shape-dependent Python values and torch.jit's deprecation
            # (see inference._ShapeCache); the graph is fixed to this input size on purpose.
            warnings.simplefilter('ignore', torch.jit.TracerWarning)
            warnings.simplefilter('ignore', DeprecationWarning)
            maps = backbone_module(frame, events)
            backbone = ov.convert_model(backbone_module, example_input=(frame, events))
            aggregation = ov.convert_model(aggregation_module, example_input=maps)
        backbone.reshape({backbone.inputs[0]: [-1, 1, height, width], backbone.inputs[1]: [-1, 2, height, width]})
        aggregation.reshape({port: [-1, *m.shape[1:]] for port, m in zip(aggregation.inputs, maps, strict=True)})
    except Exception as err:  # the converter raises plain RuntimeErrors (and others) from C++
        msg = f'OpenVINO export of the network at {height}x{width} failed: {type(err).__name__}: {err}'
        raise NetworkError(msg) from err
    return backbone, aggregation


def _pack(ov: Any, key: dict[str, Any], backbone: Any, aggregation: Any) -> bytes:
    """Magic, 8-byte header length, JSON header (key, part sizes, payload SHA-256), payload."""
    blobs: list[bytes] = []
    sizes: dict[str, list[int]] = {}
    with tempfile.TemporaryDirectory(prefix='fe_fusion_vpr_openvino-') as scratch:
        for name, part in zip(_PARTS, (backbone, aggregation), strict=True):
            xml = Path(scratch) / f'{name}.xml'
            # fp32 weights: save_model's default fp16 compression would change the descriptors.
            ov.save_model(part, xml, compress_to_fp16=False)
            pair = [xml.read_bytes(), xml.with_suffix('.bin').read_bytes()]
            sizes[name] = [len(blob) for blob in pair]
            blobs += pair
    payload = b''.join(blobs)
    header = json.dumps({'key': key, 'parts': sizes, 'sha256': hashlib.sha256(payload).hexdigest()},
                        sort_keys=True).encode()
    return _MAGIC + struct.pack('<Q', len(header)) + header + payload


def _read(ov: Any, path: Path, key: dict[str, Any]) -> tuple[Any, Any] | None:
    """The two models from a cache file whose header matches ``key``; None when absent or unusable."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    start = len(_MAGIC) + 8
    try:
        if not data.startswith(_MAGIC):
            return None
        (header_size,) = struct.unpack_from('<Q', data, len(_MAGIC))
        header = json.loads(data[start:start + header_size])
        payload = memoryview(data)[start + header_size:]
        if header['key'] != key or hashlib.sha256(payload).hexdigest() != header['sha256']:
            return None
        models, offset, core = [], 0, shared_core()
        for name in _PARTS:
            xml_size, bin_size = header['parts'][name]
            xml = bytes(payload[offset:offset + xml_size])
            weights = np.frombuffer(payload, dtype=np.uint8, count=bin_size, offset=offset + xml_size)
            models.append(core.read_model(xml, ov.Tensor(weights)))  # Tensor copies: models outlive data
            offset += xml_size + bin_size
    except (ValueError, KeyError, TypeError, IndexError, struct.error, RuntimeError):
        # A truncated, corrupt or foreign file (OpenVINO raises RuntimeError): exported again.
        return None
    return models[0], models[1]


def _evict(directory: Path, keep: Path) -> None:
    """Delete all but the :data:`CACHE_KEEP` newest exports (never ``keep``, the one just written)."""
    ages: dict[Path, int] = {}
    for path in directory.glob(f'*{_SUFFIX}'):
        try:
            ages[path] = path.stat().st_mtime_ns
        except FileNotFoundError:  # evicted meanwhile by another process
            continue
    for old in sorted(ages, key=ages.__getitem__, reverse=True)[CACHE_KEEP:]:
        if old != keep:
            old.unlink(missing_ok=True)
