"""MetaWorld's scripted expert as a LeRobot teleoperator (``--teleop.type=x_metaworld_expert``).

A teleoperator's ``get_action()`` sees no observation, so the expert reads the simulator of the
``x_metaworld_robot`` it drives (found by id among the connected ones) and returns the expert's move
as the robot's absolute end-effector targets: the target that MetaWorld's delta action reaches from
the current mocap position. ``lerobot-record --robot.type=x_metaworld_robot --teleop.type=x_metaworld_expert``
thus records scripted demos as a person with a leader arm would record real ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_ximitator.envs.sim_robot.config_x_metaworld_expert import XMetaWorldExpertConfig
from lerobot_ximitator.envs.sim_robot.x_metaworld_robot import ACTION_NAMES, CONNECTED


class XMetaWorldExpert(Teleoperator):
    config_class = XMetaWorldExpertConfig
    name = "x_metaworld_expert"

    def __init__(self, config: XMetaWorldExpertConfig):
        super().__init__(config)
        self.config = config
        self._connected = False
        self._policies: dict[str, Any] = {}

    @property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(ACTION_NAMES, float)

    @property
    def feedback_features(self) -> dict[str, type]:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True  # the robot may connect after the teleoperator (lerobot-record does)

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def robot(self):
        """The ``x_metaworld_robot`` this expert drives (a clear error if none or several are connected)."""
        if self.config.robot_id is not None:
            robot = CONNECTED.get(self.config.robot_id)
            if robot is None:
                raise RuntimeError(f"no x_metaworld_robot with id {self.config.robot_id!r} is connected (connected: "
                                   f"{sorted(CONNECTED)}); pair --teleop.robot_id with the robot's --robot.id")  # fmt: skip
            return robot
        if len(CONNECTED) != 1:
            raise RuntimeError(
                f"x_metaworld_expert drives an x_metaworld_robot, and {len(CONNECTED)} are connected "
                f"({sorted(CONNECTED)}): record with --robot.type=x_metaworld_robot, and with several give "
                "--teleop.robot_id=<the robot's --robot.id>"
            )
        return next(iter(CONNECTED.values()))

    def get_action(self) -> dict[str, float]:
        from lerobot_ximitator.envs.families import env_family

        robot = self.robot()
        robot.expert_attached = True
        task = robot.config.task
        if task not in self._policies:
            self._policies[task] = env_family("metaworld").make_expert(task)
        move = np.clip(np.asarray(self._policies[task].get_action(robot.env.raw_obs), np.float64), -1.0, 1.0)
        target = robot.mocap_pos() + move[:3] * robot.action_scale
        return dict(zip(ACTION_NAMES, [*target.tolist(), float(move[3])], strict=True))

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass

    def disconnect(self) -> None:
        self._connected = False
