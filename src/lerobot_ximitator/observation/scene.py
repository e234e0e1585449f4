"""What an env hands the observation builder: its MuJoCo model and data, and its table entries.

Light on purpose (no mujoco import): the task tables of every env family (:mod:`lerobot_ximitator.envs`)
name their target frames with :class:`TargetSpec` without loading a simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

TargetKind = Literal["body", "joint", "geom", "site"]


@dataclass(frozen=True)
class TargetSpec:
    """One target frame of a task, resolved against the MuJoCo model when an env is built.

    ``kind`` says how ``name`` is looked up:

    * ``"body"``  - the named body's frame (``data.body(name).xpos`` / ``.xmat``);
    * ``"joint"`` - the frame of the body that the named joint moves (for unnamed bodies);
    * ``"geom"``  - the frame of the body that owns the named geom (for unnamed bodies);
    * ``"site"``  - the named site's own frame (``data.site(name)``), used for the reach goal.
    """

    kind: TargetKind
    name: str

    def __str__(self) -> str:
        return f"{self.kind}:{self.name}"


@dataclass(frozen=True)
class Scene:
    """What the observation builder needs from one MuJoCo env: its model and data and the env's own parts.

    Everything else (cameras, crop, sampling, state) comes from :class:`~.config.ObservationConfig`.

    Attributes:
        model, data: the env's ``mujoco.MjModel`` / ``mujoco.MjData`` (read at every build, never copied).
        name: the task, for error messages.
        targets: the frames whose poses form ``object_pose`` (:class:`TargetSpec`), in order.
        prepare: called after ``mj_forward`` and before rendering, to draw what the env itself draws
            only in its own ``render()`` (MetaWorld's goal markers, Fetch's ``target0``); None: nothing.
        goal_sites: returns the names of the goal-marker sites (spheres) whose visible pixels may get
            ``ObservationConfig.goal_points`` of the points; read at every build (goals change).
        flipped_cameras: cameras whose renders come out rotated by 180 degrees (turned upright).
    """

    model: Any
    data: Any
    name: str
    targets: tuple[TargetSpec, ...]
    prepare: Callable[[], None] | None = None
    goal_sites: Callable[[], list[str]] = field(default=lambda: [])
    flipped_cameras: frozenset[str] = frozenset()
