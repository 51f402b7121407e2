"""Model configuration: one frozen dataclass, read from a YAML file, a variant name or a dict.

The network, its ablation variants and the checkpoint all take their shape from a
:class:`ModelConfig`, so a variant is a YAML file in ``models/`` and nothing else. Reading
is strict: an unknown key (a typo) is an error listing the valid keys, never a silently
ignored value, and every field is type- and range-checked once, here.

The ``input`` and ``normalization`` sections are the network's input contract, recorded in
every checkpoint so that preprocessing (``fe_fusion_vpr_ros.preprocess``) applies exactly
what the weights were trained with: the intensity frame is grayscale in [0, 1], normalized
as ``(gray - frame_mean) / frame_std``; the event frame holds ON/OFF counts per pixel,
normalized as ``min(count, event_count_clip) / event_count_clip`` (clipping keeps a burst of
events from dominating; the result is in [0, 1] like the frame before standardization).
Those are the ``fixed`` frame mode and the ``clip`` event mode. Two more frame modes make
the input independent of the camera's exposure and gain, which is what lets a network whose
encoders never learned illumination invariance match a dusk frame against a day map:
``image`` standardizes each frame by its own mean and deviation; ``local_contrast`` subtracts
a Gaussian local mean (``local_sigma_px`` in pixels of a 256-pixel-wide input, scaled with
the input's width) and divides by the
Gaussian local deviation plus a floor: ``contrast_floor`` times the frame's own deviation
(``floor_reference: frame_deviation``; a floor relative to the frame, so a dark frame is not
flattened, and flat regions are not amplified into noise), or times the frame's estimated
sensor noise (``floor_reference: noise``, Immerkaer's estimator: the mean absolute response
to a mask that cancels planes and edges, scaled to a Gaussian's deviation), so a clean
daylight frame keeps its fine texture and a noisy night frame is not amplified into its
noise. The ``rate`` event mode divides the counts by the frame's mean count over pixels
with events before clipping, so a faster drive or a more sensitive sensor gives the same input.
The first contract (``fixed`` and ``clip``) is written without those later settings (which
change nothing there), so checkpoints made before the modes existed keep their contract and
fingerprint, and ``floor_reference`` is written only when it is not ``frame_deviation``
(what every local-contrast checkpoint before it used); :class:`Normalization`'s own
defaults are that first contract, while a new
:class:`ModelConfig` (and every file in ``models/``) normalizes by ``local_contrast`` with a
floor of 10 times the sensor noise.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from fe_fusion_vpr_ros.network.drw import AGGREGATIONS
from fe_fusion_vpr_ros.network.errors import ModelConfigError
from fe_fusion_vpr_ros.resources import models_dir
from msg_adapters.registry import lookup

__all__ = [
    'DEFAULT_MODEL',
    'EVENT_MODES',
    'FLOOR_REFERENCES',
    'FRAME_MODES',
    'MAX_INPUT_SIDE',
    'MODALITY_CHANNELS',
    'SCALES',
    'InputSize',
    'ModelConfig',
    'Normalization',
    'model_variants',
    'load_model_config',
    'noise_deviation',
]

#: Name (file stem in ``models/``) of the default configuration: the full network.
DEFAULT_MODEL = 'fe_fusion'
#: Input channels per modality: grayscale frame; ON and OFF event counts.
MODALITY_CHANNELS: dict[str, int] = {'frame': 1, 'event': 2}
#: How the intensity frame is normalized (see the module docstring).
FRAME_MODES: tuple[str, ...] = ('fixed', 'image', 'local_contrast')
#: How the event counts are scaled before clipping.
EVENT_MODES: tuple[str, ...] = ('clip', 'rate')
#: What ``contrast_floor`` multiplies in the ``local_contrast`` mode.
FLOOR_REFERENCES: tuple[str, ...] = ('frame_deviation', 'noise')
# Normalization settings added after checkpoints existed (whose contract is fixed + clip).
_LATER_SETTINGS = ('frame_mode', 'local_sigma_px', 'contrast_floor', 'event_mode')
# Written only when not the first value: local-contrast checkpoints before it keep their fingerprint.
_FLOOR_REFERENCE_DEFAULT = FLOOR_REFERENCES[0]
# Immerkaer (1996): this mask's response is zero on planes and nearly zero on edges, so its mean
# absolute value over a frame, times sqrt(pi / 2) / 6, estimates the deviation of white noise.
_NOISE_MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float32)
_NOISE_SCALE = float(np.sqrt(np.pi / 2.0) / 6.0)
_LOCAL_SIGMA_WIDTH = 256  # local_sigma_px is in pixels of an input this wide
# A frame whose deviation is below this (a fortieth of an 8-bit step) has no contrast to
# normalize: it becomes 0 rather than amplified rounding noise.
_FLAT_STD = 1e-4
#: Output scales of MSF-Net, named by map side at a 256x256 input (strides 32, 16, 8).
SCALES: tuple[int, ...] = (8, 16, 32)
_INPUT_MULTIPLE = 32  # the coarsest map has stride 32
#: The largest input side a config may ask for. 16x the paper's 256 px; a bound because the
#: config comes from files (checkpoints included): a forged 16384 x 16384 input reached
#: 14.4 GB during warm-up, where 4096 x 4096 is already more than any event camera gives.
MAX_INPUT_SIDE = 4096


@dataclass(frozen=True)
class InputSize:
    """Network input size in pixels; both sides must be positive multiples of 32, at most :data:`MAX_INPUT_SIDE`."""

    height: int = 256
    width: int = 256

    def __post_init__(self) -> None:
        for name in ('height', 'width'):
            value = getattr(self, name)
            if not _is_int(value) or value <= 0 or value % _INPUT_MULTIPLE or value > MAX_INPUT_SIDE:
                msg = (f'input.{name}: expected a positive multiple of {_INPUT_MULTIPLE} of at most '
                       f'{MAX_INPUT_SIDE}, got {value!r}')
                raise ModelConfigError(msg)


def noise_deviation(frame: np.ndarray) -> float:
    """Immerkaer's estimate of the deviation of a 2-D frame's white noise, in the frame's units.

    0 for a frame smaller than 3 x 3 (no interior to measure).
    """
    frame = np.asarray(frame, dtype=np.float32)
    if frame.ndim != 2 or min(frame.shape) < 3:
        return 0.0
    response = cv2.filter2D(frame, -1, _NOISE_MASK, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return _NOISE_SCALE * float(np.abs(response).mean())


@dataclass(frozen=True)
class Normalization:
    """How raw inputs become network inputs (see the module docstring)."""

    frame_mean: float = 0.449
    frame_std: float = 0.226
    event_count_clip: float = 10.0
    frame_mode: str = 'fixed'
    local_sigma_px: float = 8.0
    contrast_floor: float = 2.0
    event_mode: str = 'clip'
    floor_reference: str = _FLOOR_REFERENCE_DEFAULT

    def __post_init__(self) -> None:
        for name in ('frame_mean', 'frame_std', 'event_count_clip', 'local_sigma_px', 'contrast_floor'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
                msg = f'normalization.{name}: expected a finite number, got {value!r}'
                raise ModelConfigError(msg)
            object.__setattr__(self, name, float(value))
        if self.frame_std <= 0 or self.event_count_clip <= 0:
            msg = (f'normalization: frame_std and event_count_clip must be > 0, got '
                   f'{self.frame_std} and {self.event_count_clip}')
            raise ModelConfigError(msg)
        if self.local_sigma_px <= 0 or self.contrast_floor <= 0:
            msg = (f'normalization: local_sigma_px and contrast_floor must be > 0, got '
                   f'{self.local_sigma_px} and {self.contrast_floor}')
            raise ModelConfigError(msg)
        for name, valid in (('frame_mode', FRAME_MODES), ('event_mode', EVENT_MODES),
                            ('floor_reference', FLOOR_REFERENCES)):
            if getattr(self, name) not in valid:
                msg = f'normalization.{name}: expected one of {list(valid)}, got {getattr(self, name)!r}'
                raise ModelConfigError(msg)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict; the first contract (fixed, clip) without the later settings."""
        plain = dataclasses.asdict(self)
        if (self.frame_mode, self.event_mode) == ('fixed', 'clip'):  # they change nothing there
            for name in _LATER_SETTINGS:
                del plain[name]
        if self.floor_reference == _FLOOR_REFERENCE_DEFAULT:
            del plain['floor_reference']
        return plain

    def apply_frame(self, gray: np.ndarray) -> np.ndarray:
        """Normalize a grayscale frame in [0, 1] (any leading shape, frames in the last two axes), as float32."""
        gray = np.asarray(gray, dtype=np.float32)
        if self.frame_mode == 'fixed':
            return (gray - self.frame_mean) / np.float32(self.frame_std)
        if gray.ndim < 2:
            msg = f'normalization.frame_mode {self.frame_mode!r} needs frames of 2 or more axes, got shape {gray.shape}'
            raise ModelConfigError(msg)
        frames = gray.reshape(-1, *gray.shape[-2:])
        normalized = np.zeros(frames.shape, dtype=np.float32)
        for index, frame in enumerate(frames):
            deviation = float(frame.std())
            if deviation < _FLAT_STD:
                continue
            if self.frame_mode == 'image':
                normalized[index] = (frame - frame.mean()) / deviation
            else:
                normalized[index] = self._local_contrast(frame, deviation)
        return normalized.reshape(gray.shape)

    def _local_contrast(self, frame: np.ndarray, deviation: float) -> np.ndarray:
        # Reflected borders (OpenCV's default) keep the image edge from reading as contrast. The
        # sigma scales with the width, so every input size sees the same structures.
        blur, sigma = (0, 0), self.local_sigma_px * frame.shape[-1] / _LOCAL_SIGMA_WIDTH
        centred = frame - cv2.GaussianBlur(frame, blur, sigma)
        local_std = np.sqrt(np.maximum(cv2.GaussianBlur(centred * centred, blur, sigma), 0.0))
        reference = deviation if self.floor_reference == 'frame_deviation' else max(noise_deviation(frame), _FLAT_STD)
        return centred / (local_std + self.contrast_floor * reference)

    def apply_events(self, counts: np.ndarray) -> np.ndarray:
        """Clip and scale ON/OFF event counts (any leading shape, (2, H, W) last) to [0, 1], as float32."""
        counts = np.asarray(counts, dtype=np.float32)
        if self.event_mode == 'rate' and counts.ndim >= 3:
            per_frame = counts.reshape(-1, int(np.prod(counts.shape[-3:])))
            active = (per_frame > 0).sum(axis=1)
            # Mean count over pixels with events (1 where a frame has none: nothing to scale).
            mean_count = np.where(active > 0, per_frame.sum(axis=1) / np.maximum(active, 1), 1.0)
            counts = counts / mean_count.reshape(*counts.shape[:-3], 1, 1, 1).astype(np.float32)
        clipped = np.minimum(counts, self.event_count_clip)
        return clipped / np.float32(self.event_count_clip)


@dataclass(frozen=True)
class ModelConfig:
    """Everything that fixes the network's architecture and input contract."""

    name: str = DEFAULT_MODEL
    description: str = ''
    modalities: tuple[str, ...] = ('frame', 'event')
    attention: bool = True
    scales: tuple[int, ...] = SCALES
    aggregation: str = 'drw'
    netvlad_clusters: int = 128
    fusion_channels: int = 256
    input: InputSize = field(default_factory=InputSize)
    # New configs normalize by local contrast (measured: bench_normalization); a checkpoint's
    # recorded section without frame_mode reads as Normalization's own first default, fixed.
    # The shipped contract (bench/results/bench_normalization_noise.md): local contrast with a
    # floor of 10 times the frame's sensor noise.
    normalization: Normalization = field(default_factory=lambda: Normalization(
        frame_mode='local_contrast', contrast_floor=10.0, floor_reference='noise'))

    def __post_init__(self) -> None:
        for name in ('modalities', 'scales'):
            value = getattr(self, name)
            if not isinstance(value, (list, tuple)):
                msg = f'{name}: expected a list, got {value!r}'
                raise ModelConfigError(msg)
            object.__setattr__(self, name, tuple(value))
        if not isinstance(self.name, str) or not self.name or not isinstance(self.description, str):
            msg = f'name, description: expected a non-empty name and a text, got {self.name!r}, {self.description!r}'
            raise ModelConfigError(msg)
        _check_choices('modalities', self.modalities, tuple(MODALITY_CHANNELS))
        _check_choices('scales', self.scales, SCALES)
        # Canonical order, so that [32, 8] and [8, 32] are one architecture and one fingerprint.
        object.__setattr__(self, 'modalities', tuple(m for m in MODALITY_CHANNELS if m in self.modalities))
        object.__setattr__(self, 'scales', tuple(s for s in SCALES if s in self.scales))
        if not isinstance(self.attention, bool):
            msg = f'attention: expected true or false, got {self.attention!r}'
            raise ModelConfigError(msg)
        lookup(AGGREGATIONS, self.aggregation, what='aggregation', error=ModelConfigError)
        for name in ('netvlad_clusters', 'fusion_channels'):
            value = getattr(self, name)
            if not _is_int(value) or value < 2:
                msg = f'{name}: expected an integer >= 2, got {value!r}'
                raise ModelConfigError(msg)
        if self.fusion_channels % 2:
            msg = f'fusion_channels: expected an even number (two lateral halves), got {self.fusion_channels}'
            raise ModelConfigError(msg)

    @property
    def descriptor_dim(self) -> int:
        """Length of the final descriptor (before any PCA): K x C for both aggregations."""
        return self.netvlad_clusters * self.fusion_channels

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (str, int, float, bool, list): YAML- and ``weights_only``-safe."""
        plain = dataclasses.asdict(self)
        plain['modalities'] = list(self.modalities)
        plain['scales'] = list(self.scales)
        plain['normalization'] = self.normalization.to_dict()
        return plain

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = '<dict>') -> ModelConfig:
        """Build from a mapping shaped like the YAML files; unknown keys are errors."""
        if not isinstance(data, Mapping):
            msg = f'{source}: expected a mapping of model settings, got {type(data).__name__}'
            raise ModelConfigError(msg)
        values = dict(_known(data, cls, source, ''))
        nested = {'input': InputSize, 'normalization': Normalization}
        try:
            for key, section_cls in nested.items():
                if key in values:
                    values[key] = section_cls(**_known(values[key], section_cls, source, f'{key}.'))
            return cls(**values)
        except ModelConfigError as err:
            msg = f'{source}: {err}'
            raise ModelConfigError(msg) from err


def model_variants() -> dict[str, Path]:
    """The variant registry: name (file stem) -> YAML file, for every config in ``models/``."""
    return {path.stem: path for path in sorted(models_dir().glob('*.yaml'))}


def load_model_config(source: ModelConfig | Mapping[str, Any] | str | os.PathLike[str] | None = None,
                      ) -> ModelConfig:
    """A config from a :class:`ModelConfig`, a dict, a YAML path or a name in ``models/``.

    ``None`` gives the default, ``models/fe_fusion.yaml``. A string without a directory
    part or suffix is a variant name such as ``'frame_only'``.
    """
    if source is None:
        source = DEFAULT_MODEL
    if isinstance(source, ModelConfig):
        return source
    if isinstance(source, Mapping):
        return ModelConfig.from_dict(source)
    path = Path(source)
    if not path.suffix and path.name == str(source):
        path = lookup(model_variants(), str(source), what=f'model (in {models_dir()})', error=ModelConfigError)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as err:
        msg = f'cannot read model config {path}: {err}'
        raise ModelConfigError(msg) from err
    except yaml.YAMLError as err:
        msg = f'model config {path} is not valid YAML: {err}'
        raise ModelConfigError(msg) from err
    return ModelConfig.from_dict(data, source=str(path))


def _known(data: Any, cls: type, source: str, prefix: str) -> dict[str, Any]:
    valid = [f.name for f in dataclasses.fields(cls)]
    if not isinstance(data, Mapping):
        msg = f'{source}: {prefix.rstrip(".") or "top level"}: expected a mapping, got {data!r}'
        raise ModelConfigError(msg)
    unknown = sorted(str(key) for key in data if key not in valid)
    if unknown:
        msg = f'{source}: unknown key(s) {[prefix + key for key in unknown]}; valid keys: {valid}'
        raise ModelConfigError(msg)
    return dict(data)


def _check_choices(name: str, values: tuple[Any, ...], valid: tuple[Any, ...]) -> None:
    if not values or len(set(values)) != len(values) or any(v not in valid for v in values):
        msg = f'{name}: expected a non-empty list of distinct values from {list(valid)}, got {list(values)}'
        raise ModelConfigError(msg)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
