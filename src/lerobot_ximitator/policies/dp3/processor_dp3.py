"""Pre/post-processors of `dp3` (see :mod:`lerobot_ximitator.processing` for the normalisation)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.processing import make_pre_post_processors


def make_dp3_pre_post_processors(
    config: DP3Config, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_pre_post_processors(config, dataset_stats)
