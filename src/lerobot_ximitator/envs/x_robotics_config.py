"""``--env.type=x_adroit`` and ``--env.type=x_fetch``: LeRobot EnvConfigs of the gymnasium-robotics envs.

Importing this module registers both types and is cheap (no mujoco, no gymnasium_robotics import).

Usage::

    lerobot-eval --policy.path=... --env.type=x_adroit --env.task=door --eval.batch_size=2
    lerobot-eval --policy.path=... --env.type=x_fetch --env.task=push --env.obs.num_points=256

The observation settings default to the family's preset (``--env.obs.preset=adroit`` / ``fetch``); any
field can be overridden as for ``x_metaworld``. Features and key mapping are those of ``x_metaworld``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE

from lerobot_ximitator.envs.env_config import PointCloudEnvConfigMixin, set_observation_features
from lerobot_ximitator.envs.robotics_tasks import FAMILY_FPS, robotics_tasks
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.config import ObservationConfig


@dataclass
class AdroitObservationConfig(ObservationConfig):
    """:class:`ObservationConfig` whose preset defaults to ``adroit`` (so ``--env.obs.num_points=256`` alone works)."""

    preset: str = "adroit"


@dataclass
class FetchObservationConfig(ObservationConfig):
    """:class:`ObservationConfig` whose preset defaults to ``fetch``."""

    preset: str = "fetch"


def _default_features() -> dict[str, PolicyFeature]:
    return {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,))}


def _default_map() -> dict[str, str]:
    return {ACTION: ACTION, "agent_pos": OBS_STATE, "pixels": OBS_IMAGE, "point_cloud": POINT_CLOUD}


@dataclass
class _XRoboticsEnvConfig(PointCloudEnvConfigMixin, EnvConfig):
    """Shared fields and checks of ``x_adroit`` and ``x_fetch`` (see their docstrings)."""

    FAMILY = ""

    task: str | None = None
    fps: int = 0
    episode_length: int | None = None
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    terminate_on_success: bool = True
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=_default_features)
    features_map: dict[str, str] = field(default_factory=_default_map)

    def __post_init__(self) -> None:
        family = self.FAMILY
        if self.task is None:
            raise ValueError(f"x_{family} needs --env.task")
        tasks = robotics_tasks(family, self.task)  # raises a clear ValueError for unknown tasks
        dims = {t.name: t.action_dim for t in tasks}
        if len(set(dims.values())) > 1:
            raise ValueError(
                f"The tasks {list(dims)} have different action sizes {dims}: one policy cannot act in all; "
                "evaluate them one at a time."
            )
        if self.fps in (0, None):
            self.fps = FAMILY_FPS[family]
        if self.fps != FAMILY_FPS[family]:
            raise ValueError(
                f"x_{family} runs at its control rate, fps={FAMILY_FPS[family]}; got fps={self.fps}. "
                "Datasets recorded or converted by this package use the same value."
            )
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1 or None, got {self.episode_length}")
        self.obs.validate()
        if self.obs.env_family != family:
            raise ValueError(
                f"--env.obs.state={self.obs.state} reads the {self.obs.env_family} robot, not {family}'s: "
                f"use --env.obs.preset={family} (the default of x_{family})."
            )
        self.features[ACTION] = PolicyFeature(type=FeatureType.ACTION, shape=(tasks[0].action_dim,))
        set_observation_features(self.features, self.features_map, self.obs)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
        """``{task: {0: VectorEnv of n_envs}}`` as ``lerobot.envs.factory.make_env`` returns."""
        from lerobot_ximitator.envs.x_robotics import create_x_robotics_envs

        assert self.task is not None
        return create_x_robotics_envs(
            self.FAMILY, self.task, n_envs=n_envs, use_async_envs=use_async_envs, **self.gym_kwargs
        )


@EnvConfig.register_subclass("x_adroit")
@dataclass
class XAdroitEnvConfig(_XRoboticsEnvConfig):
    """Adroit hand tasks (gymnasium-robotics ``AdroitHand*-v1``) with point clouds; poses in ``info`` only.

    Attributes:
        task: ``door``, ``hammer``, ``pen`` or ``relocate`` (or the gymnasium id); a comma list of tasks
            with the same action size.
        fps: 100 (Adroit's control rate); other values raise.
        episode_length: step cap; None = 200.
        obs: observation settings, preset ``adroit`` unless overridden (``--env.obs.*``).
        terminate_on_success: end an episode at its first successful step.
    """

    FAMILY = "adroit"

    task: str | None = "door"
    fps: int = FAMILY_FPS["adroit"]
    obs: AdroitObservationConfig = field(default_factory=AdroitObservationConfig)


@EnvConfig.register_subclass("x_fetch")
@dataclass
class XFetchEnvConfig(_XRoboticsEnvConfig):
    """Fetch tasks (gymnasium-robotics ``Fetch*-v4``) with point clouds; poses in ``info`` only.

    Attributes:
        task: ``push`` or ``pick_and_place`` (or the gymnasium id), or both, comma-separated.
        fps: 25 (Fetch's control rate); other values raise.
        episode_length: step cap; None = 50.
        obs: observation settings, preset ``fetch`` unless overridden (``--env.obs.*``).
        terminate_on_success: end an episode at its first successful step.
    """

    FAMILY = "fetch"

    task: str | None = "push"
    fps: int = FAMILY_FPS["fetch"]
    obs: FetchObservationConfig = field(default_factory=FetchObservationConfig)
