"""DP3, the 3D Diffusion Policy (Ze et al. 2024, "3D Diffusion Policy"), as a LeRobot policy.

    point cloud (B, n_obs, P, C) --PointNet--> (B, n_obs, 64) --+
                                                                  +--> F_vis (B, n_obs * 128)
    state       (B, n_obs, Ds)   --MLP-----> (B, n_obs, 64) ----+
    F_vis --FiLM--> conditional 1-d UNet --DDIM--> actions (B, H, action_dim)

Time indexing follows LeRobot's diffusion policy: the chunk starts at the first observation frame
(offset ``1 - n_obs_steps``) and the executed actions are chunk[n_obs_steps - 1 : + n_action_steps].
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead
from lerobot_ximitator.core.validation import check_finite
from lerobot_ximitator.encoders.pointnet import DP3ObservationEncoder
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config


class DP3Policy(PreTrainedPolicy):
    config_class = DP3Config
    name = "dp3"

    def __init__(self, config: DP3Config, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.encoder = DP3ObservationEncoder(
            point_channels=config.point_channels,
            state_dim=config.robot_state_feature.shape[0],
            pointnet_dims=tuple(config.pointnet_dims),
            point_out_dim=config.point_feature_dim,
            state_mlp_dims=tuple(config.state_mlp_dims),
        )
        self.feature_dim = self.encoder.out_dim * config.n_obs_steps
        self.action_dim = config.action_feature.shape[0]
        self.action_head = DiffusionChunkHead(
            self.action_dim, config.horizon, self.feature_dim, config.action_head
        )
        # The EMA copy is created by the first update() (i.e. only in training): a policy loaded with
        # from_pretrained already holds the saved EMA weights and needs no second copy.
        self._ema = None
        self._ema_applied = False
        self.reset()

    # --- LeRobot API ---------------------------------------------------------------------------

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Clear the observation and action queues. lerobot-eval calls this when episodes start."""
        n = self.config.n_obs_steps
        self._queues = {
            OBS_STATE: deque(maxlen=n),
            POINT_CLOUD: deque(maxlen=n),
            ACTION: deque(maxlen=self.config.n_action_steps),
        }

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Training loss.

        batch: ``observation.point_cloud`` (B, n_obs, P, C), ``observation.state`` (B, n_obs, Ds),
        ``action`` (B, H, Da), ``action_is_pad`` (B, H).
        """
        check_finite(batch, (POINT_CLOUD, OBS_STATE, ACTION))
        f_vis = self.encode(batch)
        valid = ~batch["action_is_pad"] if self.config.do_mask_loss_for_padding else None
        loss = self.action_head.loss(batch[ACTION], f_vis, valid)
        return self._reduce(loss, reduction), {"loss_action": loss.mean().item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """The actions to execute: (B, n_action_steps, Da).

        Uses the observation queues when ``select_action`` has filled them, else the batch itself
        (which must then hold ``n_obs_steps`` frames: (B, n_obs, ...)).
        """
        if any(len(q) > 0 for k, q in self._queues.items() if k != ACTION):
            obs = {k: torch.stack(list(self._queues[k]), dim=1) for k in (OBS_STATE, POINT_CLOUD)}
        else:
            obs = {k: batch[k] for k in (OBS_STATE, POINT_CLOUD)}
        return self.executed(self.generate_chunk(obs, noise=noise))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One action per env step, (B, Da); a new chunk is predicted every ``n_action_steps``."""
        self._check_observation(batch)
        self._queues = populate_queues(self._queues, {k: batch[k] for k in (OBS_STATE, POINT_CLOUD)})
        if len(self._queues[ACTION]) == 0:
            self._queue_chunk(self.predict_action_chunk(batch, noise=noise))
        return self._queues[ACTION].popleft()

    def update(self) -> None:
        """Called by lerobot-train after each optimiser step: advance the EMA of the weights."""
        if not self.config.use_ema:
            return
        if self._ema is None:
            from diffusers.training_utils import EMAModel

            self._ema = EMAModel(
                self.parameters(), decay=self.config.ema_max_decay, use_ema_warmup=True, inv_gamma=1.0,
                power=self.config.ema_power,
            )  # fmt: skip
        self._ema.step(self.parameters())

    # --- building blocks (shared with X-DP3) ---------------------------------------------------

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """F_vis: (B, n_obs, P, C) points and (B, n_obs, Ds) state -> (B, feature_dim)."""
        points = obs[POINT_CLOUD][..., : self.config.point_channels]
        batch, n_obs = points.shape[:2]
        feats = self.encoder(points.flatten(0, 1), obs[OBS_STATE].flatten(0, 1))
        return feats.reshape(batch, n_obs * self.encoder.out_dim)

    def generate_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """A full predicted action chunk (B, H, Da) from stacked observations."""
        return self.action_head.sample(self.encode(obs), noise=noise)

    def executed(self, chunk: Tensor) -> Tensor:
        """(B, H, D) chunk -> (B, n_action_steps, D): the steps executed, from the current frame on."""
        start = self.config.n_obs_steps - 1
        return chunk[:, start : start + self.config.n_action_steps]

    def _queue_chunk(self, actions: Tensor) -> None:
        """Queue the (B, K, Da) executed actions of a new chunk."""
        self._queues[ACTION].extend(actions.transpose(0, 1))

    @staticmethod
    def _reduce(loss: Tensor, reduction: str) -> Tensor:
        if reduction == "none":
            return loss
        if reduction == "mean":
            return loss.mean()
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")

    def _check_observation(self, batch: dict[str, Tensor]) -> None:
        """Fail clearly when the env does not give what the checkpoint was trained on."""
        for key, feature in (
            (POINT_CLOUD, self.config.input_features[POINT_CLOUD]),
            (OBS_STATE, self.config.robot_state_feature),
        ):
            if key not in batch:
                raise KeyError(
                    f"{self.name} needs '{key}' in the observation (got {sorted(batch)}); use an env that provides "
                    "it, e.g. --env.type=x_metaworld"
                )
            if tuple(batch[key].shape[1:]) != tuple(feature.shape):
                raise ValueError(
                    f"'{key}' has shape {tuple(batch[key].shape[1:])} per row but this checkpoint was trained on "
                    f"{tuple(feature.shape)}: configure the env to match (e.g. --env.num_points)"
                )
        check_finite(batch, (POINT_CLOUD, OBS_STATE))

    # --- EMA weights for saving and evaluation -------------------------------------------------

    def train(self, mode: bool = True):
        """Evaluation mode uses the EMA weights (as DP3 evaluates); training mode the raw ones."""
        super().train(mode)
        if self._ema is not None:
            self._apply_ema(not mode)
        return self

    def _apply_ema(self, on: bool) -> None:
        if on == self._ema_applied:
            return
        params = list(self.parameters())
        self._ema.to(device=params[0].device)
        if on:
            self._ema.store(params)
            self._ema.copy_to(params)
        else:
            self._ema.restore(params)
        self._ema_applied = on

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """Save the EMA weights when EMA is on (what DP3 evaluates); the raw ones are kept in memory."""
        was_applied = self._ema_applied
        if self._ema is not None:
            self._apply_ema(True)
        try:
            super()._save_pretrained(save_directory, state_dict=state_dict)
        finally:
            if self._ema is not None:
                self._apply_ema(was_applied)
