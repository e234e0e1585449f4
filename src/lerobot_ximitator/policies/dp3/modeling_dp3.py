"""DP3, the 3D Diffusion Policy (Ze et al. 2024, "3D Diffusion Policy"), as a LeRobot policy.

    point cloud (B, n_obs, P, C) --PointNet--> (B, n_obs, 64) --+
                                                                  +--> F_vis (B, n_obs * 128)
    state       (B, n_obs, Ds)   --MLP-----> (B, n_obs, 64) ----+
    F_vis --FiLM--> conditional 1-d UNet --DDIM--> actions (B, H, action_dim)

The inference loop, loss, EMA and checks are :class:`PointCloudDiffusionPolicy`'s (shared with RISE).
"""

from __future__ import annotations

from lerobot.utils.constants import OBS_STATE
from torch import Tensor

from lerobot_ximitator.encoders.pointnet import DP3ObservationEncoder
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.point_cloud_diffusion import PointCloudDiffusionPolicy


class DP3Policy(PointCloudDiffusionPolicy):
    config_class = DP3Config
    name = "dp3"

    def __init__(self, config: DP3Config, **kwargs):
        super().__init__(config, **kwargs)
        self.encoder = DP3ObservationEncoder(
            point_channels=config.point_channels,
            state_dim=config.robot_state_feature.shape[0],
            pointnet_dims=tuple(config.pointnet_dims),
            point_out_dim=config.point_feature_dim,
            state_mlp_dims=tuple(config.state_mlp_dims),
        )
        self._build_action_head(self.encoder.out_dim * config.n_obs_steps)
        self.reset()

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """F_vis: (B, n_obs, P, C) points and (B, n_obs, Ds) state -> (B, feature_dim)."""
        points = obs[POINT_CLOUD][..., : self.config.point_channels]
        batch, n_obs = points.shape[:2]
        feats = self.encoder(points.flatten(0, 1), obs[OBS_STATE].flatten(0, 1))
        return feats.reshape(batch, n_obs * self.encoder.out_dim)
