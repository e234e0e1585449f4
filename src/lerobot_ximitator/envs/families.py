"""One face over the env families (MetaWorld, Adroit, Fetch, LeRobot's MetaWorld and ALOHA) for the recorder and the
Minari converter.

Each :class:`EnvFamily` says, per task: how to make the eval env (the same class ``lerobot-eval`` makes),
its scripted expert if there is one, its target frames, step cap, action names, and the dataset's fps and
``robot_type``. The families of this package's env types observe as ``--obs.*`` says; a family of one of
LeRobot's own env types (``lerobot_metaworld``, ``lerobot_aloha``) has that env's fixed features instead
(:meth:`EnvFamily.fixed_features`). Light to import: the simulators load when an env is made.
"""

from __future__ import annotations

from typing import Any

from lerobot_ximitator.envs.lerobot_aloha import (
    ALOHA_TASKS,
    LEROBOT_ALOHA_FPS,
    LEROBOT_ALOHA_IMAGE,
    aloha_joint_names,
    check_aloha_task,
)
from lerobot_ximitator.envs.lerobot_metaworld import (
    LEROBOT_METAWORLD_FPS,
    LEROBOT_METAWORLD_IMAGE,
    LEROBOT_METAWORLD_STATE_NAMES,
)
from lerobot_ximitator.envs.robotics_tasks import FAMILY_FPS, FAMILY_ROBOT, robotics_task, robotics_tasks
from lerobot_ximitator.envs.tasks import (
    TASK_TARGETS,
    XMETAWORLD_FPS,
    default_episode_length,
    expert_policy_name,
    flat_tasks,
)
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.scene import TargetSpec
from lerobot_ximitator.pose import object_pose_feature


class EnvFamily:
    """The per-family facts the recorder and the converter need (see the module docstring)."""

    name: str
    env_type: str
    fps: int
    robot_type: str
    clips_actions: bool = True
    """Whether the env's actions live in [-1, 1] (the recorder clips the expert's to that box). False for
    gym-aloha, whose actions are absolute joint angles (its declared [-1, 1] box is not enforced)."""
    obs_family: str | None
    """The ``ObservationConfig.env_family`` of the ``--obs.*`` settings this family's envs take; None for an
    env with fixed features (LeRobot's own env types), where ``--obs.*`` does not apply."""

    def fixed_features(self, image_mode: str, n_objects: int) -> dict[str, dict[str, Any]] | None:
        """The dataset features of an env whose observation is fixed (None: made from ``--obs.*``)."""
        return None

    def tasks(self, spec: str) -> list[str]:
        """A task spec (a task or a comma-separated list; MetaWorld also groups) -> task names."""
        raise NotImplementedError

    def targets(self, task: str) -> tuple[TargetSpec, ...]:
        """Frames of ``task`` whose poses form ``observation.object_pose``."""
        raise NotImplementedError

    def episode_length(self, task: str) -> int:
        """Default step cap of ``task`` (the eval env's)."""
        raise NotImplementedError

    def action_names(self, task: str) -> list[str]:
        """Names of the action entries (the dataset's ``action`` feature)."""
        raise NotImplementedError

    def make_env(self, task: str, obs: ObservationConfig, episode_length: int | None) -> Any:
        """The eval env of ``task`` (``terminate_on_success=False``, for recording)."""
        raise NotImplementedError

    def make_expert(self, task: str) -> Any:
        """A scripted expert with ``get_action(env.raw_obs)`` (and maybe ``reset()``, and ``attach(env.sim)``
        for one that steers with the simulator's state); ValueError if none."""
        raise NotImplementedError


def stock_layout_features(
    env_type: str, image_key: str, image_shape: tuple[int, int, int], state_names: list[str],
    action_names: list[str], image_mode: str, n_objects: int,
) -> dict[str, dict[str, Any]]:  # fmt: skip
    """The dataset features of one of LeRobot's env types (one camera, a state, an action) plus the pose."""
    if image_mode == "none":
        raise ValueError(
            f"LeRobot's {env_type} env observes through its camera: record it with "
            "--dataset.image_mode=video (or image), not none"
        )
    return {
        image_key: {"dtype": image_mode, "shape": image_shape, "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (len(state_names),), "names": state_names},
        OBJECT_POSE: object_pose_feature(n_objects),
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": action_names},
    }


class MetaWorldFamily(EnvFamily):
    name, env_type, fps, robot_type = "metaworld", "x_metaworld", XMETAWORLD_FPS, "sawyer"
    obs_family = "metaworld"

    def tasks(self, spec: str) -> list[str]:
        return flat_tasks(spec)

    def targets(self, task: str) -> tuple[TargetSpec, ...]:
        return TASK_TARGETS[task]

    def episode_length(self, task: str) -> int:
        return default_episode_length(task)

    def action_names(self, task: str) -> list[str]:
        return ["dx", "dy", "dz", "gripper"]

    def make_env(self, task: str, obs: ObservationConfig, episode_length: int | None) -> Any:
        from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv

        return XMetaWorldEnv(task, obs=obs, episode_length=episode_length, terminate_on_success=False)

    def make_expert(self, task: str) -> Any:
        import metaworld.policies

        return getattr(metaworld.policies, expert_policy_name(task))()


class RoboticsFamily(EnvFamily):
    """Adroit or Fetch (gymnasium-robotics)."""

    def __init__(self, name: str) -> None:
        self.name, self.env_type, self.obs_family = name, f"x_{name}", name
        self.fps, self.robot_type = FAMILY_FPS[name], FAMILY_ROBOT[name]

    def tasks(self, spec: str) -> list[str]:
        return [t.name for t in robotics_tasks(self.name, spec)]

    def targets(self, task: str) -> tuple[TargetSpec, ...]:
        return robotics_task(self.name, task).targets

    def episode_length(self, task: str) -> int:
        return robotics_task(self.name, task).episode_length

    def action_names(self, task: str) -> list[str]:
        return robotics_task(self.name, task).action_names

    def make_env(self, task: str, obs: ObservationConfig, episode_length: int | None) -> Any:
        from lerobot_ximitator.envs.x_robotics import XRoboticsEnv

        return XRoboticsEnv(
            robotics_task(self.name, task), obs=obs, episode_length=episode_length, terminate_on_success=False
        )

    def make_expert(self, task: str) -> Any:
        name = robotics_task(self.name, task).name
        if self.name == "fetch":
            from lerobot_ximitator.envs.fetch_expert import fetch_expert

            return fetch_expert(name)
        if name == "door":
            from lerobot_ximitator.envs.adroit_expert import AdroitDoorExpert

            return AdroitDoorExpert()
        raise ValueError(
            f"There is no scripted expert for Adroit {name} (only for door): convert the standard D4RL "
            f"demonstrations instead, `lerobot-ximitator-convert-minari --dataset_id=D4RL/{name}/expert-v2 ...` "
            "(see docs/envs.md)."
        )


class LeRobotMetaWorldFamily(MetaWorldFamily):
    """MetaWorld through LeRobot's own ``--env.type=metaworld`` (:mod:`.lerobot_metaworld`): its camera, its
    4-d state, its 500-step cap; the same tasks, targets and scripted experts as :class:`MetaWorldFamily`."""

    name, env_type, fps, robot_type = "lerobot_metaworld", "metaworld", LEROBOT_METAWORLD_FPS, "sawyer"
    obs_family = None

    def episode_length(self, task: str) -> int:
        return 500  # LeRobot's MetaworldEnv._max_episode_steps, what lerobot-eval runs

    def fixed_features(self, image_mode: str, n_objects: int) -> dict[str, dict[str, Any]]:
        return stock_layout_features(
            self.env_type, "observation.image", LEROBOT_METAWORLD_IMAGE, LEROBOT_METAWORLD_STATE_NAMES,
            self.action_names(""), image_mode, n_objects,
        )  # fmt: skip

    def make_env(self, task: str, obs: ObservationConfig, episode_length: int | None) -> Any:
        from lerobot_ximitator.envs.lerobot_metaworld import LeRobotMetaWorldRecording

        return LeRobotMetaWorldRecording(task, episode_length)


class LeRobotAlohaFamily(EnvFamily):
    """LeRobot's own ``--env.type=aloha`` (gym-aloha, :mod:`.lerobot_aloha`): its ``top`` camera, its 14-d
    joint state and action, 400 steps; the objects' poses from its simulator; the experts of
    :mod:`.aloha_expert`."""

    name, env_type, fps, robot_type = "lerobot_aloha", "aloha", LEROBOT_ALOHA_FPS, "aloha"
    obs_family = None
    clips_actions = False

    def tasks(self, spec: str) -> list[str]:
        return [check_aloha_task(t.strip()) for t in spec.split(",") if t.strip()]

    def targets(self, task: str) -> tuple[TargetSpec, ...]:
        return ALOHA_TASKS[check_aloha_task(task)][2]

    def episode_length(self, task: str) -> int:
        return 400  # LeRobot's aloha episode_length

    def action_names(self, task: str) -> list[str]:
        return aloha_joint_names()

    def fixed_features(self, image_mode: str, n_objects: int) -> dict[str, dict[str, Any]]:
        names = aloha_joint_names()
        return stock_layout_features(
            self.env_type, "observation.images.top", LEROBOT_ALOHA_IMAGE, names, names, image_mode, n_objects
        )

    def make_env(self, task: str, obs: ObservationConfig, episode_length: int | None) -> Any:
        from lerobot_ximitator.envs.lerobot_aloha import LeRobotAlohaRecording

        return LeRobotAlohaRecording(task, episode_length)

    def make_expert(self, task: str) -> Any:
        from lerobot_ximitator.envs.aloha_expert import ALOHA_EXPERTS

        return ALOHA_EXPERTS[check_aloha_task(task)]()


ENV_FAMILIES: dict[str, EnvFamily] = {
    "metaworld": MetaWorldFamily(),
    "lerobot_metaworld": LeRobotMetaWorldFamily(),
    "lerobot_aloha": LeRobotAlohaFamily(),
    "adroit": RoboticsFamily("adroit"),
    "fetch": RoboticsFamily("fetch"),
}


def env_family(name: str) -> EnvFamily:
    """The :class:`EnvFamily` called ``name``; ValueError naming the choices otherwise."""
    if name not in ENV_FAMILIES:
        raise ValueError(f"Unknown env {name!r}; choose one of {list(ENV_FAMILIES)} (e.g. --env=fetch)")
    return ENV_FAMILIES[name]
