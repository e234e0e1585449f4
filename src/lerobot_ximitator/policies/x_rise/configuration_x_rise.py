"""Configuration of X-RISE: RISE plus the X-Imitator pose branch, as the LeRobot policy type `x_rise`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PolicyFeature

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.core.x_policy import InteractionConfigMixin
from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig


@PreTrainedConfig.register_subclass("x_rise")
@dataclass
class XRISEConfig(InteractionConfigMixin, RISEConfig):
    """X-RISE (paper section 3.3): RISE whose transformer decoder reads the shared encoder memory out
    with the projected past chunks as queries.

    phi_a(P_prev) and phi_p(A_prev) (Linear-ReLU-Linear, hidden 256, on each flattened (N, D) chunk)
    are d-sized queries; the decoder's readout for the past-pose query conditions the action head, the
    one for the past-action query the pose head, each on its own (no addition of F_vis). A sample or a
    chunk without a full past uses RISE's own readout. All RISE options apply, ``--policy.preset=cpu``
    included; the interaction options are under ``interaction`` (fusion "readout").

    Args:
        interaction: N, lambda, condition noise, phi and the pose head; see :class:`InteractionConfig`.
            Unlike the paper, ``interaction.rest_past_prob`` defaults to 0.5 for x_rise (see below).
            The default pose head is the shared lightweight one (2 UNet stages (64, 128), one DDIM step).
        pose_head_like_action_head: make the pose head a copy of the action head's settings (UNet
            size, scheduler, steps): the authors' X-RISE, whose pose head is as large as the action head
            (the paper's 71 M parameters). Overrides ``interaction.pose_head``.
        pose_feature: the ``observation.object_pose`` training target (shape (9n,)), moved out of
            ``input_features`` so that the policy never asks the env for it.
    """

    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    pose_head_like_action_head: bool = False
    pose_feature: PolicyFeature | None = None

    supported_fusions: ClassVar[tuple[str, ...]] = ("readout",)
    # The past's readout query also trains on an episode's first N frames (the past of a door at rest):
    # with the paper's rule (0) that query never sees them, and x_rise's second chunk in closed loop
    # falls behind rise's (door-open, 3 seeds: 3.3% against 22.0%; with 0.5: 27.3%,
    # benchmarks/results/x_rise_rest_past). Set --policy.interaction.rest_past_prob=0 for the paper's rule.
    default_rest_past_prob: ClassVar[float] = 0.5

    def __post_init__(self):
        super().__post_init__()  # applies the preset to the action head first
        if self.pose_head_like_action_head:
            for f in dataclasses.fields(self.action_head):
                setattr(self.interaction.pose_head, f.name, getattr(self.action_head, f.name))
        self.validate_interaction()
