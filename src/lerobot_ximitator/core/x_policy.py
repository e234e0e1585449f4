"""What turns a base policy into an X- policy, written once for x_dp3, x_act and x_rise.

Mixins, each placed before the base class (as ``policies/x_dp3/`` does):

    @dataclass
    class XDP3Config(InteractionConfigMixin, DP3Config):
        interaction: InteractionConfig = field(default_factory=InteractionConfig)
        pose_feature: PolicyFeature | None = None

    class XDP3Policy(DiffusionInteractionMixin, DP3Policy):
        def __init__(self, config, **kwargs):
            super().__init__(config, **kwargs)
            self._build_interaction(self.feature_dim)

The config mixin adds the pose training target and the data windows. :class:`InteractionPolicyMixin`
adds the inference loop around the base's chunk prediction: read the history, predict the action
chunk (the policy's ``generate_actions``), start the pose branch (in the background unless
``interaction.async_pose_branch`` is off), keep the executed steps of both as the next condition, and
report ``current_pose``. :class:`DiffusionInteractionMixin` is that mixin for a base with a diffusion
action head (x_dp3, x_rise): it supplies ``forward`` and ``generate_actions`` from the interaction
mode's loss and sampling (:mod:`~lerobot_ximitator.core.modes`); x_act writes its own (ACT's L1 head).

Time indexing (docs/design.md, "Time indexing"): a chunk predicted at frame t covers frames
``t + target_start .. t + target_start + H - 1`` with ``target_start = 1 - n_obs_steps``; the
executed steps are frames ``t .. t + K - 1``; the condition of the chunk at t is frames
``t - N .. t - 1``, and it exists ("has past") only once N steps of the episode have been executed,
the inference twin of the training rule "no conditional frame before the episode start".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from lerobot.configs.types import PolicyFeature
from lerobot.utils.constants import ACTION
from torch import Tensor

from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead
from lerobot_ximitator.core.interaction import InteractionConfig, PoseActionInteraction
from lerobot_ximitator.core.modes import MODES
from lerobot_ximitator.core.validation import check_finite
from lerobot_ximitator.core.window import ChunkWindow
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.pose import num_objects

MISSING_POSE_HELP = (
    "X-Imitator policies learn from the target objects' poses: the training dataset must have the feature "
    f"'{OBJECT_POSE}' (float32, 9 values per object: [tx, ty, tz, R00, R10, R20, R01, R11, R21], world frame). "
    "Record MetaWorld demos that carry it with `lerobot-ximitator-record`, or add it to an existing dataset with "
    "lerobot_ximitator.data.object_pose.add_object_pose (see docs/datasets.md). Use the base policy type "
    "(e.g. --policy.type=dp3) to train without poses."
)


class InteractionConfigMixin:
    """Config side of an X- policy. The base config supplies ``n_obs_steps`` and ``horizon`` (H).

    The dataclass that mixes it in declares ``interaction: InteractionConfig`` and
    ``pose_feature: PolicyFeature | None``. ``observation.object_pose`` is a training target, not a
    policy input: :meth:`take_pose_feature` moves it from ``input_features`` to ``pose_feature``, so
    the policy never asks the env for it.
    """

    interaction: InteractionConfig
    pose_feature: PolicyFeature | None
    supported_fusions: ClassVar[tuple[str, ...]] = ("add",)
    """The ``interaction.fusion`` values this policy type's base can take (the first is its default)."""
    diffusion_action_head: ClassVar[bool] = True
    """Whether the base's action head is a diffusion head (the uni_aux and mba_cascade modes need one)."""
    default_rest_past_prob: ClassVar[float] = 0.0
    """``interaction.rest_past_prob`` when it is left unset (None): 0 is the paper's rule."""

    def validate_interaction(self) -> None:
        """Resolve and check the interaction settings against this config (call from ``__post_init__``)."""
        if self.interaction.fusion is None:
            self.interaction.fusion = self.supported_fusions[0]
        # Resolved here, not as a default_factory on the policy's config: draccus rebuilds a nested
        # config from its class defaults as soon as any of its fields is given on the command line,
        # so a per-policy factory would silently fall back to 0 with e.g. --policy.interaction.mode.
        if self.interaction.rest_past_prob is None:
            self.interaction.rest_past_prob = self.default_rest_past_prob
        if self.interaction.fusion not in self.supported_fusions:
            raise ValueError(
                f"{self.type} supports interaction.fusion in {list(self.supported_fusions)}, got "
                f"{self.interaction.fusion!r}"
            )
        self.interaction.validate(self.horizon)
        if MODES[self.interaction.mode].needs_diffusion_action_head and not self.diffusion_action_head:
            raise ValueError(
                f"{self.type} does not support interaction.mode={self.interaction.mode!r}: it needs a diffusion "
                f"action head (x_dp3, x_rise); {self.type} supports "
                f"{sorted(name for name, m in MODES.items() if not m.needs_diffusion_action_head)}"
            )

    @property
    def window(self) -> ChunkWindow:
        """The training window of ``action`` and ``observation.object_pose``: conditions + targets."""
        return ChunkWindow(self.interaction.n_cond_steps, 1 - self.n_obs_steps, self.horizon)

    @property
    def action_delta_indices(self) -> list[int]:
        return self.window.indices

    @property
    def delta_indices_overrides(self) -> dict[str, list[int]]:
        """Per-key windows that LeRobot's resolve_delta_timestamps cannot express (see data/windows.py)."""
        return {OBJECT_POSE: self.window.indices}

    def take_pose_feature(self) -> PolicyFeature:
        """Move ``observation.object_pose`` out of ``input_features`` (idempotent) and validate it.

        Called by ``validate_features`` and by the processor factories, so processors can be built
        before the policy. Raises ValueError with the fix when the feature is missing or malformed.
        """
        if self.input_features and OBJECT_POSE in self.input_features:
            self.pose_feature = self.input_features.pop(OBJECT_POSE)
        if self.pose_feature is None:
            raise ValueError(f"{self.type}: no '{OBJECT_POSE}' feature. {MISSING_POSE_HELP}")
        shape = tuple(self.pose_feature.shape)
        if len(shape) != 1:
            raise ValueError(f"'{OBJECT_POSE}' must be a flat vector of length 9*n, got shape {shape}")
        num_objects(shape[0])
        return self.pose_feature

    def validate_features(self) -> None:
        self.take_pose_feature()
        super().validate_features()

    @property
    def pose_dim(self) -> int:
        """9n, the size of one pose vector."""
        return self.take_pose_feature().shape[0]


@dataclass
class TrainingChunks:
    """One training batch cut into the interaction's pieces (see :meth:`InteractionPolicyMixin.split_training_batch`).

    past_actions (B, N, Da), past_poses (B, N, 9n): ground-truth conditions (frames t-N .. t-1).
    target_actions (B, H, Da), target_poses (B, H, 9n): targets (frames t+target_start ..).
    has_past (B,): False where a conditional frame lies before the episode start ("no past").
    action_has_past, pose_has_past (B,): has_past as each branch's Cond gets it under
        ``interaction.mode`` (:meth:`PoseActionInteraction.gate`; both = has_past when bidirectional).
    valid_actions, valid_poses (B, H) or None: False for padded targets (None when not masking).
    """

    past_actions: Tensor
    past_poses: Tensor
    target_actions: Tensor
    target_poses: Tensor
    has_past: Tensor
    action_has_past: Tensor
    pose_has_past: Tensor
    valid_actions: Tensor | None
    valid_poses: Tensor | None


def at_rest_past(window: ChunkWindow, poses: Tensor, pose_pad: Tensor) -> Tensor:
    """The past of an object at rest until its episode began (``interaction.rest_past_prob``).

    In the paper's rule a sample fewer than N steps into its episode has no past, so the action branch's
    past-conditioned path never trains on an episode's first frames; in closed loop a policy's own
    first chunk can leave it in states like those, read by that path (door-open, x_rise's second
    chunk: benchmarks/results/x_rise_study). Objects start an episode at rest, so the past they had is
    their first pose repeated.

    Args:
        window: the policy's window over ``poses``.
        poses: (B, W, 9n) ground-truth pose window; pose_pad: (B, W) its ``*_is_pad`` flags.
    Returns:
        (B, N, 9n): the window's past, each step before the episode start replaced by the episode's
        first pose (whatever the loader padded it with).
    """
    first = (~pose_pad).int().argmax(dim=1)  # window index of the first frame inside the episode
    first_pose = poses[torch.arange(poses.shape[0], device=poses.device), first]  # (B, 9n)
    past, _ = window.split(poses)
    past_pad, _ = window.split_flags(pose_pad)
    return torch.where(past_pad.unsqueeze(-1), first_pose.unsqueeze(1), past)


class InteractionPolicyMixin:
    """Policy side of an X- policy.

    The base policy supplies ``executed(chunk)`` (the executed steps of a (B, H, D) chunk),
    ``select_action`` and ``reset``, and calls ``_predict_chunk(obs, noise)`` once per new chunk
    (from ``select_action`` and ``predict_action_chunk``). The X- policy supplies
    ``self.interaction`` (a :class:`PoseActionInteraction`) and :meth:`generate_actions`.
    """

    interaction: PoseActionInteraction

    def generate_actions(
        self,
        obs: dict[str, Tensor],
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, Any]:
        """The action branch of one chunk, and F_vis for the pose branch.

        Args:
            obs: the base policy's stacked observation batch.
            past_actions: (B, N, Da) executed actions of frames t-N .. t-1 (zeros where no past).
            past_poses: (B, N, 9n) their predicted poses (zeros where no past).
            has_past: (B,) bool.
            noise: optional initial noise of the action head (diffusion heads).
        Returns:
            actions (B, H, Da), normalised, covering frames t + target_start ..., and the context
            (F_vis as the interaction's Cond takes it) that :meth:`PoseActionInteraction.predict_poses`
            turns into the pose chunk.
        """
        raise NotImplementedError

    def reset(self) -> None:
        super().reset()
        # The base __init__ calls reset() before the interaction module exists.
        if "interaction" in getattr(self, "_modules", {}):
            self.interaction.reset_inference()

    @property
    def current_pose(self) -> Tensor | None:
        """(B, 9n) normalised pose predicted for the frame of the last action ``select_action`` returned.

        None before the first action of an episode. Waits for the pose branch if it is still running.
        """
        return self.interaction.current_pose()

    def _predict_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One new chunk -> (B, K, Da): condition on the history, predict the actions, return them
        while the pose branch runs (the next chunk's :meth:`PoseActionInteraction.settle` collects it).
        """
        reference = next(v for v in obs.values() if isinstance(v, Tensor))
        past_actions, past_poses, has_past = self.interaction.past(reference)  # settles the last chunk
        action_has_past, pose_has_past = self.interaction.inference_gate(has_past)
        actions, context = self.generate_actions(obs, past_actions, past_poses, action_has_past, noise=noise)
        actions = self.executed(actions)
        self.interaction.start_chunk(actions, context, past_actions, pose_has_past, executed=self.executed)
        return actions

    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        action = super().select_action(batch, **kwargs)
        self.interaction.advance()
        return action

    def split_training_batch(self, batch: dict[str, Tensor], mask_padding: bool) -> TrainingChunks:
        """Cut ``action`` / ``observation.object_pose`` windows (B, W, D) into conditions and targets."""
        if OBJECT_POSE not in batch:
            raise KeyError(f"the training batch has no '{OBJECT_POSE}'. {MISSING_POSE_HELP}")
        check_finite(batch, (ACTION, OBJECT_POSE))
        window = self.config.window
        action_pad, pose_pad = batch[f"{ACTION}_is_pad"], batch[f"{OBJECT_POSE}_is_pad"]
        past_actions, target_actions = window.split(batch[ACTION])
        past_poses, target_poses = window.split(batch[OBJECT_POSE])
        valid_actions = valid_poses = None
        if mask_padding:
            valid_actions = ~window.split_flags(action_pad)[1]
            valid_poses = ~window.split_flags(pose_pad)[1]
        has_past = window.has_past(action_pad) & window.has_past(pose_pad)
        action_flags = has_past
        rest_prob = self.interaction.config.rest_past_prob
        if rest_prob > 0:  # no draw otherwise: the default trains as the paper's rule did
            past_poses = at_rest_past(window, batch[OBJECT_POSE], pose_pad)
            action_flags = has_past | (torch.rand(has_past.shape, device=has_past.device) < rest_prob)
        action_has_past, pose_has_past = self.interaction.gate(action_flags, training=True)
        pose_has_past = pose_has_past & has_past  # every mode's gate is flags & (reads that branch)
        return TrainingChunks(
            past_actions=past_actions,
            past_poses=past_poses,
            target_actions=target_actions,
            target_poses=target_poses,
            has_past=has_past,
            action_has_past=action_has_past,
            pose_has_past=pose_has_past,
            valid_actions=valid_actions,
            valid_poses=valid_poses,
        )


class DiffusionInteractionMixin(InteractionPolicyMixin):
    """An X- policy whose base samples its action chunk with a diffusion head from ``encode(obs)``.

    For x_dp3 and x_rise (bases: :class:`~lerobot_ximitator.policies.point_cloud_diffusion.PointCloudDiffusionPolicy`),
    which differ only in ``encode`` (F_vis: a vector for X-DP3, the readouts for X-RISE) and in the
    interaction's Cond. The base supplies ``encode``, ``base_condition`` (its own action condition
    from F_vis), ``action_head`` (a :class:`~lerobot_ximitator.core.diffusion_head.DiffusionChunkHead`)
    and ``_reduce``; the X- policy calls :meth:`_build_interaction` in its ``__init__``.
    """

    def _build_interaction(self, feature_dim: int) -> None:
        """The interaction module over a (B, feature_dim) action condition; a mode that widens the action
        head (uni_aux: [action, pose] per step) gets the base's action head rebuilt at that width."""
        cfg = self.config
        self.interaction = PoseActionInteraction(
            cfg.interaction, self.action_dim, cfg.pose_dim, feature_dim, cfg.horizon
        )
        width = self.interaction.mode.action_head_dim(self.action_dim, cfg.pose_dim)
        if width != self.action_dim:
            self.action_head = DiffusionChunkHead(width, cfg.horizon, feature_dim, cfg.action_head)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Joint loss L = L_action + lambda * L_pose, as ``interaction.mode`` defines it (:mod:`~.modes`).

        batch: the base's observations ((B, n_obs, ...) per key), ``action`` and
        ``observation.object_pose`` over the window ``[t - N, t + 1 - n_obs + H)`` (B, W, D) and their
        ``*_is_pad`` flags (B, W).
        """
        chunks = self.split_training_batch(batch, self.config.do_mask_loss_for_padding)
        check_finite(batch, self.config.observation_keys)
        f_vis = self.encode(batch)
        loss, loss_action, loss_pose = self.interaction.mode.diffusion_loss(self, f_vis, chunks)
        info = {"loss_action": loss_action.mean().item(), "loss_pose": loss_pose.mean().item()}
        return self._reduce(loss, reduction), info

    def generate_actions(
        self,
        obs: dict[str, Tensor],
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, Any]:
        """Action chunk (B, H, Da), and F_vis for the pose branch (or the poses, where the mode sampled
        them already: :meth:`~.modes.InteractionMode.diffusion_sample`)."""
        return self.interaction.mode.diffusion_sample(
            self, self.encode(obs), past_actions, past_poses, has_past, noise
        )
