"""Gymnasium env for ``--env.type=x_metaworld``: MetaWorld v3 with point clouds, for ``lerobot-eval``.

Observation (a dict, batched by the vector env), built by the shared
:class:`~lerobot_ximitator.envs.metaworld_sim.ObservationBuilder`:

* ``pixels``      uint8 (H, W, 3)   -> ``observation.image``; with ``obs.cameras`` a dict
  ``{camera: uint8 (H, W, 3)}``      -> ``observation.images.<camera>`` (LeRobot's ``preprocess_observation``)
* ``point_cloud`` float32 (P, 3|6)  -> ``observation.point_cloud`` (LeRobot's pass-through of extra keys)
* ``agent_pos``   float32 (D,)      -> ``observation.state``

The ground-truth ``object_pose`` float32 (9n,) is in ``info["object_pose"]`` at reset and at every step,
never in the observation: no policy can consume it at inference. ``info["is_success"]`` is MetaWorld's
``success`` of that step. The episode terminates on success (``terminate_on_success``) and is truncated
after ``_max_episode_steps`` steps.

The MetaWorld env and its renderer are created on the first ``reset()``/``render()``, i.e. inside the
worker process of an ``AsyncVectorEnv``, never in the parent.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_ximitator.envs.point_cloud_env import (  # noqa: F401  (re-exported)
    OBSERVATION_KEYS,
    PointCloudEnv,
    observation_space_for,
)
from lerobot_ximitator.envs.tasks import (
    XMETAWORLD_FPS,
    check_task,
    default_episode_length,
    num_targets,
    resolve_tasks,
    task_description,
)
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.pose import POSE_DIM

ACTION_DIM = 4
"""MetaWorld action: end-effector xyz displacement (scaled by 1/100 m) and gripper effort, in [-1, 1]."""


class XMetaWorldEnv(PointCloudEnv):
    """One MetaWorld v3 task with the shared observation builder (:class:`~.point_cloud_env.PointCloudEnv`).

    Args:
        task: MetaWorld v3 task name, e.g. ``"assembly-v3"``; see :data:`~.tasks.SUPPORTED_TASKS`.
        obs: observation settings (must match the ones the training data was recorded with; e.g.
            ``ObservationConfig(preset="dp3")``, from the CLI ``--env.obs.preset=dp3``).
        episode_length: step cap; None uses :func:`~.tasks.default_episode_length`.
        terminate_on_success: end the episode at the first successful step (as LeRobot's metaworld env).
        render_mode: only ``"rgb_array"``; ``render()`` returns the last observation's ``pixels`` (with
            ``obs.cameras``, the image of the first camera).

    Attributes used by ``lerobot-eval``: ``task``, ``task_description``, ``_max_episode_steps``,
    ``metadata["render_fps"]`` (= :data:`~.tasks.XMETAWORLD_FPS`).
    Attributes used by the recorder: ``raw_obs`` (MetaWorld's 39-d observation, the experts' input),
    ``builder`` and ``mw_env`` (the MetaWorld env, also ``sim``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": XMETAWORLD_FPS}

    def __init__(
        self,
        task: str,
        obs: ObservationConfig | None = None,
        episode_length: int | None = None,
        terminate_on_success: bool = True,
        render_mode: str = "rgb_array",
    ) -> None:
        name = check_task(task)
        super().__init__(
            task=name,
            task_description=task_description(name),
            family="metaworld",
            obs=obs or ObservationConfig(),
            action_dim=ACTION_DIM,
            pose_dim=POSE_DIM * num_targets(name),
            fps=XMETAWORLD_FPS,
            episode_length=episode_length or default_episode_length(name),
            terminate_on_success=terminate_on_success,
            render_mode=render_mode,
        )

    @property
    def mw_env(self) -> Any:
        """The raw MetaWorld env (None before the first reset)."""
        return self.sim

    def _make_sim(self) -> tuple[Any, Any]:
        from lerobot_ximitator.envs.metaworld_sim import ObservationBuilder, make_metaworld_env

        sim = make_metaworld_env(self.task)
        return sim, ObservationBuilder(sim, self.task, self.obs_config)

    def _reset_sim(self, seed: int | None) -> np.ndarray:
        from lerobot_ximitator.envs.metaworld_sim import reset_metaworld_env

        return reset_metaworld_env(self.sim, seed)

    def _step_sim(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        raw, reward, _, _, mw_info = self.sim.step(action)
        return raw, float(reward), bool(mw_info.get("success", 0.0))


def _make_env(
    task: str, obs: ObservationConfig, episode_length: int | None, terminate_on_success: bool
) -> gym.Env:
    return XMetaWorldEnv(
        task=task, obs=obs, episode_length=episode_length, terminate_on_success=terminate_on_success
    )


def create_x_metaworld_envs(
    task: str | list[str],
    n_envs: int,
    use_async_envs: bool = False,
    obs: ObservationConfig | None = None,
    episode_length: int | None = None,
    terminate_on_success: bool = True,
) -> dict[str, dict[int, Any]]:
    """Vector envs in the layout ``lerobot-eval`` expects: ``{group: {task_id: VectorEnv}}``.

    ``task`` is a task, a difficulty group (``easy``/``medium``/``hard``/``very_hard``) or a
    comma-separated mix; each task gets one vector env of ``n_envs`` copies (``--eval.batch_size``).
    Sub-envs are wrapped in LeRobot's ``FreezeAfterEpisodeEnd``, so a finished row costs nothing while
    the rest of the batch runs. ``use_async_envs`` with ``n_envs > 1`` gives LeRobot's lazily started
    ``AsyncVectorEnv`` (one process per row, created on first use).
    """
    from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    obs = obs or ObservationConfig()
    out: dict[str, dict[int, Any]] = {}
    for group, tasks in resolve_tasks(task).items():
        out[group] = {}
        for tid, name in enumerate(tasks):
            fn: Callable[[], gym.Env] = partial(_make_env, name, obs, episode_length, terminate_on_success)
            fns = [freeze_after_episode_end(fn) for _ in range(n_envs)]
            if use_async_envs and n_envs > 1:
                out[group][tid] = _LazyAsyncVectorEnv(
                    [fn] * n_envs,  # the lazy wrapper adds FreezeAfterEpisodeEnd itself
                    observation_space=observation_space_for(obs),
                    action_space=spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32),
                    metadata=dict(XMetaWorldEnv.metadata),
                )
            else:
                out[group][tid] = gym.vector.SyncVectorEnv(fns)
    return out
