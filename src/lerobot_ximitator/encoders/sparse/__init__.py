"""Pure-PyTorch sparse 3-D convolution with MinkowskiEngine semantics, and RISE's sparse encoder.

* :mod:`.tensor`: packed coordinate keys, :class:`SparseTensor`, :func:`voxelize`, kernel maps (ME rules).
* :mod:`.layers`: :class:`SparseConv3d`, :class:`SparseSumPool3d`, :class:`SparseBatchNorm`, :class:`SparseReLU`.
* :mod:`.resnet`: :class:`SparseResNet` (RISE's ResNet14).
* :mod:`.encoder`: :class:`SparseEncoder` (points -> tokens, positions, padding mask).

See ``docs/sparse_encoder.md``.
"""

from .encoder import (
    SparseEncoder,
    SparseEncoderOutput,
    SparsePositionalEncoding,
    SparseTokens,
    pe_split,
    sine_table,
    sparse_to_tokens,
)
from .layers import SparseBatchNorm, SparseConv3d, SparseReLU, SparseSumPool3d, sparse_conv, sparse_sum_pool
from .resnet import CPU_PLANES, PAPER_PLANES, SparseBasicBlock, SparseResNet
from .tensor import (
    KernelMap,
    SparseCache,
    SparseTensor,
    kernel_offsets,
    pack_keys,
    unpack_keys,
    voxelize,
)

__all__ = [
    "CPU_PLANES",
    "PAPER_PLANES",
    "KernelMap",
    "SparseBasicBlock",
    "SparseBatchNorm",
    "SparseCache",
    "SparseConv3d",
    "SparseEncoder",
    "SparseEncoderOutput",
    "SparsePositionalEncoding",
    "SparseReLU",
    "SparseResNet",
    "SparseSumPool3d",
    "SparseTensor",
    "SparseTokens",
    "kernel_offsets",
    "pack_keys",
    "pe_split",
    "sine_table",
    "sparse_conv",
    "sparse_sum_pool",
    "sparse_to_tokens",
    "unpack_keys",
    "voxelize",
]
