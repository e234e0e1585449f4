"""Gymnasium env for ``--env.type=x_metaworld``: MetaWorld v3 with point clouds, for ``lerobot-eval``.

Observation (a dict, batched by the vector env), built by the shared
:class:`~lerobot_ximitator.envs.observation.ObservationBuilder`:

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

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections import OrderedDict  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from lerobot_ximitator.envs.observation_config import ObservationConfig  # noqa: E402
from lerobot_ximitator.envs.tasks import (  # noqa: E402
    XMETAWORLD_FPS,
    check_task,
    default_episode_length,
    num_targets,
    resolve_tasks,
    task_description,
)
from lerobot_ximitator.pose import POSE_DIM  # noqa: E402

ACTION_DIM = 4
"""MetaWorld action: end-effector xyz displacement (scaled by 1/100 m) and gripper effort, in [-1, 1]."""

OBSERVATION_KEYS = ("pixels", "point_cloud", "agent_pos")
"""Keys of the env's observation dict (``object_pose`` is deliberately absent)."""


def observation_space_for(config: ObservationConfig) -> spaces.Dict:
    """The observation space of one env for the given settings (no simulator needed).

    ``pixels`` is a Box, or with ``config.cameras`` a Dict of one Box per camera, in the order of
    ``config.cameras`` (an OrderedDict: gymnasium would sort plain dict keys).
    """
    image = spaces.Box(0, 255, (config.image_height, config.image_width, 3), dtype=np.uint8)
    pixels: spaces.Space = image
    if config.cameras:
        pixels = spaces.Dict(OrderedDict((name, image) for name in config.cameras))
    return spaces.Dict(
        {
            "pixels": pixels,
            "point_cloud": spaces.Box(
                -np.inf, np.inf, (config.num_points, config.point_dim), dtype=np.float32
            ),
            "agent_pos": spaces.Box(-np.inf, np.inf, (config.state_dim,), dtype=np.float32),
        }
    )


class XMetaWorldEnv(gym.Env):
    """One MetaWorld v3 task with the shared observation builder.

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
    ``builder`` and ``mw_env``.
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
        super().__init__()
        if render_mode != "rgb_array":
            raise ValueError(f"x_metaworld supports render_mode='rgb_array' only, got {render_mode!r}")
        self.task = check_task(task)
        self.task_description = task_description(self.task)
        self.obs_config = obs or ObservationConfig()
        self.obs_config.validate()
        self._max_episode_steps = int(episode_length or default_episode_length(self.task))
        if self._max_episode_steps < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.pose_dim = POSE_DIM * num_targets(self.task)
        self.observation_space = observation_space_for(self.obs_config)
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)

        self.mw_env: Any = None
        self.builder: Any = None
        self.raw_obs: np.ndarray | None = None
        self._elapsed = 0
        self._mw_seeded = False
        self._last_pixels: np.ndarray | dict[str, np.ndarray] | None = None
        self._last_pose: np.ndarray | None = None

    # -- lazy construction -------------------------------------------------------------

    def _ensure_sim(self) -> None:
        if self.mw_env is not None:
            return
        from lerobot_ximitator.envs.observation import ObservationBuilder, make_metaworld_env

        self.mw_env = make_metaworld_env(self.task)
        self.builder = ObservationBuilder(self.mw_env, self.task, self.obs_config)

    def _observe(self) -> dict[str, Any]:
        full = self.builder.build()
        self._last_pixels = full["pixels"]
        self._last_pose = full.pop("object_pose")
        return full

    # -- gym API -----------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode; with ``seed`` the initial object/goal placement is a function of the seed.

        Without a seed, the placement continues the env's random stream (a fresh env draws its stream
        from ``self.np_random``, which gymnasium seeds from the OS when never seeded).
        """
        super().reset(seed=seed)
        self._ensure_sim()
        from lerobot_ximitator.envs.observation import reset_metaworld_env

        mw_seed = seed
        if mw_seed is None and not self._mw_seeded:
            mw_seed = int(self.np_random.integers(0, 2**31 - 1))
        if mw_seed is not None:
            self._mw_seeded = True
        self.raw_obs = reset_metaworld_env(self.mw_env, mw_seed)
        self._elapsed = 0
        obs = self._observe()
        return obs, {"is_success": False, "object_pose": self._last_pose}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply one (4,) action in [-1, 1] (clipped); returns the gymnasium 5-tuple."""
        if self.mw_env is None:
            raise RuntimeError("Call reset() before step()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"Expected an action of shape ({ACTION_DIM},), got {action.shape}")
        action = np.clip(action, -1.0, 1.0)
        self.raw_obs, reward, _, _, mw_info = self.mw_env.step(action)
        self._elapsed += 1
        success = bool(mw_info.get("success", 0.0))
        obs = self._observe()
        terminated = success and self.terminate_on_success
        truncated = self._elapsed >= self._max_episode_steps
        info: dict[str, Any] = {"is_success": success, "object_pose": self._last_pose}
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """RGB frame (H, W, 3) uint8 of the current state: the last observation's ``pixels``, or with
        ``obs.cameras`` its first camera's image."""
        if self._last_pixels is None:
            self._ensure_sim()
            self._observe()
        assert self._last_pixels is not None
        pixels = self._last_pixels
        if isinstance(pixels, dict):
            pixels = pixels[self.obs_config.cameras[0]]
        return pixels.copy()

    def close(self) -> None:
        """Free the renderer and the simulator."""
        if self.builder is not None:
            self.builder.close()
            self.builder = None
        if self.mw_env is not None:
            self.mw_env.close()
            self.mw_env = None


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
