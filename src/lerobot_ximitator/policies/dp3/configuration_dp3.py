"""Configuration of DP3, the 3D Diffusion Policy (Ze et al. 2024), as a LeRobot policy type `dp3`."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.constants import OBS_STATE

from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.policies.point_cloud_diffusion import PointCloudDiffusionConfig


@PreTrainedConfig.register_subclass("dp3")
@dataclass
class DP3Config(PointCloudDiffusionConfig):
    """DP3: a PointNet point-cloud encoder plus a state MLP conditioning a 1-d UNet diffusion head.

    Inputs: ``observation.point_cloud`` (P, 3) xyz or (P, 6) xyz+rgb, and ``observation.state``.
    Output: ``action``. Defaults follow DP3's public MetaWorld setup ("simple" UNet): two observation
    frames (t-1, t), H = 16, K = 8, EMA, AdamW 1e-4 with cosine warm-up; the shared fields are
    documented in :class:`PointCloudDiffusionConfig`.

    Args:
        use_point_color: use the rgb channels of a (P, 6) point cloud (DP3 uses xyz only).
        pointnet_dims: per-point MLP widths (each Linear + LayerNorm + ReLU).
        point_feature_dim: size of the point-cloud feature after the projection.
        state_mlp_dims: widths of the state MLP; the last is the state feature size.
        action_head: "simple" DP3 = down_dims (128, 256, 384) (the default); full DP3 = (256, 512, 1024).
    """

    pointnet_dims: tuple[int, ...] = (64, 128, 256)
    point_feature_dim: int = 64
    state_mlp_dims: tuple[int, ...] = (64, 64)

    def validate_features(self) -> None:
        super().validate_features()
        if self.robot_state_feature is None:
            raise ValueError(f"{self.type} needs an 'observation.state' input feature")

    @property
    def observation_keys(self) -> tuple[str, ...]:
        return (OBS_STATE, POINT_CLOUD)
