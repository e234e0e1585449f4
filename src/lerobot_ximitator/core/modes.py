"""The interaction modes: the method and the paper's ablations, each a small strategy chosen once.

``interaction.mode`` names one :class:`InteractionMode` of :data:`MODES`; :class:`PoseActionInteraction`
picks it when the policy is built, and nothing else branches on the mode's name. A mode decides:

* :meth:`~InteractionMode.gate`: which branch reads its past chunk (a branch that does not is
  conditioned on F_vis alone, as a row without a past);
* which modules exist (``has_pose_head``: a pose head and phi; ``has_cascade``: MBA's cascade MLP;
  :meth:`~InteractionMode.action_head_dim`: the width of the base's action head);
* for bases whose action head is a diffusion head (x_dp3, x_rise; ``needs_diffusion_action_head``):
  the training loss (:meth:`~InteractionMode.diffusion_loss`) and the sampling of one chunk
  (:meth:`~InteractionMode.diffusion_sample`).

The bidirectional method is the base class; every ablation overrides only what it changes.

=========================  ==========================================  ==========================
mode                       training                                    inference
=========================  ==========================================  ==========================
``bidirectional``          action head on F_vis + phi_a(past poses),   the same, from the
                           pose head on F_vis + phi_p(past actions)    policy's own history
``past_pose_to_action``    only the action branch reads its past       the same
``past_action_to_pose``    only the pose branch reads its past         the same
``sep_aux``                both heads on F_vis (pose head auxiliary)   the same
``hybrid``                 per batch, with ``hybrid_prob``, as         as sep_aux
                           bidirectional, otherwise as sep_aux
``uni_aux``                ONE diffusion head (the base's, widened)    both from the one sample
                           over [action, pose] per step, on F_vis
``mba_cascade`` (MBA)      pose head on F_vis; action head on          poses first, then actions,
                           cascade(F_vis, the pose head's own sample)  within the step
=========================  ==========================================  ==========================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor


@dataclass
class SampledPoses:
    """The pose chunk (B, H, pose_dim), already sampled with the actions (uni_aux, mba_cascade): the
    "context" such a mode hands to the pose branch, which then has nothing left to compute."""

    poses: Tensor


@dataclass(frozen=True)
class InteractionMode:
    """The bidirectional interaction (the method); the ablations below change parts of it.

    Attributes:
        name: the ``interaction.mode`` value.
        reads: (the action branch reads the past poses, the pose branch reads the past actions).
        needs_diffusion_action_head: the mode replaces or feeds the base's action head (x_act refuses it).
        has_pose_head: the interaction has a pose head and phi (uni_aux: the action head predicts poses).
        has_cascade: the interaction has MBA's cascade MLP.

    The ``diffusion_*`` methods take the policy (``DiffusionInteractionMixin``): its ``interaction``,
    ``action_head`` (a :class:`~.diffusion_head.DiffusionChunkHead`), ``base_condition`` and ``action_dim``.
    """

    name: str
    reads: tuple[bool, bool]
    needs_diffusion_action_head: bool = False
    has_pose_head: bool = True
    has_cascade: bool = False

    def gate(self, has_past: Tensor, training: bool, hybrid_prob: float) -> tuple[Tensor, Tensor]:
        """(B,) has_past -> the flags each branch's Cond gets: (action branch, pose branch)."""
        reads_poses, reads_actions = self.reads
        return has_past & reads_poses, has_past & reads_actions

    def action_head_dim(self, action_dim: int, pose_dim: int) -> int:
        """Width of the action head's sample: one action."""
        return action_dim

    def diffusion_loss(self, policy: Any, f_vis: Any, chunks: Any) -> tuple[Tensor, Tensor, Tensor]:
        """(loss, loss_action, loss_pose), each (B,): L = L_action + lambda * L_pose on noise-augmented
        ground-truth conditions. ``chunks``: :class:`~.x_policy.TrainingChunks`."""
        inter = policy.interaction
        cond_action, cond_pose = inter.training_conditions(
            f_vis,
            chunks.past_actions,
            chunks.past_poses,
            chunks.action_has_past,
            pose_has_past=chunks.pose_has_past,
        )
        return self._losses(policy, chunks, cond_action, cond_pose)

    def _losses(self, policy: Any, chunks: Any, cond_action: Tensor, cond_pose: Tensor):
        inter = policy.interaction
        loss_action = policy.action_head.loss(chunks.target_actions, cond_action, chunks.valid_actions)
        loss_pose = inter.pose_head.loss(chunks.target_poses, cond_pose, chunks.valid_poses)
        return inter.joint_loss(loss_action, loss_pose), loss_action, loss_pose

    def diffusion_sample(
        self,
        policy: Any,
        f_vis: Any,
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        noise: Tensor | None,
    ) -> tuple[Tensor, Any]:
        """The action chunk (B, H, Da) and the pose branch's context (here F_vis).

        The action head depends only on F_vis and the PAST poses, so the pose head is not on the
        action's critical path: the core samples it from F_vis afterwards, in the background.
        """
        cond_action = policy.interaction.action_condition(f_vis, past_poses, has_past)
        return policy.action_head.sample(cond_action, noise=noise), f_vis


@dataclass(frozen=True)
class HybridMode(InteractionMode):
    """Each training batch, with probability ``hybrid_prob``, bidirectional; otherwise sep_aux. At
    inference sep_aux (the paper's "only keeps the action branch")."""

    def gate(self, has_past: Tensor, training: bool, hybrid_prob: float) -> tuple[Tensor, Tensor]:
        # One coin per batch from the global RNG (call once per batch / chunk).
        reads = training and bool(torch.rand(()) < hybrid_prob)
        return has_past & reads, has_past & reads


@dataclass(frozen=True)
class UniAuxMode(InteractionMode):
    """One diffusion head (the base's action head, widened to action + pose per step) on F_vis."""

    def action_head_dim(self, action_dim: int, pose_dim: int) -> int:
        return action_dim + pose_dim

    def diffusion_loss(self, policy: Any, f_vis: Any, chunks: Any) -> tuple[Tensor, Tensor, Tensor]:
        target = torch.cat([chunks.target_actions, chunks.target_poses], dim=-1)
        valid = None if chunks.valid_actions is None else chunks.valid_actions & chunks.valid_poses
        per_dim = policy.action_head.loss(target, policy.base_condition(f_vis), valid, per_dim=True)
        a = policy.action_dim
        return per_dim.mean(1), per_dim[:, :a].mean(1), per_dim[:, a:].mean(1)

    def diffusion_sample(self, policy, f_vis, past_actions, past_poses, has_past, noise):
        """Actions and poses from one sample (``noise``: (B, H, Da + 9n))."""
        joint = policy.action_head.sample(policy.base_condition(f_vis), noise=noise)
        return joint[..., : policy.action_dim], SampledPoses(joint[..., policy.action_dim :])


@dataclass(frozen=True)
class MBACascadeMode(InteractionMode):
    """MBA (a prior method): the pose head samples the pose chunk from F_vis, and the action head is
    conditioned on ``cascade(F_vis, that chunk)``, in training too (the sample, not the ground truth)."""

    def diffusion_loss(self, policy: Any, f_vis: Any, chunks: Any) -> tuple[Tensor, Tensor, Tensor]:
        inter = policy.interaction
        cond_action, cond_pose = inter.training_conditions(
            f_vis,
            chunks.past_actions,
            chunks.past_poses,
            chunks.action_has_past,
            pose_has_past=chunks.pose_has_past,
        )
        cond_action = inter.cascade(cond_action, inter.pose_head.sample(cond_pose))
        return self._losses(policy, chunks, cond_action, cond_pose)

    def diffusion_sample(self, policy, f_vis, past_actions, past_poses, has_past, noise):
        """The poses first, on the critical path, then the actions conditioned on them (as MBA)."""
        inter = policy.interaction  # has_past is all False here: no across-step history
        cond_action = inter.action_condition(f_vis, past_poses, has_past)
        poses = inter.pose_head.sample(inter.pose_condition(f_vis, past_actions, has_past))
        actions = policy.action_head.sample(inter.cascade(cond_action, poses), noise=noise)
        return actions, SampledPoses(poses)


MODES: dict[str, InteractionMode] = {
    "bidirectional": InteractionMode("bidirectional", (True, True)),
    "past_pose_to_action": InteractionMode("past_pose_to_action", (True, False)),
    "past_action_to_pose": InteractionMode("past_action_to_pose", (False, True)),
    "sep_aux": InteractionMode("sep_aux", (False, False)),
    "hybrid": HybridMode("hybrid", (True, True)),
    "uni_aux": UniAuxMode("uni_aux", (False, False), needs_diffusion_action_head=True, has_pose_head=False),
    "mba_cascade": MBACascadeMode(
        "mba_cascade", (False, False), needs_diffusion_action_head=True, has_cascade=True
    ),
}
"""``interaction.mode`` -> its strategy. The two one-way across-step variants are not in the paper."""
