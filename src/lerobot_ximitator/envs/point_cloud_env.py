"""What every env of this package shares: the gym API around a simulator and the observation builder.

:class:`PointCloudEnv` is the gymnasium env ``lerobot-eval`` steps. It owns the observation settings,
the spaces, the step cap, success termination, the lazily made simulator (inside the worker of an
async vector env, never in the parent), and the split of the builder's output into the observation
(``pixels``, ``point_cloud``, ``agent_pos``) and ``info`` (``object_pose``, ``is_success``). A subclass
(:class:`~.x_metaworld.XMetaWorldEnv`, :class:`~.x_robotics.XRoboticsEnv`) says only how to make,
reset, step and close its simulator.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_ximitator.observation.config import ObservationConfig

OBSERVATION_KEYS = ("pixels", "point_cloud", "agent_pos")
"""Keys of the env's observation dict (``object_pose`` is deliberately absent). With ``obs.depth`` the
depth image ``<camera_name>_depth`` replaces ``point_cloud`` (:func:`depth_observation_key`)."""


def depth_observation_key(config: ObservationConfig) -> str:
    """The env's observation key of ``camera_name``'s depth image in depth mode: ``<camera_name>_depth``,
    as a LeRobot robot names a RealSense's depth (``lerobot-eval`` makes it ``observation.<key>``; the env
    processor renames it to ``observation.images.<key>``, the dataset feature's name)."""
    return f"{config.camera_name}_depth"


def observation_space_for(config: ObservationConfig) -> spaces.Dict:
    """The observation space of one env for the given settings (no simulator needed).

    ``pixels`` is a Box, or with ``config.cameras`` a Dict of one Box per camera, in the order of
    ``config.cameras`` (an OrderedDict: gymnasium would sort plain dict keys).
    """
    image = spaces.Box(0, 255, (config.image_height, config.image_width, 3), dtype=np.uint8)
    pixels: spaces.Space = image
    if config.cameras:
        pixels = spaces.Dict(OrderedDict((name, image) for name in config.cameras))
    if config.depth:
        hw1 = (config.image_height, config.image_width, 1)
        return spaces.Dict(
            {
                "pixels": pixels,
                depth_observation_key(config): spaces.Box(0, 65535, hw1, dtype=np.uint16),
                "agent_pos": spaces.Box(-np.inf, np.inf, (config.state_dim,), dtype=np.float32),
            }
        )
    return spaces.Dict(
        {
            "pixels": pixels,
            "point_cloud": spaces.Box(
                -np.inf, np.inf, (config.num_points, config.point_dim), dtype=np.float32
            ),
            "agent_pos": spaces.Box(-np.inf, np.inf, (config.state_dim,), dtype=np.float32),
        }
    )


class PointCloudEnv(gym.Env):
    """Base of the package's envs (see the module docstring).

    Args:
        task, task_description: the task's name and language description (``lerobot-eval`` reads both).
        family: the env family the observation ``state`` must belong to (``metaworld``, ``adroit``, ``fetch``).
        obs: observation settings (must match the recording's).
        action_dim: size of the action, in [-1, 1] (clipped).
        pose_dim: length of ``info["object_pose"]`` (9 per target).
        fps: control rate (``metadata["render_fps"]``).
        episode_length: step cap (>= 1).
        terminate_on_success: end the episode at the first successful step.
        render_mode: only ``"rgb_array"``; ``render()`` returns the last observation's image (with
            ``obs.cameras``, its first camera's).

    Subclasses implement :meth:`_make_sim` (returns the simulator and its builder), :meth:`_reset_sim`,
    :meth:`_step_sim` and :meth:`_close_sim`. Attributes: ``sim``, ``builder``, ``raw_obs`` (the
    simulator's own observation, the scripted experts' input).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        *,
        task: str,
        task_description: str,
        family: str,
        obs: ObservationConfig,
        action_dim: int,
        pose_dim: int,
        fps: int,
        episode_length: int,
        terminate_on_success: bool = True,
        render_mode: str = "rgb_array",
    ) -> None:
        super().__init__()
        env_type = f"x_{family}"
        if render_mode != "rgb_array":
            raise ValueError(f"{env_type} supports render_mode='rgb_array' only, got {render_mode!r}")
        self.task = task
        self.task_description = task_description
        self.obs_config = obs
        self.obs_config.validate()
        if self.obs_config.env_family != family:
            preset = "default" if family == "metaworld" else family
            raise ValueError(
                f"Observation state {self.obs_config.state!r} is for {self.obs_config.env_family}, not "
                f"{family}: use --env.obs.preset={preset} (or its state)."
            )
        self.metadata = {**self.metadata, "render_fps": fps}
        self._max_episode_steps = int(episode_length)
        if self._max_episode_steps < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.pose_dim = pose_dim
        self.observation_space = observation_space_for(self.obs_config)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), dtype=np.float32)

        self.sim: Any = None
        self.builder: Any = None
        self.raw_obs: Any = None
        self._elapsed = 0
        self._seeded = False
        self._last_pixels: np.ndarray | dict[str, np.ndarray] | None = None
        self._last_pose: np.ndarray | None = None

    # -- what a subclass provides ------------------------------------------------------

    def _make_sim(self) -> tuple[Any, Any]:
        """Make the simulator and its observation builder: ``(sim, builder)``."""
        raise NotImplementedError

    def _reset_sim(self, seed: int | None) -> Any:
        """Reset the simulator (with ``seed``: its initial state is a function of it); returns ``raw_obs``."""
        raise NotImplementedError

    def _step_sim(self, action: np.ndarray) -> tuple[Any, float, bool]:
        """One simulator step with a clipped action: ``(raw_obs, reward, success)``."""
        raise NotImplementedError

    def _close_sim(self) -> None:
        self.sim.close()

    # -- shared ------------------------------------------------------------------------

    def _ensure_sim(self) -> None:
        if self.sim is None:
            self.sim, self.builder = self._make_sim()

    def observe(self) -> dict[str, Any]:
        """The observation of the simulator's current state (``object_pose`` kept aside for ``info``)."""
        full = self.builder.build()
        self._last_pixels = full["pixels"]
        self._last_pose = full.pop("object_pose")
        if "depth" in full:
            full[depth_observation_key(self.obs_config)] = full.pop("depth")
        return full

    @property
    def object_pose(self) -> np.ndarray | None:
        """Ground-truth target poses (9n,) of the last observation."""
        return self._last_pose

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode; with ``seed`` the initial state (objects, goal) is a function of the seed.

        Without a seed, the placement continues the simulator's random stream (a fresh env draws the
        first seed from ``self.np_random``, which gymnasium seeds from the OS when never seeded).
        """
        super().reset(seed=seed)
        self._ensure_sim()
        sim_seed = seed
        if sim_seed is None and not self._seeded:
            sim_seed = int(self.np_random.integers(0, 2**31 - 1))
        if sim_seed is not None:
            self._seeded = True
        self.raw_obs = self._reset_sim(sim_seed)
        self._elapsed = 0
        obs = self.observe()
        return obs, {"is_success": False, "object_pose": self._last_pose}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply one action in [-1, 1] (clipped); returns the gymnasium 5-tuple."""
        if self.sim is None:
            raise RuntimeError("Call reset() before step()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"Expected an action of shape {self.action_space.shape}, got {action.shape}")
        self.raw_obs, reward, success = self._step_sim(np.clip(action, -1.0, 1.0))
        self._elapsed += 1
        obs = self.observe()
        terminated = success and self.terminate_on_success
        truncated = self._elapsed >= self._max_episode_steps
        info: dict[str, Any] = {"is_success": success, "object_pose": self._last_pose}
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """RGB frame (H, W, 3) uint8: the last observation's image (its first camera's with ``obs.cameras``)."""
        if self._last_pixels is None:
            self._ensure_sim()
            self.observe()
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
        if self.sim is not None:
            self._close_sim()
            self.sim = None
