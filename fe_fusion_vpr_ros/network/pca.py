"""Optional PCA-whitening of the final descriptor, fit after training and stored with the model.

A 32768-float descriptor costs 128 KiB per place; PCA to a few thousand (or hundred)
dimensions with whitening (eigenvalue power -0.5, as in NetVLAD's paper) shrinks maps
and speeds search, and whitening usually improves recall by down-weighting the frequent,
uninformative directions. faiss fits it (``faiss.PCAMatrix``, which handles fewer samples
than dimensions through the Gram matrix); the result is kept as two plain tensors,
``y = normalize(A x + b)``, so a checkpoint stores it without pickled objects and the
projection runs in torch on the same device as the network.

``epsilon`` is added to the eigenvalues before the power: without it, a direction the
training descriptors barely span would be blown up by whitening.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss
import numpy as np
import torch
from torch.nn.functional import normalize

from fe_fusion_vpr_ros.network.errors import NetworkError

__all__ = ['PCAWhitening', 'fit_pca_whitening']


@dataclass(frozen=True)
class PCAWhitening:
    """A fitted projection ``normalize(descriptors @ matrix.T + bias)``."""

    matrix: torch.Tensor  # (output_dim, input_dim), float32
    bias: torch.Tensor  # (output_dim,), float32
    eigen_power: float

    @property
    def input_dim(self) -> int:
        return int(self.matrix.shape[1])

    @property
    def output_dim(self) -> int:
        return int(self.matrix.shape[0])

    def check_input(self, descriptors: torch.Tensor) -> None:
        """Raise :class:`NetworkError` unless ``descriptors`` is (B, input_dim)."""
        if descriptors.ndim != 2 or descriptors.shape[1] != self.input_dim:
            msg = f'PCA: expected descriptors (B, {self.input_dim}), got {tuple(descriptors.shape)}'
            raise NetworkError(msg)

    def apply(self, descriptors: torch.Tensor) -> torch.Tensor:
        """Project (B, input_dim) descriptors to L2-normalized (B, output_dim)."""
        self.check_input(descriptors)
        matrix = self.matrix.to(device=descriptors.device, dtype=descriptors.dtype)
        bias = self.bias.to(device=descriptors.device, dtype=descriptors.dtype)
        return normalize(torch.addmm(bias, descriptors, matrix.T), p=2, dim=1)

    def to_state(self) -> dict[str, Any]:
        """Tensors and floats only: safe for ``torch.load(weights_only=True)``."""
        return {'matrix': self.matrix.cpu(), 'bias': self.bias.cpu(), 'eigen_power': float(self.eigen_power)}

    @classmethod
    def from_state(cls, state: Any, source: str = '<state>') -> PCAWhitening:
        """Rebuild from :meth:`to_state` output; shapes and types are checked."""
        try:
            matrix, bias, power = state['matrix'], state['bias'], float(state['eigen_power'])
        except (KeyError, TypeError, ValueError) as err:
            msg = f'{source}: PCA entry must hold matrix, bias and eigen_power ({err})'
            raise NetworkError(msg) from err
        if (not isinstance(matrix, torch.Tensor) or not isinstance(bias, torch.Tensor)
                or matrix.ndim != 2 or bias.shape != (matrix.shape[0],)):
            msg = f'{source}: PCA matrix (d_out, d_in) and bias (d_out,) tensors expected'
            raise NetworkError(msg)
        return cls(matrix.float().contiguous(), bias.float().contiguous(), power)


def fit_pca_whitening(descriptors: np.ndarray, output_dim: int, *, eigen_power: float = -0.5,
                      epsilon: float = 1e-6) -> PCAWhitening:
    """Fit PCA (whitening for ``eigen_power=-0.5``; 0 is plain PCA) to (N, D) descriptors."""
    data = np.ascontiguousarray(descriptors, dtype=np.float32)
    if data.ndim != 2 or not 0 < output_dim <= data.shape[1] or data.shape[0] <= output_dim:
        msg = (f'PCA: need (N, D) descriptors with N > output_dim and output_dim <= D; '
               f'got shape {data.shape} and output_dim {output_dim}')
        raise NetworkError(msg)
    if not np.isfinite(data).all():
        msg = 'PCA: descriptors contain NaN or infinity'
        raise NetworkError(msg)
    pca = faiss.PCAMatrix(data.shape[1], output_dim, eigen_power)
    pca.epsilon = epsilon
    pca.train(data)
    matrix = faiss.vector_to_array(pca.A).reshape(output_dim, data.shape[1])
    bias = faiss.vector_to_array(pca.b)
    return PCAWhitening(torch.from_numpy(matrix.copy()), torch.from_numpy(bias.copy()), eigen_power)
