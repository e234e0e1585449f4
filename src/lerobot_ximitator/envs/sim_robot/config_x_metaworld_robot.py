"""``--robot.type=x_metaworld_robot``: its config (no mujoco import)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.robots.config import RobotConfig

from lerobot_ximitator.envs.tasks import check_task
from lerobot_ximitator.observation.config import ObservationConfig


@dataclass
class RGBDObservationConfig(ObservationConfig):
    """:class:`ObservationConfig` with ``depth`` on by default: a RealSense-like camera (so that
    ``--robot.obs.image_height=...`` alone keeps it; draccus builds the field from these defaults)."""

    depth: bool | None = True


@RobotConfig.register_subclass("x_metaworld_robot")
@dataclass(kw_only=True)
class XMetaWorldRobotConfig(RobotConfig):
    """A MetaWorld arm as a LeRobot robot (:class:`~.x_metaworld_robot.XMetaWorldRobot`).

    Attributes:
        task: the MetaWorld v3 task on the table.
        seed: reset seed of the first episode; episode k is reset with ``seed + k`` (re-recorded
            attempts consume their seed too), so a session is a function of its arguments.
        obs: the cameras and state (``--robot.obs.*``, the observation settings of ``x_metaworld``):
            by default an RGB-D camera (``depth=true``: ``corner2`` colour + ``corner2_depth``).
        episode_length: step cap of an episode; None: the task's (as ``x_metaworld``).
        steps_after_success: steps still taken after the task first succeeds, then the episode ends.
        log_dir: where the robot writes, per episode, its reset seed, success and the true object
            poses of every frame (``episodes.jsonl``): the success rate of a rollout, and the
            ``observation.object_pose`` of a recording (``lerobot-ximitator-add-sim-poses``).
            None: ``outputs/x_metaworld_robot/<id or task>/<date_time>`` (a robot never writes over a log).
    """

    task: str = "door-open-v3"
    seed: int = 0
    obs: RGBDObservationConfig = field(default_factory=RGBDObservationConfig)
    episode_length: int | None = None
    steps_after_success: int = 5
    log_dir: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.task = check_task(self.task)
        if self.obs.env_family != "metaworld":
            raise ValueError(f"x_metaworld_robot observes a MetaWorld arm: --robot.obs.state {self.obs.state!r} is "
                             f"for {self.obs.env_family}; use --robot.obs.preset=default")  # fmt: skip
        if self.steps_after_success < 0 or (self.episode_length is not None and self.episode_length < 1):
            raise ValueError("steps_after_success must be >= 0 and episode_length >= 1")
        if self.log_dir is None:
            stamp = time.strftime("%Y%m%d_%H%M%S")
            self.log_dir = str(Path("outputs") / "x_metaworld_robot" / (self.id or self.task) / stamp)
