"""What DP3 and RISE share: a point-cloud policy that predicts action chunks with a diffusion head.

Both read ``n_obs_steps`` frames of ``observation.point_cloud`` (DP3 also ``observation.state``),
turn them into one condition vector F_vis (:meth:`PointCloudDiffusionPolicy.encode`, the only
part that differs), and sample an H-step action chunk with a :class:`DiffusionChunkHead`, of
which ``n_action_steps`` are executed. The observation queues, the chunk bookkeeping of
``select_action``, the EMA of the weights and the input checks live here once.

Time indexing follows LeRobot's diffusion policy: the chunk starts at the first observation frame
(offset ``1 - n_obs_steps``) and the executed actions are chunk[n_obs_steps - 1 : + n_action_steps].
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import DiffuserSchedulerConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead, DiffusionHeadConfig
from lerobot_ximitator.core.ema import ParameterEMA, lerobot_train_is_resuming, training_state_file
from lerobot_ximitator.core.validation import check_finite, check_observation
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.settings import (
    adopt_dataset,
    check_observation_settings,
)
from lerobot_ximitator.policies.model_card import ModelCardMixin


@dataclass
class PointCloudDiffusionConfig(PreTrainedConfig):
    """Fields shared by ``dp3`` and ``rise`` (each policy type's docstring gives its defaults).

    Args:
        n_obs_steps: observation frames fed to the policy.
        horizon: H, length of the predicted action chunk, counted from the first observation frame.
        n_action_steps: K, actions executed per predicted chunk, starting at the current frame;
            at most ``horizon - n_obs_steps + 1``.
        use_point_color: use the rgb channels of a (P, 6) point cloud.
        action_head: the conditional UNet and noise scheduler of the action diffusion head.
        do_mask_loss_for_padding: leave steps past the episode end out of the loss (LeRobot's
            diffusion default is False: the padded copies teach the policy to hold still).
        use_ema: keep an exponential moving average of the weights, updated by ``update()`` after
            every optimiser step (lerobot-train calls it), and save/evaluate the EMA weights.
        ema_power, ema_max_decay: EMA warm-up ``decay = min(max_decay, 1 - (1 + step) ** -power)``.
        observation_settings: how the training data's observations were made (camera, crop, points,
            state...), copied from the dataset's sidecar (``meta/ximitator.json``) when the policy is built for
            training; an env that announces other settings is refused at evaluation. None: unknown.
        check_observation_settings: refuse such an env (set False to evaluate anyway, knowingly).
        dataset_env_type: the ``--env.type`` the training recording came from (its ``meta/info.json``), named
            when the checkpoint is evaluated in an env it does not fit. None: unknown.
        depth_cloud: how the training clouds were made from depth images (the cameras' calibration, the
            crop and sampling: ``{"calibration": ..., "settings": ...}``), copied from the dataset's sidecar
            when ``lerobot-ximitator-depth-to-cloud`` made the dataset; the preprocessor then makes the
            cloud from a robot's or env's depth images the same way (docs/rgbd.md). None: the observation
            has the cloud already.
        optimizer_*, scheduler_*: AdamW and LeRobot's diffusers LR schedule (``grad_clip_norm`` 0 =
            no clipping).
    """

    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    use_point_color: bool = False
    action_head: DiffusionHeadConfig = field(default_factory=DiffusionHeadConfig)
    do_mask_loss_for_padding: bool = False

    use_ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999

    observation_settings: dict[str, Any] | None = None
    check_observation_settings: bool = True
    dataset_env_type: str | None = None
    depth_cloud: dict[str, Any] | None = None

    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 10.0
    scheduler_name: str = "cosine"
    scheduler_warmup_steps: int = 500

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.n_obs_steps, int) or self.n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be an integer >= 1, got {self.n_obs_steps!r}")
        max_steps = self.horizon - self.n_obs_steps + 1
        if not isinstance(self.n_action_steps, int) or not 1 <= self.n_action_steps <= max_steps:
            raise ValueError(
                f"n_action_steps must be in [1, horizon - n_obs_steps + 1] = [1, {max_steps}] (the executed steps start "
                f"at the current frame, index n_obs_steps - 1 of the chunk); got {self.n_action_steps!r}"
            )
        self.action_head.validate(self.horizon, "action_head")

    # --- LeRobot hooks -----------------------------------------------------------------------

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name=self.scheduler_name, num_warmup_steps=self.scheduler_warmup_steps)

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def drop_n_last_frames(self) -> int:
        """Frames at each episode's end that lerobot-train never samples (its EpisodeAwareSampler reads this).

        ``horizon - n_action_steps - n_obs_steps + 1``, as LeRobot's diffusion policy: the last sampled
        frame still has all of its executed steps inside the episode, so at most K - 1 target steps are
        padding (as in DP3).
        """
        return self.horizon - self.n_action_steps - self.n_obs_steps + 1

    @property
    def reward_delta_indices(self) -> None:
        return None

    def validate_features(self) -> None:
        if POINT_CLOUD not in self.input_features:
            raise ValueError(
                f"{self.type} needs a '{POINT_CLOUD}' input feature of shape (P, 3) or (P, 6); the dataset/env gives "
                f"{sorted(self.input_features)}. Record MetaWorld demos with `lerobot-ximitator-record`."
            )
        shape = tuple(self.input_features[POINT_CLOUD].shape)
        if len(shape) == 1:
            raise ValueError(
                f"'{POINT_CLOUD}' has a dataset's flat shape {shape}: build the policy with the dataset's "
                "metadata (dataset_meta=..., as lerobot-train does) or give input_features its (P, C) shape "
                "(lerobot_ximitator.features.point_cloud_shape(dataset.meta.features[...]))"
            )
        if len(shape) != 2 or shape[1] not in (3, 6):
            raise ValueError(f"'{POINT_CLOUD}' must have shape (P, 3) or (P, 6), got {shape}")
        if self.use_point_color and shape[1] != 6:
            raise ValueError(f"use_point_color=True needs a (P, 6) point cloud, got {shape}")
        if self.action_feature is None:
            raise ValueError(f"{self.type} needs an 'action' output feature")

    # --- derived sizes -----------------------------------------------------------------------

    @property
    def point_channels(self) -> int:
        return 6 if self.use_point_color else 3

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The observation features the policy reads (and queues at inference)."""
        return (POINT_CLOUD,)


class PointCloudDiffusionPolicy(ModelCardMixin, PreTrainedPolicy):
    """The inference loop, training loss, EMA and checks of a point-cloud chunk-diffusion policy.

    A subclass calls ``super().__init__(config, **kwargs)``, builds its encoder, then
    :meth:`_build_action_head` with the size of its condition, then ``self.reset()``; and it
    implements :meth:`encode` (and :meth:`base_condition` when F_vis is not the condition itself).
    """

    config_class = PointCloudDiffusionConfig  # each policy type sets its own (LeRobot requires one here too)
    name = "point_cloud_diffusion"

    def __init__(self, config: PointCloudDiffusionConfig, **kwargs):
        super().__init__(config)
        # Training: the dataset's (P, C) cloud shape (stored flat), observation settings (checked at
        # evaluation) and depth-cloud recipe.
        adopt_dataset(config, kwargs.get("dataset_meta"))
        config.validate_features()
        self.config = config
        self.action_dim = config.action_feature.shape[0]
        # The EMA copy is created by the first update() (i.e. only in training), or restored when
        # lerobot-train resumes (from_pretrained): a policy loaded for evaluation holds the saved EMA
        # weights and needs no second copy.
        self._ema: ParameterEMA | None = None

    def _build_action_head(self, feature_dim: int) -> None:
        """The action diffusion head over (B, H, Da) chunks, conditioned on F_vis (B, feature_dim)."""
        self.feature_dim = feature_dim
        self.action_head = DiffusionChunkHead(
            self.action_dim, self.config.horizon, feature_dim, self.config.action_head
        )

    def encode(self, obs: dict[str, Tensor]) -> Any:
        """F_vis from stacked observations ((B, n_obs, P, C) points, ...): the base policy's condition."""
        raise NotImplementedError

    def base_condition(self, f_vis: Any) -> Tensor:
        """The action head's (B, feature_dim) condition from :meth:`encode`'s output (F_vis itself here)."""
        return f_vis

    # --- LeRobot API ---------------------------------------------------------------------------

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Clear the observation and action queues. lerobot-eval calls this when episodes start."""
        n = self.config.n_obs_steps
        self._queues = {key: deque(maxlen=n) for key in self.config.observation_keys}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)
        self._settings_checked = False

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Training loss.

        batch: ``observation.point_cloud`` (B, n_obs, P, C) (and the other ``observation_keys``,
        (B, n_obs, ...)), ``action`` (B, H, Da), ``action_is_pad`` (B, H).
        """
        check_finite(batch, (*self.config.observation_keys, ACTION))
        cond = self.base_condition(self.encode(batch))
        valid = ~batch["action_is_pad"] if self.config.do_mask_loss_for_padding else None
        loss = self.action_head.loss(batch[ACTION], cond, valid)
        return self._reduce(loss, reduction), {"loss_action": loss.mean().item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """The chunk API (LeRobot's async policy server calls it): the actions of ONE new chunk, (B, K, Da).

        ``batch`` is either one observation per row, as ``select_action`` takes it (``(B, P, C)``
        points, ``(B, Ds)`` state), which joins the observation queue of the last ``n_obs_steps``
        frames, or already stacked frames (``(B, n_obs_steps, P, C)``, ``(B, n_obs_steps, Ds)``).
        Each call predicts a new chunk and returns its K = ``n_action_steps`` executed steps; X-
        policies record exactly these K steps as executed (the condition of the next call).
        """
        if batch[POINT_CLOUD].ndim == 3:  # one frame per row
            self._check_observation(batch)
            self._push_observation(batch)
            obs = self._stacked_observation()
        else:
            obs = {k: batch[k] for k in self.config.observation_keys}
            check_finite(obs, obs)
        return self._predict_chunk(obs, noise=noise)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One action per env step, (B, Da); a new chunk is predicted every ``n_action_steps``."""
        self._check_observation(batch)
        self._push_observation(batch)
        if len(self._queues[ACTION]) == 0:
            actions = self._predict_chunk(self._stacked_observation(), noise=noise)
            self._queues[ACTION].extend(actions.transpose(0, 1))
        return self._queues[ACTION].popleft()

    def update(self) -> None:
        """Called by lerobot-train after each optimiser step: advance the EMA of the weights."""
        if not self.config.use_ema:
            return
        if self._ema is None:
            self._ema = self._new_ema()
        self._ema.step()

    # --- building blocks (shared with the X- policies) ------------------------------------------

    def generate_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """A full predicted action chunk (B, H, Da) from stacked observations."""
        return self.action_head.sample(self.base_condition(self.encode(obs)), noise=noise)

    def executed(self, chunk: Tensor) -> Tensor:
        """(B, H, D) chunk -> (B, n_action_steps, D): the steps executed, from the current frame on."""
        start = self.config.n_obs_steps - 1
        return chunk[:, start : start + self.config.n_action_steps]

    def _predict_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """A new chunk's executed actions (B, K, Da); called once per chunk (X- policies add to it)."""
        return self.executed(self.generate_chunk(obs, noise=noise))

    def _push_observation(self, batch: dict[str, Tensor]) -> None:
        """Append one (B, ...) frame to the observation queues (the first frame fills them)."""
        keys = self.config.observation_keys
        queued = self._queues[keys[0]]
        if queued and queued[-1].shape[0] != batch[keys[0]].shape[0]:
            # Queued frames and actions belong to the old rows: stacking or popping them would mix episodes.
            raise ValueError(
                f"batch size changed from {queued[-1].shape[0]} to {batch[keys[0]].shape[0]} without reset(); "
                "call policy.reset() when a new set of episodes starts"
            )
        self._queues = populate_queues(self._queues, {k: batch[k] for k in keys})

    def _stacked_observation(self) -> dict[str, Tensor]:
        """The queued frames as (B, n_obs_steps, ...) tensors."""
        return {k: torch.stack(list(self._queues[k]), dim=1) for k in self.config.observation_keys}

    @staticmethod
    def _reduce(loss: Tensor, reduction: str) -> Tensor:
        if reduction == "none":
            return loss
        if reduction == "mean":
            return loss.mean()
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")

    def _check_observation(self, batch: dict[str, Tensor]) -> None:
        """Fail clearly when the env does not give what the checkpoint was trained on."""
        features = {
            key: self.config.robot_state_feature if key == OBS_STATE else self.config.input_features[key]
            for key in self.config.observation_keys
        }
        check_observation(
            self.name,
            features,
            batch,
            missing_hint="Use an env that provides it, e.g. --env.type=x_metaworld",
            shape_hint="configure the env to match (e.g. --env.obs.num_points)",
        )
        if not self._settings_checked:
            check_observation_settings(
                self.config.observation_settings, batch, self.config.check_observation_settings
            )
            self._settings_checked = True

    # --- EMA weights: evaluated, saved, resumable ----------------------------------------------

    def _new_ema(self) -> ParameterEMA:
        return ParameterEMA(self, self.config.ema_max_decay, self.config.ema_power)

    def train(self, mode: bool = True):
        """Evaluation mode uses the EMA weights (as DP3 evaluates); training mode the raw ones."""
        super().train(mode)
        if self._ema is not None:
            self._ema.apply(not mode)
        return self

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, resume_training: bool | None = None, **kwargs):
        """LeRobot's loader, plus the EMA training state when resuming a lerobot-train run.

        The loaded weights are the EMA weights (what ``model.safetensors`` holds). When
        ``resume_training`` (default: this process is ``lerobot-train --resume=true``) and the
        checkpoint has ``training_state/ema_state.safetensors``, the raw weights, the EMA shadow and
        the EMA step are restored as well: ``train()`` then continues exactly where the run stopped,
        while ``eval()`` still evaluates the EMA weights. Fine-tuning (``--policy.path``) starts from
        the EMA weights with a fresh EMA.
        """
        policy = super().from_pretrained(pretrained_name_or_path, **kwargs)
        if resume_training is None:
            resume_training = lerobot_train_is_resuming()
        state_file = training_state_file(pretrained_name_or_path)
        if resume_training and policy.config.use_ema:
            if state_file is None or not state_file.is_file():
                logging.warning(
                    "resuming %s without an EMA training state (%s): training continues from the EMA weights "
                    "with a fresh EMA", pretrained_name_or_path, state_file,
                )  # fmt: skip
            else:
                policy._ema = ParameterEMA.resume(
                    policy, state_file, policy.config.ema_max_decay, policy.config.ema_power
                )
                policy.train(policy.training)  # re-apply the current mode with the restored EMA
        return policy

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """``model.safetensors`` holds the EMA weights when EMA is on (what DP3 evaluates).

        In a lerobot-train checkpoint (``.../<step>/pretrained_model``) the raw weights, the EMA
        shadow and the EMA step also go to ``<step>/training_state/ema_state.safetensors`` for
        ``--resume``. A pre-gathered ``state_dict`` (FSDP) gets its parameters replaced by the EMA ones.
        """
        if self._ema is None:
            return super()._save_pretrained(save_directory, state_dict=state_dict)
        state_file = training_state_file(save_directory)
        if state_dict is not None:
            ema = self._ema.ema_state_dict()
            bad = [k for k, v in ema.items() if k not in state_dict or state_dict[k].shape != v.shape]
            if bad:
                raise RuntimeError(
                    f"cannot save EMA weights into the given state dict (parameters {bad[:3]} are missing or "
                    "sharded); train with --policy.use_ema=false under this distributed setup"
                )
            if state_file is not None:
                self._ema.save_training_state(state_file, raw={k: state_dict[k] for k in ema})
            state_dict = {**state_dict, **{k: v.to(state_dict[k]) for k, v in ema.items()}}
            return super()._save_pretrained(save_directory, state_dict=state_dict)
        if state_file is not None:
            self._ema.save_training_state(state_file)
        was_applied = self._ema.applied
        self._ema.apply(True)
        try:
            super()._save_pretrained(save_directory)
        finally:
            self._ema.apply(was_applied)
