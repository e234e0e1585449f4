"""``--teleop.type=x_metaworld_expert``: its config (no mujoco import)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("x_metaworld_expert")
@dataclass(kw_only=True)
class XMetaWorldExpertConfig(TeleoperatorConfig):
    """MetaWorld's scripted expert as a LeRobot teleoperator (:class:`~.x_metaworld_expert.XMetaWorldExpert`).

    It drives the connected ``x_metaworld_robot`` whose ``--robot.id`` equals ``--teleop.robot_id``
    (None: the only one connected), for the robot's task.
    """

    robot_id: str | None = None
