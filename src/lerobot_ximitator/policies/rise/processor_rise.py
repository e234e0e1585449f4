"""Pre/post-processors of `rise` (see :mod:`lerobot_ximitator.processing`; the point cloud stays in metres)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig
from lerobot_ximitator.processing import make_pre_post_processors


def make_rise_pre_post_processors(
    config: RISEConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_pre_post_processors(config, dataset_stats)
