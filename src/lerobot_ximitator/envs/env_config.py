"""What the package's EnvConfigs (``x_metaworld``, ``x_adroit``, ``x_fetch``) share: their observation
features and key mapping, the keyword arguments of their gym envs, and the env processor that announces
the observation settings. Cheap to import (no simulator)."""

from __future__ import annotations

from typing import Any

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_IMAGE, OBS_IMAGES

from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.config import ObservationConfig


def set_observation_features(
    features: dict[str, PolicyFeature], features_map: dict[str, str], obs: ObservationConfig
) -> None:
    """Fill an EnvConfig's ``features`` / ``features_map`` with the observation of ``obs`` (in place).

    ``agent_pos`` -> ``observation.state``, ``point_cloud`` -> ``observation.point_cloud``, and one image
    (``pixels`` -> ``observation.image``) or one per camera (``pixels/<cam>`` -> ``observation.images.<cam>``,
    LeRobot's names for a dict of images). Image keys of other settings are dropped first (a config
    reloaded from JSON brings the ones it was saved with). Shared by every env type of this package.
    """
    features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(obs.state_dim,))
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(obs.image_height, obs.image_width, 3))
    images = (
        {f"pixels/{cam}": f"{OBS_IMAGES}.{cam}" for cam in obs.cameras}
        if obs.cameras
        else {"pixels": OBS_IMAGE}
    )
    for table in (features, features_map):
        for key in [k for k in table if (k == "pixels" or k.startswith("pixels/")) and k not in images]:
            del table[key]
    for key, policy_key in images.items():
        features[key] = image
        features_map[key] = policy_key
    depth = f"{obs.camera_name}_depth"
    for table in (features, features_map):
        for key in [k for k in table if k.endswith("_depth") and k != depth]:
            del table[key]
    if obs.depth:  # an RGB-D camera: its depth image instead of the cloud (the policy makes the cloud)
        features.pop("point_cloud", None)
        features_map.pop("point_cloud", None)
        features[depth] = PolicyFeature(type=FeatureType.VISUAL, shape=(obs.image_height, obs.image_width, 1))
        features_map[depth] = f"{OBS_IMAGES}.{depth}"
        return
    features.pop(depth, None)
    features_map.pop(depth, None)
    features_map["point_cloud"] = POINT_CLOUD
    # The type LeRobot's dataset_to_policy_features gives the recorded cloud (stored flat, (P*C,)); env
    # and policy see (P, C).
    features["point_cloud"] = PolicyFeature(type=FeatureType.STATE, shape=(obs.num_points, obs.point_dim))


class PointCloudEnvConfigMixin:
    """``gym_kwargs`` and ``get_env_processors`` of an EnvConfig with ``obs``, ``episode_length`` and
    ``terminate_on_success`` fields."""

    obs: ObservationConfig
    episode_length: int | None
    terminate_on_success: bool

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the env class (besides the task)."""
        return {
            "obs": self.obs,
            "episode_length": self.episode_length,
            "terminate_on_success": self.terminate_on_success,
        }

    def get_env_processors(self):
        """Env pre-processor that announces ``obs`` in each transition's ``info``, so a policy trained on
        differently made observations fails clearly (:mod:`lerobot_ximitator.observation.settings`)."""
        from lerobot.processor import PolicyProcessorPipeline, RenameObservationsProcessorStep

        from lerobot_ximitator.observation.settings import ObservationSettingsInfoStep

        steps = [ObservationSettingsInfoStep(settings=self.obs.to_dict())]
        if self.obs.depth:
            # lerobot-eval names a non-image env key observation.<key>; datasets and robots name a depth
            # camera observation.images.<camera>_depth: rename, so a policy sees the robot's key.
            depth = f"{self.obs.camera_name}_depth"
            steps.append(
                RenameObservationsProcessorStep(rename_map={f"observation.{depth}": f"{OBS_IMAGES}.{depth}"})
            )
        return PolicyProcessorPipeline(steps=steps), PolicyProcessorPipeline(steps=[])
