"""Input checks that turn silent NaNs into clear errors."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor


def check_finite(batch: dict[str, Tensor], keys: Iterable[str]) -> None:
    """Raise a ValueError naming the key (and a first bad index) if any of ``keys`` holds NaN or inf."""
    for key in keys:
        value = batch.get(key)
        if not isinstance(value, Tensor) or not value.is_floating_point():
            continue
        finite = torch.isfinite(value)
        if not bool(finite.all()):
            bad = (~finite).nonzero()[0].tolist()
            raise ValueError(
                f"'{key}' contains NaN or inf (first at index {bad} of shape {tuple(value.shape)}). Fix the dataset "
                "or the env observation: X-Imitator policies never train or act on non-finite input."
            )
