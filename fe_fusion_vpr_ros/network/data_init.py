"""Data-dependent initialization of the ResNet convolutions from the network's own inputs.

On a CPU budget only NetVLAD and DRW-Net train, so the encoders keep whatever weights they
start with; Kaiming-random filters carry no structure of the images they will see. This
sets them from data instead, layer by layer in forward order (Krähenbühl et al. 2016,
"Data-dependent initializations of CNNs"; PCANet, Chan et al. 2015): each convolution's
input is computed on a sample batch through the layers already initialized below it, its
input patches (the convolution's own window, stride and padding) are sampled, and its
filters become

- ``pca``: the leading principal directions of those patches (faiss ``PCAMatrix``); a layer
  with more filters than its patches have dimensions (the frame stem: 64 filters over 7 x 7
  pixels) gets the negations of the leading directions for the rest, so that after the ReLU
  both half-waves of those directions survive (and, past twice the rank of the patches, as
  on a tiny input's coarsest stage, random mixes of the directions);
- ``kmeans``: spherical k-means centroids (faiss ``Kmeans``) of the PCA-whitened patches
  (eigenvalues regularized by a tenth of their mean), mapped back to pixel space, as in
  Coates and Ng's single-layer networks.

BatchNorm is set from the same batch (weight 1, bias 0; the network is used in eval mode,
where its running statistics are what it applies): with ``whiten`` (the default) each
channel's own mean and variance, so every channel starts zero-mean with unit variance on the
sample images and the PCA filters whiten their patches; without, each channel's mean but
one variance for the layer (the mean of its channels'), so the layer keeps unit variance on
average while its channels keep the patches' spectrum (leading directions stronger, as a
random filter's response to natural images is).

Residual blocks: the first convolution and the projection shortcut are set from data; the
last convolution of the branch too, but its BatchNorm weight is set so that the
branch's output has ``residual_scale`` times the per-channel standard deviation of the
shortcut's, so a block starts near the identity (0: exactly the identity, as in Goyal et
al.'s zero-initialized residual). The encoders' output BatchNorm is set to normalize its
input on the batch.

CBAM attention (``attention``): random attention weights gate next to nothing while the
activations are as small as Kaiming-random encoders make them (every gate near 0.5, spread
0.005-0.05 on the demo's frames), but once the activations have unit variance they swing the
gates over 0-1 (channel gates' spread 0.4-0.5), so random, image-dependent masks would decide
which channels and pixels pass. ``neutral`` (the default) zeroes the last layer of each
block's channel MLP and its spatial convolution, so every gate starts at exactly 0.5 (a
constant scale, trainable from there), the attention analogue of a residual block starting
at the identity; ``random`` keeps their weights.

``scope``: ``encoders`` sets the two TSFE-Net stems (conv1 and conv2_x of each modality);
``backbone`` also MSF-Net's conv4_x, conv5_x and lateral branches. NetVLAD is not touched:
fit its centroids afterwards (:func:`~fe_fusion_vpr_ros.network.initialize_netvlad`), since
they must sit where the new features are.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import faiss
import numpy as np
import torch
from torch import nn
from torch.nn.functional import unfold

from fe_fusion_vpr_ros.network.attention import CBAM
from fe_fusion_vpr_ros.network.errors import NetworkError
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.resnet_blocks import BasicBlock

__all__ = ['INIT_ATTENTION', 'INIT_METHODS', 'INIT_SCOPES', 'RANDOM_ENCODERS', 'EncoderInitReport', 'LayerInit',
           'initialize_encoders']

#: The ``encoder_init`` metadata of a network whose encoders kept their random initialization.
RANDOM_ENCODERS: dict[str, Any] = {'encoders': 'random'}

_WHITENING_EPSILON = 0.1  # times the mean eigenvalue, added before whitening (k-means)
# _PCA_THREADS: faiss runs on the calling thread alone here. A layer's PCA and k-means are
# small (thousands of patches of at most a few thousand values), and an OpenMP team on a
# loaded CPU waits for cores: measured 3.4 s instead of 0.40 s for one 6144 x 576 PCA on two
# busy cores (the same reason as PlaceDatabase's small searches).
_KMEANS_ITERATIONS = 25


@dataclass(frozen=True)
class LayerInit:
    """One convolution set from data: its patches and how much of their variance its filters keep."""

    name: str
    patches: int
    dimension: int  # values per patch: in_channels x kernel height x kernel width
    filters: int
    explained_variance: float  # fraction of the patches' variance in the span of the filters


@dataclass(frozen=True)
class EncoderInitReport:
    """What :func:`initialize_encoders` did, for the log and the checkpoint metadata."""

    method: str
    scope: str
    whiten: bool
    attention: str
    seed: int
    images: int
    residual_scale: float
    patches_per_image: int
    layers: tuple[LayerInit, ...]
    cpu_seconds: float

    def metadata(self) -> dict[str, Any]:
        """A plain-JSON summary (no per-layer rows) for a checkpoint's metadata."""
        summary = asdict(self)
        summary['layers'] = len(self.layers)
        summary['cpu_seconds'] = round(self.cpu_seconds, 1)
        return {'encoders': 'data', **summary}


class _Captured(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised by a pre-hook to stop the forward pass once a module's input is captured."""


Batches = Iterable[tuple[torch.Tensor, torch.Tensor]]


def _pca_filters(patches: np.ndarray, count: int, seed: int) -> tuple[np.ndarray, float]:
    """(count, D) filters: leading principal directions, then their negations, then random mixes of them."""
    directions, eigenvalues = _principal_directions(patches)
    kept = min(count, len(directions))
    parts = [directions[:kept], -directions[:min(count - kept, kept)]]
    missing = count - kept - len(parts[1])
    if missing > 0:  # fewer patches than half the filters (tiny inputs): random directions in their span
        mixes = np.random.default_rng(seed).standard_normal((missing, kept)) @ directions[:kept]
        parts.append(mixes / np.linalg.norm(mixes, axis=1, keepdims=True))
    filters = np.concatenate(parts).astype(np.float32)
    return filters, float(eigenvalues[:kept].sum() / max(eigenvalues.sum(), 1e-30))


def _kmeans_filters(patches: np.ndarray, count: int, seed: int) -> tuple[np.ndarray, float]:
    """(count, D) filters: spherical k-means centroids of the whitened patches, in pixel space."""
    directions, eigenvalues = _principal_directions(patches)
    scale = 1.0 / np.sqrt(np.maximum(eigenvalues, 0.0) + _WHITENING_EPSILON * max(eigenvalues.mean(), 1e-30))
    whitening = (directions * scale[:, None]).astype(np.float32)  # (D, D): rows project and whiten
    whitened = (patches - patches.mean(axis=0)) @ whitening.T
    whitened /= np.maximum(np.linalg.norm(whitened, axis=1, keepdims=True), 1e-12)
    kmeans = faiss.Kmeans(whitened.shape[1], count, niter=_KMEANS_ITERATIONS, seed=seed, spherical=True,
                          verbose=False, min_points_per_centroid=1, max_points_per_centroid=100_000)
    kmeans.train(np.ascontiguousarray(whitened, dtype=np.float32))
    filters = (kmeans.centroids @ whitening).astype(np.float64)
    # The variance of the patches inside the filters' span: sum of y^T G^-1 y, y = F x, G = F F^T
    # (a count x count solve; a QR of the D x count filters costs 30 times more on a busy CPU).
    centered = (patches - patches.mean(axis=0)).astype(np.float64)
    responses = centered @ filters.T
    gram = filters @ filters.T
    gram += 1e-9 * np.trace(gram) / len(gram) * np.eye(len(gram))
    kept = float((responses.T * np.linalg.solve(gram, responses.T)).sum() / max(np.square(centered).sum(), 1e-30))
    return filters.astype(np.float32), kept


#: ``method`` -> filters from (N, D) patches: (filters (count, D), explained variance).
INIT_METHODS: dict[str, Callable[[np.ndarray, int, int], tuple[np.ndarray, float]]] = {
    'pca': _pca_filters,
    'kmeans': _kmeans_filters,
}
#: ``scope`` -> whether MSF-Net is initialized too.
INIT_SCOPES: dict[str, bool] = {'encoders': False, 'backbone': True}
#: ``attention``: what happens to the CBAM blocks in the scope.
INIT_ATTENTION = ('neutral', 'random')


def _principal_directions(patches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The principal directions (rows, by decreasing variance, sign-fixed; at most N of D) and eigenvalues."""
    dimension = patches.shape[1]
    rank = min(dimension, len(patches))  # fewer patches than dimensions: faiss returns that many
    pca = faiss.PCAMatrix(dimension, rank, 0.0, False)
    pca.max_points_per_d = max(1, -(-len(patches) // dimension))  # use every patch
    pca.train(np.ascontiguousarray(patches, dtype=np.float32))
    directions = faiss.vector_to_array(pca.PCAMat)[:rank * dimension].reshape(rank, dimension).copy()
    eigenvalues = np.maximum(faiss.vector_to_array(pca.eigenvalues)[:rank], 0.0)
    # A direction's sign is arbitrary: make its largest entry positive, so a seed gives one answer.
    peaks = directions[np.arange(rank), np.abs(directions).argmax(axis=1)]
    directions *= np.where(peaks < 0, -1.0, 1.0)[:, None]
    return directions.astype(np.float32), eigenvalues.astype(np.float64)


@torch.no_grad()
def initialize_encoders(model: FEFusionNet, batches: Batches, *, method: str = 'pca', scope: str = 'encoders',
                        residual_scale: float = 0.25, whiten: bool = True, attention: str = 'neutral',
                        patches_per_image: int | None = 256, seed: int = 0) -> EncoderInitReport:
    """Set the ResNet convolutions and BatchNorms of ``model`` from ``batches`` (see the module docstring).

    ``batches``: (frame (B, 1, H, W), events (B, 2, H, W)) pairs, normalized as the model's
    input contract says (the images the network will see; a few dozen suffice). It is
    iterated once per layer group, so give a list, not a generator. ``patches_per_image``:
    random patch locations per image and layer (``None``: every location). Deterministic for
    a ``seed``; the global RNG is untouched. Returns what was set, with the CPU time taken.
    Raises :class:`NetworkError` for an unknown method or scope, an empty batch list or a
    negative ``residual_scale``.
    """
    if method not in INIT_METHODS:
        raise NetworkError(f'encoder init: unknown method {method!r}; valid: {", ".join(sorted(INIT_METHODS))}')
    if scope not in INIT_SCOPES:
        raise NetworkError(f'encoder init: unknown scope {scope!r}; valid: {", ".join(sorted(INIT_SCOPES))}')
    if attention not in INIT_ATTENTION:
        raise NetworkError(f'encoder init: unknown attention {attention!r}; valid: {", ".join(INIT_ATTENTION)}')
    if residual_scale < 0:
        raise NetworkError(f'encoder init: residual_scale must be >= 0, got {residual_scale}')
    if patches_per_image is not None and patches_per_image < 1:
        raise NetworkError(f'encoder init: patches_per_image must be >= 1 or None, got {patches_per_image}')
    inputs = list(batches)
    if not inputs or sum(len(frame) for frame, _ in inputs) == 0:
        msg = 'encoder init: no images were given (an empty batch list): it needs sample images of the input'
        raise NetworkError(msg)
    started = time.process_time()
    device = next(model.parameters()).device
    inputs = [(frame.to(device), events.to(device)) for frame, events in inputs]
    fitter = _Fitter(INIT_METHODS[method], patches_per_image, torch.Generator().manual_seed(seed), seed, whiten)
    was_training = model.training
    model.eval()  # BatchNorm applies the running statistics this sets, as in inference
    threads = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)  # per calling thread: see _PCA_THREADS
    try:
        if attention == 'neutral':
            _neutral_attention(model, INIT_SCOPES[scope])
        for name, module in _units(model, INIT_SCOPES[scope]):
            captured = _input_of(model, module, inputs)
            _initialize_unit(name, module, captured, fitter, residual_scale)
    finally:
        faiss.omp_set_num_threads(threads)
        model.train(was_training)
    images = sum(len(frame) for frame, _ in inputs)
    return EncoderInitReport(method, scope, whiten, attention, seed, images, residual_scale, patches_per_image or 0,
                             tuple(fitter.layers), time.process_time() - started)


def _units(model: FEFusionNet, with_msf: bool) -> Iterator[tuple[str, nn.Module]]:
    """(name, module) in forward order: stems, blocks, norms and lateral branches to set."""
    for modality, encoder in model.tsfe.encoders.items():
        prefix = f'tsfe.encoders.{modality}'
        yield f'{prefix}.conv1', encoder.conv1
        for index, block in enumerate(encoder.conv2_x):
            yield f'{prefix}.conv2_x.{index}', block
        yield f'{prefix}.out_norm', encoder.out_norm
    if not with_msf:
        return
    msf = model.msf
    stages = [('conv4_x', msf.conv4_x)] + ([('conv5_x', msf.conv5_x)] if msf.conv5_x is not None else [])
    for stage, blocks in stages:
        for index, block in enumerate(blocks):
            yield f'msf.{stage}.{index}', block
    for lateral in ('m1', 'm2_same', 'm2_up', 'm3_same', 'm3_up'):
        branch = getattr(msf, lateral)
        if branch is not None:
            yield f'msf.{lateral}', branch


def _neutral_attention(model: FEFusionNet, with_msf: bool) -> None:
    """Every CBAM gate in the scope at sigmoid(0) = 0.5: zero last MLP layer and spatial convolution."""
    owners: list[nn.Module] = list(model.tsfe.encoders.values()) + ([model.msf] if with_msf else [])
    for owner in owners:
        for block in (owner.attn1, owner.attn2):
            if isinstance(block, CBAM):
                last = block.channel.mlp[-1]
                last.weight.zero_()
                if last.bias is not None:
                    last.bias.zero_()
                block.spatial.conv.weight.zero_()


def _input_of(model: FEFusionNet, module: nn.Module, inputs: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """``module``'s input on every sample image, the forward pass stopped right there."""
    parts: list[torch.Tensor] = []

    def capture(_: nn.Module, args: tuple[torch.Tensor, ...]) -> None:
        parts.append(args[0].detach().clone())
        raise _Captured

    handle = module.register_forward_pre_hook(capture)
    try:
        for frame, events in inputs:
            try:
                model.local_features(frame, events)
            except _Captured:
                pass
    finally:
        handle.remove()
    return torch.cat(parts)


class _Fitter:
    """Sets one convolution from its input patches and records it."""

    def __init__(self, fit: Callable[[np.ndarray, int, int], tuple[np.ndarray, float]],
                 patches_per_image: int | None, generator: torch.Generator, seed: int, whiten: bool) -> None:
        self.fit, self.patches_per_image, self.generator, self.seed = fit, patches_per_image, generator, seed
        self.whiten = whiten
        self.layers: list[LayerInit] = []

    def __call__(self, name: str, conv: nn.Conv2d, x: torch.Tensor) -> None:
        patches = self._patches(conv, x)
        filters, explained = self.fit(patches, conv.out_channels, self.seed + len(self.layers))
        conv.weight.copy_(torch.from_numpy(filters).reshape(conv.weight.shape).to(conv.weight))
        self.layers.append(LayerInit(name, len(patches), patches.shape[1], conv.out_channels, round(explained, 4)))

    def _patches(self, conv: nn.Conv2d, x: torch.Tensor) -> np.ndarray:
        """(N, C * kh * kw) patches of ``x`` at the convolution's own locations, a sample per image."""
        sampled: list[torch.Tensor] = []
        for image in x:
            columns = unfold(image[None], conv.kernel_size, dilation=conv.dilation, padding=conv.padding,
                             stride=conv.stride)[0].T  # (L, D)
            if self.patches_per_image is not None and self.patches_per_image < len(columns):
                columns = columns[torch.randperm(len(columns), generator=self.generator)[:self.patches_per_image]]
            sampled.append(columns)
        return torch.cat(sampled).cpu().numpy().astype(np.float32)


def _initialize_unit(name: str, module: nn.Module, x: torch.Tensor, fitter: _Fitter, residual_scale: float) -> None:
    if isinstance(module, BasicBlock):
        _initialize_block(name, module, x, fitter, residual_scale)
        return
    layers = list(module.children())
    convs = [layer for layer in layers if isinstance(layer, nn.Conv2d)]
    norm = next(layer for layer in layers if isinstance(layer, nn.BatchNorm2d))
    if convs:  # conv (+ upsampling) + BN + ReLU: a stem or a lateral branch
        fitter(f'{name}.conv', convs[0], x)
        x = convs[0](x)  # nearest upsampling keeps every channel's mean and variance
    _normalize_on(norm, x, fitter.whiten)


def _initialize_block(name: str, block: BasicBlock, x: torch.Tensor, fitter: _Fitter, residual_scale: float) -> None:
    fitter(f'{name}.conv1', block.conv1, x)
    hidden = block.conv1(x)
    _normalize_on(block.bn1, hidden, fitter.whiten)
    hidden = block.relu(block.bn1(hidden))
    if isinstance(block.shortcut, nn.Sequential):
        projection, norm = block.shortcut[0], block.shortcut[1]
        fitter(f'{name}.shortcut', projection, x)
        _normalize_on(norm, projection(x), fitter.whiten)
    shortcut = block.shortcut(x)
    fitter(f'{name}.conv2', block.conv2, hidden)
    _normalize_on(block.bn2, block.conv2(hidden), fitter.whiten)
    block.bn2.weight.copy_(residual_scale * shortcut.std(dim=(0, 2, 3)))


def _normalize_on(norm: nn.BatchNorm2d, x: torch.Tensor, per_channel: bool) -> None:
    """BatchNorm that centers each channel of ``x`` and gives it unit variance (``per_channel``) or the layer."""
    norm.running_mean.copy_(x.mean(dim=(0, 2, 3)))
    variance = x.var(dim=(0, 2, 3), unbiased=False)
    norm.running_var.copy_(variance if per_channel else variance.mean().expand_as(variance))
    norm.weight.fill_(1.0)
    norm.bias.zero_()
