"""Sparse layers on :class:`~.tensor.SparseTensor`: convolution, sum-pool, BatchNorm, ReLU.

Convolution is gather-GEMM-scatter per kernel offset: the input rows of all pairs are gathered once
(``index_select``), split by offset, multiplied by that offset's (C_in, C_out) weight (``mm``) and
added into the output rows (``index_add_``, one call per offset, offsets in kernel order); the zero
offset of a stride-1 conv (every site to itself) is one dense ``mm``. Autograd runs through these ops,
no custom backward; the kernel maps are built once per forward and reused by the backward.

Determinism: within one offset every output row (and every input row) occurs at most once, and CPU
``index_add_`` / ``mean(0)`` reduce in a fixed order, so CPU results do not depend on the thread count
(:class:`SparseBatchNorm` avoids ATen's fused batch norm, which does). On CUDA the gather's backward
and the sum-pool accumulate with atomics: the last bits may vary between runs.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .tensor import KernelMap, SparseTensor


def sparse_conv(feats: Tensor, kmap: KernelMap, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """(M_in, C_in) feats, a kernel map, (K^3, C_in, C_out) weight -> (M_out, C_out) feats.

    ``out[o] = sum_k feats[i_k(o)] @ weight[k] (+ bias)`` over the offsets k whose input site exists.
    """
    # unbind once (its backward stacks the K^3 gradients) rather than weight[k] per offset (whose
    # backward would write each gradient into its own full-size zero tensor).
    w = weight.unbind(0)
    if kmap.identity is not None:
        out = feats @ w[kmap.identity]
    else:
        out = feats.new_zeros(kmap.num_out, weight.shape[2])
    if len(kmap.in_idx) > 0:
        gathered = feats.index_select(0, kmap.in_idx).split(kmap.counts)
        out_idx = kmap.out_idx.split(kmap.counts)
        for k, g in enumerate(gathered):
            if kmap.counts[k] > 0:
                out.index_add_(0, out_idx[k], g @ w[k])
    if bias is not None:
        out = out + bias
    return out


def sparse_sum_pool(feats: Tensor, kmap: KernelMap) -> Tensor:
    """(M_in, C) -> (M_out, C): each output site = the sum of its mapped input sites."""
    out = feats.clone() if kmap.identity is not None else feats.new_zeros(kmap.num_out, feats.shape[1])
    if len(kmap.in_idx) > 0:
        out = out.index_add(0, kmap.out_idx, feats.index_select(0, kmap.in_idx))
    return out


class SparseConv3d(nn.Module):
    """ME ``MinkowskiConvolution`` (hyper-cube kernel, dimension 3, no dilation).

    Args:
        in_channels, out_channels: C_in, C_out.
        kernel_size: K (kernel of K^3 offsets, see :func:`~.tensor.kernel_offsets`).
        stride: 1 keeps the input sites (submanifold for odd K); s > 1 maps to the floor set at
            tensor stride ``ts * s``.
        bias: add a learned (C_out,) bias.

    ``weight``: (K^3, C_in, C_out), ME's layout and init: ``U(+-1 / sqrt(C_in * K^3))``, bias alike.
    Forward: :class:`SparseTensor` (M_in, C_in) at stride ts -> (M_out, C_out) at stride ts * s.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, bias: bool = False
    ) -> None:
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.stride = kernel_size, stride
        self.weight = nn.Parameter(torch.empty(kernel_size**3, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_channels * self.kernel_size**3)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: SparseTensor) -> SparseTensor:
        assert x.cache is not None
        kmap = x.cache.kernel_map(x.tensor_stride, self.kernel_size, self.stride)
        out_ts = x.tensor_stride * self.stride
        feats = sparse_conv(x.feats, kmap, self.weight, self.bias)
        return SparseTensor(x.cache.coords[out_ts], feats, out_ts, x.cache)

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"stride={self.stride}, bias={self.bias is not None}"
        )


class SparseSumPool3d(nn.Module):
    """ME ``MinkowskiSumPooling``: output site = sum of the input sites in its kernel region.

    With kernel 2, stride 2 (RISE's pool): the sum of the <= 8 children ``o + {0, ts}^3``.
    """

    def __init__(self, kernel_size: int = 2, stride: int = 2) -> None:
        super().__init__()
        self.kernel_size, self.stride = kernel_size, stride

    def forward(self, x: SparseTensor) -> SparseTensor:
        assert x.cache is not None
        kmap = x.cache.kernel_map(x.tensor_stride, self.kernel_size, self.stride)
        out_ts = x.tensor_stride * self.stride
        return SparseTensor(x.cache.coords[out_ts], sparse_sum_pool(x.feats, kmap), out_ts, x.cache)

    def extra_repr(self) -> str:
        return f"kernel_size={self.kernel_size}, stride={self.stride}"


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over the (M, C) feature matrix (statistics over every voxel of the batch).

    Same parameters, buffers and update rule as ``nn.BatchNorm1d`` (biased variance to normalise,
    unbiased in the running estimate), but the batch statistics come from ``mean(0)`` / ``var(0)``:
    ATen's fused CPU batch norm reduces in a thread-count-dependent order (~1e-6 relative), these
    column reductions do not, so results do not depend on ``torch.get_num_threads()``.
    """

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        return x.replace_feats(self.normalize(x.feats))

    def normalize(self, feats: Tensor) -> Tensor:
        """(M, C) -> (M, C)."""
        if self.training or not self.track_running_stats:
            if feats.shape[0] < 2 and self.training:
                raise ValueError(
                    f"SparseBatchNorm in training needs more than 1 voxel per channel, got {feats.shape[0]} "
                    "(a tiny cloud at a coarse stride?)"
                )
            mean = feats.mean(dim=0)
            centered = feats - mean
            var = centered.square().mean(dim=0)  # biased, as batch norm normalises
            if self.training and self.track_running_stats:
                with torch.no_grad():
                    self.num_batches_tracked += 1
                    m = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                    n = feats.shape[0]
                    self.running_mean.lerp_(mean.detach(), m)
                    self.running_var.lerp_(var.detach() * (n / (n - 1)), m)
        else:
            centered = feats - self.running_mean
            var = self.running_var
        scale = torch.rsqrt(var + self.eps)
        if self.affine:
            return centered * (scale * self.weight) + self.bias
        return centered * scale


class SparseReLU(nn.Module):
    """ReLU on the features."""

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace_feats(F.relu(x.feats))
