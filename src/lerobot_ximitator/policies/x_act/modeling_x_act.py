"""X-ACT: LeRobot's ACT plus the bidirectional action-pose interaction (X-Imitator, paper section 3.3).

    F_vis  = ACT's visual tokens (ResNet layer4 cells of every camera, projected to d_model)
    F_pose = phi_a(P_prev, F_vis)    N tokens: per-step projection, self-attention, cross-attention to F_vis
    F_act  = phi_p(A_prev, F_vis)
    A_t    = ACT( [latent, state, F_pose, F_vis] )                     concat fusion
    P_t    = PoseHead( mean(F_vis) + mean(F_act) )                     the shared lightweight head

In training, P_prev and A_prev are the noise-augmented ground-truth chunks ``[t-N, t)`` of the sample,
and the CVAE encoder and the L1 loss see the target slice ``[t, t+H)`` only; at inference they are
the policy's own predictions for the steps it executed (its history), so no pose estimator runs.
A row without a full past runs ACT's sequence as it is, without the N tokens: no-past rows are
decoded apart from the others, which is exactly "the tokens have no effect", also in a mixed batch.

Everything beyond ACT comes from the shared core: phi and Cond (:class:`ConcatCond`), the pose head,
the condition noise and the history (:class:`PoseActionInteraction`), and the windows and
``current_pose`` (:class:`InteractionPolicyMixin`).
"""

from __future__ import annotations

import torch
from lerobot.policies.act.modeling_act import ACT, ACTPolicy
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from lerobot_ximitator.core.conditions import VisualTokens
from lerobot_ximitator.core.interaction import PoseActionInteraction
from lerobot_ximitator.core.validation import check_finite, check_observation
from lerobot_ximitator.core.x_policy import InteractionPolicyMixin
from lerobot_ximitator.observation.settings import (
    adopt_dataset,
    check_observation_settings,
)
from lerobot_ximitator.policies.model_card import ModelCardMixin
from lerobot_ximitator.policies.x_act.configuration_x_act import XACTConfig


class XACT(ACT):
    """LeRobot's ACT network (same modules and parameter names), its forward pass cut into the pieces
    X-ACT needs: the visual tokens once for both branches, the CVAE latent, and the transformer with
    optional condition tokens. Without condition tokens :meth:`decode_actions` is ACT's forward.
    """

    def __init__(self, config: XACTConfig):
        super().__init__(config)
        # Encoder positions of the N condition tokens, which sit between the 1-D tokens (latent,
        # state) and the image tokens. A table of their own (rather than a longer 1-D table) keeps
        # every ACT parameter as it is.
        self.cond_token_pos_embed = nn.Embedding(config.interaction.n_cond_steps, config.dim_model)

    def visual_tokens(self, images: list[Tensor]) -> VisualTokens:
        """F_vis: one (B, 3, H, W) image per camera -> tokens (B, S, d) and their 2-D sine positions (1, S, d).

        S = sum over cameras of the layer4 cells (h * w, e.g. 4 * 4 for 128x128), in ACT's order.
        """
        tokens, positions = [], []
        for image in images:
            feature_map = self.backbone(image)["feature_map"]
            pos = self.encoder_cam_feat_pos_embed(feature_map).to(dtype=feature_map.dtype)
            tokens.append(self.encoder_img_feat_input_proj(feature_map).flatten(2).transpose(1, 2))
            positions.append(pos.flatten(2).transpose(1, 2))
        return VisualTokens(torch.cat(tokens, dim=1), torch.cat(positions, dim=1))

    def latent(
        self, state: Tensor | None, actions: Tensor | None, action_is_pad: Tensor | None, like: Tensor
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """The CVAE latent z (B, latent_dim), and its (mu, log sigma^2) in training (None otherwise).

        In training with the VAE, the VAE encoder reads [cls, state, actions] (actions (B, H, Da), the
        TARGET chunk only, with ``action_is_pad`` (B, H) masking padded steps); elsewhere z = 0, as ACT.
        """
        batch_size = like.shape[0]
        if not (self.config.use_vae and self.training and actions is not None):
            z = torch.zeros(batch_size, self.config.latent_dim, dtype=torch.float32, device=like.device)
            return z, None, None
        inputs = [self.vae_encoder_cls_embed.weight.unsqueeze(0).expand(batch_size, -1, -1)]
        if self.config.robot_state_feature:
            inputs.append(self.vae_encoder_robot_state_input_proj(state).unsqueeze(1))
        inputs.append(self.vae_encoder_action_input_proj(actions))
        not_padded = torch.zeros(batch_size, len(inputs) - 1, dtype=torch.bool, device=like.device)
        cls_out = self.vae_encoder(
            torch.cat(inputs, dim=1).transpose(0, 1),
            pos_embed=self.vae_encoder_pos_enc.transpose(0, 1),  # a fixed buffer
            key_padding_mask=torch.cat([not_padded, action_is_pad], dim=1),
        )[0]
        params = self.vae_encoder_latent_output_proj(cls_out)
        mu, log_sigma_x2 = params[:, : self.config.latent_dim], params[:, self.config.latent_dim :]
        return mu + log_sigma_x2.div(2).exp() * torch.randn_like(mu), mu, log_sigma_x2

    def decode_actions(
        self,
        z: Tensor,
        state: Tensor | None,
        env_state: Tensor | None,
        vis: VisualTokens,
        cond_tokens: Tensor | None = None,
    ) -> Tensor:
        """ACT's transformer over [latent, (state), (env state), (condition tokens), image tokens] -> (B, H, Da).

        cond_tokens: (B, N, d) F_pose, or None for ACT's own sequence.
        """
        one_d = [self.encoder_latent_input_proj(z)]
        if self.config.robot_state_feature:
            one_d.append(self.encoder_robot_state_input_proj(state))
        if self.config.env_state_feature:
            one_d.append(self.encoder_env_state_input_proj(env_state))
        tokens = [torch.stack(one_d, dim=1)]
        positions = [self.encoder_1d_feature_pos_embed.weight.unsqueeze(0)]
        if cond_tokens is not None:
            tokens.append(cond_tokens)
            positions.append(self.cond_token_pos_embed.weight.unsqueeze(0))
        tokens.append(vis.tokens)
        positions.append(vis.pos)
        sequence = torch.cat(tokens, dim=1).transpose(0, 1)  # (S, B, d), ACT's layout
        pos = torch.cat(positions, dim=1).transpose(0, 1)  # (S, 1, d)
        memory = self.encoder(sequence, pos_embed=pos)
        queries = torch.zeros(
            (self.config.chunk_size, sequence.shape[1], self.config.dim_model),
            dtype=pos.dtype,
            device=pos.device,
        )
        out = self.decoder(
            queries,
            memory,
            encoder_pos_embed=pos,
            decoder_pos_embed=self.decoder_pos_embed.weight.unsqueeze(1),
        )
        return self.action_head(out.transpose(0, 1))

    def predict_actions(
        self,
        state: Tensor | None,
        env_state: Tensor | None,
        vis: VisualTokens,
        cond_tokens: Tensor,
        has_past: Tensor,
        actions: Tensor | None = None,
        action_is_pad: Tensor | None = None,
    ) -> tuple[Tensor, tuple[Tensor | None, Tensor | None]]:
        """Action chunks (B, H, Da) and the CVAE's (mu, log sigma^2); rows without a past see no tokens.

        cond_tokens: (B, N, d) F_pose (rows where ``has_past`` is False are ignored); has_past (B,) bool.
        actions, action_is_pad: the target chunk (B, H, Da) and its padding (B, H), training only.
        """
        z, mu, log_sigma_x2 = self.latent(state, actions, action_is_pad, like=vis.tokens)
        if bool(has_past.all()):
            return self.decode_actions(z, state, env_state, vis, cond_tokens), (mu, log_sigma_x2)
        if not bool(has_past.any()):
            return self.decode_actions(z, state, env_state, vis, None), (mu, log_sigma_x2)

        def rows(x: Tensor | None, index: Tensor) -> Tensor | None:
            return None if x is None else x[index]

        chunks = vis.tokens.new_empty(
            vis.tokens.shape[0], self.config.chunk_size, self.action_head.out_features
        )
        for index, tokens in ((~has_past, None), (has_past, cond_tokens[has_past])):
            chunks[index] = self.decode_actions(
                z[index], rows(state, index), rows(env_state, index), vis.rows(index), tokens
            )
        return chunks, (mu, log_sigma_x2)


class XACTPolicy(InteractionPolicyMixin, ModelCardMixin, ACTPolicy):
    config_class = XACTConfig
    name = "x_act"

    def __init__(self, config: XACTConfig, **kwargs):
        # ACTPolicy.__init__ would build (and maybe download weights for) a plain ACT network first.
        PreTrainedPolicy.__init__(self, config)
        adopt_dataset(config, kwargs.get("dataset_meta"))  # training: the dataset's observation settings
        config.validate_features()
        self.config = config
        self.model = XACT(config)
        self.interaction = PoseActionInteraction(
            config.interaction,
            config.action_feature.shape[0],
            config.pose_dim,
            config.dim_model,
            config.horizon,
            n_heads=config.n_heads,
            dropout=config.dropout,
        )
        self.reset()

    def eval(self) -> XACTPolicy:
        """``nn.Module.eval()``, skipped when the policy and its direct parts are in eval mode already.

        ACT's ``select_action`` calls ``eval()`` at every step (to undo a ``train()`` made while the
        action queue is consumed). For x_act that walks 342 modules against ACT's 142 (the pose head
        and the condition layers are many small modules), a cost paid at every step for nothing.
        The check still catches ``policy.train()`` and ``policy.model.train()``.
        """
        if not self.training and not any(m.training for m in self.children()):
            return self
        return super().eval()

    def reset(self) -> None:
        """Clear the action queue and the history of every row (lerobot-eval calls it when episodes start)."""
        super().reset()
        self._settings_checked = False

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Joint loss L = (L1 + kl_weight * KL) + lambda * L_pose.

        batch: ACT's inputs (images (B, 3, H, W) per camera, ``observation.state`` (B, Ds)), and
        ``action`` / ``observation.object_pose`` over the window ``[t - N, t + H)`` (B, N + H, D) with
        their ``*_is_pad`` flags (B, N + H).
        """
        chunks = self.split_training_batch(batch, mask_padding=True)
        check_finite(batch, self._input_keys())
        vis = self.model.visual_tokens(self._images(batch))
        cond_action, cond_pose = self.interaction.training_conditions(
            vis,
            chunks.past_actions,
            chunks.past_poses,
            chunks.action_has_past,
            pose_has_past=chunks.pose_has_past,
        )
        actions_hat, (mu, log_sigma_x2) = self.model.predict_actions(
            batch.get(OBS_STATE),
            batch.get(OBS_ENV_STATE),
            vis,
            cond_action,
            chunks.action_has_past,
            actions=chunks.target_actions,
            action_is_pad=~chunks.valid_actions,
        )
        # ACT's loss on the target slice: L1 over valid steps, KL summed over latent dims, batch mean.
        valid = chunks.valid_actions.unsqueeze(-1)
        abs_err = (chunks.target_actions - actions_hat).abs()
        l1_loss = (abs_err * valid).sum() / (valid.sum() * abs_err.shape[-1]).clamp_min(1)
        loss_action, info = l1_loss, {"l1_loss": l1_loss.item()}
        if mu is not None:
            kld_loss = (-0.5 * (1 + log_sigma_x2 - mu.pow(2) - log_sigma_x2.exp())).sum(-1).mean()
            loss_action = l1_loss + self.config.kl_weight * kld_loss
            info["kld_loss"] = kld_loss.item()
        loss_pose = self.interaction.pose_head.loss(chunks.target_poses, cond_pose, chunks.valid_poses).mean()
        info["loss_pose"] = loss_pose.item()
        return self.interaction.joint_loss(loss_action, loss_pose), info

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """One new chunk, (B, K, Da): the K = ``n_action_steps`` steps it executes, recorded as executed.

        (LeRobot's ACT returns all H steps; an X- policy returns the executed ones, because they are
        what conditions its next chunk.) ``noise`` is unused (ACT's action head is deterministic).
        """
        self.eval()
        self._check_observation(batch)
        return self._predict_chunk(batch, noise=noise)

    def generate_actions(
        self,
        obs: dict[str, Tensor],
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        noise: Tensor | None = None,
    ) -> tuple[Tensor, VisualTokens]:
        """Action chunk (B, H, Da), normalised, from frame t on; and F_vis for the pose branch."""
        vis = self.model.visual_tokens(self._images(obs))
        f_pose = (
            self.interaction.action_condition(vis, past_poses, has_past) if bool(has_past.any()) else None
        )
        actions, _ = self.model.predict_actions(
            obs.get(OBS_STATE), obs.get(OBS_ENV_STATE), vis, f_pose, has_past
        )
        return actions, vis

    def executed(self, chunk: Tensor) -> Tensor:
        """(B, H, D) -> (B, K, D): ACT's chunks start at the current frame."""
        return chunk[:, : self.config.n_action_steps]

    # --- inputs ---------------------------------------------------------------------------------

    def _images(self, batch: dict[str, Tensor]) -> list[Tensor]:
        return [batch[key] for key in self.config.image_features]

    def _input_keys(self) -> list[str]:
        keys = list(self.config.image_features)
        keys += [OBS_STATE] if self.config.robot_state_feature else []
        keys += [OBS_ENV_STATE] if self.config.env_state_feature else []
        return keys

    def _check_observation(self, batch: dict[str, Tensor]) -> None:
        """Fail clearly when the env does not give what the checkpoint was trained on."""
        features = {**self.config.image_features}
        if self.config.robot_state_feature:
            features[OBS_STATE] = self.config.robot_state_feature
        if self.config.env_state_feature:
            features[OBS_ENV_STATE] = self.config.env_state_feature
        check_observation(
            self.name,
            features,
            batch,
            missing_hint="Give the env the same cameras as the training data, e.g. --env.obs.cameras='[corner2,gripperPOV]'",
            shape_hint="configure the env like the training data (e.g. --env.obs.image_height / --env.obs.image_width)",
        )
        if not self._settings_checked:
            check_observation_settings(
                self.config.observation_settings, batch, self.config.check_observation_settings
            )
            self._settings_checked = True
