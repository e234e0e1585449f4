"""Input checks that turn silent NaNs into clear errors."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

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


def check_observation(
    policy: str,
    features: dict[str, Any],
    batch: dict[str, Tensor],
    missing_hint: str,
    shape_hint: str,
) -> None:
    """Fail clearly when an env's observation is not what a checkpoint was trained on.

    Args:
        policy: the policy type, for the messages.
        features: key -> PolicyFeature the policy reads (shape per row, without the batch dimension).
        batch: one observation per row, ``(B, *shape)`` tensors.
        missing_hint, shape_hint: how to fix a missing key / a shape mismatch (e.g. the env option).
    Raises:
        KeyError naming a missing key; ValueError for a shape that differs or a NaN/inf value.
    """
    for key, feature in features.items():
        if key not in batch:
            got = sorted(k for k in batch if k.startswith("observation"))
            raise KeyError(
                f"{policy} needs '{key}' in the observation (it was trained on {sorted(features)}), got {got}. "
                f"{missing_hint}"
            )
        if tuple(batch[key].shape[1:]) != tuple(feature.shape):
            raise ValueError(
                f"'{key}' has shape {tuple(batch[key].shape[1:])} per row but this checkpoint was trained on "
                f"{tuple(feature.shape)}: {shape_hint}"
            )
    check_finite(batch, features)
