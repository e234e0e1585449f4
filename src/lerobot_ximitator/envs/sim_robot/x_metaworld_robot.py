"""A MetaWorld arm behind LeRobot's ``Robot`` API, with RealSense-like cameras (``--robot.type=x_metaworld_robot``).

It runs the ``x_metaworld`` env (:class:`~lerobot_ximitator.envs.x_metaworld.XMetaWorldEnv`, the same
observation builder) and speaks as a LeRobot robot does:

* ``get_observation()``: the state as floats ``<name>.pos`` (``--robot.obs.state``; ``lerobot-rollout``
  keeps only ``.pos`` / ``.vel`` floats), each RGB camera ``<cam>`` (H, W, 3) uint8 and, with
  ``obs.depth``, ``<camera_name>_depth`` (H, W, 1) uint16 millimetres: what a RealSense with
  ``use_depth=True`` gives. No object pose: a robot has none (the poses go to the robot's log).
* ``send_action()``: absolute end-effector targets ``ee.{x,y,z}.pos`` (metres, MetaWorld's mocap frame)
  and ``gripper.pos`` (MetaWorld's gripper effort in [-1, 1]); the robot turns a target into MetaWorld's
  delta action (clipped to one step's reach, 1 cm per axis), steps the simulator and returns the target
  it actually sent.

Episodes. LeRobot's ``lerobot-record`` and ``lerobot-rollout`` give a robot no way to end an episode
or to report success: episodes end on a timer or a key press. So the robot ends them itself: when the
task has succeeded (plus ``steps_after_success``) or the step cap is reached, it sets the ``exit_early``
flag of the CLI's keyboard-event dict (and ``rerecord_episode`` for an expert's failed demo, so the
recording keeps successes only), logs the episode, and resets the simulator with the next seed, so
the next ``get_observation`` is the next episode's first frame. It finds that dict by wrapping
``init_keyboard_listener`` where the two CLIs call it (:func:`hook_episode_events`, checked against
LeRobot's source by :func:`check_lerobot_episode_hooks`). Give the CLIs a long episode timer and no
reset time (``--dataset.episode_time_s=600 --dataset.reset_time_s=0``), so the robot, not the clock,
decides.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_ximitator.envs.sim_robot.config_x_metaworld_robot import XMetaWorldRobotConfig

ACTION_NAMES = ("ee.x.pos", "ee.y.pos", "ee.z.pos", "gripper.pos")
"""The robot's action: absolute mocap targets (m) and the gripper effort."""
EPISODE_HOOK_MODULES = ("lerobot.scripts.lerobot_record", "lerobot.rollout.strategies.episodic")
"""Where LeRobot's CLIs create their keyboard-event dict (``init_keyboard_listener``)."""

ROBOT_FILE = "robot.json"
"""Written next to the episode log at connect: :meth:`XMetaWorldRobot.describe`."""

CONNECTED: dict[str, XMetaWorldRobot] = {}
"""The connected simulated robots by id (the scripted teleoperator finds its robot here)."""


def robot_key(config: XMetaWorldRobotConfig) -> str:
    return config.id or config.task


class XMetaWorldRobot(Robot):
    """See the module docstring. ``env`` is the running ``XMetaWorldEnv`` (None before ``connect()``)."""

    config_class = XMetaWorldRobotConfig
    name = "x_metaworld_robot"

    def __init__(self, config: XMetaWorldRobotConfig):
        super().__init__(config)
        self.config = config
        self.cameras: dict[str, Any] = {}  # no LeRobot camera objects: the simulator renders the images
        self.env: Any = None
        self.events: dict[str, bool] | None = None
        self.expert_attached = False
        self.episode = 0
        self._seed = config.seed
        self._steps = 0
        self._success_at: int | None = None
        self._poses: list[list[float]] = []
        self._log: list[dict[str, Any]] = []
        self._unhook = None
        self._obs: dict[str, Any] | None = None

    # --- features -----------------------------------------------------------------------------

    @property
    def state_names(self) -> list[str]:
        return [f"{name}.pos" for name in self.config.obs.state_names]

    @property
    def observation_features(self) -> dict[str, Any]:
        obs = self.config.obs
        features: dict[str, Any] = dict.fromkeys(self.state_names, float)
        image = (obs.image_height, obs.image_width, 3)
        for cam in obs.cameras or [obs.camera_name]:
            features[cam] = image
        if obs.depth:
            features[f"{obs.camera_name}_depth"] = (obs.image_height, obs.image_width, 1)
        return features

    @property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(ACTION_NAMES, float)

    # --- life cycle ---------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # a simulator needs none

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def connect(self, calibrate: bool = True) -> None:
        from lerobot.utils.errors import DeviceAlreadyConnectedError

        from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv

        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self.name} {robot_key(self.config)!r} is already connected")
        key = robot_key(self.config)
        if key in CONNECTED:
            raise RuntimeError(
                f"another {self.name} with id {key!r} is connected: give each its own --robot.id"
            )
        self.env = XMetaWorldEnv(self.config.task, obs=self.config.obs, episode_length=self.config.episode_length,
                                 terminate_on_success=False)  # fmt: skip
        if self.log_file.exists() and self.log_file.stat().st_size:
            self.env = None
            raise FileExistsError(f"{self.log_file} holds an earlier session's episodes: give another --robot.log_dir "
                                  "(or move it away); the robot never writes over a log")  # fmt: skip
        self._reset()
        self.log_file.parent.mkdir(parents=True, exist_ok=True)
        (self.log_file.parent / ROBOT_FILE).write_text(json.dumps(self.describe(), indent=2))
        CONNECTED[key] = self
        self._unhook = hook_episode_events(self)

    def describe(self) -> dict[str, Any]:
        """What a recording needs to know of this robot (``robot.json`` in the log dir): the task and its
        target frames, the observation settings, the depth camera's calibration."""
        from lerobot_ximitator.envs.tasks import TASK_TARGETS

        obs = self.config.obs
        out = {"robot_type": self.name, "task": self.config.task, "seed": self.config.seed,
               "targets": [str(t) for t in TASK_TARGETS[self.config.task]],
               "obs": obs.to_dict(), "obs_preset": obs.preset}  # fmt: skip
        if obs.depth:
            out["calibration"] = {
                "cameras": {obs.camera_name: self.env.builder.camera_calibration().to_dict()}
            }
        return out

    def disconnect(self) -> None:
        if not self.is_connected:
            return
        CONNECTED.pop(robot_key(self.config), None)
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        self.env.close()
        self.env = None
        done = [e for e in self._log if not e["rerecorded"]]
        wins = sum(e["success"] for e in done)
        logging.info("%s: %d episodes, %d successes (%s)", self.name, len(done), wins,
                     f"{100 * wins / len(done):.0f}%" if done else "-")  # fmt: skip
        print(
            f"{self.name} {robot_key(self.config)}: {len(done)} episodes, {wins} successes; log {self.log_file}"
        )

    # --- the loop -----------------------------------------------------------------------------

    @property
    def log_file(self) -> Path:
        return Path(self.config.log_dir) / "episodes.jsonl"

    def get_observation(self) -> dict[str, Any]:
        from lerobot.utils.errors import DeviceNotConnectedError

        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected: call connect() first")
        obs = self._obs
        out: dict[str, Any] = dict(zip(self.state_names, (float(v) for v in obs["agent_pos"]), strict=True))
        pixels = obs["pixels"]
        if isinstance(pixels, dict):
            out.update({cam: image.copy() for cam, image in pixels.items()})
        else:
            out[self.config.obs.camera_name] = pixels.copy()
        depth = f"{self.config.obs.camera_name}_depth"
        if depth in obs:
            out[depth] = obs[depth].copy()
        self._poses.append(np.asarray(self.env.object_pose, np.float64).tolist())
        return out

    def mocap_pos(self) -> np.ndarray:
        """The end effector's commanded (mocap) position (3,), what an action's ``ee.*.pos`` targets."""
        return np.asarray(self.env.mw_env.data.mocap_pos[0], np.float64).copy()

    @property
    def action_scale(self) -> float:
        """MetaWorld's ``action_scale`` (m per unit of delta action; 0.01 in v3), read from the running env."""
        return float(self.env.mw_env.action_scale)

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        from lerobot.utils.errors import DeviceNotConnectedError

        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected: call connect() first")
        missing = [name for name in ACTION_NAMES if name not in action]
        if missing:
            raise ValueError(f"{self.name} needs the actions {list(ACTION_NAMES)}; missing {missing}")
        target = np.array([float(action[n]) for n in ACTION_NAMES[:3]])
        if not np.isfinite(target).all() or not np.isfinite(float(action["gripper.pos"])):
            raise ValueError(f"{self.name}: non-finite action {action}")
        current = self.mocap_pos()
        delta = np.clip((target - current) / self.action_scale, -1.0, 1.0)
        grip = float(np.clip(float(action["gripper.pos"]), -1.0, 1.0))
        self._obs, _, _, _, info = self.env.step(np.array([*delta, grip], dtype=np.float32))
        self._steps += 1
        if info["is_success"] and self._success_at is None:
            self._success_at = self._steps
        sent = dict(zip(ACTION_NAMES, [*(current + delta * self.action_scale).tolist(), grip], strict=True))
        done_after_success = (
            self._success_at is not None and self._steps - self._success_at >= self.config.steps_after_success
        )
        if done_after_success or self._steps >= self.env._max_episode_steps:
            self._end_episode()
        return sent

    def _reset(self) -> None:
        self._obs, _ = self.env.reset(seed=self._seed)
        self._steps, self._success_at, self._poses = 0, None, []

    def _end_episode(self) -> None:
        success = self._success_at is not None
        rerecord = self.expert_attached and not success  # an expert's failed demo is recorded again
        entry = {"episode": self.episode, "seed": self._seed, "success": success, "frames": self._steps,
                 "rerecorded": rerecord, "object_pose": self._poses[: self._steps]}  # fmt: skip
        self._log.append(entry)
        self.log_file.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_file, "a") as f:
            f.write(json.dumps(entry) + "\n")
        if self.events is not None:
            self.events["rerecord_episode"] = rerecord
            self.events["exit_early"] = True
        if not rerecord:
            self.episode += 1
        self._seed += 1
        self._reset()


def hook_episode_events(robot: XMetaWorldRobot):
    """Let ``robot`` end the CLI's episodes: wrap ``init_keyboard_listener`` where ``lerobot-record`` and
    ``lerobot-rollout``'s episodic strategy call it, so the robot receives their event dict. Returns the
    function that undoes it."""
    import lerobot.utils.keyboard_input as keyboard_input

    patched = []
    for name in ("lerobot.utils.keyboard_input", *EPISODE_HOOK_MODULES):
        module = sys.modules.get(name) if name != "lerobot.utils.keyboard_input" else keyboard_input
        if module is None or not hasattr(module, "init_keyboard_listener"):
            continue
        original = module.init_keyboard_listener

        def wrapped(*args, _original=original, **kwargs):
            listener, events = _original(*args, **kwargs)
            robot.events = events
            return listener, events

        module.init_keyboard_listener = wrapped
        patched.append((module, original))

    def unhook() -> None:
        for module, original in patched:
            module.init_keyboard_listener = original

    return unhook


def check_lerobot_episode_hooks() -> None:
    """Raise if LeRobot no longer creates the episode-event dict the robot relies on (run by the tests)."""
    import importlib
    import inspect

    for name in EPISODE_HOOK_MODULES:
        module = importlib.import_module(name)
        if "init_keyboard_listener" not in vars(module):
            raise RuntimeError(f"{name} no longer imports init_keyboard_listener: x_metaworld_robot cannot end its "
                               "episodes; adapt envs/sim_robot/x_metaworld_robot.py to this LeRobot")  # fmt: skip
    from lerobot.utils.keyboard_input import init_keyboard_listener

    source = inspect.getsource(init_keyboard_listener)
    for key in ("exit_early", "rerecord_episode", "stop_recording"):
        if f'"{key}"' not in source:
            raise RuntimeError(f"LeRobot's keyboard events have no {key!r}: adapt x_metaworld_robot.py")
