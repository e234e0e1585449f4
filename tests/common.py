"""Small builders shared by the policy tests."""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_ximitator.core.diffusion_head import DiffusionHeadConfig
from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.dp3.modeling_dp3 import DP3Policy
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy

P, DS, DA = 64, 4, 4


def features(pose_dim: int | None = 9) -> dict[str, PolicyFeature]:
    f = {
        "observation.point_cloud": PolicyFeature(type=FeatureType.STATE, shape=(P, 3)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(DS,)),
    }
    if pose_dim is not None:
        f["observation.object_pose"] = PolicyFeature(type=FeatureType.STATE, shape=(pose_dim,))
    return f


def small_head() -> DiffusionHeadConfig:
    return DiffusionHeadConfig(down_dims=(32, 64), diffusion_step_embed_dim=32, num_inference_steps=4)


def make_policy(kind: str, pose_dim: int = 9, dataset_meta=None, **overrides):
    """A small dp3 / x_dp3 on CPU; ``overrides`` are config fields, ``dataset_meta`` goes to the policy."""
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(DA,))}
    common = dict(output_features=out, device="cpu", action_head=small_head(), **overrides)
    if kind == "dp3":
        return DP3Policy(DP3Config(input_features=features(None), **common), dataset_meta=dataset_meta)
    inter = overrides.pop("interaction", None) or InteractionConfig(pose_head=small_head())
    common.pop("interaction", None)
    config = XDP3Config(input_features=features(pose_dim), interaction=inter, **common)
    return XDP3Policy(config, dataset_meta=dataset_meta)


def train_batch(policy, batch_size: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    w = len(cfg.action_delta_indices)
    b = {
        "observation.point_cloud": torch.rand(batch_size, cfg.n_obs_steps, P, 3, generator=g) * 2 - 1,
        "observation.state": torch.rand(batch_size, cfg.n_obs_steps, DS, generator=g) * 2 - 1,
        "action": torch.rand(batch_size, w, DA, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(batch_size, w, dtype=torch.bool),
    }
    if hasattr(cfg, "pose_feature"):
        b["observation.object_pose"] = torch.rand(batch_size, w, cfg.pose_dim, generator=g) * 2 - 1
        b["observation.object_pose_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    return b


def env_obs(batch_size: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.point_cloud": torch.rand(batch_size, P, 3, generator=g),
        "observation.state": torch.rand(batch_size, DS, generator=g),
    }


# --- x_act: a small ACT (64x64 images, two cameras, d 32) ------------------------------------

CAMERAS = ("observation.images.front", "observation.images.wrist")
IMAGE = (3, 64, 64)


def x_act_features(pose_dim: int | None = 9, cameras=CAMERAS, image=IMAGE) -> dict[str, PolicyFeature]:
    f = {cam: PolicyFeature(type=FeatureType.VISUAL, shape=image) for cam in cameras}
    f["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(DS,))
    if pose_dim is not None:
        f["observation.object_pose"] = PolicyFeature(type=FeatureType.STATE, shape=(pose_dim,))
    return f


def make_x_act_config(pose_dim: int | None = 9, **overrides):
    from lerobot_ximitator.policies.x_act.configuration_x_act import XACTConfig

    settings = dict(
        input_features=x_act_features(pose_dim),
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(DA,))},
        device="cpu",
        pretrained_backbone_weights=None,
        dim_model=32,
        n_heads=4,
        dim_feedforward=64,
        n_encoder_layers=2,
        n_vae_encoder_layers=1,
        latent_dim=8,
        chunk_size=16,
        n_action_steps=4,
        interaction=InteractionConfig(fusion="concat", n_cond_steps=4, pose_head=small_head()),
    )
    settings.update(overrides)
    return XACTConfig(**settings)


def make_x_act(dataset_meta=None, **overrides):
    from lerobot_ximitator.policies.x_act.modeling_x_act import XACTPolicy

    return XACTPolicy(make_x_act_config(**overrides), dataset_meta=dataset_meta)


def x_act_env_obs(batch_size: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {cam: torch.rand(batch_size, *IMAGE, generator=g) for cam in CAMERAS}
    obs["observation.state"] = torch.rand(batch_size, DS, generator=g)
    return obs


def x_act_train_batch(policy, batch_size: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    w = len(cfg.action_delta_indices)
    b = x_act_env_obs(batch_size, seed)
    b["action"] = torch.rand(batch_size, w, DA, generator=g) * 2 - 1
    b["action_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    b["observation.object_pose"] = torch.rand(batch_size, w, cfg.pose_dim, generator=g) * 2 - 1
    b["observation.object_pose_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    return b


# --- rise / x_rise: a tiny RISE (2 sparse stages, d 32) ---------------------------------------


def tiny_rise_settings() -> dict:
    from lerobot_ximitator.policies.rise.configuration_rise import RISEActionHeadConfig

    return dict(
        encoder_widths=(8, 16),
        dim_model=32,
        n_heads=4,
        n_encoder_layers=1,
        dim_feedforward=64,
        action_head=RISEActionHeadConfig(
            down_dims=(32, 64), diffusion_step_embed_dim=32, num_inference_steps=4
        ),
    )


def make_rise(kind: str = "rise", pose_dim: int = 9, dataset_meta=None, **overrides):
    """A tiny rise / x_rise on CPU (clouds in [0, 1]^3 metres give ~64 voxels, stride 8 tokens)."""
    from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig
    from lerobot_ximitator.policies.rise.modeling_rise import RISEPolicy
    from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig
    from lerobot_ximitator.policies.x_rise.modeling_x_rise import XRISEPolicy

    settings = dict(
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(DA,))},
        device="cpu",
        **tiny_rise_settings(),
    )
    if kind == "rise":
        settings.update(overrides)
        return RISEPolicy(RISEConfig(input_features=features(None), **settings), dataset_meta=dataset_meta)
    settings["interaction"] = InteractionConfig(pose_head=small_head())
    settings.update(overrides)
    return XRISEPolicy(XRISEConfig(input_features=features(pose_dim), **settings), dataset_meta=dataset_meta)


ROW_OFFSET = 1000.0  # row b's frame values are offset by b * ROW_OFFSET: rows must never mix


class FrameIndexChunks:
    """Stub ``generate_actions``: chunks filled with absolute frame indices; records every condition.

    The pose chunk travels as the "context"; :func:`install_frame_index_chunks` makes the pose branch return it.
    """

    def __init__(self, policy):
        self.policy = policy
        self.now = 0  # the absolute frame of the current call, set by the driver
        self.calls: list[dict] = []

    def __call__(self, obs, past_actions, past_poses, has_past, noise=None):
        cfg = self.policy.config
        batch = past_actions.shape[0]
        start = self.now + cfg.window.target_start
        frames = torch.arange(start, start + cfg.horizon, dtype=torch.float32)  # (H,)
        rows = torch.arange(batch, dtype=torch.float32)[:, None] * ROW_OFFSET  # (B, 1)
        values = (frames[None] + rows)[..., None]  # (B, H, 1)
        actions = values.expand(batch, cfg.horizon, cfg.action_feature.shape[0]).clone()
        poses = values.expand(batch, cfg.horizon, cfg.pose_dim).clone()
        self.calls.append(
            {
                "t": self.now,
                "past_actions": past_actions.clone(),
                "past_poses": past_poses.clone(),
                "has_past": has_past.clone(),
            }
        )
        return actions, poses


def install_frame_index_chunks(policy) -> FrameIndexChunks:
    stub = FrameIndexChunks(policy)
    policy.generate_actions = stub
    policy.interaction.predict_poses = lambda context, past_actions, has_past, generator=None: context
    return stub
