"""LeRobot's own ``--env.type=metaworld`` env, driven by the recorder (``lerobot-ximitator-record --env=lerobot_metaworld``).

A policy that never needs a point cloud or a pose at inference (x_act, act) can be evaluated in the env
type LeRobot's model cards report on, if its training data has that env's features exactly. The way to
be exact is to record through LeRobot's own class: :class:`LeRobotMetaWorldRecording` builds
``lerobot.envs.metaworld.MetaworldEnv`` (obs_type ``pixels_agent_pos``) and reads from it

* ``pixels``     uint8 (480, 480, 3): ``corner2`` as LeRobot moves and flips it -> ``observation.image``
* ``agent_pos``  (4,): the first four entries of MetaWorld's observation (hand xyz, gripper opening)
  -> ``observation.state``
* the target objects' world poses (:data:`~.tasks.TASK_TARGETS`), read from the same MuJoCo data the
  image was rendered from -> ``observation.object_pose``

so that frame 0 of an episode recorded with reset seed ``s`` is, pixel for pixel, what
``lerobot-eval --env.type=metaworld`` shows after ``reset(seed=s)`` (a test checks it).

Why the recorder steps the wrapped MetaWorld env itself: LeRobot's ``step`` resets the env as soon as
the task succeeds, and a demo keeps a few frames after its first success. Until that first success the
two are the same calls (MetaWorld's ``step``, then LeRobot's own ``_format_raw_obs``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lerobot_ximitator.envs.tasks import check_task

LEROBOT_METAWORLD_FPS = 80
"""``--env.type=metaworld``'s fps (LeRobot's ``MetaworldEnv`` config; MetaWorld's 12.5 ms control step)."""

LEROBOT_METAWORLD_IMAGE = (480, 480, 3)
"""The one camera image of LeRobot's metaworld env, (H, W, C); its config fixes this size."""

LEROBOT_METAWORLD_STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper_distance"]
"""Names of ``observation.state`` in LeRobot's metaworld layout: MetaWorld's observation entries 0-3."""


def as_float32_state(obs: dict[str, Any]) -> dict[str, Any]:
    """``obs`` with its ``agent_pos`` as float32 (LeRobot's metaworld and aloha envs give float64)."""
    # LeRobot's env gives float64; lerobot-eval's preprocess_observation casts it to float32 before
    # any policy sees it, and the dataset stores float32: the same numbers either way.
    return {**obs, "agent_pos": np.asarray(obs["agent_pos"], dtype=np.float32)}


class LeRobotMetaWorldRecording:
    """One MetaWorld task in LeRobot's ``metaworld`` env, with what the recorder reads (see the module doc).

    Args:
        task: a MetaWorld v3 task (``push-v3``; LeRobot's ``metaworld-push-v3`` also works).
        episode_length: step cap; None = LeRobot's (500, MetaWorld's ``max_path_length``).

    Attributes used by the recorder: ``task``, ``task_description``, ``_max_episode_steps``, ``raw_obs``
    (MetaWorld's 39-d observation, the scripted experts' input), ``lerobot_env`` (LeRobot's env).
    """

    def __init__(self, task: str, episode_length: int | None = None) -> None:
        from lerobot.envs.metaworld import MetaworldEnv

        self.task = check_task(task.removeprefix("metaworld-"))
        self.lerobot_env = MetaworldEnv(task=self.task, obs_type="pixels_agent_pos")
        self.task_description = self.lerobot_env.task_description
        limit = self.lerobot_env._max_episode_steps
        if episode_length is not None and not 1 <= episode_length <= limit:
            raise ValueError(f"episode_length must be in 1..{limit} (LeRobot's cap), got {episode_length}")
        self._max_episode_steps = episode_length or limit
        self._targets: list[Any] | None = None
        self.raw_obs: np.ndarray | None = None

    @property
    def sim(self) -> Any:
        """The MetaWorld env inside LeRobot's (None before the first reset)."""
        return self.lerobot_env._env

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """LeRobot's own ``reset(seed=seed)`` of a fresh env; ``info`` adds ``object_pose`` (9n,) float32.

        A fresh LeRobot env at every reset, because a reused one is not a function of the seed alone:
        MetaWorld's reset puts the arm back with the same joint positions, but the image after it still
        depends on where the previous episode left the arm (measured: 6 pixels off by 1 of 255,
        benchmarks/results/lerobot_envs.txt). Fresh, each episode's first frame is exactly what
        ``lerobot-eval`` shows for that seed in a new env.
        """
        from lerobot.envs.metaworld import MetaworldEnv

        from lerobot_ximitator.envs.metaworld_sim import resolve_targets

        if self.lerobot_env._env is not None:
            self.lerobot_env.close()
            self.lerobot_env = MetaworldEnv(task=self.task, obs_type="pixels_agent_pos")
        obs, _ = self.lerobot_env.reset(seed=seed)
        obs = as_float32_state(obs)
        if self._targets is None:
            self._targets = resolve_targets(self.sim.model, self.task)
        self.raw_obs = self.sim._get_obs()  # equals what MetaWorld's reset returned (LeRobot drops it)
        return obs, {"object_pose": self._object_pose(), "is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """MetaWorld's ``step`` and LeRobot's observation of it, without LeRobot's reset on success.

        Returns ``(obs, reward, terminated=False, truncated, info)``; ``info`` has ``is_success`` and
        ``object_pose``. ``truncated`` at MetaWorld's own path limit.
        """
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (4,):
            raise ValueError(
                f"a MetaWorld action is 4 numbers (dx, dy, dz, gripper), got shape {action.shape}"
            )
        raw, reward, _, truncated, info = self.sim.step(action)
        self.raw_obs = raw
        obs = as_float32_state(self.lerobot_env._format_raw_obs(raw))
        out = {"is_success": bool(info.get("success", 0.0)), "object_pose": self._object_pose()}
        return obs, float(reward), False, bool(truncated), out

    def _object_pose(self) -> np.ndarray:
        from lerobot_ximitator.observation.readers import read_object_pose

        # data.xpos as it is (no mj_forward): the state the image was rendered from, and LeRobot's env
        # stays exactly as lerobot-eval would have it.
        assert self._targets is not None
        return read_object_pose(self.sim.data, self._targets)

    def close(self) -> None:
        self.lerobot_env.close()
