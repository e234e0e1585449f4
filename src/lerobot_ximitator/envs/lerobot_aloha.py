"""LeRobot's own ``--env.type=aloha`` env (gym-aloha), driven by the recorder (``--env=lerobot_aloha``).

As :mod:`.lerobot_metaworld` does for MetaWorld: the recorder builds gym-aloha's ``AlohaEnv`` exactly
as ``lerobot-eval --env.type=aloha`` does (obs_type ``pixels_agent_pos``) and reads from it

* ``pixels/top``  uint8 (480, 640, 3): the ``top`` camera -> ``observation.images.top``
* ``agent_pos``   (14,): both arms' joints and normalised grippers -> ``observation.state``
* the objects' world poses (the cube; or the peg, then the socket), read from the same MuJoCo data
  -> ``observation.object_pose``; gym-aloha computes them (``qpos[16:]``) but does not observe them.

gym-aloha 0.1.5 renders its observation at 480 x 640 whatever ``--env.observation_height`` /
``observation_width`` say (LeRobot's aloha config declares those sizes but does not pass them to the
env), so recordings are 480 x 640, and so is every evaluation.

:func:`step_physics` advances the simulation as gym-aloha's step does, without rendering its three
cameras (each step renders ``top``, ``angle`` and ``front_close``): what measuring an expert's success
over many seeds needs, and nothing else.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lerobot_ximitator.envs.lerobot_metaworld import as_float32_state
from lerobot_ximitator.observation.scene import TargetSpec

LEROBOT_ALOHA_FPS = 50
"""``--env.type=aloha``'s fps (gym-aloha's 20 ms control step)."""

LEROBOT_ALOHA_IMAGE = (480, 640, 3)
"""The ``top`` camera image gym-aloha returns, (H, W, C)."""

ALOHA_TASKS: dict[str, tuple[str, str, tuple[TargetSpec, ...]]] = {
    "AlohaTransferCube-v0": (
        "transfer_cube", "Pick up the red cube with the right arm and hand it over to the left arm.",
        (TargetSpec("body", "box"),),
    ),
    "AlohaInsertion-v0": (
        "insertion", "Pick up the red peg and the blue socket and insert the peg into the socket.",
        (TargetSpec("body", "peg"), TargetSpec("body", "socket")),
    ),
}  # fmt: skip
"""Per LeRobot task name: gym-aloha's own name, a description, and the target objects."""

SUCCESS_REWARD = 4
"""gym-aloha's reward at success (its ``terminated``): the handover / the insertion done."""


def check_aloha_task(task: str) -> str:
    """LeRobot's name of an ALOHA task (``AlohaTransferCube-v0``, ``AlohaInsertion-v0``; also gym-aloha's
    ``transfer_cube``, ``insertion``), or ValueError naming the choices."""
    for name, (short, _, _) in ALOHA_TASKS.items():
        if task in (name, short, f"gym_aloha/{name}"):
            return name
    raise ValueError(f"unknown ALOHA task {task!r}: choose one of {list(ALOHA_TASKS)}")


def aloha_joint_names() -> list[str]:
    """The 14 names of gym-aloha's joints (its state and its action: 6 joints + gripper per arm)."""
    from gym_aloha.constants import JOINTS

    return list(JOINTS)


class LeRobotAlohaRecording:
    """One ALOHA task in LeRobot's ``aloha`` env, with what the recorder reads (see the module doc).

    Attributes used by the recorder: ``task``, ``task_description``, ``_max_episode_steps``, ``raw_obs``
    (the observation), ``sim`` (gym-aloha's dm_control physics, which the experts steer with).
    """

    def __init__(self, task: str, episode_length: int | None = None) -> None:
        from gym_aloha.env import AlohaEnv

        self.task = check_aloha_task(task)
        short, self.task_description, targets = ALOHA_TASKS[self.task]
        self.aloha_env = AlohaEnv(task=short, obs_type="pixels_agent_pos", render_mode="rgb_array")
        self._max_episode_steps = episode_length or 400  # LeRobot's aloha episode_length
        self._target_specs = targets
        self._targets: list[Any] | None = None
        self.raw_obs: dict[str, Any] | None = None

    @property
    def sim(self) -> Any:
        """gym-aloha's dm_control ``Physics`` (``.model.ptr`` / ``.data.ptr`` are MuJoCo's)."""
        return self.aloha_env._env.physics

    def reset(self, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """gym-aloha's ``reset(seed=seed)``; ``info`` adds ``object_pose`` (9n,) float32."""
        from lerobot_ximitator.observation.readers import resolve_target

        obs, _ = self.aloha_env.reset(seed=seed)
        if self._targets is None:
            self._targets = [resolve_target(self.sim.model.ptr, s, self.task) for s in self._target_specs]
        self.raw_obs = obs = as_float32_state(obs)
        return obs, {"object_pose": self._object_pose(), "is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """gym-aloha's ``step``, rendering only the camera it observes; ``info`` adds ``object_pose``.

        gym-aloha's own ``step`` renders three 480x640 cameras (``top``, ``angle``, ``front_close``) and
        observes ``top`` only: here the physics steps as there (:func:`step_physics`) and ``top`` is
        rendered with the same call, 0.37x the time (benchmarks/results/lerobot_envs.txt); a test
        checks both give the same observation.
        Never ends the episode itself.
        """
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (14,):
            raise ValueError(f"an ALOHA action is 14 numbers (7 per arm), got shape {action.shape}")
        reward = step_physics(self.aloha_env, action)
        physics, task = self.sim, self.aloha_env._env.task
        top = physics.render(height=LEROBOT_ALOHA_IMAGE[0], width=LEROBOT_ALOHA_IMAGE[1], camera_id="top")
        obs = {"pixels": {"top": top}, "agent_pos": task.get_qpos(physics)}
        self.raw_obs = obs = as_float32_state(obs)
        out = {"is_success": reward == SUCCESS_REWARD, "object_pose": self._object_pose()}
        return obs, reward, False, False, out

    def _object_pose(self) -> np.ndarray:
        from lerobot_ximitator.observation.readers import read_object_pose

        assert self._targets is not None
        return read_object_pose(self.sim.data.ptr, self._targets)

    def close(self) -> None:
        self.aloha_env.close()


def step_physics(aloha_env: Any, action: np.ndarray) -> float:
    """One step of gym-aloha's env as its ``step`` makes it (dm_control's ``Environment.step``: the task's
    ``before_step``, the physics' sub-steps, ``after_step``, the reward), without the observation's three
    renders; returns the reward. A test checks that the states match ``step``'s."""
    control = aloha_env._env
    control.task.before_step(np.asarray(action, dtype=np.float32), control.physics)
    control.physics.step(control._n_sub_steps)
    control.task.after_step(control.physics)
    return float(control.task.get_reward(control.physics))
