"""Pre/post-processors of `x_dp3`: dp3's, plus normalisation of the object-pose training target."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.processing import make_pre_post_processors


def make_x_dp3_pre_post_processors(
    config: XDP3Config, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    # The pose feature is filled in by validate_features(); run it here too, so the processors can be
    # built before the policy (LeRobot builds them in either order). It is idempotent.
    config.validate_features()
    return make_pre_post_processors(config, dataset_stats, target_features={OBJECT_POSE: config.pose_feature})
