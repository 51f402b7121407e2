"""NetVLAD (Arandjelovic et al., CVPR 2016): one per MSF-Net scale, K = 128 clusters.

Local features are L2-normalized per location, softly assigned to K clusters by a 1x1
convolution and a softmax, and their residuals to the cluster centroids summed per
cluster; each cluster's residual sum is L2-normalized (intra-normalization), the K x C
matrix flattened and L2-normalized again. The sum is one batched matrix product, not a
loop over clusters.

Initialization by k-means, as in the reference implementations (Relja's MATLAB code and
Nanne's pytorch-NetVlad, "vladv1"): faiss k-means over L2-normalized local features
sampled from the network's own maps gives the centroids c_k; the assignment weights are
``alpha * c_k / |c_k|`` with zero bias, where ``alpha = -ln(0.01) / mean(d1 - d2)`` and
d1 >= d2 are each feature's two largest cosine similarities to the centroids. On an
average feature the nearest centroid thus gets 100x the weight of the second nearest:
sharp enough to mean something, soft enough to train. Before initialization the layer
has random unit centroids (and is still a valid, if poor, descriptor).
"""

from __future__ import annotations

import math

import faiss
import numpy as np
import torch
from torch import nn
from torch.nn.functional import normalize

from fe_fusion_vpr_ros.network.errors import NetworkError
from fe_fusion_vpr_ros.network.initialization import initialize_weights

__all__ = ['NetVLAD', 'assignment_alpha', 'kmeans_centroids']

_TARGET_ASSIGNMENT_RATIO = 0.01  # second-nearest weight / nearest weight on average


class NetVLAD(nn.Module):
    """Soft-assignment VLAD pooling of a (B, C, H, W) map into a (B, K*C) unit vector."""

    def __init__(self, num_clusters: int, dim: int) -> None:
        super().__init__()
        self.num_clusters = num_clusters
        self.dim = dim
        self.assign = nn.Conv2d(dim, num_clusters, kernel_size=1, bias=True)
        self.centroids = nn.Parameter(torch.empty(num_clusters, dim))
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Random unit centroids and PyTorch-default assignment weights, the same bits on every CPU.

        The centroids are unit vectors in the positive orthant, where the (ReLU) features
        live; random [0, 1) centroids of norm ~sqrt(C/3) would swamp every residual and make
        the descriptor of an uninitialized layer almost independent of the image. Their norm
        is a sequential float64 sum (``cumsum``), not a vectorised reduction whose order
        depends on the CPU.
        """
        initialize_weights(self.assign, resnet=False)
        draws = self.centroids.uniform_(0.0, 1.0).double()
        norms = draws.square().cumsum(dim=1)[:, -1:].sqrt()
        self.centroids.copy_((draws / norms).float())

    @property
    def output_dim(self) -> int:
        """Length of the descriptor this layer produces."""
        return self.num_clusters * self.dim

    def soft_assignment(self, features: torch.Tensor) -> torch.Tensor:
        """(B, K, H*W) assignment of L2-normalized ``features`` to the clusters."""
        return torch.softmax(self.assign(features).flatten(2), dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = normalize(x, p=2, dim=1)
        assignment = self.soft_assignment(features)                       # (B, K, N)
        flat = features.flatten(2)                                        # (B, C, N)
        vlad = torch.bmm(assignment, flat.transpose(1, 2))                # (B, K, C)
        vlad = vlad - assignment.sum(dim=2, keepdim=True) * self.centroids
        vlad = normalize(vlad, p=2, dim=2)
        return normalize(vlad.flatten(1), p=2, dim=1)

    @torch.no_grad()
    def initialize(self, centroids: np.ndarray, features: np.ndarray) -> float:
        """Set centroids and assignment weights from k-means (vladv1 rule); returns alpha."""
        expected = (self.num_clusters, self.dim)
        if centroids.shape != expected or features.ndim != 2 or features.shape[1] != self.dim:
            msg = (f'NetVLAD init: expected centroids {expected} and features (N, {self.dim}), '
                   f'got {centroids.shape} and {features.shape}')
            raise NetworkError(msg)
        alpha = assignment_alpha(centroids, features)
        unit = centroids / np.linalg.norm(centroids, axis=1, keepdims=True).clip(min=1e-12)
        device = self.centroids.device
        self.centroids.copy_(torch.from_numpy(np.ascontiguousarray(centroids, dtype=np.float32)).to(device))
        weight = torch.from_numpy(np.ascontiguousarray(alpha * unit, dtype=np.float32)).to(device)
        self.assign.weight.copy_(weight[:, :, None, None])
        self.assign.bias.zero_()
        return alpha


def kmeans_centroids(features: np.ndarray, num_clusters: int, *, seed: int = 0,
                     iterations: int = 50) -> np.ndarray:
    """faiss k-means of (N, C) features into (num_clusters, C) float32 centroids."""
    features = np.ascontiguousarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[0] < num_clusters:
        msg = (f'k-means: expected (N, C) features with N >= {num_clusters} clusters, '
               f'got shape {features.shape}')
        raise NetworkError(msg)
    if not np.isfinite(features).all():
        msg = 'k-means: features contain NaN or infinity'
        raise NetworkError(msg)
    kmeans = faiss.Kmeans(features.shape[1], num_clusters, niter=iterations, seed=seed,
                          verbose=False, max_points_per_centroid=100_000)
    kmeans.train(features)
    return np.asarray(kmeans.centroids, dtype=np.float32).reshape(num_clusters, features.shape[1])


def assignment_alpha(centroids: np.ndarray, features: np.ndarray) -> float:
    """The vladv1 alpha: ``-ln(0.01)`` over the mean gap of the two best cosine similarities."""
    unit = centroids / np.linalg.norm(centroids, axis=1, keepdims=True).clip(min=1e-12)
    similarities = features.astype(np.float32) @ unit.T.astype(np.float32)
    top_two = -np.partition(-similarities, 1, axis=1)[:, :2]
    gap = float(np.mean(top_two[:, 0] - top_two[:, 1]))
    if not math.isfinite(gap) or gap <= 1e-9:
        msg = (f'NetVLAD init: the features do not separate the {len(centroids)} centroids '
               f'(mean similarity gap {gap:.3g}); sample features from more varied images')
        raise NetworkError(msg)
    return -math.log(_TARGET_ASSIGNMENT_RATIO) / gap
