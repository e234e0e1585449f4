"""``--env.type=x_metaworld``: the LeRobot EnvConfig of the point-cloud MetaWorld env.

Importing this module registers the type with ``lerobot.envs.configs.EnvConfig`` and is cheap: it does
not import mujoco or metaworld (the env module is imported by :meth:`XMetaWorldEnvConfig.create_envs`).

Usage::

    lerobot-eval --policy.path=... --env.type=x_metaworld --env.task=assembly-v3 --eval.batch_size=2
    lerobot-eval ... --env.type=x_metaworld --env.task=hard              # a difficulty group
    lerobot-eval ... --env.type=x_metaworld --env.task=assembly-v3,push-v3 --env.obs.num_points=1024
    lerobot-eval ... --env.type=x_metaworld --env.obs.cameras='[corner2,gripperPOV]'  # multi-view RGB

With ``--env.obs.cameras`` the images are ``observation.images.<camera>`` (features ``pixels/<camera>``,
LeRobot's convention for multi-camera envs), otherwise the one image is ``observation.image``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE

from lerobot_ximitator.envs.env_config import PointCloudEnvConfigMixin, set_observation_features
from lerobot_ximitator.envs.tasks import XMETAWORLD_FPS, resolve_tasks
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.config import ObservationConfig


@EnvConfig.register_subclass("x_metaworld")
@dataclass
class XMetaWorldEnvConfig(PointCloudEnvConfigMixin, EnvConfig):
    """MetaWorld v3 with point clouds and ground-truth object poses (in ``info`` only).

    Attributes:
        task: a v3 task (``assembly-v3``), a difficulty group (``easy``, ``medium``, ``hard``,
            ``very_hard``) or a comma-separated mix. Each task becomes its own vector env.
        fps: fixed at MetaWorld's 80 Hz control rate (the recorder's dataset fps); other values raise.
        episode_length: step cap per episode; None = per-task default (200; 300 for bin-picking and
            peg-insert-side, 400 for push-back, whose experts are slower).
        obs: observation settings, identical to the recorder's ``--obs.*`` (``--env.obs.num_points`` ...;
            ``--env.obs.cameras`` for several RGB cameras).
        terminate_on_success: end an episode at its first successful step.
    """

    task: str | None = "assembly-v3"
    fps: int = XMETAWORLD_FPS
    episode_length: int | None = None
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    terminate_on_success: bool = True
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "pixels": OBS_IMAGE,
            "point_cloud": POINT_CLOUD,
        }
    )

    def __post_init__(self) -> None:
        if self.task is None:
            raise ValueError("x_metaworld needs --env.task (a v3 task, a difficulty group, or a comma list)")
        resolve_tasks(self.task)  # raises a clear ValueError for unknown tasks
        if self.fps != XMETAWORLD_FPS:
            raise ValueError(
                f"x_metaworld runs at MetaWorld's control rate, fps={XMETAWORLD_FPS} (one step = 12.5 ms); "
                f"got fps={self.fps}. Datasets from lerobot-ximitator-record use the same value."
            )
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1 or None, got {self.episode_length}")
        self.obs.validate()
        if self.obs.env_family != "metaworld":
            raise ValueError(
                f"--env.obs.state={self.obs.state} reads the {self.obs.env_family} robot; x_metaworld needs a "
                f"MetaWorld preset (default, dp3, dp3_exact). For {self.obs.env_family}, use "
                f"--env.type=x_{self.obs.env_family}."
            )
        set_observation_features(self.features, self.features_map, self.obs)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
        """``{group: {task_id: VectorEnv of n_envs}}`` as ``lerobot.envs.factory.make_env`` returns."""
        from lerobot_ximitator.envs.x_metaworld import create_x_metaworld_envs

        assert self.task is not None
        return create_x_metaworld_envs(
            self.task, n_envs=n_envs, use_async_envs=use_async_envs, **self.gym_kwargs
        )
