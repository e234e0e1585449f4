"""DP3's point-cloud encoder: a per-point MLP with LayerNorm, max-pooling, and a projection.

Reference sizes (DP3, Ze et al. 2024): 3 -> 64 -> 128 -> 256 (Linear + LayerNorm + ReLU),
max over points, Linear 256 -> 64 + LayerNorm. The state goes through its own MLP -> 64.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _mlp(dims: list[int], norm: bool, last_act: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        is_last = i == len(dims) - 2
        if not is_last or last_act:
            if norm:
                layers.append(nn.LayerNorm(dims[i + 1]))
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PointNetEncoder(nn.Module):
    """(B, P, C) points -> (B, out_dim) feature. Order-invariant (max-pool over P)."""

    def __init__(self, in_channels: int, hidden_dims: tuple[int, ...] = (64, 128, 256), out_dim: int = 64):
        super().__init__()
        self.point_mlp = _mlp([in_channels, *hidden_dims], norm=True, last_act=True)
        self.projection = nn.Sequential(nn.Linear(hidden_dims[-1], out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: Tensor) -> Tensor:
        return self.projection(self.point_mlp(points).max(dim=-2).values)


class DP3ObservationEncoder(nn.Module):
    """One observation frame -> (B, point_out_dim + state_out_dim): PointNet(points) ++ MLP(state)."""

    def __init__(
        self,
        point_channels: int,
        state_dim: int,
        pointnet_dims: tuple[int, ...],
        point_out_dim: int,
        state_mlp_dims: tuple[int, ...],
    ):
        super().__init__()
        self.pointnet = PointNetEncoder(point_channels, pointnet_dims, point_out_dim)
        self.state_mlp = _mlp([state_dim, *state_mlp_dims], norm=False, last_act=False)
        self.out_dim = point_out_dim + state_mlp_dims[-1]

    def forward(self, points: Tensor, state: Tensor) -> Tensor:
        """points: (B, P, C); state: (B, state_dim) -> (B, out_dim)."""
        return torch.cat([self.pointnet(points), self.state_mlp(state)], dim=-1)
