"""Pre/post-processors of `x_rise`: rise's, plus normalisation of the object-pose training target."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig
from lerobot_ximitator.processing import make_pre_post_processors


def make_x_rise_pre_post_processors(
    config: XRISEConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    # Idempotent; lets the processors be built before the policy (see processor_x_dp3.py).
    config.validate_features()
    return make_pre_post_processors(config, dataset_stats, target_features={OBJECT_POSE: config.pose_feature})
