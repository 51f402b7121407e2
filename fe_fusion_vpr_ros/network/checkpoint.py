"""Checkpoints: one file with the config, the weights, the input contract, PCA and a fingerprint.

A checkpoint is a ``torch.save`` of plain containers only (dicts, lists, str, numbers,
tensors), read back with ``torch.load(weights_only=True)``, so opening a file can never run
code. Keys: ``format``/``format_version``; ``config`` (:meth:`ModelConfig.to_dict`);
``input_size`` [H, W] and ``normalization`` (the preprocessing contract, copied out of the
config for tools that only preprocess); ``state_dict``; ``pca`` (``None`` or
:meth:`PCAWhitening.to_state`); ``metadata`` (free-form str/number notes such as training
epochs, excluded from the fingerprint); ``fingerprint``.

The fingerprint is the SHA-256 (hex) of the canonical JSON of the config (less its
``name`` and ``description`` labels), then every
weight's name, dtype, shape and raw bytes in name order, then the PCA tensors: exactly
what determines the descriptors. Place databases store it as a plain string and refuse
descriptors from any other model; loading recomputes it, so a file edited or corrupted
after saving is refused too. Content a forger could reseal is bounded as well: the config's
input size is at most :data:`~fe_fusion_vpr_ros.network.config.MAX_INPUT_SIDE` per side, and
every weight and PCA term must be finite. Saving goes through :func:`atomic_write_bytes`.

Weights stored as a seed (``format_version`` 2, ``save_checkpoint(seeded_from=S)``): every
tensor bit-equal to what :func:`~fe_fusion_vpr_ros.network.build_model` draws with seed S is
left out of ``state_dict`` and named in ``seeded_weights`` (``{'seed': S, 'names': [...]}``).
On a CPU the encoders are not trained (only NetVLAD and DRW-Net are), so a trained network
of 84 MB is about 1 MB this way. Loading draws them again (the same bits on every CPU,
:mod:`~fe_fusion_vpr_ros.network.initialization`) and the fingerprint, computed over the
whole state, proves they came out the same; a torch that draws differently is refused by
name rather than given other weights.

:func:`write_torch_file` and :func:`read_torch_file` are that saving and that safe reading
for any such payload; the trainer's state file uses them too.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from fe_fusion_vpr_ros.atomic import atomic_write_bytes
from fe_fusion_vpr_ros.network.config import ModelConfig
from fe_fusion_vpr_ros.network.errors import CheckpointError, NetworkError
from fe_fusion_vpr_ros.network.model import FEFusionNet, build_model
from fe_fusion_vpr_ros.network.pca import PCAWhitening
from fe_fusion_vpr_ros.resources import models_dir
from msg_adapters.registry import lookup

__all__ = ['CHECKPOINT_FORMAT', 'CHECKPOINT_VERSION', 'SEEDED_CHECKPOINT_VERSION', 'LoadedCheckpoint',
           'checkpoint_path', 'load_checkpoint', 'model_fingerprint', 'read_torch_file', 'save_checkpoint',
           'shipped_checkpoints', 'write_torch_file']

CHECKPOINT_FORMAT = 'fe_fusion_vpr.checkpoint'
CHECKPOINT_VERSION = 1
#: The version of a checkpoint that stores some weights as their seed (``seeded_weights``).
SEEDED_CHECKPOINT_VERSION = 2
_MAX_SEED = 2**63 - 1  # torch.manual_seed's range
_LABELS = ('name', 'description')  # config fields that do not change descriptors
_REQUIRED_KEYS = ('format', 'format_version', 'config', 'input_size', 'normalization', 'state_dict',
                  'pca', 'metadata', 'fingerprint')


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A verified checkpoint: the model (eval mode, on the requested device) and its context."""

    path: Path
    config: ModelConfig
    model: FEFusionNet
    fingerprint: str
    pca: PCAWhitening | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def descriptor_dim(self) -> int:
        """Length of the descriptors this model produces, after PCA when there is one."""
        return self.pca.output_dim if self.pca is not None else self.config.descriptor_dim


def model_fingerprint(config: ModelConfig, state_dict: Mapping[str, torch.Tensor],
                      pca: PCAWhitening | None = None) -> str:
    """SHA-256 hex over config, weights and PCA: equal exactly when descriptors are equal."""
    digest = hashlib.sha256()
    architecture = {key: value for key, value in config.to_dict().items() if key not in _LABELS}
    digest.update(json.dumps(architecture, sort_keys=True, separators=(',', ':')).encode())
    tensors = sorted(state_dict.items())
    if pca is not None:
        tensors += [('pca.matrix', pca.matrix), ('pca.bias', pca.bias),
                    ('pca.eigen_power', torch.tensor(pca.eigen_power, dtype=torch.float64))]
    for name, tensor in tensors:
        flat = tensor.detach().to('cpu').contiguous().reshape(-1)
        digest.update(f'{name}|{flat.dtype}|{tuple(tensor.shape)}|'.encode())
        digest.update(flat.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_checkpoint(path: str | os.PathLike[str], model: FEFusionNet, *, pca: PCAWhitening | None = None,
                    metadata: Mapping[str, Any] | None = None, seeded_from: int | None = None) -> str:
    """Write ``model`` (and ``pca``) to ``path`` atomically; returns the fingerprint.

    ``seeded_from``: the seed the model's weights were drawn from; the tensors still as
    drawn are stored as that seed (format version 2), the others as they are.
    """
    config = model.config
    if pca is not None and pca.input_dim != config.descriptor_dim:
        msg = f'{path}: PCA input dimension {pca.input_dim} != model descriptor dimension {config.descriptor_dim}'
        raise CheckpointError(msg)
    state_dict = {name: tensor.detach().cpu().clone() for name, tensor in model.state_dict().items()}
    fingerprint = model_fingerprint(config, state_dict, pca)
    seeded = _still_as_drawn(config, state_dict, seeded_from) if seeded_from is not None else []
    payload = {
        'format': CHECKPOINT_FORMAT,
        'format_version': SEEDED_CHECKPOINT_VERSION if seeded else CHECKPOINT_VERSION,
        'config': config.to_dict(),
        'input_size': [config.input.height, config.input.width],
        'normalization': config.to_dict()['normalization'],
        'state_dict': {name: tensor for name, tensor in state_dict.items() if name not in set(seeded)},
        'pca': pca.to_state() if pca is not None else None,
        'metadata': dict(metadata or {}),
        'fingerprint': fingerprint,
    }
    if seeded:
        payload['seeded_weights'] = {'seed': int(seeded_from), 'names': seeded}
    write_torch_file(path, payload)
    return fingerprint


def _still_as_drawn(config: ModelConfig, state_dict: Mapping[str, torch.Tensor], seed: int) -> list[str]:
    """Names of the tensors bit-equal to the ones ``build_model(config, seed=seed)`` draws."""
    if not 0 <= int(seed) <= _MAX_SEED:
        msg = f'seeded_from {seed}: expected a seed in [0, {_MAX_SEED}]'
        raise CheckpointError(msg)
    drawn = build_model(config, seed=int(seed)).state_dict()
    return sorted(name for name, tensor in state_dict.items()
                  if name in drawn and tensor.dtype == drawn[name].dtype and torch.equal(tensor, drawn[name]))


def _with_seeded_weights(path: Path, config: ModelConfig, state_dict: Mapping[str, torch.Tensor],
                         seeded: Any) -> dict[str, torch.Tensor]:
    """The whole state: the stored tensors and those ``seeded_weights`` names, drawn again from its seed."""
    if (not isinstance(seeded, Mapping) or set(seeded) != {'seed', 'names'} or isinstance(seeded['seed'], bool)
            or not isinstance(seeded['seed'], int) or not 0 <= seeded['seed'] <= _MAX_SEED
            or not isinstance(seeded['names'], list) or not all(isinstance(n, str) for n in seeded['names'])):
        msg = (f'{path}: seeded_weights must be {{"seed": an integer in [0, {_MAX_SEED}], '
               f'"names": a list of weight names}}, got {str(seeded)[:200]}')
        raise CheckpointError(msg)
    drawn = build_model(config, seed=seeded['seed']).state_dict()
    unknown = [name for name in seeded['names'] if name not in drawn]
    stored = [name for name in seeded['names'] if name in state_dict]
    if unknown or stored:
        msg = (f'{path}: seeded_weights names {(unknown or stored)[:5]} '
               + ('that model ' + repr(config.name) + ' does not have' if unknown else 'that are also stored'))
        raise CheckpointError(msg)
    return {**{name: drawn[name] for name in seeded['names']}, **state_dict}


def shipped_checkpoints() -> dict[str, Path]:
    """The checkpoints shipped with the package: name (file stem) -> ``.pt`` file in ``models/``."""
    return {path.stem: path for path in sorted(models_dir().glob('*.pt'))}


def checkpoint_path(source: str | os.PathLike[str]) -> Path:
    """The file of a checkpoint path, or of a shipped checkpoint's name (``'fe_fusion_general'``).

    A string without a directory part or suffix is a name, as model config names are; an
    unknown name is an error listing the shipped ones.
    """
    path = Path(source)
    if not path.suffix and path.name == str(source) and not path.exists():
        path = lookup(shipped_checkpoints(), str(source), what=f'shipped checkpoint (in {models_dir()})',
                      error=CheckpointError)
    return path


def load_checkpoint(path: str | os.PathLike[str], *, device: str | torch.device = 'cpu',
                    expected_fingerprint: str | None = None) -> LoadedCheckpoint:
    """Read and verify a checkpoint (a path or a shipped name); a failure is a :class:`CheckpointError` naming it."""
    path = checkpoint_path(path)
    payload = _read_payload(path)
    try:
        config = ModelConfig.from_dict(payload['config'], source=f'{path} (config)')
        pca = PCAWhitening.from_state(payload['pca'], source=str(path)) if payload['pca'] is not None else None
    except NetworkError as err:
        msg = f'{path}: invalid checkpoint contents: {err}'
        raise CheckpointError(msg) from err
    _check_contract(path, payload, config)
    state_dict = payload['state_dict']
    if not isinstance(state_dict, Mapping) or not all(isinstance(t, torch.Tensor) for t in state_dict.values()):
        msg = f'{path}: state_dict must be a mapping of names to tensors'
        raise CheckpointError(msg)
    seeded = payload['format_version'] == SEEDED_CHECKPOINT_VERSION
    if seeded:
        state_dict = _with_seeded_weights(path, config, state_dict, payload.get('seeded_weights'))
    stored = payload['fingerprint']
    computed = model_fingerprint(config, state_dict, pca)
    if stored != computed:
        cause = ('the file is corrupted or was edited' if not seeded else
                 f'the file is corrupted or was edited, or this torch {torch.__version__} draws the '
                 f'{len(payload["seeded_weights"]["names"])} weights stored as seed '
                 f'{payload["seeded_weights"]["seed"]} differently from the one that saved it')
        msg = (f'{path}: contents changed after saving (stored fingerprint {stored}, '
               f'computed {computed}); {cause}')
        raise CheckpointError(msg)
    if expected_fingerprint is not None and expected_fingerprint != stored:
        msg = f'{path}: model fingerprint {stored} differs from the expected {expected_fingerprint}'
        raise CheckpointError(msg)
    _check_finite(path, state_dict, pca)
    model = FEFusionNet(config)
    _check_weights(path, model, state_dict)
    model.load_state_dict(state_dict, strict=True)
    model.to(device).eval()
    return LoadedCheckpoint(path, config, model, stored, pca, dict(payload['metadata']))


def write_torch_file(path: str | os.PathLike[str], payload: Any) -> None:
    """``torch.save`` ``payload`` (plain containers and tensors) to ``path`` atomically."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def read_torch_file(path: Path, *, what: str, error: type[Exception]) -> Any:
    """What :func:`write_torch_file` saved in ``path``, on the CPU, never running code from it.

    ``torch.load(weights_only=True)`` unpickles plain containers and tensors only. Over
    arbitrary bytes it raises many types (UnpicklingError, EOFError, RuntimeError,
    IndexError, ...); every one means the same, so each becomes ``error``
    ``'{path}: not a readable {what}: {reason}'`` (the original as its cause).
    """
    try:
        return torch.load(path, map_location='cpu', weights_only=True)
    except Exception as err:
        msg = f'{path}: not a readable {what}: {err}'
        raise error(msg) from err


def _read_payload(path: Path) -> dict[str, Any]:
    if not path.is_file():
        msg = f'{path}: no such checkpoint file'
        raise CheckpointError(msg)
    payload = read_torch_file(path, what='checkpoint (truncated, or not a torch file)', error=CheckpointError)
    if not isinstance(payload, dict) or payload.get('format') != CHECKPOINT_FORMAT:
        found = payload.get('format') if isinstance(payload, dict) else type(payload).__name__
        msg = f'{path}: not an FE-Fusion-VPR checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})'
        raise CheckpointError(msg)
    if payload.get('format_version') not in (CHECKPOINT_VERSION, SEEDED_CHECKPOINT_VERSION):
        msg = (f'{path}: checkpoint format version {payload.get("format_version")!r}, expected '
               f'{CHECKPOINT_VERSION} or {SEEDED_CHECKPOINT_VERSION}')
        raise CheckpointError(msg)
    missing = [key for key in _REQUIRED_KEYS if key not in payload]
    if missing:
        msg = f'{path}: checkpoint lacks {missing}'
        raise CheckpointError(msg)
    return payload


def _check_contract(path: Path, payload: dict[str, Any], config: ModelConfig) -> None:
    input_size = [config.input.height, config.input.width]
    normalization = config.to_dict()['normalization']
    if payload['input_size'] != input_size or payload['normalization'] != normalization:
        msg = (f'{path}: input_size/normalization {payload["input_size"]}/{payload["normalization"]} '
               f'disagree with the config {input_size}/{normalization}')
        raise CheckpointError(msg)


def _check_weights(path: Path, model: FEFusionNet, state_dict: Mapping[str, torch.Tensor]) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    reshaped = [f'{name} {tuple(state_dict[name].shape)} != {tuple(tensor.shape)}'
                for name, tensor in expected.items()
                if name in state_dict and tuple(state_dict[name].shape) != tuple(tensor.shape)]
    if missing or unexpected or reshaped:
        msg = (f'{path}: weights do not match model {model.config.name!r}: '
               f'missing {missing[:5]}{"..." if len(missing) > 5 else ""} ({len(missing)}), '
               f'unexpected {unexpected[:5]}{"..." if len(unexpected) > 5 else ""} ({len(unexpected)}), '
               f'shape mismatches {reshaped[:5]} ({len(reshaped)})')
        raise CheckpointError(msg)


def _check_finite(path: Path, state_dict: Mapping[str, torch.Tensor], pca: PCAWhitening | None) -> None:
    """Refuse NaN or infinite weights (or PCA terms), naming the first tensor that holds any.

    A resealed file passes the fingerprint, and such weights would make every descriptor
    NaN: the node would start and fail every query. Checked at load instead.
    """
    tensors = [*state_dict.items(), *((('pca.matrix', pca.matrix), ('pca.bias', pca.bias)) if pca else ())]
    bad = [(name, tensor) for name, tensor in tensors
           if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())]
    if bad:
        name, tensor = bad[0]
        count = int((~torch.isfinite(tensor)).sum())
        msg = (f'{path}: tensor {name} {tuple(tensor.shape)} holds {count} NaN or infinite value(s) '
               f'({len(bad)} tensor(s) in all); expected finite weights')
        raise CheckpointError(msg)
