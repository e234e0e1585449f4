"""DP3, the 3D Diffusion Policy (Ze et al. 2024, "3D Diffusion Policy"), as a LeRobot policy.

    point cloud (B, n_obs, P, C) --PointNet--> (B, n_obs, 64) --+
                                                                  +--> F_vis (B, n_obs * 128)
    state       (B, n_obs, Ds)   --MLP-----> (B, n_obs, 64) ----+
    F_vis --FiLM--> conditional 1-d UNet --DDIM--> actions (B, H, action_dim)

Time indexing follows LeRobot's diffusion policy: the chunk starts at the first observation frame
(offset ``1 - n_obs_steps``) and the executed actions are chunk[n_obs_steps - 1 : + n_action_steps].
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead
from lerobot_ximitator.core.ema import ParameterEMA, lerobot_train_is_resuming, training_state_file
from lerobot_ximitator.core.validation import check_finite, check_observation
from lerobot_ximitator.encoders.pointnet import DP3ObservationEncoder
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation_settings import (
    adopt_dataset_observation_settings,
    check_observation_settings,
)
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
        # The EMA copy is created by the first update() (i.e. only in training), or restored when
        # lerobot-train resumes (from_pretrained): a policy loaded for evaluation holds the saved EMA
        # weights and needs no second copy.
        self._ema: ParameterEMA | None = None
        # Training: remember how the dataset's observations were made (checked at evaluation).
        adopt_dataset_observation_settings(config, kwargs.get("dataset_meta"))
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
        self._settings_checked = False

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
            obs = {k: batch[k] for k in (OBS_STATE, POINT_CLOUD)}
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

    def _predict_chunk(self, obs: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """A new chunk's executed actions (B, K, Da); called once per chunk (X- policies add to it)."""
        return self.executed(self.generate_chunk(obs, noise=noise))

    def _push_observation(self, batch: dict[str, Tensor]) -> None:
        """Append one (B, ...) frame to the observation queues (the first frame fills them)."""
        queued = self._queues[OBS_STATE]
        if queued and queued[-1].shape[0] != batch[OBS_STATE].shape[0]:
            # Queued frames and actions belong to the old rows: stacking or popping them would mix episodes.
            raise ValueError(
                f"batch size changed from {queued[-1].shape[0]} to {batch[OBS_STATE].shape[0]} without reset(); "
                "call policy.reset() when a new set of episodes starts"
            )
        self._queues = populate_queues(self._queues, {k: batch[k] for k in (OBS_STATE, POINT_CLOUD)})

    def _stacked_observation(self) -> dict[str, Tensor]:
        """The queued frames as (B, n_obs_steps, ...) tensors."""
        return {k: torch.stack(list(self._queues[k]), dim=1) for k in (OBS_STATE, POINT_CLOUD)}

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
            POINT_CLOUD: self.config.input_features[POINT_CLOUD],
            OBS_STATE: self.config.robot_state_feature,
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
