"""Scripted experts for the Fetch tasks (push, pick-and-place), used by the recorder.

Each reads Fetch's own observation dict (``observation`` (25,), ``desired_goal`` (3,)) and returns an action
in [-1, 1]: gripper displacement ``dx, dy, dz`` (x 5 cm per step) and a finger command (+1 open, -1 close).
Positions are world-frame metres; ``observation[0:3]`` is the grip site, ``[3:6]`` the block, ``[9:11]``
the two finger joints. A controller moves the grip site to the next waypoint with gain ``1 / 0.05`` (one
step covers up to 5 cm), so no waypoint is overshot.

* push (fingers blocked shut by the env): go above a point 5 cm behind the block on the block-goal line,
  down to the block's height, then along the line until the block is at the goal; if the block leaves
  the line, lift and line up again.
* pick-and-place: open, go above the block, down, close, lift and carry to the goal (often in the air).

An expert keeps a phase between steps: call :meth:`reset` at the start of each episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_STEP = 0.05
"""Metres per unit of Fetch's displacement action."""


def _move(grip: np.ndarray, target: np.ndarray, gain: float = 1.0) -> np.ndarray:
    return np.clip(gain * (np.asarray(target) - grip) / _STEP, -1.0, 1.0)


class FetchPushExpert:
    """Pushes the block along the straight line to the goal (see the module docstring)."""

    behind = 0.05
    """Distance from the block's centre (m) at which the grip site starts a push (block half-size 2.5 cm)."""
    hover = 0.06
    """Height above the block (m) at which the gripper travels when it must line up again."""

    def reset(self) -> None:
        """Nothing to forget: push decides from the current observation alone."""

    def get_action(self, obs: dict[str, Any]) -> np.ndarray:
        o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
        grip, block = o[0:3], o[3:6]
        to_goal = goal[:2] - block[:2]
        dist = float(np.linalg.norm(to_goal))
        if dist < 0.01:
            return np.zeros(4, dtype=np.float32)
        u = to_goal / dist
        rel = grip[:2] - block[:2]
        along = float(rel @ u)  # < 0: the grip is behind the block (on the far side from the goal)
        lateral = float(np.linalg.norm(rel - along * u))
        low = grip[2] < block[2] + 0.02
        start = block[:2] - self.behind * u
        if along < -0.03 and lateral < 0.012 and low:
            # Lined up and down: push through the block towards the goal (never more than 2 cm ahead).
            target_xy = grip[:2] + u * min(dist, 0.02) - (rel - along * u) * 0.5
            action = _move(grip, np.array([*target_xy, block[2]]))
        elif np.linalg.norm(grip[:2] - start) > 0.01:
            # Travel to the start point above the block's height (lift first when next to the block).
            near = np.linalg.norm(rel) < 0.08
            z = block[2] + self.hover if (near or not low) else grip[2]
            if near and grip[2] < block[2] + self.hover - 0.01:
                action = _move(grip, np.array([*grip[:2], z]))
            else:
                action = _move(grip, np.array([*start, z]))
        else:
            action = _move(grip, np.array([*start, block[2]]))  # down behind the block
        return np.array([*action, -1.0], dtype=np.float32)


class FetchPickAndPlaceExpert:
    """Grasps the block from above and carries it to the goal (see the module docstring)."""

    hover = 0.08
    """Height above the block (m) from which the open gripper descends."""

    def __init__(self) -> None:
        self.phase = "approach"
        self._closing = 0

    def reset(self) -> None:
        """Start a new episode: approach the block again."""
        self.phase = "approach"
        self._closing = 0

    def get_action(self, obs: dict[str, Any]) -> np.ndarray:
        o, goal = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])
        grip, block = o[0:3], o[3:6]
        if self.phase == "carry" and np.linalg.norm(block - grip) > 0.04:
            self.phase = "approach"  # dropped it: start over
        if self.phase == "approach":
            above = np.array([block[0], block[1], block[2] + self.hover])
            if np.linalg.norm(grip[:2] - block[:2]) < 0.008:
                self.phase = "descend"
            return np.array([*_move(grip, above), 1.0], dtype=np.float32)
        if self.phase == "descend":
            if np.linalg.norm(grip - block) < 0.008:
                self.phase, self._closing = "grasp", 0
            return np.array([*_move(grip, block), 1.0], dtype=np.float32)
        if self.phase == "grasp":
            self._closing += 1
            if self._closing >= 4:
                self.phase = "carry"
            return np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)
        return np.array([*_move(grip, goal), -1.0], dtype=np.float32)


FETCH_EXPERTS = {"push": FetchPushExpert, "pick_and_place": FetchPickAndPlaceExpert}
"""Expert class by x_fetch task name."""


def fetch_expert(task: str) -> FetchPushExpert | FetchPickAndPlaceExpert:
    """A new scripted expert for the x_fetch task ``task``; ValueError if there is none."""
    if task not in FETCH_EXPERTS:
        raise ValueError(f"No scripted Fetch expert for {task!r}; experts exist for {list(FETCH_EXPERTS)}")
    return FETCH_EXPERTS[task]()
