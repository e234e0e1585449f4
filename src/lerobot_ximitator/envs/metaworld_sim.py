"""MetaWorld's part of the observation: building and seeding its envs, its goal markers, its scene.

The recorder and the ``x_metaworld`` env build the raw MetaWorld env with :func:`make_metaworld_env`,
seed it with :func:`reset_metaworld_env`, and observe it with :class:`ObservationBuilder`: the shared
:class:`~lerobot_ximitator.observation.builder.MujocoObservationBuilder` with MetaWorld's table
(targets from :data:`~.tasks.TASK_TARGETS`, goal markers, the corner cameras turned upright).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from lerobot_ximitator.envs.tasks import TASK_TARGETS, check_task
from lerobot_ximitator.observation.builder import MujocoObservationBuilder
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.readers import ResolvedTarget, resolve_target
from lerobot_ximitator.observation.scene import Scene

_NO_MAX_PATH = 10**9
"""MetaWorld raises once ``curr_path_length`` reaches ``max_path_length``; our envs keep their own cap."""

_FLIPPED_CAMERAS = frozenset({"corner", "corner2", "corner3"})
"""Cameras whose MetaWorld renders are rotated by 180 degrees (flipped on both image axes).

Checked by eye on renders of every camera: the three corner cameras show the table legs above the
table top and the floor above the robot; ``topview`` (robot at the bottom of the image, the far side of
the table at the top), ``behindGripper`` (the arm enters from the top) and the hand-mounted
``gripperPOV`` come out as they are meant to be seen. LeRobot's metaworld env flips ``corner2`` only,
the one camera it uses."""


def make_metaworld_env(task: str) -> Any:
    """Build the raw MetaWorld v3 env of ``task`` (goal observable, as the scripted experts need).

    Construction is deterministic and leaves NumPy's global RNG untouched. Object positions are
    randomised at every reset from the env's own seeded RNG (see :func:`reset_metaworld_env`).
    Returns a ``metaworld.sawyer_xyz_env.SawyerXYZEnv``.
    """
    name = check_task(task)
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-goal-observable"](seed=0)
    env._freeze_rand_vec = False  # new object/goal positions at each reset ...
    env.seeded_rand_vec = True  # ... drawn from env.np_random, so reset(seed) controls them
    env.max_path_length = _NO_MAX_PATH
    return env


def reset_metaworld_env(env: Any, seed: int | None) -> np.ndarray:
    """Reset a :func:`make_metaworld_env` env; with a seed, the initial state is a function of it.

    Returns the raw 39-d MetaWorld observation (float64), which the scripted experts consume.
    """
    if seed is not None:
        env.seed(int(seed))
    obs, _ = env.reset()
    return obs


def resolve_targets(model: Any, task: str) -> list[ResolvedTarget]:
    """The frames of ``task``'s target objects in ``model`` (raises if the table names a missing one)."""
    name = check_task(task)
    return [resolve_target(model, spec, name) for spec in TASK_TARGETS[name]]


_PARKED = 5.0
"""MetaWorld parks a task's unused goal marker at (10, 10, 10): any coordinate this large means parked."""


def goal_site_targets(env: Any) -> list[tuple[str, np.ndarray]]:
    """``(site name, position (3,))`` of a MetaWorld env's goal markers, placed at the task's goal.

    The sites are those of the env's ``_target_site_config``, the list MetaWorld moves at every step
    (``goal`` for most tasks; ``goal_lock``/``goal_unlock``, ``goal_open``/``goal_close``, ``mug_goal``,
    ``coffee_goal``, ``pegTop`` for a few; tasks without one, e.g. the button presses, give []). A marker
    MetaWorld parks at (10, 10, 10) stays there; every other one is placed at the env's goal
    ``_target_pos``, which is where MetaWorld puts it in 49 of the 50 tasks (pick-out-of-hole's list
    puts its goal marker on the object's start instead). Read at every call: goals change per episode.
    """
    try:
        config = env._target_site_config
        goal = env._target_pos
    except (AttributeError, AssertionError):  # not a MetaWorld env, or not reset yet (_target_pos None)
        return []
    out = []
    for name, pos in config:
        pos = np.asarray(pos, dtype=np.float64)[:3]
        parked = bool(np.abs(pos).max() >= _PARKED)
        out.append((str(name), pos if parked or goal is None else np.asarray(goal, np.float64)[:3]))
    return out


class ObservationBuilder(MujocoObservationBuilder):
    """The MetaWorld builder: :class:`MujocoObservationBuilder` with a MetaWorld task's table entries.

    Targets from :data:`~.tasks.TASK_TARGETS`, goal markers from the env's ``_target_site_config``
    (:func:`goal_site_targets`), the corner cameras turned upright.

    Args:
        env: a raw MetaWorld env from :func:`make_metaworld_env`.
        task: its v3 task name (selects the target objects).
        config: observation settings.
    """

    def __init__(self, env: Any, task: str, config: ObservationConfig | None = None) -> None:
        self.task = check_task(task)
        self.env = env
        scene = Scene(
            model=env.model,
            data=env.data,
            name=self.task,
            targets=TASK_TARGETS[self.task],
            prepare=self.place_goal_markers,
            goal_sites=lambda: [name for name, _ in goal_site_targets(env)],
            flipped_cameras=_FLIPPED_CAMERAS,
        )
        super().__init__(scene, config)

    def place_goal_markers(self) -> None:
        """With ``goal_markers_at_target``, draw the goal markers at the goal (:func:`goal_site_targets`).

        ``mj_forward`` recomputes every site from the model, which puts the goal marker of some tasks
        away from the goal (sweep's at the world origin, assembly's pegTop off the table) and shows the
        unused second marker of door-lock/unlock and faucet-close. MetaWorld itself writes its goal sites' positions into
        ``data.site_xpos`` after each step, so its renders (and DP3's) show them there; this does the
        same. Rendering only: the next ``mj_step`` recomputes ``site_xpos`` anyway.
        """
        if not self.config.goal_markers_at_target:
            return
        for name, pos in goal_site_targets(self.env):
            sid = self._site_id(name)
            if sid >= 0:
                self.data.site_xpos[sid] = pos
