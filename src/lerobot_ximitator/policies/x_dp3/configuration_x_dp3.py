"""Configuration of X-DP3: DP3 plus the X-Imitator pose branch, as the LeRobot policy type `x_dp3`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PolicyFeature

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.core.x_policy import InteractionConfigMixin
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config


@PreTrainedConfig.register_subclass("x_dp3")
@dataclass
class XDP3Config(InteractionConfigMixin, DP3Config):
    """X-DP3 (paper section 3.3): DP3's action head conditioned on F_vis + phi_a(P_prev), and a pose
    head conditioned on F_vis + phi_p(A_prev), with phi a 3-layer MLP on each flattened past chunk.

    All DP3 options apply. The interaction options are under ``interaction`` (e.g.
    ``--policy.interaction.n_cond_steps=8``, ``--policy.interaction.pose_loss_weight=1.0``); the
    pose target and the data windows come from :class:`InteractionConfigMixin`.

    Args:
        interaction: N, lambda, condition noise, phi and the pose head; see :class:`InteractionConfig`.
            Unlike the paper, ``interaction.rest_past_prob`` defaults to 0.5 for x_dp3 (see below).
        pose_feature: the ``observation.object_pose`` feature (shape (9n,)), read from the dataset.
            It is a training target, not a policy input: it is moved out of ``input_features``, so the
            policy never asks the env for it.
    """

    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    pose_feature: PolicyFeature | None = None

    # As for x_rise: with the paper's rule (0) the past-conditioned action path never trains on an
    # episode's first N frames, and at N = K = 8 the first chunk read with the past is read by a path
    # that has not seen such states (stick-push-v3, 3 seeds: 52.3% against 45.0%,
    # benchmarks/results/x_dp3_rest_past). Set --policy.interaction.rest_past_prob=0 for the paper's rule.
    default_rest_past_prob: ClassVar[float] = 0.5

    def __post_init__(self):
        super().__post_init__()
        self.validate_interaction()
