"""X-DP3: DP3 plus the bidirectional action-pose interaction (X-Imitator, paper section 3.3).

    A_t = UNet_a( F_vis + phi_a(P_prev) )      the DP3 action head
    P_t = UNet_p( F_vis + phi_p(A_prev) )      a lightweight pose head

In training, P_prev and A_prev are the noise-augmented ground-truth chunks ``[t-N, t)`` of the
sample; at inference they are the policy's own predictions for the steps it executed (its
history), so no pose estimator runs. A sample or a chunk without a full past uses F_vis alone.
Everything beyond DP3 comes from the shared core: :class:`PoseActionInteraction` (phi, Cond, pose
head, history) and :class:`InteractionPolicyMixin` (windows, history bookkeeping, current_pose).
"""

from __future__ import annotations

from lerobot.utils.constants import OBS_STATE
from torch import Tensor

from lerobot_ximitator.core.interaction import PoseActionInteraction
from lerobot_ximitator.core.validation import check_finite
from lerobot_ximitator.core.x_policy import InteractionPolicyMixin
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.policies.dp3.modeling_dp3 import DP3Policy
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config


class XDP3Policy(InteractionPolicyMixin, DP3Policy):
    config_class = XDP3Config
    name = "x_dp3"

    def __init__(self, config: XDP3Config, **kwargs):
        super().__init__(config, **kwargs)
        self.interaction = PoseActionInteraction(
            config.interaction, self.action_dim, config.pose_dim, self.feature_dim, config.horizon
        )

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Joint loss L = L_action + lambda * L_pose.

        batch: as DP3, with ``action`` and ``observation.object_pose`` over the window
        ``[t - N, t + 1 - n_obs + H)`` (B, W, D) and their ``*_is_pad`` flags (B, W).
        """
        chunks = self.split_training_batch(batch, self.config.do_mask_loss_for_padding)
        check_finite(batch, (POINT_CLOUD, OBS_STATE))
        f_vis = self.encode(batch)
        cond_action, cond_pose = self.interaction.training_conditions(
            f_vis, chunks.past_actions, chunks.past_poses, chunks.has_past
        )
        loss_action = self.action_head.loss(chunks.target_actions, cond_action, chunks.valid_actions)
        loss_pose = self.interaction.pose_head.loss(chunks.target_poses, cond_pose, chunks.valid_poses)
        loss = self.interaction.joint_loss(loss_action, loss_pose)
        info = {"loss_action": loss_action.mean().item(), "loss_pose": loss_pose.mean().item()}
        return self._reduce(loss, reduction), info

    def generate_actions(
        self,
        obs: dict[str, Tensor],
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Action chunk (B, H, Da), and F_vis (B, C) for the pose branch.

        The action head depends only on F_vis and the PAST poses, so the pose head is not on the
        action's critical path: the core samples it from F_vis afterwards, in the background.
        """
        f_vis = self.encode(obs)
        actions = self.action_head.sample(
            self.interaction.action_condition(f_vis, past_poses, has_past), noise=noise
        )
        return actions, f_vis
