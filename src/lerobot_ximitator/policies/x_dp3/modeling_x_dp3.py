"""X-DP3: DP3 plus the bidirectional action-pose interaction (X-Imitator, paper section 3.3).

    A_t = UNet_a( F_vis + phi_a(P_prev) )      the DP3 action head
    P_t = UNet_p( F_vis + phi_p(A_prev) )      a lightweight pose head

In training, P_prev and A_prev are the noise-augmented ground-truth chunks ``[t-N, t)`` of the
sample; at inference they are the policy's own predictions for the steps it executed (its
history), so no pose estimator runs. A sample or a chunk without a full past uses F_vis alone.
Everything beyond DP3 comes from :class:`~lerobot_ximitator.core.interaction.PoseActionInteraction`.
"""

from __future__ import annotations

from collections import deque

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_ximitator.core.interaction import PoseActionInteraction
from lerobot_ximitator.core.validation import check_finite
from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD
from lerobot_ximitator.policies.dp3.modeling_dp3 import DP3Policy
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import MISSING_POSE_HELP, XDP3Config


class XDP3Policy(DP3Policy):
    config_class = XDP3Config
    name = "x_dp3"

    def __init__(self, config: XDP3Config, **kwargs):
        super().__init__(config, **kwargs)
        self.interaction = PoseActionInteraction(
            config.interaction, self.action_dim, config.pose_dim, self.feature_dim, config.horizon
        )
        self.window = config.window

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "interaction"):  # DP3Policy.__init__ calls reset() before interaction exists
            self.interaction.history.reset()
        self._pose_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        # (B, 9n) normalised pose predicted for the frame of the last returned action
        self.current_pose: Tensor | None = None

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Joint loss L = L_action + lambda * L_pose.

        batch: as DP3, with ``action`` and ``observation.object_pose`` over the window
        ``[t - N, t + 1 - n_obs + H)`` (B, W, D) and their ``*_is_pad`` flags (B, W).
        """
        if OBJECT_POSE not in batch:
            raise KeyError(f"the training batch has no '{OBJECT_POSE}'. {MISSING_POSE_HELP}")
        check_finite(batch, (POINT_CLOUD, OBS_STATE, ACTION, OBJECT_POSE))
        f_vis = self.encode(batch)
        past_actions, target_actions = self.window.split(batch[ACTION])
        past_poses, target_poses = self.window.split(batch[OBJECT_POSE])
        has_past = self.window.has_past(batch["action_is_pad"]) & self.window.has_past(
            batch[f"{OBJECT_POSE}_is_pad"]
        )
        cond_action, cond_pose = self.interaction.training_conditions(
            f_vis, past_actions, past_poses, has_past
        )

        valid_a = valid_p = None
        if self.config.do_mask_loss_for_padding:
            valid_a = ~self.window.split_flags(batch["action_is_pad"])[1]
            valid_p = ~self.window.split_flags(batch[f"{OBJECT_POSE}_is_pad"])[1]
        loss_action = self.action_head.loss(target_actions, cond_action, valid_a)
        loss_pose = self.interaction.pose_head.loss(target_poses, cond_pose, valid_p)
        loss = self.interaction.joint_loss(loss_action, loss_pose)
        info = {"loss_action": loss_action.mean().item(), "loss_pose": loss_pose.mean().item()}
        return self._reduce(loss, reduction), info

    def generate_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """Action chunk (B, H, Da); the pose chunk (B, H, 9n) is kept in ``self.predicted_poses``.

        The action head depends only on F_vis and the PAST poses, so the pose head is not on the
        action's critical path: both sample from conditions known before either runs.
        """
        cond_action, cond_pose = self.interaction.inference_conditions(self.encode(obs))
        actions = self.action_head.sample(cond_action, noise=noise)
        self.predicted_poses = self.interaction.pose_head.sample(cond_pose)
        return actions

    def _queue_chunk(self, actions: Tensor) -> None:
        """Queue the executed actions, and record them with their predicted poses as the next condition."""
        super()._queue_chunk(actions)
        poses = self.executed(self.predicted_poses)
        self._pose_queue.extend(poses.transpose(0, 1))
        self.interaction.history.append(actions, poses)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        action = super().select_action(batch, noise=noise)
        self.current_pose = self._pose_queue.popleft()
        return action
