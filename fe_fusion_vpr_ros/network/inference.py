"""Running the network: device choice, the inference paths, and batch inference.

One code path for every device: :class:`DescriptorExtractor` puts the model on CUDA when
available, else the CPU, and runs it through one of the :data:`OPTIMIZATIONS`. They
compute the same function; they differ in how, and so in speed, start-up cost, what they
need installed and how close their descriptors stay to the reference:

- ``eager``: the plain fp32 module. The reference every other path is tested against,
  and the only one on CUDA.
- ``fp32_frozen``: ``torch.jit.trace`` + ``torch.jit.optimize_for_inference`` (freezing,
  conv-BatchNorm folding, oneDNN layouts), fp32 throughout: eager's descriptors up to float
  rounding, for a trace per input shape at start-up.
- ``bf16_frozen``: the convolutional part (TSFE-Net + MSF-Net, nearly all of the FLOPs)
  traced and frozen under bfloat16 autocast with channels-last layout (conv-BN folded in
  fp32, then cast); NetVLAD, the normalizations and DRW-Net stay fp32, where the softmax
  and the sums need the precision. It pays only on CPUs with bf16 matrix units (AMX or
  AVX512-BF16): elsewhere torch emulates bf16 and it is several times slower than eager.
  bf16 keeps 8 mantissa bits, so the local features move by about a percent and NetVLAD's
  sharp soft-assignment and intra-normalization turn that into descriptors measurably
  off eager's (a cosine a little below 1): close enough to retrieve the same places.
- ``openvino`` and ``openvino_bf16`` (only where the optional ``openvino`` package is
  installed): the network exported to OpenVINO once per model fingerprint, input size and
  versions and cached on disk (:mod:`fe_fusion_vpr_ros.network.runtime_export`; directory
  ``$FE_FUSION_VPR_CACHE_DIR``, default ``~/.cache/fe_fusion_vpr_ros``), run by OpenVINO's
  CPU plugin. ``openvino`` is fp32 (eager's descriptors up to float rounding);
  ``openvino_bf16`` runs the backbone in bf16 and the aggregation in fp32, like
  ``bf16_frozen``. Both run a checkpoint's PCA-whitening on OpenVINO too, with int8
  weights (:meth:`DescriptorExtractor.project`): the product reads the whole matrix per
  keyframe, so quarter-size weights make it several times faster, at a cosine to the fp32
  projection within 1e-4 (the torch paths project in fp32). The price is the export on
  the first use of a model (seconds); later starts read the cache. CPU only. Its thread
  pool also suffers far less than torch's OpenMP one when other processes load the cores.

``auto`` (:func:`select_optimization`) takes the fastest path that gives users what the
fp32 reference gives them (the demo's Recall@N and F1-max) with descriptors within
``bf16_frozen``'s distance of eager's: ``bf16_frozen`` on CPUs with bf16 units; on the
others ``openvino`` where it is installed (faster than the torch fp32 paths with the same
descriptors), else ``fp32_frozen``; and ``eager`` on CUDA (not measured: the project
machines have no GPU). ``openvino_bf16`` is the fastest path on a CPU with bf16 units but
is not ``auto``'s choice: OpenVINO also runs the attention's reductions, elementwise ops
and upsampling in bf16, and although its descriptors are as close to eager's as
``bf16_frozen``'s, a query the fp32 paths retrieve can be lost; ask for it where the
speed matters more. A map and its queries should come from the same path
(:attr:`DescriptorExtractor.optimization`) when the last digits of a similarity matter;
pass ``optimization='fp32_frozen'`` (or ``'openvino'``) for results reproducible across
CPUs.

``torch.compile`` is not offered: with bf16 autocast it lands between ``bf16_frozen`` and
``openvino_bf16``, but it compiles for a long time on first use and needs a C++ compiler
at run time. It is the torch way forward once ``torch.jit``, deprecated in torch 2.13, goes
(``bench/bench_network.py --compile`` measures it).

The figures behind these choices, per path and CPU, with the commands that made them:
``bench/results/bench_network.md`` (a Xeon with AMX), ``bench/results/bench_network_avx2.md``
(an AVX2-only EPYC), ``bench/results/bench_network_epyc_bf16.md`` (an EPYC with
AVX512-BF16), ``bench/results/bench_pipeline.md`` (the int8 projection) and
``bench/results/bench_demo_paths.md`` / ``bench_demo_paths_epyc_bf16.md`` (the demo's recall
on each path).

Traced and compiled graphs are specialized to an input shape, so each path keeps a small
cache keyed by (batch, height, width); batch inference should use one batch size.
"""
from __future__ import annotations

import copy
import functools
import os
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from fe_fusion_vpr_ros.network.checkpoint import load_checkpoint
from fe_fusion_vpr_ros.network.config import ModelConfig
from fe_fusion_vpr_ros.network.errors import NetworkError
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.parts import Backbone
from fe_fusion_vpr_ros.network.pca import PCAWhitening
from fe_fusion_vpr_ros.network.runtime_export import (
    OpenVINONetwork,
    compile_projection,
    load_or_export,
    openvino_installed,
)

__all__ = ['OPENVINO_PATHS', 'OPTIMIZATIONS', 'DescriptorExtractor', 'cpu_has_bf16_units', 'select_device',
           'select_optimization']

Runner = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
_TRACE_CACHE_SIZE = 4


def select_device(device: str | torch.device | None = None) -> torch.device:
    """``device`` when given, else CUDA when available, else the CPU."""
    if device is not None:
        return torch.device(device)
    return torch.device('cuda' if torch.cuda.is_available() else 'cpu')


def cpu_has_bf16_units() -> bool:
    """Whether this CPU runs bf16 convolutions natively (AMX tiles or AVX512-BF16)."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
                and (torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()))


def select_optimization(device: torch.device) -> str:
    """The ``auto`` choice for ``device`` (see the module docstring)."""
    if device.type != 'cpu':
        return 'eager'
    if cpu_has_bf16_units():
        return 'bf16_frozen'
    return 'openvino' if 'openvino' in OPTIMIZATIONS else 'fp32_frozen'


class _ShapeCache:
    """Traced callables per input shape, least recently used evicted first."""

    def __init__(self, build: Callable[[torch.Tensor, torch.Tensor], Callable[..., object]]) -> None:
        self._build = build
        self._entries: OrderedDict[tuple[int, ...], Callable[..., object]] = OrderedDict()

    def __call__(self, frame: torch.Tensor, events: torch.Tensor) -> object:
        key = (frame.shape[0], *frame.shape[2:])
        if key not in self._entries:
            with warnings.catch_warnings():
                # Tracing warns about shape-dependent Python values (intended: one graph per
                # shape), and torch 2.13 marks torch.jit deprecated in favour of torch.compile,
                # which compiles for long on first use (bench/results/bench_network.md).
                warnings.simplefilter('ignore', torch.jit.TracerWarning)
                warnings.simplefilter('ignore', DeprecationWarning)
                self._entries[key] = self._build(frame, events)
            if len(self._entries) > _TRACE_CACHE_SIZE:
                self._entries.popitem(last=False)
        self._entries.move_to_end(key)
        return self._entries[key](frame, events)


def _eager(model: FEFusionNet) -> Runner:
    return model


def _fp32_frozen(model: FEFusionNet) -> Runner:
    def build(frame: torch.Tensor, events: torch.Tensor) -> Callable[..., object]:
        traced = torch.jit.trace(model, (frame, events), check_trace=False)
        return torch.jit.optimize_for_inference(traced)
    return _ShapeCache(build)  # type: ignore[return-value]


def _bf16_frozen(model: FEFusionNet) -> Runner:
    # Traced under autocast: BatchNorm is folded into the fp32 weights first, which are then
    # cast to bf16 once (more accurate than folding in bf16); the graph runs channels-last.
    backbone = Backbone(copy.deepcopy(model)).eval().to(memory_format=torch.channels_last)
    backbone.requires_grad_(False)
    autocast = functools.partial(torch.autocast, 'cpu', dtype=torch.bfloat16)

    def build(frame: torch.Tensor, events: torch.Tensor) -> Callable[..., object]:
        with autocast():
            return torch.jit.freeze(torch.jit.trace(backbone, (frame, events), check_trace=False))

    traced_backbone = _ShapeCache(build)

    def run(frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
        with autocast():
            maps = traced_backbone(frame.contiguous(memory_format=torch.channels_last),
                                   events.contiguous(memory_format=torch.channels_last))
        return model.aggregate([m.float().contiguous() for m in maps])[0]  # type: ignore[union-attr]
    return run


def _openvino(precision: str) -> Callable[[FEFusionNet], Runner]:
    """The builder of an OpenVINO path whose backbone runs at ``precision`` (``f32``, ``bf16``)."""
    def build_path(model: FEFusionNet) -> Runner:
        if any(p.device.type != 'cpu' for p in model.parameters()):
            msg = 'the openvino inference paths run on the CPU; pass device="cpu"'
            raise NetworkError(msg)
        exports: dict[tuple[int, int], OpenVINONetwork] = {}

        def network(height: int, width: int) -> OpenVINONetwork:
            if (height, width) not in exports:
                exports[height, width] = load_or_export(model, height, width)
            return exports[height, width]

        # Export (or read the cache) now, so a failure shows when the extractor is made.
        network(model.config.input.height, model.config.input.width)

        def build(frame: torch.Tensor, events: torch.Tensor) -> Runner:
            # Threads follow torch's setting, so one knob (torch_threads) sets every path.
            run = network(*frame.shape[2:]).compile(frame.shape[0], precision, torch.get_num_threads())
            return lambda f, e: torch.from_numpy(run(f.numpy(), e.numpy()))
        return _ShapeCache(build)  # type: ignore[return-value]
    return build_path


#: Paths that need the optional ``openvino`` package (offered only where it is installed).
OPENVINO_PATHS = ('openvino', 'openvino_bf16')

#: Inference path name -> builder taking the eval-mode model (already on its device).
OPTIMIZATIONS: dict[str, Callable[[FEFusionNet], Runner]] = {
    'bf16_frozen': _bf16_frozen,
    'eager': _eager,
    'fp32_frozen': _fp32_frozen,
}
if openvino_installed():
    OPTIMIZATIONS.update(zip(OPENVINO_PATHS, (_openvino('f32'), _openvino('bf16')), strict=True))


class DescriptorExtractor:
    """Descriptors from normalized (frame, events) tensors, optionally PCA-whitened.

    The model is moved to the device and put in eval mode. Traced paths capture the
    weights when they first see an input shape (``bf16_frozen`` copies them at
    construction; the ``openvino`` paths export the configured input size at construction
    and other sizes when first seen): after further training, make a new extractor.
    """

    def __init__(self, model: FEFusionNet, *, pca: PCAWhitening | None = None,
                 device: str | torch.device | None = None, optimization: str = 'auto',
                 fingerprint: str | None = None, metadata: dict[str, Any] | None = None) -> None:
        self.device = select_device(device)
        #: The checkpoint's metadata (``trained``, training data and figures); empty for a bare model.
        self.metadata: dict[str, Any] = dict(metadata or {})
        name = select_optimization(self.device) if optimization == 'auto' else optimization
        if name in OPENVINO_PATHS and name not in OPTIMIZATIONS:
            msg = f'inference optimization {name!r} needs the openvino package (pip install openvino)'
            raise NetworkError(msg)
        if name not in OPTIMIZATIONS:
            msg = f'unknown inference optimization {optimization!r}; expected auto or one of {sorted(OPTIMIZATIONS)}'
            raise NetworkError(msg)
        self.model = model.to(self.device).eval()
        self.optimization = name
        self.pca = pca
        self.fingerprint = fingerprint
        self._run = OPTIMIZATIONS[name](self.model)
        self._compiled_projection: tuple[PCAWhitening, Callable[[np.ndarray], np.ndarray]] | None = None
        if pca is not None and name in OPENVINO_PATHS:
            self._openvino_projection(pca)  # compiled now, so a failure shows here and the first frame is fast

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], *, device: str | torch.device | None = None,
                        optimization: str = 'auto', expected_fingerprint: str | None = None,
                        ) -> DescriptorExtractor:
        """Load a verified checkpoint (with its PCA, if any) and wrap it."""
        target = select_device(device)
        loaded = load_checkpoint(Path(path), device=target, expected_fingerprint=expected_fingerprint)
        return cls(loaded.model, pca=loaded.pca, device=target, optimization=optimization,
                   fingerprint=loaded.fingerprint, metadata=loaded.metadata)

    @property
    def trained(self) -> bool:
        """Whether the checkpoint says its weights were trained (``metadata['trained']``)."""
        return self.metadata.get('trained') is True

    @property
    def config(self) -> ModelConfig:
        """The model's config: input size and the normalization preprocessing must apply."""
        return self.model.config

    def warm_up(self, batch_size: int = 1) -> None:
        """Trace and run once at the configured input size, so the first real frame is fast."""
        height, width = self.config.input.height, self.config.input.width
        self(torch.zeros(batch_size, 1, height, width), torch.zeros(batch_size, 2, height, width))

    @property
    def descriptor_dim(self) -> int:
        """Length of the returned descriptors (after PCA when there is one)."""
        return self.pca.output_dim if self.pca is not None else self.model.descriptor_dim

    @torch.inference_mode()
    def __call__(self, frame: torch.Tensor | np.ndarray, events: torch.Tensor | np.ndarray) -> torch.Tensor:
        """(B, D) float32 CPU descriptors of (B, 1, H, W) frames and (B, 2, H, W) events.

        A single unbatched pair, (1, H, W) and (2, H, W), is accepted as a batch of one.
        """
        frame_t, events_t = self._as_input(frame), self._as_input(events)
        self.model.check_inputs(frame_t, events_t)
        return self.project(self._run(frame_t, events_t).float()).cpu()

    def project(self, descriptors: torch.Tensor) -> torch.Tensor:
        """(B, D) network descriptors PCA-whitened as this path does it (unchanged without PCA).

        Torch paths run :meth:`PCAWhitening.apply` in fp32; the ``openvino`` paths run it on
        OpenVINO with int8 weights (:func:`~fe_fusion_vpr_ros.network.runtime_export.compile_projection`:
        3x faster, cosine about 0.99995 to fp32).
        """
        pca = self.pca
        if pca is None:
            return descriptors
        if self.optimization not in OPENVINO_PATHS:
            return pca.apply(descriptors)
        pca.check_input(descriptors)
        return torch.from_numpy(self._openvino_projection(pca)(descriptors.cpu().numpy()))

    def _openvino_projection(self, pca: PCAWhitening) -> Callable[[np.ndarray], np.ndarray]:
        if self._compiled_projection is None or self._compiled_projection[0] is not pca:
            self._compiled_projection = (pca, compile_projection(pca, torch.get_num_threads()))
        return self._compiled_projection[1]

    def describe_batches(self, pairs: Iterable[tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray]],
                         *, batch_size: int = 8, progress: bool = False) -> np.ndarray:
        """(N, D) float32 descriptors of an iterable of unbatched (frame, events) pairs."""
        if batch_size < 1:
            msg = f'batch_size must be >= 1, got {batch_size}'
            raise NetworkError(msg)
        chunks: list[np.ndarray] = []
        frames: list[torch.Tensor] = []
        events: list[torch.Tensor] = []
        for frame, event_frame in tqdm(pairs, desc='descriptors', unit='frame', disable=not progress):
            frames.append(torch.as_tensor(frame, dtype=torch.float32))
            events.append(torch.as_tensor(event_frame, dtype=torch.float32))
            if len(frames) == batch_size:
                chunks.append(self(torch.stack(frames), torch.stack(events)).numpy())
                frames, events = [], []
        if frames:
            chunks.append(self(torch.stack(frames), torch.stack(events)).numpy())
        if not chunks:
            return np.zeros((0, self.descriptor_dim), dtype=np.float32)
        return np.concatenate(chunks)

    def _as_input(self, value: torch.Tensor | np.ndarray) -> torch.Tensor:
        tensor = torch.as_tensor(value)
        if not tensor.is_floating_point():
            tensor = tensor.float()
        if tensor.ndim == 3:
            tensor = tensor.unsqueeze(0)
        return tensor.to(self.device, dtype=torch.float32)
