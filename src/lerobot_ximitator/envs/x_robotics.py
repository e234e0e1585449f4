"""Gymnasium envs for ``--env.type=x_adroit`` and ``--env.type=x_fetch``: gymnasium-robotics with point clouds.

The same observation as ``x_metaworld`` (:mod:`.x_metaworld`), from the same builder
(:class:`~lerobot_ximitator.observation.builder.MujocoObservationBuilder`) with the task's table entry (:mod:`.robotics_tasks`):

* ``pixels``      uint8 (H, W, 3), or ``{camera: uint8 (H, W, 3)}`` with ``obs.cameras``
* ``point_cloud`` float32 (P, 3|6), world frame, cropped and sampled as ``obs`` says
* ``agent_pos``   float32 (D,): ``adroit_hand`` (24 hand joints) or ``fetch_gripper`` (grip xyz + 2 fingers)

The ground-truth ``object_pose`` float32 (9n,) is in ``info["object_pose"]`` only; ``info["is_success"]``
is the env's own success (Adroit ``info["success"]``, Fetch ``info["is_success"]``). Fetch's goal marker
``target0`` is drawn at the goal before rendering, as Fetch's own ``render()`` does.

The simulator is made on the first ``reset()``/``render()`` (inside the worker of an async vector env).
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_ximitator.envs.point_cloud_env import PointCloudEnv, observation_space_for
from lerobot_ximitator.envs.robotics_tasks import FAMILY_FPS, RoboticsTask, robotics_tasks
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.pose import POSE_DIM


def make_robotics_sim(task: RoboticsTask) -> Any:
    """The raw (unwrapped) gymnasium-robotics env of ``task``: a ``MujocoEnv`` (Adroit) or ``MujocoFetchEnv``."""
    # gymnasium_robotics prints (to stderr) a note about Adroit's v1 dense rewards at import; we use
    # success only, so it is dropped. Exceptions still propagate.
    with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        env = gym.make(task.env_id, disable_env_checker=True)
    return env.unwrapped


def robotics_scene(sim: Any, task: RoboticsTask):
    """The :class:`~lerobot_ximitator.observation.scene.Scene` of a :func:`make_robotics_sim` env."""
    import mujoco

    from lerobot_ximitator.observation.scene import Scene

    if task.family == "fetch":
        # Fetch moves its goal site to the goal only in its render callback; so do we, before each render.
        return Scene(
            sim.model,
            sim.data,
            f"x_fetch {task.name}",
            task.targets,
            prepare=sim._render_callback,
            goal_sites=lambda: ["target0"],
        )
    if task.name == "relocate":
        # Relocate's goal is a translucent site sphere, drawn without depth: made opaque, its surface is
        # in the depth image and so in the point cloud (the goal moves every episode; without it the
        # cloud would not say where to take the ball).
        sid = int(mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_SITE, "target"))
        sim.model.site_rgba[sid, 3] = 1.0
    return Scene(sim.model, sim.data, f"x_adroit {task.name}", task.targets)


class XRoboticsEnv(PointCloudEnv):
    """One Adroit or Fetch task with the shared observation builder (:class:`~.point_cloud_env.PointCloudEnv`).

    Args:
        task: the task's table entry (:func:`~.robotics_tasks.robotics_task`).
        obs: observation settings (``ObservationConfig(preset="adroit" | "fetch")`` and overrides); their
            ``state`` must be the family's. Must match the recording's.
        episode_length: step cap; None = the task's (Adroit 200, Fetch 50).
        terminate_on_success: end the episode at the first successful step.
        render_mode: only ``"rgb_array"``.

    Attributes used by ``lerobot-eval``: ``task``, ``task_description``, ``_max_episode_steps``,
    ``metadata["render_fps"]``. Used by the recorder and the converter: ``raw_obs`` (the env's own
    observation, the scripted experts' input), ``sim`` (the gymnasium-robotics env), ``builder`` and
    ``spec_entry`` (the table entry).
    """

    def __init__(
        self,
        task: RoboticsTask,
        obs: ObservationConfig | None = None,
        episode_length: int | None = None,
        terminate_on_success: bool = True,
        render_mode: str = "rgb_array",
    ) -> None:
        self.spec_entry = task
        super().__init__(
            task=task.name,
            task_description=task.description,
            family=task.family,
            obs=obs or ObservationConfig(preset=task.family),
            action_dim=task.action_dim,
            pose_dim=POSE_DIM * task.num_targets,
            fps=FAMILY_FPS[task.family],
            episode_length=episode_length or task.episode_length,
            terminate_on_success=terminate_on_success,
            render_mode=render_mode,
        )

    def _make_sim(self) -> tuple[Any, Any]:
        from lerobot_ximitator.observation.builder import MujocoObservationBuilder

        sim = make_robotics_sim(self.spec_entry)
        return sim, MujocoObservationBuilder(robotics_scene(sim, self.spec_entry), self.obs_config)

    def _reset_sim(self, seed: int | None) -> Any:
        raw, _ = self.sim.reset(seed=seed)
        return raw

    def _step_sim(self, action: np.ndarray) -> tuple[Any, float, bool]:
        raw, reward, _, _, info = self.sim.step(action)
        return raw, float(reward), bool(info.get(self.spec_entry.success_key, 0.0))

    def raw_obs_now(self) -> Any:
        """The gymnasium-robotics env's own observation of its current state (``_get_obs()``)."""
        return self.sim._get_obs()


def _make_env(
    task: RoboticsTask, obs: ObservationConfig, episode_length: int | None, terminate_on_success: bool
) -> gym.Env:
    return XRoboticsEnv(
        task, obs=obs, episode_length=episode_length, terminate_on_success=terminate_on_success
    )


def create_x_robotics_envs(
    family: str,
    task: str | list[str],
    n_envs: int,
    use_async_envs: bool = False,
    obs: ObservationConfig | None = None,
    episode_length: int | None = None,
    terminate_on_success: bool = True,
) -> dict[str, dict[int, Any]]:
    """Vector envs as ``lerobot-eval`` expects, ``{task: {0: VectorEnv of n_envs}}`` (as ``x_metaworld``)."""
    from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    obs = obs or ObservationConfig(preset=family)
    out: dict[str, dict[int, Any]] = {}
    for spec in robotics_tasks(family, task):
        fn: Callable[[], gym.Env] = partial(_make_env, spec, obs, episode_length, terminate_on_success)
        if use_async_envs and n_envs > 1:
            venv: Any = _LazyAsyncVectorEnv(
                [fn] * n_envs,
                observation_space=observation_space_for(obs),
                action_space=spaces.Box(-1.0, 1.0, (spec.action_dim,), dtype=np.float32),
                metadata={"render_modes": ["rgb_array"], "render_fps": FAMILY_FPS[family]},
            )
        else:
            venv = gym.vector.SyncVectorEnv([freeze_after_episode_end(fn) for _ in range(n_envs)])
        out[spec.name] = {0: venv}
    return out
