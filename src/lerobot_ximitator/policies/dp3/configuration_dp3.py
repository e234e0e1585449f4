"""Configuration of DP3, the 3D Diffusion Policy (Ze et al. 2024), as a LeRobot policy type `dp3`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import DiffuserSchedulerConfig

from lerobot_ximitator.core.diffusion_head import DiffusionHeadConfig
from lerobot_ximitator.features import POINT_CLOUD


@PreTrainedConfig.register_subclass("dp3")
@dataclass
class DP3Config(PreTrainedConfig):
    """DP3: a PointNet point-cloud encoder plus a state MLP conditioning a 1-d UNet diffusion head.

    Inputs: ``observation.point_cloud`` (P, 3) xyz or (P, 6) xyz+rgb, and ``observation.state``.
    Output: ``action``. Defaults follow DP3's public MetaWorld setup ("simple" UNet).

    Args:
        n_obs_steps: observation frames fed to the policy (t-1 and t for DP3).
        horizon: H, length of the predicted action chunk, counted from the first observation frame.
        n_action_steps: K, actions executed per predicted chunk, starting at the current frame;
            at most ``horizon - n_obs_steps + 1``.
        use_point_color: use the rgb channels of a (P, 6) point cloud (DP3 uses xyz only).
        pointnet_dims: per-point MLP widths (each Linear + LayerNorm + ReLU).
        point_feature_dim: size of the point-cloud feature after the projection.
        state_mlp_dims: widths of the state MLP; the last is the state feature size.
        action_head: the conditional UNet and DDIM scheduler of the action diffusion head.
            "simple" DP3 = down_dims (128, 256, 384); full DP3 = (256, 512, 1024).
        do_mask_loss_for_padding: leave steps past the episode end out of the loss (LeRobot's
            diffusion default is False: the padded copies teach the policy to hold still).
        use_ema: keep an exponential moving average of the weights, updated by ``update()`` after
            every optimiser step (lerobot-train calls it), and save/evaluate the EMA weights.
        ema_power, ema_max_decay: EMA warm-up ``decay = min(max_decay, 1 - (1 + step) ** -power)``.
        observation_settings: how the training data's observations were made (camera, crop, points,
            state...), copied from the dataset's ``meta/x_metaworld.json`` when the policy is built for
            training; an env that announces other settings is refused at evaluation. None: unknown.
        check_observation_settings: refuse such an env (set False to evaluate anyway, knowingly).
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
    pointnet_dims: tuple[int, ...] = (64, 128, 256)
    point_feature_dim: int = 64
    state_mlp_dims: tuple[int, ...] = (64, 64)

    action_head: DiffusionHeadConfig = field(default_factory=DiffusionHeadConfig)
    do_mask_loss_for_padding: bool = False

    use_ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999

    observation_settings: dict[str, Any] | None = None
    check_observation_settings: bool = True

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
        if len(shape) != 2 or shape[1] not in (3, 6):
            raise ValueError(f"'{POINT_CLOUD}' must have shape (P, 3) or (P, 6), got {shape}")
        if self.use_point_color and shape[1] != 6:
            raise ValueError(f"use_point_color=True needs a (P, 6) point cloud, got {shape}")
        if self.robot_state_feature is None:
            raise ValueError(f"{self.type} needs an 'observation.state' input feature")
        if self.action_feature is None:
            raise ValueError(f"{self.type} needs an 'action' output feature")

    # --- derived sizes -----------------------------------------------------------------------

    @property
    def point_channels(self) -> int:
        return 6 if self.use_point_color else 3
