"""RISE's sparse ResNet14 (MinkowskiEngine ``ResNetBase`` with ``BasicBlock``), on :mod:`.layers`.

Layer order (RISE ``policy/minkowski/resnet.py``; identical in X-RISE)::

    conv1  k3 s1, in -> init_dim, no bias; BatchNorm (momentum ``bn_momentum`` = 0.02); ReLU   stride 1
    pool   sum-pool k2 s2                                                                      stride 2
    layer1..4: per stage ``layers[i]`` BasicBlocks of ``planes[i]``, the first with stride 2:       4, 8, 16, 32
        conv k3 s2 (in -> planes) - BN - ReLU - conv k3 s1 (planes -> planes) - BN
        + residual: conv k1 s2 (in -> planes, no bias) - BN  (identity in later blocks); ReLU
        (block BNs: momentum 0.1)
    final  conv k1 s1, planes[-1] -> out_channels, with bias                                     stride 32

The stride-2 k3 conv of a block reads ``o + {-ts, 0, ts}^3`` around each output corner ``o``; its
k1 s2 residual reads only the input voxel at ``o`` (zero if absent): ME's rules, see :mod:`.tensor`.
"""

from __future__ import annotations

from torch import nn

from .layers import SparseBatchNorm, SparseConv3d, SparseReLU, SparseSumPool3d
from .tensor import SparseTensor

PAPER_PLANES = (64, 128, 256, 512)
"""RISE / X-RISE widths (ResNet14 PLANES; INIT_DIM = 64)."""
CPU_PLANES = (32, 64, 128, 256)
"""Half widths: the CPU preset."""


class SparseBasicBlock(nn.Module):
    """ME ``BasicBlock``: two k3 convs with BN, a residual (k1 conv + BN when the shape changes)."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1, bn_momentum: float = 0.1) -> None:
        super().__init__()
        self.conv1 = SparseConv3d(inplanes, planes, kernel_size=3, stride=stride)
        self.norm1 = SparseBatchNorm(planes, momentum=bn_momentum)
        self.conv2 = SparseConv3d(planes, planes, kernel_size=3, stride=1)
        self.norm2 = SparseBatchNorm(planes, momentum=bn_momentum)
        self.relu = SparseReLU()
        self.downsample: nn.Sequential | None = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                SparseConv3d(inplanes, planes, kernel_size=1, stride=stride),
                SparseBatchNorm(planes, momentum=bn_momentum),
            )

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = self.norm2(self.conv2(self.relu(self.norm1(self.conv1(x)))))
        residual = x if self.downsample is None else self.downsample(x)
        return self.relu(out + residual)


class SparseResNet(nn.Module):
    """ME-style sparse ResNet (ResNet14 with the defaults): (M, in_channels) at stride 1 -> stride 32.

    Args:
        in_channels: feature channels of the input voxels (3 for xyz, 6 for xyz + rgb).
        out_channels: channels of the final k1 conv (the token width, 512 in RISE).
        planes: stage widths (``PAPER_PLANES`` or ``CPU_PLANES``).
        init_dim: width of conv1 (default ``planes[0]``, RISE: 64).
        layers: BasicBlocks per stage ((1, 1, 1, 1) = ResNet14, (2, 2, 2, 2) = ResNet18).
        bn_momentum: momentum of conv1's BatchNorm (RISE: 0.02); block BNs use 0.1 as in ME.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        planes: tuple[int, ...] = PAPER_PLANES,
        init_dim: int | None = None,
        layers: tuple[int, ...] = (1, 1, 1, 1),
        bn_momentum: float = 0.02,
    ) -> None:
        super().__init__()
        if len(planes) != len(layers) or not layers or min(layers) < 1:
            raise ValueError(f"planes {planes} and layers {layers} must have the same, non-zero length")
        init_dim = planes[0] if init_dim is None else init_dim
        self.conv1 = SparseConv3d(in_channels, init_dim, kernel_size=3, stride=1)
        self.bn1 = SparseBatchNorm(init_dim, momentum=bn_momentum)
        self.relu = SparseReLU()
        self.pool = SparseSumPool3d(kernel_size=2, stride=2)
        stages = []
        inplanes = init_dim
        for width, blocks in zip(planes, layers, strict=True):
            stage = [SparseBasicBlock(inplanes, width, stride=2)]
            stage += [SparseBasicBlock(width, width, stride=1) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*stage))
            inplanes = width
        self.stages = nn.ModuleList(stages)
        self.final = SparseConv3d(inplanes, out_channels, kernel_size=1, stride=1, bias=True)
        self.out_channels = out_channels
        self.out_tensor_stride = 2 ** (1 + len(planes))

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Stride-1 (M, in_channels) -> stride ``out_tensor_stride`` (M', out_channels)."""
        x = self.pool(self.relu(self.bn1(self.conv1(x))))
        for stage in self.stages:
            x = stage(x)
        return self.final(x)
